"""`rvehom fit SWEEP_DIR -o out/fit`: yield surface, Modified Mohr-Coulomb + cut-off, DIF table, cards.

Reads the case results and curves a `rvehom sweep` wrote, fits one law per mesh label
(rvehom.fit.analyse_cases) and writes: fit.json (everything, with inputs), yield_surface.png,
curves.png, dif.md / dif.csv (when there are >= 2 rates), card_<label>.inp (Abaqus) and
card_<label>.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from .options import rate_or_static


def add_arguments(p) -> None:
    """Options of `rvehom fit`."""
    p.add_argument("sweep", metavar="SWEEP_DIR", help="output folder of `rvehom sweep`")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--out-of-plane", default="ignore", metavar="MODE",
                   help="principal ordering: ignore (in-plane sigma_1, sigma_3; default), zero "
                        "(add sigma_33 = 0) or a Poisson ratio nu (sigma_33 = nu (sigma_a + sigma_b))")
    p.add_argument("--min-drop", type=float, default=0.05,
                   help="a case has failed when its stress fell by this share after the peak (default 0.05)")
    p.add_argument("--reference-rate", type=rate_or_static, default=None, metavar="1/s|static",
                   help="rate whose law goes on the card and is the DIF reference (default: 'static' when "
                        "the sweep has quasi-static cases, else the lowest rate)")
    p.add_argument("--invalid", choices=("keep", "exclude"), default="keep",
                   help="points whose case fails rve_validity: keep them in the fit, flagged (default), or "
                        "exclude them (censored points and peak_found false are always excluded)")
    p.add_argument("--reference-sigma-t", type=float, default=None, metavar="Pa",
                   help="DIF reference tensile strength instead (e.g. a quasi-static value)")
    p.add_argument("--rate0", type=float, default=1.0, metavar="1/s", help="JH-2 normalisation rate (default 1)")
    p.add_argument("--dilation-window", type=float, default=1.0,
                   help="dilation from the peak to (1 + w) x the peak strain (default 1)")
    p.add_argument("--name", default="ceramic_composite_hom", help="material name on the cards")


def _out_of_plane(v: str):
    """--out-of-plane as 'ignore', 'zero' or a float."""
    if v in ("ignore", "zero"):
        return v
    try:
        return float(v)
    except ValueError:
        raise InputError("--out-of-plane", v, "'ignore', 'zero' or a Poisson ratio in (-1, 0.5)") from None


def load_sweep(folder) -> list[tuple[dict, dict]]:
    """(result, curve) of every successful case the sweep's manifest lists, with the manifest's
    case hash; other files in cases/ (another scene, an older run) are listed and ignored."""
    from ..averaging import read_curve
    d = Path(folder) / "cases"
    man = Path(folder) / "manifest.json"
    if not d.is_dir() or not man.is_file():
        raise InputError("SWEEP_DIR", str(folder), "a folder written by `rvehom sweep` (manifest.json and cases/)")
    try:
        cases = {c["id"]: c["hash"] for c in json.loads(man.read_text())["cases"]}
    except (ValueError, KeyError, TypeError) as e:
        raise InputError("SWEEP_DIR", str(folder), "a readable manifest.json", f"{type(e).__name__}: {e}") from None
    out, stale, missing = [], [], []
    for p in sorted(d.glob("*.json")):
        if p.stem not in cases:
            stale.append(p.name)
    for cid, h in cases.items():
        p = d / f"{cid}.json"
        try:
            res = json.loads(p.read_text())
        except (OSError, ValueError):
            missing.append(cid)
            continue
        if res.get("case_hash") != h:
            stale.append(p.name)
            continue
        if res.get("status") != "ok":
            continue
        csv = p.with_name(res.get("csv", p.with_suffix(".csv").name))
        if csv.is_file():
            out.append((res, read_curve(csv)))
    if stale:
        print(f"rvehom fit: note: {len(stale)} file(s) in {d} are not cases of the manifest's scene and are "
              f"ignored: {', '.join(stale[:8])}{' ...' if len(stale) > 8 else ''}", file=sys.stderr)
    if missing:
        print(f"rvehom fit: note: {len(missing)} case(s) of the manifest have no result yet: "
              f"{', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}", file=sys.stderr)
    if not out:
        raise InputError("SWEEP_DIR", str(folder), "at least one successful case of its manifest (status ok)")
    return out


def _density(res: dict) -> float | None:
    """Rule-of-mixtures density (exact for the mean), kg/m^3."""
    try:
        m = res["inputs"]["materials"]
        vf = float(res["vf"])
        return vf * m["ceramic"]["rho"] + (1 - vf) * m["polymer"]["rho"]
    except (KeyError, TypeError, ValueError):
        return None


def plot_surface(groups: dict, path, out_of_plane) -> None:
    """Yield-surface points (filled: failed, open: run ended before failure) with the fitted envelopes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import fit
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    k = 0
    for label, g in groups.items():
        for rate_s, entry in g["per_rate"].items():
            col = colors[k % len(colors)]
            k += 1
            P = [p for p in g["points"] if fit.rate_key(p["rate"]) == rate_s]
            x = np.array([p["point"][0] for p in P]) / 1e6
            y = np.array([p["point"][1] for p in P]) / 1e6
            ok = np.array([p["reached"] for p in P], bool)
            ax.plot(x[ok], y[ok], "o", color=col, label=f"{label}, {rate_s} 1/s")
            ax.plot(x[~ok], y[~ok], "o", mfc="none", color=col)
            f = entry.get("fit")
            if f and f.get("c") and f.get("sigma_t"):
                cap = 1.2 * max(np.abs(np.concatenate([x, y]))) * 1e6
                env = fit.envelope_2d(f["c"], f["phi_deg"], f["sigma_t"], out_of_plane, scale_cap=cap)
                ax.plot(env[:, 0] / 1e6, env[:, 1] / 1e6, "-", color=col, lw=1,
                        label=f"MMC c {f['c'] / 1e6:.1f} MPa, phi {f['phi_deg']:.1f}, sigma_t {f['sigma_t'] / 1e6:.0f} MPa")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"$\sigma_1$ (MPa, principal nearer x)")
    ax.set_ylabel(r"$\sigma_2$ (MPa)")
    ax.set_title("effective yield surface (open: run ended before failure)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path)


def plot_curves(cases, points, path) -> None:
    """Stress along the path versus strain along the path, one line per case, strength points marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import fit
    fig, ax = plt.subplots(figsize=(9.5, 5))
    pk = {p["case"]: p for p in points}
    def _order(rc):
        r = rc[0]["rate"]
        return (not fit.is_static(r), 0.0 if fit.is_static(r) else float(r), rc[0]["theta_deg"])

    ordered = sorted(cases, key=_order)
    # one distinct colour per case (the default cycle repeats after 10), a line style per rate
    cmap = plt.get_cmap("tab20" if len(ordered) <= 20 else "turbo")
    rates = sorted({fit.rate_key(res["rate"]) for res, _ in ordered})
    for k, (res, cv) in enumerate(ordered):
        e, s = fit.path_measures(cv, res["direction"])
        col = cmap(k if len(ordered) <= 20 else k / max(1, len(ordered) - 1))
        ls = ("-", "--", ":", "-.")[rates.index(fit.rate_key(res["rate"])) % 4]
        line, = ax.plot(e * 1e3, s / 1e6, lw=1.2, color=col, ls=ls,
                        label=f"{res['theta_deg']:g} deg, " + ("static" if fit.is_static(res["rate"])
                                                                    else f"{fit.rate_key(res['rate'])} 1/s"))
        i = pk[res["case"]]["index"]
        ax.plot(e[i] * 1e3, s[i] / 1e6, "o" if pk[res["case"]]["reached"] else "x", color=line.get_color())
    ax.set_xlabel(r"strain along the path $\bar\varepsilon\cdot d$ (1e-3)")
    ax.set_ylabel(r"stress along the path $\bar\sigma\cdot d$ (MPa)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=1 if len(ordered) <= 16 else 2, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              borderaxespad=0.0, title="theta, rate", title_fontsize=7)
    fig.subplots_adjust(right=0.72 if len(ordered) <= 16 else 0.6)
    ax.set_title("homogenised curves (o strength point, x run ended before failure)")
    _save(fig, path)


def _save(fig, path) -> None:
    """Save a figure atomically."""
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.tight_layout()
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _param_line(e: dict) -> str:
    """c, phi, sigma_t with their 95 % intervals, one line."""
    ps = e.get("parameters")
    if not ps:
        return "no fitted point"
    out = []
    for k, unit, sc in (("c", "MPa", 1e6), ("phi_deg", "deg", 1.0), ("sigma_t", "MPa", 1e6), ("psi_deg", "deg", 1.0)):
        p = ps.get(k)
        if not p or p.get("value") is None:
            if k != "psi_deg":
                out.append(f"{k} n/a")
            continue
        ci = p.get("ci95")
        out.append(f"{k} {p['value'] / sc:.4g} {unit}" + (f" [{ci[0] / sc:.4g}, {ci[1] / sc:.4g}]" if ci else " [no interval]"))
    return ", ".join(out) + f" ({len(e['cases'])} points)"


def run(args) -> int:
    """Fit every mesh label of a sweep; write JSON, PNGs, DIF table and cards."""
    from .. import fit, provenance
    from ..provenance import atomic_write_text
    oop = _out_of_plane(args.out_of_plane)
    cases = load_sweep(args.sweep)
    out = Path(args.out)
    labels = sorted({res["mesh_label"] for res, _ in cases})
    groups, files = {}, []
    for label in labels:
        cs = [(r, c) for r, c in cases if r["mesh_label"] == label]
        g = fit.analyse_cases(cs, out_of_plane=oop, min_drop=args.min_drop, reference_rate=args.reference_rate,
                              reference_strength=args.reference_sigma_t, rate0=args.rate0,
                              dilation_window=args.dilation_window, rho=_density(cs[0][0]),
                              invalid=args.invalid)
        g["inputs_cases"] = {r["case"]: {"case_hash": r["case_hash"], "mesh_sha256": r["inputs"].get("mesh_sha256"),
                                         "csv": r["csv"]} for r, _ in cs}
        groups[label] = g
        name = args.name if len(labels) == 1 else f"{args.name}_{label}"
        suffix = "" if len(labels) == 1 else f"_{label}"
        props = g["properties"]
        if all(props.get(k) is not None for k in ("c", "phi_deg", "sigma_t")):
            files.append(atomic_write_text(out / f"card{suffix}.inp", fit.abaqus_card(name, props, g["dif"])))
        else:
            g.setdefault("notes", []).append("no Abaqus card: c, phi or sigma_t not determinable")
        files.append(provenance.write_json(out / f"card{suffix}.json", fit.json_card(
            name, props, g["dif"], inputs={"sweep": str(args.sweep), "mesh_label": label})))
        if g["dif"]:
            files.append(atomic_write_text(out / f"dif{suffix}.md", fit.dif_markdown(g["dif"])))
            files.append(atomic_write_text(out / f"dif{suffix}.csv", fit.dif_csv(g["dif"])))
        plot_curves(cs, g["points"], out / f"curves{suffix}.png")
        files.append(out / f"curves{suffix}.png")
    convergence = fit.mesh_convergence(groups) if len(groups) >= 2 else {}
    for label, g in groups.items():   # the DIF tables again, now with the mesh-convergence column
        suffix = "" if len(labels) == 1 else f"_{label}"
        if g["dif"] and convergence:
            atomic_write_text(out / f"dif{suffix}.md", fit.dif_markdown(g["dif"]))
            atomic_write_text(out / f"dif{suffix}.csv", fit.dif_csv(g["dif"]))
    plot_surface(groups, out / "yield_surface.png", oop)
    files.append(out / "yield_surface.png")
    inputs = {"sweep": str(args.sweep), "options": {k: v for k, v in vars(args).items() if not k.startswith("_")}}
    try:
        m = json.loads((Path(args.sweep) / "manifest.json").read_text())
        inputs["scene_file"], inputs["scene_sha256"] = m.get("scene_file"), m.get("scene_sha256")
    except (OSError, ValueError):
        pass
    provenance.write_json(out / "fit.json", {"schema": "rvehom fit 2 (docs/fit.md)", "groups": groups,
                                             "mesh_convergence": convergence, "files": [str(f) for f in files],
                                             "inputs": provenance.provenance(inputs)})
    for label, g in groups.items():
        L = g["law"]
        fmt = lambda v, s=1e6, f=".2f": "n/a" if v is None else f"{v / s:{f}}"  # noqa: E731
        print(f"{label}: ref rate {fit.rate_key(g['reference_rate'])}: c {fmt(L.get('c'))} MPa, phi {fmt(L.get('phi_deg'), 1)} deg, "
              f"sigma_t {fmt(L.get('sigma_t'))} MPa, psi {fmt(g['dilation']['psi_deg'], 1)} deg, "
              f"G_f {fmt(g['fracture_energy']['G_f'], 1, '.1f')} N/m (curve area x L: "
              f"{fmt(g['fracture_energy']['G_f_curve'], 1, '.1f')} N/m); "
              f"{sum(p['reached'] for p in g['points'])}/{len(g['points'])} cases reached a failure (a peak)")
        for n in L.get("notes", []):
            print(f"  note: {n}")
        print(f"  reference: {g['reference_note']}")
        for key, e in g["per_rate"].items():
            print(f"  rate {key}: {_param_line(e)}")
            for conv, cf in (e.get("conventions") or {}).items():
                if conv != str(oop):
                    print(f"    sigma_33 convention {conv}: "
                          + (cf["refused"] if cf["refused"] else _param_line({**e, "parameters": cf["parameters"]})))
            if e.get("fit") and e["fit"].get("refused"):
                print(f"    {e['fit']['refused']}: no Mohr-Coulomb line at this rate")
            for w in e.get("warnings", []):
                if "rve_validity" in w:
                    print(f"    warning: {w}")
            if e["excluded"]:
                print(f"    excluded {len(e['excluded'])} point(s): {', '.join(sorted(e['excluded']))}")
        if g["dif"]:
            print(f"  DIF reference: {g['dif']['reference_rate']} ({g['dif']['reference_note']})")
    print(f"-> {out}/fit.json, yield_surface.png, curves*.png, card*.inp/json" + (", dif*.md/csv" if any(g['dif'] for g in groups.values()) else ""))
    return 0
