"""The arm's step path: fixed-step RK4 on preallocated buffers, one closure per model.

:func:`step_path` builds, for one set of the arm's blocks (one payload), the function
:meth:`FlexibleArm.step <tlfm_rs.plant.arm.FlexibleArm.step>` runs,
``rk4(x, tau1, tau2, h, substeps)``.  It computes the equations of
:meth:`FlexibleArm._deriv <tlfm_rs.plant.arm.FlexibleArm._deriv>` (the reference form, kept
for the tests) with as few numpy calls on small arrays as the method allows, since at N = 6
each call costs more than its arithmetic.  Per stage:

* one product gives every linear scalar of the dynamics and the stage state itself: ``Lx @ x``
  for the first stage, and for the others one product over the workspace rows from the
  step's start to the previous stage's derivative, with the RK4 weight folded into the map,
  so the stage state is never formed as an array;
* about 60 float operations on those scalars give ``S(q)``, ``S'(q, q') z`` and ``dT/dsigma``;
* ``Gk @ [S, coef, x, 1]`` gives the stage's mass matrix (row-major), velocity and right-hand
  side ``tau - h - K q - D q'`` at once, written into the stage's workspace row;
* LAPACK ``dposv`` (Cholesky) solves in place, so the row then holds ``q''``.

The step's result is one product of the RK4 weights with the rows.  The closures see the
blocks as local variables (no attribute look-ups); they are made again whenever the blocks
change (payload change, unpickling), and every arm (copies included) has its own workspace.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import numpy as np
from scipy.linalg import lapack

from tlfm_rs.errors import NonFiniteError

if TYPE_CHECKING:
    from tlfm_rs.plant.arm import FlexibleArm

__all__ = ["StepPath", "step_path"]

#: ``rk4(x, tau1, tau2, h, substeps)`` and ``deriv_into(x, tau1, tau2, out)`` (one stage's
#: derivative through the same path, for the tests and the benchmark)
StepPath = tuple[
    Callable[[np.ndarray, float, float, float, int], np.ndarray],
    Callable[[np.ndarray, float, float, np.ndarray], None],
]


def step_matrices(arm: FlexibleArm) -> tuple[np.ndarray, np.ndarray]:
    """The two maps of the step path, built from the arm's blocks.

    Returns
    -------
    Lx : numpy.ndarray
        Shape (n_lin + 2N, 2N): ``[lin; x] = Lx @ x``, the linear scalars of
        :meth:`FlexibleArm._terms` followed by the state.
    Gk : numpy.ndarray
        Shape (N*N + 2N, 6 + n_coef + 2N + 1): ``[vec B; q'; rhs] = Gk @ [S, coef, x, 1]``
        with ``rhs = R @ coef - (K q + D q')`` and ``vec B = B0 + Smap @ S``.
    """
    N, nl = arm._N, arm._n_lin
    R = arm._R
    nc = R.shape[1]
    Lx = np.vstack([arm._L[:nl], np.eye(2 * N)])
    Gk = np.zeros((2 * N + N * N, 6 + nc + 2 * N + 1))
    cx = 6 + nc  # first column of x in the coefficient vector
    NN = N * N
    Gk[:NN, :6] = arm._Smap
    Gk[:NN, -1] = arm._B0flat
    Gk[NN : NN + N, cx + N : cx + 2 * N] = np.eye(N)
    Gk[NN + N :, 6:cx] = R
    Gk[NN + N :, cx : cx + 2 * N] = arm._L[nl:]  # -(K q + D q')
    return Lx, Gk


def step_path(arm: FlexibleArm) -> StepPath:
    """The ``rk4`` and ``deriv_into`` closures for the arm's current blocks (see the module).

    The workspace is a (5, N*N + 2N) buffer: row ``i`` (1..4) holds the ``i``-th stage, its
    mass matrix (which LAPACK overwrites with the Cholesky factor) followed by its derivative
    ``[q', q'']``; row 0 holds the state at the start of the step in the derivative's place.
    A stage reads only rows written earlier in the same step, so nothing of a failed step
    reaches the next one.
    """
    n, N, nl = arm._n, arm._N, arm._n_lin
    m_r, s2 = arm._consts
    Lx, Gk = step_matrices(arm)
    lin_of = Lx.dot
    assemble = Gk.dot
    posv = lapack.dposv
    fromiter, cos, sin = np.fromiter, math.cos, math.sin
    NN = N * N
    width = NN + 2 * N
    Z = np.zeros((5, width))
    Zf = Z.reshape(-1)  # the rows one after another
    Zx = Z[:, NN:]  # [x, k1, k2, k3, k4]
    # per row: the row, its mass matrix in Fortran order (B is symmetric, so the transpose of
    # the row-major block is B itself) and its q''
    rows = tuple((r, r[:NN].reshape(N, N).T, r[NN + N :]) for r in Z)
    x0 = Zx[0]
    # stages 2, 3, 4 read the span from x (row 0) to the derivative of the previous stage
    span2, span3, span4 = Zf[NN : 2 * width], Zf[NN : 3 * width], Zf[NN : 4 * width]
    weights: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def stage_maps(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Maps from the spans of stages 2, 3, 4 to their ``[lin; x_stage]`` (``x_stage =
        x + c k`` with ``c`` = h/2, h/2, h) and the RK4 end weights for step ``h``."""
        maps = []
        for i, span, c in ((2, span2, 0.5 * h), (3, span3, 0.5 * h), (4, span4, h)):
            M = np.zeros((Lx.shape[0], span.size))
            M[:, : 2 * N] = Lx
            M[:, (i - 1) * width : (i - 1) * width + 2 * N] = c * Lx
            maps.append(M)
        return maps[0], maps[1], maps[2], np.array([1.0, h / 6.0, h / 3.0, h / 3.0, h / 6.0])

    def stage(lin: list, tau1: float, tau2: float, i: int) -> None:
        """State derivative ``[q', q'']`` of the state whose ``[lin; x]`` is ``lin`` into row
        ``i`` of the workspace."""
        w1e, W, psi, om1, gam, b, nu, eta, psid = lin[:9]
        if n == 2:  # the default: the loop below, unrolled (same sums in the same order)
            y10, y11, y20, y21 = lin[9:13]
            Q1 = lin[15] * y10 + lin[16] * y11
            Q2 = lin[17] * y20 + lin[18] * y21
            Q1d = lin[21] * y10 + lin[22] * y11
            Q2d = lin[23] * y20 + lin[24] * y21
        else:
            y1 = lin[9 : 9 + n]
            y2 = lin[9 + n : nl]
            Q1 = Q2 = Q1d = Q2d = 0.0
            for j in range(n):
                Q1 += lin[nl + 2 + j] * y1[j]
                Q2 += lin[nl + 2 + n + j] * y2[j]
                Q1d += lin[nl + N + 2 + j] * y1[j]
                Q2d += lin[nl + N + 2 + n + j] * y2[j]
        Q2d *= 2.0
        cp, sp = cos(psi), sin(psi)
        a = W * cp + s2 * sp
        c12 = s2 * cp - W * sp
        d12 = s2 * sp + W * cp
        mw = m_r * w1e
        wc = w1e * cp
        spn = sp * nu
        og = om1 * gam
        bg = b * gam
        on = om1 * nu
        om2 = om1 * om1
        gm2 = gam * gam
        # time derivatives of S (Q1' = 2 Q1d)
        Sd00 = 2.0 * (Q1d + mw * eta)
        Sd01 = eta * a + w1e * (nu * cp + c12 * psid)
        Sd12 = -d12 * psid - spn
        Sd23 = -sp * psid
        Sd03 = eta * sp + wc * psid
        if n == 2:
            scaled = [om2 * y10, om2 * y11, gm2 * y20, gm2 * y21]
        else:
            scaled = [om2 * v for v in y1] + [gm2 * v for v in y2]
        # [S (6), coef (9 + 2n), x (2N), 1] as in FlexibleArm._terms / _mass
        c = [
            Q1 + mw * w1e, Q2, w1e * a, c12, cp, w1e * sp,
            tau1, tau2,
            Sd00 * om1 + Sd01 * gam + Sd03 * nu,
            Sd01 * om1 + Q2d * gam + Sd12 * b,
            Sd12 * gam + Sd23 * nu,
            Sd03 * om1 + Sd23 * b,
            mw * om2 + a * og + sp * on,
            wc * og - sp * bg,
            w1e * c12 * og - d12 * bg - spn * b + wc * on,
            *scaled,
            *lin[nl:],
            1.0,
        ]  # fmt: skip
        row, mass, accel = rows[i]
        assemble(fromiter(c, float), out=row)
        # positional (lower=0, overwrite_a=1, overwrite_b=1): keywords cost more to parse
        _, qdd, info = posv(mass, accel, 0, 1, 1)
        if info != 0:
            # B(q) is positive definite for every finite q of sane size (it is a kinetic
            # energy), so this only happens once the integration has diverged.
            raise NonFiniteError(
                f"plant integration diverged (mass matrix lost positive definiteness, LAPACK "
                f"dposv info={info}); is the step above max_stable_step()?"
            )
        if qdd is not accel:  # LAPACK solved on a copy (not seen with scipy 1.x)
            accel[:] = qdd

    def rk4(x: np.ndarray, tau1: float, tau2: float, h: float, substeps: int) -> np.ndarray:
        """``substeps`` RK4 steps of ``h`` from ``x`` (a new array; ``x`` is not modified)."""
        w = weights.get(h)
        if w is None:
            if len(weights) > 8:  # a caller sweeping the step: keep the cache small
                weights.clear()
            w = weights[h] = stage_maps(h)
        M2, M3, M4, w_end = w
        for _ in range(substeps):
            x0[:] = x
            stage(lin_of(x0).tolist(), tau1, tau2, 1)
            stage(M2.dot(span2).tolist(), tau1, tau2, 2)
            stage(M3.dot(span3).tolist(), tau1, tau2, 3)
            stage(M4.dot(span4).tolist(), tau1, tau2, 4)
            x = w_end.dot(Zx)
        return x

    def deriv_into(x: np.ndarray, tau1: float, tau2: float, out: np.ndarray) -> None:
        """``[q', q'']`` of ``x`` into ``out`` by :func:`stage` (for tests and benchmarks)."""
        stage(lin_of(x).tolist(), tau1, tau2, 1)
        out[:] = Zx[1]

    return rk4, deriv_into
