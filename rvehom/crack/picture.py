"""Crack outputs: the pyvista picture of a (cracked) cell over its damage, the crack line series.

Rank 0 writes; the callers gather the global arrays first (crack.distributed). SI units.
"""

from __future__ import annotations

import os

import numpy as np

from ..provenance import atomic_write_text
from .distributed import dof_node_ids, gather_cellwise, gather_mesh, gather_nodal


def render_crack_picture(path, cells, coords, u, omega, crack_nodes, scale=None, title=None) -> str:
    """pyvista off-screen PNG: deformed mesh (u x scale) coloured by damage, crack faces in black."""
    import pyvista as pv
    pv.OFF_SCREEN = True
    L = float(np.ptp(coords, axis=0).max())
    umax = float(np.abs(u).max()) if len(u) else 0.0
    if scale is None:
        scale = 0.05 * L / umax if umax > 0 else 1.0
    pts = np.zeros((len(coords), 3))
    pts[:, :2] = coords + scale * u
    grid = pv.UnstructuredGrid(np.c_[np.full(len(cells), 3), cells].ravel(),
                               np.full(len(cells), pv.CellType.TRIANGLE, dtype=np.uint8), pts)
    grid.cell_data["damage"] = np.asarray(omega, float)
    pl = pv.Plotter(off_screen=True, window_size=(900, 900))
    pl.add_mesh(grid, scalars="damage", cmap="viridis", clim=(0.0, 1.0), show_edges=False,
                scalar_bar_args={"title": "damage omega"})
    cn = np.asarray(crack_nodes).reshape(-1, 2)
    if len(cn):
        lines = pv.PolyData(pts[cn.ravel()])
        lines.lines = np.c_[np.full(len(cn), 2), np.arange(2 * len(cn)).reshape(-1, 2)].ravel()
        pl.add_mesh(lines, color="black", line_width=2)
    pl.add_text(title or f"deformed x{scale:.3g}; damage; crack faces black", font_size=10)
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

    model: the explicit model (V, mesh, cells, full_displacement(), damage_field()); collective,
    rank 0 writes and returns the path."""
    mesh = model.mesh
    g = gather_mesh(mesh, None)
    comm = mesh.comm
    ids = dof_node_ids(model.V, np.searchsorted(g.input_ids, np.asarray(mesh.geometry.input_global_indices)))
    n_own = model.V.dofmap.index_map.size_local
    u = gather_nodal(comm, np.asarray(model.full_displacement()), ids, n_own, len(g.coords))
    oci = np.asarray(mesh.topology.original_cell_index, dtype=np.int64)[np.asarray(model.cells)]
    omega = gather_cellwise(comm, model.damage_field(), oci, len(g.cells))
    if comm.rank != 0:
        return None
    return render_crack_picture(path, g.cells, g.coords, u, omega, np.zeros((0, 2, 2), int))
