"""Bench of the layer model (issue 14): homogenised vs resolved layer, errors and speed-up.

    python bench/layer.py [--mesh meshes/rectangular_90.msh] [--out bench/layer.json] [--quick]
                          [--only tension|bending|spall|bending_static] [--element tri|quad]
    python bench/layer.py --fracture tension [bending] [--fracture-size 8 2] [--fracture-out bench/layer_fracture.json]

1. The card, from the same cell and the same law: one periodic RVE strength run (theta = 0,
   uniaxial macro strain along x, refine=False so the cell keeps the law the tiled layer uses)
   at the layer's strain rate: sigma_t = its peak sigma_11 (the Rankine cut-off: sigma_11 is the
   major principal stress there), G_f = dissipated energy at the end / L (L = sqrt(a b), the fit's
   formula). This stands in for a full `rvehom sweep` + `rvehom fit` card (same two numbers; no
   Mohr-Coulomb part: the layer loads here are tension-governed).
2. Tension strips 4x1, 8x2, 16x4 (the same strain rate): static stiffness error (linear solve of
   both models), curve slope, peak load.
3. Three-point bending 8x2 (slow load, light damping: see bending()): errors and the speed-up
   for 2, 4 and 8 homogenised elements per cell side, P1 triangles ("tri") and bilinear
   quadrilaterals with the centre shear strain ("quad"), one resolved run (P1 triangles lock in
   bending: their stiffness error is mostly discretisation; the homogenised law on the tiled
   mesh (static) isolates the homogenisation error; the static stiffness of both coarse meshes
   at 1-32 per cell shows the discretisation share).
4. Spall: a 12x1 plate on rollers (uniaxial strain), pressure pulse 1.5 sigma_t of length 1 and
   4 cells (c T): first-failure time and plane of both models.
5. `--fracture PART ...`: the resolved 8x2 model of that part (the load of the tension 8x2 / the
   bending 8x2 record of --out, so the same runs as the tables) smeared (the baseline, in the same
   invocation) and with discrete fracture (default FractureParams): peak, post-peak, wall time,
   cracked facets, crack length, the energy ledger; written to --fracture-out (parts merged).

Machine load (os.getloadavg) is recorded before and after; every ratio is measured in this run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mpi4py import MPI

from rvehom import elastic, provenance
from rvehom import layer as L
from rvehom import mesh as meshmod
from rvehom.materials import MaterialSet
from rvehom.strength import StrengthParams, run_strength


def card_from_cell(rve, mats, rate):
    """sigma_t and G_f of the cell from one theta = 0 strength run at this strain rate (1/s)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        p = StrengthParams(theta_deg=0.0, rate=rate, strain_end=3e-3, stop_drop=0.9, refine=False, n_output=200)
        run = run_strength(rve, mats, p, csv=str(Path(d) / "c.csv"))
    r = run.result
    Lc = math.sqrt(rve.lengths[0] * rve.lengths[1])
    return {"parameters": {"sigma_t": float(r["peak"]["sig11"]), "G_f": float(r["dissipated_end"]) / Lc,
                           "rho": None},
            "basis": f"theta 0 periodic strength run at {rate:g} 1/s, refine=False; G_f = dissipated_end / "
                     f"sqrt(a b); peak sig22 {r['peak']['sig22']:.4g} Pa; post-peak drop {r['post_peak_drop']:.3f}",
            "wall_s": time.perf_counter() - t0, "energy_balance_error": r["energy_balance_error"]}


KEEP = ("stiffness_static_N_per_m2", "stiffness_curve_N_per_m2", "peak_load_N_per_m", "disp_at_peak_m", "t_at_peak_s",
        "peak_reached", "first_damage", "first_failure", "wall_s", "triangles", "steps", "dt_s", "dt_damaged_s",
        "energy_balance_error", "snapback_reduced_triangles", "gauge_min_Pa", "gauge_max_Pa", "failed_triangles")


def run_one(rve, mats, params, nx, ny, load, model, per_cell=2, hom_mesh="coarse", element="tri"):
    """One model's summary (the KEEP fields)."""
    out = L.run_layer(rve, mats, lambda: params, nx, ny, load, model=model, per_cell=per_cell, hom_mesh=hom_mesh,
                      element=element)
    s = out["summaries"][model]
    return {q: s.get(q) for q in KEEP}


