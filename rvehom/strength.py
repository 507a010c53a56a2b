"""One strength run (explicit dynamics, optionally with discrete fracture): parameters, result,
checkpoints. The library side of `rvehom strength` and of every sweep case. SI units.

    params = StrengthParams(theta_deg=45, rate=100, strain_end=2e-3, stop_drop=0.8)
    run = run_strength(rve, materials, params, csv="curve.csv")
    run.result["peak"]["sig11"]

The CSV is written row by row (flushed), so a run stopped by a blow-up keeps its history; the
result dict (peak, dt, dt_crit, energy balance up to the peak and over the whole run, timings)
is what `rvehom strength` writes as JSON, with its inputs.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import assess, provenance
from .averaging import CurveWriter, columns_block, curve_columns, find_peak, loading_measure, max_energy_error
from .elastic import homogenise
from .crack.hook import FractureParams, finish_fracture, make_fracture_hook
from .errors import InputError, check_range
from .materials import check_plane, in_plane
from .explicit import ExplicitOptions, ExplicitRVE
from .loading import StrainPath
from .refine import check_band_limit, check_refine_mode, refine_if_needed
from .source import MeshSource
from .strength_run import DEFAULT_STRAIN_END, StrengthRun

MIN_STEPS = 20             # a run shorter than this cannot resolve a peak: refused (peak_found flags the rest)
MAX_STEPS = 2e7            # a longer run needs force=True (--force)
CELL_UPDATES_PER_S = 3e7   # for the time estimate of a run (bench/RESULTS.md "Explicit")


@dataclass(frozen=True)
class StrengthParams:
    """Everything that defines one strength run besides the mesh and the materials.

    theta_deg: macro-strain angle (eq 27); rate: strain rate (1/s); the run ends at t_end (s) or
    when the strain magnitude reaches strain_end (default 2e-3), or once the loading stress fell
    by stop_drop of its peak; n_output rows; explicit options; fracture: FractureParams (None: smeared
    damage only); picture: PNG of the deformed cell over its damage; crack_dir: VTU crack lines;
    refine: split brittle cells wider than the crack-band snap-back size first (rvehom.refine, 2D),
    False keeps the mesh and the law's strength reduction of those cells (with its warning);
    direction: a 3D cell's Voigt strain direction (six numbers), instead of theta; fields: a folder
    for the field files of the n_output rows (rvehom.fields, XDMF; one file per mesh stage); plane:
    a 2D cell in plane strain (default) or plane stress (rvehom.materials.in_plane);
    static: the quasi-static path (rvehom.static: no mass, no inertia; rate unused);
    refine_h: a finer refinement target (m, or "auto": a third of the snap-back size): every cell
    with a band width at or above it is split too (rvehom.refine band_limit: "auto" is a third of
    it in uniform rounds on a quasi-uniform mesh, a sixth in local rounds on a graded one;
    docs/static.md "Objectivity"); refine_mode:
    "auto" (uniform rounds for refine_h "auto" on a quasi-uniform mesh, else local), "local" or
    "uniform" (rvehom.refine mode, docs/refine.md "Modes"); popin: the static path's pop-in
    continuations (rvehom.static.PopinWatch: "stretch", "always", "reload" or "off"; docs/static.md
    "Pop-in")."""

    theta_deg: float = 0.0
    rate: float = 100.0
    t_end: float | None = None
    strain_end: float | None = None
    stop_drop: float | None = None
    n_output: int = 200
    explicit: ExplicitOptions = field(default_factory=ExplicitOptions)
    fracture: FractureParams | None = None
    picture: str | None = None
    crack_dir: str | None = None
    refine: bool = True
    direction: tuple | None = None
    fields: str | None = None
    plane: str = "strain"
    static: bool = False
    refine_h: float | str | None = None
    refine_mode: str = "auto"
    popin: str = "stretch"

    def __post_init__(self):
        from .popin import POPIN_MODES
        if self.popin not in POPIN_MODES:
            raise InputError("--popin", self.popin, f"one of {POPIN_MODES}")
        if self.popin != POPIN_MODES[0] and not self.static:
            raise InputError("--popin", self.popin, "the default with an explicit run (--rate)",
                             "the continuations belong to the static path (--static)")
        check_range("--rate", self.rate, 0.0, 1e6, lo_open=True)
        if self.refine_h is not None:
            object.__setattr__(self, "refine_h", check_band_limit("--refine-h", self.refine_h))
            if not self.refine:
                raise InputError("--refine-h", self.refine_h, "none with --no-refine")
        check_refine_mode("--refine-mode", self.refine_mode)
        if self.refine_mode != "auto" and not self.refine:
            raise InputError("--refine-mode", self.refine_mode, "auto (the default) with --no-refine")
        check_plane(self.plane)
        check_range("--n-output", self.n_output, 1, 1e6)
        if self.stop_drop is not None:
            check_range("--stop-drop", self.stop_drop, 0.0, 1.0, lo_open=True, hi_open=True)
        if self.t_end is not None and self.strain_end is not None:
            raise InputError("--t-end/--strain-end", (self.t_end, self.strain_end), "only one of them")
        check_range("--t-end", self.end_time, 0.0, None, lo_open=True)

    @property
    def path(self) -> StrainPath:
        """The macro-strain path of a 2D cell (or of a 3D one given by theta)."""
        return self.strain_path(3 if self.direction is not None else 2)

    def strain_path(self, dim: int) -> StrainPath:
        """The macro-strain path on a dim-D cell."""
        return StrainPath(self.theta_deg, self.rate, dim=dim, components=self.direction)

    @property
    def end_time(self) -> float:
        """The run's end time, s."""
        if self.t_end is not None:
            return float(self.t_end)
        return self.path.time_for_strain(self.strain_end if self.strain_end is not None else DEFAULT_STRAIN_END)

    def to_dict(self) -> dict:
        """Plain dict for result files and hashes."""
        return asdict(self)


