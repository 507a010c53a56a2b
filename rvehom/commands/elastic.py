"""`rvehom elastic`: implicit homogenisation of one cell -> C*, E*, nu* beside the bounds.

    rvehom elastic (--mesh FILE.msh | --config rectangular --vf 0.95 [--h H] [--side S])
                   [--bc periodic|simplified|kinematic|traction] [--degree 1|2]
                   [--solver direct|iterative] [--ceramic-E ... | --materials M.toml]
                   [--json out.json]                      (also under mpirun -n N)
"""

from __future__ import annotations

import argparse
import sys
import warnings

from .options import (add_bc, add_common_outputs, add_material_arguments, add_mesh_source, check_outputs,
                      materials_from_args, mesh_source_from_args, number)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `rvehom elastic` (SI units)."""
    from ..elastic import DEGREES, SOLVERS
    add_mesh_source(p)
    add_bc(p)
    p.add_argument("--degree", type=int, choices=DEGREES, default=1, help="Lagrange degree (default 1)")
    p.add_argument("--solver", choices=SOLVERS, default="direct",
                   help="direct: MUMPS LU; iterative: CG + GAMG with rigid-body near-null space")
    p.add_argument("--rtol", type=number, default=1e-12, help="iterative: relative tolerance (default 1e-12)")
    add_common_outputs(p, "write the result with its inputs as JSON")
    add_material_arguments(p)


def format_result(r) -> str:
    """Short text table: C*, E*, nu*, anisotropy, bounds, timings (moduli in the unit that fits
    the largest C* entry: GPa for ceramic cells, MPa for soft ones)."""
    import numpy as np

    from ..averaging import pressure_unit
    U, G = pressure_unit(r.C)
    lines = [f"bc {r.bc}, P{r.degree}, {r.solver}, {r.ndofs} dofs ({r.ndofs_solved} solved), "
             f"{r.ranks} rank(s), measured vf {r.vf:.6f}",
             f"C* ({U}, Voigt [11, 22, 12], engineering shear):"]
    for row in np.asarray(r.C):
        lines.append("  " + "  ".join("      n/a" if not np.isfinite(v) else f"{v / G:9.3f}" for v in row))
    a = r.anisotropy
    lines.append(f"E* = {r.E_star / G:.3f} {U}, nu* = {r.nu_star:.4f}   (eqs 14-15 from C11, C12)")
    lines.append(f"from C22: E* = {a['E_star_22'] / G:.3f} {U}, nu* = {a['nu_star_22']:.4f}; "
                 f"C22/C11 = {a['C22_over_C11']:.4f}, C66/((C11-C12)/2) = "
                 + ("n/a" if not np.isfinite(a["shear_ratio"]) else f"{a['shear_ratio']:.4f}"))
    lines.append(f"reference            E ({U}){' ' * (7 - len(U))}nu")
    for k, v in r.bounds.items():
        lines.append(f"  {k:<18} {v['E'] / G:8.3f}   {v['nu']:.4f}")
    t = r.timings
    lines.append(f"time: assemble {t['assemble_s']:.3f} s, solve {t['solve_s']:.3f} s, "
                 f"total {t['total_s']:.3f} s")
    return "\n".join(lines)


def execute(source, mats, bc: str = "periodic", degree: int = 1, solver: str = "direct", rtol: float = 1e-12,
            json_path=None, quiet: bool = False):
    """Homogenise the cell of a MeshSource, print the table on rank 0, write the JSON if asked;
    returns the ElasticResult."""
    from mpi4py import MPI

    from ..elastic import homogenise
    from ..provenance import provenance, write_json
    rve = source.load()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        notes = source.check_phases(rve, mats)
    r = homogenise(rve, mats, bc=bc, degree=degree, solver=solver, rtol=rtol)
    if MPI.COMM_WORLD.rank == 0:
        for n in notes:
            print(f"rvehom elastic: warning: {n}", file=sys.stderr)
        if not quiet:
            print(format_result(r))
        if json_path:
            d = r.to_dict()
            d["inputs"] = provenance({**d["inputs"], "mesh_source": source.to_dict()}, ranks=r.ranks)
            write_json(json_path, d)
            print(f"wrote {json_path}")
    return r


def run(args) -> int:
    """Homogenise, print the table on rank 0, write JSON if asked."""
    check_outputs({"--json": args.json}, {"--mesh": args.mesh, "--materials": args.materials})
    execute(mesh_source_from_args(args), materials_from_args(args), bc=args.bc, degree=args.degree,
            solver=args.solver, rtol=args.rtol, json_path=args.json, quiet=args.quiet)
    return 0
