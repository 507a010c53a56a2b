"""`rvehom mesh`: build a periodic unit-cell mesh, or check any .msh against the tag contract.

    rvehom mesh CONFIG --vf 0.95 [--side 0.0204] [--h H] [--h-ceramic HC] [--tiles N]
                [--seed S] -o meshes/NAME.msh [--json S.json]
    rvehom mesh CONFIG --dim 3 --vf 0.9 [--height C] [...]   (3D cell of tetrahedra)
    rvehom mesh --check FILE.msh [--json S.json]      (2D or 3D; also under mpirun -n N)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .options import add_common_outputs


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `rvehom mesh` (lengths in m)."""
    from ..geometry import CONFIGS, SIDE
    p.add_argument("config", nargs="?", help="configuration: " + ", ".join(CONFIGS))
    p.add_argument("--vf", type=float,
                   help="ceramic volume fraction (paper: 0.90-0.99); with --check: expected VF")
    p.add_argument("--side", type=float, default=SIDE, help="pattern pitch / cell side (m)")
    p.add_argument("--h", type=float, default=None,
                   help="element size in the polymer strips (m; default strip width / 2.5)")
    p.add_argument("--h-ceramic", type=float, default=None,
                   help="largest element size away from interfaces (m; default side/12)")
    p.add_argument("--h-corner", type=float, default=None,
                   help="element size at the tiles' corners (m, <= h; graded; 2D tiles only)")
    p.add_argument("--grading", type=float, default=0.6,
                   help="size growth per unit distance from the interfaces (-)")
    p.add_argument("--tiles", type=int, default=1, help="pattern repetitions per direction")
    p.add_argument("--seed", type=int, default=0, help="pellets: random seed")
    p.add_argument("--n-pellets", type=int, default=None,
                   help="pellets: number (default 16 per tile; 3D: 16 per tile^3)")
    p.add_argument("--gap", type=float, default=None,
                   help="pellets: smallest polymer gap (m; default side/100, 3D side/25)")
    p.add_argument("-o", "--out", default=None, metavar="FILE",
                   help="output .msh (default out/meshes/<config>_<VF%%>.msh)")
    add_common_outputs(p, "write the summary with its inputs as JSON")
    p.add_argument("--force", action="store_true", help="build even when the estimate exceeds 2e6 cells")
    p.add_argument("--check", metavar="FILE", default=None,
                   help="run the load checks on any .msh (tags, periodicity, VF, quality)")
    p.add_argument("--dim", type=int, choices=(2, 3), default=2,
                   help="2: plane cell of triangles; 3: periodic box of tetrahedra (laminate, "
                        "rectangular, hexagonal, pellets)")
    p.add_argument("--height", type=float, default=None,
                   help="--dim 3: pitch in z (m; default = --side)")


def format_summary(s: dict) -> str:
    """Human-readable mesh summary (SI units)."""
    L = max(s["lengths"])
    mm = s.get("periodic_mismatch")
    lines = [f"mesh {s['path']}  (sha256 {s['sha256'][:12]})"]
    if "config" in s:
        lines.append(f"  config {s['config']}, vf requested {s['vf_requested']:g}, "
                     f"tiles {s.get('tiles', 1)}")
    lines.append("  cell " + " x ".join(f"{v:.6g}" for v in s["lengths"]) + " m at ("
                 + ", ".join(f"{v:.3g}" for v in s["x0"]) + ")")
    cpt = s.get("cells_per_tag", {})
    lines.append(f"  nodes {s['nodes']}, cells {s['cells']} (ceramic {cpt.get(1, 0)}, "
                 f"polymer {cpt.get(2, 0)})")
    vf = f"  measured vf {s['vf']:.6f}"
    if "vf_rel_error" in s:
        vf += f" (relative error {s['vf_rel_error']:.2e} vs {s.get('vf_expected', s.get('vf_requested'))})"
    lines.append(vf)
    lines.append("  periodic mismatch " + ("n/a" if mm is None else
                                           f"{mm:.2e} m = {mm / L:.2e} x cell length"))
    angle = "min dihedral angle" if len(s["lengths"]) == 3 else "min angle"
    lines.append(f"  {angle} {s['min_angle_deg']:.2f} deg, edges {s['edge_min']:.3e}"
                 f"..{s['edge_max']:.3e} m")
    if "strip" in s:
        lines.append(f"  strip/gap {s['strip']:.4e} m, h {s['h']:.3e} m, h_ceramic "
                     f"{s['h_ceramic']:.3e} m; one-element-thick spots "
                     f"{s['strip_spanning_edges']}, strip/max polymer edge "
                     f"{s['strip_elements_bound']:.2f}")
    if "joint" in s:
        lines.append(f"  joint/gap {s['joint']:.4e} m, h {s['h']:.3e} m, h_ceramic "
                     f"{s['h_ceramic']:.3e} m; {s['periodic_face_pairs']} periodic face pairs")
    if "distributed" in s:
        d = s["distributed"]
        key, unit = ("area_per_tag", "m^2") if "area_per_tag" in d else ("volume_per_tag", "m^3")
        lines.append(f"  DOLFINx on {d['ranks']} rank(s): {d['cells_global']} cells, "
                     f"{key.split('_')[0]} per tag "
                     + ", ".join(f"{k}: {v:.10g}" for k, v in d[key].items()) + f" {unit}")
    return "\n".join(lines)


