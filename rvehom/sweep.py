"""Many explicit strength runs (meshes x rates x angles) over MPI sub-communicators, resumable.

A scene file (TOML) lists the meshes (a .msh file, or a configuration + ceramic volume
fraction built by rvehom.geometry), materials, macro-strain angles (eq 27), strain rates,
boundary-condition kind, run length and explicit/fracture options. `run_sweep` splits
COMM_WORLD into groups of `ranks_per_case` ranks (comm.Split by colour), hands each group
its cases (longest first, greedy by the estimated cost ~ cells / rate) and runs each
case through rvehom.strength.run_strength with typed parameters built from the scene (the same
code as `rvehom strength`), on the group's communicator. Every case is validated when the scene
is read (angles, rates, explicit and fracture options), so a bad scene stops before anything runs.

Output folder:
    manifest.json          scene, its hash, every case with its hash (written first)
    cases/<id>.json        one result per case (atomic), status "ok" or "error"
    cases/<id>.csv         its curve (written as <id>.csv.part, renamed when the case ends)
    summary.json           all case results in one file (rank 0, at the end)

Resume: a case whose result file exists with status "ok" and the same case hash (mesh
sha256, materials, options, angle, rate, run length) is skipped; a changed scene gives
new hashes so old results are re-run. Failed cases are retried unless keep_failed.
A case that raises records its error and the sweep goes on.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import mesh as meshmod
from . import provenance
from .crack.contact import ContactParams
from .errors import InputError, MeshCheckError, check_range
from .explicit import ExplicitOptions
from .crack.hook import FractureParams
from .loading import BC_KINDS, PAPER_ANGLES_DEG
from .materials import check_plane, load_materials
from .provenance import file_sha256
from .refine import check_band_limit, check_refine_mode
from .source import MeshSource
from .strength import DEFAULT_STRAIN_END, StrengthParams, run_strength

#: keys allowed in each scene table
SCENE_KEYS = {
    "": {"name", "description", "mesh", "meshes", "materials", "load", "explicit", "fracture", "output"},
    "load": {"thetas", "rates", "bc", "strain_end", "t_end", "stop_drop", "refine", "refine_h", "refine_mode",
             "plane", "popin"},
    "explicit": {"dt", "dt_factor", "dt_factor_damaged", "damping", "law", "snap_margin", "kernel", "assembly"},
    "output": {"n_output"},
}
#: [fracture] keys -> FractureParams / ContactParams fields (the CLI names without prefixes)
FRACTURE_KEYS = {"every": "every", "residual": "residual", "output_every": "output_every",
                 "crack_output_every": "output_every"}
CONTACT_KEYS = {"penalty": "penalty_factor", "friction": "friction", "tangential": "tangential_ratio",
                "damping": "damping", "search": "search", "buffer": "buffer", "search_every": "search_every"}


# ---------------------------------------------------------------------------------------
# scene

STATIC = "static"           # the quasi-static path in a scene's load.rates list (rvehom.static)
STATIC_COST_S = 2e-5        # simulated time an explicit run of the same cost would have (estimate)


@dataclass
class Scene:
    """A parsed scene: meshes, materials overrides, load and solver options (SI units)."""

    name: str
    meshes: list
    thetas: list
    rates: list
    bc: str = "periodic"
    strain_end: float | None = DEFAULT_STRAIN_END
    t_end: float | None = None
    stop_drop: float | None = None
    refine: bool = True
    refine_h: float | str | None = None
    refine_mode: str = "auto"
    plane: str = "strain"
    popin: str = "stretch"         # the static cases' pop-in continuations (rvehom.static.PopinWatch)
    materials: dict = field(default_factory=dict)
    explicit: dict = field(default_factory=dict)
    fracture: dict = field(default_factory=dict)
    n_output: int = 200
    fracture_params: FractureParams | None = None
    path: str | None = None
    sha256: str | None = None

    def to_dict(self) -> dict:
        """Plain dict (for the manifest)."""
        return asdict(self)


def _check_keys(table: dict, where: str, allowed: set) -> None:
    """Refuse unknown keys in a scene table."""
    bad = set(table) - allowed
    if bad:
        raise InputError(f"scene {where or 'top-level'} keys", sorted(bad), f"a subset of {sorted(allowed)}")


def fracture_params_from_table(fr: dict) -> FractureParams | None:
    """FractureParams from a scene's [fracture] table (None unless enabled = true)."""
    if not fr:
        return None
    enabled = fr.get("enabled")
    if not isinstance(enabled, bool):
        raise InputError("scene fracture.enabled", enabled, "true or false (other [fracture] keys need it)")
    kw, ckw = {}, {}
    for k, v in fr.items():
        if k == "enabled":
            continue
        key = k.replace("-", "_").removeprefix("fracture_").removeprefix("contact_")
        if key in FRACTURE_KEYS:
            kw[FRACTURE_KEYS[key]] = v
        elif key in CONTACT_KEYS:
            ckw[CONTACT_KEYS[key]] = v
        else:
            raise InputError("scene fracture key", k, f"one of enabled, {', '.join([*FRACTURE_KEYS, *CONTACT_KEYS])}")
        if isinstance(v, bool) != (key == "search"):
            raise InputError(f"scene fracture.{k}", v, "true or false" if key == "search" else "a number")
    return FractureParams(**kw, contact=ContactParams(**ckw)) if enabled else None