# ---------------------------------------------------------------------------------------
# checkpoints

@dataclass(frozen=True)
class Checkpoint:
    """Checkpoint file (one per rank in parallel), steps between saves, resume flag."""

    path: str
    every: int = 0
    resume: bool = False

    def __post_init__(self):
        check_range("--checkpoint-every", self.every, 0, 1e12)

    def rank_path(self, comm) -> Path:
        """This rank's file."""
        b = Path(self.path)
        return b if comm.size == 1 else b.with_name(f"{b.stem}.rank{comm.rank}of{comm.size}{b.suffix}")

    def other_rank_counts(self, comm) -> list[int]:
        """Rank counts of checkpoint files of this name written by runs on other rank counts."""
        b = Path(self.path)
        found = {int(p.name[len(b.stem) + 1:].split("of")[1].split(".")[0])
                 for p in b.parent.glob(f"{b.stem}.rank*of*{b.suffix}")}
        if b.exists():
            found.add(1)
        found.discard(comm.size)
        return sorted(found)


def checkpoint_key(rve, materials, params: StrengthParams, ranks: int, field: dict | None = None) -> dict:
    """Everything that changes the state of a run (a resumed run must match it field by field);
    the run length, output rows and stop rule do not, so a run can be resumed to a later end.
    field: the per-tile strength field's info (model.strength_field), when a phase scatters."""
    mats = materials.to_dict() if hasattr(materials, "to_dict") else {str(k): m.to_dict() for k, m in materials.items()}
    return json.loads(json.dumps({
        "mesh_sha256": getattr(rve, "sha256", None), "cells": int(rve.mesh.topology.index_map(2).size_global),
        "refine": params.refine, "refined_digest": rve.report.get("refine", {}).get("digest"),
        **({"refine_h": params.refine_h, "refine_h_phases": "all"} if params.refine_h is not None else {}),
        **({"refine_mode": params.refine_mode} if params.refine_h == "auto" or params.refine_mode != "auto" else {}),
        "materials": mats, "theta_deg": params.theta_deg, "rate": params.rate,
        # power_rtol acts only after a remesh (fracture, which cannot be checkpointed): left out, so
        # checkpoints written before it existed still resume
        "explicit": {k: v for k, v in params.explicit.to_dict().items() if k != "power_rtol"}, "ranks": int(ranks),
        **({"plane": params.plane} if params.plane != "strain" else {}),
        **({"strength_field": {k: {f: v[f] for f in ("m", "seed", "tiles", "digest")} for k, v in field.items()}}
           if field else {})}, default=str))


def _key_text(key: dict) -> str:
    return json.dumps(key, sort_keys=True, default=str)


def save_checkpoint(path: Path, model: ExplicitRVE, key: dict) -> None:
    """Atomic per-rank checkpoint: state + rows so far + the key it belongs to."""
    d = model.state_dict()
    cols = sorted(model.rows[0]) if model.rows else []
    rows = np.array([[r[c] for c in cols] for r in model.rows], float) if model.rows else np.zeros((0, 0))
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.npz")
    try:
        np.savez(tmp, key=_key_text(key), row_cols=np.array(cols), rows=rows, **d)
        os.replace(tmp, path)
    except OSError as e:
        raise OSError(e.errno, f"cannot write the checkpoint {path}: {e.strerror}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    provenance.remove_stale_temporaries(path)


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted names of the entries that differ between two nested dicts."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k} ({a!r} -> {b!r})")
    return out


