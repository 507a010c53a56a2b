"""`rvehom elastic`: implicit homogenisation of one cell -> C*, E*, nu* beside the bounds.

    rvehom elastic (--mesh FILE.msh | --config rectangular --vf 0.95 [--h H] [--side S])
                   [--bc periodic|simplified|kinematic|traction] [--degree 1|2]
                   [--solver direct|iterative] [--ceramic-E ... | --materials M.toml]
                   [--json out.json]                      (also under mpirun -n N)
"""

from __future__ import annotations

import argparse

from ..errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `rvehom elastic` (SI units)."""
    from ..elastic import BC_KINDS, DEGREES, SOLVERS
    from ..materials import add_material_arguments
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mesh", metavar="FILE", help="a .msh following the tag contract")
    src.add_argument("--config", help="build a configuration: laminate, rectangular, diamond, "
                                      "hexagonal, pellets (with --vf)")
    p.add_argument("--vf", type=float, default=None, help="ceramic volume fraction for --config")
    p.add_argument("--h", type=float, default=None, help="--config: polymer element size (m)")
    p.add_argument("--h-ceramic", type=float, default=None, help="--config: largest element size (m)")
    p.add_argument("--side", type=float, default=None, help="--config: cell side (m; default 0.0204)")
    p.add_argument("--bc", choices=BC_KINDS, default="periodic", help="boundary-condition kind")
    p.add_argument("--degree", type=int, choices=DEGREES, default=1, help="Lagrange degree")
    p.add_argument("--solver", choices=SOLVERS, default="direct",
                   help="direct: MUMPS LU; iterative: CG + GAMG with rigid-body near-null space")
    p.add_argument("--rtol", type=float, default=1e-12, help="iterative: relative tolerance")
    p.add_argument("--json", default=None, help="write the result with its inputs as JSON")
    add_material_arguments(p)


def load_rve(args):
    """The RVEMesh from --mesh or --config/--vf (built on rank 0, cached)."""
    from .. import mesh as rmesh
    if args.mesh:
        return rmesh.load(args.mesh)
    if args.vf is None:
        raise InputError("--vf", None, "a ceramic volume fraction with --config")
    kw = {k: v for k, v in (("h", args.h), ("h_ceramic", args.h_ceramic), ("side", args.side))
          if v is not None}
    return rmesh.from_config(args.config, args.vf, **kw)


def format_result(r) -> str:
    """Short text table: C*, E*, nu*, anisotropy, bounds, timings (GPa for moduli)."""
    import numpy as np
    G = 1e9
    lines = [f"bc {r.bc}, P{r.degree}, {r.solver}, {r.ndofs} dofs ({r.ndofs_solved} solved), "
             f"{r.ranks} rank(s), measured vf {r.vf:.6f}",
             "C* (GPa, Voigt [11, 22, 12], engineering shear):"]
    for row in np.asarray(r.C):
        lines.append("  " + "  ".join("      n/a" if not np.isfinite(v) else f"{v / G:9.3f}" for v in row))
    a = r.anisotropy
    lines.append(f"E* = {r.E_star / G:.3f} GPa, nu* = {r.nu_star:.4f}   (eqs 14-15 from C11, C12)")
    lines.append(f"from C22: E* = {a['E_star_22'] / G:.3f} GPa, nu* = {a['nu_star_22']:.4f}; "
                 f"C22/C11 = {a['C22_over_C11']:.4f}, C66/((C11-C12)/2) = "
                 + ("n/a" if not np.isfinite(a["shear_ratio"]) else f"{a['shear_ratio']:.4f}"))
    lines.append("reference            E (GPa)    nu")
    for k, v in r.bounds.items():
        lines.append(f"  {k:<18} {v['E'] / G:8.3f}   {v['nu']:.4f}")
    t = r.timings
    lines.append(f"time: assemble {t['assemble_s']:.3f} s, solve {t['solve_s']:.3f} s, "
                 f"total {t['total_s']:.3f} s")
    return "\n".join(lines)


def run(args) -> int:
    """Homogenise, print the table on rank 0, write JSON if asked."""
    from mpi4py import MPI

    from ..elastic import homogenise
    from ..materials import materials_from_args
    from ..provenance import provenance, write_json
    mats = materials_from_args(args)
    rve = load_rve(args)
    r = homogenise(rve, mats, bc=args.bc, degree=args.degree, solver=args.solver, rtol=args.rtol)
    if MPI.COMM_WORLD.rank == 0:
        print(format_result(r))
        if args.json:
            d = r.to_dict()
            d["inputs"] = provenance({**d["inputs"], "config": args.config, "vf_requested": args.vf},
                                     ranks=r.ranks)
            write_json(args.json, d)
            print(f"wrote {args.json}")
    return 0
