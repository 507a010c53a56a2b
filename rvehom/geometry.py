"""Periodic unit cells of ceramic tiles in a polymer network, meshed with gmsh (SI units).

Configurations (paper Figs 3 and 6), all with a pattern pitch ``side`` (default 0.0204 m)
repeated ``tiles`` times per direction:

- ``laminate``: ceramic layers parallel to x, one polymer layer per pitch;
- ``rectangular``: square tiles centred in a square cell, polymer strips between them;
- ``diamond``: the square tiling rotated 45 degrees (two tiles per square cell);
- ``hexagonal``: pointy-top hexagons in a honeycomb network, cell side x side*sqrt(3)
  (two tiles per cell) so that it is exactly periodic;
- ``pellets``: circular pellets of three diameters, seeded, wrapped across the edges.

The geometry is computed analytically from the requested ceramic volume fraction (exact
for polygons; pellets lose only the chord error of meshed circles). gmsh's OCC kernel works
in metres (its 1e-7 tolerance is > 200x below the thinnest half-strip; gmsh's
Mesh.ScalingFactor was tried for a mm model and left some periodic nodes unscaled).
Periodicity uses ``setPeriodic`` on curve pairs found by evaluating the curves and paired
by their end points; it is verified on the written file.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, MeshCheckError, check_range
from .mshcheck import inspect_msh
from .provenance import file_sha256

CONFIGS = ("laminate", "rectangular", "diamond", "hexagonal", "pellets")
SIDE = 0.0204                       # default pattern pitch / cell side (m)
GEOMETRY_VERSION = 1                # bump when generated meshes change (cache key)
UNIT = 1.0                          # gmsh model units per metre (kept explicit)
VF_RANGE = {                        # buildable ceramic volume fractions (closed interval)
    "laminate": (0.30, 0.995),
    "rectangular": (0.30, 0.995),
    "diamond": (0.30, 0.995),
    "hexagonal": (0.30, 0.995),
    "pellets": (0.20, 0.72),
}
PELLET_SIZES = (1.0, 0.7, 0.45)     # relative pellet diameters
PELLET_MIX = (0.3, 0.35, 0.35)      # number fractions of each diameter
VF_TOL_REL = 0.005                  # measured vs requested VF (relative)
PERIODIC_TOL_REL = 1e-12            # generated meshes: node mismatch / max cell length


@dataclass
class Layout:
    """Analytic geometry of a unit cell: tile outlines or pellets (m), VF, strip width."""

    config: str
    vf: float                                   # exact ceramic area fraction of the geometry
    lengths: tuple[float, float]                # cell (a, b) (m)
    strip: float                                # narrowest polymer width between tiles (m)
    polygons: list[np.ndarray] = field(default_factory=list)   # (n, 2) outlines (m)
    circles: list[tuple[float, float, float]] = field(default_factory=list)  # (cx, cy, r) m
    pellets: list[tuple[float, float, float]] = field(default_factory=list)  # unwrapped


# ----------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------

def vf_range(config: str) -> tuple[float, float]:
    """Buildable ceramic volume fraction interval of a configuration."""
    check_config(config)
    return VF_RANGE[config]


def check_config(config: str) -> str:
    """Return config if known, else raise InputError listing the configurations."""
    if config not in CONFIGS:
        raise InputError("config", config, "one of " + ", ".join(CONFIGS))
    return config


def check_vf(config: str, vf) -> float:
    """Ceramic volume fraction within the configuration's buildable range."""
    lo, hi = vf_range(config)
    try:
        v = float(vf)
    except (TypeError, ValueError):
        raise InputError("vf", vf, f"a number in [{lo}, {hi}] for {config}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError("vf", vf, f"a ceramic volume fraction in [{lo}, {hi}] for {config}",
                         "the paper studies 0.90-0.99; pellets reach about 0.72")
    return v


def check_positive(name: str, value, hi: float | None = None) -> float:
    """A positive finite number (m or -), optionally <= hi."""
    return check_range(name, value, 0.0, hi, lo_open=True)


def check_pellet_options(seed, n_pellets, gap, side: float, default: float) -> float:
    """Validate the pellet seed and count; the gap (m; `default` when None, at most side/5)."""
    g = default if gap is None else check_positive("gap", gap, side / 5)
    if n_pellets is not None and (int(n_pellets) != n_pellets or not 1 <= n_pellets <= 400):
        raise InputError("n_pellets", n_pellets, "an integer in [1, 400]")
    if int(seed) != seed or seed < 0:
        raise InputError("seed", seed, "a non-negative integer")
    return g