def _check(args) -> int:
    """`--check FILE`: full load checks with DOLFINx on COMM_WORLD."""
    from mpi4py import MPI

    from .. import mesh as rmesh
    from ..provenance import provenance, write_json
    comm = MPI.COMM_WORLD
    rve = rmesh.load(args.check, comm, check=True, expected_vf=args.vf)
    rep = dict(rve.report, path=str(args.check))
    if comm.rank == 0:
        print(format_summary(rep))
        print("  checks passed")
        if args.json:
            write_json(args.json, {"inputs": provenance({"mesh": str(args.check),
                                                         "mesh_sha256": rve.sha256,
                                                         "options": {"check": True}},
                                                        ranks=comm.size),
                                   "summary": rep})
    return 0


def _build_3d(args) -> tuple[dict, dict]:
    """`--dim 3`: the 3D cell (geometry3d.build3d); (summary, options used)."""
    from .. import geometry3d
    if args.config is None:
        raise InputError("config", None, "one of " + ", ".join(geometry3d.CONFIGS_3D) + " (3D cells)")
    geometry3d.check_config_3d(args.config)
    if args.h_corner is not None:
        raise InputError("--h-corner", args.h_corner, "none with --dim 3", "corner sizes are 2D only")
    if args.vf is None:
        lo, hi = geometry3d.VF_RANGE_3D[args.config]
        raise InputError("--vf", None, f"a ceramic volume fraction in [{lo}, {hi}]")
    kw = dict(side=args.side, height=args.height, h=args.h, h_ceramic=args.h_ceramic,
              grading=args.grading, tiles=args.tiles, seed=args.seed, n_pellets=args.n_pellets,
              gap=args.gap)
    return geometry3d.build3d(args.config, args.vf, _output(args), **kw), kw


def _output(args) -> Path:
    """The -o path (default out/meshes/<config>[_3d]_<VF%>.msh); must end in .msh."""
    tag = "_3d" if args.dim == 3 else ""
    out = Path(args.out) if args.out else \
        Path("out/meshes") / f"{args.config}{tag}_{round(100 * args.vf, 3):g}.msh"
    if out.suffix != ".msh":
        raise InputError("-o", str(out), "a file name ending in .msh")
    return out


#: a 2D cell estimated above this many triangles is built only with --force
MAX_CELLS = 2_000_000


def check_mesh_size(args) -> int:
    """The estimated triangle count of a 2D build (rvehom.study.size_field_estimate, 0.94-1.26 of
    gmsh's count measured); refused above MAX_CELLS without --force, printed unless --quiet."""
    from ..materials import MaterialSet
    from ..source import MeshSource
    from ..study import size_field_estimate
    src = MeshSource(config=args.config, vf=args.vf, h=args.h, h_ceramic=args.h_ceramic, side=args.side)
    n = size_field_estimate(src, MaterialSet())[0] * max(1, int(args.tiles)) ** 2
    if n > MAX_CELLS and not args.force:
        raise InputError("--h/--h-ceramic", (args.h, args.h_ceramic), f"sizes giving at most {MAX_CELLS:.0e} cells "
                         "without --force", f"the estimate is {n:.3g} triangles")
    if not args.quiet:
        print(f"[mesh] estimated {n:.3g} triangles", flush=True)
    return n


def run(args) -> int:
    """Build (or check) a mesh and print its summary; exit code 0 on success."""
    if args.check:
        return _check(args)
    from .. import geometry
    from ..provenance import provenance, write_json
    if args.dim == 3:
        summary, kw = _build_3d(args)
        out = Path(summary["path"])
    else:
        if args.height is not None:
            raise InputError("--height", args.height, "only with --dim 3")
        if args.config is None:
            raise InputError("config", None, "one of " + ", ".join(geometry.CONFIGS)
                             + " (or --check FILE)")
        geometry.check_config(args.config)
        if args.vf is None:
            lo, hi = geometry.vf_range(args.config)
            raise InputError("--vf", None, f"a ceramic volume fraction in [{lo}, {hi}]")
        out = _output(args)
        kw = dict(side=args.side, h=args.h, h_ceramic=args.h_ceramic, grading=args.grading,
                  tiles=args.tiles, seed=args.seed, n_pellets=args.n_pellets, gap=args.gap, h_corner=args.h_corner)
        check_mesh_size(args)
        summary = geometry.build(args.config, args.vf, out, **kw)
    print(format_summary(summary))
    if args.json:
        write_json(args.json, {"inputs": provenance({"config": args.config, "vf": args.vf,
                                                     "dim": args.dim,
                                                     "options": kw, "mesh": str(out),
                                                     "mesh_sha256": summary["sha256"]}),
                               "summary": summary})
    return 0
