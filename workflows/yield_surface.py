"""Study: the paper's effective yield surface (section 5.3, Fig 7, Tables 3-4) on one mesh.

Writes a scene with the paper's 19 macro-strain angles (section 4.2) at the given rates,
runs it with `rvehom.sweep` (resumable: re-run the same command to continue) and fits it
with `rvehom fit` (Modified Mohr-Coulomb + cut-off, dilation, G_f, DIF table, cards).

    python workflows/yield_surface.py --mesh meshes/rectangular_95.msh --rates 10 100 1000 -o out/yield_surface
    mpirun -n 2 python workflows/yield_surface.py --config rectangular --vf 0.95 --h-ceramic 2.8e-4 \
        --rates 100 1000 -o out/yield_fine
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def scene_text(args) -> str:
    """The scene TOML of this study."""
    if args.mesh:
        mesh = f'file = "{Path(args.mesh).resolve()}"'
    else:
        mesh = f'config = "{args.config}"\nvf = {args.vf}'
        if args.h_ceramic:
            mesh += f"\nh_ceramic = {args.h_ceramic}"
    rates = ", ".join(f"{r:g}" for r in args.rates)
    stop = f"\nstop_drop = {args.stop_drop}" if args.stop_drop else ""
    return (f'# written by workflows/yield_surface.py\nname = "yield_surface"\n\n[mesh]\n{mesh}\n\n'
            f'[load]\nthetas = "paper"\nrates = [{rates}]\nbc = "{args.bc}"\nstrain_end = {args.strain_end}{stop}\n\n'
            f"[output]\nn_output = {args.n_output}\n")


def main(argv=None) -> int:
    """Write the scene, run the sweep on every rank, fit on rank 0."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mesh", help="a contract-following .msh")
    src.add_argument("--config", help="laminate, rectangular, diamond, hexagonal, pellets")
    p.add_argument("--vf", type=float, default=0.95)
    p.add_argument("--h-ceramic", type=float, default=None)
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    p.add_argument("--bc", default="periodic")
    p.add_argument("--strain-end", type=float, default=2e-3)
    p.add_argument("--stop-drop", type=float, default=0.9)
    p.add_argument("--n-output", type=int, default=200)
    p.add_argument("--ranks-per-case", type=int, default=1)
    p.add_argument("--out-of-plane", default="ignore")
    p.add_argument("-o", "--out", default="out/yield_surface")
    args = p.parse_args(argv)

    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from rvehom.cli import main as rvehom_main
    from rvehom.provenance import atomic_write_text
    from rvehom.sweep import load_scene, run_sweep

    out = Path(args.out)
    scene_path = out / "scene.toml"
    if MPI.COMM_WORLD.rank == 0:
        atomic_write_text(scene_path, scene_text(args))
    MPI.COMM_WORLD.barrier()
    summary = run_sweep(load_scene(scene_path), out / "sweep", ranks_per_case=args.ranks_per_case)
    rc = 0
    if MPI.COMM_WORLD.rank == 0:
        rc = rvehom_main(["fit", str(out / "sweep"), "-o", str(out / "fit"), "--out-of-plane", args.out_of_plane])
        print(f"sweep: {summary['ok']}/{summary['cases']} ok, failed: {summary['failed']}")
    return MPI.COMM_WORLD.bcast(rc, root=0)


if __name__ == "__main__":
    sys.exit(main())
