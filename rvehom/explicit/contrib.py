"""The typed protocols of the explicit model's extension points (force contributors, callbacks)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .transfer import Remesh


@runtime_checkable
class ForceContributor(Protocol):
    """Extra nodal forces (e.g. penalty contact between crack faces), with nodal access.

    The model asks for the nodes after `add_force` and after every rebuild (collective), ghosts
    their reduced dofs on this rank where needed, passes the total u, v at just those nodes every
    step and adds the returned forces through its reverse ghost scatter. The model keeps the one
    ledger of the contributors' work (`energies["contact"]`).

    Optional: `compiled_pairs(model) -> (ok, pair contact or None)`, a compiled form of force_at
    that the compiled kernel (rvehom.fused.PairRun) runs instead of calling force_at every step
    (the penalty contact of rvehom.crack.contact has one; ok False: call force_at)."""

    def nodes(self, model) -> np.ndarray:
        """GLOBAL V node indices whose total u, v this rank needs (collective)."""
        ...

    def force_at(self, model, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Forces on the body (k, 2), N/m, at those nodes for their total u (m), v (m/s) (k, 2)."""
        ...

    def omega2_bound(self, model) -> float:
        """Upper bound of the contributor's share of omega_max^2 (1/s^2), added for dt_crit."""
        ...

    def needs_dt_update(self, model) -> bool:
        """True when dt must be recomputed now (collective), e.g. a stiffer contact than reported."""
        ...


class StepCallback(Protocol):
    """Called after every k-th step (`model.add_callback(fn, every=k)`); a Remesh rebuilds the model."""

    def __call__(self, model) -> Remesh | None:
        ...
