"""The paper regenerated side by side: `rvehom report paper -o DIR` (and the study report hook).

    doc = paper_report(report_scene("quick"), "out/paper")      # DIR/report.md, report.json, figures

A report scene (a preset "quick" / "full", or a TOML file with the same keys, see SCENE_KEYS and
docs/report.md) names the cells and loads of each part of the paper. The work runs as studies
(rvehom.study, each stage cached by the hash of its inputs, so a re-run reuses what is finished):

    DIR/elastic/   Table 2: mesh + implicit elastic stage per configuration and fraction
    DIR/main/      Table 3, Fig 7: the yield-surface sweep on one cell at one rate, and its fit
    DIR/dif/       Table 4: tension angles at several rates on the same cell, and its fit
    DIR/curves/    Figs 5, 6: the uniaxial (theta 0) curve of each fraction and configuration

plus two parts cached here by the hash of their inputs (DIR/stages/<part>.json):

    DIR/crack/     Fig 4: one strength run per angle with the damage picture of its cell
    DIR/hypothesis.json   the vf at which square tiles give the paper's implicit E* (bisection)

The paper's values are constants below (PAPER); every table puts ours beside them with one line
per difference. SI units in every file (MPa/GPa only in the Markdown text). Collective over the
communicator: every rank computes, rank 0 writes.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import time
from pathlib import Path

from . import __version__, provenance
from .errors import InputError, SimulationError, check_range

#: the repository root (the committed meshes of the presets are under ROOT/meshes)
ROOT = Path(__file__).resolve().parent.parent

#: the paper's numbers (Table 2: E*, nu*; C11 "from the stress-strain curve", section 5.2;
#: Table 3; Table 4: rate 1/s, DIF, sigma_t Pa). Its DIF 1.20 at 1 1/s = 252.40/210: a static reference.
PAPER = {
    "table2": {"empirical": {"E": 296e9, "nu": 0.213}, "implicit": {"E": 269e9, "nu": 0.195},
               "explicit": {"E": 271e9, "nu": 0.197}, "C11_curve": 295e9},
    "table3": {"c": 50.83e6, "phi_deg": 35.64, "psi_deg": 6.0, "sigma_t": 210e6, "G_f": 121.0},
    "table4": [(1.0, 1.20, 252.40e6), (10.0, 1.25, 262.93e6), (100.0, 1.35, 283.96e6), (1000.0, 1.70, 357.58e6)],
}

#: keys of a report scene and of each of its tables
SCENE_KEYS = {
    "": {"name", "description", "materials", "static", "main", "dif", "elastic", "curves", "crack", "hypothesis"},
    "main": {"mesh", "thetas", "rates", "strain_end", "stop_drop", "n_output"},
    "dif": {"thetas", "rates", "strain_end", "stop_drop", "n_output"},
    "elastic": {"meshes"},
    "curves": {"vf", "config", "theta", "rate", "strain_end", "stop_drop", "n_output"},
    "crack": {"thetas", "rate", "strain_end", "n_output"},
    "hypothesis": {"config", "lo", "hi", "tol", "target_E", "h", "h_ceramic"},
}


def _m(name: str) -> dict:
    """A committed mesh of the repository as a mesh table."""
    return {"file": str(ROOT / "meshes" / f"{name}.msh"), "label": name}


def mesh_label(m: dict) -> str:
    """The label of a mesh table: its label, else the file stem, else config_VF% (as rvehom.source)."""
    if m.get("label"):
        return str(m["label"])
    return Path(m["file"]).stem if "file" in m else f"{m['config']}_{round(100 * m['vf'])}"


def _c(config: str, vf: float, **kw) -> dict:
    """A gmsh-built cell as a mesh table (label config_VF%)."""
    return {"config": config, "vf": vf, "label": f"{config}_{round(100 * vf)}", **kw}


#: the compressive law of the ceramic the presets use (docs/fit.md "With compressive failure":
#: f_c = 10 f_t, paper 5.1; phi 30 deg the stated default): without it c, phi are not identifiable
_CERAMIC_COMPRESSION = {"ceramic": {"f_c": 2.5e9, "phi_deg": 30.0}}
_PAPER_TENSION = [0.0, 20.0, 45.0, 70.0, 90.0]

PRESETS = {
    "quick": {
        "name": "quick", "description": "coarse committed meshes, few angles, one rate per part",
        "materials": _CERAMIC_COMPRESSION, "static": False,
        "main": {"mesh": _m("rectangular_95"), "thetas": [0.0, 45.0, 90.0, 135.0, 150.0, 160.0, 170.0, 280.0, 315.0],
                 "rates": [1000.0], "strain_end": 1.2e-2, "stop_drop": 0.5, "n_output": 120},
        "dif": {"thetas": [0.0, 45.0, 90.0], "rates": [100.0, 1000.0], "strain_end": 2e-3, "stop_drop": 0.5,
                "n_output": 80},
        "elastic": {"meshes": [_m(f"{c}_{v}") for c in ("laminate", "rectangular", "diamond", "hexagonal")
                               for v in (90, 95, 99)] + [_m("pellets_70")]},
        "curves": {"vf": [_m("rectangular_90"), _m("rectangular_95"), _m("rectangular_99")],
                   "config": [_m("rectangular_95"), _m("diamond_95"), _m("hexagonal_95"), _m("pellets_70")],
                   "theta": 0.0, "rate": 1000.0, "strain_end": 2e-3, "stop_drop": 0.6, "n_output": 120},
        "crack": {"thetas": [0.0, 45.0, 135.0, 315.0], "rate": 1000.0, "strain_end": 2e-3, "n_output": 40},
        "hypothesis": {"config": "rectangular", "lo": 0.95, "hi": 0.995, "tol": 1e-3, "target_E": 269e9},
    },
    "full": {
        "name": "full", "description": "fine cells (no snap-back reduction), the paper's 19 angles",
        "materials": _CERAMIC_COMPRESSION, "static": True,
        "main": {"mesh": _c("rectangular", 0.95, h_ceramic=2.8e-4), "thetas": "paper", "rates": [100.0, 1000.0],
                 "strain_end": 1.5e-2, "stop_drop": 0.9, "n_output": 300},
        "dif": {"thetas": [0.0, 45.0, 90.0], "rates": [1.0, 10.0, 100.0, 1000.0], "strain_end": 1.5e-3,
                "stop_drop": 0.5, "n_output": 200},
        "elastic": {"meshes": [_m(f"{c}_{v}") for c in ("laminate", "rectangular", "diamond", "hexagonal")
                               for v in (90, 95, 99)] + [_m("pellets_70")]},
        # ceramic cells of 0.28 mm, below the snap-back size; where the default polymer size is larger
        # (wide strips at 0.90, the pellets) the polymer gets the same size
        "curves": {"vf": [_c("rectangular", 0.90, h=2.8e-4, h_ceramic=2.8e-4),
                          _c("rectangular", 0.95, h_ceramic=2.8e-4), _c("rectangular", 0.99, h_ceramic=2.8e-4)],
                   "config": [_c(c, 0.95, h_ceramic=2.8e-4) for c in ("rectangular", "diamond", "hexagonal")]
                   + [_c("pellets", 0.70, h=2.8e-4, h_ceramic=2.8e-4)],
                   "theta": 0.0, "rate": 1000.0, "strain_end": 2e-3, "stop_drop": 0.6, "n_output": 200},
        "crack": {"thetas": [0.0, 45.0, 135.0, 315.0], "rate": 1000.0, "strain_end": 2e-3, "n_output": 60},
        "hypothesis": {"config": "rectangular", "lo": 0.95, "hi": 0.995, "tol": 5e-4, "target_E": 269e9},
    },
}


# ---------------------------------------------------------------------------------------
# small helpers

def _val(x):
    """A fitted value given as a number or as {"value": ..., "ci95": ...} (both fit.json shapes)."""
    if isinstance(x, dict):
        return x.get("value")
    return x


def _ci(x):
    """The 95 % interval of a {"value", "ci95"} entry (None for a bare number)."""
    return x.get("ci95") if isinstance(x, dict) else None


def _verdict(v) -> str:
    """An rve_validity entry (from the fit, when it reports one) as text; "not reported" without one."""
    if v is None:
        return "not reported"
    if isinstance(v, dict):
        for k in ("verdict", "ok", "passed", "valid"):
            if k in v:
                x = v[k]
                return ("yes" if x else "NO") if isinstance(x, bool) else str(x)
        return json.dumps(v, default=str)[:60]
    return ("yes" if v else "NO") if isinstance(v, bool) else str(v)


def _rate_key(r) -> str:
    """A rate (number or "static") as text."""
    return r if isinstance(r, str) else f"{float(r):g}"


def _rate_label(r) -> str:
    """A rate with its unit for prose: "static" or "100 1/s"."""
    return r if isinstance(r, str) else f"{float(r):g} 1/s"


def _fmt(x, scale=1.0, digits=4, unit=""):
    """A number scaled (e.g. 1e-6 for MPa) to `digits` significant digits, or "n/a"."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x * scale:.{digits}g}{unit}"