def check_sizes(h, h_ceramic, grading, defaults: tuple[float, float], side: float):
    """(h, h_ceramic, grading): the given sizes (m, each <= side) or the defaults (h_ceramic at
    least h), h_ceramic >= h, grading in (0, 10]."""
    h0, hc0 = defaults
    h = h0 if h is None else check_positive("h", h, side)
    hc = max(hc0, h) if h_ceramic is None else check_positive("h_ceramic", h_ceramic, side)
    if hc < h:
        raise InputError("h_ceramic", h_ceramic, f"a size >= h = {h:.4g} m")
    return h, hc, check_positive("grading", grading, 10.0)


def check_tiles(value) -> int:
    """Number of pattern repetitions per direction (integer 1..16)."""
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise InputError("tiles", value, "an integer in [1, 16]") from None
    if n != value or not 1 <= n <= 16:
        raise InputError("tiles", value, "an integer in [1, 16]")
    return n


# ----------------------------------------------------------------------------------------
# analytic layouts
# ----------------------------------------------------------------------------------------

def strip_width(config: str, vf: float, side: float = SIDE, gap: float | None = None) -> float:
    """Width (m) of the polymer strip between neighbouring tiles (pellets: the minimum gap)."""
    s = math.sqrt(vf)
    return {"laminate": (1 - vf) * side,
            "rectangular": (1 - s) * side,
            "diamond": (1 - s) * side / math.sqrt(2),
            "hexagonal": (1 - s) * side,
            "pellets": default_gap(side) if gap is None else gap}[config]


def default_gap(side: float = SIDE) -> float:
    """Default smallest polymer gap between pellets and pellet-to-edge clearance basis (m)."""
    return side / 100


def _inside_box(lo: np.ndarray, hi: np.ndarray, A: float, B: float) -> bool:
    """Whether a bounding box [lo, hi] overlaps the open cell (0, A) x (0, B)."""
    return lo[0] < A and hi[0] > 0 and lo[1] < B and hi[1] > 0


def _lattice_polygons(shape: np.ndarray, centres: np.ndarray, A: float, B: float):
    """Copies of a tile outline at the centres whose bounding box overlaps the cell."""
    out = []
    for c in centres:
        poly = shape + c
        if _inside_box(poly.min(axis=0), poly.max(axis=0), A, B):
            out.append(poly)
    return out


def _layout_laminate(vf, p, n):
    """Ceramic layers of thickness vf*p parallel to x, one per pitch p."""
    A = B = n * p
    t = (1 - vf) * p
    polys = [np.array([[-0.1 * A, j * p + t / 2], [1.1 * A, j * p + t / 2],
                       [1.1 * A, (j + 1) * p - t / 2], [-0.1 * A, (j + 1) * p - t / 2]])
             for j in range(n)]
    return Layout("laminate", (p - t) / p, (A, B), t, polygons=polys)


def _layout_rectangular(vf, p, n):
    """Square tiles of side p*sqrt(vf) centred in each p x p pitch."""
    A = B = n * p
    s = p * math.sqrt(vf)
    sq = 0.5 * s * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    cen = np.array([[(i + 0.5) * p, (j + 0.5) * p] for i in range(n) for j in range(n)])
    return Layout("rectangular", s * s / (p * p), (A, B), p - s,
                  polygons=_lattice_polygons(sq, cen, A, B))


def _layout_diamond(vf, p, n):
    """Squares rotated 45 deg on a centred lattice (two tiles per p x p), half-diagonal d."""
    A = B = n * p
    d = 0.5 * p * math.sqrt(vf)
    dia = d * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=float)
    cen = np.array([[i * p / 2, j * p / 2] for i in range(-1, 2 * n + 2)
                    for j in range(-1, 2 * n + 2) if (i + j) % 2 == 0])
    return Layout("diamond", 4 * d * d / (p * p), (A, B), (p - 2 * d) / math.sqrt(2),
                  polygons=_lattice_polygons(dia, cen, A, B))


def _layout_hexagonal(vf, p, n):
    """Pointy-top hexagons (apothem r = p sqrt(vf)/2) on a triangular lattice, cell p x p sqrt3."""
    A, B = n * p, n * p * math.sqrt(3)
    r = 0.5 * p * math.sqrt(vf)
    R = 2 * r / math.sqrt(3)
    ang = np.radians(30 + 60 * np.arange(6))
    hexa = R * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rows = 2 * n
    cen = np.array([[i * p + (j % 2) * p / 2, j * p * math.sqrt(3) / 2]
                    for i in range(-1, n + 2) for j in range(-1, rows + 2)])
    area_tile = 2 * math.sqrt(3) * r * r
    return Layout("hexagonal", area_tile / (p * p * math.sqrt(3) / 2), (A, B), p - 2 * r,
                  polygons=_lattice_polygons(hexa, cen, A, B))


