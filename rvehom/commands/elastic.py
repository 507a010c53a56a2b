"""`rvehom elastic`: implicit homogenisation of one cell -> C*, E*, nu* beside the bounds.

    rvehom elastic (--mesh FILE.msh | --config rectangular --vf 0.95 [--h H] [--side S])
                   [--bc periodic|simplified|kinematic|traction] [--degree 1|2]
                   [--solver auto|direct|iterative] [--ceramic-E ... | --materials M.toml]
                   [--json out.json] [--card CARD.inp|CARD.json] [--fields DIR]   (also under mpirun -n N)

A 3D mesh (tetrahedra, `rvehom mesh CONFIG --dim 3`) gives the 6x6 C*, the engineering
constants and the symmetry class; --card writes its anisotropic material card.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import check_range
from .options import (add_bc, add_common_outputs, add_fields, add_material_arguments, add_mesh_cache, add_mesh_source,
                      add_plane, check_fields_folder, check_outputs, materials_from_args, mesh_cache_from_args,
                      mesh_source_from_args, number)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `rvehom elastic` (SI units)."""
    from ..anisotropy3d import SYMMETRY_TOL
    from ..elastic import AUTO_DIRECT_MAX_DOFS_3D, DEGREES, SOLVER_CHOICES
    add_mesh_source(p)
    add_mesh_cache(p)
    add_bc(p)
    p.add_argument("--degree", type=int, choices=DEGREES, default=1, help="Lagrange degree (default 1)")
    p.add_argument("--solver", choices=SOLVER_CHOICES, default="auto",
                   help="direct: MUMPS LU; iterative: CG + GAMG with rigid-body near-null space; auto "
                        f"(default): iterative for periodic 3D cells above {AUTO_DIRECT_MAX_DOFS_3D} dofs, direct "
                        "otherwise (a direct 3D solve that would not fit the machine's memory is refused)")
    from ..elastic import DEFAULT_RTOL, ENERGY_TOL_3D, ITERATIVE_RTOL_3D
    p.add_argument("--rtol", type=number, default=None,
                   help=f"iterative: CG relative residual tolerance (default {DEFAULT_RTOL:g}; 3D cells "
                        f"{ITERATIVE_RTOL_3D:g}, but a 3D periodic solve stops on the energy error unless --rtol "
                        "is given: --rtol 1e-12 for a tight solve)")
    p.add_argument("--energy-tol", type=number, default=None,
                   help=f"iterative, periodic: stop CG when the estimated relative error of each case's energy "
                        f"(C*_jj) is below this; C* from the energy form, algebraic error ~ this (3D default "
                        f"{ENERGY_TOL_3D:g})")
    add_common_outputs(p, "write the result with its inputs as JSON")
    p.add_argument("--card", metavar="FILE", default=None,
                   help="3D: write the anisotropic elastic material card (.inp Abaqus or .json)")
    p.add_argument("--symmetry-tol", type=number, default=SYMMETRY_TOL,
                   help=f"3D: relative distance within which C* gets a symmetry class (default {SYMMETRY_TOL:g})")
    add_plane(p)
    add_fields(p, "of every load case")
    add_material_arguments(p)


def _head(r, order: str, U: str, G: float) -> list[str]:
    """Run line and the C* table (in the unit U = G Pa, n/a where not given)."""
    import numpy as np
    plane = "plane stress, " if getattr(r, "plane", "strain") == "stress" else ""   # plane strain: as before
    auto = " (auto)" if str(r.checks.get("solver_choice", "")).startswith("auto") else ""
    lines = [f"{plane}bc {r.bc}, P{r.degree}, {r.solver}{auto}, {r.ndofs} dofs ({r.ndofs_solved} solved), "
             f"{r.ranks} rank(s), measured vf {r.vf:.6f}",
             f"C* ({U}, Voigt {order}, engineering shear):"]
    for row in np.asarray(r.C):
        lines.append("  " + "  ".join("      n/a" if not np.isfinite(v) else f"{v / G:9.3f}" for v in row))
    return lines


