"""File-level checks of a unit-cell .msh with gmsh + numpy alone (no DOLFINx), SI units.

The tag contract: physical surfaces 1 ``ceramic``, 2 ``polymer``; physical curves 11 left,
12 right, 13 bottom, 14 top; linear triangles; opposite edges periodic (node sets equal
under translation by the cell lengths). Units are metres.

``inspect_msh`` runs every check on one process; ``rvehom.mesh.load`` runs the same checks
on rank 0 before distributing the mesh, and ``rvehom.geometry.build`` checks the file it
wrote with it. This module imports neither of them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import MeshCheckError

CERAMIC, POLYMER = 1, 2
LEFT, RIGHT, BOTTOM, TOP = 11, 12, 13, 14
PHASE_TAGS = {CERAMIC: "ceramic", POLYMER: "polymer"}
SIDE_TAGS = {LEFT: "left", RIGHT: "right", BOTTOM: "bottom", TOP: "top"}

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


def inspect_model(path: Path, periodic_tol_rel: float, min_angle_deg: float,
                   require_phases: bool) -> tuple[dict, list[str]]:
    """Run every file-level check on the current gmsh model: (report, list of problems)."""
    import gmsh
    problems: list[str] = []
    groups = set(gmsh.model.getPhysicalGroups())
    surf = sorted(t for d, t in groups if d == 2)
    curv = sorted(t for d, t in groups if d == 1)
    unknown = [t for t in surf if t not in PHASE_TAGS]
    if unknown:
        problems.append(f"unknown physical surface tag(s) {unknown}: allowed 1 ceramic, 2 polymer")
    need = [CERAMIC, POLYMER] if require_phases else []
    missing = [t for t in need if t not in surf]
    if not any(t in surf for t in PHASE_TAGS):
        missing = [CERAMIC, POLYMER]
    if missing:
        problems.append("missing physical surface tag(s) "
                        + ", ".join(f"{t} ({PHASE_TAGS[t]})" for t in missing))
    missing_c = [t for t in SIDE_TAGS if t not in curv]
    if missing_c:
        problems.append("missing physical curve tag(s) "
                        + ", ".join(f"{t} ({SIDE_TAGS[t]})" for t in missing_c))

    ntags, ncoord, _ = gmsh.model.mesh.getNodes()
    ntags = np.asarray(ntags, dtype=np.int64)
    xyz = np.asarray(ncoord).reshape(-1, 3)
    if len(ntags) == 0:
        raise MeshCheckError(path, "no mesh nodes")
    if not np.array_equal(np.sort(ntags), np.arange(1, len(ntags) + 1)):
        problems.append("node tags are not contiguous 1..N (renumber the mesh, e.g. "
                        "gmsh.model.mesh.renumberNodes())")
    if np.abs(xyz[:, 2]).max() > 0:
        problems.append(f"nodes are not in the plane z = 0 (max |z| = {np.abs(xyz[:, 2]).max():.3g})")
    pos = np.full(int(ntags.max()) + 1, -1, dtype=np.int64)
    pos[ntags] = np.arange(len(ntags))
    xy = xyz[:, :2]

    # cells per phase
    tri_by_tag: dict[int, list[np.ndarray]] = {}
    sign_problem = []
    n_tagged = 0
    for t in surf:
        for ent in gmsh.model.getEntitiesForPhysicalGroup(2, t):
            etypes, _, enodes = gmsh.model.mesh.getElements(2, ent)
            for et, en in zip(etypes, enodes):
                if et != 2:
                    name = gmsh.model.mesh.getElementProperties(et)[0]
                    problems.append(f"surface {ent} (tag {t}) has {name} elements: only "
                                    "linear triangles are allowed")
                    continue
                tri = pos[np.asarray(en, dtype=np.int64).reshape(-1, 3)]
                tri_by_tag.setdefault(t, []).append(tri)
                n_tagged += len(tri)
                s = triangle_geometry(xy, tri)[0]
                if (s > 0).any() and (s < 0).any():
                    sign_problem.append((ent, int(min((s > 0).sum(), (s < 0).sum()))))
    n_all = sum(len(tags) for tags in gmsh.model.mesh.getElements(2)[1])
    if n_all != n_tagged:
        problems.append(f"{n_all - n_tagged} of {n_all} triangles are in no physical surface "
                        "(or in several)")
    if sign_problem:
        problems.append("inverted cells (orientation opposite to the rest of their surface): "
                        + ", ".join(f"surface {e}: {n}" for e, n in sign_problem))
    if not tri_by_tag:
        raise MeshCheckError(path, "; ".join(problems + ["no tagged triangles"]))

    tags_cat = np.concatenate([np.full(sum(len(a) for a in v), t) for t, v in tri_by_tag.items()])
    tri = np.concatenate([np.concatenate(v) for v in tri_by_tag.values()])
    signed, ang, elen = triangle_geometry(xy, tri)
    area = np.abs(signed)
    used = np.unique(tri)
    lo, hi = xy[used].min(axis=0), xy[used].max(axis=0)
    lengths = hi - lo
    L = float(lengths.max())
    total = float(area.sum())
    tiny = area <= 1e-12 * total
    if tiny.any():
        k = int(np.argmax(tiny))
        problems.append(f"{int(tiny.sum())} zero-area cell(s), e.g. at "
                        f"({xy[tri[k]][:, 0].mean():.6g}, {xy[tri[k]][:, 1].mean():.6g}) m")
    box = float(lengths[0] * lengths[1])
    if abs(total - box) > AREA_TOL_REL * box:
        problems.append(f"cells cover {total:.12g} m^2 but the bounding box is {box:.12g} m^2 "
                        "(holes or overlapping cells; the cell must be a full rectangle)")
    min_angle = float(ang.min())
    if min_angle < min_angle_deg:
        problems.append(f"minimum angle {min_angle:.3g} deg < {min_angle_deg} deg")

    # boundary edges and side tags
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    if (count > 2).any():
        problems.append(f"{int((count > 2).sum())} edge(s) shared by more than two cells "
                        "(non-manifold mesh)")
    bnd = uniq[count == 1]
    tol = periodic_tol_rel * L
    side_nodes: dict[int, np.ndarray] = {}
    side_edges = []
    want = {LEFT: (0, lo[0]), RIGHT: (0, hi[0]), BOTTOM: (1, lo[1]), TOP: (1, hi[1])}
    for t in SIDE_TAGS:
        if t not in curv:
            side_nodes[t] = np.zeros(0, dtype=np.int64)
            continue
        segs = []
        for ent in gmsh.model.getEntitiesForPhysicalGroup(1, t):
            etypes, _, enodes = gmsh.model.mesh.getElements(1, ent)
            for et, en in zip(etypes, enodes):
                if et != 1:
                    problems.append(f"curve {ent} (tag {t}) has non-linear line elements")
                    continue
                segs.append(pos[np.asarray(en, dtype=np.int64).reshape(-1, 2)])
        seg = np.concatenate(segs) if segs else np.zeros((0, 2), dtype=np.int64)
        side_edges.append(np.sort(seg, axis=1))
        nodes = np.unique(seg)
        side_nodes[t] = nodes
        ax, val = want[t]
        off = np.abs(xy[nodes, ax] - val) if len(nodes) else np.zeros(0)
        if len(nodes) == 0:
            problems.append(f"physical curve {t} ({SIDE_TAGS[t]}) has no line elements")
        elif off.max() > tol:
            problems.append(f"physical curve {t} ({SIDE_TAGS[t]}) has nodes {off.max():.3g} m "
                            f"off the {SIDE_TAGS[t]} side")
    if side_edges:
        tagged = np.unique(np.concatenate(side_edges), axis=0)
        tagged_set = {tuple(e) for e in tagged}
        untagged = [e for e in map(tuple, bnd) if e not in tagged_set]
        if untagged:
            u = np.array(untagged)
            mid = 0.5 * (xy[u[:, 0]] + xy[u[:, 1]])
            on_box = ((np.abs(mid[:, 0] - lo[0]) < tol) | (np.abs(mid[:, 0] - hi[0]) < tol)
                      | (np.abs(mid[:, 1] - lo[1]) < tol) | (np.abs(mid[:, 1] - hi[1]) < tol))
            if (~on_box).any():
                problems.append(f"{int((~on_box).sum())} boundary edge(s) inside the cell "
                                "(a hole, a crack or a non-conforming interface)")
            if on_box.any():
                problems.append(f"{int(on_box.sum())} edge(s) on the cell boundary are in no "
                                "physical curve 11-14")

    # periodicity of opposite sides
    mism = {}
    for (slave, master, shift) in ((RIGHT, LEFT, np.array([lengths[0], 0.0])),
                                   (TOP, BOTTOM, np.array([0.0, lengths[1]]))):
        ps, pm = xy[side_nodes[slave]], xy[side_nodes[master]]
        if len(ps) == 0 or len(pm) == 0:
            mism[f"{SIDE_TAGS[slave]}-{SIDE_TAGS[master]}"] = None
            continue
        worst, where = periodic_mismatch(ps, pm, shift)
        mism[f"{SIDE_TAGS[slave]}-{SIDE_TAGS[master]}"] = worst
        if len(ps) != len(pm):
            problems.append(f"{SIDE_TAGS[slave]} side has {len(ps)} nodes, "
                            f"{SIDE_TAGS[master]} side {len(pm)}: not periodic")
        if worst > tol:
            problems.append(f"{SIDE_TAGS[slave]}/{SIDE_TAGS[master]} nodes do not match under "
                            f"translation: worst mismatch {worst:.3e} m (tolerance {tol:.1e} m) "
                            f"near ({where[0]:.6g}, {where[1]:.6g}) m")
    vals = [v for v in mism.values() if v is not None]
    worst = max(vals) if vals else None

    area_tag = {int(t): float(area[tags_cat == t].sum()) for t in sorted(tri_by_tag)}
    cells_tag = {int(t): int((tags_cat == t).sum()) for t in sorted(tri_by_tag)}
    report = {
        "nodes": int(len(used)),
        "cells": int(len(tri)),
        "cells_per_tag": cells_tag,
        "area_per_tag": area_tag,
        "area": total,
        "vf": area_tag.get(CERAMIC, 0.0) / total if total > 0 else float("nan"),
        "x0": [float(lo[0]), float(lo[1])],
        "lengths": [float(lengths[0]), float(lengths[1])],
        "periodic_mismatch": worst,
        "periodic_mismatch_rel": (worst / L) if worst is not None else None,
        "periodic_mismatch_sides": mism,
        "side_nodes": {SIDE_TAGS[t]: int(len(v)) for t, v in side_nodes.items()},
        "min_angle_deg": min_angle,
        "max_angle_deg": float(ang.max()),
        "edge_min": float(elen.min()),
        "edge_max": float(elen.max()),
        "edge_max_per_tag": {int(t): float(elen[tags_cat == t].max()) for t in sorted(tri_by_tag)},
        "min_cell_area": float(area.min()),
    }
    return report, problems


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

    Raises MeshCheckError naming the file and every problem found when ``check``.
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