def _fmt_ci(x, scale=1.0, digits=4):
    """value [lo, hi] of a fitted entry (value only for a bare number)."""
    v, ci = _val(x), _ci(x)
    s = _fmt(v, scale, digits)
    if ci and len(ci) == 2 and None not in ci:
        s += f" [{ci[0] * scale:.{digits}g}, {ci[1] * scale:.{digits}g}]"
    return s


def static_supported() -> bool:
    """Whether this rvehom's sweep accepts the rate "static" (the quasi-static path)."""
    from .sweep import parse_scene
    try:
        parse_scene({"mesh": {"file": str(ROOT / "meshes" / "rectangular_95.msh")}, "load": {"rates": ["static"]}})
    except (InputError, TypeError, ValueError):
        return False
    return True


# ---------------------------------------------------------------------------------------
# the report scene

def report_scene(name_or_path) -> dict:
    """A report scene: the preset "quick" or "full", or a TOML file (its keys override the quick
    preset table by table; relative mesh files from the file's folder). Validated."""
    if str(name_or_path) in PRESETS:
        return check_scene(copy.deepcopy(PRESETS[str(name_or_path)]), base=ROOT)
    data, sha = provenance.read_toml(name_or_path, "report scene")
    sc = copy.deepcopy(PRESETS["quick"])
    for k, v in data.items():
        if k not in SCENE_KEYS[""]:
            raise InputError("report scene top-level keys", k, f"one of {sorted(SCENE_KEYS[''])}")
        sc[k] = v
    sc["path"], sc["sha256"] = str(name_or_path), sha
    return check_scene(sc, base=Path(name_or_path).parent)


