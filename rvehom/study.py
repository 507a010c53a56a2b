"""A whole study from one TOML file: mesh -> elastic -> sweep -> fit -> report, each stage cached
by the hash of its inputs. The library side of `rvehom run`. SI units.

    study = load_study("study.toml")
    for p in plan_study(study, "out/study"):       # what would run, with estimates (nothing runs)
        print(p.key, p.status, p.cells, p.steps, p.time_s)
    record = run_study(study, "out/study")         # runs what changed; writes out/study/study.json

Only the stages a study asks for are built: a `[mesh]` (or `[[meshes]]`) table alone builds the
cells; `[elastic]`, `[sweep]`, `[fit]` and `[report]` tables ask for those stages (docs/study.md).
A stage's hash covers its own inputs, the digests of the stage outputs it reads and the rvehom
version; it is cached when `DIR/stages/<key>.json` records that hash and every output it lists
still has its recorded SHA-256. What each stage's hash covers:

    mesh-<label>     the .msh file's SHA-256 (a file), or config, vf, h, h_ceramic, side (built)
    elastic-<label>  the mesh, E and nu of each phase, bc, degree, solver, rtol
    sweep            the meshes, every material value, the load/explicit/fracture/output tables
    fit              the sweep's results and the fit options
    report           every other stage's outputs and the report options

so a changed ceramic f_t re-runs sweep and fit, not mesh and elastic; a changed E re-runs
elastic, sweep and fit. Inside a sweep that re-runs, cases whose own hash is unchanged are kept
(rvehom.sweep). Collective over the communicator: rank 0 decides and writes, every rank computes.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from . import __version__, provenance
from .averaging import read_curve
from .errors import InputError, check_range
from .loading import BC_KINDS
from .materials import MaterialSet, check_plane, load_materials
from .source import MeshSource

#: stage kinds in the order they run
STAGES = ("mesh", "elastic", "sweep", "fit", "report")
#: keys allowed in each study table ("" is the top level); [report] passes its keys to the builder
STUDY_KEYS = {
    "": {"name", "description", "mesh", "meshes", "materials", *STAGES[1:]},
    "elastic": {"bc", "degree", "solver", "rtol", "plane"},
    "sweep": {"load", "explicit", "fracture", "output", "ranks_per_case"},
    "fit": {"out_of_plane", "min_drop", "reference_rate", "reference_sigma_t", "rate0", "dilation_window", "name"},
}
#: defaults of the [elastic] and [fit] tables (the `rvehom elastic` / `rvehom fit` defaults)
ELASTIC_DEFAULTS = {"bc": "periodic", "degree": 1, "solver": "direct", "rtol": 1e-12}
FIT_DEFAULTS = {"out_of_plane": "ignore", "min_drop": 0.05, "reference_rate": None, "reference_sigma_t": None,
                "rate0": 1.0, "dilation_window": 1.0, "name": "ceramic_composite_hom"}

# the time model of --dry-run, measured with `rvehom run` on this 2-core machine at load 5-8 (whole
# strength runs with damage and outputs; the bare step of bench/RESULTS.md is up to 20x faster idle)
MESH_CELLS_PER_S = 5e3          # gmsh build of a cell with its checks (0.2-9 s for 1.1k-19k cells)
MESH_CHECK_CELLS_PER_S = 2e4    # the checks of a given .msh (0.3 s for 2.5k cells)
ELASTIC_FIXED_S = 0.5           # mesh load and compiled forms of one elastic solve
ELASTIC_DOFS_PER_S = 6e4        # P1 periodic MUMPS (bench/RESULTS.md peer table: 266802 dofs in 4.1 s)
CASE_S_PER_CELL = 3e-4          # a case's mesh load, model set-up, dt_crit and elastic check (0.5-2.6 s)
STEP_FIXED_S = 2e-3             # per explicit step: 2.3-4.1 ms at 2.5k cells, 7.6 ms at 13k cells
STEP_CELL_UPDATES_PER_S = 2.4e6
CELL_GROWTH = 1.35              # gmsh cells / size-field count: 1.26-1.44, 7 default cells (bench/study_estimates.py)
DT_OVER_H = 0.4                 # element-bound dt x P-wave speed / polymer h: 0.37-0.56 (same script)


class ReportStage(Protocol):
    """Builds the study report from the finished stages: (study, {stage key: record}, folder) -> files."""

    def __call__(self, study: "Study", records: dict, out_dir: Path) -> list[Path]: ...


@dataclass(frozen=True)
class Study:
    """A parsed study: its cells, material tables and the stage tables it asks for (None: not asked)."""

    name: str
    meshes: tuple
    materials: dict = field(default_factory=dict)
    elastic: dict | None = None
    sweep: dict | None = None
    fit: dict | None = None
    report: dict | None = None
    path: str | None = None
    sha256: str | None = None
    base: str = "."

    def material_set(self) -> MaterialSet:
        """The phases: Table 1 defaults with the study's [materials] tables applied."""
        return load_materials(None, self.materials, override_name="study materials.{phase}.{key}")


