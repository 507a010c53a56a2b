"""Regenerate the committed coarse 3D unit-cell meshes (meshes/3d/) and print their summary.

    python workflows/make_meshes3d.py [--outdir meshes/3d] [--only rectangular_3d_80,...]

Coarse settings (below the `rvehom mesh --dim 3` defaults, so each file stays < 1 MB):
joint cells at vf 0.80 with h = joint (one element across the joint, stated in the table),
ceramic up to side/5; the 2D rectangular_90 cell extruded over 2 layers. (A pellets cell that
meets its VF tolerance is > 2 MB: tests build it on the fly.) Each file is re-read and checked (VF, periodic mismatch). The Markdown table
goes to stdout and into meshes/3d/README.md when the output folder is meshes/3d.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rvehom import geometry3d
from rvehom.geometry import SIDE
from rvehom.provenance import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
#: name -> (config, vf, build3d options)
MESHES = {f"{c}_3d_80": (c, 0.80, {}) for c in ("laminate", "rectangular", "hexagonal")}


def options(config: str, vf: float, extra: dict) -> dict:
    """The coarse build3d options of a committed mesh (m)."""
    joint = geometry3d.layout3d(config, vf).joint
    return {"h": joint, "h_ceramic": SIDE / 5, **extra}


def build_all(outdir: Path, only: list[str] | None) -> list[dict]:
    """Build every committed 3D mesh (and the extruded 2D cell) into outdir; summaries."""
    rows = []
    for name, (config, vf, extra) in MESHES.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        s = geometry3d.build3d(config, vf, outdir / f"{name}.msh", **options(config, vf, extra))
        rows.append(dict(s, name=name, seconds=time.perf_counter() - t0))
    if not only or "rectangular_90_extruded" in only:
        t0 = time.perf_counter()
        s = geometry3d.extrude_msh(ROOT / "meshes" / "rectangular_90.msh",
                                   outdir / "rectangular_90_extruded.msh", layers=2)
        rows.append(dict(s, name="rectangular_90_extruded", seconds=time.perf_counter() - t0, h=None))
    for s in rows:
        print(f"built {s['name']}: {s['cells']} tetrahedra in {s['seconds']:.1f} s", file=sys.stderr)
    return rows


def table(rows: list[dict]) -> str:
    """Markdown table of the measured 3D mesh properties."""
    lines = ["| mesh | cell (mm) | nodes | tetrahedra | measured vf | rel. error | periodic mismatch (m) "
             "| min dihedral (deg) | joint (mm) | h (mm) | size (kB) |", "|" + "---|" * 11]
    for s in rows:
        cell = " x ".join(f"{1e3 * v:.2f}" for v in s["lengths"])
        joint = "-" if s.get("joint") is None else f"{1e3 * s['joint']:.3f}"
        h = "-" if s.get("h") is None else f"{1e3 * s['h']:.3f}"
        lines.append(f"| {s['name']} | {cell} | {s['nodes']} | {s['cells']} | {s['vf']:.6f} | "
                     f"{s['vf_rel_error']:.1e} | {s['periodic_mismatch']:.1e} | {s['min_angle_deg']:.1f} | "
                     f"{joint} | {h} | {s['bytes'] / 1e3:.0f} |")
    return "\n".join(lines)


README = """# Committed 3D unit-cell meshes

Coarse periodic 3D cells for tests and examples (gmsh .msh 4.1, linear tetrahedra, metres).
Tags: physical volumes 1 `ceramic`, 2 `polymer`; surfaces 11 x-, 12 x+, 13 y-, 14 y+,
15 z-, 16 z+. They sit in their own folder so that the 2D tests, which read every
`meshes/*.msh`, do not see them.

Regenerate them with `python workflows/make_meshes3d.py`: joint cells at vf 0.80 with
h = joint width (one element across the joints: too coarse for studies), ceramic up to
side/5; `rectangular_90_extruded` is the committed 2D
`rectangular_90` cell extruded over two element layers (periodic in z). For studies build
meshes with `rvehom mesh CONFIG --dim 3`. Measured by that script:

{table}
"""


def main(argv=None) -> int:
    """Build, print the table and (for meshes/3d) write its README."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--outdir", default=str(ROOT / "meshes" / "3d"))
    p.add_argument("--only", default=None, help="comma-separated names, e.g. rectangular_3d_80")
    a = p.parse_args(argv)
    outdir = Path(a.outdir)
    rows = build_all(outdir, a.only.split(",") if a.only else None)
    text = table(rows)
    print(text)
    if outdir.resolve() == (ROOT / "meshes" / "3d").resolve() and not a.only:
        atomic_write_text(outdir / "README.md", README.format(table=text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
