"""Sensitivity of the homogenised law to the ceramic's inputs: c, phi, sigma_t against f_t, f_c,
phi and G_f of the ceramic, one at a time, +-20 %.

    [mpirun -n 2] python workflows/sensitivity.py [--mesh meshes/rectangular_95.msh] [--rate 1000]
        [--thetas 0 45 90 150 160 170 280] [--strain-end 1.5e-2] [--step 0.2] [-o out/sensitivity]

Small scene: the committed coarse cell, the ceramic with the compressive Mohr-Coulomb law
(f_c 2.5 GPa, phi 30 deg, docs/compression.md), tension and mixed angles only (biaxial
compression never fails), one rate, stop_drop 0.9. For each of the 9 variants (base, each
input x (1 -+ step)) it runs a sweep (rvehom.sweep.run_sweep, resumable per variant folder)
and fits it (rvehom.fit.analyse_cases, out-of-plane `ignore`). Writes <out>/sensitivity.json
(every fitted parameter {value, ci95}, the normalised sensitivity
S = (p(+) - p(-)) / (2 step p(base)), inputs) and <out>/sensitivity.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import dolfinx_solver  # noqa: F401,E402
from mpi4py import MPI  # noqa: E402

from rvehom import fit  # noqa: E402
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.provenance import atomic_write_text, provenance, write_json  # noqa: E402
from rvehom.study import sweep_cases  # noqa: E402
from rvehom.sweep import parse_scene, run_sweep  # noqa: E402

INPUTS = ("f_t", "f_c", "phi_deg", "G_f")
OUTPUTS = (("c", 1e6, "MPa"), ("phi_deg", 1.0, "deg"), ("sigma_t", 1e6, "MPa"))


def base_ceramic() -> dict:
    """The base ceramic overrides: Table 1 + the compressive law of docs/compression.md."""
    c = MaterialSet().ceramic
    return {"f_t": c.f_t, "f_c": 10 * c.f_t, "phi_deg": 30.0, "G_f": c.G_f}


def variants(step: float) -> list[tuple[str, str | None, float, dict]]:
    base = base_ceramic()
    out = [("base", None, 0.0, dict(base))]
    for k in INPUTS:
        for sgn in (-1, 1):
            out.append((f"{k}_{'minus' if sgn < 0 else 'plus'}", k, sgn * step, {**base, k: base[k] * (1 + sgn * step)}))
    return out


def scene_for(args, ceramic: dict):
    data = {"name": "sensitivity", "mesh": {"file": str(Path(args.mesh).resolve())},
            "materials": {"ceramic": ceramic},
            "load": {"thetas": [float(t) for t in args.thetas], "rates": [float(args.rate)], "bc": "periodic",
                     "strain_end": args.strain_end, "stop_drop": 0.9},
            "output": {"n_output": 200}}
    return parse_scene(data)


def _fmt(p, scale):
    if not p or p.get("value") is None:
        return "n/a"
    ci = p.get("ci95")
    return f"{p['value'] / scale:.4g}" + (f" [{ci[0] / scale:.4g}, {ci[1] / scale:.4g}]" if ci else "")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mesh", default=str(ROOT / "meshes" / "rectangular_95.msh"))
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--thetas", type=float, nargs="+", default=[0, 45, 90, 150, 160, 170, 280])
    p.add_argument("--strain-end", type=float, default=1.5e-2)
    p.add_argument("--step", type=float, default=0.2)
    p.add_argument("--only", nargs="*", default=None, help="variant names to run (default all)")
    p.add_argument("-o", "--out", default="out/sensitivity")
    a = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    out = Path(a.out)
    res, t0 = {}, time.perf_counter()
    for name, key, d, ceramic in variants(a.step):
        if a.only and name not in a.only:
            continue
        t1 = time.perf_counter()
        run_sweep(scene_for(a, ceramic), out / name, ranks_per_case=1, progress=False)
        if comm.rank == 0:
            g = fit.analyse_cases(sweep_cases(out / name))
            ps = g["parameters"] or {}
            res[name] = {"input": key, "delta": d, "ceramic": ceramic, "wall_s": time.perf_counter() - t1,
                         "parameters": {k: ps.get(k) for k, _, _ in OUTPUTS},
                         "refused": (g["law"] or {}).get("refused"), "points": len(g["points"]),
                         "fitted": sum(len(e["cases"]) for e in g["per_rate"].values())}
            print(f"{name}: " + ", ".join(f"{k} {_fmt(res[name]['parameters'][k], s)} {u}" for k, s, u in OUTPUTS)
                  + f" ({res[name]['wall_s']:.0f} s)", flush=True)
    if comm.rank != 0:
        return 0
    sens = {}
    base = res.get("base", {}).get("parameters", {})
    for k in INPUTS:
        lo, hi = res.get(f"{k}_minus"), res.get(f"{k}_plus")
        sens[k] = {}
        for o, _, _ in OUTPUTS:
            vals = [None if r is None or not r["parameters"].get(o) else r["parameters"][o]["value"] for r in (lo, hi)]
            b = (base.get(o) or {}).get("value")
            sens[k][o] = None if None in vals or not b else (vals[1] - vals[0]) / (2 * a.step * b)
    lines = ["| input (x 0.8 / base / x 1.2) | " + " | ".join(f"{o} ({u})" for o, _, u in OUTPUTS) + " |",
             "|---|" + "---|" * len(OUTPUTS)]
    lines.append("| base | " + " | ".join(_fmt(base.get(o), s) for o, s, _ in OUTPUTS) + " |")
    for k in INPUTS:
        for v in ("minus", "plus"):
            r = res.get(f"{k}_{v}")
            if r:
                lines.append(f"| {k} x {1 - a.step if v == 'minus' else 1 + a.step:g} | "
                             + " | ".join(_fmt(r["parameters"].get(o), s) for o, s, _ in OUTPUTS) + " |")
    lines += ["", "Normalised sensitivity S = (p(+) - p(-)) / (2 step p(base)) (1: proportional):", "",
              "| input | " + " | ".join(o for o, _, _ in OUTPUTS) + " |", "|---|" + "---|" * len(OUTPUTS)]
    for k in INPUTS:
        lines.append(f"| {k} | " + " | ".join("n/a" if sens[k][o] is None else f"{sens[k][o]:+.2f}"
                                             for o, _, _ in OUTPUTS) + " |")
    md = "\n".join(lines) + "\n"
    atomic_write_text(out / "sensitivity.md", md)
    write_json(out / "sensitivity.json", {"variants": res, "sensitivity": sens, "wall_s": time.perf_counter() - t0,
                                          "inputs": provenance(vars(a), ranks=comm.size)})
    print(md + f"-> {out}/sensitivity.json, sensitivity.md ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