def parse_scene(data: dict, base: Path | str = ".", path: str | None = None, sha256: str | None = None) -> Scene:
    """Validate a scene dict (the TOML's content) into a Scene; relative mesh files from base."""
    base = Path(base)
    _check_keys(data, "", SCENE_KEYS[""])
    if ("mesh" in data) == ("meshes" in data):
        raise InputError("scene mesh", None, "either a [mesh] table or a [[meshes]] list")
    mlist = [data["mesh"]] if "mesh" in data else data["meshes"]
    if not isinstance(mlist, list) or not mlist:
        raise InputError("scene meshes", mlist, "a non-empty list of mesh tables")
    meshes = [MeshSource.from_table(m, base) for m in mlist]
    labels = [m.name for m in meshes]
    if len(set(labels)) != len(labels):
        raise InputError("scene mesh labels", labels, "distinct labels (set label = ...)")
    load = data.get("load", {})
    _check_keys(load, "load", SCENE_KEYS["load"])
    thetas = load.get("thetas", [0.0])
    if thetas == "paper":
        thetas = list(PAPER_ANGLES_DEG)
    if not isinstance(thetas, list) or not thetas:
        raise InputError("scene load.thetas", thetas, "a non-empty list of angles in degrees, or 'paper'")
    for t in thetas:
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise InputError("scene load.thetas entry", t, "a number of degrees in [-360, 360]")
        check_range("scene load.thetas entry", t, -360.0, 360.0)
    rates = load.get("rates", [100.0])
    if not isinstance(rates, list) or not rates:
        raise InputError("scene load.rates", rates, "a non-empty list of strain rates (1/s)")
    for r in rates:
        if r == STATIC:
            continue
        if isinstance(r, bool) or not isinstance(r, (int, float)):
            raise InputError("scene load.rates entry", r, "a strain rate in (0, 1e6] 1/s, or \"static\"")
        check_range("scene load.rates entry", r, 0.0, 1e6, lo_open=True)
    bc = load.get("bc", "periodic")
    if bc not in BC_KINDS:
        raise InputError("scene load.bc", bc, f"one of {BC_KINDS}")
    if "strain_end" in load and "t_end" in load:
        raise InputError("scene load", "strain_end and t_end", "only one of strain_end, t_end")
    t_end = load.get("t_end")
    strain_end = None if t_end is not None else load.get("strain_end", DEFAULT_STRAIN_END)
    if t_end is not None:
        check_range("scene load.t_end", t_end, 0.0, None, lo_open=True)
    else:
        check_range("scene load.strain_end", strain_end, 0.0, 1.0, lo_open=True)
    refine = load.get("refine", True)
    if not isinstance(refine, bool):
        raise InputError("scene load.refine", refine, "true or false")
    refine_h = load.get("refine_h")
    if refine_h is not None:
        refine_h = check_band_limit("scene load.refine_h", refine_h)
        if not refine:
            raise InputError("scene load.refine_h", refine_h, "none with refine = false")
    refine_mode = check_refine_mode("scene load.refine_mode", load.get("refine_mode", "auto"))
    if refine_mode != "auto" and not refine:
        raise InputError("scene load.refine_mode", refine_mode, "auto (the default) with refine = false")
    plane = check_plane(load.get("plane", "strain"), "scene load.plane")
    from .popin import POPIN_MODES
    popin = load.get("popin", "stretch")
    if popin not in POPIN_MODES:
        raise InputError("scene load.popin", popin, f"one of {POPIN_MODES}")
    sd = load.get("stop_drop")
    if sd is not None:
        check_range("scene load.stop_drop", sd, 0.0, 1.0, lo_open=True, hi_open=True)
    mats = data.get("materials", {})
    if not isinstance(mats, dict) or set(mats) - {"ceramic", "polymer"}:
        raise InputError("scene materials tables", sorted(mats), "[materials.ceramic] and/or [materials.polymer]")
    load_materials(None, mats, override_name="scene materials.{phase}.{key}")   # validates now
    ex = data.get("explicit", {})
    _check_keys(ex, "explicit", SCENE_KEYS["explicit"])
    try:
        ExplicitOptions(bc=bc, **ex)                         # validates now
    except InputError as e:
        raise InputError(f"scene explicit.{e.name}", e.value, e.allowed, e.hint) from None
    fr = dict(data.get("fracture", {}))
    fparams = fracture_params_from_table(fr)
    out = data.get("output", {})
    _check_keys(out, "output", SCENE_KEYS["output"])
    n_output = int(check_range("scene output.n_output", out.get("n_output", 200), 1, 1e6))
    return Scene(name=str(data.get("name", Path(path).stem if path else "scene")), meshes=meshes,
                 thetas=[float(t) for t in thetas], rates=[r if r == STATIC else float(r) for r in rates], bc=bc,
                 strain_end=None if strain_end is None else float(strain_end),
                 t_end=None if t_end is None else float(t_end), stop_drop=sd, refine=refine, refine_h=refine_h,
                 refine_mode=refine_mode, plane=plane, popin=popin, materials=mats,
                 explicit=dict(ex), fracture=fr, n_output=n_output, path=path, sha256=sha256,
                 fracture_params=fparams)


