"""The explicit-model callback of discrete fracture: open failed facets, return a Remesh.

`FractureHook` is registered with `model.add_callback(hook, every=params.every)`; its
contact contributor `hook.contact` with `model.add_force`. At each call it asks the model
which cells have failed (`failed_cells`), opens one facet per newly failed cell along its
crack normal (`crack_angles`), re-splits the ORIGINAL mesh with the cumulative set of
opened facets (crack.topology), builds the new distributed mesh (crack.distributed) and
returns the `rvehom.explicit.Remesh` the model rebuilds from; the contact receives the new
`CrackState`. The model recomputes dt after every rebuild: the hook never asks for it.
It reads only what `CrackModel` lists. SI units; 2D energies per unit thickness (J/m).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InputError, check_range
from ..explicit import Remesh
from .contact import ContactModel, ContactParams, CrackContact, CrackState, penalty_energy_gain
from .distributed import (allgather_concat, class_periodic_map, dof_node_ids, gather_cellwise, gather_mesh,
                          gather_nodal, global_lookup, node_ids, p1_space, rebuild_mesh)
from .picture import CrackLineSeries, damage_picture, render_crack_picture
from .topology import Split, build_topology, cell_areas, class_masters, open_failed_cells


@runtime_checkable
class CrackModel(ContactModel, Protocol):
    """What the fracture hook reads of the explicit model, beyond the contact's `ContactModel`."""

    cells: np.ndarray          # mesh cell index of each cell row (owned cells)
    nstep: int                 # steps done
    energies: dict             # the model's energy ledger, J/m (finish_fracture: "contact" work)

    def failed_cells(self, residual: float) -> np.ndarray:
        """Bool mask per cell row: residual tensile strength below residual * f_t."""

    def crack_angles(self) -> np.ndarray:
        """Current crack normal angle per cell row, rad (NaN undamaged)."""

    def damage_field(self) -> np.ndarray:
        """Tensile damage omega per cell row (-)."""


