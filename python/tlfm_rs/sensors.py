"""Sensor model of the measured tip angles: white noise, quantisation and a constant bias.

A controller never sees the plant's true tip angles: the scenario runner and the identification
experiment pass every 1 ms sample through a :class:`Sensors` model first,

``y_measured = Q(y_true + bias + n)``, ``n ~ N(0, noise²)`` per link, independent per tick,

where ``Q`` rounds each link's value to the nearest multiple of its ``quantization`` step
(``0`` leaves it continuous).  The noise stream comes from :func:`numpy.random.default_rng`
seeded by ``seed`` (see :meth:`Sensors.generator`), so a run is reproducible.

Angles are in rad throughout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tlfm_rs._validate import per_channel
from tlfm_rs.errors import SettingError

__all__ = ["ENCODER_COUNTS", "Sensors"]

#: Counts per revolution of the joint encoder assumed by :meth:`Sensors.realistic`.
ENCODER_COUNTS = 2**14

#: Independent random streams of one seed: closed-loop run and identification experiment.
_STREAMS = {"run": None, "identification": 1}


def _snap(value: float, step: float) -> float:
    """``step * np.round(value / step)`` on Python floats: ``round`` also rounds half to even,
    and a result of zero keeps the sign numpy gives it."""
    ratio = value / step
    if not math.isfinite(ratio):
        # np.round keeps NaN and infinities (also a finite value whose ratio overflows);
        # round() refuses them
        return step * ratio
    count = round(ratio)
    return step * (count if count else math.copysign(0.0, value))


@dataclass(frozen=True)
class Sensors:
    """What the rig's sensors make of the true tip angles (immutable, hashable, picklable).

    Parameters
    ----------
    noise : float or (2,) sequence of float
        Standard deviation of white Gaussian noise on each link's tip angle, rad (``≥ 0``).
    quantization : float or (2,) sequence of float
        Quantisation step per link, rad (``≥ 0``; ``0`` = none).  The measured value (after
        bias and noise) is rounded to the nearest multiple of the step.
    bias : float or (2,) sequence of float
        Constant offset added to each link's tip angle, rad (any sign).
    seed : int
        Seed of the noise generator (``≥ 0``).

    Raises
    ------
    SettingError
        On a negative, non-finite or wrongly sized value; the message names the field.
    """

    noise: tuple[float, float] = (0.0, 0.0)
    quantization: tuple[float, float] = (0.0, 0.0)
    bias: tuple[float, float] = (0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("noise", "quantization", "bias"):
            per_link = per_channel(getattr(self, name), name, 2,
                                   lower=None if name == "bias" else 0.0)
            object.__setattr__(self, name, (float(per_link[0]), float(per_link[1])))
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise SettingError(f"seed must be an integer >= 0, got {seed!r}")
        object.__setattr__(self, "seed", int(seed))

    # ------------------------------------------------------------------ presets
    @classmethod
    def ideal(cls, seed: int = 0) -> Sensors:
        """Perfect sensors: the true tip angles, no noise, quantisation or bias."""
        return cls(seed=seed)

    @classmethod
    def realistic(cls, seed: int = 0) -> Sensors:
        """A realistic rig like the paper's (joint encoders plus a strain gauge per link).

        Assumptions:

        - the joint angle comes from an optical encoder with :data:`ENCODER_COUNTS` = 2^14
          counts per revolution, so the tip angle is quantised in steps of
          ``2π / 2^14 = 3.83e-4 rad`` (the quantiser acts on the whole tip angle: the
          strain-gauge part is far smaller than one step);
        - the strain gauge at the base of each link measures the deflection with about 10 µm
          of white noise at the tip of a 0.202 m link, ``1e-5 / 0.202 ≈ 5e-5 rad`` of tip
          angle;
        - both channels are calibrated (no bias).

        Parameters
        ----------
        seed : int
            Seed of the noise generator.
        """
        return cls(
            noise=(5e-5, 5e-5),
            quantization=(2.0 * math.pi / ENCODER_COUNTS,) * 2,
            seed=seed,
        )

    @classmethod
    def from_noise(cls, noise: float = 0.0, seed: int = 0) -> Sensors:
        """White noise of ``noise`` rad std on both links only (the ``noise=``/``seed=``
        shorthand of :func:`tlfm_rs.run_scenario`)."""
        if isinstance(noise, (list, tuple, np.ndarray)):
            return cls(noise=noise, seed=seed)
        try:
            value = float(noise)
        except (TypeError, ValueError):
            raise SettingError(f"noise must be a number (rad), got {noise!r}") from None
        return cls(noise=(value, value), seed=seed)

    # ------------------------------------------------------------------ use
    @property
    def is_ideal(self) -> bool:
        """True when the measurement equals the true value."""
        return not (any(self.noise) or any(self.quantization) or any(self.bias))

    def generator(self, stream: str = "run") -> np.random.Generator:
        """The noise generator of one use of these sensors.

        Parameters
        ----------
        stream : {"run", "identification"}
            ``"run"`` (a closed-loop scenario, ``default_rng(seed)``) or ``"identification"``
            (the identification experiment, an independent stream of the same seed), so the
            experiment's noise is not the run's.
        """
        if stream not in _STREAMS:
            raise SettingError(f"stream must be one of {sorted(_STREAMS)}, got {stream!r}")
        extra = _STREAMS[stream]
        return np.random.default_rng(self.seed if extra is None else [self.seed, extra])

    def measure(self, y_true: Sequence[float] | np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One measurement of the two tip angles.

        Parameters
        ----------
        y_true : (2,) array_like
            True tip angles, rad.
        rng : numpy.random.Generator
            Noise source (from :meth:`generator`); two normal draws are taken per call when
            any noise is set, none otherwise.

        Returns
        -------
        numpy.ndarray, shape (2,)
            Measured tip angles, rad.
        """
        # Python floats: numpy's scalar arithmetic on two elements costs several times more.
        # The same IEEE operations in the same order as on arrays, so the values are the same
        # (non-finite readings included: they pass through, as through np.round).
        if self.is_ideal:
            return np.array(y_true, dtype=float)
        y1, y2 = np.asarray(y_true, dtype=float).tolist()
        if self.bias[0] or self.bias[1]:
            y1, y2 = y1 + self.bias[0], y2 + self.bias[1]
        if self.noise[0] or self.noise[1]:
            z1, z2 = rng.normal(0.0, 1.0, 2).tolist()
            y1, y2 = y1 + z1 * self.noise[0], y2 + z2 * self.noise[1]
        q1, q2 = self.quantization
        if q1 > 0.0:
            y1 = _snap(y1, q1)
        if q2 > 0.0:
            y2 = _snap(y2, q2)
        return np.array((y1, y2))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (lists of floats, rad)."""
        return {
            "noise": list(self.noise),
            "quantization": list(self.quantization),
            "bias": list(self.bias),
            "seed": self.seed,
        }

    def label(self) -> str:
        """Short human-readable description, e.g. ``"noise 0.1 mrad, step 0.4 mrad"``."""
        parts = []
        for name, values in (("noise", self.noise), ("step", self.quantization),
                             ("bias", self.bias)):
            if any(values):
                text = "/".join(f"{1e3 * v:.3g}" for v in dict.fromkeys(values))
                parts.append(f"{name} {text} mrad")
        return ", ".join(parts) if parts else "ideal sensors"


def resolve(
    sensors: Sensors | None, noise: Any = 0.0, seed: Any = 0, *, where: str = "run_scenario"
) -> Sensors:
    """The sensors of a call that takes ``sensors=`` and the ``noise=``/``seed=`` shorthands.

    Raises
    ------
    SettingError
        When ``sensors`` is given together with a non-default ``noise`` or ``seed``, or is not
        a :class:`Sensors`.
    """
    if sensors is None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise SettingError(f"seed must be an integer, got {seed!r}")
        return Sensors.from_noise(noise, int(seed))
    if not isinstance(sensors, Sensors):
        raise SettingError(f"sensors must be a tlfm_rs.Sensors, got {type(sensors).__name__}")
    noisy = np.any(np.asarray(noise, dtype=float) != 0.0) if noise is not None else False
    if noisy or (seed is not None and seed != 0):
        raise SettingError(
            f"{where}: give either sensors= or the noise=/seed= shorthand, not both "
            "(put the noise and seed into the Sensors)"
        )
    return sensors