@dataclass(frozen=True)
class Stage:
    """One unit of work: its key (e.g. elastic-rectangular_95), kind, mesh label, own inputs, upstream keys."""

    key: str
    kind: str
    label: str | None
    inputs: dict
    needs: tuple = ()


@dataclass
class PlanEntry:
    """What --dry-run says about a stage: status (run / cached / not available), cells, steps, time (s)."""

    key: str
    kind: str
    status: str
    cells: int | None = None
    steps: tuple | None = None
    time_s: float | None = None
    note: str = ""
    counted: bool = False          # cells counted on the mesh file (else estimated)


# ---------------------------------------------------------------------------------------
# reading a study

def _table(data: dict, key: str, where: str) -> dict | None:
    """A stage table (None when absent); its keys checked against STUDY_KEYS."""
    t = data.get(key)
    if t is None:
        return None
    if not isinstance(t, dict):
        raise InputError(f"study {where}", t, "a table")
    allowed = STUDY_KEYS.get(key)
    if allowed is not None and set(t) - allowed:
        raise InputError(f"study {where} keys", sorted(set(t) - allowed), f"a subset of {sorted(allowed)}")
    return dict(t)


def _check_elastic(t: dict) -> dict:
    """The [elastic] table with its defaults, validated."""
    from .elastic import DEGREES, SOLVER_CHOICES
    e = {**ELASTIC_DEFAULTS, **t}
    for k, allowed in (("bc", BC_KINDS), ("degree", DEGREES), ("solver", SOLVER_CHOICES)):
        if e[k] not in allowed or isinstance(e[k], bool):
            raise InputError(f"study elastic.{k}", e[k], f"one of {list(allowed)}")
    e["rtol"] = check_range("study elastic.rtol", e["rtol"], 0.0, 1.0, lo_open=True, hi_open=True)
    if "plane" in e:                 # only when given: plane-strain stage hashes stay as they were
        check_plane(e["plane"], "study elastic.plane")
    return e


def _check_fit(t: dict) -> dict:
    """The [fit] table with its defaults, validated (the options of `rvehom fit`)."""
    f = {**FIT_DEFAULTS, **t}
    oop = f["out_of_plane"]
    if oop not in ("ignore", "zero"):
        check_range("study fit.out_of_plane", oop, -1.0, 0.5, lo_open=True, hi_open=True)
    f["min_drop"] = check_range("study fit.min_drop", f["min_drop"], 0.0, 1.0, lo_open=True, hi_open=True)
    for k in ("reference_rate", "reference_sigma_t", "rate0", "dilation_window"):
        if k == "reference_rate" and f[k] == "static":     # the quasi-static rate key
            continue
        if f[k] is not None:
            f[k] = check_range(f"study fit.{k}", f[k], 0.0, None, lo_open=True)
    if not isinstance(f["name"], str) or not f["name"]:
        raise InputError("study fit.name", f["name"], "a card name (text)")
    return f


def parse_study(data: dict, base: Path | str = ".", path: str | None = None, sha256: str | None = None) -> Study:
    """Validate a study dict (the TOML's content) into a Study; relative mesh files from base."""
    bad = set(data) - STUDY_KEYS[""]
    if bad:
        raise InputError("study top-level keys", sorted(bad), f"a subset of {sorted(STUDY_KEYS[''])}")
    if ("mesh" in data) == ("meshes" in data):
        raise InputError("study mesh", None, "either a [mesh] table or a [[meshes]] list")
    mlist = [data["mesh"]] if "mesh" in data else data["meshes"]
    if not isinstance(mlist, list) or not mlist:
        raise InputError("study meshes", mlist, "a non-empty list of mesh tables")
    meshes = tuple(MeshSource.from_table(m, base, where="study mesh") for m in mlist)
    labels = [m.name for m in meshes]
    if len(set(labels)) != len(labels):
        raise InputError("study mesh labels", labels, "distinct labels (set label = ...)")
    mats = data.get("materials", {})
    if not isinstance(mats, dict) or set(mats) - {"ceramic", "polymer"}:
        raise InputError("study materials tables", mats, "[materials.ceramic] and/or [materials.polymer]")
    elastic, sweep, fit, report = (_table(data, k, k) for k in STAGES[1:])
    if fit is not None and sweep is None:
        raise InputError("study fit", fit, "a study with a [sweep] table too", "the fit reads the sweep's cases")
    study = Study(name=str(data.get("name", Path(path).stem if path else "study")), meshes=meshes,
                  materials=mats, elastic=None if elastic is None else _check_elastic(elastic), sweep=sweep,
                  fit=None if fit is None else _check_fit(fit), report=report, path=path, sha256=sha256,
                  base=str(base))
    study.material_set()                                   # validates now
    if sweep is not None:
        scene(study, {m.name: None for m in meshes})        # validates the sweep tables now
        rpc = sweep.get("ranks_per_case", 1)
        if isinstance(rpc, bool) or not isinstance(rpc, int) or rpc < 1:
            raise InputError("study sweep.ranks_per_case", rpc, "a whole number >= 1")
    return study


