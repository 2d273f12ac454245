"""Clamped-mass mode shapes of a flexible link (tip mass and rotary inertia at its free end).

A link of length ``l``, flexural rigidity ``EI`` and linear density ``rho`` is clamped to its hub
and carries a tip mass ``M`` with rotary inertia ``J``.  Its bending modes are
``phi(x) = C1 (sin bx - sinh bx) + C2 (cos bx - cosh bx)`` with ``b`` a root of the frequency
equation (the 2 x 2 boundary-condition determinant), normalised with the tip loads included so
that every mode's modal mass is the beam mass ``rho l`` (or a given normalisation mass).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Union

import numpy as np
from scipy.optimize import brentq

from tlfm_rs.errors import SettingError, SolverError

__all__ = [
    "ClampedMassModes",
    "clamped_mass_modes",
    "frequency_determinant",
    "frequency_equation",
]

ArrayLike = Union[np.ndarray, Sequence[float]]


def _bc_matrix(beta_l: np.ndarray, length: float, rho: float, tip_mass: float, tip_inertia: float):
    """Entries of the 2x2 boundary-condition matrix of ``phi = C1(sin - sinh) + C2(cos - cosh)``.

    Rows: tip moment ``EI phi''(l) = omega^2 J phi'(l)`` and tip shear
    ``EI phi'''(l) = -omega^2 M phi(l)``, divided by ``beta^2`` and ``beta^3``.
    """
    beta = beta_l / length
    s, c = np.sin(beta_l), np.cos(beta_l)
    sh, ch = np.sinh(beta_l), np.cosh(beta_l)
    m = tip_mass * beta / rho
    j = tip_inertia * beta**3 / rho
    a11 = -(s + sh) - j * (c - ch)
    a12 = -(c + ch) + j * (s + sh)
    a21 = -(c + ch) + m * (s - sh)
    a22 = (s - sh) + m * (c - ch)
    return a11, a12, a21, a22


def frequency_determinant(
    beta_l: ArrayLike, length: float, rho: float, tip_mass: float, tip_inertia: float
) -> np.ndarray:
    """Determinant of the clamped-mass boundary conditions, scaled by ``1/cosh(beta l)^2``.

    Parameters
    ----------
    beta_l : array_like
        Dimensionless wave numbers ``beta l``.
    length : float
        Beam length ``l`` (m).
    rho : float
        Linear density (kg/m).
    tip_mass, tip_inertia : float
        Tip mass ``M`` (kg) and rotary inertia ``J`` (kg m^2).

    Returns
    -------
    numpy.ndarray
        ``det / cosh^2``; its zeros are the eigenvalues.  It equals ``-2/cosh^2`` times the
        frequency equation of :func:`frequency_equation`.
    """
    bl = np.asarray(beta_l, dtype=float)
    a11, a12, a21, a22 = _bc_matrix(bl, length, rho, tip_mass, tip_inertia)
    return (a11 * a22 - a12 * a21) / np.cosh(bl) ** 2


def frequency_equation(
    beta_l: ArrayLike, length: float, rho: float, tip_mass: float, tip_inertia: float
) -> np.ndarray:
    """The clamped-mass frequency equation in closed form (``docs/model.md``, "Mode shapes").

    ``(1 + c ch) - (M beta/rho)(s ch - c sh) - (J beta^3/rho)(s ch + c sh)
    + (M J beta^4/rho^2)(1 - c ch)``, with ``c, s, ch, sh`` the cosine, sine, hyperbolic cosine
    and sine of ``beta l`` (unscaled; the paper prints ``+`` on the ``J`` term, which is wrong).
    """
    bl = np.asarray(beta_l, dtype=float)
    beta = bl / length
    s, c, sh, ch = np.sin(bl), np.cos(bl), np.sinh(bl), np.cosh(bl)
    return (
        (1.0 + c * ch)
        - (tip_mass * beta / rho) * (s * ch - c * sh)
        - (tip_inertia * beta**3 / rho) * (s * ch + c * sh)
        + (tip_mass * tip_inertia * beta**4 / rho**2) * (1.0 - c * ch)
    )


@dataclass(frozen=True)
class ClampedMassModes:
    """The first ``n`` clamped-mass eigenfunctions of one link.

    ``phi_j(x) = C1_j (sin beta_j x - sinh beta_j x) + C2_j (cos beta_j x - cosh beta_j x)``,
    normalised so that ``int rho phi_j phi_k dx + M phi_j(l) phi_k(l) + J phi_j'(l) phi_k'(l)
    = delta_jk * modal_mass`` and signed so that ``phi_j(l) > 0``.

    Attributes
    ----------
    length, EI, rho : float
        Beam length (m), flexural rigidity (N m^2), linear density (kg/m).
    tip_mass, tip_inertia : float
        Tip load (kg, kg m^2).
    modal_mass : float
        Normalisation mass (kg), the link mass ``rho l`` by default.
    beta : numpy.ndarray
        Wave numbers (1/m), shape (n,).
    coeffs : numpy.ndarray
        ``(C1, C2)`` per mode, shape (n, 2), dimensionless.
    """

    length: float
    EI: float
    rho: float
    tip_mass: float
    tip_inertia: float
    modal_mass: float
    beta: np.ndarray
    coeffs: np.ndarray

    @property
    def omega(self) -> np.ndarray:
        """Natural angular frequencies ``beta^2 sqrt(EI/rho)`` (rad/s), shape (n,)."""
        return self.beta**2 * math.sqrt(self.EI / self.rho)

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Natural frequencies (Hz), shape (n,)."""
        return self.omega / (2.0 * math.pi)

    def shape(self, x: ArrayLike, derivative: int = 0) -> np.ndarray:
        """Mode shapes or their x-derivatives at positions ``x`` (m).

        Returns an array of shape (n, len(x)); derivative ``k`` has units 1/m^k.
        """
        if derivative not in (0, 1, 2, 3):
            raise SettingError(f"derivative must be 0..3, got {derivative}")
        xs = np.atleast_1d(np.asarray(x, dtype=float))
        bx = self.beta[:, None] * xs[None, :]
        s, c, sh, ch = np.sin(bx), np.cos(bx), np.sinh(bx), np.cosh(bx)
        c1 = self.coeffs[:, 0:1]
        c2 = self.coeffs[:, 1:2]
        if derivative == 0:
            val = c1 * (s - sh) + c2 * (c - ch)
        elif derivative == 1:
            val = c1 * (c - ch) - c2 * (s + sh)
        elif derivative == 2:
            val = -c1 * (s + sh) - c2 * (c + ch)
        else:
            val = -c1 * (c + ch) + c2 * (s - sh)
        return val * self.beta[:, None] ** derivative


def _eigen_beta_l(length: float, rho: float, tip_mass: float, tip_inertia: float, n: int):
    """The first ``n`` roots ``beta l`` of the frequency determinant (sign scan + Brent)."""
    roots: list[float] = []
    step = 0.01
    lo = 1e-6
    while len(roots) < n:
        grid = np.arange(lo, lo + 4.0 * math.pi + step, step)
        vals = frequency_determinant(grid, length, rho, tip_mass, tip_inertia)
        sign_change = np.nonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[0]
        for k in sign_change:
            root = brentq(
                lambda b: float(frequency_determinant(b, length, rho, tip_mass, tip_inertia)),
                grid[k],
                grid[k + 1],
                xtol=1e-15,
                rtol=4 * np.finfo(float).eps,
            )
            roots.append(root)
            if len(roots) == n:
                break
        lo = grid[-1]
        if lo > 300.0:  # cosh overflows near 710; far beyond any sensible mode count
            raise SolverError("could not find the requested number of clamped-mass modes")
    return np.array(roots)


def _gauss(length: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes (m) and weights (m) on ``[0, length]``."""
    xg, wg = np.polynomial.legendre.leggauss(count)
    return 0.5 * length * (xg + 1.0), 0.5 * length * wg


def clamped_mass_modes(
    length: float,
    EI: float,
    rho: float,
    tip_mass: float,
    tip_inertia: float,
    n: int,
    modal_mass: float | None = None,
) -> ClampedMassModes:
    """Clamped-mass eigenfunctions of a uniform Euler-Bernoulli beam with a tip load.

    Parameters
    ----------
    length : float
        Beam length (m).
    EI : float
        Flexural rigidity (N m^2).
    rho : float
        Linear density (kg/m).
    tip_mass, tip_inertia : float
        Tip mass (kg) and rotary inertia about the tip (kg m^2).
    n : int
        Number of modes.
    modal_mass : float, optional
        Normalisation mass (kg); default the beam mass ``rho * length``.

    Returns
    -------
    ClampedMassModes
    """
    if n < 1:
        raise SettingError(f"number of modes must be >= 1, got {n}")
    mass = rho * length if modal_mass is None else float(modal_mass)
    beta_l = _eigen_beta_l(length, rho, tip_mass, tip_inertia, n)
    a11, a12, a21, a22 = _bc_matrix(beta_l, length, rho, tip_mass, tip_inertia)
    coeffs = np.empty((n, 2))
    for j in range(n):
        # null vector of the (singular) 2x2 matrix from its better-conditioned row
        if abs(a11[j]) + abs(a12[j]) >= abs(a21[j]) + abs(a22[j]):
            vec = np.array([a12[j], -a11[j]])
        else:
            vec = np.array([a22[j], -a21[j]])
        coeffs[j] = vec / np.hypot(*vec)
    raw = ClampedMassModes(length, EI, rho, tip_mass, tip_inertia, mass, beta_l / length, coeffs)
    x, w = _gauss(length, 24 + 12 * n)
    phi = raw.shape(x)
    tip = raw.shape([length])[:, 0]
    tip_slope = raw.shape([length], 1)[:, 0]
    norm2 = rho * (phi**2 @ w) + tip_mass * tip**2 + tip_inertia * tip_slope**2
    scale = np.sqrt(mass / norm2) * np.sign(tip)
    return ClampedMassModes(
        length, EI, rho, tip_mass, tip_inertia, mass, beta_l / length, coeffs * scale[:, None]
    )
