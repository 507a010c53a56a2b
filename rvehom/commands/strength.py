"""`rvehom strength`: explicit dynamic pass with Rankine/rotating-crack softening -> curve + peak.

    rvehom strength (--mesh F | --config NAME --vf VF) --theta 45 --rate 100 [--bc periodic]
                    [--dt-factor 0.9] [--damping ALPHA] [--t-end T | --strain-end E]
                    --json peak.json --csv curve.csv [--png curve.png]
                    [--checkpoint ck.npz --checkpoint-every N] [--resume] [--fracture ...]

The CSV is written row by row (flushed), so a run stopped by a blow-up keeps its history;
the JSON (peak, dt, dt_crit, energy balance, timings, inputs) is written at the end.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
from dataclasses import dataclass

from ..errors import InputError, check_range
from .fracture_options import add_fracture_arguments, fracture_params_from_args

DEFAULT_STRAIN_END = 2.0e-3


def add_arguments(p) -> None:
    """Options of `rvehom strength`."""
    from ..loading import BC_KINDS
    from ..materials import add_material_arguments
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mesh", metavar="MSH", help="a periodic .msh following the tag contract")
    src.add_argument("--config", metavar="NAME", help="build the mesh: laminate, rectangular, diamond, hexagonal, pellets")
    p.add_argument("--vf", type=float, default=None, help="ceramic volume fraction for --config (0-1)")
    p.add_argument("--h", type=float, default=None, metavar="m", help="mesh size in the polymer strips for --config (m)")
    p.add_argument("--h-ceramic", type=float, default=None, metavar="m",
                   help="largest ceramic cell size for --config (m); below 2 M G_f/f_t^2 (0.42 mm for "
                        "the paper's ceramic) no cell needs the snap-back strength reduction")
    p.add_argument("--theta", type=float, default=0.0, metavar="deg", help="macro-strain angle, eq 27 (default 0)")
    p.add_argument("--rate", type=float, default=100.0, metavar="1/s", help="strain rate (default 100 s^-1)")
    p.add_argument("--bc", choices=BC_KINDS, default="periodic", help="boundary conditions (default periodic)")
    p.add_argument("--dt", type=float, default=None, metavar="s", help="time step (default dt-factor * dt_crit)")
    p.add_argument("--dt-factor", type=float, default=0.9, help="safety factor on dt_crit (default 0.9)")
    p.add_argument("--damping", type=float, default=0.0, metavar="1/s",
                   help="mass-proportional damping of the fluctuation, alpha (default 0: dynamic run)")
    p.add_argument("--law", choices=("linear", "exponential"), default="linear", help="softening law")
    p.add_argument("--snap-margin", type=float, default=0.05,
                   help="snap-back strength reduction margin (rvehom.damage; default 0.05)")
    end = p.add_mutually_exclusive_group()
    end.add_argument("--t-end", type=float, default=None, metavar="s", help="end time")
    end.add_argument("--strain-end", type=float, default=None, metavar="-",
                     help=f"end macro-strain magnitude (default {DEFAULT_STRAIN_END})")
    p.add_argument("--stop-drop", type=float, default=None, metavar="FRAC",
                   help="stop once the stress has dropped by this fraction of its peak (e.g. 0.8)")
    p.add_argument("--n-output", type=int, default=200, help="output rows (default 200)")
    p.add_argument("--json", required=True, metavar="FILE", help="peak and run summary (JSON)")
    p.add_argument("--csv", required=True, metavar="FILE", help="curve, one row per output step")
    p.add_argument("--png", default=None, metavar="FILE", help="also plot the curve (matplotlib)")
    p.add_argument("--checkpoint", default=None, metavar="NPZ", help="checkpoint file (per rank suffix in parallel)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="STEPS", help="steps between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_material_arguments(p)
    add_fracture_arguments(p)


def _load_rve(args, comm):
    """The RVEMesh from --mesh or --config/--vf."""
    from .. import mesh as meshmod
    if args.mesh:
        return meshmod.load(args.mesh, comm=comm)
    if args.vf is None:
        raise InputError("--vf", None, "a ceramic volume fraction in (0, 1) with --config")
    kw = {k: v for k, v in (("h", args.h), ("h_ceramic", args.h_ceramic)) if v is not None}
    return meshmod.from_config(args.config, args.vf, comm=comm, **kw)


def _ckpt_path(base, comm) -> Path:
    """Checkpoint file of this rank."""
    b = Path(base)
    return b if comm.size == 1 else b.with_name(f"{b.stem}.rank{comm.rank}of{comm.size}{b.suffix}")


def _save_checkpoint(path: Path, model, key: str) -> None:
    """Atomic per-rank checkpoint: state + rows so far."""
    d = model.state_dict()
    cols = sorted(model.rows[0]) if model.rows else []
    rows = np.array([[r[c] for c in cols] for r in model.rows], float) if model.rows else np.zeros((0, 0))
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.npz")
    np.savez(tmp, key=key, row_cols=np.array(cols), rows=rows, **d)
    os.replace(tmp, path)


def _load_checkpoint(path: Path, model, key: str) -> bool:
    """Restore a checkpoint if it exists and belongs to this run; True if restored."""
    if not path.exists():
        return False
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != key:
            raise InputError("--checkpoint", str(path), "a checkpoint of the same mesh, options and rank count",
                             "delete it or drop --resume")
        d = {k: z[k] for k in z.files}
    model.load_state(d)
    cols = [str(c) for c in d["row_cols"]]
    model.rows[:] = [dict(zip(cols, map(float, r))) for r in d["rows"]]
    for r in model.rows:
        r["damaged_cells"] = int(r["damaged_cells"])
    return True


@dataclass
class StrengthRun:
    """What `run_strength` returns: the model, its history and peak, the fracture hook (or None),
    the CSV columns and the result fields shared by `rvehom strength` and `rvehom sweep`."""

    model: object
    hist: object
    peak: dict
    hook: object
    columns: tuple
    result: dict
    warnings: list


def run_strength(rve, materials, path, options, t_end: float, csv, *, n_output: int = 200,
                 stop_drop: float | None = None, fracture=None, picture: str | None = None,
                 crack_dir: str | None = None, progress: bool = False, setup=None) -> StrengthRun:
    """One strength pass on rve's communicator (any, e.g. a sweep's sub-communicator).

    rve: RVEMesh on that communicator; materials: MaterialSet; path: loading.StrainPath;
    options: explicit.ExplicitOptions; t_end (s); csv: curve file (written row by row);
    stop_drop: end once the loading stress fell by this fraction of its peak;
    fracture: crack.hook.FractureParams (None: no discrete fracture); picture: PNG of the
    deformed cell over its damage (also without fracture); crack_dir: folder of the crack line
    series (with fracture); setup(model, hook, writer, warnings)
    is called before the run (checkpoint/resume, printing the set-up warnings). Warnings of the model set-up are captured
    and returned (not printed). Collective over rve.mesh.comm."""
    import warnings as _warnings

    from ..averaging import CSV_COLUMNS, CurveWriter, find_peak, loading_measure, max_energy_error
    from ..explicit import ExplicitRVE

    comm = rve.mesh.comm
    t0 = time.perf_counter()
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        model = ExplicitRVE(rve, materials, path, options)
    hook = None
    if fracture is not None:
        from ..crack.hook import make_fracture_hook
        hook = make_fracture_hook(fracture, model, rve, materials, options.bc, out_dir=crack_dir)
        model.add_row_field("opened_facets", lambda m: hook.n_opened)
    columns = CSV_COLUMNS + (("contact", "opened_facets") if hook is not None else ())
    writer = CurveWriter(csv, comm, columns=columns)
    stop = None
    if stop_drop is not None:
        def stop(m, row):
            s = loading_measure(m.rows, path.direction)
            return s.max() > 0 and s[-1] < (1.0 - stop_drop) * s.max()
    try:
        if setup is not None:
            setup(model, hook, writer, [str(w.message) for w in caught])
        hist = model.run(t_end, writer=writer, n_output=n_output, progress=progress, stop=stop)
    finally:
        writer.close()
    peak = find_peak(hist.rows, path.direction)
    result = {
        "peak": {k: peak[k] for k in ("sig11", "sig22", "sig12", "eps11", "eps22", "eps12", "t")},
        "peak_index": peak["index"], "theta_deg": path.theta_deg, "rate": path.rate, "bc": options.bc,
        "direction": list(path.direction),
        "dt": model.dt, "dt_crit": model.dt_crit, "dt_crit_element_bound": model.dt_crit_element,
        "steps": model.nstep, "rows": len(hist.rows), "t_end": hist.rows[-1]["t"],
        "energy_balance_error": max_energy_error(hist.rows, until_t=peak["t"]),
        "energy_balance_error_max": max_energy_error(hist.rows),
        "energy_residual_over_work_at_peak": hist.rows[peak["index"]].get("energy_error_work"),
        "post_peak_drop": peak["post_peak_drop"], "peak_at_end": peak["at_end"],
        "damaged_cells": hist.rows[-1]["damaged_cells"], "dissipated_end": hist.rows[-1]["dissipated"],
        "model": model.info(), "warnings": [str(w.message) for w in caught],
        "timings": {**hist.timings, "run_s": time.perf_counter() - t0},
        "columns": list(columns),
    }
    if hook is not None or picture:
        from ..crack.hook import finish_fracture
        finish_fracture(hook, model, picture, result)
    return StrengthRun(model, hist, peak, hook, columns, result, list(caught))


def run(args) -> int:
    """Run the strength pass; write CSV (progressively), JSON and optionally PNG."""
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from .. import provenance
    from ..averaging import plot_curve
    from ..explicit import ExplicitOptions
    from ..loading import StrainPath
    from ..materials import materials_from_args

    comm = MPI.COMM_WORLD
    t_start = time.perf_counter()
    check_range("--rate", args.rate, 0.0, 1e6, lo_open=True)
    check_range("--n-output", args.n_output, 1, 1e6)
    if args.stop_drop is not None:
        check_range("--stop-drop", args.stop_drop, 0.0, 1.0, lo_open=True, hi_open=True)
    if (args.resume or args.checkpoint_every) and not args.checkpoint:
        raise InputError("--checkpoint", None, "a file name with --resume/--checkpoint-every")
    materials = materials_from_args(args)
    path = StrainPath(args.theta, args.rate)
    opts = ExplicitOptions(bc=args.bc, dt=args.dt, dt_factor=args.dt_factor, damping=args.damping,
                           law=args.law, snap_margin=args.snap_margin)
    t_end = args.t_end if args.t_end is not None else path.time_for_strain(
        args.strain_end if args.strain_end is not None else DEFAULT_STRAIN_END)
    check_range("--t-end", t_end, 0.0, None, lo_open=True)
    rve = _load_rve(args, comm)
    t_mesh = time.perf_counter() - t_start
    key = f"{getattr(rve, 'sha256', None)}|{opts.to_dict()}|{path.to_dict()}|{comm.size}"
    ck = _ckpt_path(args.checkpoint, comm) if args.checkpoint else None
    resumed = False

    def setup(model, hook, writer, warns):
        nonlocal resumed
        if comm.rank == 0:
            for w in warns:
                print(f"rvehom strength: warning: {w}", file=sys.stderr)
        if ck is not None and args.resume:
            if hook is not None:
                raise InputError("--resume", True, "a run without --fracture", "the cracked topology is not checkpointed")
            resumed = _load_checkpoint(ck, model, key)
        for r in model.rows:                   # resumed rows first
            writer.write(r)
        if ck is not None and args.checkpoint_every > 0:
            model.add_callback(lambda m: _save_checkpoint(ck, m, key), every=args.checkpoint_every)

    progress = not args.no_progress and sys.stderr.isatty() or \
        (not args.no_progress and os.environ.get("RVEHOM_PROGRESS") == "1")
    sr = run_strength(rve, materials, path, opts, t_end, args.csv, n_output=args.n_output,
                      stop_drop=args.stop_drop, fracture=fracture_params_from_args(args) if args.fracture else None,
                      picture=args.picture, crack_dir=args.crack_dir, progress=progress, setup=setup)
    model, peak = sr.model, sr.peak
    mesh_inputs = {"mesh": getattr(rve, "path", None), "mesh_sha256": getattr(rve, "sha256", None),
                   "config": args.config, "vf": args.vf, "mesh_report": getattr(rve, "report", {})}
    result = dict(sr.result)
    result.update({
        "resumed": resumed,
        "timings": {**sr.result["timings"], "mesh_s": t_mesh, "total_s": time.perf_counter() - t_start},
        "csv": str(args.csv),
        "inputs": provenance.provenance({
            "materials": materials.to_dict(), **mesh_inputs, "strain_path": path.to_dict(),
            "options": opts.to_dict(), "t_end": t_end, "n_output": args.n_output,
            "stop_drop": args.stop_drop}, ranks=comm.size),
    })
    if comm.rank == 0:
        provenance.write_json(args.json, result)
        if args.png:
            plot_curve(args.csv, args.png, title=f"theta {args.theta:g} deg, rate {args.rate:g} 1/s, {args.bc}")
        p = result["peak"]
        print(f"peak sig11 {p['sig11'] / 1e6:.2f} MPa, sig22 {p['sig22'] / 1e6:.2f} MPa at t {p['t']:.4g} s "
              f"({model.nstep} steps, dt {model.dt:.3g} s = {model.dt / model.dt_crit:.2f} dt_crit, "
              f"energy error {result['energy_balance_error']:.2e}) -> {args.json}, {args.csv}")
        if peak["at_end"]:
            print("rvehom strength: note: the stress still grows at the end of the run (no failure yet): "
                  "the 'peak' is the last row; raise --strain-end / --t-end", file=sys.stderr)
    return 0
