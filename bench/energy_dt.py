"""Whole-run energy balance of the explicit pass against the time-step factors (smeared damage).

    python bench/energy_dt.py                 # the table of docs/explicit.md "Energy over the whole run"
    python bench/energy_dt.py --quick         # the coarse committed mesh only

Each row: one `rvehom.strength.run_strength` on a cell, theta 0, to the default strain end
(2e-3); dt_factor before any damage, dt_factor_damaged after (None: the same factor
throughout). Reports the balance error up to the peak and over the whole run, steps, wall time;
writes bench/energy_dt.json and the "## Energy over the whole run" section of bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parent.parent

CASES = [  # (mesh label, mesh source kwargs, rate 1/s, dt_factor, dt_factor_damaged)
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 100.0, 0.9, None),
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 100.0, 0.7, None),
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 100.0, 0.45, None),
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 100.0, 0.9, 0.5),
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 100.0, 0.9, 0.35),
    ("coarse 95 % (committed)", dict(file=str(ROOT / "meshes" / "rectangular_95.msh")), 10.0, 0.9, 0.5),
    ("coarse 95 % (committed)", dict(file=str(ROOT / "meshes" / "rectangular_95.msh")), 10.0, 0.9, 0.35),
    ("coarse 95 % (committed)", dict(file=str(ROOT / "meshes" / "rectangular_95.msh")), 10.0, 0.9, 0.25),
    ("fine 95 %", dict(config="rectangular", vf=0.95, h_ceramic=2.8e-4), 10.0, 0.9, 0.35),
]


def run(label, src_kw, rate, f, fd, tmp) -> dict:
    """One case: errors, steps, wall time."""
    import warnings

    from rvehom.explicit import ExplicitOptions
    from rvehom.materials import MaterialSet
    from rvehom.source import MeshSource
    from rvehom.strength import StrengthParams, run_strength
    rve = MeshSource(**src_kw).load()
    p = StrengthParams(theta_deg=0.0, rate=rate, explicit=ExplicitOptions(dt_factor=f, dt_factor_damaged=fd))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_strength(rve, MaterialSet(), p, Path(tmp) / "c.csv").result
    return {"mesh": label, "cells": r["model"]["cells"], "rate": rate, "dt_factor": f, "dt_factor_damaged": fd,
            "error_to_peak": r["energy_balance_error"], "error_whole_run": r["energy_balance_error_max"],
            "steps": r["steps"], "wall_s": time.perf_counter() - t0, "peak_sig11_Pa": r["peak"]["sig11"]}


def markdown(rows, machine) -> str:
    """The RESULTS.md section."""
    out = ["## Energy over the whole run", "",
           "`python bench/energy_dt.py` (theta 0, strain end 2e-3, smeared damage; dt_factor before any "
           "damage, dt_factor_damaged after; '-' = the same factor throughout).", "",
           f"Machine: {machine.get('cpu', '?')}, load average {machine.get('load', '?')}.", "",
           "| mesh | cells | rate 1/s | dt_factor | dt_factor_damaged | error to the peak | error over the run | steps | wall s | peak sig11 MPa |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        fd = "-" if r["dt_factor_damaged"] is None else f"{r['dt_factor_damaged']:g}"
        out.append(f"| {r['mesh']} | {r['cells']} | {r['rate']:g} | {r['dt_factor']:g} | {fd} | {r['error_to_peak']:.2e} "
                   f"| {r['error_whole_run']:.2e} | {r['steps']} | {r['wall_s']:.1f} | {r['peak_sig11_Pa'] / 1e6:.2f} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    """Run the cases, write the JSON and the RESULTS.md section."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse mesh rows only")
    ap.add_argument("--no-write", action="store_true", help="print only")
    a = ap.parse_args(argv)
    import os

    from rvehom.provenance import machine_info, write_json
    cases = [c for c in CASES if not a.quick or c[0].startswith("coarse")]
    rows = []
    with TemporaryDirectory() as tmp:
        for c in cases:
            rows.append(run(*c, tmp))
            print(rows[-1], flush=True)
    machine = machine_info()
    machine["load"] = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    text = markdown(rows, machine)
    print(text)
    if not a.no_write:
        write_json(ROOT / "bench" / "energy_dt.json", {"rows": rows, "machine": machine})
        res = ROOT / "bench" / "RESULTS.md"
        s = res.read_text()
        head = "## Energy over the whole run"
        if head in s:
            i = s.index(head)
            j = s.find("\n## ", i + 1)
            s = s[:i] + text + ("" if j < 0 else s[j:])
        else:
            s = s.rstrip() + "\n\n" + text
        res.write_text(s)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