def _tail(r, title: str, U: str, G: float) -> list[str]:
    """Reference values (E in U, nu) and timings."""
    lines = [f"{title:<21}E ({U}){' ' * max(1, 7 - len(U))}nu"]
    for k, v in r.bounds.items():
        lines.append(f"  {k:<18} {v['E'] / G:8.3f}   {v['nu']:.4f}")
    t = r.timings
    lines.append(f"time: assemble {t['assemble_s']:.3f} s, solve {t['solve_s']:.3f} s, "
                 f"total {t['total_s']:.3f} s")
    return lines


def _middle_3d(r, U: str, G: float) -> list[str]:
    """Engineering constants and the symmetry class with its tolerance and distances."""
    e = r.engineering
    fmt = {k: ("n/a" if e[k] is None else (f"{e[k] / G:.3f}" if k[0] in "EG" else f"{e[k]:.4f}")) for k in e}
    lines = [f"engineering constants: E1 {fmt['E1']}, E2 {fmt['E2']}, E3 {fmt['E3']} {U}; "
             f"nu12 {fmt['nu12']}, nu13 {fmt['nu13']}, nu23 {fmt['nu23']}; "
             f"G23 {fmt['G23']}, G13 {fmt['G13']}, G12 {fmt['G12']} {U}"]
    sym = r.symmetry
    if sym["class"] is None:
        return lines + [f"symmetry class: not determined ({sym.get('note', 'C incomplete')})"]
    axis = f" about {sym['axis']}" if sym["axis"] else ""
    d = sym["distances"]
    ti = min(v for k, v in d.items() if k.startswith("trans"))
    return lines + [f"symmetry class: {sym['class']}{axis} (tolerance {sym['tolerance']:g}; distance to "
                    f"isotropic {d['isotropic']:.2e}, cubic {d['cubic']:.2e}, transversely isotropic "
                    f"{ti:.2e}, orthotropic {d['orthotropic']:.2e})"]


def _middle_2d(r, U: str, G: float) -> list[str]:
    """E*, nu* (eqs 14-15) and the 2D anisotropy measures."""
    import numpy as np
    a = r.anisotropy
    how = "eqs 14-15" if getattr(r, "plane", "strain") == "strain" else "plane stress: nu = C12/C11, E = C11 (1 - nu^2)"
    return [f"E* = {r.E_star / G:.3f} {U}, nu* = {r.nu_star:.4f}   ({how} from C11, C12)",
            f"from C22: E* = {a['E_star_22'] / G:.3f} {U}, nu* = {a['nu_star_22']:.4f}; "
            f"C22/C11 = {a['C22_over_C11']:.4f}, C66/((C11-C12)/2) = "
            + ("n/a" if not np.isfinite(a["shear_ratio"]) else f"{a['shear_ratio']:.4f}")]


def format_result(r) -> str:
    """Short text table: C*, (2D) E*, nu*, anisotropy or (3D) engineering constants and
    symmetry class, bounds, timings (moduli in the unit that fits the largest C* entry: GPa for
    ceramic cells, MPa for soft ones)."""
    from ..averaging import pressure_unit
    U, G = pressure_unit(r.C)
    if getattr(r, "dim", 2) == 3:
        lines = _head(r, "[11, 22, 33, 23, 13, 12]", U, G) + _middle_3d(r, U, G) + _tail(r, "reference (3D)", U, G)
    else:
        lines = _head(r, "[11, 22, 12]", U, G) + _middle_2d(r, U, G) + _tail(r, "reference", U, G)
    return "\n".join(lines)


