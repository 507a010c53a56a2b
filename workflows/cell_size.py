"""How large must an RVE for strength be? 1x1, 2x2, 3x3 tilings of one cell (same mesh repeated,
same vf, periodic): C* per size (the same to round-off) and the strength per size, optionally with
a per-tile random strength (Weibull scatter of the ceramic's f_t) over several seeds.

    [mpirun -n 2] python workflows/cell_size.py [--mesh meshes/rectangular_95.msh] [--tiles 1 2 3]
        [--thetas 0 45] [--rate 100] [--strain-end 1.2e-3] [--stop-drop 0.9]
        [--weibull-m 10 --seeds 0 1 2 3 4 5] [--spread-goal 0.05] [-o out/cell_size]

Each tiling is rvehom.studies.tile_rve(cell, n); the strength runs are rvehom.strength.run_strength
(explicit, smeared damage, crack-band refinement on). Reported per size and angle:
the path peak and the peak major principal stress (the fit's tension strength point), its spread
over sizes, the dissipated energy per unit cell side (D / (n L)) and per unit crack length when the
result measures one (`crack_length`), and the RVE-validity ratio. With --weibull-m every ceramic
tile of the n x n cell gets its own f_t x X (rvehom.laws.scatter; a 1x1 cell of one tile is one
draw), one run per seed: per size the mean, standard deviation, coefficient of variation (the
spread) and range of the strength over the seeds, and the smallest size whose spread is below
--spread-goal (or that it was not reached). Rows are written after every run (--resume skips the
rows already in <out>/cell_size.json with the same inputs). Writes <out>/cell_size.json (+ .md).
The quasi-static path (when present) is the right loading for this study: the explicit rate is an
option here and its inertia grows with the cell (the transit time scales with n).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import dolfinx_solver  # noqa: F401,E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from rvehom import fit, mesh, studies  # noqa: E402
from rvehom.averaging import read_curve  # noqa: E402
from rvehom.elastic import homogenise  # noqa: E402
from rvehom.explicit import ExplicitOptions  # noqa: E402
from rvehom.materials import MaterialSet, ceramic  # noqa: E402
from rvehom.provenance import atomic_write_text, machine_info, provenance, write_json  # noqa: E402
from rvehom.strength import StrengthParams, run_strength  # noqa: E402


def _key(a, n: int, th: float, seed) -> dict:
    """The inputs that define one run (a row is reused by --resume only when they match)."""
    return {"mesh": str(a.mesh), "tiles": n, "theta_deg": th, "rate": "static" if a.static else a.rate,
            "strain_end": a.strain_end,
            "stop_drop": a.stop_drop, "weibull_m": a.weibull_m, "seed": seed}


def summarise(rows: list, tiles, thetas, goal: float) -> dict:
    """Per angle and size over the seeds: n, mean, std (ddof 1), cv = std/mean, min, max (Pa), the
    95 % interval of the mean (t), the mean tile count; the smallest size with cv < goal."""
    from scipy import stats
    out = {}
    for th in thetas:
        per = {}
        for n in tiles:
            v = np.array([r["strength_point_major_Pa"] for r in rows if r["tiles"] == n and r["theta_deg"] == th])
            if not v.size:
                continue
            sd = float(v.std(ddof=1)) if v.size > 1 else None
            half = float(stats.t.ppf(0.975, v.size - 1) * sd / math.sqrt(v.size)) if v.size > 1 else None
            sel = [r for r in rows if r["tiles"] == n and r["theta_deg"] == th]
            tl = [r.get("tile_count") for r in sel]
            wmin = np.array([r["tile_f_t_min_Pa"] for r in sel if r.get("tile_f_t_min_Pa")])
            ratio = np.array([r["strength_point_major_Pa"] / r["tile_f_t_min_Pa"] for r in sel if r.get("tile_f_t_min_Pa")])
            per[str(n)] = {"runs": int(v.size), "mean_Pa": float(v.mean()), "std_Pa": sd,
                           "cv": None if sd is None else sd / float(v.mean()),
                           "min_Pa": float(v.min()), "max_Pa": float(v.max()),
                           "mean_ci95_Pa": None if half is None else [float(v.mean()) - half, float(v.mean()) + half],
                           "tiles_per_cell": tl[0] if tl else None,
                           # weakest link: the strength over the weakest tile's f_t (constant if it holds)
                           "weakest_tile_f_t_mean_Pa": float(wmin.mean()) if wmin.size else None,
                           "strength_over_weakest_tile_mean": float(ratio.mean()) if ratio.size else None,
                           "strength_over_weakest_tile_std": float(ratio.std(ddof=1)) if ratio.size > 1 else None}
        ok = [int(n) for n, d in per.items() if d["cv"] is not None and d["cv"] < goal]
        out[f"{th:g}"] = {"per_size": per, "goal_cv": goal,
                          "smallest_size_below_goal": f"{min(ok)}x{min(ok)}" if ok else None}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mesh", default=str(ROOT / "meshes" / "rectangular_95.msh"))
    p.add_argument("--tiles", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--thetas", type=float, nargs="+", default=[0.0, 45.0])
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--static", action="store_true", help="the quasi-static path (rvehom.static; --rate unused)")
    p.add_argument("--strain-end", type=float, default=1.2e-3)
    p.add_argument("--stop-drop", type=float, default=0.9)
    p.add_argument("--weibull-m", type=float, default=None, help="ceramic f_t Weibull modulus (default: no scatter)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="strength seeds (with --weibull-m)")
    p.add_argument("--spread-goal", type=float, default=0.05, help="cv of the strength over seeds that an RVE must reach")
    p.add_argument("--resume", action="store_true", help="keep the rows of <out>/cell_size.json with the same inputs")
    p.add_argument("--summarise-only", action="store_true",
                   help="no run: summarise the rows of <out>/cell_size.json with the same inputs (implies --resume)")
    p.add_argument("-o", "--out", default="out/cell_size")
    a = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    out = Path(a.out)
    seeds = a.seeds if a.weibull_m is not None else [None]
    cell = mesh.load(a.mesh, comm)
    C1 = None if a.summarise_only else np.asarray(homogenise(cell, MaterialSet()).C)
    old = []
    a.resume = a.resume or a.summarise_only
    if a.resume and (out / "cell_size.json").exists():
        old = json.loads((out / "cell_size.json").read_text()).get("rows", []) if comm.rank == 0 else None
        old = comm.bcast(old, root=0)
    rows, t0 = [], time.perf_counter()
    load0 = os.getloadavg()

    def save():
        if comm.rank == 0:
            write_json(out / "cell_size.json", {"rows": rows, "wall_s": time.perf_counter() - t0,
                                                "load_average_start": load0, "partial": True,
                                                "inputs": provenance(vars(a), ranks=comm.size)})

    for n in a.tiles:
        if a.summarise_only:
            rows += [r for th in a.thetas for seed in seeds for r in old if r.get("key") == _key(a, n, th, seed)]
            continue
        rve = studies.tile_rve(cell, n) if n > 1 else cell
        C = np.asarray(homogenise(rve, MaterialSet()).C)
        dC = float(np.max(np.abs(C - C1)) / np.max(np.abs(C1)))
        for th in a.thetas:
            for seed in seeds:
                key = _key(a, n, th, seed)
                done = [r for r in old if r.get("key") == key]
                if done:
                    rows.append(done[0])
                    continue
                t1, la = time.perf_counter(), os.getloadavg()
                mats = MaterialSet() if a.weibull_m is None else \
                    MaterialSet(ceramic(f_t_weibull_m=a.weibull_m, strength_seed=seed))
                params = StrengthParams(theta_deg=th, rate=a.rate, strain_end=a.strain_end, stop_drop=a.stop_drop,
                                        n_output=200, explicit=ExplicitOptions(bc="periodic"), static=a.static)
                tag = "" if seed is None else f"_m{a.weibull_m:g}_s{seed}"
                csv = out / f"tiles{n}_t{th:g}{tag}.csv"
                sr = run_strength(rve, mats, params, csv)
                r = sr.result
                if comm.rank == 0:
                    cv = read_curve(csv)
                    sp = fit.strength_point(cv, r["direction"])
                    a_major, _, _ = fit.principal_in_plane(cv["sig11"], cv["sig22"], cv["sig12"])
                    L = float(np.sqrt(rve.lengths[0] * rve.lengths[1]))
                    sf = (r.get("strength_field") or {}).get("ceramic")
                    row = {"key": key, "tiles": n, "theta_deg": th, "seed": seed, "weibull_m": a.weibull_m,
                           "cells": r["model"].get("cells") if isinstance(r.get("model"), dict) else None,
                           "C_rel_diff_to_1x1": dC,
                           "path_peak_Pa": float(max(fit.path_measures(cv, r["direction"])[1])),
                           "strength_point_major_Pa": float(a_major[sp["index"]]), "strength_kind": sp["kind"],
                           "reached": sp["reached"], "dissipated_end_J_per_m": r["dissipated_end"],
                           "G_f_per_side": r["dissipated_end"] / L,
                           "G_f_per_crack_length": (r["dissipated_end"] / r["crack_length"]) if r.get("crack_length")
                           else None,
                           "tile_count": None if sf is None else sf["tiles"],
                           "tile_f_t_min_Pa": None if sf is None else sf["f_t_min_Pa"],
                           "tile_f_t_mean_Pa": None if sf is None else sf["f_t_mean_Pa"],
                           "tile_f_t_max_Pa": None if sf is None else sf["f_t_max_Pa"],
                           "strength_field": r.get("strength_field"),
                           "damaged_cells_end": r.get("damaged_cells"),
                           "snapback_cells": (r.get("model") or {}).get("damage", {}).get("n_snapback"),
                           "rve_validity": r.get("rve_validity"), "peak_found": r.get("peak_found"),
                           "wall_s": time.perf_counter() - t1, "load_average_before": la}
                    rows.append(row)
                    fld = "" if sf is None else (f", seed {seed}: tile f_t {sf['f_t_min_Pa'] / 1e6:.0f}-"
                                                 f"{sf['f_t_max_Pa'] / 1e6:.0f} MPa ({sf['tiles']} tiles)")
                    print(f"{n}x{n} theta {th:g}{fld}: strength {row['strength_point_major_Pa'] / 1e6:.2f} MPa "
                          f"({sp['kind']}), D/(nL) {row['G_f_per_side']:.1f} N/m, t_peak/t_transit "
                          f"{(row['rve_validity'] or {}).get('ratio', float('nan')):.3g}, |dC|/|C| {dC:.1e}, "
                          f"{row['wall_s']:.0f} s, load {la[0]:.1f}", flush=True)
                save()
    if comm.rank != 0:
        return 0
    lines = ["| tiles | theta | seed | strength (MPa) | tile f_t min-max (MPa) | D / (n L) (N/m) | t_peak / t_transit "
             "| RVE valid | max abs(C - C_1x1)/max abs(C_1x1) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rv = r["rve_validity"] or {}
        ft = "-" if r.get("tile_f_t_min_Pa") is None else \
            f"{r['tile_f_t_min_Pa'] / 1e6:.0f}-{r['tile_f_t_max_Pa'] / 1e6:.0f}"
        lines.append(f"| {r['tiles']}x{r['tiles']} | {r['theta_deg']:g} | {'-' if r.get('seed') is None else r['seed']} | "
                     f"{r['strength_point_major_Pa'] / 1e6:.2f} | {ft} | "
                     f"{r['G_f_per_side']:.1f} | {rv.get('ratio', float('nan')):.3g} | {rv.get('verdict', '-')} | "
                     f"{r['C_rel_diff_to_1x1']:.1e} |")
    spread = {}
    for th in a.thetas:
        v = np.array([r["strength_point_major_Pa"] for r in rows if r["theta_deg"] == th])
        spread[f"{th:g}"] = float(np.ptp(v) / np.mean(v)) if len(v) > 1 else None
    summary = summarise(rows, a.tiles, a.thetas, a.spread_goal) if a.weibull_m is not None else None
    lines.append("")
    if summary is None:
        lines += [f"theta {k}: strength spread over sizes (max - min)/mean = "
                  f"{'n/a' if v is None else f'{100 * v:.1f} %'}" for k, v in spread.items()]
    else:
        lines += ["| theta | tiles | runs | tiles per cell | mean (MPa) | 95 % CI of the mean (MPa) | std (MPa) | cv | "
                  "min-max (MPa) | weakest tile f_t, mean (MPa) | strength / weakest tile f_t |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for th, sm in summary.items():
            for n, d in sm["per_size"].items():
                ci = "-" if d["mean_ci95_Pa"] is None else \
                    f"{d['mean_ci95_Pa'][0] / 1e6:.1f}-{d['mean_ci95_Pa'][1] / 1e6:.1f}"
                sd = "-" if d["std_Pa"] is None else f"{d['std_Pa'] / 1e6:.2f}"
                cv = "-" if d["cv"] is None else f"{100 * d['cv']:.1f} %"
                lines.append(f"| {th} | {n}x{n} | {d['runs']} | {d['tiles_per_cell']} | {d['mean_Pa'] / 1e6:.2f} | {ci} | "
                             f"{sd} | {cv} | {d['min_Pa'] / 1e6:.1f}-{d['max_Pa'] / 1e6:.1f} | "
                             f"{(d['weakest_tile_f_t_mean_Pa'] or float('nan')) / 1e6:.1f} | "
                             f"{d['strength_over_weakest_tile_mean'] or float('nan'):.3f} +- "
                             f"{d['strength_over_weakest_tile_std'] or float('nan'):.3f} |")
            got = sm["smallest_size_below_goal"]
            lines.append(f"\ntheta {th}: spread (cv) below {100 * a.spread_goal:g} % "
                         + (f"from {got}" if got else f"not reached up to {max(a.tiles)}x{max(a.tiles)}"))
    md = "\n".join(lines) + "\n"
    atomic_write_text(out / "cell_size.md", md)
    write_json(out / "cell_size.json", {"rows": rows, "strength_spread": spread, "scatter_summary": summary,
                                        "wall_s": time.perf_counter() - t0,
                                        "runs_wall_s": float(sum(r["wall_s"] for r in rows)), "load_average_start": load0,
                                        "load_average_end": os.getloadavg(), "machine": machine_info(),
                                        "inputs": provenance(vars(a), ranks=comm.size)})
    print(md + f"-> {out}/cell_size.json ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