def load_scene(path) -> Scene:
    """Read and validate a scene TOML file."""
    data, sha256 = provenance.read_toml(path, "scene")
    return parse_scene(data, base=Path(path).parent, path=str(path), sha256=sha256)


# ---------------------------------------------------------------------------------------
# cases

@dataclass
class Case:
    """One strength run of a sweep."""

    id: str
    index: int
    mesh: MeshSource
    theta_deg: float
    rate: float
    t_end: float
    mesh_sha256: str | None = None
    cells: int | None = None
    hash: str | None = None

    def cost(self) -> float:
        """Relative cost estimate: cells x simulated time (the step is set by the mesh); a static
        case counts as STATIC_COST_S of simulated time (a guess: load steps are few)."""
        return float(self.cells or 1) * (STATIC_COST_S if self.rate == STATIC else self.t_end)

    @property
    def static(self) -> bool:
        """The quasi-static path (rate "static")."""
        return self.rate == STATIC


def _slug(x) -> str:
    """A number as a file-name-safe token (-45.5 -> m45p5); "static" stays."""
    if x == STATIC:
        return STATIC
    return re.sub(r"[^0-9A-Za-z]", "", f"{x:g}".replace("-", "m").replace(".", "p").replace("+", ""))


def make_cases(scene: Scene) -> list[Case]:
    """All cases of a scene: meshes x rates x thetas (ids are file-name safe and unique)."""
    cases = []
    for m in scene.meshes:
        for r in scene.rates:
            if r == STATIC:
                t_end = None
            else:
                t_end = scene.t_end if scene.t_end is not None else scene.strain_end / r
            for th in scene.thetas:
                cid = f"{m.name}_r{_slug(r)}_t{_slug(th)}"
                cases.append(Case(cid, len(cases), m, th, r, t_end))
    ids = [c.id for c in cases]
    if len(set(ids)) != len(ids):
        raise InputError("scene cases", "duplicate angle/rate entries", "distinct thetas and rates")
    return cases


