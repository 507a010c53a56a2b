"""Regenerate the committed coarse unit-cell meshes and print their measured summary.

    python workflows/make_meshes.py [--outdir meshes] [--json out/meshes_summary.json]
                                    [--only rectangular_95,...]

Each mesh is built with the same coarse settings (polymer h = strip/2, so strips still
have two elements across; grading 1.0; ceramic up to side/10), re-read and checked
(VF, periodicity, quality). The Markdown table goes to stdout and into meshes/README.md
when the output folder is meshes/.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rvehom import geometry
from rvehom.provenance import atomic_write_text, provenance, write_json

ROOT = Path(__file__).resolve().parent.parent
SIDE = geometry.SIDE
#: name -> (config, vf)
MESHES = {f"{c}_{p}": (c, p / 100) for c in ("rectangular", "diamond", "hexagonal", "laminate")
          for p in (90, 95, 99)}
MESHES["pellets_70"] = ("pellets", 0.70)


def coarse_options(config: str, vf: float) -> dict:
    """The coarse settings of the committed meshes (m, -)."""
    lay = geometry.layout(config, vf)
    return {"h": lay.strip / 2, "h_ceramic": SIDE / 10, "grading": 1.0, "seed": 0}


def make_all(outdir: Path, only: list[str] | None = None) -> list[dict]:
    """Build every committed mesh into outdir; return their summaries."""
    out = []
    for name, (config, vf) in MESHES.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        s = geometry.build(config, vf, outdir / f"{name}.msh", **coarse_options(config, vf))
        s["name"], s["seconds"] = name, time.perf_counter() - t0
        out.append(s)
        print(f"built {name}: {s['cells']} cells in {s['seconds']:.1f} s", file=sys.stderr)
    return out


def table(rows: list[dict]) -> str:
    """Markdown table of the measured mesh properties."""
    head = ("| mesh | cell a x b (mm) | nodes | cells | measured vf | rel. error | periodic "
            "mismatch (m) | min angle (deg) | strip (mm) | h (mm) | 1-element spots | size (kB) |")
    lines = [head, "|" + "---|" * 12]
    for s in rows:
        lines.append(
            f"| {s['name']} | {1e3 * s['lengths'][0]:.2f} x {1e3 * s['lengths'][1]:.2f} | "
            f"{s['nodes']} | {s['cells']} | {s['vf']:.6f} | {s['vf_rel_error']:.1e} | "
            f"{s['periodic_mismatch']:.1e} | {s['min_angle_deg']:.1f} | {1e3 * s['strip']:.3f} | "
            f"{1e3 * s['h']:.3f} | {s['strip_spanning_edges']} | {s['bytes'] / 1e3:.0f} |")
    return "\n".join(lines)


README = """# Committed unit-cell meshes

Small, coarse periodic RVE meshes for tests and demos (gmsh .msh 4.1, linear triangles,
metres). Tags: physical surfaces 1 `ceramic`, 2 `polymer`; curves 11 left, 12 right,
13 bottom, 14 top. Name: `<config>_<VF%>.msh`.

Regenerate them with `python workflows/make_meshes.py` (or `make meshes`); settings:
polymer h = strip width / 2, grading 1.0, ceramic size up to side/10 (coarser than the
`rvehom mesh` defaults; for studies build meshes with `rvehom mesh` or
`rvehom.mesh.from_config`). Measured by that script:

{table}
"""


def main(argv=None) -> int:
    """Build, print the table, write the JSON summary (and meshes/README.md)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--outdir", default=str(ROOT / "meshes"))
    p.add_argument("--json", default=str(ROOT / "out" / "meshes_summary.json"))
    p.add_argument("--only", default=None, help="comma-separated names, e.g. rectangular_95")
    a = p.parse_args(argv)
    outdir = Path(a.outdir)
    rows = make_all(outdir, a.only.split(",") if a.only else None)
    text = table(rows)
    print(text)
    write_json(a.json, {"inputs": provenance({"meshes": {r["name"]: {
        "config": r["config"], "vf": r["vf_requested"],
        "options": coarse_options(r["config"], r["vf_requested"]),
        "mesh": r["path"], "mesh_sha256": r["sha256"]} for r in rows}}),
        "summaries": rows})
    if outdir.resolve() == (ROOT / "meshes").resolve() and not a.only:
        atomic_write_text(outdir / "README.md", README.format(table=text))
        total = sum(f.stat().st_size for f in outdir.glob("*.msh"))
        print(f"\nmeshes/: {len(list(outdir.glob('*.msh')))} files, {total / 1e6:.2f} MB",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