@dataclass(frozen=True)
class FractureParams:
    """Options of the discrete fracture pass (dimensionless unless stated)."""

    every: int = 10                 # check for failed cells every k explicit steps
    residual: float = 1e-3          # a cell has failed when f(kappa) <= residual * f_t
    continue_cos: float = 0.8       # an edge extends a crack when |n.d| >= this
    shadow_cos: float = 0.9         # an aligned crack touching a cell shadows it (no new crack)
    max_per_event: int = 0          # cap of facets opened per event (0: no cap)
    output_every: int = 0           # write the crack line mesh every k steps (0: at events only)
    contact: ContactParams = field(default_factory=ContactParams)   # penalty contact on the faces

    def __post_init__(self):
        check_range("fracture every", self.every, 1, 10 ** 7)
        check_range("fracture residual", self.residual, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("fracture continue_cos", self.continue_cos, 0.0, 1.0)
        check_range("fracture shadow_cos", self.shadow_cos, 0.0, 1.0)
        check_range("fracture max_per_event", self.max_per_event, 0, 10 ** 9)
        check_range("fracture output_every", self.output_every, 0, 10 ** 9)
        if not isinstance(self.contact, ContactParams):
            raise InputError("fracture contact", self.contact, "a rvehom.crack.contact.ContactParams")


def _time() -> float:
    """Wall clock, s."""
    return time.perf_counter()


class FractureHook:
    """`model.add_callback` hook: opens failed facets, returns an explicit.Remesh.

    Also owns the contact contributor (`self.contact`, for `model.add_force`), the crack
    outputs (line mesh series, picture) and the event log with timings.
    """

    def __init__(self, rve, materials, bc: str = "periodic", params: FractureParams | None = None,
                 out_dir=None):
        self.params = params or FractureParams()
        self.bc = bc
        self.periodic = bc == "periodic"
        comm = rve.mesh.comm
        self.comm = comm
        self.rve0 = rve
        self.x0, self.lengths = tuple(rve.x0), tuple(rve.lengths)
        self.g = gather_mesh(rve.mesh, rve.cell_tags)
        self.topo = build_topology(self.g.cells, self.g.coords, self.x0,
                                   self.lengths if self.periodic else None)
        by_tag = dict(materials) if isinstance(materials, Mapping) else materials.by_tag()
        self.E_cell = np.array([by_tag[int(t)].E for t in self.g.tags], dtype=float)
        self.h_cell = np.sqrt(2.0 * cell_areas(self.g.cells, self.g.coords))
        self.opened = np.zeros(0, dtype=np.int64)
        self.split: Split | None = None
        self.cells_cur = self.g.cells
        self.coords_cur = self.g.coords
        self.processed = np.zeros(len(self.g.cells), dtype=bool)
        self.events: list[dict] = []
        self.out_dir = out_dir
        self.series = CrackLineSeries()
        self._rows, self._rows_V = None, None
        self.contact = CrackContact(self.params.contact)

    # ------------------------------------------------------------------ numbering
    @property
    def n_opened(self) -> int:
        """Number of opened facets (a periodic pair counts once)."""
        return int(len(self.opened))

    def _geom_ids(self, mesh) -> np.ndarray:
        """Global node id (crack numbering) of each local geometry node of mesh."""
        return node_ids(mesh, self.g.input_ids if mesh is self.rve0.mesh else None)

    def local_node_ids(self, model: CrackModel) -> np.ndarray:
        """Global node id of each local node (owned + ghost) of model.V."""
        return dof_node_ids(model.V, self._geom_ids(model.V.mesh))

    def _local_cell_ids(self, model: CrackModel) -> np.ndarray:
        """Original cell index of each row of the model's cell arrays (owned cells)."""
        oci = np.asarray(model.mesh.topology.original_cell_index, dtype=np.int64)
        return oci[np.asarray(model.cells)]

    def _cell_rows(self, model: CrackModel) -> np.ndarray:
        """Original cell index per cell row, cached per function space (rebuilt after a Remesh)."""
        if self._rows_V is not model.V:
            self._rows, self._rows_V = self._local_cell_ids(model), model.V
        return self._rows

    # ------------------------------------------------------------------ callback
    def watch(self, model: CrackModel):
        """(residual, skip per cell row) for the explicit model's compiled step loop: __call__
        does something only when a cell row not skipped (not yet processed) has failed, so the
        model may run its check there and call this hook only then (ExplicitRVE._watch); None
        when the hook has other work at its calls (crack line outputs every k steps)."""
        if self.out_dir is not None and self.params.output_every:
            return None
        return self.params.residual, self.processed[self._cell_rows(model)]

    def __call__(self, model: CrackModel) -> Remesh | None:
        """Open the facets of newly failed cells; a Remesh, or None when nothing opens."""
        comm = self.comm
        failed = np.flatnonzero(model.failed_cells(self.params.residual))
        rows = self._cell_rows(model)
        failed = failed[~self.processed[rows[failed]]]            # rows of newly failed cells
        n_new = int(failed.size)
        if (comm.allreduce(n_new) if comm.size > 1 else n_new) == 0:
            self._maybe_output(model)
            return None
        t0 = _time()
        ang = np.asarray(model.crack_angles())[failed]
        cid = allgather_concat(comm, rows[failed])
        ang = allgather_concat(comm, ang)
        o = np.argsort(cid, kind="stable")
        cid, ang = cid[o], ang[o]
        # shadowed cells count as cracked: the discrete crack beside them represents their
        # band (re-examining them later with their rotated direction would chop the band)
        ev = open_failed_cells(self.topo, self.opened, self.processed, cid, ang, self.params.continue_cos,
                               self.params.shadow_cos, self.params.max_per_event)
        if ev is None:
            self._maybe_output(model)
            return None
        f, opened, split = ev
        t1 = _time()
        new_rve = rebuild_mesh(comm, split.cells, split.coords, self.g.tags, self.x0, self.lengths,
                               path=self.rve0.path, sha256=self.rve0.sha256)
        t2 = _time()
        remesh, ids_new = self._remesh(model, split, new_rve)
        t3 = _time()
        self.events.append({"t": float(model.t), "step": int(model.nstep), "new_facets": int(len(f)),
                            "opened_facets": int(len(opened)), "new_nodes": int(split.n_new_nodes),
                            "nodes": int(len(split.coords)), "time_topology": t1 - t0,
                            "time_create_mesh": t2 - t1, "time_maps": t3 - t2})
        self.opened, self.split = opened, split
        self.cells_cur, self.coords_cur = split.cells, split.coords
        self.contact.set_state(CrackState(split, self.topo, self.E_cell, self.h_cell,
                                          self.lengths if self.periodic else None, ids_new))
        return remesh

    def _remesh(self, model: CrackModel, split: Split, new_rve) -> tuple[Remesh, np.ndarray]:
        """The explicit.Remesh for the new mesh (node and cell parents, periodic factory), and
        the crack node id of every local node of the P1 space the model builds on it."""
        comm = self.comm
        # old numbering: crack node id -> old V global node index
        imap = model.V.dofmap.index_map
        n_own = imap.size_local
        ids_old = self.local_node_ids(model)
        glob_old = imap.local_to_global(np.arange(n_own, dtype=np.int32)).astype(np.int64)
        id2glob = global_lookup(comm, len(self.coords_cur), ids_old[:n_own], glob_old)
        # new crack node id -> previous crack node id (the groups only ever refine)
        prev = np.empty(len(split.coords), dtype=np.int64)
        prev[split.cells.ravel()] = self.cells_cur.ravel()
        ids_new = dof_node_ids(p1_space(new_rve.mesh), node_ids(new_rve.mesh))
        node_parent = id2glob[prev[ids_new]]
        # cells: original index -> old global cell index
        tdim = model.mesh.topology.dim
        cim = model.mesh.topology.index_map(tdim)
        nco = cim.size_local
        oci_old = np.asarray(model.mesh.topology.original_cell_index, dtype=np.int64)[:nco]
        o2g = global_lookup(comm, len(split.cells), oci_old, cim.local_range[0] + np.arange(nco, dtype=np.int64))
        ncn = new_rve.mesh.topology.index_map(tdim).size_local
        cell_parent = o2g[np.asarray(new_rve.mesh.topology.original_cell_index, dtype=np.int64)[:ncn]]
        factory = None
        if self.periodic:
            master = class_masters(split.node_class, split.coords, self.x0, self.lengths)

            def factory(V, rve, master=master):
                return class_periodic_map(V, rve, dof_node_ids(V, node_ids(rve.mesh)), master)
        return Remesh(rve=new_rve, node_parent=node_parent, cell_parent=cell_parent,
                      periodic_factory=factory), ids_new

    # ------------------------------------------------------------------ outputs
    def global_displacement(self, model: CrackModel) -> np.ndarray:
        """Total displacement (n_nodes, 2) in the crack numbering, on every rank, m."""
        ids = self.local_node_ids(model)
        n_own = model.V.dofmap.index_map.size_local
        return gather_nodal(self.comm, np.asarray(model.full_displacement()), ids, n_own,
                            len(self.coords_cur))

    def global_cell_values(self, model: CrackModel, values) -> np.ndarray:
        """Per-cell values of the model's rows, gathered by original cell index."""
        return gather_cellwise(self.comm, np.asarray(values), self._local_cell_ids(model),
                               len(self.g.cells))

    def crack_segments(self, u=None) -> np.ndarray:
        """(k, 2, 2) current end points of the opened facets (side 1), m."""
        if self.split is None or len(self.split.pairs) == 0:
            return np.zeros((0, 2, 2))
        p = self.split.pairs
        X = self.coords_cur if u is None else self.coords_cur + u
        return np.stack([X[p.a1], X[p.b1]], axis=1)

    def crack_nodes(self) -> np.ndarray:
        """(k, 2, 2) node ids [[a1, b1], [a2, b2]] of both faces of each opened facet."""
        if self.split is None or len(self.split.pairs) == 0:
            return np.zeros((0, 2, 2), dtype=np.int64)
        p = self.split.pairs
        return np.stack([np.c_[p.a1, p.b1], np.c_[p.a2, p.b2]], axis=1)

    def _maybe_output(self, model: CrackModel, force=False):
        """Write the crack line mesh when an output step (or an event) is due."""
        k = self.params.output_every
        if self.out_dir is None or not (force or (k and model.nstep % k == 0)):
            return
        self.write_cracks(model)

    def write_cracks(self, model: CrackModel, path=None) -> str | None:
        """Opened facets as a VTK line mesh (.vtu) + the cracks.pvd time series in out_dir
        (collective; rank 0 writes and returns the file name)."""
        seg = self.crack_segments(self.global_displacement(model))
        if self.comm.rank != 0:
            return None
        return self.series.write(self.out_dir, model.t, seg, path)

    def picture(self, model: CrackModel, path, scale: float | None = None, title: str | None = None) -> str | None:
        """Off-screen PNG of the deformed cracked cell over its damage field (paper Fig 4)."""
        u = self.global_displacement(model)
        omega = self.global_cell_values(model, model.damage_field())
        if self.comm.rank != 0:
            return None
        return render_crack_picture(path, self.cells_cur, self.coords_cur, u, omega,
                                    self.crack_nodes(), scale=scale, title=title, tags=self.g.tags)

    def summary(self) -> dict:
        """Counts and timings for the result JSON."""
        ev = self.events
        seg = self.crack_segments()
        return {"opened_facets": self.n_opened, "events": len(ev),
                "crack_length": float(np.sum(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1))),
                "nodes_added": int(len(self.coords_cur) - len(self.g.coords)),
                "time_topology": float(sum(e["time_topology"] for e in ev)),
                "time_create_mesh": float(sum(e["time_create_mesh"] for e in ev)),
                "time_maps": float(sum(e["time_maps"] for e in ev)),
                "event_log": ev, "params": dataclasses.asdict(self.params)}


