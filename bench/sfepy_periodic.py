"""Peer comparison: sfepy's periodic linear homogenisation (HomogenizationApp) on our meshes.

    python bench/sfepy_periodic.py MESH.msh [MESH2.msh ...] [--note out.md] [--json out.json]

sfepy is an optional benchmark-only extra (`pip install sfepy`, pyproject extra `bench`).
For each mesh: convert the .msh (tags 1 ceramic, 2 polymer) to a medit .mesh with the
cell groups, solve the three periodic corrector problems in sfepy (P1, direct solver,
corners fixed, Left/Right and Bottom/Top periodic), time it, and run rvehom.elastic on
the same mesh (P1 direct, one process each). Reports C* of both, their largest relative
difference and the ratio of solve times. Prints/writes a Markdown note for RESULTS.md.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PROBLEM = '''
import sfepy.discrete.fem.periodic as per
from sfepy.mechanics.matcoefs import stiffness_from_youngpoisson
from sfepy.homogenization.utils import define_box_regions
import sfepy.homogenization.coefs_base as cb

filename_mesh = {mesh!r}
dim = 2
regions = {{'Y': 'all', 'Yc': 'cells of group 1', 'Ym': 'cells of group 2'}}
regions.update(define_box_regions(2, {lbn!r}, {rtf!r}, eps={eps!r}))
materials = {{'mat': ({{'D': {{'Yc': stiffness_from_youngpoisson(2, {Ec!r}, {nuc!r}, plane='strain'),
                               'Ym': stiffness_from_youngpoisson(2, {Ep!r}, {nup!r}, plane='strain')}}}},)}}
fields = {{'corrector': ('real', 2, 'Y', 1)}}
variables = {{'u': ('unknown field', 'corrector', 0), 'v': ('test field', 'corrector', 'u'),
              'Pi': ('parameter field', 'corrector', 'u'),
              'Pi1': ('parameter field', 'corrector', '(set-to-None)'),
              'Pi2': ('parameter field', 'corrector', '(set-to-None)')}}
functions = {{'match_x_line': (per.match_x_line,), 'match_y_line': (per.match_y_line,)}}
ebcs = {{'fixed_u': ('Corners', {{'u.all': 0.0}})}}
epbcs = {{'periodic_x': (['Left', 'Right'], {{'u.all': 'u.all'}}, 'match_y_line'),
          'periodic_y': (['Bottom', 'Top'], {{'u.all': 'u.all'}}, 'match_x_line')}}
integrals = {{'i': 2}}
options = {{'coefs': 'coefs', 'requirements': 'requirements', 'ls': 'ls',
            'volume': {{'expression': 'ev_volume.i.Y(u)'}}, 'output_dir': {outdir!r},
            'coefs_filename': 'coefs_le'}}
equation_corrs = {{'balance_of_forces': """dw_lin_elastic.i.Y(mat.D, v, u) = - dw_lin_elastic.i.Y(mat.D, v, Pi)"""}}
coefs = {{'D': {{'requires': ['pis', 'corrs_rs'], 'expression': 'dw_lin_elastic.i.Y(mat.D, Pi1, Pi2)',
                'set_variables': [('Pi1', ('pis', 'corrs_rs'), 'u'), ('Pi2', ('pis', 'corrs_rs'), 'u')],
                'class': cb.CoefSymSym}}, 'filenames': {{}}}}
requirements = {{'pis': {{'variables': ['u'], 'class': cb.ShapeDimDim, 'save_name': 'corrs_pis'}},
                 'corrs_rs': {{'requires': ['pis'], 'ebcs': ['fixed_u'], 'epbcs': ['periodic_x', 'periodic_y'],
                              'equations': equation_corrs, 'set_variables': [('Pi', 'pis', 'u')],
                              'class': cb.CorrDimDim, 'save_name': 'corrs_le', 'is_linear': True}}}}
solvers = {{'ls': ('ls.auto_direct', {{'use_presolve': True}}), 'newton': ('nls.newton', {{'i_max': 1, 'eps_a': 1e-4}})}}
'''


def to_medit(msh: Path, out: Path) -> tuple[np.ndarray, np.ndarray]:
    """Write a medit .mesh with the physical surface tag as cell group; returns (lo, hi) corners (m)."""
    import meshio
    m = meshio.read(msh)
    tri = [i for i, c in enumerate(m.cells) if c.type == "triangle"]
    cells = np.concatenate([m.cells[i].data for i in tri])
    phys = np.concatenate([m.cell_data["gmsh:physical"][i] for i in tri]).astype(int)
    used = np.unique(cells)
    remap = -np.ones(len(m.points), int)
    remap[used] = np.arange(len(used))
    pts = m.points[used, :2]
    meshio.write(out, meshio.Mesh(pts, [("triangle", remap[cells])], cell_data={"medit:ref": [phys]}),
                 file_format="medit")
    return pts.min(axis=0), pts.max(axis=0)


def sfepy_C(msh: Path, materials, workdir: Path) -> tuple[np.ndarray, float]:
    """sfepy's periodic C* (3x3 Voigt [11,22,12], Pa) and its wall time (s, conf to coefficients)."""
    from sfepy.base.base import Struct
    from sfepy.base.conf import ProblemConf, get_standard_keywords
    from sfepy.homogenization.homogen_app import HomogenizationApp
    mesh = workdir / (msh.stem + ".mesh")
    lo, hi = to_medit(msh, mesh)
    hmin = 1e-6 * float((hi - lo).max())
    prob = workdir / (msh.stem + "_sfepy.py")
    c, p = materials.ceramic, materials.polymer
    prob.write_text(PROBLEM.format(mesh=str(mesh), lbn=tuple(map(float, lo)), rtf=tuple(map(float, hi)),
                                   eps=hmin, Ec=c.E, nuc=c.nu, Ep=p.E, nup=p.nu, outdir=str(workdir / "out")))
    required, other = get_standard_keywords()
    required.remove("equations")
    t0 = time.perf_counter()
    conf = ProblemConf.from_file(str(prob), required, other)
    opts = Struct(output_filename_trunk=None, save_ebc=False, save_ebc_nodes=False, save_regions=False,
                  save_regions_as_groups=False, solve_not=False)
    log = workdir / "sfepy_stdout.log"
    with captured_stdout_fd(log):
        coefs = HomogenizationApp(conf, opts, "homogen:")()
    t = time.perf_counter() - t0
    sfepy_C.last_solve_s = solve_time(log.read_text())
    return np.asarray(coefs.D, float), t


