"""3D periodic unit cells of ceramic tiles in a polymer network, meshed with gmsh (SI units).

Configurations, all with a pattern pitch ``side`` in x and y (default 0.0204 m) and a
pitch ``height`` in z (default = side), repeated ``tiles`` times per direction:

- ``laminate``: ceramic plates normal to z (a stack through the thickness), one polymer
  layer of thickness (1 - vf) height per pitch; the plates cross the x and y faces;
- ``rectangular``: brick tiles centred in each side x side x height pitch, polymer joints
  of one width t in x, y and z: (side - t)^2 (height - t) = vf side^2 height;
- ``hexagonal``: hexagonal prisms (the 2D honeycomb, cell side x side sqrt 3, joint width
  t) with a polymer layer of the same thickness t through the thickness:
  ((side - t)/side)^2 (height - t)/height = vf;
- ``pellets``: seeded random spheres of three diameters (random sequential addition,
  largest first), wrapped across the faces, edges and corners.

Meshing follows the 2D cells: the solids and their periodic images are fragmented with the
box (OpenCASCADE) and what lies outside is removed; the faces on each side are found by
their centre of mass and flat bounding box (gmsh pads boxes by ~1e-7 model units, so no
bounding-box search), each face on x+, y+, z+ is paired with the face on x-, y-, z- at the
translated centre of mass with the same area and made periodic with ``setPeriodic`` (gmsh
then matches the bounding edges and corners); after meshing nodes within 1e-13 L of a side
are snapped onto it and the written file is re-read and checked (rvehom.mshcheck): worst
opposite-node mismatch < 1e-12 L, measured VF within the tolerance of the request.

Spheres keep a clearance from every face plane, cell edge line and cell corner: with c the
centre's offset from the nearest lattice point, for every set S of axes (faces: one axis,
edges: two, corners: three) | |c_S| - r | >= max(gap/2, 0.12 r), so no sphere is nearly
tangent to a face, an edge or a corner (no slivers); pellets keep gap >= ``gap`` between
each other (nearest periodic images).

``extruded``: a 2D cell (rvehom.geometry) extruded in z over ``layers`` element layers and
periodic in z, each prism split into three tetrahedra in an order that is the same on
opposite faces (the 2D plane-strain comparison of docs/3d.md).
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import geometry
from .errors import InputError, MeshCheckError, check_range
from .geometry import (PELLET_MIX, PELLET_SIZES, PERIODIC_TOL_REL, SIDE, check_pellet_options,
                       check_positive, check_sizes, check_tiles,
                       fragment_phases, gmsh_model, mesh_arrays, pellet_clearance, size_field,
                       snap_boundary_nodes, write_msh)
from .mshcheck import KINDS, PHASE_TAGS, ZHIGH, ZLOW, cell_facets, inspect_msh
from .provenance import file_sha256

CONFIGS_3D = ("laminate", "rectangular", "hexagonal", "pellets")
GEOMETRY3D_VERSION = 1              # bump when generated 3D meshes change (cache key)
VF_RANGE_3D = {                     # buildable ceramic volume fractions (closed interval)
    "laminate": (0.30, 0.995),
    "rectangular": (0.30, 0.995),
    "hexagonal": (0.30, 0.995),
    "pellets": (0.05, 0.35),
}
#: measured vs requested VF (relative): exact solids; spheres lose the facet volume
VF_TOL_REL_3D = {"laminate": 0.005, "rectangular": 0.005, "hexagonal": 0.005, "pellets": 0.02}
SIDES_3D = {"x-": 11, "x+": 12, "y-": 13, "y+": 14, "z-": ZLOW, "z+": ZHIGH}


@dataclass
class Layout3D:
    """Analytic geometry of a 3D cell: ceramic solids before the cut, exact VF, joint width (m)."""

    config: str
    vf: float                                   # exact ceramic volume fraction of the geometry
    lengths: tuple[float, float, float]         # cell (a, b, c), m
    joint: float                                # narrowest polymer width (pellets: the gap), m
    boxes: list[tuple] = field(default_factory=list)      # (x0, y0, z0, dx, dy, dz), m
    prisms: list[tuple] = field(default_factory=list)     # ((n, 2) outline, z0, z1), m
    spheres: list[tuple] = field(default_factory=list)    # (cx, cy, cz, r) with images, m
    pellets: list[tuple] = field(default_factory=list)    # (cx, cy, cz, r) unwrapped, m


# ----------------------------------------------------------------------------------------
# input checks and analytic layouts

def check_config_3d(config: str) -> str:
    """Return config if it has a 3D cell, else InputError listing them."""
    if config not in CONFIGS_3D:
        raise InputError("config", config, "one of " + ", ".join(CONFIGS_3D) + " (3D cells)")
    return config


def check_vf_3d(config: str, vf) -> float:
    """Ceramic volume fraction within the 3D configuration's buildable range."""
    lo, hi = VF_RANGE_3D[check_config_3d(config)]
    v = check_range("vf", vf, lo, hi)
    return v


