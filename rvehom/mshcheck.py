"""File-level checks of a unit-cell .msh with gmsh + numpy alone (no DOLFINx), SI units.

The tag contract, 2D: physical surfaces 1 ``ceramic``, 2 ``polymer``; physical curves 11
left, 12 right, 13 bottom, 14 top; linear triangles in the plane z = 0. 3D: physical
volumes 1 ceramic, 2 polymer; physical surfaces 11 x-, 12 x+, 13 y-, 14 y+, 15 z-, 16 z+;
linear tetrahedra. Opposite sides periodic (node sets equal under translation by the cell
lengths). Units are metres. The dimension is that of the highest physical group.

``inspect_msh`` runs every check on one process; ``rvehom.mesh.load`` runs the same checks
on rank 0 before distributing the mesh, and ``rvehom.geometry.build`` checks the file it
wrote with it. This module imports neither of them (no import circle).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MeshCheckError

CERAMIC, POLYMER = 1, 2
LEFT, RIGHT, BOTTOM, TOP = 11, 12, 13, 14
PHASE_TAGS = {CERAMIC: "ceramic", POLYMER: "polymer"}
SIDE_TAGS = {LEFT: "left", RIGHT: "right", BOTTOM: "bottom", TOP: "top"}
ZLOW, ZHIGH = 15, 16
SIDE_TAGS_3D = {LEFT: "x-", RIGHT: "x+", BOTTOM: "y-", TOP: "y+", ZLOW: "z-", ZHIGH: "z+"}

#: default load-check thresholds
PERIODIC_TOL_REL = 1e-9      # worst opposite-node mismatch / max cell length
MIN_ANGLE_DEG = 1.0          # smallest accepted triangle angle (degrees)
AREA_TOL_REL = 1e-9          # |sum of cell areas - a*b| / (a*b): holes or overlaps


def triangle_geometry(xy: np.ndarray, tri: np.ndarray):
    """Signed areas (m^2), all three angles (deg) and edge lengths (m) of triangles."""
    p0, p1, p2 = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    e0, e1, e2 = p1 - p0, p2 - p1, p0 - p2
    cross = e0[:, 0] * (-e2[:, 1]) - e0[:, 1] * (-e2[:, 0])
    signed = 0.5 * cross

    def angle(u, v):
        c = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        d = (u * v).sum(axis=1)
        return np.degrees(np.arctan2(np.abs(c), d))

    ang = np.stack([angle(e0, -e2), angle(e1, -e0), angle(e2, -e1)], axis=1)
    lengths = np.stack([np.linalg.norm(e, axis=1) for e in (e0, e1, e2)], axis=1)
    return signed, ang, lengths


def periodic_mismatch(p_slave: np.ndarray, p_master: np.ndarray, shift: np.ndarray):
    """Worst distance (m) between slave nodes shifted back and their nearest masters, both ways."""
    from scipy.spatial import cKDTree
    if len(p_slave) == 0 or len(p_master) == 0:
        return np.inf, None
    moved = p_slave - shift
    d1, i1 = cKDTree(p_master).query(moved)
    d2, _ = cKDTree(moved).query(p_master)
    k = int(np.argmax(d1))
    worst = max(float(d1.max()), float(d2.max()))
    return worst, p_slave[k]


def gmsh_session():
    """Initialise gmsh if needed; return (initialised_here, previous_model_name)."""
    import gmsh
    mine = not gmsh.isInitialized()
    if mine:
        gmsh.initialize(interruptible=False)
    gmsh.option.setNumber("General.Terminal", 0)
    prev = None
    try:
        prev = gmsh.model.getCurrent()
    except Exception:  # noqa: BLE001 - no current model
        prev = None
    return mine, prev


def gmsh_close(mine: bool, prev):
    """Remove the current gmsh model; finalize if we initialised gmsh, else restore prev."""
    import gmsh
    try:
        gmsh.model.remove()
    except Exception:  # noqa: BLE001
        pass
    if mine:
        gmsh.finalize()
    elif prev:
        try:
            gmsh.model.setCurrent(prev)
        except Exception:  # noqa: BLE001
            pass


def open_model(path: Path):
    """Merge a .msh into a fresh gmsh model (gmsh must be initialised)."""
    import gmsh
    if not path.is_file():
        raise MeshCheckError(path, "file not found")
    gmsh.model.add(f"rvehom_check_{os.getpid()}_{abs(hash(str(path))) % 10**8}")
    try:
        gmsh.merge(str(path))
    except Exception as e:  # noqa: BLE001 - gmsh raises plain Exception
        raise MeshCheckError(path, f"gmsh cannot read it: {e}") from None


@dataclass(frozen=True)
class Kind:
    """What cells, facets and sides are in one dimension (words used in the problem lines)."""

    dim: int
    cell_type: int        # gmsh element type of the cells: 2 triangle, 4 tetrahedron
    facet_type: int       # gmsh element type of the side facets: 1 line, 2 triangle
    sides: dict           # side tag -> name
    cells: str            # "triangles" / "tetrahedra"
    phase_entity: str     # "surface" / "volume"
    side_entity: str      # "curve" / "surface"
    facet: str            # "edge" / "face"
    measure: str          # "area" / "volume"
    box: str              # "rectangle" / "box"


KINDS = {2: Kind(2, 2, 1, SIDE_TAGS, "triangles", "surface", "curve", "edge", "area", "rectangle"),
         3: Kind(3, 4, 2, SIDE_TAGS_3D, "tetrahedra", "volume", "surface", "face", "volume", "box")}


def model_dim() -> int:
    """Dimension of the current gmsh model's contract: 3 with physical volumes, else 2."""
    import gmsh
    return 3 if any(d == 3 for d, _ in gmsh.model.getPhysicalGroups()) else 2