def load_checkpoint(path: Path, model: ExplicitRVE, key: dict) -> bool:
    """Restore a checkpoint if it exists; refused (InputError naming what differs) when it belongs
    to another run; True if restored."""
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        old = json.loads(str(d["key"]))
    except (OSError, ValueError, KeyError) as e:
        raise InputError("--checkpoint", str(path), "a checkpoint written by rvehom strength",
                         f"cannot read it: {type(e).__name__}") from None
    new = json.loads(_key_text(key))
    diff = _differences(old, new)
    if diff:
        raise InputError("--resume", str(path), "a checkpoint of the same mesh, materials, options and rank count",
                         "differs in " + "; ".join(diff[:6]) + ("; ..." if len(diff) > 6 else "")
                         + ": delete it or drop --resume")
    model.load_state(d)
    cols = [str(c) for c in d["row_cols"]]
    model.rows[:] = [dict(zip(cols, map(float, r))) for r in d["rows"]]
    for r in model.rows:
        r["damaged_cells"] = int(r["damaged_cells"])
    return True


# ---------------------------------------------------------------------------------------
# the run

def assess_result(result: dict, rows: list, path: StrainPath, model: ExplicitRVE, rve, materials,
                  plane: str = "strain") -> None:
    """Add peak_found, the implicit C* of the same mesh, the initial-slope check and the RVE
    validity in time (rvehom.assess) to an explicit result (collective: one elastic solve)."""
    peak = find_peak(rows, path.direction)
    result.update(assess.peak_status(rows, path.direction, peak))
    bc = model.options.bc
    el = homogenise(rve, materials if hasattr(materials, "by_tag") else None, bc=bc, plane=plane)
    C = np.asarray(el.C, float)
    result["elastic"] = {"C_Pa": C.tolist(), "E_star_Pa": el.E_star, "nu_star": el.nu_star, "bc": bc,
                         "plane": plane,
                         "source": "implicit homogenisation of the same mesh (rvehom.elastic)"}
    result["initial_slope"] = assess.initial_slope(rows, path.direction, C)
    rho = assess.mean_density(model.materials, model.cell_tag, model.cell_area, model.comm)
    result["rve_validity"] = assess.rve_validity(rows, peak, C, rho, rve.lengths, model.KE_aff)


def check_run_size(model: ExplicitRVE, t_end: float, force: bool = False) -> dict:
    """The run's estimated steps and time; refused (InputError) when too short to resolve a
    peak, or above MAX_STEPS without force."""
    steps = t_end / model.dt
    cells = model.comm.allreduce(model.nc)
    est = {"steps": steps, "cells": cells, "time_s": steps * cells / CELL_UPDATES_PER_S}
    if steps < MIN_STEPS:
        raise InputError("--strain-end/--t-end with --rate", f"{t_end:.3g} s of simulated time",
                         f"a run of at least {MIN_STEPS} steps (this one: {steps:.3g} steps of dt = {model.dt:.3g} s)",
                         "raise the strain end or lower the rate")
    if steps > MAX_STEPS and not force:
        raise InputError("--rate", model.path.rate, f"a run of at most {MAX_STEPS:.0e} steps without --force",
                         f"this one needs ~{steps:.3g} steps on {cells} cells, ~{est['time_s'] / 3600:.3g} h; "
                         f"a quasi-static strength needs no inertia: --static")
    return est