def _joint_for_vf(vf: float, fraction, pitch: float) -> float:
    """Joint width t (m) in (0, pitch) with fraction(t) = vf (fraction decreases with t)."""
    from scipy.optimize import brentq
    return float(brentq(lambda t: fraction(t) - vf, 0.0, pitch, xtol=1e-15 * pitch, rtol=1e-15))


def _layout_laminate(vf, p, c, n):
    """Ceramic plates of thickness vf*c normal to z, crossing the x and y faces."""
    A, B, C = n * p, n * p, n * c
    t = (1 - vf) * c
    boxes = [(-0.1 * A, -0.1 * B, k * c + t / 2, 1.2 * A, 1.2 * B, c - t) for k in range(n)]
    return Layout3D("laminate", (c - t) / c, (A, B, C), t, boxes=boxes)


def _layout_rectangular(vf, p, c, n):
    """Bricks (p - t) x (p - t) x (c - t) centred in each pitch, one joint width t."""
    t = _joint_for_vf(vf, lambda t: (p - t) ** 2 * (c - t) / (p * p * c), min(p, c))
    boxes = [(i * p + t / 2, j * p + t / 2, k * c + t / 2, p - t, p - t, c - t)
             for i in range(n) for j in range(n) for k in range(n)]
    return Layout3D("rectangular", (p - t) ** 2 * (c - t) / (p * p * c), (n * p, n * p, n * c), t,
                    boxes=boxes)


def _layout_hexagonal(vf, p, c, n):
    """The 2D honeycomb (joint t) as prisms between polymer layers of thickness t in z."""
    t = _joint_for_vf(vf, lambda t: ((p - t) / p) ** 2 * (c - t) / c, min(p, c))
    lay2 = geometry.layout("hexagonal", ((p - t) / p) ** 2, p, n)
    prisms = [(poly, k * c + t / 2, (k + 1) * c - t / 2) for poly in lay2.polygons for k in range(n)]
    A, B = lay2.lengths
    return Layout3D("hexagonal", lay2.vf * (c - t) / c, (A, B, n * c), t, prisms=prisms)


def sphere_radii(vf: float, volume: float, n: int) -> np.ndarray:
    """Radii (m) of n spheres of the mixed diameters whose total volume is vf * volume exactly."""
    counts = np.floor(np.array(PELLET_MIX) * n).astype(int)
    counts[np.argsort(-(np.array(PELLET_MIX) * n - counts))[: n - counts.sum()]] += 1
    rel = np.repeat(PELLET_SIZES, counts)
    return rel * (vf * volume / (4 / 3 * math.pi * float((rel ** 3).sum()))) ** (1 / 3)


#: every non-empty set of axes: faces (1 axis), edges (2), corners (3)
AXIS_SETS = [list(s) for k in (1, 2, 3) for s in itertools.combinations(range(3), k)]


