"""Shared set-ups of the crack tests (numpy only): structured grids, facets on a line, cracked blocks."""

import numpy as np

from rvehom.crack.topology import build_topology, cell_areas, duplicate_nodes, lumped_mass
from rvehom.materials import ceramic

MAT = ceramic()
L = 0.0204


def grid(n, L=1.0):
    """Structured n x n square grid, each square split by its (0,0)-(1,1) diagonal."""
    x = np.linspace(0.0, L, n + 1)
    X, Y = np.meshgrid(x, x, indexing="xy")
    coords = np.c_[X.ravel(), Y.ravel()]
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (j * (n + 1) + i).ravel()
    b, c, d = a + 1, a + n + 2, a + n + 1
    cells = np.stack([np.c_[a, b, c], np.c_[a, c, d]], axis=1).reshape(-1, 3)
    return cells, coords


def facets_on_line(topo, axis, value, lo=-np.inf, hi=np.inf):
    """Facets lying on the line x[axis] = value, with the other coordinate in (lo, hi)."""
    X = topo.coords[topo.facets]
    on = (np.abs(X[:, :, axis] - value) < 1e-12).all(axis=1)
    mid = X.mean(axis=1)[:, 1 - axis]
    return np.flatnonzero(on & (mid > lo) & (mid < hi))


def cell_fields(cells, coords):
    """Ceramic lumped nodal mass (kg/m), per-cell modulus (Pa) and cell size sqrt(2 area) (m)."""
    m = lumped_mass(cells, coords, np.full(len(cells), MAT.rho))
    return m, np.full(len(cells), MAT.E), np.sqrt(2 * cell_areas(cells, coords))


def cracked_block(n=8):
    """Square cell of side L with a straight crack at y = L/2 across the whole width (not periodic)."""
    cells, coords = grid(n, L)
    topo = build_topology(cells, coords)
    s = duplicate_nodes(topo, facets_on_line(topo, 1, L / 2))
    return topo, s