def load_study(path) -> Study:
    """Read and validate a study TOML file."""
    data, sha256 = provenance.read_toml(path, "study")
    return parse_study(data, base=Path(path).parent, path=str(path), sha256=sha256)


def scene(study: Study, mesh_files: dict):
    """The sweep Scene of a study: its [sweep] tables on the study's cells ({label: .msh path};
    None keeps the study's own mesh table, for validation)."""
    from .sweep import parse_scene
    tables = [{"file": str(f), "label": m.name} if f else _mesh_table(m)
              for m, f in ((m, mesh_files[m.name]) for m in study.meshes)]
    data = {"name": study.name, "meshes": tables, "materials": study.materials,
            **{k: v for k, v in study.sweep.items() if k != "ranks_per_case"}}
    try:
        return parse_scene(data, base=study.base, path=study.path, sha256=study.sha256)
    except InputError as e:           # the study's table names instead of the scene's
        raise InputError(e.name.replace("scene ", "study sweep.", 1), e.value, e.allowed, e.hint) from None


def _mesh_table(m: MeshSource) -> dict:
    """A MeshSource as the mesh table it came from."""
    keys = ("file", "config", "vf", "h", "h_ceramic", "side", "label")
    return {k: getattr(m, k) for k in keys if getattr(m, k) is not None}


# ---------------------------------------------------------------------------------------
# stages and their hashes

def _phase_elastic(materials: MaterialSet) -> dict:
    """E (Pa) and nu of each phase: all the elastic solve reads."""
    return {ph: {"E": getattr(materials, ph).E, "nu": getattr(materials, ph).nu} for ph in ("ceramic", "polymer")}


def stages(study: Study) -> list[Stage]:
    """The stages a study asks for, in run order."""
    from .geometry import GEOMETRY_VERSION
    mats = study.material_set()
    out = []
    for m in study.meshes:
        src = {"file_sha256": provenance.file_sha256(m.file), "units": m.units} if m.file else \
            {"config": m.config, "vf": m.vf, **m.geometry_kw(), "geometry_version": GEOMETRY_VERSION}
        out.append(Stage(f"mesh-{m.name}", "mesh", m.name, src))
    meshes = tuple(s.key for s in out)
    if study.elastic is not None:
        out += [Stage(f"elastic-{m.name}", "elastic", m.name, {"phases": _phase_elastic(mats), **study.elastic},
                      (f"mesh-{m.name}",)) for m in study.meshes]
    if study.sweep is not None:
        sc = scene(study, {m.name: None for m in study.meshes})
        out.append(Stage("sweep", "sweep", None, {
            "materials": mats.to_dict(), "thetas": sc.thetas, "rates": sc.rates, "bc": sc.bc,
            "strain_end": sc.strain_end, "t_end": sc.t_end, "stop_drop": sc.stop_drop, "refine": sc.refine,
            "explicit": sc.explicit, "fracture": sc.fracture, "n_output": sc.n_output,
            **({"plane": sc.plane} if sc.plane != "strain" else {})}, meshes))   # plane strain: hashes as before
    if study.fit is not None:
        out.append(Stage("fit", "fit", None, dict(study.fit), ("sweep",)))
    if study.report is not None:
        out.append(Stage("report", "report", None, dict(study.report), tuple(s.key for s in out)))
    return out


def stage_hash(stage: Stage, digests: dict) -> str:
    """Hash of a stage's own inputs, the digests of the outputs it reads and the rvehom version."""
    blob = {"kind": stage.kind, "inputs": stage.inputs, "upstream": {k: digests[k] for k in stage.needs},
            "rvehom": __version__}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:20]


def record_path(out_dir, key: str) -> Path:
    """The cache record of a stage: DIR/stages/<key>.json."""
    return Path(out_dir) / "stages" / f"{key}.json"


def cached_record(out_dir, key: str, h: str) -> dict | None:
    """The stage's record if it has hash h and every output it lists still has its SHA-256, else None."""
    try:
        rec = json.loads(record_path(out_dir, key).read_text())
    except (OSError, ValueError):
        return None
    if rec.get("hash") != h:
        return None
    for rel, sha in rec.get("outputs", {}).items():
        p = Path(out_dir) / rel
        if not p.is_file() or provenance.file_sha256(p) != sha:
            return None
    return rec


def mesh_file(study_or_source, out_dir) -> Path:
    """The .msh a mesh stage provides: the source file itself, or DIR/mesh/<label>.msh when built."""
    m = study_or_source
    return Path(m.file) if m.file else Path(out_dir) / "mesh" / f"{m.name}.msh"


# ---------------------------------------------------------------------------------------
# the stage runners: (stage, study, run) -> (digest, output files, summary) on every rank