def boundary_clear(c: np.ndarray, r: float, clear: float, L: np.ndarray) -> np.ndarray:
    """Whether each centre c (n, 3) keeps | |c_S| - r | >= clear from every face plane, edge
    line and corner (c_S: offset from the nearest lattice point in the axes S), m."""
    d = c - L * np.round(c / L)
    ok = np.ones(len(c), dtype=bool)
    for S in AXIS_SETS:
        ok &= np.abs(np.linalg.norm(d[:, S], axis=1) - r) >= clear
    return ok


def gap_clear(c: np.ndarray, r: float, placed: np.ndarray, radii: np.ndarray, gap: float,
              L: np.ndarray) -> np.ndarray:
    """Whether each centre c (n, 3) keeps gap (m) from every placed sphere (nearest images)."""
    if len(placed) == 0:
        return np.ones(len(c), dtype=bool)
    d = c[:, None, :] - placed[None, :, :]
    d -= L * np.round(d / L)
    return (np.linalg.norm(d, axis=2) >= radii[None, :] + r + gap).all(axis=1)


def _rsa_once(r: np.ndarray, L: np.ndarray, gap: float, clear: np.ndarray, rng, batches: int,
              batch: int) -> tuple[np.ndarray, int]:
    """One random sequential addition, largest first: (centres (m), number placed)."""
    centres = np.zeros((len(r), 3))
    done: list[int] = []
    for i in np.argsort(-r, kind="stable"):
        for _ in range(batches):
            cand = rng.random((batch, 3)) * L
            ok = boundary_clear(cand, r[i], clear[i], L)
            ok[ok] = gap_clear(cand[ok], r[i], centres[done], r[done], gap, L)
            if ok.any():
                centres[i] = cand[np.argmax(ok)]
                done.append(int(i))
                break
        else:
            return centres, len(done)
    return centres, len(done)


def place_spheres(r: np.ndarray, L: np.ndarray, gap: float, seed: int, max_tries: int = 8,
                  batches: int = 100, batch: int = 512) -> np.ndarray:
    """Seeded random sequential addition, largest first, restarted up to max_tries times:
    centres (m) in [0, L) obeying the gap and clearance rules, else InputError."""
    rng = np.random.default_rng(seed)
    clear = pellet_clearance(r, gap)
    best = 0
    for _ in range(max_tries):
        centres, placed = _rsa_once(r, L, gap, clear, rng, batches, batch)
        if placed == len(r):
            return centres
        best = max(best, placed)
    raise InputError("vf", None, "a lower pellet volume fraction (or other n_pellets/gap)",
                     f"random sequential addition placed at most {best} of {len(r)} spheres "
                     f"(gap {gap:.3g} m) in {max_tries} seeded tries")


def _layout_pellets(vf, p, c, n, seed, n_pellets, gap):
    """Spheres of three diameters, seeded, with their images across faces, edges, corners."""
    L = np.array([n * p, n * p, n * c])
    npel = int(n_pellets if n_pellets is not None else 16 * n ** 3)
    r = sphere_radii(vf, float(np.prod(L)), npel)
    if 2 * r.max() + gap >= L.min():
        raise InputError("n_pellets", npel, "more pellets: the largest sphere must fit in the cell")
    cen = place_spheres(r, L, gap, seed)
    spheres = []
    for (x, y, z), ri in zip(cen, r):
        for off in itertools.product((-1, 0, 1), repeat=3):
            q = np.array([x, y, z]) + np.array(off) * L
            if np.all(q - ri < L) and np.all(q + ri > 0):
                spheres.append((*map(float, q), float(ri)))
    vf_exact = float(4 / 3 * math.pi * (r ** 3).sum() / np.prod(L))
    return Layout3D("pellets", vf_exact, tuple(map(float, L)), gap, spheres=spheres,
                    pellets=[(*map(float, q), float(ri)) for q, ri in zip(cen, r)])


