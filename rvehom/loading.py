"""Macro-strain paths (eq 27) and boundary-condition kinds for the explicit pass. SI units.

The path is E(t) = [cos(theta), sin(theta), 0] * rate * t (Voigt [11, 22, 12], engineering
shear; the paper's paths have no shear). theta is in degrees, the rate in s^-1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, check_range

#: the paper's macro-strain angles (section 4.2), degrees
PAPER_ANGLES_DEG = (0, 20, 45, 70, 90, 110, 135, 150, 160, 170, 190, 225, 235, 250,
                    280, 315, 320, 330, 340)

#: boundary-condition kinds (one list for every command): periodic fluctuation, the paper's simplified
#: restrained sides (both for elastic and explicit runs); kinematic (affine) and traction (uniform
#: stress) bounds, elastic only
BC_KINDS = ("periodic", "simplified", "kinematic", "traction")


@dataclass(frozen=True)
class StrainPath:
    """Constant-rate macro strain E(t) = direction * rate * t, Voigt with engineering shears:
    [11, 22, 12] (dim 2) or [11, 22, 33, 23, 13, 12] (dim 3). The direction is (cos theta,
    sin theta, shear) in 2D and (cos theta, sin theta, 0, 0, 0, shear) in 3D (in-plane paths with
    E33 = 0, the plane-strain paths of the paper), unless `components` gives it (3D: any six
    numbers, normalised by their normal part's length)."""

    theta_deg: float
    rate: float                      # s^-1
    shear: float = 0.0               # optional engineering-shear share of the direction
    dim: int = 2
    components: tuple | None = None  # 3D: an explicit Voigt direction (6 numbers)
    direction: tuple = field(init=False)

    def __post_init__(self):
        check_range("theta", self.theta_deg, -360.0, 360.0)
        check_range("rate", self.rate, 0.0, 1e6, lo_open=True)
        check_range("shear", self.shear, -10.0, 10.0)
        if self.dim not in (2, 3):
            raise InputError("dim", self.dim, "2 or 3")
        t = math.radians(self.theta_deg)
        d = (math.cos(t), math.sin(t), float(self.shear))
        if self.dim == 3:
            d = (d[0], d[1], 0.0, 0.0, 0.0, d[2])
            if self.components is not None:
                c = tuple(float(x) for x in self.components)
                n = math.sqrt(sum(x * x for x in c[:3]))
                if len(c) != 6 or not all(math.isfinite(x) for x in c) or n == 0:
                    raise InputError("--direction", self.components,
                                     "six finite numbers e11, e22, e33, g23, g13, g12 with a non-zero normal part")
                d = tuple(x / n for x in c)
        elif self.components is not None:
            raise InputError("--direction", self.components, "none for a 2D cell (use --theta)")
        d = tuple(0.0 if abs(x) < 1e-15 else x for x in d)   # cos(90 deg) is 6e-17, not 0
        object.__setattr__(self, "direction", d)

    @property
    def strain_rate(self) -> np.ndarray:
        """dE/dt, Voigt (3,), s^-1."""
        return self.rate * np.asarray(self.direction)

    def strain(self, t: float) -> np.ndarray:
        """E(t), Voigt (3,), dimensionless."""
        return self.strain_rate * float(t)

    def time_for_strain(self, eps_end: float) -> float:
        """Time (s) at which the path's magnitude rate*t reaches eps_end."""
        check_range("strain_end", eps_end, 0.0, 1.0, lo_open=True)
        return float(eps_end) / self.rate

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        return {"theta_deg": self.theta_deg, "rate": self.rate, "shear": self.shear, "dim": self.dim,
                "direction": list(self.direction)}


def check_bc(kind: str) -> str:
    """Validate a boundary-condition kind name."""
    if kind not in BC_KINDS:
        raise InputError("bc", kind, f"one of {BC_KINDS}",
                         "periodic: fluctuation periodic; simplified: restrained sides (section 2.4)")
    return kind

