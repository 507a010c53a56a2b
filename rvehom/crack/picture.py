"""Crack outputs: the pyvista picture of a (cracked) cell over its damage, the crack line series.

Rank 0 writes; the callers gather the global arrays first (crack.distributed). SI units.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..provenance import atomic_write_text
from .distributed import dof_node_ids, gather_cellwise, gather_mesh, gather_nodal


def _headless_vtk() -> None:
    """Without a display, ask VTK for its EGL render window: by default it tries X first and prints
    a 'bad X server connection' warning (with terminal colour codes) before falling back to EGL."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def phase_outline(cells, tags) -> np.ndarray:
    """(k, 2) node pairs of the edges shared by two cells of different phase tags (the
    ceramic/polymer interfaces; an interface that cracked open is no longer shared)."""
    cells = np.asarray(cells, dtype=np.int64)
    tags = np.asarray(tags)
    e = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(cells)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    i = np.flatnonzero(np.all(e[1:] == e[:-1], axis=1))
    return e[i[tags[owner[i]] != tags[owner[i + 1]]]]


def scale_bar_length(span: float) -> float:
    """A round length (1, 2 or 5 x 10^k m) of about a fifth of span (m)."""
    k = math.floor(math.log10(span / 5))
    return max(m * 10.0 ** k for m in (1, 2, 5) if m * 10.0 ** k <= span / 3)


def length_label(x: float) -> str:
    """A length in m as text in mm or um (4 digits)."""
    return f"{x * 1e3:.4g} mm" if x >= 1e-3 else f"{x * 1e6:.4g} um"


def _lines(pts: np.ndarray, pairs: np.ndarray, lift: float):
    """A pyvista line set of node pairs on points pts, lifted by `lift` towards the camera (a line
    in the plane of the surface shows through it only in dashes)."""
    import pyvista as pv
    pairs = np.asarray(pairs).reshape(-1, 2)
    # lines given to the constructor: PolyData(points) alone adds a vertex (a drawn dot) per point
    return pv.PolyData(pts[pairs.ravel()] + np.array([0.0, 0.0, lift]),
                       lines=np.c_[np.full(len(pairs), 2), np.arange(2 * len(pairs)).reshape(-1, 2)].ravel())


def render_crack_picture(path, cells, coords, u, omega, crack_nodes, scale=None, title=None, tags=None) -> str:
    """pyvista off-screen PNG: deformed mesh (u x scale) coloured by damage, crack faces in black,
    the phase outline in white (with tags, one per cell) and a length scale bar (undeformed m)."""
    _headless_vtk()
    import pyvista as pv
    pv.OFF_SCREEN = True
    span = np.ptp(coords, axis=0)
    L = float(span.max())
    umax = float(np.abs(u).max()) if len(u) else 0.0
    if scale is None:
        scale = 0.05 * L / umax if umax > 0 else 1.0
    pts = np.zeros((len(coords), 3))
    pts[:, :2] = coords + scale * u
    grid = pv.UnstructuredGrid(np.c_[np.full(len(cells), 3), cells].ravel(),
                               np.full(len(cells), pv.CellType.TRIANGLE, dtype=np.uint8), pts)
    grid.cell_data["damage"] = np.asarray(omega, float)
    pl = pv.Plotter(off_screen=True, window_size=(1100, 900))
    pl.set_background("white")
    pl.add_mesh(grid, scalars="damage", cmap="viridis", clim=(0.0, 1.0), show_edges=False,
                scalar_bar_args={"title": "damage omega", "color": "black", "vertical": True,
                                 "position_x": 0.88, "position_y": 0.25, "height": 0.5})
    what = ["damage"]
    if tags is not None and len(outline := phase_outline(cells, tags)):
        pl.add_mesh(_lines(pts, outline, 1e-3 * L), color="white", line_width=2)
        what.append("phase outline white")
    if len(cn := np.asarray(crack_nodes).reshape(-1, 2)):
        pl.add_mesh(_lines(pts, cn, 2e-3 * L), color="black", line_width=2)
        what.append("crack faces black")
    bar = scale_bar_length(L)
    lo = coords.min(axis=0)
    y = lo[1] - 0.06 * L
    pl.add_mesh(pv.Line((lo[0], y, 0.0), (lo[0] + bar, y, 0.0)), color="black", line_width=5)
    pl.add_point_labels(np.array([[lo[0] + bar / 2, y - 0.035 * L, 0.0]]), [f"{bar * 1e3:g} mm"], font_size=16,
                        text_color="black", shape=None, show_points=False, always_visible=True)
    pl.add_text(title or f"cell {length_label(span[0])} x {length_label(span[1])}; deformed x{scale:.3g}; "
                + "; ".join(what), font_size=10, color="black")
    pl.view_xy()
    pl.screenshot(str(path))
    pl.close()
    return str(path)


class CrackLineSeries:
    """The opened facets as VTK line meshes (meshio .vtu) and their .pvd time series."""

    def __init__(self):
        self.entries: list[tuple[float, str]] = []    # (t in s, file name) per written mesh

    def write(self, directory, t: float, segments: np.ndarray, name=None) -> str:
        """Write segments (k, 2, 2) m at time t (s) as a line mesh and rewrite cracks.pvd; rank 0 only."""
        import meshio
        d = directory or "."
        os.makedirs(d, exist_ok=True)
        name = name or os.path.join(d, f"cracks_{len(self.entries):04d}.vtu")
        seg = np.asarray(segments, float).reshape(-1, 2, 2)
        pts = np.zeros((2 * len(seg), 3))
        pts[:, :2] = seg.reshape(-1, 2)
        lines = np.arange(2 * len(seg)).reshape(-1, 2)
        meshio.write(name, meshio.Mesh(pts, [("line", lines)] if len(seg) else [("line", np.zeros((0, 2), int))]))
        self.entries.append((float(t), os.path.basename(name)))
        pvd = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "<Collection>"]
        pvd += [f'<DataSet timestep="{t:.9g}" file="{f}"/>' for t, f in self.entries]
        pvd += ["</Collection>", "</VTKFile>"]
        atomic_write_text(os.path.join(d, "cracks.pvd"), "\n".join(pvd) + "\n")
        return name


def damage_picture(model, path) -> str | None:
    """Picture of the deformed (uncracked) cell over its damage, for runs without fracture.

    model: the explicit model (V, mesh, cells, cell_tag, full_displacement(), damage_field()); collective,
    rank 0 writes and returns the path."""
    mesh = model.mesh
    g = gather_mesh(mesh, None)
    comm = mesh.comm
    ids = dof_node_ids(model.V, np.searchsorted(g.input_ids, np.asarray(mesh.geometry.input_global_indices)))
    n_own = model.V.dofmap.index_map.size_local
    u = gather_nodal(comm, np.asarray(model.full_displacement()), ids, n_own, len(g.coords))
    oci = np.asarray(mesh.topology.original_cell_index, dtype=np.int64)[np.asarray(model.cells)]
    omega = gather_cellwise(comm, model.damage_field(), oci, len(g.cells))
    tags = gather_cellwise(comm, np.asarray(model.cell_tag), oci, len(g.cells))
    if comm.rank != 0:
        return None
    return render_crack_picture(path, g.cells, g.coords, u, omega, np.zeros((0, 2, 2), int), tags=tags)
