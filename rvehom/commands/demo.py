"""`rvehom demo`: the main job on the embedded default scene.

Default scene: a rectangular-tile cell, ceramic volume fraction 0.95, side 0.0204 m,
paper Table 1 materials. Stages: mesh (build + summary) -> implicit periodic
homogenisation (C*, E*, nu* beside the bounds) -> one short explicit strength pass
(ceramic cells below the snap-back size, rate 100 1/s, discrete fracture on) whose stress-strain curve is written as CSV and PNG.
"""

from __future__ import annotations

import time
from pathlib import Path

DEFAULT_SCENE = {
    "config": "rectangular",
    "vf": 0.95,
    "side": 0.0204,
    "strength": {"theta_deg": 0.0, "rate": 100.0, "h_ceramic": 2.8e-4, "strain_end": 2e-3},
}


def add_arguments(p) -> None:
    """Options: output folder, which stages to skip."""
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--skip-strength", action="store_true", help="stop after the elastic stage")


def _say(msg: str) -> None:
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        print(msg, flush=True)


def _stage_mesh(out: Path):
    from rvehom import geometry, mesh
    sc = DEFAULT_SCENE
    path = out / f"{sc['config']}_{int(round(sc['vf'] * 100))}.msh"
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        geometry.build(sc["config"], sc["vf"], path, side=sc["side"])
    MPI.COMM_WORLD.barrier()
    rve = mesh.load(path)
    r = rve.report
    _say(f"[mesh] {path}: {r.get('nodes')} nodes, {r.get('cells')} cells, "
         f"vf {r.get('vf'):.4f} (asked {sc['vf']}), periodic mismatch "
         f"{r.get('periodic_mismatch', float('nan')):.2e} m, min angle {r.get('min_angle_deg', float('nan')):.1f} deg")
    return path, rve


def _cli(argv: list[str]) -> int:
    """Run one rvehom sub-command in-process through the public command line."""
    from rvehom.cli import build_parser
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


def run(args) -> int:
    """Run the default scene's stages and write results under --out."""
    import dolfinx_solver  # noqa: F401  (must precede dolfinx/petsc4py)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    path, _ = _stage_mesh(out)
    _say("[elastic] periodic implicit homogenisation, P1, MUMPS")
    _cli(["elastic", "--mesh", str(path), "--json", str(out / "elastic.json")])
    if not args.skip_strength:
        sc = DEFAULT_SCENE["strength"]
        _say(f"[strength] explicit pass: theta {sc['theta_deg']} deg, rate {sc['rate']} 1/s")
        csv, png = out / "curve.csv", out / "curve.png"
        # ceramic cells below the snap-back size 2 M G_f / f_t^2 (0.42 mm): no strength reduction
        _cli(["strength", "--config", DEFAULT_SCENE["config"], "--vf", str(DEFAULT_SCENE["vf"]),
              "--h-ceramic", str(sc["h_ceramic"]), "--theta", str(sc["theta_deg"]), "--rate", str(sc["rate"]),
              "--strain-end", str(sc["strain_end"]), "--stop-drop", "0.8", "--fracture",
              "--picture", str(out / "crack.png"),
              "--json", str(out / "peak.json"), "--csv", str(csv), "--png", str(png)])
        _say(f"[strength] curve: {csv}, {png}; picture: {out / 'crack.png'}")
    _say(f"[demo] done in {time.perf_counter() - t0:.1f} s; results in {out}/")
    return 0