@contextlib.contextmanager
def captured_stdout_fd(path: Path):
    """Send file descriptor 1 (sfepy's log printing holds the original stream) to a file."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(path, "w") as f:
        os.dup2(f.fileno(), 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def solve_time(log: str) -> float:
    """Sum of sfepy's reported linear-solver times ('presolve:' factorisations and 'solve:'), s."""
    total = 0.0
    for m in re.finditer(r"\b(?:presolve|solve):\s+([0-9.eE+-]+) \[s\]", log):
        total += float(m.group(1))
    return total


def sfepy_direct_solver() -> str:
    """Which solver sfepy's ls.auto_direct ends up with here (it tries MUMPS, UMFPACK, SuperLU)."""
    import importlib.util
    for mod, name in (("mumpspy", "ls.mumps"), ("mumps", "ls.mumps"), ("scikits.umfpack", "ls.scipy_umfpack")):
        try:
            if importlib.util.find_spec(mod) is not None:
                return name + " (binding found; check the sfepy log)"
        except ModuleNotFoundError:
            pass
    return "ls.scipy_superlu (no MUMPS or UMFPACK binding in the venv)"


def compare(paths, note: Path | None, js: Path | None) -> str:
    """Run both codes on each mesh; Markdown note."""
    import dolfinx_solver  # noqa: F401
    import sfepy
    from rvehom import mesh as rmesh
    from rvehom.elastic import homogenise
    from rvehom.materials import MaterialSet
    mats = MaterialSet()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        sfepy_C(Path(paths[0]), mats, Path(d))      # warm-up: imports and term set-up out of the timing
        homogenise(rmesh.load(paths[0]), mats)
        for p in map(Path, paths):
            Cs, ts = sfepy_C(p, mats, Path(d))
            rve = rmesh.load(p)
            t0 = time.perf_counter()
            r = homogenise(rve, mats)
            t_ours = time.perf_counter() - t0
            diff = float(np.abs(r.C - Cs).max() / np.abs(Cs).max())
            rows.append({"mesh": str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p), "ndofs": r.ndofs,
                         "C_sfepy": Cs.tolist(), "C_rvehom": r.C.tolist(), "max_rel_diff": diff,
                         "sfepy_s": ts, "sfepy_solve_s": sfepy_C.last_solve_s, "rvehom_total_s": r.timings["total_s"], "rvehom_solve_s": r.timings["solve_s"],
                         "rvehom_wall_s": t_ours})
            print(f"{p.name}: {r.ndofs} dofs, max rel diff {diff:.2e}, sfepy {ts:.2f} s, rvehom total "
                  f"{r.timings['total_s']:.2f} s", flush=True)
    lines = [f"sfepy {sfepy.__version__} installed from PyPI into the venv (sdist, compiled here), its "
             "`HomogenizationApp` with the three periodic corrector problems (P1, `ls.auto_direct` with presolve "
             f"as in sfepy's own example, which chose {sfepy_direct_solver()}; corners fixed), on the very same meshes (converted .msh -> medit .mesh with the phase tags). "
             "rvehom: P1, periodic, MUMPS. Both single process. sfepy time = problem set-up + 3 correctors + "
             "coefficients (its whole app run, after a warm-up run); rvehom total = forms, assembly, P, P^T K P, factorisation, "
             "3 solves, averages (JIT forms cached). Solve times: sfepy's own reported presolve (factorisation) + "
             "solve times summed over its corrector problems; ours: factorisation + 3 solves.", "",
             "| mesh | dofs | max rel. diff of C* | sfepy total s | rvehom total s | speed-up (total) | "
             "sfepy solve s | rvehom solve s | solve-time ratio |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['ndofs']} | {r['max_rel_diff']:.1e} | {r['sfepy_s']:.2f} | "
                     f"{r['rvehom_total_s']:.2f} | {r['sfepy_s'] / r['rvehom_total_s']:.1f} | "
                     f"{r['sfepy_solve_s']:.2f} | {r['rvehom_solve_s']:.2f} | "
                     f"{r['sfepy_solve_s'] / max(r['rvehom_solve_s'], 1e-9):.1f} |")
    band = [r for r in rows if 40_000 <= r["ndofs"] <= 300_000]
    if band:
        worst = min(r["sfepy_s"] / r["rvehom_total_s"] for r in band)
        lines += ["", f"Goal (issue 3) >= 3x faster than sfepy from 40k to 300k dofs, one core each: smallest "
                  f"speed-up in that range {worst:.1f}x -> {'met' if worst >= 3 else 'not met'}. "
                  "Goal C* equal to 1e-8 relative: largest difference "
                  f"{max(r['max_rel_diff'] for r in rows):.1e} -> "
                  f"{'met' if max(r['max_rel_diff'] for r in rows) < 1e-8 else 'not met'}."]
    text = "\n".join(lines) + "\n"
    if note:
        from rvehom.provenance import atomic_write_text
        atomic_write_text(note, text)
    if js:
        from rvehom.provenance import machine_info, provenance, write_json
        write_json(js, {"rows": rows, "machine": machine_info(), "inputs": provenance({"materials": mats.to_dict()})})
    return text


def main(argv=None) -> int:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("meshes", nargs="+")
    p.add_argument("--note", default=None)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    try:
        import sfepy  # noqa: F401
    except ImportError:
        msg = "sfepy is not installed (pip install sfepy): no peer comparison.\n"
        print(msg)
        if a.note:
            Path(a.note).write_text(msg)
        return 1
    print(compare(a.meshes, Path(a.note) if a.note else None, Path(a.json) if a.json else None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