def run_strength(rve, materials, params: StrengthParams, csv, *, progress: bool = False,
                 checkpoint: Checkpoint | None = None, on_setup=None, force: bool = False) -> StrengthRun:
    """One strength pass on rve's communicator (any, e.g. a sweep's sub-communicator).

    rve: RVEMesh on that communicator; materials: MaterialSet or {tag: Material}; csv: curve file
    (written row by row); checkpoint: save every k steps / resume from it (not with fracture);
    force: run beyond MAX_STEPS;
    on_setup(warnings) is called once the model is set up (e.g. to print its warnings). Warnings
    of the model set-up are captured and returned. Collective over rve.mesh.comm.
    params.static: the quasi-static path (rvehom.static.run_static; no checkpoints)."""
    if params.static:
        from .static import run_static
        if checkpoint is not None:
            raise InputError("--checkpoint", checkpoint.path, "a run without --static",
                             "a static run is not checkpointed (it is short: rerun it)")
        if params.fracture is not None:
            raise InputError("--fracture", True, "a run without --static", "the static path is smeared damage only")
        return run_static(rve, materials, params, csv, progress=progress, on_setup=on_setup)
    comm = rve.mesh.comm
    dim = rve.mesh.topology.dim
    path = params.strain_path(dim)
    if dim == 3 and params.fracture is not None:
        raise InputError("--fracture", True, "a 2D cell", "discrete fracture is 2D only; a 3D cell runs smeared damage")
    if checkpoint is not None and params.fracture is not None:
        raise InputError("--checkpoint", checkpoint.path, "a run without --fracture",
                         "the cracked topology is not checkpointed")
    if dim == 3 and params.plane != "strain":
        raise InputError("--plane", params.plane, "'strain' (the default) for a 3D cell", "plane stress is 2D")
    given = materials
    materials = in_plane(materials, params.plane)     # plane stress: the phases' reduced in-plane moduli
    t0 = time.perf_counter()
    rve, refinement = refine_if_needed(rve, materials, params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = ExplicitRVE(rve, materials, path, params.explicit)
    estimate = check_run_size(model, params.end_time, force)
    hook = None
    if params.fracture is not None:
        hook = make_fracture_hook(params.fracture, model, rve, materials, params.explicit.bc, params.crack_dir)
        model.add_row_field("opened_facets", lambda m: hook.n_opened)
    columns = curve_columns(dim) + (("contact", "opened_facets") if hook is not None else ())
    warns = [str(w.message) for w in caught]
    if hasattr(materials, "ceramic"):
        warns += MeshSource.check_phases(rve, materials, warn=False)
    if on_setup is not None:
        on_setup(warns)
    resumed = False
    if checkpoint is not None:
        key = checkpoint_key(rve, materials, params, comm.size, model.strength_field)
        ck = checkpoint.rank_path(comm)
        if checkpoint.resume:
            if not ck.exists() and checkpoint.other_rank_counts(comm):
                raise InputError("--resume", checkpoint.path, f"a checkpoint written on {comm.size} rank(s)",
                                 f"found only checkpoints of {checkpoint.other_rank_counts(comm)} rank(s): resume "
                                 "on that rank count (the state is partitioned), or drop --resume")
            resumed = load_checkpoint(ck, model, key)
        if checkpoint.every > 0:
            model.add_callback(lambda m: save_checkpoint(ck, m, key), every=checkpoint.every)
    writer = curve = CurveWriter(csv, comm, columns=columns)
    if params.fields is not None:
        from .fields import StrengthFields
        writer = StrengthFields(writer, model, params.fields)
    stop = None
    if params.stop_drop is not None:
        def stop(m, row):
            s = loading_measure(m.rows, path.direction)
            return s.max() > 0 and s[-1] < (1.0 - params.stop_drop) * s.max()
    try:
        for r in model.rows:                   # resumed rows first (no fields: their state is gone)
            curve.write(r)
        hist = model.run(params.end_time, writer=writer, n_output=params.n_output, progress=progress, stop=stop)
    finally:
        writer.close()
    peak = find_peak(hist.rows, path.direction)
    result = {
        "peak": {k: v for k, v in peak.items() if k.startswith(("sig", "eps")) or k == "t"}, "dim": dim,
        "peak_index": peak["index"], "theta_deg": path.theta_deg, "rate": path.rate, "bc": params.explicit.bc,
        "plane": params.plane if dim == 2 else None,
        "direction": list(path.direction), "method": "explicit",
        "dt": model.dt, "dt_crit": model.dt_crit, "dt_crit_element_bound": model.dt_crit_element,
        "steps": model.nstep, "rows": len(hist.rows), "t_end": hist.rows[-1]["t"],
        "energy_balance_error": max_energy_error(hist.rows, until_t=peak["t"]),
        "energy_balance_error_max": max_energy_error(hist.rows),
        "energy_balance_error_end": float(hist.rows[-1].get("energy_error", np.nan)),
        "energy_residual_over_work_at_peak": hist.rows[peak["index"]].get("energy_error_work"),
        "post_peak_drop": peak["post_peak_drop"], "peak_at_end": peak["at_end"],
        "damaged_cells": hist.rows[-1]["damaged_cells"], "dissipated_end": hist.rows[-1]["dissipated"],
        "model": model.info(), "warnings": warns, "resumed": resumed, "estimate": estimate,
        "refinement": refinement,
        "timings": {**hist.timings, "run_s": time.perf_counter() - t0},
        "columns": columns_block(columns, dim),
    }
    if model.strength_field is not None:
        result["strength_field"] = model.strength_field
    if params.fields is not None:
        result["fields"] = {**writer.index(), "folder": str(params.fields)}
    finish_fracture(hook, model, params.picture, result)
    assess_result(result, hist.rows, path, model, rve, given, params.plane if dim == 2 else "strain")
    return StrengthRun(model, hist, peak, hook, columns, result, list(caught))