def case_hash(case: Case, scene: Scene) -> str:
    """Hash of everything that defines a case's result (mesh bytes, materials, options, load)."""
    blob = {"mesh_sha256": case.mesh_sha256, "mesh": case.mesh.to_dict() | {"file": None, "label": None},
            "theta": case.theta_deg, "rate": case.rate, "t_end": case.t_end, "bc": scene.bc,
            "stop_drop": scene.stop_drop, "refine": scene.refine, "materials": scene.materials,
            "explicit": scene.explicit,
            "fracture": scene.fracture, "n_output": scene.n_output}
    if scene.plane != "strain":          # plane-strain hashes as before the option existed
        blob["plane"] = scene.plane
    if scene.refine_h is not None:       # refine_h splits both phases since it also refines the polymer
        blob["refine_h"] = scene.refine_h
        blob["refine_h_phases"] = "all"
    if scene.refine_h == "auto" or scene.refine_mode != "auto":   # "auto" may refine uniformly since 2026-12-24
        blob["refine_mode"] = scene.refine_mode
    if case.static and scene.stop_drop is None:     # the static path's own default stop drop
        from .static import DEFAULT_STOP_DROP
        blob["static_stop_drop"] = DEFAULT_STOP_DROP
    if case.static:                                 # the path's step rule before the peak (2026-12-24)
        from .static import PRE_PEAK_SHARE
        blob["static_pre_peak_share"] = PRE_PEAK_SHARE
        blob["static_popin"] = scene.popin          # the pop-in continuations decide the peak (2026-12-24)
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:20]


def assign_groups(cases: list[Case], n_groups: int) -> list[list[Case]]:
    """Greedy longest-first assignment of cases to groups by estimated cost (deterministic)."""
    loads = [0.0] * n_groups
    out: list[list[Case]] = [[] for _ in range(n_groups)]
    for c in sorted(cases, key=lambda c: (-c.cost(), c.index)):
        g = min(range(n_groups), key=lambda i: (loads[i], i))
        out[g].append(c)
        loads[g] += c.cost()
    return out


def result_path(out_dir, case: Case) -> Path:
    """The result JSON of a case."""
    return Path(out_dir) / "cases" / f"{case.id}.json"


def valid_result(out_dir, case: Case) -> dict | None:
    """The existing result of a case if it is complete ('ok') and has this case's hash, else None."""
    p = result_path(out_dir, case)
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if d.get("status") != "ok" or d.get("case_hash") != case.hash:
        return None
    csv = p.with_suffix(".csv")
    return d if csv.is_file() else None


# ---------------------------------------------------------------------------------------
# running one case

def case_params(case: Case, scene: Scene) -> StrengthParams:
    """The typed strength parameters of one case."""
    if case.static:
        return StrengthParams(theta_deg=case.theta_deg, static=True, strain_end=scene.strain_end,
                              stop_drop=scene.stop_drop, n_output=scene.n_output,
                              explicit=ExplicitOptions(bc=scene.bc, **scene.explicit), refine=scene.refine,
                              refine_h=scene.refine_h, refine_mode=scene.refine_mode, popin=scene.popin)
    return StrengthParams(theta_deg=case.theta_deg, rate=case.rate, t_end=case.t_end, stop_drop=scene.stop_drop,
                          n_output=scene.n_output, explicit=ExplicitOptions(bc=scene.bc, **scene.explicit),
                          fracture=scene.fracture_params, refine=scene.refine, plane=scene.plane,
                          refine_h=scene.refine_h, refine_mode=scene.refine_mode)