def tet_geometry(xyz: np.ndarray, tet: np.ndarray):
    """Signed volumes (m^3), the six dihedral angles (deg) and six edge lengths (m) of tetrahedra."""
    p = [xyz[tet[:, k]] for k in range(4)]
    signed = np.einsum("ij,ij->i", np.cross(p[1] - p[0], p[2] - p[0]), p[3] - p[0]) / 6.0
    pairs = ((0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1))
    ang, lengths = [], []
    for i, j, k, m in pairs:
        e = p[j] - p[i]
        na, nb = np.cross(e, p[k] - p[i]), np.cross(e, p[m] - p[i])
        ang.append(np.degrees(np.arctan2(np.linalg.norm(np.cross(na, nb), axis=1),
                                         np.einsum("ij,ij->i", na, nb))))
        lengths.append(np.linalg.norm(e, axis=1))
    return signed, np.stack(ang, axis=1), np.stack(lengths, axis=1)


def cell_geometry(kind: Kind, x: np.ndarray, cells: np.ndarray):
    """Signed measures, angles (2D corner, 3D dihedral; deg) and edge lengths (m) of the cells."""
    return triangle_geometry(x, cells) if kind.dim == 2 else tet_geometry(x, cells)


def cell_facets(kind: Kind, cells: np.ndarray) -> np.ndarray:
    """Every cell's facets as sorted node rows (edges of triangles, faces of tetrahedra)."""
    n = kind.dim + 1
    local = [[k for k in range(n) if k != skip] for skip in range(n)]
    return np.sort(np.concatenate([cells[:, c] for c in local]), axis=1)


def _row_keys(rows: np.ndarray, n_nodes: int) -> np.ndarray:
    """One int64 key per sorted node row (unique while n_nodes**width < 2**63)."""
    key = np.zeros(len(rows), dtype=np.int64)
    for k in range(rows.shape[1]):
        key = key * n_nodes + rows[:, k]
    return key


def _tagged_cells(kind: Kind, phase: list[int], pos: np.ndarray, x: np.ndarray, problems: list):
    """Cells per phase tag from the model: {tag: [node rows]}, tagged count, inverted entities."""
    import gmsh
    by_tag: dict[int, list[np.ndarray]] = {}
    sign_problem, n_tagged = [], 0
    for t in phase:
        for ent in gmsh.model.getEntitiesForPhysicalGroup(kind.dim, t):
            etypes, _, enodes = gmsh.model.mesh.getElements(kind.dim, ent)
            for et, en in zip(etypes, enodes):
                if et != kind.cell_type:
                    name = gmsh.model.mesh.getElementProperties(et)[0]
                    problems.append(f"{kind.phase_entity} {ent} (tag {t}) has {name} elements: only "
                                    f"linear {kind.cells} are allowed")
                    continue
                cells = pos[np.asarray(en, dtype=np.int64).reshape(-1, kind.dim + 1)]
                by_tag.setdefault(t, []).append(cells)
                n_tagged += len(cells)
                s = cell_geometry(kind, x, cells)[0]
                if (s > 0).any() and (s < 0).any():
                    sign_problem.append((ent, int(min((s > 0).sum(), (s < 0).sum()))))
    return by_tag, n_tagged, sign_problem