def _pellet_radii(vf: float, A: float, B: float, n: int) -> np.ndarray:
    """Radii (m) of n pellets of the mixed diameters whose total area is vf*A*B exactly."""
    counts = np.floor(np.array(PELLET_MIX) * n).astype(int)
    counts[np.argsort(-(np.array(PELLET_MIX) * n - counts))[: n - counts.sum()]] += 1
    rel = np.repeat(PELLET_SIZES, counts)
    return rel * math.sqrt(vf * A * B / (math.pi * float((rel ** 2).sum())))


def _pellet_violations(c, r, L, gap, clear):
    """Displacements (m) that reduce gap/edge/corner violations, and the worst violation (m).

    Pellets i, j need |c_i - c_j| >= r_i + r_j + gap (nearest periodic image); a pellet must
    clear every cell edge line and corner by clear_i, or cross it by at least clear_i.
    """
    d = c[:, None, :] - c[None, :, :]
    d -= L * np.round(d / L)
    dist = np.linalg.norm(d, axis=2)
    np.fill_diagonal(dist, np.inf)
    over = (r[:, None] + r[None, :] + gap) - dist
    np.fill_diagonal(over, -np.inf)
    worst = max(0.0, float(over.max()))
    w = r[None, :] ** 2 / (r[:, None] ** 2 + r[None, :] ** 2)  # small pellets move more
    push = np.where(over > 0, over, 0.0) * w
    unit = np.divide(d, dist[..., None], out=np.zeros_like(d), where=np.isfinite(dist)[..., None])
    move = (push[..., None] * unit).sum(axis=1)
    for k in range(2):
        u = np.mod(c[:, k], L[k])
        near0 = u < L[k] / 2
        dl = np.where(near0, u, L[k] - u)
        away = np.where(near0, 1.0, -1.0)
        gapl = np.abs(dl - r)
        bad = gapl < clear
        if bad.any():
            worst = max(worst, float((clear - gapl)[bad].max()))
            out_, in_ = r + clear - dl, r - clear - dl
            shift = np.where(np.abs(out_) <= np.abs(in_), out_, in_)
            move[bad, k] += (shift * away)[bad]
    dc = c - L * np.round(c / L)
    rc = np.linalg.norm(dc, axis=1)
    gapc = np.abs(rc - r)
    bad = gapc < clear
    if bad.any():
        worst = max(worst, float((clear - gapc)[bad].max()))
        tgt = np.where(rc >= r, r + clear, np.maximum(r - clear, 0.0))
        uc = dc / np.maximum(rc, 1e-300)[:, None]
        move[bad] += ((tgt - rc)[:, None] * uc)[bad]
    return move, worst


def pellet_clearance(r: np.ndarray, gap: float) -> np.ndarray:
    """Edge/corner clearance (m) per pellet: max(gap/2, 0.12 r), so edge crossings are not
    shallower than about 30 degrees (no slivers at the cell boundary)."""
    return np.maximum(gap / 2, 0.12 * r)


def _place_pellets(r: np.ndarray, L: np.ndarray, gap: float, seed: int,
                   max_tries: int = 8, stages: int = 30, iters: int = 300) -> np.ndarray:
    """Seeded centres (m) satisfying the gap and clearance rules; radii grow in stages
    from 60 % to full size while overlaps are relaxed (compression from a dilute state)."""
    rng = np.random.default_rng(seed)
    clear = pellet_clearance(r, gap)
    for _ in range(max_tries):
        c = rng.random((len(r), 2)) * L
        for k, s in enumerate(np.linspace(0.6, 1.0, stages)):
            for it in range(iters * (4 if k == stages - 1 else 1)):
                # push with 5 % margins, accept on the nominal rules: finite convergence
                move, _ = _pellet_violations(c, s * r, L, gap * 1.05, clear * 1.05)
                if _pellet_violations(c, s * r, L, gap, clear)[1] <= 0:
                    break
                c = c + 1.1 * move
                if it % 100 == 99:  # shake a jammed arrangement
                    c += rng.normal(scale=0.02 * gap, size=c.shape)
        if _pellet_violations(c, r, L, gap, clear)[1] <= 0:
            return np.mod(c, L)
    raise InputError("vf", None, "a lower pellet volume fraction (or other n_pellets/gap)",
                     f"could not place {len(r)} pellets with gap {gap:.3g} m after "
                     f"{max_tries} seeded tries")


