"""Is a strength result a material property? Peak found, RVE validity in time, initial slope.

A dynamic cell is a structure: its curve is a material response only when the cell is in
equilibrium before its peak. Measured per result:

* `peak_found`: the loading stress rose, some cell damaged, and it fell by at least
  `MIN_DROP` after its maximum before the run ended (else the "peak" is the last row, or a
  run too short to resolve anything);
* `rve_validity` (explicit runs): the dilatational wave transit time across the cell
  t_tr = max_i L_i / sqrt(C*_ii / rho_mean) (homogenised C*, mean density), the time to the
  peak, their ratio, and the fluctuation kinetic energy over the internal energy at the peak;
  the verdict is `valid` when t_peak >= TRANSITS x t_tr (four round trips of the wave: the
  usual stress-equilibrium rule of dynamic material tests) and K_fluct <= KINETIC_SHARE x
  internal energy at the peak;
* `initial_slope`: the curve's slope before any damage against the implicit C* along the
  loading direction (inertia makes a dynamic cell look stiffer).
"""

from __future__ import annotations

import math

import numpy as np

from .averaging import loading_measure

MIN_DROP = 0.05        # share of the peak the stress must lose after it for a peak to be found
TRANSITS = 8.0         # t_peak / t_transit needed (four round trips)
KINETIC_SHARE = 0.05   # K_fluct / internal energy allowed at the peak
SLOPE_TOL = 0.02       # relative slope difference beyond which the initial slope is flagged


def peak_status(rows: list, direction, peak: dict, min_drop: float = MIN_DROP,
                hint: str = "raise --strain-end / --t-end") -> dict:
    """peak_found and, when not found, why (a sentence ending with hint: what to change)."""
    s = loading_measure(rows, direction)
    damaged = max((r.get("damaged_cells", 0) for r in rows), default=0)
    reason = None
    if len(rows) < 3:
        reason = f"only {len(rows)} output rows"
    elif not np.max(s) > 0:
        reason = "the loading stress never became positive"
    elif damaged == 0:
        reason = f"no cell damaged: the run ended before any failure ({hint})"
    elif peak["at_end"] or peak["post_peak_drop"] < min_drop:
        reason = (f"the stress fell by {100 * peak['post_peak_drop']:.1f} % after its maximum (< "
                  f"{100 * min_drop:g} %): the run ended at or near the peak ({hint})")
    return {"peak_found": reason is None, "peak_note": reason}


def mean_density(materials: dict, cell_tag: np.ndarray, cell_area: np.ndarray, comm) -> float:
    """Area-weighted density of the cell (kg/m^3), over all ranks."""
    m = sum(float(np.sum(cell_area[cell_tag == t])) * mat.rho for t, mat in materials.items())
    a = float(np.sum(cell_area))
    m, a = (comm.allreduce(m), comm.allreduce(a)) if comm.size > 1 else (m, a)
    return m / a


def transit_time(C, rho: float, lengths) -> float:
    """Dilatational wave transit time across the cell, s: max over the axes of L_i / sqrt(C_ii / rho)."""
    C = np.asarray(C, float)
    return max(float(lengths[i]) / math.sqrt(C[i, i] / rho) for i in range(len(lengths)))


def rve_validity(rows: list, peak: dict, C, rho: float, lengths, KE_aff: float) -> dict:
    """The RVE-validity block of an explicit result (SI; thresholds stated)."""
    t_tr = transit_time(C, rho, lengths)
    r = rows[peak["index"]]
    k_fluct = max(float(r["kinetic"]) - KE_aff, 0.0)
    internal = float(r["elastic"]) + float(r["dissipated"])
    ratio = float(peak["t"]) / t_tr
    share = k_fluct / internal if internal > 0 else math.inf
    ok = ratio >= TRANSITS and share <= KINETIC_SHARE
    return {"transit_time_s": t_tr, "time_to_peak_s": float(peak["t"]), "ratio": ratio,
            "kinetic_over_internal_at_peak": share, "verdict": "valid" if ok else "not valid",
            "thresholds": {"ratio_min": TRANSITS, "kinetic_over_internal_max": KINETIC_SHARE},
            "rule": "t_peak >= 8 t_transit (four round trips of the dilatational wave, "
                    "t_transit = max L_i / sqrt(C*_ii / rho_mean)) and K_fluct <= 0.05 (elastic + dissipated)"}


def initial_slope(rows: list, direction, C) -> dict:
    """Slope of the loading stress over the strain magnitude before any damage, against the
    implicit C* along the direction (Pa): d.C.d / |d|^2 with d in Voigt (engineering shear)."""
    d = np.asarray(direction, float)
    nd = 2 if len(d) == 3 else 3                     # normal components of the direction
    pre = [r for r in rows if r.get("damaged_cells", 0) == 0 and r["t"] > 0]
    implicit = float(d @ np.asarray(C, float) @ d) / float(np.dot(d[:nd], d[:nd]) or 1.0)
    if not pre:
        return {"explicit_Pa": None, "implicit_Pa": implicit, "ratio": None, "flag": None}
    r = pre[-1]
    e = math.sqrt(sum(r[f"eps{k}{k}"] ** 2 for k in range(1, nd + 1))) or 1e-300
    slope = float(loading_measure([r], d)[0]) / e
    ratio = slope / implicit
    return {"explicit_Pa": slope, "implicit_Pa": implicit, "ratio": ratio,
            "flag": None if abs(ratio - 1.0) <= SLOPE_TOL else
            f"the dynamic initial slope is {100 * (ratio - 1):+.1f} % off the implicit C*: inertia, not material"}
