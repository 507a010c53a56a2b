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
    """Constant-rate macro strain E(t) = direction * rate * t, Voigt [11, 22, 12] (gamma12)."""

    theta_deg: float
    rate: float                      # s^-1
    shear: float = 0.0               # optional engineering-shear share of the direction
    direction: tuple = field(init=False)

    def __post_init__(self):
        check_range("theta", self.theta_deg, -360.0, 360.0)
        check_range("rate", self.rate, 0.0, 1e6, lo_open=True)
        check_range("shear", self.shear, -10.0, 10.0)
        t = math.radians(self.theta_deg)
        d = (math.cos(t), math.sin(t), float(self.shear))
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
        return {"theta_deg": self.theta_deg, "rate": self.rate, "shear": self.shear,
                "direction": list(self.direction)}


def check_bc(kind: str) -> str:
    """Validate a boundary-condition kind name."""
    if kind not in BC_KINDS:
        raise InputError("bc", kind, f"one of {BC_KINDS}",
                         "periodic: fluctuation periodic; simplified: restrained sides (section 2.4)")
    return kind

