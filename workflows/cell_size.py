"""How large must an RVE for strength be? 1x1, 2x2, 3x3 tilings of one cell (same mesh repeated,
same vf, periodic): C* per size (the same to round-off) and the strength per size.

    [mpirun -n 2] python workflows/cell_size.py [--mesh meshes/rectangular_95.msh] [--tiles 1 2 3]
        [--thetas 0 45] [--rate 100] [--strain-end 1.2e-3] [-o out/cell_size]

Each tiling is rvehom.studies.tile_rve(cell, n); the strength runs are rvehom.strength.run_strength
(explicit, smeared damage, stop_drop 0.9, crack-band refinement on). Reported per size and angle:
the path peak and the peak major principal stress (the fit's tension strength point), its spread
over sizes, the dissipated energy per unit cell side (D / (n L)) and per unit crack length when the
result measures one (`crack_length`), and the RVE-validity ratio. Writes <out>/cell_size.json (+ .md).
The quasi-static path (when present) is the right loading for this study: the explicit rate is an
option here and its inertia grows with the cell (the transit time scales with n).
"""

from __future__ import annotations

import argparse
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
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.provenance import atomic_write_text, provenance, write_json  # noqa: E402
from rvehom.strength import StrengthParams, run_strength  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mesh", default=str(ROOT / "meshes" / "rectangular_95.msh"))
    p.add_argument("--tiles", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--thetas", type=float, nargs="+", default=[0.0, 45.0])
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--strain-end", type=float, default=1.2e-3)
    p.add_argument("-o", "--out", default="out/cell_size")
    a = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    out = Path(a.out)
    mats = MaterialSet()
    cell = mesh.load(a.mesh, comm)
    C1 = np.asarray(homogenise(cell, mats).C)
    rows, t0 = [], time.perf_counter()
    for n in a.tiles:
        rve = studies.tile_rve(cell, n) if n > 1 else cell
        C = np.asarray(homogenise(rve, mats).C)
        dC = float(np.max(np.abs(C - C1)) / np.max(np.abs(C1)))
        for th in a.thetas:
            t1 = time.perf_counter()
            params = StrengthParams(theta_deg=th, rate=a.rate, strain_end=a.strain_end, stop_drop=0.9, n_output=200,
                                    explicit=ExplicitOptions(bc="periodic"))
            csv = out / f"tiles{n}_t{th:g}.csv"
            sr = run_strength(rve, mats, params, csv)
            r = sr.result
            if comm.rank == 0:
                cv = read_curve(csv)
                sp = fit.strength_point(cv, r["direction"])
                a_major, _, _ = fit.principal_in_plane(cv["sig11"], cv["sig22"], cv["sig12"])
                L = float(np.sqrt(rve.lengths[0] * rve.lengths[1]))
                row = {"tiles": n, "theta_deg": th, "cells": r["model"].get("cells") if isinstance(r.get("model"), dict)
                       else None, "C_rel_diff_to_1x1": dC, "path_peak_Pa": float(max(fit.path_measures(cv, r["direction"])[1])),
                       "strength_point_major_Pa": float(a_major[sp["index"]]), "strength_kind": sp["kind"],
                       "reached": sp["reached"], "dissipated_end_J_per_m": r["dissipated_end"],
                       "G_f_per_side": r["dissipated_end"] / L,
                       "G_f_per_crack_length": (r["dissipated_end"] / r["crack_length"]) if r.get("crack_length") else None,
                       "rve_validity": r.get("rve_validity"), "peak_found": r.get("peak_found"),
                       "wall_s": time.perf_counter() - t1}
                rows.append(row)
                print(f"{n}x{n} theta {th:g}: strength {row['strength_point_major_Pa'] / 1e6:.2f} MPa ({sp['kind']}), "
                      f"D/(nL) {row['G_f_per_side']:.1f} N/m, t_peak/t_transit "
                      f"{(row['rve_validity'] or {}).get('ratio', float('nan')):.3g}, |dC|/|C| {dC:.1e}, "
                      f"{row['wall_s']:.0f} s", flush=True)
    if comm.rank != 0:
        return 0
    lines = ["| tiles | theta | strength (MPa) | D / (n L) (N/m) | t_peak / t_transit | RVE valid | max abs(C - C_1x1)/max abs(C_1x1) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        rv = r["rve_validity"] or {}
        lines.append(f"| {r['tiles']}x{r['tiles']} | {r['theta_deg']:g} | {r['strength_point_major_Pa'] / 1e6:.2f} | "
                     f"{r['G_f_per_side']:.1f} | {rv.get('ratio', float('nan')):.3g} | {rv.get('verdict', '-')} | "
                     f"{r['C_rel_diff_to_1x1']:.1e} |")
    spread = {}
    for th in a.thetas:
        v = np.array([r["strength_point_major_Pa"] for r in rows if r["theta_deg"] == th])
        spread[f"{th:g}"] = float(np.ptp(v) / np.mean(v)) if len(v) > 1 else None
    lines.append("")
    lines += [f"theta {k}: strength spread over sizes (max - min)/mean = "
              f"{'n/a' if v is None else f'{100 * v:.1f} %'}" for k, v in spread.items()]
    md = "\n".join(lines) + "\n"
    atomic_write_text(out / "cell_size.md", md)
    write_json(out / "cell_size.json", {"rows": rows, "strength_spread": spread, "wall_s": time.perf_counter() - t0,
                                        "inputs": provenance(vars(a), ranks=comm.size)})
    print(md + f"-> {out}/cell_size.json ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