@dataclass
class _Run:
    """What the stages of one run share: communicator, output folder, progress flag, the digests
    and records of the stages done so far, the report builder."""

    comm: object
    out: Path
    progress: bool
    report: ReportStage | None = None
    digests: dict = field(default_factory=dict)
    records: dict = field(default_factory=dict)

    def say(self, entry: dict) -> dict:
        """Print a stage's line (rank 0, progress on) and return the entry."""
        if self.progress and self.comm.rank == 0:
            extra = f" ({entry['time_s']:.1f} s)" if entry["status"] == "ran" else ""
            note = f": {entry['note']}" if entry.get("note") else ""
            print(f"[run] {entry['key']}: {entry['status']}{extra}{note}", flush=True)
        return entry


def _on_root(comm, fn):
    """fn() on rank 0, its value (or its error, raised on every rank) broadcast to all ranks."""
    val, err = None, None
    if comm.rank == 0:
        try:
            val = fn()
        except Exception as e:  # noqa: BLE001 - every rank raises the same error
            err = e
    val, err = comm.bcast((val, err), root=0)
    if err is not None:
        raise err
    return val


def _source(study: Study, label: str) -> MeshSource:
    """The study's mesh source of a label."""
    return next(m for m in study.meshes if m.name == label)


def _run_mesh(stage: Stage, study: Study, run: _Run):
    """Build the cell with gmsh (rank 0) or check the given file; DIR/mesh/<label>.json."""
    return _on_root(run.comm, lambda: _build_mesh(_source(study, stage.label), run.out))


def _build_mesh(m: MeshSource, out: Path):
    """The mesh stage's work on one process."""
    from . import geometry, mesh as meshmod
    path = mesh_file(m, out)
    summary = meshmod.inspect_msh(path) if m.file else geometry.build(m.config, m.vf, path, **m.geometry_kw())
    sha = provenance.file_sha256(path)
    info = provenance.write_json(out / "mesh" / f"{m.name}.json", {"summary": summary, "inputs": provenance.provenance(
        {"mesh_source": m.to_dict(), "mesh": str(path), "mesh_sha256": sha})})
    return sha, [info] + ([] if m.file else [path]), {"cells": int(summary.get("cells", 0))}


def _run_elastic(stage: Stage, study: Study, run: _Run):
    """Periodic (or bc) homogenisation of one cell on comm; DIR/elastic/<label>.json."""
    from .elastic import homogenise
    m = _source(study, stage.label)
    src = MeshSource(file=str(mesh_file(m, run.out)), label=m.name, units=m.units)
    o = study.elastic
    r = homogenise(src.load(run.comm), study.material_set(), bc=o["bc"], degree=o["degree"], solver=o["solver"],
                   rtol=o["rtol"], plane=o.get("plane", "strain"))

    def write():
        d = r.to_dict()
        d["inputs"] = provenance.provenance({**d["inputs"], "mesh_source": m.to_dict(), "study": study.path,
                                             "keyed_by": "the mesh, E and nu of each phase, the elastic options"},
                                            ranks=r.ranks)
        path = provenance.write_json(run.out / "elastic" / f"{m.name}.json", d)
        return provenance.file_sha256(path), [path], {"E_star_Pa": r.E_star, "nu_star": r.nu_star}
    return _on_root(run.comm, write)


def _run_sweep(stage: Stage, study: Study, run: _Run):
    """The sweep of the study's cells (rvehom.sweep.run_sweep, resumable by case) into DIR/sweep."""
    from .sweep import run_sweep
    sc = scene(study, {m.name: mesh_file(m, run.out) for m in study.meshes})
    folder = run.out / "sweep"
    s = run_sweep(sc, folder, ranks_per_case=study.sweep.get("ranks_per_case", 1), comm=run.comm,
                  progress=run.progress)
    summary = {"cases": s["cases"], "ok": s["ok"], "ran": s["ran"], "failed": s["failed"]}
    if s["failed"]:
        return None, [], summary
    files = [folder / "summary.json"] + [folder / "cases" / f for r in s["results"]
                                         for f in (f"{r['case']}.json", r["csv"])]
    return _on_root(run.comm, lambda: (provenance.file_sha256(folder / "summary.json"), files, summary))