def run_case(case: Case, scene: Scene, out_dir, comm) -> dict:
    """Run one strength case on comm (rvehom.strength.run_strength, the same code as `rvehom
    strength`); write its curve CSV; return the result dict (status 'ok')."""
    t0 = time.perf_counter()
    params = case_params(case, scene)
    materials = load_materials(None, scene.materials)
    rve = case.mesh.load(comm)
    csv_final = result_path(out_dir, case).with_suffix(".csv")
    csv_part = csv_final.with_name(csv_final.name + ".part")
    sr = run_strength(rve, materials, params, csv_part)
    result = {"status": "ok", "case": case.id, "case_hash": case.hash, "index": case.index,
              "mesh_label": case.mesh.name, **sr.result}
    result.update({
        "t_end_requested": case.t_end,
        "cell_lengths": list(rve.lengths), "vf": getattr(rve, "report", {}).get("vf"),
        "timings": {**sr.result["timings"], "total_s": time.perf_counter() - t0},
        "csv": csv_final.name,
        "inputs": provenance.provenance({
            "scene": scene.path, "scene_sha256": scene.sha256, "materials": materials.to_dict(),
            "mesh": getattr(rve, "path", None), "mesh_sha256": getattr(rve, "sha256", None),
            "mesh_spec": case.mesh.to_dict(), "strain_path": params.path.to_dict(),
            "options": params.explicit.to_dict(), "strength": params.to_dict(),
            "t_end": case.t_end, "n_output": scene.n_output, "stop_drop": scene.stop_drop,
            "fracture": scene.fracture}, ranks=comm.size),
    })
    if comm.rank == 0:
        os.replace(csv_part, csv_final)
    return result


def _error_result(case: Case, exc: BaseException, comm_size: int, elapsed: float) -> dict:
    """The result record of a failed case."""
    return {"status": "error", "case": case.id, "case_hash": case.hash, "index": case.index,
            "mesh_label": case.mesh.name, "theta_deg": case.theta_deg, "rate": case.rate,
            "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8),
            "timings": {"total_s": elapsed},
            "inputs": provenance.provenance({"mesh_spec": case.mesh.to_dict()}, ranks=comm_size)}


# ---------------------------------------------------------------------------------------
# the sweep

def _prepare_meshes(scene: Scene, world) -> dict:
    """Build config meshes once (world rank 0), hash files; {label: (sha256, cells)} on every rank."""
    info, err = {}, None
    if world.rank == 0:
        try:
            from mpi4py import MPI
            for m in scene.meshes:
                if m.file:
                    rep = meshmod.inspect_msh(m.file)
                    info[m.name] = (file_sha256(m.file), int(rep.get("cells", 0)))
                else:
                    rve = m.load(MPI.COMM_SELF)
                    info[m.name] = (rve.sha256, int(rve.report.get("cells", 0)))
        except InputError as e:  # every rank raises the same error (picklable parts only)
            err = ("input", e.name, e.value, e.allowed, str(e))
        except MeshCheckError as e:
            err = ("mesh", e.path, e.problem)
        except Exception as e:  # noqa: BLE001
            err = ("other", f"{type(e).__name__}: {e}")
    err, info = world.bcast((err, info), root=0)
    if err is not None:
        if err[0] == "input":
            ex = InputError(*err[1:4])
            ex.args = (err[4],)
            raise ex
        if err[0] == "mesh":
            raise MeshCheckError(*err[1:])
        raise RuntimeError(err[1])
    return info


def _done_count(out_dir, cases) -> int:
    """Number of cases with a valid result file now."""
    return sum(valid_result(out_dir, c) is not None for c in cases)