def pair(res, hom, nx, ny, cell, load, per_cell, element="tri"):
    """The comparison record of a resolved and a homogenised summary."""
    return {"nx": nx, "ny": ny, "per_cell": per_cell, "element": element, "load": dataclasses.asdict(load),
            "errors": L.compare(res, hom, (nx * cell[0], ny * cell[1])),
            "speedup": res["wall_s"] / hom["wall_s"], "wall_s": {"resolved": res["wall_s"], "homogenised": hom["wall_s"]},
            "models": {"resolved": res, "homogenised": hom}}


def bending(res, rve, mats, params, arr, cell, st, c_p, quick, elements=("tri", "quad")):
    """Three-point bending 8x2: one resolved run, the homogenised at 2, 4 (, 8) per cell; the
    load point reaches the beam-theory peak in ~24 wave transits after a ramp of 0.3 of that,
    light mass-proportional damping (5 % of critical at the beam's observed oscillation period
    of ~2.4 transits) so that the peak is not set by the ramp's ringing."""
    ca, cb = cell
    nx, ny = 8, 2
    Lx, h = nx * ca, ny * cb
    hm, hl, hr = L.homogenised_model(params, (ca, cb), nx, ny, 8)
    K = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), L.LoadSpec("bending"))
    F_pk = 2.0 * st * h * h / (3.0 * Lx)            # beam theory: sigma = 3 F L / (2 h^2) per unit thickness
    d_pk = F_pk / K
    transit = Lx / c_p
    t_pk = 24.0 * transit
    alpha = 2.0 * 0.05 * 2.0 * math.pi / (2.4 * transit)
    load = L.LoadSpec("bending", rate=d_pk / t_pk, t_end=2.6 * t_pk, ramp=0.3 * t_pk, damping=alpha, n_out=900)
    rs = run_one(rve, mats, params, nx, ny, load, "resolved")
    for el in elements:
        for pc in (2, 4) + (() if quick else (8,)):
            r = pair(rs, run_one(rve, mats, params, nx, ny, load, "homogenised", pc, element=el), nx, ny, (ca, cb),
                     load, pc, el)
            res["bending"].append(r)
            print("bending", el, pc, json.dumps(r["errors"]), r["speedup"], r["wall_s"], flush=True)
    # the discretisation share: static stiffness of the homogenised continuum on finer meshes
    res["bending_static_convergence"] = {}
    for el in elements:
        for pc in (1, 2, 4, 8, 16, 32):
            hm, hl, hr = L.homogenised_model(params, (ca, cb), nx, ny, pc, element=el)
            res["bending_static_convergence"][f"{el}_{pc}"] = L.static_stiffness(hm, L.Operators(hm, hr),
                                                                                 hl.stiffness(), load)
    # the homogenisation error alone: the homogenised law on the tiled mesh (static stiffness)
    rm, rl, rr = L.resolved_model(arr, mats, nx, ny)
    Kr = L.static_stiffness(rm, L.Operators(rm, rr), rl.stiffness(), load)
    hm, hl, hr = L.homogenised_model(params, (ca, cb), nx, ny, mesh=dataclasses.replace(rm, kind="homogenised"))
    Kt = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), load)
    res["bending_tiled_static"] = {"K_resolved": Kr, "K_homogenised_tiled_mesh": Kt, "error": Kt / Kr - 1}
    res["bending_static_convergence"] = {k: {"K": v, "error": v / Kr - 1}
                                         for k, v in res["bending_static_convergence"].items()}
    print("bending tiled static", res["bending_tiled_static"], flush=True)


def bending_static(res, mats, params, arr, cell):
    """Static three-point-bending stiffness of the 8x2 beam: every homogenised element at 1-16 per
    cell against the resolved (tiled) beam: the discretisation share of the bending error."""
    load = L.LoadSpec("bending")
    rm, rl, rr = L.resolved_model(arr, mats, 8, 2)
    Kr = L.static_stiffness(rm, L.Operators(rm, rr), rl.stiffness(), load)
    out = {"K_resolved": Kr}
    for el in L.ELEMENTS:
        for pc in (1, 2, 4, 8, 16):
            hm, hl, hr = L.homogenised_model(params, cell, 8, 2, pc, element=el)
            K = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), load)
            out[f"{el}_{pc}"] = {"K": K, "error": K / Kr - 1, "elements": hm.n_cells}
    res["bending_static_elements"] = out
    print("bending static", {k: round(v["error"], 4) for k, v in out.items() if k != "K_resolved"}, flush=True)


