"""`rvehom demo`: the main job on the embedded default scene.

Default scene: a rectangular-tile cell, ceramic volume fraction 0.95, side 0.0204 m,
paper Table 1 materials. Stages: mesh (build + summary) -> implicit periodic
homogenisation (C*, E*, nu* beside the bounds) -> one short explicit strength pass
(ceramic cells below the snap-back size, rate 100 1/s, discrete fracture on) whose stress-strain curve is written as CSV and PNG.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..crack.hook import FractureParams
from ..materials import MaterialSet
from ..source import MeshSource
from ..strength import StrengthParams
from . import elastic, strength

DEFAULT_SCENE = {
    "config": "rectangular",
    "vf": 0.95,
    "side": 0.0204,
    "strength": {"theta_deg": 0.0, "rate": 100.0, "h_ceramic": 2.8e-4, "strain_end": 2e-3},
}


def add_arguments(p) -> None:
    """Options: output folder, which stages to skip."""
    p.add_argument("-o", "--out", default="out/demo", metavar="DIR", help="output folder (default out/demo)")
    p.add_argument("--skip-strength", action="store_true", help="stop after the elastic stage")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _say(msg: str) -> None:
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        print(msg, flush=True)


def _stage_mesh(out: Path):
    from mpi4py import MPI

    from rvehom import geometry
    sc = DEFAULT_SCENE
    path = out / f"{sc['config']}_{int(round(sc['vf'] * 100))}.msh"
    if MPI.COMM_WORLD.rank == 0:
        geometry.build(sc["config"], sc["vf"], path, side=sc["side"])
    MPI.COMM_WORLD.barrier()
    src = MeshSource(file=str(path))
    rve = src.load()
    r = rve.report
    _say(f"[mesh] {path}: {r.get('nodes')} nodes, {r.get('cells')} cells, "
         f"vf {r.get('vf'):.4f} (asked {sc['vf']}), periodic mismatch "
         f"{r.get('periodic_mismatch', float('nan')):.2e} m, min angle {r.get('min_angle_deg', float('nan')):.1f} deg")
    return src


def run(args) -> int:
    """Run the default scene's stages and write results under --out."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    src = _stage_mesh(out)
    mats = MaterialSet()
    _say("[elastic] periodic implicit homogenisation, P1, MUMPS")
    elastic.execute(src, mats, json_path=out / "elastic.json")
    if not args.skip_strength:
        sc = DEFAULT_SCENE["strength"]
        _say(f"[strength] explicit pass: theta {sc['theta_deg']} deg, rate {sc['rate']} 1/s")
        paths = {"json": out / "peak.json", "csv": out / "curve.csv", "png": out / "curve.png"}
        # ceramic cells below the snap-back size 2 M G_f / f_t^2 (0.42 mm): no strength reduction
        fine = MeshSource(config=DEFAULT_SCENE["config"], vf=DEFAULT_SCENE["vf"], h_ceramic=sc["h_ceramic"])
        params = StrengthParams(theta_deg=sc["theta_deg"], rate=sc["rate"], strain_end=sc["strain_end"],
                                stop_drop=0.8, fracture=FractureParams(), picture=str(out / "crack.png"))
        strength.execute(fine, mats, params, paths, quiet=args.quiet)
        _say(f"[strength] curve: {paths['csv']}, {paths['png']}; picture: {out / 'crack.png'}")
    _say(f"[demo] done in {time.perf_counter() - t0:.1f} s; results in {out}/")
    return 0
