"""State transfer when the fracture module hands a new mesh (same cells, duplicated nodes).

Nodal fields (fluctuation displacement, velocity, previous half-step velocity) travel to each
new node from its parent node; per-cell fields (law parameters and state, the last strain and
stress) are a `take` on the parent cells. Insertions are rare, so the old fields are gathered
by global index on every rank (allgather): simple and exact, fine for RVE sizes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Remesh:
    """A new mesh from the fracture module: same cells, duplicated nodes (docs/explicit_api.md).

    node_parent: new local node (owned + ghost) -> old GLOBAL node index; cell_parent: new local
    owned cell (mesh cell index) -> old GLOBAL cell index; periodic_factory(V, rve) builds the new
    PeriodicMap (None: pair by coordinates)."""

    rve: object
    node_parent: np.ndarray
    cell_parent: np.ndarray
    periodic_factory: Callable | None = None


def gather_global(comm, values: np.ndarray, global_ids: np.ndarray, n_global: int) -> np.ndarray:
    """Array (n_global, ...) with every rank's owned values at their global indices (all ranks)."""
    values = np.asarray(values)
    out = np.zeros((n_global,) + values.shape[1:], dtype=values.dtype)
    if comm.size == 1:
        out[np.asarray(global_ids, np.int64)] = values
        return out
    out[np.concatenate(comm.allgather(np.asarray(global_ids, np.int64)))] = np.concatenate(comm.allgather(values))
    return out


def take_global(comm, fields: dict, global_ids: np.ndarray, n_global: int, parents: np.ndarray) -> dict:
    """Each per-row array of `fields` (this rank's rows at global_ids) taken at global `parents`."""
    return {k: gather_global(comm, v, global_ids, n_global)[parents] for k, v in fields.items()}