def execute(source, mats, bc: str = "periodic", degree: int = 1, solver: str = "auto", rtol: float | None = None,
            json_path=None, quiet: bool = False, card_path=None, symmetry_tol: float | None = None,
            fields_dir=None, plane: str = "strain", energy_tol: float | None = None, mesh_cache: bool | None = None):
    """Homogenise the cell of a MeshSource, print the table on rank 0, write the JSON (and, for a
    3D cell, the anisotropic card; the field files of every load case into fields_dir) if asked;
    returns the ElasticResult."""
    from mpi4py import MPI

    from ..elastic import homogenise
    from ..provenance import provenance, write_json
    from ..anisotropy3d import SYMMETRY_TOL
    from ..errors import InputError
    if card_path is not None and not str(card_path).endswith((".inp", ".json")):
        raise InputError("--card", card_path, "a file name ending in .inp (Abaqus) or .json")
    if card_path is not None and bc == "simplified":
        raise InputError("--card", card_path, "a bc kind with shear cases (periodic, kinematic, traction)")
    rve = source.load(cache=mesh_cache)
    if card_path is not None and rve.mesh.geometry.dim != 3:
        raise InputError("--card", card_path, "a 3D cell (the anisotropic card needs the 6x6 C*)")
    notes = source.check_phases(rve, mats, warn=False)
    r = homogenise(rve, mats, bc=bc, degree=degree, solver=solver, rtol=rtol,
                   symmetry_tol=SYMMETRY_TOL if symmetry_tol is None else symmetry_tol,
                   keep_fields=fields_dir is not None, plane=plane, energy_tol=energy_tol)
    fields = None
    if fields_dir is not None:
        from ..fields import write_elastic_fields
        fields = {**write_elastic_fields(rve, mats, r, fields_dir), "folder": str(fields_dir)}
    if MPI.COMM_WORLD.rank == 0:
        for n in notes + r.checks.get("notes", []):
            print(f"rvehom elastic: warning: {n}", file=sys.stderr)
        if not quiet:
            print(format_result(r))
        inputs = provenance({**r.to_dict()["inputs"], "mesh_source": source.to_dict()}, ranks=r.ranks)
        if fields is not None:
            from pathlib import Path
            write_json(Path(fields_dir) / "fields.json", {**fields, "inputs": inputs})
            print(f"wrote {len(fields['files'])} field files to {fields_dir}")
        if json_path:
            d = r.to_dict()
            if fields is not None:
                d["fields"] = fields
            d["inputs"] = inputs
            write_json(json_path, d)
            print(f"wrote {json_path}")
        if card_path:
            write_card(str(card_path), r, inputs)
            print(f"wrote {card_path}")
    return r


def run(args) -> int:
    """Homogenise, print the table on rank 0, write JSON if asked."""
    if args.rtol is not None:
        check_range("--rtol", args.rtol, 0.0, 1.0, lo_open=True, hi_open=True)
    if args.energy_tol is not None:
        check_range("--energy-tol", args.energy_tol, 0.0, 1.0, lo_open=True, hi_open=True)
    check_outputs({"--json": args.json, "--card": args.card}, {"--mesh": args.mesh, "--materials": args.materials})
    check_fields_folder(args.fields)
    execute(mesh_source_from_args(args), materials_from_args(args), bc=args.bc, degree=args.degree,
            solver=args.solver, rtol=args.rtol, json_path=args.json, quiet=args.quiet,
            card_path=args.card, symmetry_tol=args.symmetry_tol, fields_dir=args.fields, plane=args.plane,
            energy_tol=args.energy_tol, mesh_cache=mesh_cache_from_args(args))
    return 0


def write_card(path: str, r, inputs: dict) -> None:
    """The anisotropic elastic card of a 3D result: Abaqus (.inp) or JSON, atomically."""
    from ..cards import abaqus_elastic_card, json_elastic_card
    from ..provenance import atomic_write_text, write_json
    tol = r.symmetry["tolerance"]
    if path.endswith(".inp"):
        keep = ("mesh", "options", "mesh_source", "rvehom_version", "ranks", "command", "created_utc")
        atomic_write_text(path, abaqus_elastic_card("rvehom_cell", r.C, tol=tol)
                          + "".join(f"** {k}: {inputs[k]}\n" for k in keep if inputs.get(k) is not None))
    else:
        write_json(path, json_elastic_card("rvehom_cell", r.C, inputs=inputs, tol=tol))