def default_gap_3d(side: float = SIDE) -> float:
    """Default smallest polymer gap between spheres (m): side/25 (coarser than 2D's side/100,
    so that a 3D mesh resolving it stays small)."""
    return side / 25


def layout3d(config: str, vf: float, side: float = SIDE, height: float | None = None, tiles: int = 1,
             seed: int = 0, n_pellets: int | None = None, gap: float | None = None) -> Layout3D:
    """The analytic 3D geometry of a configuration at ceramic volume fraction vf (SI units)."""
    vf = check_vf_3d(config, vf)
    side = check_positive("side", side, 10.0)
    c = side if height is None else check_positive("height", height, 10.0)
    n = check_tiles(tiles)
    if config == "pellets":
        g = check_pellet_options(seed, n_pellets, gap, side, default_gap_3d(side))
        return _layout_pellets(vf, side, c, n, int(seed), n_pellets, g)
    return {"laminate": _layout_laminate, "rectangular": _layout_rectangular,
            "hexagonal": _layout_hexagonal}[config](vf, side, c, n)


#: default elements per sphere circumference (pellets' h = min(gap/2, 2 pi r_min / this))
SPHERE_ELEMENTS = 32


def default_sizes_3d(lay: Layout3D, side: float = SIDE) -> tuple[float, float]:
    """Default (h, h_ceramic) in m: h = joint/2 (two elements across; pellets also at most
    2 pi r_min / SPHERE_ELEMENTS), ceramic up to side/8."""
    h = min(lay.joint / 2, side / 12)
    if lay.pellets:
        h = min(h, 2 * math.pi * min(p[3] for p in lay.pellets) / SPHERE_ELEMENTS)
    return h, max(side / 8, h)


# ----------------------------------------------------------------------------------------
# gmsh (OpenCASCADE)

def _add_solids(lay: Layout3D) -> list[int]:
    """Add the layout's ceramic solids to the OCC model; their volume tags."""
    import gmsh
    occ = gmsh.model.occ
    tags = [occ.addBox(*b) for b in lay.boxes]
    for poly, z0, z1 in lay.prisms:
        pts = [occ.addPoint(x, y, z0) for x, y in poly]
        lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        face = occ.addPlaneSurface([occ.addCurveLoop(lines)])
        tags += [t for d, t in occ.extrude([(2, face)], 0, 0, z1 - z0) if d == 3]
    tags += [occ.addSphere(*s) for s in lay.spheres]
    return tags


def side_faces(L, tol: float) -> dict[str, list[int]]:
    """Surfaces on each cell side ("x-" ... "z+"): flat along the axis, centre of mass on it."""
    import gmsh
    out = {k: [] for k in SIDES_3D}
    for _, s in gmsh.model.getEntities(2):
        com = np.array(gmsh.model.occ.getCenterOfMass(2, s))
        bb = np.array(gmsh.model.getBoundingBox(2, s))
        ext = bb[3:] - bb[:3]
        for ax, name in enumerate("xyz"):
            if ext[ax] > 1e-3 * max(L):
                continue
            for high, val in ((0, 0.0), (1, L[ax])):
                if abs(com[ax] - val) < tol:
                    out[f"{name}{'+' if high else '-'}"].append(s)
    return out