def _layout_pellets(vf, p, n, seed, n_pellets, gap):
    """Mixed-diameter circular pellets, seeded, with images across the periodic edges."""
    A = B = n * p
    L = np.array([A, B])
    npel = int(n_pellets if n_pellets is not None else 16 * n * n)
    r = _pellet_radii(vf, A, B, npel)
    if 2 * r.max() + gap >= min(A, B):
        raise InputError("n_pellets", npel, "more pellets: the largest pellet must fit in the cell")
    c = _place_pellets(r, L, gap, seed)
    circles = []
    for (cx, cy), ri in zip(c, r):
        for ox in (-A, 0.0, A):
            for oy in (-B, 0.0, B):
                x, y = cx + ox, cy + oy
                if _inside_box(np.array([x - ri, y - ri]), np.array([x + ri, y + ri]), A, B):
                    circles.append((float(x), float(y), float(ri)))
    vf_exact = float(np.pi * (r ** 2).sum() / (A * B))
    return Layout("pellets", vf_exact, (A, B), gap, circles=circles,
                  pellets=[(float(x), float(y), float(q)) for (x, y), q in zip(c, r)])


def layout(config: str, vf: float, side: float = SIDE, tiles: int = 1, seed: int = 0,
           n_pellets: int | None = None, gap: float | None = None) -> Layout:
    """The analytic geometry of a configuration at ceramic volume fraction vf (SI units)."""
    check_config(config)
    vf = check_vf(config, vf)
    side = check_positive("side", side, 10.0)
    n = check_tiles(tiles)
    if config == "pellets":
        g = check_pellet_options(seed, n_pellets, gap, side, default_gap(side))
        return _layout_pellets(vf, side, n, int(seed), n_pellets, g)
    return {"laminate": _layout_laminate, "rectangular": _layout_rectangular,
            "diamond": _layout_diamond, "hexagonal": _layout_hexagonal}[config](vf, side, n)


def default_sizes(lay: Layout, side: float = SIDE) -> tuple[float, float]:
    """Default (h, h_ceramic) in m: h = strip/2.5 (>= 2 elements across), ceramic up to side/12."""
    h = min(lay.strip / 2.5, side / 30)
    return h, max(side / 12, h)


# ----------------------------------------------------------------------------------------
# gmsh
# ----------------------------------------------------------------------------------------

def _curve_samples(tag: int, n: int = 5) -> np.ndarray:
    """n points (model units) evaluated along a gmsh curve, end points included."""
    import gmsh
    t0, t1 = gmsh.model.getParametrizationBounds(1, tag)
    ts = np.linspace(t0[0], t1[0], n)
    return np.asarray(gmsh.model.getValue(1, tag, ts)).reshape(-1, 3)[:, :2]


def _side_curves(A: float, B: float, tol: float) -> dict[str, list[int]]:
    """Curves lying on each cell edge, found by evaluating points on every curve."""
    import gmsh
    sides = {"left": [], "right": [], "bottom": [], "top": []}
    for _, c in gmsh.model.getEntities(1):
        p = _curve_samples(c)
        if np.all(np.abs(p[:, 0]) < tol):
            sides["left"].append(c)
        elif np.all(np.abs(p[:, 0] - A) < tol):
            sides["right"].append(c)
        elif np.all(np.abs(p[:, 1]) < tol):
            sides["bottom"].append(c)
        elif np.all(np.abs(p[:, 1] - B) < tol):
            sides["top"].append(c)
    return sides


def _ends(tag: int) -> np.ndarray:
    """The two end points (model units) of a curve, sorted lexicographically."""
    p = _curve_samples(tag, 2)
    return p[np.lexsort((p[:, 1], p[:, 0]))]


def _check_cover(curves: list[int], axis: int, length: float, name: str, tol: float):
    """Raise MeshCheckError unless the curves tile the edge [0, length] without gaps."""
    if not curves:
        raise MeshCheckError("<gmsh model>", f"no curve found on the {name} edge")
    iv = sorted(tuple(sorted(_ends(c)[:, axis])) for c in curves)
    pos = 0.0
    for a, b in iv:
        if abs(a - pos) > tol:
            raise MeshCheckError("<gmsh model>", f"{name} edge curves leave a gap at {pos:.6g}")
        pos = b
    if abs(pos - length) > tol:
        raise MeshCheckError("<gmsh model>", f"{name} edge curves end at {pos:.6g} != {length:.6g}")


