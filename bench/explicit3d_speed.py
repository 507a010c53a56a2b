"""3D explicit step speed beside the 2D one: cell-updates/s per core of the numpy path (and of the
compiled 2D kernel) on structured boxes of about the same cell count, one rank.

    python bench/explicit3d_speed.py                  # 20k and 80k cells, writes bench/explicit3d_speed.json
    python bench/explicit3d_speed.py --cells 20000    # one size
    python bench/explicit3d_speed.py --write-results  # also the "## Explicit 3D" section of bench/RESULTS.md

Each row: a uniform ceramic cell (law evaluated on every cell, below f_t; a structured box, and
the committed unstructured meshes/3d/hexagonal_3d_80.msh) stepped `steps`
times after a warm-up; the fastest of `repeat` chunks. The machine may be shared: the load
average is recorded.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
L = 0.0204


def measure(dim: int, cells: int, kernel: str, steps: int = 50, repeat: int = 3, mesh_file=None) -> dict:
    """Per-step time (s) and cell-updates/s of a box with about `cells` cells (or of mesh_file)."""
    import numpy as np

    from rvehom.explicit import ExplicitOptions, ExplicitRVE
    from rvehom.loading import StrainPath
    from rvehom.materials import ceramic
    from rvehom.periodic import box_rve
    if mesh_file is not None:
        from rvehom import mesh
        rve = mesh.load(mesh_file)
    elif dim == 2:
        n = max(2, round((cells / 2) ** 0.5))
        rve = box_rve((n, n), (L, L))
    else:
        n = max(2, round((cells / 6) ** (1 / 3)))
        rve = box_rve((n, n, n), (L, L, L))
    mat = ceramic(G_f_given=4000.0)
    path = StrainPath(30, 1.0, dim=dim)
    m = ExplicitRVE(rve, {1: mat, 2: mat}, path, ExplicitOptions(kernel=kernel))
    m.step(5)
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        m.step(steps)
        best = min(best, (time.perf_counter() - t) / steps)
    nc = m.comm.allreduce(m.nc)
    name = m.info()["kernel"]        # 3D: "compiled-3d" (rvehom.gather3d) or "numpy"
    return {"dim": dim, "cells": nc, "kernel": name, "per_step_s": best, "cell_updates_per_s": nc / best,
            "mesh": str(Path(mesh_file).relative_to(ROOT)) if mesh_file is not None else "structured box"}


def markdown(rows, machine) -> str:
    """The RESULTS.md section."""
    out = ["## Explicit 3D", "", "`python bench/explicit3d_speed.py --write-results` (structured boxes, uniform ceramic, "
           "law evaluated on every cell below f_t, one rank, fastest of 3 chunks of 50 steps).", "",
           f"Machine: {machine.get('cpu', '?')}, load average {machine.get('load', '?')} (shared: indicative).", "",
           "| dim | mesh | cells | kernel | ms/step | cell-updates/s |", "|---:|---|---:|---|---:|---:|"]
    for r in rows:
        out.append(f"| {r['dim']} | {r.get('mesh', 'structured box')} | {r['cells']} | {r['kernel']} | "
                   f"{1e3 * r['per_step_s']:.3f} | {r['cell_updates_per_s']:.3g} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    """Measure and write the JSON (and the RESULTS.md section)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, nargs="+", default=[20000, 80000])
    ap.add_argument("--write-results", action="store_true")
    a = ap.parse_args(argv)
    from rvehom.provenance import machine_info, write_json
    rows = []
    for nc in a.cells:
        for dim, kernel in ((2, "numpy"), (2, "compiled"), (3, "numpy"), (3, "compiled")):
            rows.append(measure(dim, nc, kernel))
            print(rows[-1], flush=True)
    for kernel in ("numpy", "compiled"):      # an unstructured 3D mesh: 36 non-zeros per cell and operator
        rows.append(measure(3, 0, kernel, mesh_file=ROOT / "meshes" / "3d" / "hexagonal_3d_80.msh"))
        print(rows[-1], flush=True)
    machine = machine_info()
    machine["load"] = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    write_json(ROOT / "bench" / "explicit3d_speed.json", {"rows": rows, "machine": machine})
    text = markdown(rows, machine)
    print(text)
    if a.write_results:
        res = ROOT / "bench" / "RESULTS.md"
        s = res.read_text()
        head = "## Explicit 3D"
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