def sweep_cases(sweep_dir) -> list[tuple[dict, dict]]:
    """(result dict, curve columns) of every successful case of a finished sweep folder (its
    summary.json): the input of rvehom.fit.analyse_cases."""
    folder = Path(sweep_dir)
    try:
        results = json.loads((folder / "summary.json").read_text())["results"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError("sweep folder", str(folder), "a folder with the summary.json of a finished sweep",
                         f"{type(e).__name__}: {e}") from None
    cases = [(r, read_curve(folder / "cases" / r["csv"])) for r in results if r.get("status") == "ok"]
    if not cases:
        raise InputError("sweep folder", str(folder), "a sweep with at least one successful case")
    return cases


def _run_fit(stage: Stage, study: Study, run: _Run):
    """One law per cell (rvehom.fit.analyse_cases): DIR/fit/fit.json, card_<label>.json/.inp, dif_<label>.md."""
    return _on_root(run.comm, lambda: fit_sweep(run.out / "sweep", run.out / "fit", study.fit, study.path))


def fit_sweep(sweep_dir, out_dir, options: dict, study_path: str | None = None):
    """Fit each cell of a finished sweep folder: (digest, files, summary) of fit.json and the cards."""
    from . import fit
    o = {**FIT_DEFAULTS, **options}
    cases = sweep_cases(sweep_dir)
    folder, groups, files = Path(out_dir), {}, []
    for label in sorted({r["mesh_label"] for r, _ in cases}):
        mine = [(r, c) for r, c in cases if r["mesh_label"] == label]
        g = fit.analyse_cases(mine, out_of_plane=o["out_of_plane"], min_drop=o["min_drop"],
                              reference_rate=o["reference_rate"], reference_strength=o["reference_sigma_t"],
                              rate0=o["rate0"], dilation_window=o["dilation_window"], rho=_mean_density(mine[0][0]))
        groups[label] = g
        name, p = f"{o['name']}_{label}", g["properties"]
        texts = {f"dif_{label}.md": fit.dif_markdown(g["dif"]) if g["dif"] else None,
                 f"card_{label}.inp": fit.abaqus_card(name, p, g["dif"])
                 if all(p.get(k) is not None for k in ("c", "phi_deg", "sigma_t")) else None}
        files += [provenance.atomic_write_text(folder / f, t) for f, t in texts.items() if t is not None]
        files.append(provenance.write_json(folder / f"card_{label}.json", fit.json_card(
            name, p, g["dif"], inputs={"study": study_path, "sweep": str(sweep_dir), "mesh_label": label})))
    convergence = fit.mesh_convergence(groups) if len(groups) >= 2 else {}
    for label, g in groups.items():        # the DIF tables again, with the mesh-convergence column
        if convergence and g["dif"]:
            provenance.atomic_write_text(folder / f"dif_{label}.md", fit.dif_markdown(g["dif"]))
    path = provenance.write_json(folder / "fit.json", {"groups": groups, "mesh_convergence": convergence,
                                                      "files": [str(f) for f in files], "inputs":
                                 provenance.provenance({"study": study_path, "sweep": str(sweep_dir), "options": o})})
    return provenance.file_sha256(path), [path, *files], {"labels": sorted(groups)}


def _mean_density(res: dict) -> float | None:
    """Rule-of-mixtures density of a case's cell (kg/m^3; exact for the mean)."""
    try:
        m, vf = res["inputs"]["materials"], float(res["vf"])
        return vf * m["ceramic"]["rho"] + (1 - vf) * m["polymer"]["rho"]
    except (KeyError, TypeError, ValueError):
        return None


def _run_report(stage: Stage, study: Study, run: _Run):
    """The report builder's files (rank 0)."""
    def build():
        files = [Path(f) for f in run.report(study, dict(run.records), run.out / "report")]
        h = hashlib.sha256("".join(provenance.file_sha256(f) for f in files).encode()).hexdigest()
        return h, files, {"files": [str(f) for f in files]}
    return _on_root(run.comm, build)


RUNNERS = {"mesh": _run_mesh, "elastic": _run_elastic, "sweep": _run_sweep, "fit": _run_fit, "report": _run_report}


# ---------------------------------------------------------------------------------------
# running a study

def _entry(stage: Stage, status: str, **kw) -> dict:
    """One stage's line in study.json."""
    return {"key": stage.key, "stage": stage.kind, "mesh": stage.label, "status": status, **kw}


def run_study(study: Study, out_dir, comm=None, progress: bool = True, report: ReportStage | None = None) -> dict:
    """Run the stages whose inputs changed, reuse the others; write and return DIR/study.json.

    Statuses: "ran", "cached", "failed" (a sweep with failed cases: its dependants are "blocked"),
    "not available" (a [report] without a report builder), "error" (the stage raised; the error
    is raised again). Collective over comm (COMM_WORLD by default)."""
    from mpi4py import MPI
    run = _Run(MPI.COMM_WORLD if comm is None else comm, Path(out_dir), progress, report)
    entries = []
    t_all = time.perf_counter()
    try:
        for st in stages(study):
            try:
                entries.append(_run_stage(st, study, run))
            except Exception as e:
                entries.append(run.say(_entry(st, "error", note=f"{type(e).__name__}: {e}")))
                raise
    finally:
        doc = {"study": study.name, "file": study.path, "sha256": study.sha256, "out": str(run.out),
               "stages": entries, "wall_s": time.perf_counter() - t_all,
               "inputs": provenance.provenance({"study": study.path, "study_sha256": study.sha256},
                                               ranks=run.comm.size)}
        if run.comm.rank == 0:
            provenance.write_json(run.out / "study.json", doc)
    return doc


def _run_stage(st: Stage, study: Study, run: _Run) -> dict:
    """Run or reuse one stage; its study.json entry (the run's digests and records updated)."""
    from mpi4py import MPI
    if st.kind == "report" and run.report is None:
        return run.say(_entry(st, "not available", note="no report builder in this rvehom version (the `rvehom "
                                                          "report` command does not exist yet); the other stages are "
                                                          "unaffected"))
    missing = [k for k in st.needs if k not in run.digests]
    if missing:
        return run.say(_entry(st, "blocked", note=f"needs {', '.join(missing)}"))
    h = stage_hash(st, run.digests)
    rec = _on_root(run.comm, lambda: cached_record(run.out, st.key, h))
    if rec is None:
        t0 = time.perf_counter()
        digest, files, summary = RUNNERS[st.kind](st, study, run)
        dt = run.comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        if digest is None:
            return run.say(_entry(st, "failed", hash=h, time_s=dt, summary=summary,
                                  note="failed cases are retried by the next run; the stages after it wait"))
        rec = {"key": st.key, "kind": st.kind, "hash": h, "digest": digest, "summary": summary,
               "outputs": {str(Path(f).relative_to(run.out)): provenance.file_sha256(f) for f in files} if
               run.comm.rank == 0 else {}, "time_s": dt,
               "inputs": provenance.provenance({"stage_inputs": st.inputs, "upstream": {
                   k: run.digests[k] for k in st.needs}}, ranks=run.comm.size)}
        _on_root(run.comm, lambda: provenance.write_json(record_path(run.out, st.key), rec))
        status = "ran"
    else:
        dt, status = 0.0, "cached"
    run.digests[st.key], run.records[st.key] = rec["digest"], rec
    return run.say(_entry(st, status, hash=h, time_s=dt, summary=rec.get("summary", {})))


# ---------------------------------------------------------------------------------------
# --dry-run: what would run, with estimated cells, steps and time

def plan_study(study: Study, out_dir, ranks: int = 1, report_available: bool = False) -> list[PlanEntry]:
    """Each stage's status if the study ran now (cached ones need no work; a stage after one that
    runs is listed as run) and its estimated cells, explicit steps per case and time on `ranks`."""
    out = Path(out_dir)
    mats = study.material_set()
    sc = scene(study, {m.name: None for m in study.meshes}) if study.sweep is not None else None
    margin = sc.explicit.get("snap_margin", 0.05) if sc else 0.05
    target = (sc.refine_h, sc.refine_mode) if sc is not None and sc.refine else (None, "auto")
    digests, plan, est = {}, [], {}
    for st in stages(study):
        if st.kind == "report" and not report_available:
            plan.append(PlanEntry(st.key, st.kind, "not available", note="no report builder yet"))
            continue
        rec = cached_record(out, st.key, stage_hash(st, digests)) if all(k in digests for k in st.needs) else None
        if rec is not None:
            digests[st.key] = rec["digest"]
        e = PlanEntry(st.key, st.kind, "cached" if rec else "run")
        if st.kind == "mesh":
            m = _source(study, st.label)
            est[m.name] = x = mesh_estimate(m, out, mats, margin, *target)
            e.cells, e.counted, e.note = x.cells, x.counted, x.how
            e.time_s = x.cells / (MESH_CHECK_CELLS_PER_S if m.file else MESH_CELLS_PER_S)
        elif st.kind == "elastic":   # P1: dofs = 2 nodes ~ cells
            x = est[st.label]
            e.cells, e.counted, e.time_s = x.cells, x.counted, ELASTIC_FIXED_S + x.cells / ELASTIC_DOFS_PER_S
        elif st.kind == "sweep":
            e.cells, e.steps, e.time_s, e.note = sweep_estimate(study, sc, est, ranks)
            e.counted = all(x.counted for x in est.values()) and not sc.refine
        plan.append(e)
    return plan


@dataclass(frozen=True)
class CellEstimate:
    """A cell's count and element-bound step (s), as meshed and after the crack-band refinement of
    the strength runs (rvehom.refine: a brittle cell at or above the snap-back width is split in
    four per round until it is below it; the closure that keeps the mesh conforming is not counted)."""

    cells: int
    dt: float
    cells_refined: int
    dt_refined: float
    counted: bool
    how: str


def sweep_estimate(study: Study, sc, est: dict, ranks: int) -> tuple:
    """(largest cell count, (fewest, most) steps of a case, time s, note) of the study's sweep: steps
    from t_end / (dt_factor dt) (no damage) to t_end / (dt_factor_damaged dt) (damaged from the start)
    on the refined cells unless refine = false, the time of the most steps by the time model above,
    spread over ranks / ranks_per_case groups."""
    from .explicit import ExplicitOptions
    from .sweep import make_cases
    opts = ExplicitOptions(bc=sc.bc, **sc.explicit)
    f_lo = opts.dt_factor
    f_hi = min(f_lo, opts.dt_factor_damaged or f_lo)
    lo, hi, total, top = math.inf, 0.0, 0.0, 0
    cases = make_cases(sc)
    for c in cases:
        x = est[c.mesh.name]
        n, dt = (x.cells_refined, x.dt_refined) if sc.refine else (x.cells, x.dt)
        n_lo, n_hi = c.t_end / (opts.dt or f_lo * dt), c.t_end / (opts.dt or f_hi * dt)
        lo, hi, top = min(lo, n_lo), max(hi, n_hi), max(top, n)
        total += n * CASE_S_PER_CELL + n_hi * (STEP_FIXED_S + n / STEP_CELL_UPDATES_PER_S)
    groups = max(1, ranks // int(study.sweep.get("ranks_per_case", 1)))
    note = f"{len(cases)} case(s) on {groups} group(s)" + ("; cells after the crack-band refinement (at least)"
                                                          if sc.refine else "")
    note += "; stop_drop may end them earlier" if sc.stop_drop else ""
    return top, (int(lo), int(math.ceil(hi))), total / groups, note


def mesh_estimate(m: MeshSource, out_dir, materials: MaterialSet, snap_margin: float = 0.05,
                  refine_h=None, refine_mode: str = "auto") -> CellEstimate:
    """The CellEstimate of a cell: counted on its .msh when it exists (element bound of the
    lumped-mass step per triangle), else from the geometry's size field (gmsh not run; the
    refine_h target is not counted there). refine_h / refine_mode: the sweep's finer target
    (m or "auto") and rounds (rvehom.refine; counted on the mesh file)."""
    path = mesh_file(m, out_dir)
    if not path.is_file():
        n, dt, n_ref = size_field_estimate(m, materials, snap_margin)
        return CellEstimate(n, dt, n_ref, dt, False, "estimated from the size field (mesh not built yet)")
    dt_e, h, tag = triangle_steps(path, materials)
    k = refine_rounds(h, tag, materials, snap_margin)
    how = "counted on the mesh file"
    if refine_h is not None:
        k, rule = target_rounds(h, k, materials, refine_h, refine_mode)
        how += f"; refine_h {refine_h} ({rule})"
    return CellEstimate(len(dt_e), float(dt_e.min()), int((4 ** k).sum()), float((dt_e / 2.0 ** k).min()), True, how)


def target_rounds(h, k, materials: MaterialSet, refine_h, refine_mode: str = "auto"):
    """(halvings per cell, "local" or "uniform") with a finer band-width target refine_h (m, or
    "auto") on top of the snap-back rounds k, as rvehom.refine makes them (every phase; "auto":
    a third of the smallest snap-back size in uniform rounds on a quasi-uniform mesh, a sixth in
    local rounds otherwise; uniform: every cell gets the largest count). The closure is not counted."""
    import numpy as np
    from .refine import auto_band_limit, band_spread, uniform_rounds
    h = np.asarray(h, float)
    auto = refine_h == "auto"
    uniform = uniform_rounds(refine_mode, auto, band_spread(h))
    if auto:
        target = auto_band_limit({t: w for t, p in materials.by_tag().items()
                                  if (w := snapback_width(p, 0.0)) is not None}, uniform)
        if target is None:
            return k, "local"
    else:
        target = float(refine_h)
    kt = np.where(h >= target, np.floor(np.log2(h / target)).astype(np.int64) + 1, 0)
    k = np.maximum(k, kt)
    if uniform:
        k = np.full_like(k, int(k.max()) if k.size else 0)
    return k, "uniform" if uniform else "local"


def refine_rounds(h, tag, materials: MaterialSet, snap_margin: float):
    """Halvings of the band width h (m) per cell until it is below its phase's snap-back width
    h_max / (1 + snap_margin) (rvehom.laws: h_max = 2 M G_f / f_t^2, plane-strain M = lambda + 2 mu)."""
    import numpy as np
    k = np.zeros(len(h), dtype=np.int64)
    for t, p in materials.by_tag().items():
        lim = snapback_width(p, snap_margin)
        if lim is not None:
            sel = (tag == t) & (h >= lim)
            k[sel] = np.floor(np.log2(h[sel] / lim)).astype(np.int64) + 1
    return k


def snapback_width(p, snap_margin: float) -> float | None:
    """The band width (m) from which a phase's tensile strength is reduced (None: never cracks)."""
    if p.f_t is None or p.G_f is None:
        return None
    lam, mu = p.lame
    return 2.0 * (lam + 2 * mu) * p.G_f / p.f_t ** 2 / (1.0 + snap_margin)


def triangle_steps(path, materials: MaterialSet):
    """Per triangle of a .msh: (2 / sqrt(lambda_max(K_e, M_e)) s, band width sqrt(2 area) m, phase
    tag): the lumped-mass element bound, which the explicit pass's dt_crit is at least."""
    import contextlib
    import io

    import meshio
    import numpy as np
    with contextlib.redirect_stdout(io.StringIO()):     # meshio's gmsh reader prints an empty line
        msh = meshio.read(path)
    idx = [i for i, c in enumerate(msh.cells) if c.type == "triangle"]
    tri = np.concatenate([msh.cells[i].data for i in idx])
    tag = np.concatenate([msh.cell_data["gmsh:physical"][i] for i in idx]).astype(int)
    x, y = (msh.points[:, k][tri] for k in (0, 1))
    b = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], 1)
    c = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], 1)
    two_a = np.einsum("ci,ci->c", x, b)
    B = np.zeros((len(tri), 3, 6))
    B[:, 0, 0::2], B[:, 1, 1::2], B[:, 2, 0::2], B[:, 2, 1::2] = b, c, c, b
    B /= two_a[:, None, None]
    by = materials.by_tag()
    lam, mu, rho = (np.array([f(by[t]) for t in tag]) for f in (lambda p: p.lame[0], lambda p: p.lame[1],
                                                                 lambda p: p.rho))
    C = np.zeros((len(tri), 3, 3))
    C[:, 0, 0] = C[:, 1, 1] = lam + 2 * mu
    C[:, 0, 1] = C[:, 1, 0] = lam
    C[:, 2, 2] = mu
    area = np.abs(two_a) / 2
    K = np.einsum("cki,ckl,clj->cij", B, C, B) * area[:, None, None]
    lmax = np.linalg.eigvalsh(K)[:, -1] / (rho * area / 3)
    return 2.0 / np.sqrt(lmax), np.sqrt(2.0 * area), tag