def _pair_and_set_periodic(sides: dict, A: float, B: float, tol: float) -> int:
    """setPeriodic right<-left and top<-bottom for curves paired by end points; count pairs."""
    import gmsh
    _check_cover(sides["left"], 1, B, "left", tol)
    _check_cover(sides["right"], 1, B, "right", tol)
    _check_cover(sides["bottom"], 0, A, "bottom", tol)
    _check_cover(sides["top"], 0, A, "top", tol)
    n = 0
    for slave_side, master_side, shift in (("right", "left", (A, 0.0)), ("top", "bottom", (0.0, B))):
        masters = {m: _ends(m) for m in sides[master_side]}
        if len(masters) != len(sides[slave_side]):
            raise MeshCheckError("<gmsh model>", f"{slave_side} edge has {len(sides[slave_side])}"
                                 f" curves, {master_side} {len(masters)}: geometry not periodic")
        used = set()
        for s in sides[slave_side]:
            e = _ends(s) - np.array(shift)
            match = [m for m, em in masters.items() if np.abs(em - e).max() < tol]
            if len(match) != 1 or match[0] in used:
                raise MeshCheckError("<gmsh model>", f"curve {s} on the {slave_side} edge has "
                                     f"{len(match)} partner(s) on the {master_side} edge")
            used.add(match[0])
            T = [1, 0, 0, shift[0], 0, 1, 0, shift[1], 0, 0, 1, 0, 0, 0, 0, 1]
            gmsh.model.mesh.setPeriodic(1, [s], [match[0]], T)
            n += 1
    return n


def size_field(interfaces: list[int], polymer: list[int] | None, h: float, hc: float,
                grading: float, near: float, longest: float, dim: int = 2,
                corners: list[int] | None = None, h_corner: float | None = None) -> int:
    """Background size (model units): h in the polymer surfaces/volumes (if given) and within
    `near` of the interfaces (curves in 2D, surfaces in 3D), growing linearly by `grading`
    per unit distance up to hc; with corners (point tags) and h_corner: h_corner at those points,
    growing by `grading` per unit distance."""
    import gmsh
    f = gmsh.model.mesh.field
    dist = f.add("Distance")
    f.setNumbers(dist, "CurvesList" if dim == 2 else "SurfacesList", interfaces)
    # 3D: Sampling is per parametric direction of each surface (its square is the point count)
    sampling = min(20000, max(50, math.ceil(4 * longest / h))) if dim == 2 else \
        min(400, max(20, math.ceil(1.5 * longest / h)))
    f.setNumber(dist, "Sampling", int(sampling))
    th = f.add("Threshold")
    f.setNumber(th, "InField", dist)
    f.setNumber(th, "SizeMin", h)
    f.setNumber(th, "SizeMax", hc)
    f.setNumber(th, "DistMin", near)
    f.setNumber(th, "DistMax", near + max(hc - h, 0.0) / grading)
    fields = [th]
    if polymer:
        const = f.add("Constant")
        f.setNumber(const, "VIn", h)
        f.setNumber(const, "VOut", hc)
        f.setNumbers(const, "SurfacesList" if dim == 2 else "VolumesList", polymer)
        f.setNumber(const, "IncludeBoundary", 1)
        fields.append(const)
    if corners and h_corner:
        dc = f.add("Distance")
        f.setNumbers(dc, "PointsList", corners)
        tc = f.add("Threshold")
        f.setNumber(tc, "InField", dc)
        f.setNumber(tc, "SizeMin", h_corner)
        f.setNumber(tc, "SizeMax", hc)
        f.setNumber(tc, "DistMin", 0.0)
        f.setNumber(tc, "DistMax", max(hc - h_corner, 0.0) / grading)
        fields.append(tc)
    fmin = f.add("Min")
    f.setNumbers(fmin, "FieldsList", fields)
    f.setAsBackgroundMesh(fmin)
    return fmin


