"""rvehom: numerical homogenisation of protective ceramic composite layers.

Periodic 2D unit cells (gmsh) -> implicit elastic homogenisation (DOLFINx/PETSc) ->
explicit lumped-mass dynamics with Rankine/rotating-crack softening and discrete
fracture -> averaged curves, yield surface, Mohr-Coulomb fit and DIF table. SI units.
"""

__version__ = "0.1.0"


def _import_dolfinx_solver():
    """Import dolfinx_solver first: the wheel requires it before dolfinx/petsc4py."""
    import dolfinx_solver  # noqa: F401


__all__ = ["__version__"]
