"""The per-cell history of the composed law (LawState): plain arrays, taken by cell index."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

# The elastic fast path evaluates the exact major principal stress only on cells whose cheap
# upper bound max(s11, s22) + |s12| >= s1 reaches (1 - BOUND_MARGIN) x their threshold; the
# margin covers the round-off of both sides (a few ulp of |s11| + |s22| + |s12|) for stresses
# up to ~1e7 x the threshold.
BOUND_MARGIN = 1e-8


def take_arrays(obj, idx):
    """A copy of the dataclass obj with every per-cell array field taken at the cells idx."""
    return dataclasses.replace(obj, **{f.name: np.asarray(getattr(obj, f.name))[idx].copy()
                                       for f in dataclasses.fields(obj)
                                       if isinstance(getattr(obj, f.name), np.ndarray)})


@dataclass
class LawState:
    """History per cell. kappa, kappa_c: largest equivalent strains reached (tension <s1>/M,
    compression tau/Eb); omega, omega_c: tensile and shear damage in [0, 1]; angle0: crack
    normal angle at initiation (rad, NaN before); d2, dc: accumulated dissipation of the
    biaxial tensile term and of the compressive law (J/m^3).

    Derived, kept with the history so that a step needs no extra pass: thr = M max(kappa, e0)
    and thr_c = Eb max(kappa_c, e_c0) (Pa, inf where the cell never fails that way), their
    fast-path bounds thr*(1 - BOUND_MARGIN), and the sorted indices of the cells with
    omega > 0 (`damaged`) and omega_c > 0 (`crushed`).
    """

    kappa: np.ndarray
    omega: np.ndarray
    angle0: np.ndarray
    d2: np.ndarray
    kappa_c: np.ndarray
    omega_c: np.ndarray
    dc: np.ndarray
    thr: np.ndarray
    thr_lo: np.ndarray
    thr_c: np.ndarray
    thr_c_lo: np.ndarray
    damaged: np.ndarray
    crushed: np.ndarray

    #: the history fields (the rest is derived from them and the parameters)
    HISTORY = ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc")

    @classmethod
    def virgin(cls, thr: np.ndarray, thr_c: np.ndarray) -> "LawState":
        """Undamaged state of cells with initial thresholds thr, thr_c (Pa)."""
        n = thr.size
        z = np.zeros
        return cls(z(n), z(n), np.full(n, np.nan), z(n), z(n), z(n), z(n), thr.copy(),
                   thr * (1.0 - BOUND_MARGIN), thr_c.copy(), thr_c * (1.0 - BOUND_MARGIN),
                   np.zeros(0, np.int64), np.zeros(0, np.int64))

    @property
    def n(self) -> int:
        """Number of cells."""
        return self.kappa.size

    def copy(self) -> "LawState":
        """Deep copy."""
        # (not dataclasses.astuple: it deep-copies every array, then np.array copied it again)
        return LawState(*(np.array(getattr(self, f.name), copy=True) for f in dataclasses.fields(self)))

    def take(self, idx) -> "LawState":
        """The state of cells idx, in that order (remesh, redistribution)."""
        idx = np.asarray(idx, dtype=np.int64)
        per_cell = {f.name: np.asarray(getattr(self, f.name))[idx].copy()
                    for f in dataclasses.fields(self) if f.name not in ("damaged", "crushed")}
        return LawState(**per_cell, damaged=np.flatnonzero(per_cell["omega"] > 0),
                        crushed=np.flatnonzero(per_cell["omega_c"] > 0))

    def per_cell(self) -> dict[str, np.ndarray]:
        """The per-cell arrays by name (gathering, checkpoints); index lists excluded."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("damaged", "crushed")}

    @classmethod
    def from_per_cell(cls, d: dict) -> "LawState":
        """Inverse of per_cell (index lists rebuilt)."""
        arrays = {f.name: np.array(d[f.name], dtype=float) for f in dataclasses.fields(cls)
                  if f.name not in ("damaged", "crushed")}
        return cls(**arrays, damaged=np.flatnonzero(arrays["omega"] > 0),
                   crushed=np.flatnonzero(arrays["omega_c"] > 0))