def element_bound_dt(path, materials: MaterialSet) -> tuple[int, float]:
    """(cells, smallest element-bound step s) of a .msh."""
    dt_e, _, _ = triangle_steps(path, materials)
    return len(dt_e), float(dt_e.min())


def size_field_estimate(m: MeshSource, materials: MaterialSet, snap_margin: float = 0.05) -> tuple[int, float, int]:
    """(cells, step s, cells after the crack-band refinement) of a configuration before gmsh runs:
    polymer at size h, ceramic graded from the interface size to h_ceramic (rvehom.geometry
    defaults, grading 0.6); the refinement caps the ceramic size at its snap-back width
    (equilateral: band width 0.93 x side; about 3/4 of the cap after halving); step DT_OVER_H h / c_p."""
    from . import geometry
    side = m.side or geometry.SIDE
    lay = geometry.layout(m.config, m.vf, side=side)
    h0, hc0 = geometry.default_sizes(lay, side)
    h = m.h or h0
    hc = max(m.h_ceramic or hc0, h)
    cap = snapback_width(materials.ceramic, snap_margin)
    n, h_min = _size_field_count(lay, h, hc)
    n_ref = n if cap is None or hc < cap / 0.93 else _size_field_count(lay, h, max(h, 0.75 * cap / 0.93))[0]
    c_p = max(math.sqrt((p.lame[0] + 2 * p.lame[1]) / p.rho) for p in (materials.ceramic, materials.polymer))
    return int(round(CELL_GROWTH * n)), DT_OVER_H * h_min / c_p, int(round(CELL_GROWTH * max(n, n_ref)))