def pair_faces_periodic(sides: dict, L, tol: float) -> int:
    """setPeriodic x+ <- x-, y+ <- y-, z+ <- z- for faces paired by translated centre of mass
    and equal area; MeshCheckError when a side is not covered or a face has no partner."""
    import gmsh
    occ = gmsh.model.occ
    n = 0
    for ax, name in enumerate("xyz"):
        lo, hi = sides[f"{name}-"], sides[f"{name}+"]
        face_area = float(np.prod(np.delete(np.asarray(L, float), ax)))
        for nm, faces in ((f"{name}-", lo), (f"{name}+", hi)):
            cover = sum(occ.getMass(2, s) for s in faces)
            if abs(cover - face_area) > 1e-9 * face_area:
                raise MeshCheckError("<gmsh model>", f"faces on side {nm} cover {cover:.9g} of "
                                     f"{face_area:.9g} m^2: geometry not a full box")
        if len(lo) != len(hi):
            raise MeshCheckError("<gmsh model>", f"side {name}+ has {len(hi)} faces, {name}- "
                                 f"{len(lo)}: geometry not periodic")
        shift = np.zeros(3)
        shift[ax] = L[ax]
        masters = {m: (np.array(occ.getCenterOfMass(2, m)), occ.getMass(2, m)) for m in lo}
        used = set()
        for s in hi:
            com, area = np.array(occ.getCenterOfMass(2, s)) - shift, occ.getMass(2, s)
            match = [m for m, (c, a) in masters.items()
                     if np.abs(c - com).max() < tol and abs(a - area) < 1e-6 * face_area]
            if len(match) != 1 or match[0] in used:
                raise MeshCheckError("<gmsh model>", f"face {s} on side {name}+ has {len(match)} "
                                     f"partner(s) on side {name}-")
            used.add(match[0])
            T = [1, 0, 0, shift[0], 0, 1, 0, shift[1], 0, 0, 1, shift[2], 0, 0, 0, 1]
            gmsh.model.mesh.setPeriodic(2, [s], [match[0]], T)
            n += 1
    return n


def _interface_faces(ceramic: list[int], on_side: set) -> list[int]:
    """Surfaces between the ceramic volumes and the polymer (boundary of the ceramic off the sides)."""
    import gmsh
    bnd = gmsh.model.getBoundary([(3, v) for v in ceramic], combined=False, oriented=False)
    return sorted({s for _, s in bnd} - on_side)


def _sphere_size_field(lay: Layout3D, interfaces: list[int], h: float, hc: float, grading: float) -> None:
    """Background size: h on and near the sphere surfaces, growing by `grading` up to hc."""
    longest = max(2 * math.pi * s[3] for s in lay.spheres)
    size_field(interfaces, None, h, hc, grading, 0.0, longest, dim=3)


def _mesh_layout3d(lay: Layout3D, path: Path, h: float, hc: float, grading: float,
                   algorithm: int, optimize_netgen: bool) -> dict:
    """Mesh a 3D layout with gmsh (OCC, m) and write a periodic .msh 4.1 of tetrahedra."""
    import gmsh
    L = lay.lengths
    with gmsh_model(f"rvehom3d_{lay.config}"):
        box = gmsh.model.occ.addBox(0, 0, 0, *L)
        ceramic, polymer = fragment_phases(3, box, _add_solids(lay), path)
        tol = 1e-6 * max(L)
        sides = side_faces(L, tol)
        n_pairs = pair_faces_periodic(sides, L, tol)
        on_side = {s for v in sides.values() for s in v}
        interfaces = _interface_faces(ceramic, on_side)
        gmsh.model.addPhysicalGroup(3, ceramic, 1, "ceramic")
        gmsh.model.addPhysicalGroup(3, polymer, 2, "polymer")
        for name, tag in SIDES_3D.items():
            gmsh.model.addPhysicalGroup(2, sides[name], tag, name)
        if lay.spheres:
            _sphere_size_field(lay, interfaces, h, hc, grading)
        else:
            longest = max(L)
            size_field(interfaces, polymer, h, hc, grading, 0.0, longest, dim=3)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", hc)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.Algorithm3D", algorithm)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", int(optimize_netgen))
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.renumberNodes()
        gmsh.model.mesh.renumberElements()
        snap_boundary_nodes(L, 1e-13 * max(L))
        write_msh(path)
        return {"periodic_face_pairs": n_pairs, "interface_faces": len(interfaces),
                "volumes": {"ceramic": len(ceramic), "polymer": len(polymer)}}


