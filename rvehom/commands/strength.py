"""`rvehom strength`: one strength run (explicit dynamic pass) -> curve CSV, result JSON, PNG.

    rvehom strength (--mesh F | --config NAME --vf VF) --theta 45 (--rate 100 | --static) [--bc periodic]
                    [--dt-factor 0.9] [--damping ALPHA] [--t-end T | --strain-end E] [--stop-drop F]
                    [-o DIR] [--json peak.json] [--csv curve.csv] [--png curve.png]
                    [--checkpoint ck.npz --checkpoint-every N] [--resume] [--fracture ...] [--fields DIR]

`-o DIR` puts peak.json, curve.csv and curve.png there; --json/--csv/--png name them one by one.
The CSV is written row by row (flushed), so a run stopped by a blow-up keeps its history; the
JSON (peak, dt, dt_crit, energy balance, timings, inputs) is written at the end.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .. import provenance
from ..averaging import plot_curve
from ..errors import InputError
from ..explicit import ExplicitOptions
from ..laws import LAWS
from ..strength import DEFAULT_STRAIN_END, Checkpoint, StrengthParams, run_strength
from .options import (add_bc, add_common_outputs, add_fields, add_fracture_arguments, add_material_arguments,
                      add_mesh_source, add_plane, add_rate_or_static, check_fields_folder, check_outputs,
                      fracture_params_from_args, materials_from_args, mesh_source_from_args, number, length_or_auto,
                      rate_from_args, with_option_names)


def add_arguments(p) -> None:
    """Options of `rvehom strength`."""
    add_mesh_source(p)
    p.add_argument("--theta", type=number, default=0.0, metavar="deg", help="macro-strain angle, eq 27 (default 0)")
    add_rate_or_static(p)
    p.add_argument("--direction", type=number, nargs=6, default=None, metavar=("E11", "E22", "E33", "G23", "G13", "G12"),
                   help="3D cell: the macro-strain direction in Voigt order with engineering shears (instead of "
                        "--theta, whose 3D path is (cos, sin, 0, 0, 0, 0))")
    add_bc(p)
    p.add_argument("--dt", type=number, default=None, metavar="s", help="time step (default dt-factor * dt_crit)")
    p.add_argument("--dt-factor", type=number, default=0.9, help="safety factor on dt_crit (default 0.9)")
    p.add_argument("--dt-factor-damaged", type=number, default=0.35,
                   help="safety factor once cells are damaged (default 0.35; 0 keeps --dt-factor): the crack "
                        "closures of the post-peak ringing are resolved by few steps near dt_crit and gain "
                        "energy there (docs/explicit.md)")
    p.add_argument("--damping", type=number, default=0.0, metavar="1/s",
                   help="mass-proportional damping of the fluctuation, alpha (default 0: dynamic run)")
    p.add_argument("--law", choices=LAWS, default="linear", help="softening law (default linear)")
    p.add_argument("--snap-margin", type=number, default=0.05,
                   help="snap-back strength reduction margin (docs/explicit.md; default 0.05)")
    p.add_argument("--kernel", choices=("auto", "numpy", "compiled"), default="auto",
                   help="explicit step: the compiled fused kernel (numba) or the numpy path (default auto: "
                        "compiled when it can run here, else numpy with a one-line note; 3D cells: compiled "
                        "strain and force passes, numpy law); --static: the compiled law or the numpy law "
                        "(the same bits with linear softening)")
    p.add_argument("--assembly", choices=("scatter", "deterministic"), default="scatter",
                   help="compiled kernel's force sums: scatter (default) or deterministic (bit-identical results "
                        "on any rank count; costs 20-50 %% more per step on one rank, docs/explicit.md)")
    end = p.add_mutually_exclusive_group()
    end.add_argument("--t-end", type=number, default=None, metavar="s", help="end time")
    end.add_argument("--strain-end", type=number, default=None, metavar="-",
                     help=f"end macro-strain magnitude (default {DEFAULT_STRAIN_END})")
    p.add_argument("--stop-drop", type=number, default=None, metavar="FRAC",
                   help="stop once the stress has dropped by this fraction of its peak (e.g. 0.8)")
    p.add_argument("--n-output", type=int, default=200, help="output rows (default 200)")
    p.add_argument("-o", "--out", metavar="DIR", default=None,
                   help="output folder: peak.json, curve.csv, curve.png (unless named one by one)")
    add_common_outputs(p, "peak and run summary (JSON; default DIR/peak.json)")
    p.add_argument("--csv", metavar="FILE", default=None, help="curve, one row per output step (default DIR/curve.csv)")
    p.add_argument("--png", metavar="FILE", default=None, help="plot of the curve (default DIR/curve.png with -o)")
    p.add_argument("--checkpoint", default=None, metavar="NPZ", help="checkpoint file (per rank suffix in parallel)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="STEPS", help="steps between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint if it exists")
    p.add_argument("--force", action="store_true", help="run even when the estimate exceeds 2e7 steps")
    p.add_argument("--no-refine", action="store_true",
                   help="keep the mesh: brittle cells wider than the crack-band snap-back size get a reduced "
                        "strength (with a warning) instead of being split (docs/refine.md)")
    p.add_argument("--refine-h", type=length_or_auto, default=None, metavar="m|auto",
                   help="also split every cell (both phases) whose crack-band width is at or above this (m); "
                        "'auto': a third of the snap-back size (0.14 mm for the paper's ceramic) in uniform "
                        "rounds on a quasi-uniform mesh, a sixth in local rounds on a graded one: peaks of "
                        "different meshes within 2.5 %% (docs/static.md 'Objectivity')")
    from ..refine import REFINE_MODES
    p.add_argument("--refine-mode", choices=REFINE_MODES, default="auto",
                   help="local: split the marked cells only; uniform: every cell in each round that has a "
                        "marked one; auto (default): uniform for --refine-h auto on a quasi-uniform mesh "
                        "(widest band <= 2x the median), else local (docs/refine.md 'Modes')")
    p.add_argument("--popin", choices=("stretch", "always", "reload", "off"), default="stretch",
                   help="--static: explicit continuations at 10 1/s from static states (docs/static.md 'Pop-in'): "
                        "stretch (default: over a damaged stretch before the first pop-in, where the static "
                        "path's finite steps put the peak a few %% high), always (also from every pop-in: the "
                        "10 1/s answer, which differs from the quasi-static one where a crack pops in), reload "
                        "(only where the path rises above a pop-in's maximum), off")
    add_plane(p)
    add_fields(p, "of every output row (a time series; a fractured run: one file per mesh stage)")
    add_material_arguments(p)
    add_fracture_arguments(p)


def output_paths(args) -> dict:
    """The JSON, CSV and PNG paths from -o DIR and/or --json/--csv/--png (refused: none given,
    two outputs on one file, an output on an input file)."""
    out = Path(args.out) if args.out else None
    paths = {"json": args.json or (out / "peak.json" if out else None),
             "csv": args.csv or (out / "curve.csv" if out else None),
             "png": args.png or (out / "curve.png" if out else None)}
    if paths["json"] is None or paths["csv"] is None:
        raise InputError("--json/--csv", (args.json, args.csv), "both files, or an output folder -o DIR")
    paths = {k: None if v is None else Path(v) for k, v in paths.items()}
    check_outputs({"--json": paths["json"], "--csv": paths["csv"], "--png": paths["png"],
                   "--picture": args.picture, "--checkpoint": args.checkpoint},
                  {"--mesh": args.mesh, "--materials": args.materials})
    return paths


def run(args) -> int:
    """Run the strength pass; write CSV (progressively), JSON and optionally PNG."""
    if (args.resume or args.checkpoint_every) and not args.checkpoint:
        raise InputError("--checkpoint", None, "a file name with --resume/--checkpoint-every")
    rate = rate_from_args(args)
    materials = materials_from_args(args)
    opts = with_option_names(lambda: ExplicitOptions(
        bc=args.bc, dt=args.dt, dt_factor=args.dt_factor, dt_factor_damaged=args.dt_factor_damaged or None,
        damping=args.damping, law=args.law, snap_margin=args.snap_margin, kernel=args.kernel,
        assembly=args.assembly))
    params = with_option_names(lambda: StrengthParams(
        theta_deg=args.theta, rate=rate, static=args.static, t_end=args.t_end, strain_end=args.strain_end,
        stop_drop=args.stop_drop, n_output=args.n_output, explicit=opts, fracture=fracture_params_from_args(args),
        picture=args.picture, crack_dir=args.crack_dir, refine=not args.no_refine,
        direction=None if args.direction is None else tuple(args.direction), fields=args.fields,
        plane=args.plane, refine_h=args.refine_h, refine_mode=args.refine_mode, popin=args.popin))
    ck = Checkpoint(args.checkpoint, args.checkpoint_every, args.resume) if args.checkpoint else None
    paths = output_paths(args)                 # checked (and folders made) once the inputs are valid
    check_fields_folder(args.fields)
    execute(mesh_source_from_args(args), materials, params, paths, checkpoint=ck, quiet=args.quiet, force=args.force)
    return 0


def execute(source, materials, params: StrengthParams, paths: dict, checkpoint: Checkpoint | None = None,
            quiet: bool = False, force: bool = False):
    """One strength run of a MeshSource: the curve CSV (row by row), the JSON with its inputs, the
    PNG if paths["png"], the summary line on rank 0; returns the StrengthRun."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    t_start = time.perf_counter()
    rve = source.load(comm)
    t_mesh = time.perf_counter() - t_start

    def on_setup(warns):
        if comm.rank == 0:
            for w in warns:
                print(f"rvehom strength: warning: {w}", file=sys.stderr)

    progress = not quiet and (sys.stderr.isatty() or os.environ.get("RVEHOM_PROGRESS") == "1")
    sr = run_strength(rve, materials, params, paths["csv"], progress=progress, checkpoint=checkpoint,
                      on_setup=on_setup, force=force)
    result = dict(sr.result)
    result.update({
        "timings": {**sr.result["timings"], "mesh_s": t_mesh, "total_s": time.perf_counter() - t_start},
        "csv": str(paths["csv"]),
        "inputs": provenance.provenance({
            "materials": materials.to_dict(), "mesh": getattr(rve, "path", None),
            "mesh_sha256": getattr(rve, "sha256", None), "mesh_source": source.to_dict(),
            "mesh_report": getattr(rve, "report", {}), "strain_path": params.path.to_dict(),
            "options": params.explicit.to_dict(), "strength": params.to_dict(), "t_end": params.end_time,
            "n_output": params.n_output, "stop_drop": params.stop_drop}, ranks=comm.size),
    })
    if comm.rank == 0:
        if params.fields is not None:
            provenance.write_json(Path(params.fields) / "fields.json", {**result["fields"], "inputs": result["inputs"]})
        provenance.write_json(paths["json"], result)
        if paths.get("png"):
            rate = "static" if params.static else f"rate {params.rate:g} 1/s"
            plot_curve(paths["csv"], paths["png"], title=f"theta {params.theta_deg:g} deg, {rate}, {params.explicit.bc}")
        p = result["peak"]
        m = sr.model
        if params.static:
            print(f"static peak sig11 {p['sig11'] / 1e6:.2f} MPa, sig22 {p['sig22'] / 1e6:.2f} MPa ({result['steps']} "
                  f"load steps, {result['solves']} solves, energy error {result['energy_balance_error']:.2e} to the "
                  f"peak, {result['energy_balance_error_max']:.2e} over the run, dissipated "
                  f"{result['dissipated_end']:.4g} J/m, crack length {result['crack_length'] * 1e3:.3g} mm) -> "
                  f"{paths['json']}, {paths['csv']}")
        else:
            print(f"peak sig11 {p['sig11'] / 1e6:.2f} MPa, sig22 {p['sig22'] / 1e6:.2f} MPa at t {p['t']:.4g} s "
                  f"({m.nstep} steps, dt {m.dt:.3g} s = {m.dt / m.dt_crit:.2f} dt_crit, energy error "
                  f"{result['energy_balance_error']:.2e} to the peak, {result['energy_balance_error_max']:.2e} "
                  f"over the run) -> {paths['json']}, {paths['csv']}")
        for line in result_warnings(result):
            print(f"rvehom strength: warning: {line}", file=sys.stderr)
        later = result.get("peak_later_top")
        lim = (result.get("popin") or {}).get("limit")
        if later and not quiet:
            why = (f"after row {result['peak_index']}, from which the explicit continuation found the crack to run "
                   "through the cell; the peak is not taken after it (docs/static.md 'Pop-in')" if lim is not None else
                   "after a snap-back dip; the peak is the top before the dip (docs/static.md 'Stop rule')")
            print(f"rvehom strength: note: the path reloaded to {later['measure_Pa'] / 1e6:.2f} MPa (loading "
                  f"stress, row {later['row']}) {why}", file=sys.stderr)
        why_not = (result.get("popin") or {}).get("reason")
        if why_not and not quiet:
            print(f"rvehom strength: note: no pop-in continuation: {why_not}; the peak is the top before the "
                  "first dip below half the maximum (docs/static.md 'Pop-in')", file=sys.stderr)
        if str(result.get("peak_source", "")).startswith("explicit") and not quiet:
            print(f"rvehom strength: note: the peak is the top of the explicit continuation "
                  f"({result['popin'].get('rate_per_s', 10):g} 1/s) from row {result['peak_index']} of the static "
                  "path (docs/static.md 'Pop-in')", file=sys.stderr)
        first = result.get("peak_first_top")
        if first and not quiet:
            print(f"rvehom strength: note: a crack popped in at {first['measure_Pa'] / 1e6:.2f} MPa (loading stress, "
                  f"row {first['row']}) and the path reloaded to the peak; where a faster loading lets that crack "
                  "run on, the strength is the lower value (docs/static.md 'Pop-in')", file=sys.stderr)
        if params.static and not quiet:
            for line in result.get("notes") or []:          # the path's own notes (the energy one among them)
                print(f"rvehom strength: note: {line}", file=sys.stderr)
        note = (result.get("refinement") or {}).get("note")
        if note and not quiet:
            print(f"rvehom strength: note: {note}", file=sys.stderr)
    return sr


def result_warnings(result: dict) -> list[str]:
    """The lines a user must see about a result: no peak, not an RVE in time, initial slope."""
    out = []
    if not result.get("peak_found", True):
        out.append(f"no peak found: {result['peak_note']}; the 'peak' is the largest row, not a strength")
    v = result.get("rve_validity")
    if v and v["verdict"] != "valid":
        out.append(f"not an RVE in time: time to peak / wave transit = {v['ratio']:.2f} (needs >= "
                   f"{v['thresholds']['ratio_min']:g}), kinetic / internal energy at the peak = "
                   f"{v['kinetic_over_internal_at_peak']:.3f} (needs <= {v['thresholds']['kinetic_over_internal_max']:g}): "
                   f"the curve is the structural response of one cell, not a material property")
    s = result.get("initial_slope", {})
    if s.get("flag"):
        out.append(s["flag"])
    return out
