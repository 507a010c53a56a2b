"""rvehom: numerical homogenisation of protective ceramic composite layers.

Periodic 2D unit cells (gmsh) -> implicit elastic homogenisation (DOLFINx/PETSc) ->
explicit lumped-mass dynamics with Rankine/rotating-crack softening and discrete
fracture -> averaged curves, yield surface, Mohr-Coulomb fit and DIF table. SI units.
"""

__version__ = "0.1.0"


__all__ = ["__version__"]
