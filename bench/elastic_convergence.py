"""Speed against error of the periodic elastic homogenisation (rvehom.elastic).

    python bench/elastic_convergence.py [--levels 4] [--configs rectangular hexagonal]
                                        [--out bench/out/elastic] [--no-mpi] [--quick]

For rectangular 0.95 and hexagonal 0.95: a mesh sequence with the polymer element size
h = strip/2 * 2^-k (and the ceramic size scaled alike, grading 1.0), k = 0..levels, x {P1, P2}
x {direct MUMPS, iterative CG+GAMG} x ranks {1, 2}. Every case runs in its own process
(`mpirun -n R python bench/elastic_convergence.py --worker ...`), timings from
rvehom.elastic's assemble_s / solve_s / total_s. Error of E*, nu* against the Richardson
extrapolation of the three finest P2 meshes (refinement ratio 2 in h). Writes
bench/elastic_convergence.json, bench/elastic_error_vs_time.png (--artifacts) and the "## Elastic"
section of bench/RESULTS.md (machine info from provenance.machine_info()).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

VF = 0.95
RTOL = 1e-10                        # CG relative tolerance of the iterative cases


def mesh_path(config: str, k: int, folder: Path) -> Path:
    """Build (once) the level-k mesh of a configuration at VF; returns its path."""
    from rvehom import geometry as g
    p = folder / f"{config}_{round(100 * VF)}_k{k}.msh"
    if not p.exists():
        strip = g.strip_width(config, VF)
        f = 2.0 ** -k
        g.build(config, VF, p, h=f * strip / 2, h_ceramic=f * g.SIDE / 10, grading=1.0)
    return p


def worker(a) -> int:
    """One homogenisation in this (MPI) process; prints a JSON line on rank 0."""
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from rvehom import mesh as rmesh
    from rvehom.elastic import homogenise
    t0 = time.perf_counter()
    rve = rmesh.load(a.worker)
    t_load = time.perf_counter() - t0
    r = homogenise(rve, degree=a.degree, solver=a.solver, rtol=a.rtol)
    if MPI.COMM_WORLD.rank == 0:
        print("RESULT " + json.dumps({"E": r.E_star, "nu": r.nu_star, "C": r.C.tolist(), "ndofs": r.ndofs,
                                      "ndofs_solved": r.ndofs_solved, "timings": r.timings, "load_s": t_load,
                                      "iterations": r.checks.get("iterations"), "ranks": r.ranks}))
    return 0


def run_case(path: Path, degree: int, solver: str, ranks: int) -> dict:
    """Launch a worker and parse its result."""
    py = sys.executable
    cmd = [py, __file__, "--worker", str(path), "--degree", str(degree), "--solver", solver,
           "--rtol", str(RTOL)]
    if ranks > 1:
        cmd = [str(Path(py).parent / "mpirun"), "-n", str(ranks)] + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=1800)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")


def richardson(values: list[float], ratio: float = 2.0) -> tuple[float, float]:
    """Extrapolated value and observed order from the last three values of a sequence."""
    if len(values) < 3:
        return (values[-1] if values else float("nan")), float("nan")
    e0, e1, e2 = values[-3:]
    d1, d2 = e1 - e0, e2 - e1
    if d1 == 0 or d2 == 0 or d1 / d2 <= 0:
        return e2, float("nan")
    p = math.log(d1 / d2) / math.log(ratio)
    return e2 + d2 / (ratio ** p - 1), p


def plot(rows: list[dict], path: Path) -> None:
    """Log-log error of E* against solve time, one line per (config, degree, solver, ranks)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    keys = sorted({(r["config"], r["degree"], r["solver"], r["ranks"]) for r in rows})
    for key in keys:
        rr = sorted((r for r in rows if (r["config"], r["degree"], r["solver"], r["ranks"]) == key),
                    key=lambda r: r["k"])
        ax = axes[0 if key[0] == "rectangular" else 1]
        t = [r["timings"]["solve_s"] for r in rr]
        e = [max(r["err_E"], 1e-12) for r in rr]
        ax.loglog(t, e, "o-" if key[2] == "direct" else "s--",
                  label=f"P{key[1]} {key[2]} {key[3]} rank{'s' if key[3] > 1 else ''}")
    for ax, c in zip(axes, ("rectangular 0.95", "hexagonal 0.95")):
        ax.set_xlabel("solve time (s)")
        ax.set_ylabel("relative error of E* vs Richardson")
        ax.set_title(c)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def results_section(rows, refs, machine, cmd, sfepy_note, load="?") -> str:
    """The '## Elastic' section of bench/RESULTS.md (Markdown)."""
    lines = ["## Elastic", "",
             f"Command: `{cmd}`. Machine: {machine.get('cpu', '?')}, {machine.get('cpus')} cores, "
             f"dolfinx {machine.get('dolfinx', '?')}, Python {machine.get('python')} "
             f"(shared by several engineers at the time, 1-min load average {load} on 2 cores: timings are "
             "indicative, and a second rank mostly shares a busy core).", "",
             "Periodic BC, 3 load cases (full C*), one factorisation / preconditioner for all three. "
             "Error: relative to the Richardson extrapolation of the three finest P2 meshes "
             "(h = strip/2 * 2^-k). Times in seconds (assemble = K, P, P^T K P, right-hand sides; "
             "solve = factorisation/setup + 3 solves). Iterative: CG (unpreconditioned residual, rtol "
             f"{RTOL:g}) + GAMG with translations and rotation as near-null space. The reference is itself "
             "P2-based, so the finest P2 errors are optimistic. Plot: `bench/elastic_error_vs_time.png`; "
             "data: `bench/elastic_convergence.json`.", ""]
    for c, ref in refs.items():
        lines.append(f"- {c} 0.95: E* extrapolated {ref['E'] / 1e9:.4f} GPa (observed order {ref['p_E']:.2f}; "
                     f"P1 sequence extrapolates to {ref['E_P1'] / 1e9:.4f} GPa), nu* {ref['nu']:.5f}")
    lines += ["", "| config | k | P | solver | ranks | dofs | E* (GPa) | err E* | err nu* | assemble s | solve s | "
              "total s | its |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["config"], r["degree"], r["solver"], r["ranks"], r["k"])):
        t = r["timings"]
        its = r.get("iterations") or []
        lines.append(f"| {r['config']} | {r['k']} | {r['degree']} | {r['solver']} | {r['ranks']} | {r['ndofs']} | "
                     f"{r['E'] / 1e9:.4f} | {r['err_E']:.1e} | {r['err_nu']:.1e} | {t['assemble_s']:.3f} | "
                     f"{t['solve_s']:.3f} | {t['total_s']:.3f} | {max(its) if its else '-'} |")
    lines += ["", "Goals (issue 3), as measured here:", ""]
    lines += goals(rows)
    lines += ["", "### Peer comparison (sfepy)", "", sfepy_note, ""]
    return "\n".join(lines) + "\n"


def goals(rows) -> list[str]:
    """Check the issue's speed goals against the measured rows (text lines)."""
    out = []
    rect = [r for r in rows if r["config"] == "rectangular" and r["ranks"] == 1]
    ok = [r for r in rect if r["err_E"] < 1e-3]
    if ok:
        best = min(ok, key=lambda r: r["timings"]["solve_s"])
        out.append(f"- E* within 0.1 % on one core, rectangular 0.95: fastest P{best['degree']} {best['solver']} "
                   f"k={best['k']} ({best['ndofs']} dofs), solve {best['timings']['solve_s']:.3f} s "
                   f"(goal < 2 s): {'met' if best['timings']['solve_s'] < 2 else 'not met'}")
    it = sorted((r for r in rows if r["solver"] == "iterative" and r["ranks"] == 1 and r["degree"] == 1
                 and r["config"] == "rectangular"), key=lambda r: r["ndofs"])
    if len(it) >= 3:
        a, b = it[-3], it[-1]
        s = math.log(b["timings"]["solve_s"] / a["timings"]["solve_s"]) / math.log(b["ndofs"] / a["ndofs"])
        out.append(f"- iterative (P1) solve time grows as N^{s:.2f} from {a['ndofs']} to {b['ndofs']} dofs "
                   f"(goal <= N^1.2, up to 2 M dofs: only measured up to {b['ndofs']}): "
                   f"{'met' if s <= 1.2 else 'not met'} on this range")
    for solver in ("direct", "iterative"):
        big = [r for r in rows if r["solver"] == solver and r["config"] == "rectangular" and r["degree"] == 1]
        if big:
            kmax = max(r["k"] for r in big)
            one = [r for r in big if r["k"] == kmax and r["ranks"] == 1]
            two = [r for r in big if r["k"] == kmax and r["ranks"] == 2]
            if one and two:
                sp = one[0]["timings"]["solve_s"] / two[0]["timings"]["solve_s"]
                out.append(f"- 2 ranks vs 1, {solver} P1 largest rectangular ({one[0]['ndofs']} dofs): solve "
                           f"speed-up {sp:.2f} (goal >= 1.6): {'met' if sp >= 1.6 else 'not met'}")
    return out


def write_results_md(section: str, path: Path) -> None:
    """Replace (or add) the '## Elastic' section of RESULTS.md, keeping the other sections."""
    from rvehom.provenance import atomic_write_text
    if path.exists():
        text = path.read_text()
    else:
        text = "# Benchmark results\n\nEach engineer's section is produced by the benchmark it names.\n\n"
    start = text.find("## Elastic")
    if start < 0:
        text = text.rstrip("\n") + "\n\n" + section
    else:
        nxt = text.find("\n## ", start + 5)
        text = text[:start] + section + ("" if nxt < 0 else text[nxt + 1:])
    atomic_write_text(path, text)


def main(argv=None) -> int:
    """Drive all cases, extrapolate, write JSON, PNG and RESULTS.md."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--degree", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--solver", default="direct", help=argparse.SUPPRESS)
    p.add_argument("--rtol", type=float, default=1e-10, help="CG relative tolerance (unpreconditioned residual)")
    p.add_argument("--levels", type=int, default=4, help="finest P1 level k (P2 goes to levels-1)")
    p.add_argument("--configs", nargs="+", default=["rectangular", "hexagonal"])
    p.add_argument("--out", default=str(ROOT / "bench" / "out" / "elastic"), help="work folder (meshes)")
    p.add_argument("--artifacts", default=str(ROOT / "bench"),
                   help="where elastic_convergence.json and elastic_error_vs_time.png go")
    p.add_argument("--no-mpi", action="store_true", help="skip the 2-rank runs")
    p.add_argument("--p1-extra-level", action="store_true",
                   help="also run level levels+1 with P1 (direct, iterative; 1, 2 ranks) for the first config")
    p.add_argument("--min-k-mpi", type=int, default=2, help="2-rank runs only from this level")
    p.add_argument("--results-md", default=str(ROOT / "bench" / "RESULTS.md"))
    p.add_argument("--sfepy-note", default=None,
                   help="Markdown written by bench/sfepy_periodic.py for the peer-comparison subsection")
    p.add_argument("--from-json", default=None,
                   help="only rebuild the PNG and RESULTS.md section from a previous elastic_convergence.json")
    a = p.parse_args(argv)
    if a.worker:
        return worker(a)
    global RTOL
    RTOL = a.rtol
    import dolfinx_solver  # noqa: F401  (so that machine_info can import dolfinx)
    from rvehom.provenance import machine_info, provenance, write_json
    out = Path(a.out)
    mdir = out / "meshes"
    mdir.mkdir(parents=True, exist_ok=True)
    rows = []
    load_before = os.getloadavg()[0]
    if a.from_json:
        prev = json.loads(Path(a.from_json).read_text())
        if prev["machine"].get("dolfinx") is None:  # recorded before the import-order fix; same venv
            prev["machine"]["dolfinx"] = machine_info().get("dolfinx")
        return report(prev["rows"], prev["reference"], prev["machine"], prev["command"], a, out,
                      prev.get("load_average", "?"))
    for c in a.configs:
        for k in range(a.levels + 1):
            path = mesh_path(c, k, mdir)
            for degree in (1, 2):
                if degree == 2 and k > a.levels - 1:
                    continue
                for solver in ("direct", "iterative"):
                    for ranks in (1, 2):
                        if ranks == 2 and (a.no_mpi or k < a.min_k_mpi):
                            continue
                        r = run_case(path, degree, solver, ranks)
                        r.update(config=c, k=k, degree=degree, solver=solver, mesh=str(path))
                        rows.append(r)
                        print(f"{c} k={k} P{degree} {solver} n={ranks}: {r['ndofs']} dofs E*={r['E'] / 1e9:.5f} "
                              f"solve {r['timings']['solve_s']:.3f} s", flush=True)
    if a.p1_extra_level:
        c, k = a.configs[0], a.levels + 1
        path = mesh_path(c, k, mdir)
        for solver in ("direct", "iterative"):
            for ranks in ((1,) if a.no_mpi else (1, 2)):
                r = run_case(path, 1, solver, ranks)
                r.update(config=c, k=k, degree=1, solver=solver, mesh=str(path))
                rows.append(r)
                print(f"{c} k={k} P1 {solver} n={ranks}: {r['ndofs']} dofs solve {r['timings']['solve_s']:.3f} s",
                      flush=True)
    refs = {}
    for c in a.configs:
        seq = lambda deg, key: [r[key] for r in sorted((r for r in rows if r["config"] == c and r["degree"] == deg
                                                         and r["solver"] == "direct" and r["ranks"] == 1),
                                                        key=lambda r: r["k"])]
        E2, p2 = richardson(seq(2, "E"))
        nu2, _ = richardson(seq(2, "nu"))
        E1, p1 = richardson(seq(1, "E")[: a.levels + 1])
        refs[c] = {"E": E2, "p_E": p2, "nu": nu2, "E_P1": E1, "p_E_P1": p1}
    for r in rows:
        ref = refs[r["config"]]
        r["err_E"] = abs(r["E"] - ref["E"]) / ref["E"]
        r["err_nu"] = abs(r["nu"] - ref["nu"]) / ref["nu"]
    machine = machine_info()
    cmd = ("python bench/elastic_convergence.py " + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    load = f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after"
    write_json(Path(a.artifacts) / "elastic_convergence.json",
               {"rows": rows, "reference": refs, "machine": machine, "command": cmd, "load_average": load,
                "inputs": provenance({"vf": VF, "rtol": RTOL}, 1)})
    return report(rows, refs, machine, cmd, a, out, load)


def report(rows, refs, machine, cmd, a, out: Path, load="?") -> int:
    """PNG and the RESULTS.md section from measured rows."""
    sfepy_note = ("sfepy was not compared in this run (pass --sfepy-note with the output of "
                  "bench/sfepy_periodic.py).")
    if a.sfepy_note and Path(a.sfepy_note).exists():
        sfepy_note = Path(a.sfepy_note).read_text().strip()
    png = Path(a.artifacts) / "elastic_error_vs_time.png"
    plot(rows, png)
    write_results_md(results_section(rows, refs, machine, cmd, sfepy_note, load), Path(a.results_md))
    print(f"wrote {png}, {a.results_md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