def check_scene(sc: dict, base) -> dict:
    """Refuse unknown keys and bad values of a report scene; resolve relative mesh files from base."""
    for k in set(sc) - SCENE_KEYS[""] - {"path", "sha256", "base"}:
        raise InputError("report scene top-level keys", k, f"one of {sorted(SCENE_KEYS[''])}")
    for t, allowed in SCENE_KEYS.items():
        if not t:
            continue
        tab = sc.get(t)
        if not isinstance(tab, dict):
            raise InputError(f"report scene [{t}]", tab, "a table")
        bad = set(tab) - allowed
        if bad:
            raise InputError(f"report scene [{t}] keys", sorted(bad), f"a subset of {sorted(allowed)}")
    if not isinstance(sc.get("static", True), bool):
        raise InputError("report scene static", sc["static"], "true or false")
    h = sc["hypothesis"]
    lo = check_range("report scene hypothesis.lo", h["lo"], 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("report scene hypothesis.hi", h["hi"], lo, 1.0, lo_open=True, hi_open=True)
    check_range("report scene hypothesis.tol", h["tol"], 0.0, 0.5, lo_open=True)
    check_range("report scene hypothesis.target_E", h["target_E"], 0.0, None, lo_open=True)
    if not sc["crack"]["thetas"]:
        raise InputError("report scene crack.thetas", sc["crack"]["thetas"], "a non-empty list of angles (deg)")
    sc["base"] = str(base)

    def fix(m):
        if not isinstance(m, dict):
            raise InputError("report scene mesh table", m, "a table with file or config + vf")
        m = dict(m)
        if "file" in m and not Path(m["file"]).is_absolute():
            m["file"] = str((Path(base) / m["file"]).resolve())
        if "config" in m and "vf" in m:                      # the gmsh sizes, checked before anything runs
            from . import geometry
            side = m.get("side") or geometry.SIDE
            try:
                lay = geometry.layout(m["config"], m["vf"], side=side)
                geometry.check_sizes(m.get("h"), m.get("h_ceramic"), 0.6, geometry.default_sizes(lay, side), side)
            except InputError as e:
                raise InputError(f"report scene mesh {mesh_label(m)}: {e.name}", e.value, e.allowed) from None
        return m
    sc["main"]["mesh"] = fix(sc["main"]["mesh"])
    sc["elastic"]["meshes"] = [fix(m) for m in sc["elastic"]["meshes"]]
    for k in ("vf", "config"):
        sc["curves"][k] = [fix(m) for m in sc["curves"][k]]
    for part, study in _studies(sc, static=False).items():      # validates every study now
        from .study import parse_study
        try:
            parse_study(study, base=base)
        except InputError as e:
            raise InputError(f"report scene [{part}]: {e.name}", e.value, e.allowed, e.hint) from None
    return sc


def _tension_only(mats: dict) -> dict:
    """The scene's material overrides without the compressive law (f_c, phi_deg, G_c): the DIF
    part with a static reference runs both paths on the tensile law, the one the static path has."""
    return {ph: {k: v for k, v in (tab or {}).items() if k not in ("f_c", "phi_deg", "G_c")}
            for ph, tab in (mats or {}).items()}


def _studies(sc: dict, static: bool) -> dict:
    """The study dicts (rvehom.study schema) of a report scene's parts. static: add the rate
    "static" to the DIF sweep as its reference (when the sweep supports it). The main sweep
    always runs at the scene's rates: its compression-side angles need the ceramic's
    compressive law, which the static path does not have (docs/static.md)."""
    mats = sc.get("materials", {})
    main, dif, cur = sc["main"], sc["dif"], sc["curves"]

    def load(t, rates, thetas):
        d = {"thetas": thetas, "rates": rates, "strain_end": t["strain_end"]}
        if t.get("stop_drop") is not None:
            d["stop_drop"] = t["stop_drop"]
        return d
    main_rates = list(main["rates"])
    dif_rates = (["static"] if static else []) + list(dif["rates"])
    mesh_main = dict(main["mesh"], label=mesh_label(main["mesh"]))
    seen, curve_meshes = set(), []
    for m in cur["vf"] + cur["config"]:
        key = json.dumps(m, sort_keys=True)
        if key not in seen:
            seen.add(key)
            curve_meshes.append(m)
    return {
        "elastic": {"name": "table2", "meshes": sc["elastic"]["meshes"], "materials": mats, "elastic": {}},
        "main": {"name": "main", "mesh": mesh_main, "materials": mats, "elastic": {},
                 "sweep": {"load": load(main, main_rates, main["thetas"]), "output": {"n_output": main["n_output"]}},
                 "fit": {}},
        "dif": {"name": "dif", "mesh": mesh_main, "materials": _tension_only(mats) if static else mats,
                "sweep": {"load": load(dif, dif_rates, dif["thetas"]), "output": {"n_output": dif["n_output"]}},
                "fit": {}},
        "curves": {"name": "curves", "meshes": curve_meshes, "materials": mats,
                   "sweep": {"load": load(cur, [cur["rate"]], [cur["theta"]]),
                             "output": {"n_output": cur["n_output"]}}},
    }


# ---------------------------------------------------------------------------------------
# parts cached here (not study stages): a record DIR/stages/<part>.json with the inputs' hash

def _part_hash(inputs: dict) -> str:
    blob = {"inputs": inputs, "rvehom": __version__}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _cached_part(comm, out: Path, key: str, inputs: dict, fn):
    """(value, status, time s) of a part: its record when the hash of inputs and its files match,
    else fn() -> (value, files) run now (collective) and recorded."""
    from .study import cached_record, record_path
    h = _part_hash(inputs)
    rec = cached_record(out, key, h) if comm.rank == 0 else None
    rec = comm.bcast(rec, root=0)
    if rec is not None:
        return rec["value"], "cached", rec.get("time_s")
    t0 = time.perf_counter()
    value, files = fn()
    dt = time.perf_counter() - t0
    if comm.rank == 0:
        provenance.write_json(record_path(out, key), {
            "key": key, "hash": h, "value": value, "time_s": dt,
            "outputs": {str(Path(f).relative_to(out)): provenance.file_sha256(f) for f in files},
            "inputs": provenance.provenance({"part_inputs": inputs}, ranks=comm.size)})
    return value, "ran", dt


# ---------------------------------------------------------------------------------------
# the vf hypothesis of Table 2

def vf_for_modulus(target_E: float, config: str = "rectangular", lo: float = 0.95, hi: float = 0.995,
                   tol: float = 1e-3, materials=None, h=None, h_ceramic=None, comm=None, folder=None) -> dict:
    """The ceramic fraction at which a configuration's periodic implicit E* equals target_E (Pa):
    rvehom.studies.vf_for_E (bisection on vf, meshes cached in `folder`), in the report's shape
    (vf, E, nu, C11 (Pa) and every iterate); a target outside [E*(lo), E*(hi)] gives vf None and
    a note instead of an error, so the rest of the report is still written. Collective."""
    from mpi4py import MPI

    from . import studies
    comm = MPI.COMM_WORLD if comm is None else comm
    try:
        r = studies.vf_for_E(target_E, config, lo, hi, tol, materials=materials, comm=comm,
                             cache=None if folder is None else Path(folder), h=h, h_ceramic=h_ceramic)
    except InputError as e:
        if e.name != "target_E":
            raise
        return {"vf": None, "target_E": target_E, "config": config, "iterates": [],
                "note": f"the target E* {target_E / 1e9:.4g} GPa is not bracketed by vf {lo:g}-{hi:g} ({e})"}
    its = [{"vf": st["vf"], "vf_measured": st["vf_measured"], "E": st["E_star"], "nu": st["nu_star"],
            "C11": st["C11"], "cells": st["cells"]} for st in r["steps"]]
    return {"vf": r["vf"], "E": r["E_star"], "nu": r["nu_star"], "C11": r["C11"], "target_E": target_E,
            "config": config, "tol": tol, "iterates": its,
            "note": f"bisection on vf in [{lo:g}, {hi:g}] to {tol:g}, last bracket interpolated; default gmsh sizes"}


# ---------------------------------------------------------------------------------------
# Fig 4: damage pictures of strength runs

def crack_pictures(sc: dict, materials, out: Path, comm) -> tuple[dict, list]:
    """One strength run per angle of [crack] on the main cell, each with its damage picture;
    DIR/crack/theta_<t>.png + .csv; ({theta: png}, files). Collective."""
    from .source import MeshSource
    from .strength import StrengthParams, run_strength
    c = sc["crack"]
    m = sc["main"]["mesh"]
    folder = out / "crack"
    if comm.rank == 0:
        folder.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    src = MeshSource.from_table(m, sc["base"])
    rve = src.load(comm)
    pics, files = {}, []
    for th in c["thetas"]:
        stem = folder / f"theta_{float(th):g}"
        p = StrengthParams(theta_deg=float(th), rate=float(c["rate"]), strain_end=float(c["strain_end"]),
                           n_output=int(c["n_output"]), picture=str(stem.with_suffix(".png")))
        sr = run_strength(rve, materials, p, stem.with_suffix(".csv"))
        if comm.rank == 0:
            pics[f"{float(th):g}"] = {"png": stem.with_suffix(".png").name,
                                      "damaged_cells": sr.result.get("damaged_cells"),
                                      "peak_sig11": sr.result["peak"].get("sig11"),
                                      "peak_sig22": sr.result["peak"].get("sig22")}
            files += [stem.with_suffix(".png"), stem.with_suffix(".csv")]
    return pics, files


# ---------------------------------------------------------------------------------------
# figures (rank 0)

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path) -> Path:
    plt = _plt()
    path = Path(path)
    tmp = path.with_name(path.stem + ".part.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def fig4(pics: dict, crack_dir: Path, path) -> Path:
    """The crack pictures side by side (paper Fig 4 a-d)."""
    plt = _plt()
    n = len(pics)
    nc = min(n, 2)
    nr = math.ceil(n / nc)
    fig, axes = plt.subplots(nr, nc, figsize=(4.4 * nc, 4.2 * nr + 0.4), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, (th, p) in zip(axes.ravel(), pics.items()):
        img = plt.imread(crack_dir / p["png"])
        ink = (img[..., :3] < 0.97).any(axis=2)          # crop the white margin of the render
        rows, cols = ink.any(axis=1).nonzero()[0], ink.any(axis=0).nonzero()[0]
        if rows.size and cols.size:
            img = img[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        ax.imshow(img)
        ax.set_title(f"theta {th} deg ({p['damaged_cells']} damaged cells)", fontsize=8)
        ax.axis("off")
    fig.suptitle("Fig 4: damage at the end of the run (smeared rotating crack)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fig_curves(cases: list, labels: list, path, title: str) -> Path:
    """sigma_11 against eps_11 of the theta-0 curve of each listed mesh (paper Figs 5, 6)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    by = {r["mesh_label"]: (r, cv) for r, cv in cases}
    for lab in labels:
        if lab in by:
            r, cv = by[lab]
            vf = r.get("vf")
            ax.plot(cv["eps11"] * 1e3, cv["sig11"] / 1e6, lw=1.2,
                    label=f"{lab}" + (f" (vf {vf:.3f})" if vf else ""))
    ax.set_xlabel(r"$\bar\varepsilon_{11}$ (1e-3)")
    ax.set_ylabel(r"$\bar\sigma_{11}$ (MPa)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def fig7(group: dict, materials, path, out_of_plane="ignore") -> Path:
    """Our yield-surface points and fitted envelope beside the plain ceramic's surface (its Rankine
    cut-off f_t and, with a compressive law, its MC line f_c, phi) and the paper's Table 3 law."""
    import numpy as np

    from . import fit
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    P = group.get("points", [])
    x = np.array([p["point"][0] for p in P]) / 1e6
    y = np.array([p["point"][1] for p in P]) / 1e6
    ok = np.array([p["reached"] for p in P], bool)
    ax.plot(x[ok], y[ok], "o", color="C0", label="composite RVE (failed)")
    ax.plot(x[~ok], y[~ok], "o", mfc="none", color="C0", label="composite RVE (ended before failure)")
    cap = 1.3 * max(np.abs(np.concatenate([x, y, [300.0]]))) * 1e6
    law = group.get("law") or {}
    c, phi, st = (_val(law.get(k)) for k in ("c", "phi_deg", "sigma_t"))
    if c and phi and st:
        env = fit.envelope_2d(c, phi, st, out_of_plane, scale_cap=cap)
        ax.plot(env[:, 0] / 1e6, env[:, 1] / 1e6, "-", color="C0", lw=1,
                label=f"fitted MMC (c {c / 1e6:.0f} MPa, phi {phi:.1f}, sigma_t {st / 1e6:.0f} MPa)")
    elif st:
        ax.plot([st / 1e6, st / 1e6, -cap / 1e6], [-cap / 1e6, st / 1e6, st / 1e6], "-", color="C0", lw=1,
                label=f"fitted cut-off sigma_t {st / 1e6:.0f} MPa (c, phi not determined)")
    cer = materials.ceramic
    f_t, f_c, phic = cer.f_t, getattr(cer, "f_c", None), getattr(cer, "phi_deg", None)
    if f_c and phic:
        k = (1 + math.sin(math.radians(phic))) / (1 - math.sin(math.radians(phic)))
        cc, ph = fit.mc_c_phi(k, f_c)
        env = fit.envelope_2d(cc, ph, f_t, out_of_plane, scale_cap=max(cap, 1.2 * f_c))
        ax.plot(env[:, 0] / 1e6, env[:, 1] / 1e6, "--", color="C3", lw=1,
                label=f"plain ceramic (f_t {f_t / 1e6:.0f}, f_c {f_c / 1e6:.0f} MPa, phi {phic:g})")
    else:
        L = cap / 1e6
        ax.plot([f_t / 1e6, f_t / 1e6, -L], [-L, f_t / 1e6, f_t / 1e6], "--", color="C3", lw=1,
                label=f"plain ceramic Rankine f_t {f_t / 1e6:.0f} MPa")
    pt = PAPER["table3"]
    env = fit.envelope_2d(pt["c"], pt["phi_deg"], pt["sigma_t"], out_of_plane, scale_cap=cap)
    ax.plot(env[:, 0] / 1e6, env[:, 1] / 1e6, ":", color="k", lw=1, label="paper Table 3 MMC")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"$\sigma_1$ (MPa)")
    ax.set_ylabel(r"$\sigma_2$ (MPa)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Fig 7: effective yield surface, composite and plain ceramic", fontsize=9)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------
# tables

def table2(elastic_dir: Path, labels: list, main_json: Path, hyp: dict, explicit_group: dict | None) -> tuple[str, dict]:
    """Markdown Table 2 (ours beside the paper) and its data: the cells of elastic_dir, then the main
    cell (main_json, the implicit solve of the strength sweep's own mesh)."""
    P = PAPER["table2"]
    rows = []
    for lab, f in [(lab, elastic_dir / f"{lab}.json") for lab in labels] + [(f"{main_json.stem} (main cell)", main_json)]:
        try:
            d = json.loads(Path(f).read_text())
        except (OSError, ValueError):
            continue
        rom = d["bounds"]["rule_of_mixtures"]
        hs = (d["bounds"].get("hs_lower") or {}).get("E"), (d["bounds"].get("hs_upper") or {}).get("E")
        hs_nu = (d["bounds"].get("hs_upper") or {}).get("nu")
        rows.append({"label": lab, "vf": d.get("vf"), "E": d["E_star"], "nu": d["nu_star"], "C11": d["C"][0][0],
                     "rom_E": rom["E"], "rom_nu": rom["nu"], "hs_E": hs, "hs_upper_nu": hs_nu})
    G = 1e-9
    lines = ["| cell | vf | rule of mixtures E / nu | periodic implicit E* (GPa) | nu* | C11 (GPa) | HS bounds E (GPa) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        hs = "n/a" if None in r["hs_E"] else f"{r['hs_E'][0] * G:.1f} - {r['hs_E'][1] * G:.1f}"
        lines.append(f"| {r['label']} | {_fmt(r['vf'], 1, 4)} | {r['rom_E'] * G:.1f} / {r['rom_nu']:.3f} | "
                     f"{r['E'] * G:.1f} | {r['nu']:.4f} | {r['C11'] * G:.1f} | {hs} |")
    if hyp.get("vf"):
        lines.append(f"| {hyp['config']} at the hypothesis vf | {hyp['vf']:.4f} | - | {hyp['E'] * G:.1f} | "
                     f"{hyp['nu']:.4f} | {hyp['C11'] * G:.1f} | - |")
    lines.append(f"| **paper Table 2** (cell not stated) | - | {P['empirical']['E'] * G:.0f} / {P['empirical']['nu']:.3f} "
                 f"(empirical) | {P['implicit']['E'] * G:.0f} (implicit) | {P['implicit']['nu']:.3f} | "
                 f"{P['C11_curve'] * G:.0f} (\"E from the stress-strain curve\", 5.2) | - |")
    ex = None
    if explicit_group is not None:
        pr = explicit_group.get("properties") or {}
        ex = {"E": _val(pr.get("E")), "nu": _val(pr.get("nu")), "C2": explicit_group.get("C2"),
              "rate": explicit_group.get("reference_rate")}
    main = next((r for r in rows if r["label"].endswith("(main cell)")), rows[0] if rows else None)
    why = []
    if main:
        why.append(f"- E* {main['E'] * G:.1f} GPa ({main['label']}) vs the paper's implicit 269 GPa: the paper does "
                   f"not state its cell; square tiles reach 269 GPa only at vf "
                   f"{_fmt(hyp.get('vf'), 1, 4)} (hypothesis below), above the 0.90-0.99 of Fig 5's labels.")
        why.append(f"- nu* {main['nu']:.4f} vs 0.195: at the hypothesis vf square tiles give nu* "
                   f"{_fmt(hyp.get('nu'), 1, 4)}, so E* and nu* of the paper fit one cell; the HS upper bound's nu "
                   f"({_fmt(main['hs_upper_nu'], 1, 4)}) does not, so \"at the HS upper bound\" does not explain it.")
        why.append(f"- rule of mixtures {main['rom_E'] * G:.1f} GPa vs the paper's empirical 296 GPa: the Voigt "
                   f"average at vf {_fmt(main['vf'], 1, 3)}; 296 GPa is the Voigt value at vf "
                   f"{(296e9 - 25e9) / (304e9 - 25e9):.3f}.")
        why.append(f"- C11 (the uniaxial-strain slope sigma_11/eps_11 a strain-driven curve shows) "
                   f"{main['C11'] * G:.1f} GPa vs the paper's 295 GPa: at the hypothesis vf C11 = "
                   f"{_fmt(hyp.get('C11'), G, 4)} GPa, consistent with the paper's 295 being C11 of the same "
                   f"cell (section 5.2 calls it E).")
    if ex and ex["E"]:
        why.append(f"- explicit: E*, nu* from the dynamic curves' elastic rows ({_rate_label(ex['rate'])}) "
                   f"{ex['E'] * G:.1f} GPa / {_fmt(ex['nu'], 1, 4)} vs the paper's explicit 271 / 0.197; our implicit "
                   f"E* of the same mesh is {main['E'] * G:.1f} GPa ({100 * (ex['E'] / main['E'] - 1):+.1f} %): a check "
                   f"only, the card's constants are the implicit ones.")
    hyp_md = ""
    if hyp.get("vf"):
        its = ", ".join(f"{i['vf']:.4f}: {i['E'] * G:.1f}" for i in hyp["iterates"])
        hyp_md = (f"**vf hypothesis.** Square tiles ({hyp['config']}, periodic implicit, P1, default gmsh sizes) "
                  f"give the paper's E* = {hyp['target_E'] * G:.0f} GPa at vf = **{hyp['vf']:.4f}** "
                  f"(E* {hyp['E'] * G:.2f} GPa, nu* **{hyp['nu']:.4f}** (paper 0.195), C11 **{hyp['C11'] * G:.1f} GPa** "
                  f"(paper 295)). Bisection iterates (vf: E* GPa): {its}.")
    elif hyp:
        hyp_md = f"**vf hypothesis.** {hyp.get('note', 'not computed')}"
    md = "\n".join(lines) + "\n\n" + "\n".join(why) + "\n\n" + hyp_md + "\n"
    return md, {"rows": rows, "hypothesis": hyp, "explicit_check": ex, "paper": P}


def table3(group: dict | None, materials) -> tuple[str, dict]:
    """Markdown Table 3 (c, phi, psi, sigma_t, G_f beside the paper) and its data."""
    P = PAPER["table3"]
    if group is None:
        return "No fit (the main sweep has no successful case).\n", {}
    law, pr = group.get("law") or {}, group.get("properties") or {}
    rate = group.get("reference_rate")
    ent = {"c": law.get("c", pr.get("c")), "phi_deg": law.get("phi_deg", pr.get("phi_deg")),
           "psi_deg": pr.get("psi_deg"), "sigma_t": law.get("sigma_t", pr.get("sigma_t")), "G_f": pr.get("G_f")}
    rows = [("cohesion c", "c", 1e-6, "MPa"), ("friction angle phi", "phi_deg", 1, "deg"),
            ("dilation angle psi", "psi_deg", 1, "deg"), ("tensile strength sigma_t", "sigma_t", 1e-6, "MPa"),
            ("fracture energy G_f", "G_f", 1, "N/m")]
    n_mc, n_cut = len(law.get("mc_points") or []), len(law.get("cutoff_points") or [])
    notes = law.get("notes") or []
    lines = [f"| property | ours ({_rate_label(rate)}) | paper | unit |", "|---|---|---|---|"]
    for name, k, s, u in rows:
        lines.append(f"| {name} | {_fmt_ci(ent[k], s)} | {P[k] * s:g} | {u} |")
    cer = materials.ceramic
    kind = "quasi-static" if rate == "static" else "explicit dynamic"
    why = [(f"- all values: {kind} RVE runs at {_rate_label(rate)}; the paper's Table 3 is quasi-static "
            f"(its Table 4 DIF 1.20 at 1 1/s implies that).")]
    c, phi, st = (_val(ent[k]) for k in ("c", "phi_deg", "sigma_t"))
    if c is None:
        why.append(f"- c, phi not determined: {n_mc} failure point(s) off the cut-off ({'; '.join(notes) or 'see fit.json'}).")
    else:
        sc = _val(law.get("sigma_c"))
        why.append(f"- c {c / 1e6:.1f} vs 50.83 MPa, phi {phi:.1f} vs 35.64 deg from {n_mc} MC point(s): our ceramic's "
                   f"compressive law (f_c {_fmt(getattr(cer, 'f_c', None), 1e-6, 4)} MPa, phi "
                   f"{_fmt(getattr(cer, 'phi_deg', None), 1, 3)} deg) sets sigma_c = {_fmt(sc, 1e-6, 4)} MPa; "
                   f"the paper's sigma_c = 198 MPa is below its own sigma_t (its Table 3 violates eq 21).")
    if st is not None:
        why.append(f"- sigma_t {st / 1e6:.1f} vs 210 MPa: mean major stress of {n_cut} cut-off point(s) at "
                   f"{_rate_label(rate)}; our ceramic f_t is {cer.f_t / 1e6:.0f} MPa (the paper does not state "
                   f"its own), and the composite fails below it where the polymer strips concentrate stress.")
    psi = _val(ent["psi_deg"])
    why.append(f"- psi {_fmt(psi, 1, 3)} vs 6 deg: {(group.get('dilation') or {}).get('basis', 'n/a')}; the "
               f"dilation of a crack model is the crack-opening direction.")
    gf = group.get("fracture_energy") or {}
    per = [_val(g.get("G_f_dissipated", g.get("G_f"))) for g in (gf.get("cases") or {}).values()]
    per = [x for x in per if x is not None]
    rng = f"; per case {min(per):.4g}-{max(per):.4g} N/m over {len(per)} cut-off case(s)" if per else ""
    why.append(f"- G_f {_fmt(_val(ent['G_f']), 1, 4)} vs 121 N/m: {gf.get('basis', 'n/a')}{rng}; dissipated energy "
               f"per cell side taken after localisation (no RVE exists then), and on mixed paths it includes "
               f"compressive crushing.")
    per_rate = []
    for rk, e in (group.get("per_rate") or {}).items():
        f = e.get("fit") or {}
        per_rate.append({"rate": rk, "c": f.get("c"), "phi_deg": f.get("phi_deg"), "sigma_t": f.get("sigma_t"),
                         "cases": len(e.get("cases") or []), "censored": len(e.get("censored") or [])})
    sub = ""
    if len(per_rate) > 1:
        sub = ("\nPer rate (the table above is the reference rate's):\n\n| rate (1/s) | c (MPa) | phi (deg) | "
               "sigma_t (MPa) | failed / censored cases |\n|---|---|---|---|---|\n" + "\n".join(
                   f"| {r['rate']} | {_fmt_ci(r['c'], 1e-6)} | {_fmt_ci(r['phi_deg'], 1)} | {_fmt_ci(r['sigma_t'], 1e-6)} | "
                   f"{r['cases']} / {r['censored']} |" for r in per_rate) + "\n")
    md = "\n".join(lines) + "\n" + sub + "\n" + "\n".join(why) + "\n"
    return md, {"ours": ent, "rate": rate, "paper": P, "mc_points": n_mc, "cutoff_points": n_cut, "notes": notes,
                "per_rate": per_rate}


def table4(group: dict | None) -> tuple[str, dict]:
    """Markdown Table 4 (DIF and sigma_t per rate beside the paper, both normalisations) and its data."""
    pap = {r: (d, s) for r, d, s in PAPER["table4"]}
    if group is None or not group.get("dif"):
        why = ("DIF not determined: the DIF sweep needs sigma_t at two or more rates (or a static reference); "
               + ("; ".join(w for e in (group or {}).get("per_rate", {}).values() for w in e.get("warnings", []))
                  or "no cut-off point"))
        rows = []
        if group:
            for rk, e in (group.get("per_rate") or {}).items():
                f = e.get("fit") or {}
                rows.append({"rate": rk, "sigma_t": _val(f.get("sigma_t")), "dif": None})
        lines = ["| rate (1/s) | ours sigma_t (MPa) | ours DIF | paper DIF (static ref) | paper sigma_t (MPa) |",
                 "|---|---|---|---|---|"]
        for r in rows:
            p = pap.get(float(r["rate"])) if r["rate"] != "static" else None
            lines.append(f"| {r['rate']} | {_fmt(r['sigma_t'], 1e-6, 5)} | n/a | {p[0] if p else '-'} | "
                         f"{p[1] / 1e6 if p else '-'} |")
        return "\n".join(lines) + "\n\n- " + why + "\n", {"rows": rows, "reason": why}
    dif = group["dif"]
    ref_r = dif.get("reference_rate")
    ref_s = _val(dif.get("reference_strength"))
    ref_num = None if isinstance(ref_r, str) or ref_r is None or (isinstance(ref_r, float) and math.isnan(ref_r)) \
        else float(ref_r)
    paper_ref = pap.get(ref_num, (None, None))[1] if ref_num is not None else 210e6
    lines = [(f"| rate (1/s) | ours sigma_t (MPa) | ours DIF (ref {_rate_key(ref_r)}) | paper sigma_t (MPa) | "
              f"paper DIF (static ref 210 MPa) | paper DIF (ref {_rate_key(ref_r)}) | RVE valid in time |"),
             "|---|---|---|---|---|---|---|"]
    rows = []
    for r in dif["rows"]:
        rate = r["rate"]
        p = pap.get(float(rate)) if not isinstance(rate, str) else None
        pd2 = p[1] / paper_ref if p and paper_ref else None
        rows.append({"rate": rate, "sigma_t": _val(r.get("strength")), "dif": _val(r.get("dif")),
                     "ci95": _ci(r.get("dif")), "paper_dif": p[0] if p else None,
                     "paper_sigma_t": p[1] if p else None, "paper_dif_same_ref": pd2,
                     "rve_validity": r.get("rve_validity")})
        lines.append(f"| {_rate_key(rate)} | {_fmt(_val(r.get('strength')), 1e-6, 5)} | {_fmt_ci(r.get('dif'), 1, 4)} | "
                     f"{_fmt(p[1] if p else None, 1e-6, 5)} | {p[0] if p else '-'} | {_fmt(pd2, 1, 4)} | "
                     f"{_verdict(r.get('rve_validity'))} |")
    lines.append("| **paper static** | | | 210 | 1.00 | | |")
    why = [(f"- reference: ours {_rate_key(ref_r)} ({_fmt(ref_s, 1e-6, 5)} MPa); the paper's DIFs are relative to a "
            f"static 210 MPa (252.40 / 210 = 1.20); the last column renormalises the paper's to our reference.")]
    for r in rows:
        if r["dif"] is not None and r["paper_dif_same_ref"] and r["rate"] != ref_r:
            d = r["dif"] / r["paper_dif_same_ref"] - 1
            why.append(f"- DIF at {_rate_label(r['rate'])}: ours {r['dif']:.3f}, the paper's {r['paper_dif_same_ref']:.3f} "
                       f"on the same reference ({100 * d:+.1f} %).")
    why.append("- mechanism: our ceramic law is rate-independent, so our DIF is the inertia of one explicit cell "
               "(a structural response where the time to peak nears the wave transit across the cell, not a "
               "material property); the paper does not state where its rate effect comes from.")
    why.append("- sigma_t per rate: the tension-side angles of the DIF sweep (cut-off points), mesh of the main sweep.")
    return "\n".join(lines) + "\n\n" + "\n".join(why) + "\n", {"rows": rows, "reference_rate": ref_r,
                                                             "reference_strength": ref_s, "jh2": dif.get("jh2"),
                                                             "bilinear": dif.get("bilinear")}


# ---------------------------------------------------------------------------------------
# the paper report

def _fit_group(folder: Path) -> dict | None:
    """The (first) group of a study's fit/fit.json (None when absent)."""
    try:
        g = json.loads((folder / "fit" / "fit.json").read_text())["groups"]
    except (OSError, ValueError, KeyError):
        return None
    return next(iter(g.values())) if g else None


def _stage_times(doc: dict, out: Path, part: str) -> list[dict]:
    """Per stage of a study: status, time in this call and the time it took when it ran (cached: from
    its record)."""
    from .study import record_path
    rows = []
    for e in doc["stages"]:
        orig = e.get("time_s")
        if e["status"] == "cached":
            try:
                orig = json.loads(record_path(out, e["key"]).read_text()).get("time_s")
            except (OSError, ValueError):
                orig = None
        rows.append({"part": part, "stage": e["key"], "status": e["status"],
                     "time_s": e.get("time_s") if e["status"] == "ran" else 0.0, "time_s_when_run": orig})
    return rows


def paper_report(sc: dict, out_dir, comm=None, progress: bool = True) -> dict:
    """Run (or reuse) every part of a report scene and write DIR/report.md, DIR/report.json and the
    figures fig4_crack.png, fig5_curves_vf.png, fig6_curves_config.png, fig7_yield_surface.png.
    Collective over comm (COMM_WORLD by default); returns the report.json content."""
    from mpi4py import MPI

    from .materials import load_materials
    from .study import parse_study, run_study, sweep_cases
    comm = MPI.COMM_WORLD if comm is None else comm
    out = Path(out_dir)
    t_all = time.perf_counter()
    use_static = bool(sc.get("static", True)) and static_supported()
    studies = _studies(sc, static=use_static)
    materials = load_materials(None, sc.get("materials", {}), override_name="report scene materials.{phase}.{key}")
    times, docs = [], {}

    def say(msg):
        if progress and comm.rank == 0:
            print(f"[report] {msg}", flush=True)

    for part in ("elastic", "main", "dif", "curves"):
        say(f"{part}: study in {out / part}")
        st = parse_study(studies[part], base=sc["base"])
        docs[part] = run_study(st, out / part, comm=comm, progress=progress)
        times += _stage_times(docs[part], out / part, part)
        bad = [e["key"] for e in docs[part]["stages"] if e["status"] in ("failed", "blocked", "error")]
        if bad:
            raise SimulationError(f"report part {part}: stage(s) {', '.join(bad)} did not finish (see "
                                  f"{out / part / 'study.json'}; a re-run retries the failed cases)")
    h = sc["hypothesis"]
    hyp_inputs = {"hypothesis": h, "phases": {p: {"E": getattr(materials, p).E, "nu": getattr(materials, p).nu}
                                              for p in ("ceramic", "polymer")}}

    def run_hyp():
        folder = out / "hypothesis"
        if comm.rank == 0:
            folder.mkdir(parents=True, exist_ok=True)
        r = vf_for_modulus(h["target_E"], h["config"], h["lo"], h["hi"], h["tol"], materials, h.get("h"),
                           h.get("h_ceramic"), comm, folder)
        p = out / "hypothesis.json"
        if comm.rank == 0:
            provenance.write_json(p, {**r, "inputs": provenance.provenance(hyp_inputs, comm.size)})
        return r, [p]
    say("hypothesis: vf at which square tiles give the paper's E*")
    hyp, status, dt = _cached_part(comm, out, "hypothesis", hyp_inputs, run_hyp)
    times.append({"part": "hypothesis", "stage": "hypothesis", "status": status,
                  "time_s": dt if status == "ran" else 0.0, "time_s_when_run": dt})
    crack_inputs = {"crack": sc["crack"], "mesh": sc["main"]["mesh"], "materials": materials.to_dict(),
                    "mesh_sha256": provenance.file_sha256(sc["main"]["mesh"]["file"])
                    if "file" in sc["main"]["mesh"] else None}
    say("crack: the Fig 4 runs")
    pics, status, dt = _cached_part(comm, out, "crack", crack_inputs,
                                    lambda: crack_pictures(sc, materials, out, comm))
    times.append({"part": "crack", "stage": "crack", "status": status,
                  "time_s": dt if status == "ran" else 0.0, "time_s_when_run": dt})
    doc = None
    if comm.rank == 0:
        t0 = time.perf_counter()
        main_g, dif_g = _fit_group(out / "main"), _fit_group(out / "dif")
        main_label = mesh_label(sc["main"]["mesh"])
        labels = [mesh_label(m) for m in sc["elastic"]["meshes"]]
        t2, d2 = table2(out / "elastic" / "elastic", labels, out / "main" / "elastic" / f"{main_label}.json", hyp, main_g)
        t3, d3 = table3(main_g, materials)
        t4, d4 = table4(dif_g)
        curves = sweep_cases(out / "curves" / "sweep")

        lab = mesh_label
        figs = {"fig4": fig4(pics, out / "crack", out / "fig4_crack.png"),
                "fig5": fig_curves(curves, [lab(m) for m in sc["curves"]["vf"]], out / "fig5_curves_vf.png",
                                   f"Fig 5: theta {sc['curves']['theta']:g} deg at {sc['curves']['rate']:g} 1/s, "
                                   "per ceramic fraction"),
                "fig6": fig_curves(curves, [lab(m) for m in sc["curves"]["config"]], out / "fig6_curves_config.png",
                                   f"Fig 6: theta {sc['curves']['theta']:g} deg at {sc['curves']['rate']:g} 1/s, "
                                   "per configuration"),
                "fig7": fig7(main_g or {}, materials, out / "fig7_yield_surface.png")}
        peaks = {r["mesh_label"]: max(cv["sig11"]) for r, cv in curves}
        times.append({"part": "report", "stage": "tables and figures", "status": "ran",
                      "time_s": time.perf_counter() - t0, "time_s_when_run": time.perf_counter() - t0})
        wall = time.perf_counter() - t_all
        main_rates = f"{', '.join(_rate_key(r) for r in sc['main']['rates'])} 1/s"
        rate_note = (f"the explicit path at {main_rates} for Table 3 (its compression-side angles need the "
                     "compressive law, which the static path has not); "
                     + ("the rate \"static\" (quasi-static path) as the DIF reference, the DIF part on the "
                        "tensile law only (compressive law off in both paths: the static path has the tensile "
                        "law only)" if use_static else
                        f"the lowest DIF rate ({_rate_label(min(sc['dif']['rates']))}) as the DIF reference "
                        + ("(the scene has static = false)" if static_supported() else
                           "(no \"static\" rate in this rvehom's sweep)")))
        doc = {"scene": sc.get("name"), "scene_file": sc.get("path"), "static_used": use_static,
               "rate_note": rate_note, "table2": d2, "table3": d3, "table4": d4,
               "curves_peak_sig11": peaks, "crack": pics, "figures": {k: str(v.name) for k, v in figs.items()},
               "stage_times": times, "wall_s": wall,
               "dominant_stage": "{part}/{stage}".format(**max(times, key=lambda t: t.get("time_s_when_run") or 0.0)),
               "inputs": provenance.provenance({"report_scene": {k: v for k, v in sc.items()},
                                                "report_scene_sha256": sc.get("sha256")}, comm.size)}
        provenance.write_json(out / "report.json", doc)
        provenance.atomic_write_text(out / "report.md", report_markdown(doc, t2, t3, t4, sc))
    return comm.bcast(doc, root=0)


def _times_md(times: list, wall: float) -> str:
    lines = ["| part | stage | status | time now (s) | time when it ran (s) |", "|---|---|---|---|---|"]
    for t in times:
        lines.append(f"| {t['part']} | {t['stage']} | {t['status']} | {_fmt(t['time_s'], 1, 3)} | "
                     f"{_fmt(t['time_s_when_run'], 1, 3)} |")
    total = sum(t.get("time_s_when_run") or 0.0 for t in times)
    top = max(times, key=lambda t: t.get("time_s_when_run") or 0.0)
    return ("\n".join(lines) + f"\n\nWall time of this call: {wall:.1f} s. Sum of the stage times when they ran: "
            f"{total:.1f} s; the largest is {top['part']}/{top['stage']} ({_fmt(top['time_s_when_run'], 1, 3)} s, "
            f"{100 * (top['time_s_when_run'] or 0) / max(total, 1e-9):.0f} %).\n")


def _spread_line(peaks: dict, labels: list, what: str) -> str:
    """One line: the range of the peaks of the listed curves and its spread relative to their mean."""
    v = [peaks[k] for k in labels if k in peaks]
    if len(v) < 2:
        return f"Per {what}: fewer than two curves."
    mean = sum(v) / len(v)
    return (f"Per {what} ({', '.join(k for k in labels if k in peaks)}): peaks {min(v) / 1e6:.0f}-{max(v) / 1e6:.0f} "
            f"MPa, spread {(max(v) - min(v)) / mean * 100:.0f} % of their mean.")


def report_markdown(doc: dict, t2: str, t3: str, t4: str, sc: dict) -> str:
    """The text of DIR/report.md."""
    c = sc["curves"]
    peaks = ", ".join(f"{k} {v / 1e6:.0f}" for k, v in doc["curves_peak_sig11"].items())
    return f"""# The paper regenerated by rvehom (scene `{sc.get('name')}`)

Made by `rvehom report paper` (rvehom {__version__}); every number below comes from this run's
files (report.json; the studies in elastic/, main/, dif/, curves/; crack/, hypothesis.json).
Rates: {doc['rate_note']}.

## Table 2: homogenous elastic properties

{t2}
## Table 3: plasticity properties of the homogenised material

{t3}
## Table 4: strain-rate function

{t4}
## Fig 4: crack pictures

![Fig 4](fig4_crack.png)

Damage (smeared rotating crack, no discrete fracture) at the end of runs at {sc['crack']['rate']:g} 1/s on the main
cell, theta {', '.join(f'{t:g}' for t in sc['crack']['thetas'])} deg (the paper: 0, 45, 135, 315 with discrete fracture).

## Figs 5 and 6: stress-strain curves per ceramic fraction and per configuration

![Fig 5](fig5_curves_vf.png)
![Fig 6](fig6_curves_config.png)

Uniaxial macro-strain (theta {c['theta']:g} deg) at {c['rate']:g} 1/s. Peak sigma_11 (MPa): {peaks}.
{_spread_line(doc['curves_peak_sig11'], [mesh_label(m) for m in c['vf']], 'fraction')}
{_spread_line(doc['curves_peak_sig11'], [mesh_label(m) for m in c['config']], 'configuration')}
The paper shows these curves without numbers and says the peaks are "similar" across fractions (90-99 %) and
configurations while the slopes differ; the spreads above are ours to set beside that statement.

## Fig 7: effective yield surface with the plain ceramic

![Fig 7](fig7_yield_surface.png)

## Wall time per stage

{_times_md(doc['stage_times'], doc['wall_s'])}"""


# ---------------------------------------------------------------------------------------
# the study report hook (`rvehom run` with a [report] table)

def study_report(study, records: dict, out_dir) -> list:
    """The ReportStage of rvehom.study: DIR/report/report.md with the study's elastic constants, fit
    (c, phi, sigma_t beside the paper's Table 3), DIF table and the yield-surface figure; the files."""
    from .materials import MaterialSet
    out_dir = Path(out_dir)
    root = out_dir.parent
    parts, files = [f"# Study report: {study.name}\n"], []
    el = [k for k in records if k.startswith("elastic-")]
    if el:
        parts.append("## Elastic constants (implicit)\n\n| cell | vf | E* (GPa) | nu* | C11 (GPa) |\n|---|---|---|---|---|")
        for k in sorted(el):
            d = json.loads((root / "elastic" / f"{k.removeprefix('elastic-')}.json").read_text())
            parts.append(f"| {k.removeprefix('elastic-')} | {_fmt(d.get('vf'), 1, 4)} | {d['E_star'] / 1e9:.2f} | "
                         f"{d['nu_star']:.4f} | {d['C'][0][0] / 1e9:.2f} |")
        parts.append(f"\nPaper Table 2: implicit {PAPER['table2']['implicit']['E'] / 1e9:.0f} GPa / "
                     f"{PAPER['table2']['implicit']['nu']}.\n")
    mats = study.material_set() if hasattr(study, "material_set") else MaterialSet()
    if "fit" in records:
        try:
            groups = json.loads((root / "fit" / "fit.json").read_text())["groups"]
        except (OSError, ValueError, KeyError):
            groups = {}
        for label, g in groups.items():
            t3, _ = table3(g, mats)
            t4, _ = table4(g)
            parts += [f"## Strength law of {label}\n", t3, f"### DIF ({label})\n", t4]
            out_dir.mkdir(parents=True, exist_ok=True)
            files.append(fig7(g, mats, out_dir / f"yield_surface_{label}.png"))
            parts.append(f"![yield surface](yield_surface_{label}.png)\n")
    parts.append("\n## Stage records\n\n| stage | time when it ran (s) |\n|---|---|")
    parts += [f"| {k} | {_fmt(r.get('time_s'), 1, 3)} |" for k, r in records.items()]
    files.append(provenance.atomic_write_text(out_dir / "report.md", "\n".join(parts) + "\n"))
    return files