# =========================================================================== run helpers


def make_fracture_hook(params: FractureParams, model, rve, materials, bc: str, out_dir=None) -> FractureHook:
    """Attach the fracture callback and its contact contributor to an explicit model.

    Call before model.run(...); afterwards `finish_fracture(hook, model, picture, result)`.
    out_dir: folder of the crack line series (None: not written)."""
    hook = FractureHook(rve, materials, bc, params, out_dir=out_dir)
    model.add_callback(hook, every=params.every)
    model.add_force(hook.contact)
    return hook


def finish_fracture(hook: FractureHook | None, model, picture: str | None, result: dict | None = None) -> dict:
    """After the run: picture (PNG path or None), last crack line mesh; returns the JSON block
    `fracture` (also put into result). Without a hook only the damage picture is drawn."""
    if hook is None:
        if picture:
            damage_picture(model, picture)
        return {}
    if hook.out_dir is not None:
        hook.write_cracks(model)
    if picture:
        hook.picture(model, picture)
    out = hook.summary()
    contact = hook.contact.energy(model)
    contact["contact_energy_gain"] = penalty_energy_gain(model.energies["contact"], contact)
    out["contact"] = contact
    if result is not None:
        result["fracture"] = out
        result["crack_length"] = out["crack_length"]   # m: sum of the opened facets' lengths (rvehom.fit G_f)
    return out