def _size_field_count(lay, h: float, hc: float) -> tuple[float, float]:
    """(triangles of the size field, smallest size m) of a layout: polymer at h, ceramic graded."""
    area = lay.lengths[0] * lay.lengths[1]
    a_p, a_c, g, tri = (1 - lay.vf) * area, lay.vf * area, 0.6, math.sqrt(3) / 4
    if lay.pellets:             # pellets: both sides graded from each curve's size 2 pi r / 64
        n = sum(2 * 2 * math.pi * r / (tri * g) * (64 / (2 * math.pi * r) - 1 / hc) for _, _, r in lay.pellets)
        return n + area / (tri * hc * hc), min(h, min(2 * math.pi * r / 64 for _, _, r in lay.pellets))
    perim = 2 * a_p / lay.strip     # strips of width `strip` have 2 area / strip of interface
    d = min((hc - h) / g, a_c / perim)
    n = a_p / (tri * h * h) + perim / (tri * g) * (1 / h - 1 / (h + g * d))
    return n + max(a_c - perim * d, 0.0) / (tri * hc * hc), h


def format_plan(plan: list[PlanEntry]) -> str:
    """The --dry-run table: stage, status, cells, steps per case, estimated time."""
    lines = [f"{'stage':<28} {'status':<14} {'cells':>9} {'steps/case':>17} {'est. time':>10}  note"]
    total = 0.0
    for p in plan:
        steps = "" if p.steps is None else f"{p.steps[0]:.3g}-{p.steps[1]:.3g}"
        t = "" if p.time_s is None else _duration(p.time_s)
        if p.status == "run" and p.time_s:
            total += p.time_s
        cells = "" if p.cells is None else (f"{p.cells}" if p.counted else f"~{p.cells:.2g}")
        lines.append(f"{p.key:<28} {p.status:<14} {cells:>9} {steps:>17} {t:>10}  {p.note}".rstrip())
    lines.append(f"would run {sum(p.status == 'run' for p in plan)} of {len(plan)} stage(s), ~{_duration(total)} "
                 "(estimates: steps and time are upper bounds, form compilation on first use not counted)")
    return "\n".join(lines)


def _duration(s: float) -> str:
    """A time in s, min or h."""
    return f"{s:.2g} s" if s < 120 else (f"{s / 60:.3g} min" if s < 7200 else f"{s / 3600:.3g} h")