def _side_facets(kind: Kind, t: int, pos: np.ndarray, problems: list) -> np.ndarray:
    """Facet node rows of the physical side group t (line or triangle elements)."""
    import gmsh
    segs = []
    for ent in gmsh.model.getEntitiesForPhysicalGroup(kind.dim - 1, t):
        etypes, _, enodes = gmsh.model.mesh.getElements(kind.dim - 1, ent)
        for et, en in zip(etypes, enodes):
            if et != kind.facet_type:
                problems.append(f"{kind.side_entity} {ent} (tag {t}) has non-linear "
                                f"{'line' if kind.dim == 2 else 'triangle'} elements")
                continue
            segs.append(pos[np.asarray(en, dtype=np.int64).reshape(-1, kind.dim)])
    return np.concatenate(segs) if segs else np.zeros((0, kind.dim), dtype=np.int64)


def _where(p) -> str:
    """A point as '(x, y[, z])' with 6 significant digits."""
    return "(" + ", ".join(f"{v:.6g}" for v in p) + ")"


def inspect_model(path: Path, periodic_tol_rel: float, min_angle_deg: float,
                  require_phases: bool) -> tuple[dict, list[str]]:
    """Run every file-level check on the current gmsh model: (report, list of problems).

    2D or 3D by the model's physical groups; report["dim"] says which, report["fatal"]
    whether the problems make the file unreadable for DOLFINx (tags, element types, numbering).
    """
    import gmsh
    kind = KINDS[model_dim()]
    D, sides = kind.dim, kind.sides
    problems: list[str] = []
    groups = set(gmsh.model.getPhysicalGroups())
    phase = sorted(t for d, t in groups if d == D)
    side_groups = sorted(t for d, t in groups if d == D - 1)
    unknown = [t for t in phase if t not in PHASE_TAGS]
    if unknown:
        problems.append(f"unknown physical {kind.phase_entity} tag(s) {unknown}: allowed 1 ceramic, 2 polymer")
    need = [CERAMIC, POLYMER] if require_phases else []
    missing = [t for t in need if t not in phase]
    if not any(t in phase for t in PHASE_TAGS):
        missing = [CERAMIC, POLYMER]
    if missing:
        problems.append(f"missing physical {kind.phase_entity} tag(s) "
                        + ", ".join(f"{t} ({PHASE_TAGS[t]})" for t in missing))
    missing_c = [t for t in sides if t not in side_groups]
    fatal = bool(missing_c)
    if missing_c:
        problems.append(f"missing physical {kind.side_entity} tag(s) "
                        + ", ".join(f"{t} ({sides[t]})" for t in missing_c))

    ntags, ncoord, _ = gmsh.model.mesh.getNodes()
    ntags = np.asarray(ntags, dtype=np.int64)
    xyz = np.asarray(ncoord).reshape(-1, 3)
    if len(ntags) == 0:
        raise MeshCheckError(path, "no mesh nodes")
    if not np.array_equal(np.sort(ntags), np.arange(1, len(ntags) + 1)):
        fatal = True
        problems.append("node tags are not contiguous 1..N (renumber the mesh, e.g. "
                        "gmsh.model.mesh.renumberNodes())")
    if D == 2 and np.abs(xyz[:, 2]).max() > 0:
        problems.append(f"nodes are not in the plane z = 0 (max |z| = {np.abs(xyz[:, 2]).max():.3g})")
    pos = np.full(int(ntags.max()) + 1, -1, dtype=np.int64)
    pos[ntags] = np.arange(len(ntags))
    x = xyz[:, :D]

    # cells per phase
    n_problems = len(problems)
    by_tag, n_tagged, sign_problem = _tagged_cells(kind, phase, pos, x, problems)
    fatal |= len(problems) > n_problems
    wrong_type = [p for p in problems[n_problems:] if "only linear" in p]
    if wrong_type:      # the element type is the problem: the counts below would only confuse
        raise MeshCheckError(path, "; ".join(wrong_type))
    n_all = sum(len(tags) for et, tags in zip(*gmsh.model.mesh.getElements(D)[:2]))
    if n_all != n_tagged:
        fatal = True
        problems.append(f"{n_all - n_tagged} of {n_all} {kind.cells} are in no physical {kind.phase_entity} "
                        "(or in several)")
    if sign_problem:
        problems.append(f"inverted cells (orientation opposite to the rest of their {kind.phase_entity}): "
                        + ", ".join(f"{kind.phase_entity} {e}: {n}" for e, n in sign_problem))
    if not by_tag:
        raise MeshCheckError(path, "; ".join(problems + [f"no tagged {kind.cells}"]))

    tags_cat = np.concatenate([np.full(sum(len(a) for a in v), t) for t, v in by_tag.items()])
    cells = np.concatenate([np.concatenate(v) for v in by_tag.values()])
    signed, ang, elen = cell_geometry(kind, x, cells)
    meas = np.abs(signed)
    used = np.unique(cells)
    lo, hi = x[used].min(axis=0), x[used].max(axis=0)
    lengths = hi - lo
    L = float(lengths.max())
    total = float(meas.sum())
    tiny = meas <= 1e-12 * total
    if tiny.any():
        k = int(np.argmax(tiny))
        problems.append(f"{int(tiny.sum())} zero-{kind.measure} cell(s), e.g. at "
                        f"{_where(x[cells[k]].mean(axis=0))} m")
    box = float(np.prod(lengths))
    if abs(total - box) > AREA_TOL_REL * box:
        problems.append(f"cells cover {total:.12g} m^{D} but the bounding box is {box:.12g} m^{D} "
                        f"(holes or overlapping cells; the cell must be a full {kind.box})")
    min_angle = float(ang.min())
    if min_angle < min_angle_deg:
        problems.append(f"minimum {'dihedral ' if D == 3 else ''}angle {min_angle:.3g} deg < {min_angle_deg} deg")

    # boundary facets and side tags
    n_nodes = len(ntags)
    facets = cell_facets(kind, cells)
    uniq, first, count = np.unique(_row_keys(facets, n_nodes), return_index=True, return_counts=True)
    if (count > 2).any():
        problems.append(f"{int((count > 2).sum())} {kind.facet}(s) shared by more than two cells "
                        "(non-manifold mesh)")
    bnd_rows = facets[first[count == 1]]
    bnd_keys = uniq[count == 1]
    tol = periodic_tol_rel * L
    side_nodes: dict[int, np.ndarray] = {}
    side_keys = []
    want = {t: (k // 2, (lo, hi)[k % 2][k // 2]) for k, t in enumerate(sides)}
    for t in sides:
        if t not in side_groups:
            side_nodes[t] = np.zeros(0, dtype=np.int64)
            continue
        seg = _side_facets(kind, t, pos, problems)
        side_keys.append(_row_keys(np.sort(seg, axis=1), n_nodes))
        nodes = np.unique(seg)
        side_nodes[t] = nodes
        ax, val = want[t]
        off = np.abs(x[nodes, ax] - val) if len(nodes) else np.zeros(0)
        what = "line" if D == 2 else "triangle"
        if len(nodes) == 0:
            problems.append(f"physical {kind.side_entity} {t} ({sides[t]}) has no {what} elements")
        elif off.max() > tol:
            problems.append(f"physical {kind.side_entity} {t} ({sides[t]}) has nodes {off.max():.3g} m "
                            f"off the {sides[t]} side")
    if side_keys:
        untagged = ~np.isin(bnd_keys, np.concatenate(side_keys))
        if untagged.any():
            mid = x[bnd_rows[untagged]].mean(axis=1)
            on_box = (np.abs(mid - lo[None, :]) < tol).any(axis=1) | (np.abs(mid - hi[None, :]) < tol).any(axis=1)
            if (~on_box).any():
                problems.append(f"{int((~on_box).sum())} boundary {kind.facet}(s) inside the cell "
                                "(a hole, a crack or a non-conforming interface)")
            if on_box.any():
                problems.append(f"{int(on_box.sum())} {kind.facet}(s) on the cell boundary are in no "
                                f"physical {kind.side_entity} {min(sides)}-{max(sides)}")

    # periodicity of opposite sides
    mism = {}
    tag_list = list(sides)
    for ax in range(D):
        master, slave = tag_list[2 * ax], tag_list[2 * ax + 1]
        shift = np.zeros(D)
        shift[ax] = lengths[ax]
        name = f"{sides[slave]}-{sides[master]}"
        ps, pm = x[side_nodes[slave]], x[side_nodes[master]]
        if len(ps) == 0 or len(pm) == 0:
            mism[name] = None
            continue
        worst, where = periodic_mismatch(ps, pm, shift)
        mism[name] = worst
        if len(ps) != len(pm):
            problems.append(f"{sides[slave]} side has {len(ps)} nodes, "
                            f"{sides[master]} side {len(pm)}: not periodic")
        if worst > tol:
            problems.append(f"{sides[slave]}/{sides[master]} nodes do not match under "
                            f"translation: worst mismatch {worst:.3e} m (tolerance {tol:.1e} m) "
                            f"near {_where(where)} m")
    vals = [v for v in mism.values() if v is not None]
    worst = max(vals) if vals else None

    meas_tag = {int(t): float(meas[tags_cat == t].sum()) for t in sorted(by_tag)}
    cells_tag = {int(t): int((tags_cat == t).sum()) for t in sorted(by_tag)}
    m = kind.measure
    report = {
        "dim": D,
        "nodes": int(len(used)),
        "cells": int(len(cells)),
        "cells_per_tag": cells_tag,
        f"{m}_per_tag": meas_tag,
        m: total,
        "vf": meas_tag.get(CERAMIC, 0.0) / total if total > 0 else float("nan"),
        "x0": [float(v) for v in lo],
        "lengths": [float(v) for v in lengths],
        "periodic_mismatch": worst,
        "periodic_mismatch_rel": (worst / L) if worst is not None else None,
        "periodic_mismatch_sides": mism,
        "side_nodes": {sides[t]: int(len(v)) for t, v in side_nodes.items()},
        "min_angle_deg": min_angle,
        "max_angle_deg": float(ang.max()),
        "edge_min": float(elen.min()),
        "edge_max": float(elen.max()),
        "edge_max_per_tag": {int(t): float(elen[tags_cat == t].max()) for t in sorted(by_tag)},
        f"min_cell_{m}": float(meas.min()),
        "fatal": fatal,
    }
    if D == 3:
        report["angle"] = "dihedral"
    return report, problems


def measure_per_tag(report: dict) -> dict:
    """Area (2D, m^2) or volume (3D, m^3) per phase tag of an inspect report."""
    return report["volume_per_tag"] if report.get("dim") == 3 else report["area_per_tag"]


def cell_measure(report: dict) -> float:
    """Cell area (2D, m^2) or volume (3D, m^3) of an inspect report."""
    return report["volume"] if report.get("dim") == 3 else report["area"]


def vf_problem(report: dict, expected_vf: float | None, vf_tol_rel: float) -> list[str]:
    """A problem line when the measured VF is off the expected one by more than vf_tol_rel."""
    if expected_vf is None:
        return []
    err = abs(report["vf"] - expected_vf) / expected_vf
    report["vf_expected"], report["vf_rel_error"] = float(expected_vf), err
    if err > vf_tol_rel:
        return [f"measured ceramic volume fraction {report['vf']:.6f} differs from the expected "
                f"{expected_vf} by {100 * err:.3f} % (> {100 * vf_tol_rel:g} %)"]
    return []


def inspect_msh(path, periodic_tol_rel: float = PERIODIC_TOL_REL,
                min_angle_deg: float = MIN_ANGLE_DEG, require_phases: bool = True,
                check: bool = True, expected_vf: float | None = None,
                vf_tol_rel: float = 0.005) -> dict:
    """Check a .msh against the tag contract with gmsh alone; return the report (SI units).

    2D or 3D (see the module docstring). Raises MeshCheckError naming the file and every
    problem found when ``check``.
    """
    path = Path(path)
    mine, prev = gmsh_session()
    try:
        open_model(path)
        report, problems = inspect_model(path, periodic_tol_rel, min_angle_deg, require_phases)
        problems += vf_problem(report, expected_vf, vf_tol_rel)
    finally:
        gmsh_close(mine, prev)
    report["problems"] = problems
    if check and problems:
        raise MeshCheckError(path, "; ".join(problems))
    return report
