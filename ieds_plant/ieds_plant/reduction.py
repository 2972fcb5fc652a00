"""2-DOF reduction of the drivetrain and the torque -> wheel-acceleration transfer function.

Paper eq. (22)-(23) (docs/model.md): motor-side equivalent inertia, vehicle-side inertia,
series stiffness and damping, and

    G(s) = (b1 s + b0) / (s² + 2 xi wn s + wn²)       (motor torque -> wheel angular accel.)
    b1 = ce/(Ime Ive ig)   b0 = ke/(Ime Ive ig)
    2 xi wn = ce (Ime ig² + Ive)/(Ime Ive ig²)   wn² = ke (Ime ig² + Ive)/(Ime Ive ig²)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ieds_plant.errors import ParameterError
from ieds_plant.params import PlantParams

#: Table 5 of the paper, as printed (Ime is printed in "kg/m2").
TABLE5 = {"Ime": 0.056, "Ive": 161.8, "ke": 14322.62, "ce": 13.21, "ig": 8.5}
#: Table 5's transfer function as printed: (b1 s + b0) / (s² + a1 s + a0) =
#: (0.17 s + 185.96) / (s² + 3.35 s + 3628.46) (one copy: the analysis report and the PD
#: synthesis read it from here).
PAPER_TF_TABLE5 = {"b1": 0.17, "b0": 185.96, "a1": 3.35, "a0": 3628.46}


@dataclass(frozen=True)
class Reduction2Dof:
    """Equivalent 2-DOF plant.

    Attributes:
        Ime: motor-side equivalent inertia [kg·m²].
        Ive: vehicle-side equivalent inertia 2 Iw + Iv [kg·m²].
        ke: equivalent torsional stiffness, wheel side [N·m/rad].
        ce: equivalent torsional damping, wheel side [N·m·s/rad].
        ig: overall ratio [-].
    """

    Ime: float
    Ive: float
    ke: float
    ce: float
    ig: float

    def __post_init__(self) -> None:
        for name in ("Ime", "Ive", "ke", "ce", "ig"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"Reduction2Dof.{name} must be a positive number, got {v!r}")

    @classmethod
    def table5(cls) -> Reduction2Dof:
        """The paper's Table 5 values."""
        return cls(**TABLE5)

    @property
    def b1(self) -> float:
        """Numerator s-coefficient [rad/s² per N·m per 1/s]."""
        return self.ce / (self.Ime * self.Ive * self.ig)

    @property
    def b0(self) -> float:
        """Numerator constant [rad/s² per N·m per s²]."""
        return self.ke / (self.Ime * self.Ive * self.ig)

    @property
    def two_xi_wn(self) -> float:
        """Denominator s-coefficient a1 = 2 xi wn [1/s]."""
        return self.ce * (self.Ime * self.ig**2 + self.Ive) / (self.Ime * self.Ive * self.ig**2)

    @property
    def wn2(self) -> float:
        """Denominator constant a0 = wn² [1/s²]."""
        return self.ke * (self.Ime * self.ig**2 + self.Ive) / (self.Ime * self.Ive * self.ig**2)

    @property
    def wn(self) -> float:
        """Undamped natural frequency [rad/s]."""
        return math.sqrt(self.wn2)

    @property
    def xi(self) -> float:
        """Damping ratio [-] (the paper prints 2 xi as 'xi = 0.0556')."""
        return self.two_xi_wn / (2.0 * self.wn)

    def transfer_function(self) -> tuple[list[float], list[float]]:
        """Return (num, den) = ([b1, b0], [1, 2 xi wn, wn²]) of G(s) = wheel accel / Tm."""
        return [self.b1, self.b0], [1.0, self.two_xi_wn, self.wn2]

    def poles(self) -> list[complex]:
        """Roots of the denominator."""
        a1, a0 = self.two_xi_wn, self.wn2
        disc = complex(a1 * a1 - 4 * a0) ** 0.5
        return [(-a1 + disc) / 2, (-a1 - disc) / 2]


def _series(*values: float) -> float:
    return 1.0 / sum(1.0 / v for v in values)


def reduce_2dof(params: PlantParams, *, use_tooth_ratio: bool = True) -> Reduction2Dof:
    """Reduce the 7-DOF drivetrain to the paper's 2-DOF model (eq. 22-23).

    Args:
        params: plant parameters (Table 2 data).
        use_tooth_ratio: reflect with the tooth ratios (i1 = 3, ig = 8.5, as Table 5) rather
            than the base-radius ratios of the parameter set.

    Returns:
        The equivalent inertias, stiffness and damping. Stiffness and damping follow the same
        series rule: 1/ke = 1/(kmot ig²) + 1/(kmid i2²) + 1/(2 ka) + 1/(2 kw).
    """
    d = params.drivetrain
    if use_tooth_ratio:
        i1, i2 = params.i1, params.i2
    else:
        i1, i2 = params.stage1.radius_ratio, params.stage2.radius_ratio
    ig = i1 * i2
    ime = d.i_m + d.i_1 + (d.i_2 + d.i_3) / i1**2 + d.i_4 / ig**2
    ive = 2 * d.i_w + d.i_v
    ke = _series(d.k_mot * ig**2, d.k_mid * i2**2, 2 * d.k_a, 2 * d.k_w)
    ce = _series(d.c_mot * ig**2, d.c_mid * i2**2, 2 * d.c_a, 2 * d.c_w)
    return Reduction2Dof(Ime=ime, Ive=ive, ke=ke, ce=ce, ig=ig)