def _checked_summary(tmp: Path, path: Path, vf: float, vf_tol: float, base: dict) -> dict:
    """Check a freshly written 3D .msh (VF within relative vf_tol, periodicity) and only then
    move it from tmp to path (a rejected file is deleted); the summary dict."""
    try:
        rep = inspect_msh(tmp, periodic_tol_rel=PERIODIC_TOL_REL)
        if rep.get("dim") != 3:
            raise MeshCheckError(path, "the written file is not a 3D cell")
        err = abs(rep["vf"] - float(vf)) / float(vf)
        if err > vf_tol:
            raise MeshCheckError(path, f"measured vf {rep['vf']:.6f} differs from requested {vf} by "
                                 f"{100 * err:.3f} % (> {100 * vf_tol:g} %); refine h")
    except MeshCheckError:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return {**base, "dim": 3, "vf_requested": float(vf), "vf": rep["vf"], "vf_rel_error": err,
            "lengths": rep["lengths"], "x0": rep["x0"],
            "nodes": rep["nodes"], "cells": rep["cells"], "cells_per_tag": rep["cells_per_tag"],
            "periodic_mismatch": rep["periodic_mismatch"],
            "periodic_mismatch_rel": rep["periodic_mismatch_rel"],
            "min_angle_deg": rep["min_angle_deg"], "angle": "dihedral",
            "edge_min": rep["edge_min"], "edge_max": rep["edge_max"],
            "path": str(path), "sha256": file_sha256(path), "bytes": path.stat().st_size}


def _unchecked(path: Path) -> Path:
    """Temporary name beside path for a mesh that is not checked yet."""
    return path.with_name(f".{path.stem}.unchecked{os.getpid()}.msh")


def build3d(config: str, vf: float, path, side: float = SIDE, height: float | None = None,
            h: float | None = None, h_ceramic: float | None = None, grading: float = 0.6,
            tiles: int = 1, seed: int = 0, n_pellets: int | None = None, gap: float | None = None,
            algorithm: int = 10, optimize_netgen: bool = False) -> dict:
    """Mesh a 3D configuration at ceramic volume fraction vf into a .msh of tetrahedra (m).

    h: element size in the polymer joints and on sphere surfaces (m; default joint/2),
    h_ceramic: largest size (m; default side/8), grading: size growth per unit distance from
    the interfaces, algorithm: gmsh 3D algorithm (10 HXT, default: the fastest and, on the
    hexagonal cells, free of the < 1 deg slivers Delaunay (1) left; 4 Frontal, 7 MMG3D).
    The written file is re-read and checked (VF, periodic mismatch < 1e-12 L); the summary
    dict holds requested/geometric/measured VF, sizes, counts, mismatch, min dihedral angle.
    """
    lay = layout3d(config, vf, side, height, tiles, seed, n_pellets, gap)
    base = {"config": config, "side": side, "height": lay.lengths[2] / check_tiles(tiles),
            "tiles": int(tiles), "seed": int(seed) if config == "pellets" else None,
            "n_pellets": len(lay.pellets) if config == "pellets" else None}
    return build_layout3d(lay, vf, path, side, h, h_ceramic, grading, algorithm, optimize_netgen,
                          VF_TOL_REL_3D[config], base)


def build_layout3d(lay: Layout3D, vf: float, path, side: float, h, h_ceramic, grading: float,
                   algorithm: int, optimize_netgen: bool, vf_tol: float, base: dict) -> dict:
    """Mesh any Layout3D (sizes as in build3d, m), check the file against vf (relative vf_tol)."""
    path = Path(path)
    h, hc, grading = check_sizes(h, h_ceramic, grading, default_sizes_3d(lay, side), side)
    if algorithm not in (1, 4, 7, 10):
        raise InputError("algorithm", algorithm, "a gmsh 3D algorithm number (1, 4, 7, 10)")
    tmp = _unchecked(path)
    info = _mesh_layout3d(lay, tmp, h, hc, grading, int(algorithm), bool(optimize_netgen))
    base = {**base, "vf_geometry": lay.vf, "joint": lay.joint, "h": h, "h_ceramic": hc,
            "grading": grading, **info}
    return _checked_summary(tmp, path, vf, vf_tol, base)


