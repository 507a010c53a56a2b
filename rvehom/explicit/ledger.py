"""The energy ledger of the explicit RVE (J/m, per unit thickness) and the blow-up checks.

    external = kinetic + elastic + dissipated + damping + contact

external: the affine motion's initial kinetic energy KE(0) + the work of the macro stress,
int V <sig>.dE/dt dt (trapezoid over the steps) + the momentum term w.v of the fluctuation;
contact: the work of the contributors' forces (taken from the nodes), the only ledger of it.
The per-step sums are this rank's partial sums (no allreduce in a step); `balance` adds them
over the ranks when a row is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SimulationError

ENERGY_KEYS = ("kinetic", "elastic", "dissipated", "damping", "external", "contact")


def dot(a, b) -> float:
    """Sum of a * b over all entries, without BLAS (einsum's own loop): a BLAS call in the step
    loop wakes OpenBLAS's worker threads, whose spinning slowed a step ~5x on a shared 2-core
    machine (measured, bench/RESULTS.md)."""
    return float(np.einsum("i,i->", np.ravel(a), np.ravel(b)))


@dataclass
class EnergyLedger:
    """This rank's partial sums of the work terms (J/m) and the power of the previous step (W/m)."""

    W_int: float = 0.0       # int V <sig>.dE/dt dt (+ contributors' affine power)
    P_prev: float = 0.0
    damping: float = 0.0     # mass-proportional damping work
    contact: float = 0.0     # contributors' work

    FIELDS = ("W_int", "P_prev", "damping", "contact")

    def add_power(self, P: float, dt_prev: float | None) -> None:
        """Trapezoid of the macro power P (this rank's part) over the previous step."""
        if dt_prev is not None:
            self.W_int += 0.5 * dt_prev * (self.P_prev + P)
        self.P_prev = P

    def as_dict(self) -> dict:
        """The sums by name (checkpoints)."""
        return {k: getattr(self, k) for k in self.FIELDS}

    @classmethod
    def from_dict(cls, d: dict) -> "EnergyLedger":
        """Inverse of as_dict."""
        return cls(**{k: float(d[k]) for k in cls.FIELDS})


def balance(comm, KE_aff: float, w_dot_v: float, half_mv2: float, elastic: float, dissipated: float,
            damaged: int, ledger: EnergyLedger) -> dict:
    """Energies (J/m) over all ranks from this rank's parts, and the balance errors.

    w_dot_v = w.v_n, half_mv2 = 1/2 v_n.M.v_n (fluctuation), elastic, dissipated: this rank's
    integrals; damaged: this rank's damaged-cell count."""
    loc = np.array([w_dot_v + half_mv2, elastic, dissipated, w_dot_v, float(damaged),
                    ledger.W_int, ledger.contact, ledger.damping])
    g = comm.allreduce(loc) if comm.size > 1 else loc
    e = {"kinetic": KE_aff + g[0], "elastic": g[1], "dissipated": g[2], "damping": g[7],
         "contact": g[6], "external": KE_aff + g[5] + g[3]}
    tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + e["contact"]
    # relative to the larger of the external work (which includes KE(0), the initial kinetic
    # energy of the uniform motion, as in the usual "energy ratio") and the total energy
    e["energy_error"] = abs(e["external"] - tot) / max(abs(e["external"]), tot, 1e-300)
    # the strict variant, relative to the work done since t = 0 only
    e["energy_error_work"] = abs(e["external"] - tot) / max(abs(e["external"] - KE_aff), 1e-300)
    e["damaged_cells"] = int(round(g[4]))
    return e


def check_row(row: dict, nstep: int, blowup_tol: float, dt: float, dt_crit: float) -> None:
    """Stop (SimulationError) on non-finite rows or on energy created beyond blowup_tol x the
    external work; the rows written so far are kept by the caller."""
    tot = row["kinetic"] + row["elastic"] + row["dissipated"] + row["damping"] + row["contact"]
    if not all(math.isfinite(float(x)) for x in row.values()):
        raise SimulationError(f"blow-up at step {nstep}, t = {row['t']:.6g} s: non-finite "
                              f"averages/energies; history written so far is kept")
    if nstep > 10 and tot - row["external"] > blowup_tol * max(row["external"], 1e-300):
        raise SimulationError(
            f"energy growth at step {nstep}, t = {row['t']:.6g} s: kinetic+elastic+dissipated"
            f"+damping+contact = {tot:.4g} J/m exceeds the external work {row['external']:.4g} J/m "
            f"by more than {blowup_tol:.0%} (dt = {dt:.4g} s, dt_crit = {dt_crit:.4g} s); "
            f"history written so far is kept")
