"""Physical parameters of the two-link flexible manipulator (TLFM) plant.

:class:`PlantParams` is an immutable record of every physical constant the assumed-modes plant
(:class:`tlfm_rs.plant.FlexibleArm`) needs.  Two named presets are provided:

* :meth:`PlantParams.quanser_2dsfl` -- the Quanser 2-DOF Serial Flexible Link robot, the rig of
  Pradhan & Subudhi (2014), with the values and sources listed in ``docs/model.md``;
* :meth:`PlantParams.de_luca_siciliano` -- the reference arm of De Luca & Siciliano (1991),
  whose published clamped-mass frequencies and mode-shape values serve as a test oracle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from tlfm_rs._validate import real
from tlfm_rs.errors import SettingError

__all__ = ["QUANSER_PAYLOAD_BLOCK", "PlantParams"]

#: Footprint (m) of the Quanser payload block, 44.5 mm x 22.4 mm; its rotary inertia about the
#: link-2 tip is taken as that of a uniform rectangular plate, ``Jp = Mp (a^2 + b^2) / 12``.
QUANSER_PAYLOAD_BLOCK = (0.0445, 0.0224)


def _block_inertia(mass: float) -> float:
    """Rotary inertia (kg m^2) of the Quanser payload block of the given mass (kg)."""
    a, b = QUANSER_PAYLOAD_BLOCK
    return mass * (a * a + b * b) / 12.0


# (field name, smallest admissible value, whether the bound itself is admissible)
_BOUNDS = (
    ("l1", 0.0, False),
    ("l2", 0.0, False),
    ("EI1", 0.0, False),
    ("EI2", 0.0, False),
    ("rho1", 0.0, False),
    ("rho2", 0.0, False),
    ("J_h1", 0.0, True),
    ("J_h2", 0.0, True),
    ("m_h2", 0.0, True),
    ("payload", 0.0, True),
    ("payload_inertia", 0.0, True),
    ("Kt1", 0.0, False),
    ("Kt2", 0.0, False),
    ("damping_ratio", 0.0, True),
    ("hub_damping1", 0.0, True),
    ("hub_damping2", 0.0, True),
)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of a planar two-link flexible manipulator (horizontal plane).

    Each link is an Euler-Bernoulli beam clamped to its hub; link 1 carries the elbow drive
    (mass ``m_h2``, inertia ``J_h2``) and link 2 at its tip, link 2 carries the payload.  The
    defaults are the Quanser 2DSFL values of :meth:`quanser_2dsfl` at the nominal 0.157 kg payload.

    Parameters
    ----------
    l1, l2 : float
        Flexible lengths of link 1 and link 2 (m).  Quanser 2DSFL: 0.202 m each (maker's data).
    EI1, EI2 : float
        Flexural rigidities (N m^2).  Quanser: 2.69 and 0.461 N m^2, spring steel
        (E ~ 207 GPa) strips of 76.2 x 1.27 mm and 38.1 x 0.889 mm.
    rho1, rho2 : float
        Linear mass densities (kg/m).  Quanser: 0.760 and 0.266 kg/m, steel 7850 kg/m^3 times
        the strip cross-sections (the density is an assumption, not a measured value).
    J_h1, J_h2 : float
        Hub inertias (kg m^2) of the shoulder and elbow drives, rotor inertia reflected through
        the 100:1 and 50:1 harmonic drives.  Quanser: 0.0635 and 0.0030 kg m^2.
    m_h2 : float
        Mass of the elbow drive at the tip of link 1 (kg).  Quanser: 1.37 kg; with link 2 and
        the nominal payload it gives the 1.578 kg the maker lists at link 1's tip.
    payload : float
        Payload mass ``Mp`` at the tip of link 2 (kg).  Quanser: 0.157 kg nominal (the robot's
        link-2 end-effector mass, used by the paper), 0.457 kg heavy.  Zero means no payload.
    payload_inertia : float
        Payload rotary inertia ``Jp`` about the link-2 tip (kg m^2).  Quanser: the 44.5 x 22.4 mm
        block, ``Jp = Mp (a^2 + b^2)/12`` = 3.25e-5 kg m^2 at 0.157 kg, 9.45e-5 at 0.457 kg.
    Kt1, Kt2 : float
        Torque constants of the joint drives at the joint (N m/A), used only to convert torques
        to currents in reports.  Quanser: 0.119 and 0.0234 N m/A (the paper's values).
    damping_ratio : float
        Modal damping ratio ``zeta`` (dimensionless) of every clamped-mass mode; the modal
        damping is ``2 zeta omega_ij m_i``.  Quanser: 0.02 (assumed, typical of steel strips).
        Zero switches structural damping off.
    hub_damping1, hub_damping2 : float
        Viscous friction at the joints (N m s/rad).  Default 0: as in the paper, damping acts on
        the modal coordinates only.
    elbow_inertia : {"relative", "absolute"}
        How ``J_h2`` enters the kinetic energy.  ``"relative"`` (Quanser default): it is the
        rotor inertia reflected through the elbow gearbox and turns with the joint rate
        ``theta2'`` (the paper's eq. 14, ``J_h2 theta2'^2 / 2``).  ``"absolute"`` (De Luca &
        Siciliano's direct-drive hub): it turns with link 2's base,
        ``theta1' + theta2' + w1'(l1)'``.  The clamped-mass tip load of link 1 includes ``J_h2``
        in both cases (the tip loads of ``docs/model.md``); it shapes the modal basis only.

    Raises
    ------
    tlfm_rs.errors.SettingError
        (a :class:`ValueError`) naming the field, if a value is not a real number (strings such
        as ``'1'``, booleans and complex numbers are rejected, not converted), if it is NaN or
        infinite, if a length,
        rigidity, density or torque constant is not strictly positive, or if a mass, inertia or
        damping value is negative.
    """

    l1: float = 0.202
    l2: float = 0.202
    EI1: float = 2.69
    EI2: float = 0.461
    rho1: float = 0.760
    rho2: float = 0.266
    J_h1: float = 0.0635
    J_h2: float = 0.0030
    m_h2: float = 1.37
    payload: float = 0.157
    payload_inertia: float = _block_inertia(0.157)  # 3.247e-5
    Kt1: float = 0.119
    Kt2: float = 0.0234
    damping_ratio: float = 0.02
    hub_damping1: float = 0.0
    hub_damping2: float = 0.0
    elbow_inertia: str = "relative"

    def __post_init__(self) -> None:
        if self.elbow_inertia not in ("relative", "absolute"):
            raise SettingError(
                "PlantParams.elbow_inertia must be 'relative' or 'absolute', "
                f"got {self.elbow_inertia!r}"
            )
        for name, low, inclusive in _BOUNDS:
            raw = getattr(self, name)
            value = real(raw, f"PlantParams.{name}")
            if value < low or (value == low and not inclusive):
                relation = ">=" if inclusive else ">"
                raise SettingError(f"PlantParams.{name} must be {relation} {low}, got {raw!r}")
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ presets
    @classmethod
    def quanser_2dsfl(cls, payload: float = 0.157) -> PlantParams:
        """The Quanser 2-DOF Serial Flexible Link robot (sources: ``docs/model.md``).

        Parameters
        ----------
        payload : float
            Payload mass at the tip of link 2 (kg); 0.157 kg nominal, 0.457 kg heavy.  The
            payload inertia is that of the maker's 44.5 x 22.4 mm block scaled with its mass.
        """
        kg = real(payload, "payload")
        return cls(payload=kg, payload_inertia=_block_inertia(kg))

    @classmethod
    def de_luca_siciliano(cls) -> PlantParams:
        """The reference arm of De Luca & Siciliano (1991), identical links.

        rho = 0.2 kg/m, l = 0.5 m, EI = 1 N m^2, m_h2 = 1 kg, Mp = 0.1 kg, J_h = 0.1 kg m^2,
        Jp = 5e-4 kg m^2.  The torque constants (not given there) are 1 N m/A, the modal
        damping ratio is 0 (the published model is undamped) and the elbow hub is a direct-drive
        body turning with link 2 (``elbow_inertia="absolute"``).
        """
        return cls(
            l1=0.5,
            l2=0.5,
            EI1=1.0,
            EI2=1.0,
            rho1=0.2,
            rho2=0.2,
            J_h1=0.1,
            J_h2=0.1,
            m_h2=1.0,
            payload=0.1,
            payload_inertia=5e-4,
            Kt1=1.0,
            Kt2=1.0,
            damping_ratio=0.0,
            elbow_inertia="absolute",
        )

    # ------------------------------------------------------------------ derived
    def with_payload(self, kg: float, inertia: float | None = None) -> PlantParams:
        """Copy with another payload mass.

        Parameters
        ----------
        kg : float
            Payload mass ``Mp``, kg.
        inertia : float, optional
            Payload rotary inertia ``Jp``, kg m^2.  Default: scaled with the mass (same block
            geometry, ``Jp`` proportional to ``Mp``), or kept if the current payload is zero.

        Returns
        -------
        PlantParams
            The new record; ``self`` is unchanged.

        Raises
        ------
        SettingError
            If ``kg`` or ``inertia`` is not a finite real number, or is negative.
        """
        kg = real(kg, "payload")
        if inertia is None:
            if self.payload > 0.0 and math.isfinite(kg):
                inertia = self.payload_inertia * kg / self.payload
            else:
                inertia = self.payload_inertia
        inertia = real(inertia, "payload_inertia")
        return dataclasses.replace(self, payload=kg, payload_inertia=inertia)

    def with_damping(self, damping_ratio: float) -> PlantParams:
        """Copy with another modal damping ratio (dimensionless); 0 switches damping off."""
        return dataclasses.replace(self, damping_ratio=real(damping_ratio, "damping_ratio"))

    @property
    def link_masses(self) -> tuple[float, float]:
        """Masses ``rho_i l_i`` of the two links (kg)."""
        return (self.rho1 * self.l1, self.rho2 * self.l2)

    @property
    def tip_loads(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Clamped-mass tip loads ``((M1, J1), (M2, J2))`` in kg and kg m^2.

        Link 1 carries ``M1 = m_h2 + m2 + Mp`` and ``J1 = J_h2 + rho2 l2^3/3 + Jp + Mp l2^2``
        (everything beyond its tip, inertia about the elbow); link 2 carries ``(Mp, Jp)``.
        """
        m2 = self.rho2 * self.l2
        M1 = self.m_h2 + m2 + self.payload
        J1 = (
            self.J_h2
            + self.rho2 * self.l2**3 / 3.0
            + self.payload_inertia
            + self.payload * self.l2**2
        )
        return ((M1, J1), (self.payload, self.payload_inertia))