def columns_layout(config: str, vf: float, side: float = SIDE, height: float | None = None,
                   tiles: int = 1) -> Layout3D:
    """A 2D cell (rvehom.geometry: laminate, rectangular, diamond, hexagonal) as prisms through
    the whole height (z-invariant, periodic in z), for the comparison with plane strain."""
    if config == "pellets" or config not in geometry.CONFIGS:
        raise InputError("config", config, "a 2D tiled configuration (laminate, rectangular, diamond, hexagonal)")
    lay2 = geometry.layout(config, vf, side, tiles)
    c = side if height is None else check_positive("height", height, 10.0)
    prisms = [(poly, -0.1 * c, 1.1 * c) for poly in lay2.polygons]
    return Layout3D(f"columns_{config}", lay2.vf, (*lay2.lengths, c), lay2.strip, prisms=prisms)


def build_columns(config: str, vf: float, path, side: float = SIDE, height: float | None = None,
                  h: float | None = None, h_ceramic: float | None = None, grading: float = 0.6,
                  tiles: int = 1, algorithm: int = 10) -> dict:
    """Mesh columns_layout unstructured (tetrahedra, periodic in x, y and z) into a .msh (m)."""
    lay = columns_layout(config, vf, side, height, tiles)
    base = {"config": lay.config, "side": side, "height": lay.lengths[2], "tiles": int(tiles)}
    return build_layout3d(lay, vf, path, side, h, h_ceramic, grading, algorithm, False, 0.005, base)


# ----------------------------------------------------------------------------------------
# a 2D cell extruded in z (periodic in z), written as a contract-following 3D .msh

