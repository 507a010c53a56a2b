"""How good the `rvehom run --dry-run` estimates of an unbuilt cell are: cells and explicit step.

    python bench/study_estimates.py [--json out.json]

Builds each configuration below with gmsh (default sizes unless given) in a temporary folder
and compares gmsh's cell count and the lumped-mass element-bound step of the built mesh
(rvehom.study.element_bound_dt) with the estimates made before meshing
(rvehom.study.size_field_estimate). The constants CELL_GROWTH and DT_OVER_H of rvehom/study.py
come from this table. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CELLS = [("rectangular", 0.90, {}), ("rectangular", 0.95, {}), ("rectangular", 0.99, {}), ("diamond", 0.95, {}),
         ("hexagonal", 0.90, {}), ("laminate", 0.95, {}), ("pellets", 0.70, {}),
         ("rectangular", 0.95, {"h_ceramic": 2.8e-4}), ("rectangular", 0.95, {"h": 1e-4})]


def main(argv=None) -> int:
    """Build, count, compare; print the table."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    from rvehom import geometry, study
    from rvehom.materials import MaterialSet
    from rvehom.source import MeshSource
    mats = MaterialSet()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for i, (cfg, vf, kw) in enumerate(CELLS):
            src = MeshSource(config=cfg, vf=vf, **kw)
            est_cells, est_dt, _ = study.size_field_estimate(src, mats)
            path = Path(d) / f"c{i}.msh"
            geometry.build(cfg, vf, path, **kw)
            cells, dt = study.element_bound_dt(path, mats)
            rows.append({"config": cfg, "vf": vf, "options": kw, "cells": cells, "cells_estimate": est_cells,
                         "growth": cells / (est_cells / study.CELL_GROWTH), "dt_element_s": dt, "dt_estimate_s": est_dt,
                         "dt_over_h": dt * study.DT_OVER_H / est_dt})
    lines = ["| cell | gmsh cells | estimate | gmsh / size-field count | element-bound dt (s) | estimate (s) | "
             "dt c_p / h |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        opts = ", ".join(f"{k} {v:g}" for k, v in r["options"].items())
        lines.append(f"| {r['config']} {r['vf']:g}{' (' + opts + ')' if opts else ''} | {r['cells']} | "
                     f"{r['cells_estimate']} | {r['growth']:.2f} | {r['dt_element_s']:.3g} | "
                     f"{r['dt_estimate_s']:.3g} | {r['dt_over_h']:.2f} |")
    ratios = [r["cells_estimate"] / r["cells"] for r in rows]
    lines += ["", f"estimate / gmsh cells: {min(ratios):.2f}-{max(ratios):.2f} "
              f"(CELL_GROWTH = {study.CELL_GROWTH}, DT_OVER_H = {study.DT_OVER_H})"]
    print("\n".join(lines))
    if a.json:
        from rvehom.provenance import machine_info, provenance, write_json
        write_json(a.json, {"rows": rows, "machine": machine_info(), "inputs": provenance({"cells": CELLS})})
    return 0 if all(math.isfinite(x) for x in ratios) else 1


if __name__ == "__main__":
    sys.exit(main())