def pellet_size_grid(lay: Layout, h: float, hc: float, grading: float, curve_elements: int):
    """Sizes (m) for pellets on a periodic grid: (x nodes, y nodes, size table).

    Grid spacing min(h, gap). Size = min(hc, max(h, local gap / 2.5), 2 pi r / curve_elements + grading * distance to
    the nearest outline); the local gap is the sum of the two nearest outline distances.
    """
    P = np.array(lay.pellets, dtype=float)
    A, B = lay.lengths
    s_curv = 2 * math.pi * P[:, 2] / curve_elements
    ds = min(h, lay.strip)
    nx, ny = int(math.ceil(A / ds)), int(math.ceil(B / ds))
    xs, ys = np.linspace(0, A, nx + 1), np.linspace(0, B, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    grid = np.full(X.shape, hc)
    d1 = np.full(X.shape, np.inf)
    d2 = np.full(X.shape, np.inf)
    for (cx, cy, r), sc in zip(P, s_curv):
        dx = X - cx
        dy = Y - cy
        dx -= A * np.round(dx / A)
        dy -= B * np.round(dy / B)
        d = np.abs(np.hypot(dx, dy) - r)
        grid = np.minimum(grid, sc + grading * d)
        d2 = np.where(d < d1, d1, np.minimum(d2, d))
        d1 = np.minimum(d1, d)
    return xs, ys, np.minimum(grid, np.maximum(h, (d1 + d2) / 2.5))


def _grid_background(xs: np.ndarray, ys: np.ndarray, table: np.ndarray) -> int:
    """Install a tabulated size (model units) as gmsh background field (a list-data view)."""
    import gmsh
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    corners = [(slice(None, -1), slice(None, -1)), (slice(1, None), slice(None, -1)),
               (slice(1, None), slice(1, None)), (slice(None, -1), slice(1, None))]
    cx = np.stack([X[c].ravel() for c in corners], axis=1)
    cy = np.stack([Y[c].ravel() for c in corners], axis=1)
    cv = np.stack([table[c].ravel() for c in corners], axis=1)
    data = np.concatenate([cx, cy, np.zeros_like(cx), cv], axis=1)  # SQ: x1..4 y1..4 z1..4 v1..4
    view = gmsh.view.add("rvehom_size")
    gmsh.view.addListData(view, "SQ", len(data), data.ravel().tolist())
    f = gmsh.model.mesh.field.add("PostView")
    gmsh.model.mesh.field.setNumber(f, "ViewTag", view)
    gmsh.model.mesh.field.setAsBackgroundMesh(f)
    return view


def snap_boundary_nodes(lengths, tol: float) -> int:
    """Put nodes within tol of a cell side (x, y[, z] = 0 or L) exactly on it (removes OCC
    round-off); count."""
    import gmsh
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    p = xyz.reshape(-1, 3).copy()
    n = 0
    for k, L in enumerate(lengths):
        for v in (0.0, L):
            m = (np.abs(p[:, k] - v) < tol) & (p[:, k] != v)
            p[m, k] = v
            n += int(m.sum())
    moved = np.flatnonzero(np.any(p != xyz.reshape(-1, 3), axis=1))
    for i in moved:
        gmsh.model.mesh.setNode(int(tags[i]), p[i].tolist(), [])
    return n


def _orient_ccw(surfaces: list[int]) -> None:
    """Reverse the triangles of surfaces whose mesh is clockwise (so every cell is CCW)."""
    import gmsh
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    pos = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    pos[tags] = np.arange(len(tags))
    xy = xyz.reshape(-1, 3)[:, :2]
    flip = []
    for s in surfaces:
        _, _, nodes = gmsh.model.mesh.getElements(2, s)
        tri = pos[np.asarray(nodes[0], dtype=np.int64).reshape(-1, 3)]
        a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
        sgn = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        if (sgn < 0).sum() > (sgn > 0).sum():
            flip.append((2, s))
    if flip:
        gmsh.model.mesh.reverse(flip)


def mesh_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Current gmsh mesh as (xy in m, triangles as node rows, phase tag per triangle)."""
    import gmsh
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    pos = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    pos[tags] = np.arange(len(tags))
    xy = xyz.reshape(-1, 3)[:, :2] / UNIT
    tris, phase = [], []
    for t in (1, 2):
        for s in gmsh.model.getEntitiesForPhysicalGroup(2, t):
            _, _, nodes = gmsh.model.mesh.getElements(2, s)
            tri = pos[np.asarray(nodes[0], dtype=np.int64).reshape(-1, 3)]
            tris.append(tri)
            phase.append(np.full(len(tri), t))
    return xy, np.concatenate(tris), np.concatenate(phase)


@contextlib.contextmanager
def gmsh_model(name: str):
    """A fresh, quiet gmsh model (gmsh initialised here if it was not); removed afterwards,
    and gmsh finalized when it was initialised here."""
    import gmsh
    mine = not gmsh.isInitialized()
    if mine:
        gmsh.initialize(interruptible=False)
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(name)
    try:
        yield gmsh.model
    finally:
        gmsh.model.remove()
        if mine:
            gmsh.finalize()


def fragment_phases(dim: int, box: int, tools: list[int], path) -> tuple[list[int], list[int]]:
    """Fragment the cell `box` with the ceramic `tools` (OCC entities of dimension dim), remove
    the tool parts outside the cell; (ceramic, polymer) entity tags inside it."""
    import gmsh
    occ = gmsh.model.occ
    _, omap = occ.fragment([(dim, box)], [(dim, t) for t in tools])
    occ.synchronize()
    in_box = {t for _, t in omap[0]}
    in_tiles = {t for m in omap[1:] for _, t in m}
    ceramic = sorted(in_box & in_tiles)
    polymer = sorted(in_box - in_tiles)
    outside = sorted(in_tiles - in_box)
    if outside:
        occ.remove([(dim, t) for t in outside], recursive=True)
        occ.synchronize()
    if not ceramic or not polymer:
        raise MeshCheckError(path, f"geometry has {len(ceramic)} ceramic and {len(polymer)} "
                             f"polymer {'surfaces' if dim == 2 else 'volumes'}")
    return ceramic, polymer


def write_msh(path: Path) -> None:
    """Write the current gmsh mesh as ASCII .msh 4.1 (tagged entities only), atomically."""
    import gmsh
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.Binary", 0)
    gmsh.option.setNumber("Mesh.SaveAll", 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.msh")
    gmsh.write(str(tmp))
    os.replace(tmp, path)


def strip_resolution(xy: np.ndarray, tri: np.ndarray, phase: np.ndarray, width: float,
                     circles=None) -> dict:
    """How well the polymer strips are resolved (m, counts).

    ``spanning_edges``: polymer edges joining two interface nodes without being an interface
    edge, i.e. places where a strip (or a gap between pellets) is one element thick; 0 means
    every mesh path across a strip has at least two edges (>= 2 elements across).
    ``bound``: width / longest polymer edge, a lower bound on the edges on such a path.
    """
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    ph = np.tile(phase, 3)
    inter_nodes = np.intersect1d(tri[phase == 1].ravel(), tri[phase == 2].ravel())
    is_inter = np.zeros(len(xy), dtype=bool)
    is_inter[inter_nodes] = True
    key = e[:, 0].astype(np.int64) * len(xy) + e[:, 1]
    cer_keys = np.unique(key[ph == 1])
    poly = ph == 2
    pk, pe = key[poly], e[poly]
    both = is_inter[pe[:, 0]] & is_inter[pe[:, 1]] & ~np.isin(pk, cer_keys)
    span = np.unique(pk[both])
    p = xy[tri[phase == 2]]
    edge = np.max([np.linalg.norm(p[:, i] - p[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    if circles:  # pellets: only the polymer where the local gap is < 1.5 x the minimum gap
        cen = p.mean(axis=1)
        d = np.sort(np.stack([np.abs(np.hypot(cen[:, 0] - cx, cen[:, 1] - cy) - r)
                              for cx, cy, r in circles], axis=1), axis=1)
        edge = edge[d[:, 0] + d[:, 1] <= 1.5 * width]
    return {"spanning_edges": int(len(span)), "bound": float(width / edge.max())}


def _tile_corner_points(lay: Layout, A: float, B: float, tol: float) -> list[int]:
    """Model points (tags) at the tile outlines' vertices inside the closed cell (model units)."""
    import gmsh
    verts = np.concatenate([p * UNIT for p in lay.polygons]) if lay.polygons else np.zeros((0, 2))
    out = []
    for _, tag in gmsh.model.getEntities(0):
        x = np.asarray(gmsh.model.getValue(0, tag, []))[:2]
        if verts.size and np.min(np.linalg.norm(verts - x, axis=1)) <= tol:
            out.append(tag)
    return out


def _mesh_layout(lay: Layout, path: Path, h: float, hc: float, grading: float,
                 curve_elements: int, algorithm: int, h_corner: float | None = None) -> dict:
    """Mesh a layout with gmsh (OCC, mm) and write a periodic .msh 4.1 in metres."""
    import gmsh
    U = UNIT
    A, B = lay.lengths[0] * U, lay.lengths[1] * U
    with gmsh_model(f"rvehom_{lay.config}"):
        occ = gmsh.model.occ
        box = occ.addRectangle(0, 0, 0, A, B)
        tools = []
        for poly in lay.polygons:
            pts = [occ.addPoint(x * U, y * U, 0) for x, y in poly]
            lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
            tools.append(occ.addPlaneSurface([occ.addCurveLoop(lines)]))
        for cx, cy, r in lay.circles:
            tools.append(occ.addDisk(cx * U, cy * U, 0, r * U, r * U))
        ceramic, polymer = fragment_phases(2, box, tools, path)
        tol = 1e-6 * max(A, B)
        sides = _side_curves(A, B, tol)
        n_pairs = _pair_and_set_periodic(sides, A, B, tol)
        on_side = {c for v in sides.values() for c in v}
        interfaces = sorted({c for _, c in gmsh.model.getBoundary([(2, s) for s in ceramic],
                                                                  combined=False, oriented=False)}
                            - on_side)
        gmsh.model.addPhysicalGroup(2, ceramic, 1, "ceramic")
        gmsh.model.addPhysicalGroup(2, polymer, 2, "polymer")
        for tag, name in ((11, "left"), (12, "right"), (13, "bottom"), (14, "top")):
            gmsh.model.addPhysicalGroup(1, sides[name], tag, name)
        longest = max(float(np.ptp(_curve_samples(c, 50), axis=0).max()) for c in interfaces) \
            if not lay.circles else max(2 * math.pi * r * U for _, _, r in lay.circles)
        # strips: h in all the polymer, grading from the interface into the ceramic;
        # pellets: h within gap/2 of every pellet, graded in both phases beyond
        if lay.circles:
            xs, ys, table = pellet_size_grid(lay, h, hc, grading, curve_elements)
            view = _grid_background(xs * U, ys * U, table * U)
        else:
            corners = _tile_corner_points(lay, A, B, tol) if h_corner else None
            size_field(interfaces, polymer, h * U, hc * U, grading, 0.0, longest,
                       corners=corners, h_corner=None if h_corner is None else h_corner * U)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", hc * U)
        gmsh.option.setNumber("Mesh.Algorithm", algorithm)
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.model.mesh.generate(2)
        if lay.circles:
            gmsh.view.remove(view)
        _orient_ccw(ceramic + polymer)
        gmsh.model.mesh.renumberNodes()
        gmsh.model.mesh.renumberElements()
        snap_boundary_nodes((A, B), 1e-13 * max(A, B))
        xy, tri, phase = mesh_arrays()
        strips = strip_resolution(xy, tri, phase, lay.strip, lay.circles)
        write_msh(path)
        return {"periodic_curve_pairs": n_pairs, "interface_curves": len(interfaces),
                "strip_spanning_edges": strips["spanning_edges"],
                "strip_elements_bound": strips["bound"],
                "surfaces": {"ceramic": len(ceramic), "polymer": len(polymer)}}


def build(config: str, vf: float, path, side: float = SIDE, h: float | None = None,
          h_ceramic: float | None = None, grading: float = 0.6, tiles: int = 1, seed: int = 0,
          n_pellets: int | None = None, gap: float | None = None, curve_elements: int = 64,
          algorithm: int = 6, h_corner: float | None = None) -> dict:
    """Mesh a configuration at ceramic volume fraction vf into a .msh (m); return a summary.

    h: element size in the polymer strips (m; default strip/2.5), h_ceramic: largest size
    away from interfaces (m; default side/12), grading: size growth per unit distance from
    the interfaces (-), tiles: pattern repetitions per direction, seed/n_pellets/gap: pellets,
    h_corner: element size at the tiles' corners (m, <= h; graded by `grading`): the stress
    concentration at a sharp tile corner sets the first cracking, so a strength that does not
    follow the mesh needs the corners resolved (docs/static.md "Objectivity").
    The written file is re-read and checked: measured VF within 0.5 % of the geometry's,
    periodic mismatch < 1e-12 x cell length (MeshCheckError otherwise).
    """
    path = Path(path)
    lay = layout(config, vf, side, tiles, seed, n_pellets, gap)
    h, hc, grading = check_sizes(h, h_ceramic, grading, default_sizes(lay, side), side)
    ce = int(check_range("curve_elements", curve_elements, 8, 1000))
    if algorithm not in (1, 2, 5, 6, 7, 8, 9, 11):
        raise InputError("algorithm", algorithm, "a gmsh 2D algorithm number (1,2,5,6,7,8,9,11)")
    if h_corner is not None:
        if config in ("pellets", "laminate"):
            raise InputError("h_corner", h_corner, "none for " + config, "the cell has no tile corners")
        h_corner = check_positive("h_corner", h_corner, h)
    info = _mesh_layout(lay, path, h, hc, grading, ce, int(algorithm), h_corner)
    rep = inspect_msh(path, periodic_tol_rel=PERIODIC_TOL_REL)
    err = abs(rep["vf"] - float(vf)) / float(vf)
    if err > VF_TOL_REL:
        raise MeshCheckError(path, f"measured vf {rep['vf']:.6f} differs from requested {vf} by "
                             f"{100 * err:.3f} % (> {100 * VF_TOL_REL} %); refine curves "
                             "(curve_elements) or h")
    return {
        "config": config, "vf_requested": float(vf), "vf_geometry": lay.vf,
        "vf": rep["vf"], "vf_rel_error": err,
        "side": side, "tiles": int(tiles), "lengths": rep["lengths"], "x0": rep["x0"],
        "strip": lay.strip, "h": h, "h_ceramic": hc, "grading": grading, "h_corner": h_corner,
        "seed": int(seed) if config == "pellets" else None,
        "n_pellets": len(lay.pellets) if config == "pellets" else None,
        "curve_elements": ce if config == "pellets" else None,
        "nodes": rep["nodes"], "cells": rep["cells"], "cells_per_tag": rep["cells_per_tag"],
        "periodic_mismatch": rep["periodic_mismatch"],
        "periodic_mismatch_rel": rep["periodic_mismatch_rel"],
        "min_angle_deg": rep["min_angle_deg"], "edge_min": rep["edge_min"],
        "edge_max": rep["edge_max"], **info,
        "path": str(path), "sha256": file_sha256(path), "bytes": path.stat().st_size,
    }