def _read_2d(src: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes (m), triangles and phase tags of a contract-following 2D .msh (checked first)."""
    import gmsh
    rep = inspect_msh(src)
    if rep.get("dim") != 2:
        raise InputError("extrude source", str(src), "a 2D cell .msh")
    with gmsh_model("rvehom_extrude_src"):
        gmsh.merge(str(src))
        xy, tri, phase = mesh_arrays()
        return xy.copy(), tri, phase


def periodic_keys(x: np.ndarray, x0: np.ndarray, L: np.ndarray) -> np.ndarray:
    """An integer per node, equal for periodic images and ordered the same way on every copy
    (rank of the wrapped, rounded coordinates), so that split orders agree across faces."""
    w = np.mod(x - x0, L)
    w[np.abs(w - L) < 1e-9 * L.max()] = 0.0
    q = np.round(w / (1e-9 * L.max())).astype(np.int64)
    _, inv = np.unique(q, axis=0, return_inverse=True)
    return inv.ravel()


def extrude_cells(xy: np.ndarray, tri: np.ndarray, phase: np.ndarray, height: float, layers: int):
    """Tetrahedra of a triangle mesh extruded over `layers` equal layers of total `height` (m).

    Each prism (a, b, c) -> (a, b, c, c'), (a, b, b', c'), (a, a', b', c') with a < b < c by
    periodic key: every quad face is split along the diagonal from its lower-key bottom node
    to its higher-key top node, the same on a face and on its periodic image.
    Returns (xyz (m), tets, phase per tet), positive volumes.
    """
    N = len(xy)
    lo = xy.min(axis=0)
    key = periodic_keys(xy, lo, xy.max(axis=0) - lo)
    order = np.argsort(key[tri] * N + tri, axis=1)
    a, b, c = (np.take_along_axis(tri, order, axis=1)[:, k] for k in range(3))
    z = np.linspace(0.0, height, layers + 1)
    xyz = np.concatenate([np.column_stack([xy, np.full(N, zk)]) for zk in z])
    tets, ph = [], []
    for k in range(layers):
        b0, t0 = k * N, (k + 1) * N
        tets += [np.column_stack([a + b0, b + b0, c + b0, c + t0]),
                 np.column_stack([a + b0, b + b0, b + t0, c + t0]),
                 np.column_stack([a + b0, a + t0, b + t0, c + t0])]
        ph += [phase] * 3
    tets, ph = np.concatenate(tets), np.concatenate(ph)
    p = xyz[tets]
    neg = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) < 0
    tets[neg] = tets[neg][:, [1, 0, 2, 3]]
    return xyz, tets, ph


def write_tet_msh(path: Path, xyz: np.ndarray, tets: np.ndarray, phase: np.ndarray) -> dict:
    """Write tetrahedra (m) with phase tags 1/2 as a contract-following .msh: the boundary
    triangles on each side of the bounding box are tagged 11-16. Returns the side counts."""
    import gmsh
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    tol = 1e-9 * float((hi - lo).max())
    uniq, count = np.unique(cell_facets(KINDS[3], tets), axis=0, return_counts=True)
    bnd = uniq[count == 1]
    with gmsh_model("rvehom_tet_msh"):
        ntags = np.arange(1, len(xyz) + 1)
        for t in (1, 2):
            gmsh.model.addDiscreteEntity(3, t)
        gmsh.model.mesh.addNodes(3, 1, ntags, xyz.ravel())
        etag = 1
        for t in (1, 2):
            sel = tets[phase == t]
            gmsh.model.mesh.addElementsByType(t, 4, np.arange(etag, etag + len(sel)), (sel + 1).ravel())
            etag += len(sel)
            gmsh.model.addPhysicalGroup(3, [t], t, PHASE_TAGS[t])
        counts = {}
        for name, tag in SIDES_3D.items():
            ax, val = "xyz".index(name[0]), (lo if name[1] == "-" else hi)["xyz".index(name[0])]
            sel = bnd[np.all(np.abs(xyz[bnd][:, :, ax] - val) < tol, axis=1)]
            gmsh.model.addDiscreteEntity(2, tag)
            gmsh.model.mesh.addElementsByType(tag, 2, np.arange(etag, etag + len(sel)), (sel + 1).ravel())
            etag += len(sel)
            gmsh.model.addPhysicalGroup(2, [tag], tag, name)
            counts[name] = int(len(sel))
        write_msh(path)
        return counts


def extrude_msh(src, path, height: float | None = None, layers: int = 2) -> dict:
    """Extrude a contract-following 2D cell .msh in z into a periodic 3D cell .msh (m).

    height: cell length in z (default: the mean in-plane edge length times layers), layers:
    element layers (>= 2, so that a node and its z-image are never in one tetrahedron).
    Returns the checked summary (rvehom.mshcheck on the written file).
    """
    src, path = Path(src), Path(path)
    n = int(check_range("layers", layers, 2, 1000))
    if n != layers:
        raise InputError("layers", layers, "an integer in [2, 1000]")
    xy, tri, phase = _read_2d(src)
    if height is None:
        e = np.linalg.norm(xy[tri[:, 1]] - xy[tri[:, 0]], axis=1)
        height = float(e.mean()) * n
    height = check_positive("height", height, 10.0)
    xyz, tets, ph = extrude_cells(xy, tri, phase, height, n)
    tmp = _unchecked(path)
    write_tet_msh(tmp, xyz, tets, ph)
    vf2 = inspect_msh(src)["vf"]
    base = {"config": "extruded", "source": str(src), "source_sha256": file_sha256(src),
            "height": height, "layers": n, "vf_geometry": vf2}
    return _checked_summary(tmp, path, vf2, 1e-12, base)
