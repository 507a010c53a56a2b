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

from .averaging import CSV_COLUMNS, CurveWriter, find_peak, loading_measure, max_energy_error
from .crack.hook import FractureParams, finish_fracture, make_fracture_hook
from .errors import InputError, check_range
from .explicit import ExplicitOptions, ExplicitRVE
from .loading import StrainPath

DEFAULT_STRAIN_END = 2.0e-3


@dataclass(frozen=True)
class StrengthParams:
    """Everything that defines one strength run besides the mesh and the materials.

    theta_deg: macro-strain angle (eq 27); rate: strain rate (1/s); the run ends at t_end (s) or
    when the strain magnitude reaches strain_end (default 2e-3), or once the loading stress fell
    by stop_drop of its peak; n_output rows; explicit options; fracture: FractureParams (None: smeared
    damage only); picture: PNG of the deformed cell over its damage; crack_dir: VTU crack lines."""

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

    def __post_init__(self):
        check_range("--rate", self.rate, 0.0, 1e6, lo_open=True)
        check_range("--n-output", self.n_output, 1, 1e6)
        if self.stop_drop is not None:
            check_range("--stop-drop", self.stop_drop, 0.0, 1.0, lo_open=True, hi_open=True)
        if self.t_end is not None and self.strain_end is not None:
            raise InputError("--t-end/--strain-end", (self.t_end, self.strain_end), "only one of them")
        check_range("--t-end", self.end_time, 0.0, None, lo_open=True)

    @property
    def path(self) -> StrainPath:
        """The macro-strain path."""
        return StrainPath(self.theta_deg, self.rate)

    @property
    def end_time(self) -> float:
        """The run's end time, s."""
        if self.t_end is not None:
            return float(self.t_end)
        return self.path.time_for_strain(self.strain_end if self.strain_end is not None else DEFAULT_STRAIN_END)

    def to_dict(self) -> dict:
        """Plain dict for result files and hashes."""
        return asdict(self)


@dataclass
class StrengthRun:
    """A finished run: the model, its history and peak, the fracture hook (or None), the CSV
    columns, the result fields (JSON) and the set-up warnings."""

    model: ExplicitRVE
    hist: object
    peak: dict
    hook: object
    columns: tuple
    result: dict
    warnings: list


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


def checkpoint_key(rve, materials, params: StrengthParams, ranks: int) -> dict:
    """Everything that changes the state of a run (a resumed run must match it field by field);
    the run length, output rows and stop rule do not, so a run can be resumed to a later end."""
    mats = materials.to_dict() if hasattr(materials, "to_dict") else {str(k): m.to_dict() for k, m in materials.items()}
    return json.loads(json.dumps({
        "mesh_sha256": getattr(rve, "sha256", None), "cells": int(rve.mesh.topology.index_map(2).size_global),
        "materials": mats, "theta_deg": params.theta_deg, "rate": params.rate,
        "explicit": params.explicit.to_dict(), "ranks": int(ranks)}, default=str))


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
    finally:
        if tmp.exists():
            tmp.unlink()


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

def run_strength(rve, materials, params: StrengthParams, csv, *, progress: bool = False,
                 checkpoint: Checkpoint | None = None, on_setup=None) -> StrengthRun:
    """One strength pass on rve's communicator (any, e.g. a sweep's sub-communicator).

    rve: RVEMesh on that communicator; materials: MaterialSet or {tag: Material}; csv: curve file
    (written row by row); checkpoint: save every k steps / resume from it (not with fracture);
    on_setup(warnings) is called once the model is set up (e.g. to print its warnings). Warnings
    of the model set-up are captured and returned. Collective over rve.mesh.comm."""
    comm = rve.mesh.comm
    path = params.path
    if checkpoint is not None and params.fracture is not None:
        raise InputError("--checkpoint", checkpoint.path, "a run without --fracture",
                         "the cracked topology is not checkpointed")
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = ExplicitRVE(rve, materials, path, params.explicit)
    hook = None
    if params.fracture is not None:
        hook = make_fracture_hook(params.fracture, model, rve, materials, params.explicit.bc, params.crack_dir)
        model.add_row_field("opened_facets", lambda m: hook.n_opened)
    columns = CSV_COLUMNS + (("contact", "opened_facets") if hook is not None else ())
    warns = [str(w.message) for w in caught]
    if on_setup is not None:
        on_setup(warns)
    resumed = False
    if checkpoint is not None:
        key = checkpoint_key(rve, materials, params, comm.size)
        ck = checkpoint.rank_path(comm)
        if checkpoint.resume:
            resumed = load_checkpoint(ck, model, key)
        if checkpoint.every > 0:
            model.add_callback(lambda m: save_checkpoint(ck, m, key), every=checkpoint.every)
    writer = CurveWriter(csv, comm, columns=columns)
    stop = None
    if params.stop_drop is not None:
        def stop(m, row):
            s = loading_measure(m.rows, path.direction)
            return s.max() > 0 and s[-1] < (1.0 - params.stop_drop) * s.max()
    try:
        for r in model.rows:                   # resumed rows first
            writer.write(r)
        hist = model.run(params.end_time, writer=writer, n_output=params.n_output, progress=progress, stop=stop)
    finally:
        writer.close()
    peak = find_peak(hist.rows, path.direction)
    result = {
        "peak": {k: peak[k] for k in ("sig11", "sig22", "sig12", "eps11", "eps22", "eps12", "t")},
        "peak_index": peak["index"], "theta_deg": path.theta_deg, "rate": path.rate, "bc": params.explicit.bc,
        "direction": list(path.direction), "method": "explicit",
        "dt": model.dt, "dt_crit": model.dt_crit, "dt_crit_element_bound": model.dt_crit_element,
        "steps": model.nstep, "rows": len(hist.rows), "t_end": hist.rows[-1]["t"],
        "energy_balance_error": max_energy_error(hist.rows, until_t=peak["t"]),
        "energy_balance_error_max": max_energy_error(hist.rows),
        "energy_balance_error_end": float(hist.rows[-1].get("energy_error", np.nan)),
        "energy_residual_over_work_at_peak": hist.rows[peak["index"]].get("energy_error_work"),
        "post_peak_drop": peak["post_peak_drop"], "peak_at_end": peak["at_end"],
        "damaged_cells": hist.rows[-1]["damaged_cells"], "dissipated_end": hist.rows[-1]["dissipated"],
        "model": model.info(), "warnings": warns, "resumed": resumed,
        "timings": {**hist.timings, "run_s": time.perf_counter() - t0},
        "columns": list(columns),
    }
    finish_fracture(hook, model, params.picture, result)
    return StrengthRun(model, hist, peak, hook, columns, result, list(caught))

