"""Peer for the 3D benchmark: sfepy's periodic linear homogenisation (HomogenizationApp) of a 3D cell.

    PEER_PYTHON bench/sfepy_periodic3d.py MESH.msh OUT.json --ceramic E,nu --polymer E,nu

Runs under a separate Python that has sfepy (and meshio); rvehom and DOLFINx are not
imported. bench/elastic3d.py --peer-python PY calls it on the same meshes as rvehom. For the
mesh: .msh (volumes 1 ceramic, 2 polymer; tetrahedra) -> medit .mesh with the cell groups;
six periodic corrector problems (P1, x/y/z periodic, corners fixed, `ls.auto_direct` with
presolve as in sfepy's own linear_homogenization example); writes C (6x6, Pa, converted to
Voigt [11, 22, 33, 23, 13, 12]), wall time of the app run, sfepy's reported linear-solver
time and the direct solver it used.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sfepy_periodic import captured_stdout_fd, solve_time  # noqa: E402  (the 2D peer's helpers)

PROBLEM = '''
import sfepy.discrete.fem.periodic as per
from sfepy.mechanics.matcoefs import stiffness_from_youngpoisson
from sfepy.homogenization.utils import define_box_regions
import sfepy.homogenization.coefs_base as cb

filename_mesh = {mesh!r}
dim = 3
regions = {{'Y': 'all', 'Yc': 'cells of group 1', 'Ym': 'cells of group 2'}}
regions.update(define_box_regions(3, {lbn!r}, {rtf!r}, eps={eps!r}))
materials = {{'mat': ({{'D': {{'Yc': stiffness_from_youngpoisson(3, {Ec!r}, {nuc!r}),
                               'Ym': stiffness_from_youngpoisson(3, {Ep!r}, {nup!r})}}}},)}}
fields = {{'corrector': ('real', 3, 'Y', 1)}}
variables = {{'u': ('unknown field', 'corrector', 0), 'v': ('test field', 'corrector', 'u'),
              'Pi': ('parameter field', 'corrector', 'u'),
              'Pi1': ('parameter field', 'corrector', '(set-to-None)'),
              'Pi2': ('parameter field', 'corrector', '(set-to-None)')}}
functions = {{'match_x_plane': (per.match_x_plane,), 'match_y_plane': (per.match_y_plane,),
              'match_z_plane': (per.match_z_plane,)}}
ebcs = {{'fixed_u': ('Corners', {{'u.all': 0.0}})}}
epbcs = {{'periodic_x': (['Left', 'Right'], {{'u.all': 'u.all'}}, 'match_x_plane'),
          'periodic_y': (['Near', 'Far'], {{'u.all': 'u.all'}}, 'match_y_plane'),
          'periodic_z': (['Bottom', 'Top'], {{'u.all': 'u.all'}}, 'match_z_plane')}}
integrals = {{'i': 2}}
options = {{'coefs': 'coefs', 'requirements': 'requirements', 'ls': 'ls',
            'volume': {{'expression': 'ev_volume.i.Y(u)'}}, 'output_dir': {outdir!r},
            'coefs_filename': 'coefs_le'}}
equation_corrs = {{'balance_of_forces': """dw_lin_elastic.i.Y(mat.D, v, u) = - dw_lin_elastic.i.Y(mat.D, v, Pi)"""}}
coefs = {{'D': {{'requires': ['pis', 'corrs_rs'], 'expression': 'dw_lin_elastic.i.Y(mat.D, Pi1, Pi2)',
                'set_variables': [('Pi1', ('pis', 'corrs_rs'), 'u'), ('Pi2', ('pis', 'corrs_rs'), 'u')],
                'class': cb.CoefSymSym}}, 'filenames': {{}}}}
requirements = {{'pis': {{'variables': ['u'], 'class': cb.ShapeDimDim, 'save_name': 'corrs_pis'}},
                 'corrs_rs': {{'requires': ['pis'], 'ebcs': ['fixed_u'],
                              'epbcs': ['periodic_x', 'periodic_y', 'periodic_z'],
                              'equations': equation_corrs, 'set_variables': [('Pi', 'pis', 'u')],
                              'class': cb.CorrDimDim, 'save_name': 'corrs_le', 'is_linear': True}}}}
solvers = {{'ls': ('ls.auto_direct', {{'use_presolve': True}}), 'newton': ('nls.newton', {{'i_max': 1, 'eps_a': 1e-4}})}}
'''

#: sfepy's 3D Voigt order is [11, 22, 33, 12, 13, 23]; ours [11, 22, 33, 23, 13, 12]
TO_OURS = [0, 1, 2, 5, 4, 3]


def to_medit(msh: Path, out: Path) -> tuple[np.ndarray, np.ndarray]:
    """A medit .mesh of the tetrahedra with the physical volume tag as group; (lo, hi) corners (m)."""
    import meshio
    m = meshio.read(msh)
    tet = [i for i, c in enumerate(m.cells) if c.type == "tetra"]
    cells = np.concatenate([m.cells[i].data for i in tet])
    phys = np.concatenate([m.cell_data["gmsh:physical"][i] for i in tet]).astype(int)
    used = np.unique(cells)
    remap = -np.ones(len(m.points), int)
    remap[used] = np.arange(len(used))
    pts = m.points[used]
    meshio.write(out, meshio.Mesh(pts, [("tetra", remap[cells])], cell_data={"medit:ref": [phys]}),
                 file_format="medit")
    return pts.min(axis=0), pts.max(axis=0)


def run(msh: Path, cer, pol, workdir: Path) -> dict:
    """sfepy's C* (ours Voigt order), wall time and its own reported solver times."""
    from sfepy.base.base import Struct
    from sfepy.base.conf import ProblemConf, get_standard_keywords
    from sfepy.homogenization.homogen_app import HomogenizationApp
    stem = msh.stem.replace(".", "_")  # the problem file is imported as a module
    mesh = workdir / (stem + ".mesh")
    lo, hi = to_medit(msh, mesh)
    prob = workdir / (stem + "_sfepy.py")
    prob.write_text(PROBLEM.format(mesh=str(mesh), lbn=tuple(map(float, lo)), rtf=tuple(map(float, hi)),
                                   eps=1e-6, Ec=cer[0], nuc=cer[1], Ep=pol[0], nup=pol[1],
                                   outdir=str(workdir / "out")))
    required, other = get_standard_keywords()
    required.remove("equations")
    t0 = time.perf_counter()
    conf = ProblemConf.from_file(str(prob), required, other)
    opts = Struct(output_filename_trunk=None, save_ebc=False, save_ebc_nodes=False, save_regions=False,
                  save_regions_as_groups=False, solve_not=False)
    log = workdir / "sfepy_stdout.log"
    with captured_stdout_fd(log):
        coefs = HomogenizationApp(conf, opts, "homogen:")()
    wall = time.perf_counter() - t0
    text = log.read_text()
    solve = solve_time(text)
    used = [line.strip() for line in text.splitlines() if "auto_direct" in line or "using" in line.lower()][:5]
    D = np.asarray(coefs.D, float)
    return {"C": D[np.ix_(TO_OURS, TO_OURS)].tolist(), "wall_s": wall, "solve_s": solve,
            "solvers_in_log": used}


def main(argv=None) -> int:
    """Parse, run sfepy on the mesh, write the JSON."""
    import sfepy
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--ceramic", default="304e9,0.21", help="E (Pa), nu")
    p.add_argument("--polymer", default="25e9,0.16", help="E (Pa), nu")
    p.add_argument("--warmup", default=None, help="a small mesh run first (imports, term set-up)")
    a = p.parse_args(argv)
    cer = tuple(map(float, a.ceramic.split(",")))
    pol = tuple(map(float, a.polymer.split(",")))
    with tempfile.TemporaryDirectory() as d:
        if a.warmup:
            run(Path(a.warmup), cer, pol, Path(d))
        out = run(Path(a.mesh), cer, pol, Path(d))
    out.update(sfepy=sfepy.__version__, mesh=a.mesh)
    Path(a.out).write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
