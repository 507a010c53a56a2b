"""Partition-independent orderings of cells by their vertex positions (numpy only).

Used where a result must not depend on the rank count or the mesh's cell order: the compiled
kernel's deterministic assembly (rvehom.fused) and the static path's canonical problem
(rvehom.static) both order a cell's vertices this way.
"""

from __future__ import annotations

import numpy as np


def vertex_order(X: np.ndarray) -> np.ndarray:
    """Per row of X (n, 3, 2): the order of its 3 points by x, then y, ties by index (a rank
    count of pairwise comparisons: no per-row sort)."""
    x, y = X[:, :, 0], X[:, :, 1]
    rank = np.zeros(x.shape, np.int64)
    for v in range(3):
        for w in range(3):
            if w != v:
                rank[:, v] += (x[:, w] < x[:, v]) | ((x[:, w] == x[:, v]) & ((y[:, w] < y[:, v]) | (
                    (y[:, w] == y[:, v]) & (w < v))))
    order = np.empty_like(rank)
    np.put_along_axis(order, rank, np.arange(3)[None, :].repeat(len(x), axis=0), axis=1)
    return order