def run_sweep(scene: Scene, out_dir, ranks_per_case: int = 1, comm=None, keep_failed: bool = False,
              progress=True, only: list | None = None) -> dict:
    """Run (or resume) a sweep; returns the summary {cases, ok, failed, skipped, results}."""
    from mpi4py import MPI

    world = MPI.COMM_WORLD if comm is None else comm
    rpc = int(check_range("--ranks-per-case", ranks_per_case, 1, world.size))
    if world.size % rpc:
        raise InputError("--ranks-per-case", ranks_per_case, f"a divisor of the rank count {world.size}")
    out = Path(out_dir)
    t0 = time.perf_counter()
    cases = make_cases(scene)
    if only:
        unknown = sorted(set(only) - {c.id for c in cases})
        if unknown:
            raise InputError("--only", unknown, "case ids of this scene (see `rvehom sweep SCENE --list`)")
        cases = [c for c in cases if c.id in set(only)]
    minfo = _prepare_meshes(scene, world)
    for c in cases:
        c.mesh_sha256, c.cells = minfo[c.mesh.name]
        c.hash = case_hash(c, scene)
    todo = []
    skipped = 0
    for c in cases:
        if valid_result(out, c) is not None:
            skipped += 1
            continue
        if keep_failed:
            p = result_path(out, c)
            try:
                if json.loads(p.read_text()).get("status") == "error" and json.loads(p.read_text()).get("case_hash") == c.hash:
                    skipped += 1
                    continue
            except (OSError, ValueError):
                pass
        todo.append(c)
    world.barrier()                                   # everyone decided from the same files
    n_groups = world.size // rpc
    color = world.rank // rpc
    sub = world.Split(color, world.rank)
    mine = assign_groups(todo, n_groups)[color]
    if world.rank == 0:
        provenance.write_json(out / "manifest.json", {
            "scene": scene.to_dict(), "scene_file": scene.path, "scene_sha256": scene.sha256,
            "ranks": world.size, "ranks_per_case": rpc, "groups": n_groups,
            "cases": [{"id": c.id, "hash": c.hash, "mesh_label": c.mesh.name, "theta_deg": c.theta_deg,
                       "rate": c.rate, "t_end": c.t_end, "mesh_sha256": c.mesh_sha256} for c in cases],
            "inputs": provenance.provenance({"scene": scene.path}, ranks=world.size)})
        if progress:
            print(f"[sweep] {scene.name}: {len(cases)} cases, {skipped} already done, {len(todo)} to run "
                  f"on {n_groups} group(s) of {rpc} rank(s) -> {out}", flush=True)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    n_total = len(cases)
    ran = 0
    for c in mine:
        tc = time.perf_counter()
        try:
            res = run_case(c, scene, out, sub)
        except Exception as e:  # noqa: BLE001 - record and go on with the next case
            res = _error_result(c, e, sub.size, time.perf_counter() - tc)
        ran += 1
        if sub.rank == 0:
            provenance.write_json(result_path(out, c), res)
            if progress:
                done = _done_count(out, cases)
                el = time.perf_counter() - t0
                rate = ran / el
                left = (len(mine) - ran) / rate if rate > 0 else float("nan")
                msg = (f"path peak sig11 {res['peak']['sig11'] / 1e6:.2f}, sig22 {res['peak']['sig22'] / 1e6:.2f} MPa"
                       if res["status"] == "ok" else f"FAILED: {res['error'][:160]}")
                print(f"[sweep g{color}] case {done}/{n_total} {c.id} ({res['timings']['total_s']:.1f} s) {msg}; "
                      f"group eta {left:.0f} s", flush=True)
    sub.Free()
    world.barrier()
    summary = None
    if world.rank == 0:
        results = []
        for c in cases:
            try:
                results.append(json.loads(result_path(out, c).read_text()))
            except (OSError, ValueError):
                results.append({"status": "missing", "case": c.id})
        ok = sum(r.get("status") == "ok" for r in results)
        failed = [r["case"] for r in results if r.get("status") == "error"]
        summary = {"scene": scene.name, "cases": n_total, "ok": ok, "failed": failed, "skipped": skipped,
                   "ran": len(todo), "wall_s": time.perf_counter() - t0, "results": results,
                   "inputs": provenance.provenance({"scene": scene.path, "scene_sha256": scene.sha256,
                                                    "ranks_per_case": rpc}, ranks=world.size)}
        provenance.write_json(out / "summary.json", summary)
        if progress:
            print(f"[sweep] done: {ok}/{n_total} ok, {len(failed)} failed, {skipped} skipped, "
                  f"{summary['wall_s']:.1f} s wall", flush=True)
    return world.bcast(summary, root=0)