def _post_peak(c):
    """Post-peak measures of a load-displacement curve (dict of arrays)."""
    ip = int(np.argmax(c["load"]))
    pk, dp = float(c["load"][ip]), float(c["disp"][ip])
    d = c["disp"]
    out = {"peak_load_N_per_m": pk, "disp_at_peak_m": dp, "t_at_peak_s": float(c["t"][ip]),
           "load_end_over_peak": float(c["load"][-1] / pk), "disp_end_m": float(d[-1]),
           "min_load_after_peak_over_peak": float(np.min(c["load"][ip:]) / pk)}
    for q in (1.1, 1.25, 1.5):
        j = int(np.searchsorted(d, q * dp))
        out[f"load_at_{q:g}_disp_peak_over_peak"] = float(c["load"][j] / pk) if j < d.size else None
    # disp where the load first falls below half the peak after it
    below = np.flatnonzero(c["load"][ip:] < 0.5 * pk)
    out["disp_at_half_peak_after_m"] = float(d[ip + below[0]]) if below.size else None
    out["W_ext_end_J_per_m"] = float(c["W_ext"][-1])
    out["D_end_J_per_m"] = float(c["D"][-1])
    return out


def bending_load(params, cell, nx, ny, c_p):
    """The bending load of bending() for an nx x ny beam (slow, lightly damped; see there)."""
    ca, cb = cell
    Lx, h = nx * ca, ny * cb
    hm, hl, hr = L.homogenised_model(params, (ca, cb), nx, ny, 8)
    K = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), L.LoadSpec("bending"))
    F_pk = 2.0 * params.sigma_t * h * h / (3.0 * Lx)
    d_pk = F_pk / K
    transit = Lx / c_p
    t_pk = 24.0 * transit
    alpha = 2.0 * 0.05 * 2.0 * math.pi / (2.4 * transit)
    return L.LoadSpec("bending", rate=d_pk / t_pk, t_end=2.6 * t_pk, ramp=0.3 * t_pk, damping=alpha, n_out=900)


def fracture_part(part, ref, rve, mats, baseline=True, size=(8, 2)):
    """The resolved 8x2 model of one part, smeared vs fractured (see the module docstring, 5);
    baseline=False: the fractured run only, compared with the smeared record of the --out file
    (peak, first failure: the curves are deterministic; its wall time is of another run)."""
    from rvehom.crack.hook import FractureParams
    nx, ny = size
    arr = L.rve_arrays(rve)
    recs = [r for r in ref[part] if r["nx"] == nx and r["ny"] == ny]
    if recs:
        load = L.LoadSpec(**recs[0]["load"])
    elif part == "bending":
        # the bending() load for this beam, from the --out file's card and C*
        params = L.params_from_card(ref["card"], np.asarray(ref["C_star_Pa"]), L.mean_density(arr, mats))
        load = bending_load(params, arr[4], nx, ny, ref["c_p_m_per_s"])
    else:
        raise SystemExit(f"no {part} {nx}x{ny} record in the --out file: run bench/layer.py --only {part} first")
    m, law, rho = L.resolved_model(arr, mats, nx, ny)
    out = {"part": part, "nx": nx, "ny": ny, "load": dataclasses.asdict(load), "triangles": m.n_cells,
           "load_avg_before": list(os.getloadavg())}
    runs = {}
    todo = (("smeared", None), ("fractured", FractureParams())) if baseline else (("fractured", FractureParams()),)
    if baseline == "only":
        todo = (("smeared", None),)
    if not baseline and recs:
        rs = recs[0]["models"]["resolved"]
        out["smeared"] = {"from": "the resolved record of the --out file (another run: wall time not comparable)",
                          **{k: rs.get(k) for k in ("peak_load_N_per_m", "disp_at_peak_m", "t_at_peak_s", "wall_s",
                                                    "steps", "first_failure", "first_damage", "energy_balance_error",
                                                    "failed_triangles")}}
    for name, fr in todo:
        r = L.run_model(m, law, rho, load, fracture=fr,
                        progress=lambda msg: print(msg, flush=True))
        runs[name] = r
        rec = {"wall_s": r.wall_s, "steps": r.steps, "energy_balance_error": r.info["energy_balance_error"],
               "first_damage": r.first_damage, "first_failure": r.first_failure,
               "failed_triangles": int(np.count_nonzero(r.failed)), **_post_peak(r.curves)}
        if r.fracture is not None:
            rec["fracture"] = {k: v for k, v in r.fracture.items() if k not in ("final", "event_log")}
            rec["fracture"]["first_events"] = r.fracture["event_log"][:5]
            c = r.curves
            rec["ledger_end_J_per_m"] = {k: float(c[k][-1]) for k in ("W_ext", "W_int", "E_kin", "D", "D_visc",
                                                                       "W_contact", "contact_stored",
                                                                       "contact_dissipated")}
        out[name] = rec
        print(part, name, json.dumps({k: v for k, v in rec.items() if k not in ("fracture",)}), flush=True)
    if "fractured" not in runs:
        out["load_avg_after"] = list(os.getloadavg())
        return out
    ev = runs["fractured"].fracture["event_log"]
    t1 = ev[0]["t"] if ev else np.inf
    out["first_insertion_t_s"] = None if not ev else t1
    if baseline:
        a, b = runs["smeared"].curves, runs["fractured"].curves
        sel = a["t"] <= t1
        out["max_rel_diff_before_first_insertion"] = float(max(
            np.max(np.abs(a[k][sel] - b[k][sel])) / max(np.max(np.abs(a[k])), 1e-300) for k in a))
        out["wall_ratio_fractured_over_smeared"] = out["fractured"]["wall_s"] / out["smeared"]["wall_s"]
    if "smeared" in out:
        out["peak_change"] = out["fractured"]["peak_load_N_per_m"] / out["smeared"]["peak_load_N_per_m"] - 1
    out["load_avg_after"] = list(os.getloadavg())
    return out


