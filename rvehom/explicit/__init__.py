"""The explicit (central-difference, lumped-mass) RVE: operators, stable step, energy ledger,
state transfer on remesh, and the integrator that owns the law state and the nodal state.

    from rvehom.explicit import ExplicitRVE, ExplicitOptions, Remesh
    model = ExplicitRVE(rve, materials, StrainPath(theta_deg=0, rate=100), ExplicitOptions())
    hist = model.run(t_end, writer=None, n_output=200)
"""

from .contrib import ForceContributor, StepCallback
from .integrator import ExplicitOptions, ExplicitRVE, History
from .ledger import ENERGY_KEYS
from .transfer import Remesh

__all__ = ["ENERGY_KEYS", "ExplicitOptions", "ExplicitRVE", "ForceContributor", "History", "Remesh",
           "StepCallback"]