def main_fracture(a):
    """bench/layer.py --fracture PART ...: the fracture rows, merged into --fracture-out."""
    t_all = time.perf_counter()
    ref = json.loads(Path(a.out).read_text())
    rve = meshmod.load(a.mesh, comm=MPI.COMM_SELF)
    mats = MaterialSet()
    fo = Path(a.fracture_out)
    res = json.loads(fo.read_text()) if fo.is_file() else {"parts": {}}
    size = tuple(a.fracture_size)
    for part in a.fracture:
        key = part if size == (8, 2) else f"{part}_{size[0]}x{size[1]}"
        base = "only" if a.smeared_only else not a.no_baseline
        res["parts"][key] = fracture_part(part, ref, rve, mats, baseline=base, size=size)
        res["machine"] = provenance.machine_info()
        res["inputs"] = provenance.provenance({"mesh": a.mesh, "mesh_sha256": rve.sha256, "loads_from": a.out,
                                               "parts": a.fracture, "materials": mats.to_dict()})
        provenance.write_json(fo, res)
    print("wrote", fo, "in", f"{time.perf_counter() - t_all:.0f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "rectangular_90.msh"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "layer.json"))
    ap.add_argument("--strain-rate", type=float, default=2.0, help="layer and card strain rate (1/s)")
    ap.add_argument("--quick", action="store_true", help="skip 16x4 and the 8-per-cell bending")
    ap.add_argument("--element", choices=L.ELEMENTS, default="tri",
                    help="homogenised element of the tension and spall parts (bending runs tri and quad)")
    ap.add_argument("--only", choices=("tension", "bending", "spall", "bending_static"), default=None,
                    help="run one part and replace it in an existing --out file (the others are kept)")
    ap.add_argument("--fracture", nargs="+", choices=("tension", "bending"), default=None,
                    help="only the discrete-fracture rows of these parts (resolved 8x2, smeared vs fractured)")
    ap.add_argument("--fracture-out", default=str(ROOT / "bench" / "layer_fracture.json"))
    ap.add_argument("--fracture-size", nargs=2, type=int, default=(8, 2), metavar=("NX", "NY"),
                    help="with --fracture: the layer size (default 8 2; bending at another size: the bending() load)")
    ap.add_argument("--smeared-only", action="store_true",
                    help="with --fracture: the smeared baseline only (to run beside a --no-baseline run)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="with --fracture: no smeared run, compare with the --out file's resolved record")
    a = ap.parse_args()
    if a.fracture:
        return main_fracture(a)
    load0 = os.getloadavg()
    t_all = time.perf_counter()
    rve = meshmod.load(a.mesh, comm=MPI.COMM_SELF)
    mats = MaterialSet()
    arr = L.rve_arrays(rve)
    ca, cb = arr[4]
    er = elastic.homogenise(rve, mats)
    card = card_from_cell(rve, mats, a.strain_rate)
    print("card", card, flush=True)
    params = L.params_from_card(card, er.C, L.mean_density(arr, mats))
    rho = params.rho
    c_p = math.sqrt(max(er.C[0, 0], er.C[1, 1]) / rho)
    res = {"card": card, "C_star_Pa": np.asarray(er.C).tolist(), "c_p_m_per_s": c_p, "tension": [], "bending": [],
           "spall": []}
    st = card["parameters"]["sigma_t"]
    # ---- tension
    sizes = [(4, 1), (8, 2)] + ([] if a.quick else [(16, 4)])
    if a.only not in (None, "tension"):
        sizes = []
    for nx, ny in sizes:
        Lx = nx * ca
        # peak displacement estimate from the homogenised static stiffness
        hm, hl, hr = L.homogenised_model(params, (ca, cb), nx, ny, 2)
        K = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), L.LoadSpec("tension"))
        d_pk = st * ny * cb / K
        v = a.strain_rate * Lx
        t_pk = d_pk / v
        load = L.LoadSpec("tension", rate=v, t_end=1.6 * t_pk + 0.1 * t_pk, ramp=0.2 * t_pk, n_out=600)
        rs = run_one(rve, mats, params, nx, ny, load, "resolved")
        r = pair(rs, run_one(rve, mats, params, nx, ny, load, "homogenised", 2, element=a.element), nx, ny, (ca, cb),
                 load, 2, a.element)
        r["transits_to_peak_estimate"] = t_pk * c_p / Lx
        res["tension"].append(r)
        print("tension", nx, ny, json.dumps(r["errors"]), r["speedup"], r["wall_s"], flush=True)
    # ---- bending 8x2
    if a.only in (None, "bending"):
        bending(res, rve, mats, params, arr, (ca, cb), st, c_p, a.quick)
    if a.only in (None, "bending_static"):
        bending_static(res, mats, params, arr, (ca, cb))
    # ---- spall
    nx, ny = 12, 1
    Lx = nx * ca
    for cells in ((1.0, 4.0) if a.only in (None, "spall") else ()):
        T = cells * ca / c_p
        load = L.LoadSpec("impulse", pressure=1.5 * st, duration=T, t_end=(2.0 * Lx) / c_p + T, n_out=800)
        rs = run_one(rve, mats, params, nx, ny, load, "resolved")
        r = pair(rs, run_one(rve, mats, params, nx, ny, load, "homogenised", 4, element=a.element), nx, ny, (ca, cb),
                 load, 4, a.element)
        r["pulse_cells"] = cells
        r["pulse_length_m"] = c_p * T
        res["spall"].append(r)
        ff = {k: r["models"][k]["first_failure"] for k in r["models"]}
        print("spall", cells, json.dumps(ff), r["speedup"], flush=True)
    res["machine"] = provenance.machine_info()
    res["load_avg_before"] = list(load0)
    res["load_avg_after"] = list(os.getloadavg())
    res["total_s"] = time.perf_counter() - t_all
    res["inputs"] = provenance.provenance({"mesh": a.mesh, "mesh_sha256": rve.sha256, "strain_rate": a.strain_rate,
                                           "quick": a.quick, "element": a.element,
                                           "materials": mats.to_dict()})
    if a.only is not None and Path(a.out).is_file():
        old = json.loads(Path(a.out).read_text())
        parts = {"tension": ("tension",), "bending": ("bending", "bending_tiled_static", "bending_static_convergence"),
                 "spall": ("spall",), "bending_static": ("bending_static_elements",)}[a.only]
        keep = {k: v for k, v in old.items() if k not in parts}
        res = {**keep, **{k: res[k] for k in parts}, "reruns": [*old.get("reruns", []), {
            "part": a.only, "inputs": res["inputs"], "load_avg_before": res["load_avg_before"],
            "load_avg_after": res["load_avg_after"], "total_s": res["total_s"]}]}
    provenance.write_json(a.out, res)
    print("wrote", a.out, "in", f"{time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
