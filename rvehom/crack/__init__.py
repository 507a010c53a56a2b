"""Discrete inter-element fracture with penalty contact on the crack faces (SI units).

One concern per module, imported in this order (no module imports a later one):
`topology` (pure numpy/scipy: facets, periodic classes, facet choice, node duplication,
face pairs) -> `distributed` (DOLFINx/MPI: gather the mesh, rebuild it, node/cell ids,
class-based periodic map) -> `contact` (penalty and search contact, the explicit-model
force contributor fed a `CrackState`) -> `picture` (pyvista picture, crack line series) ->
`hook` (FractureParams, the `model.add_callback` hook returning `explicit.Remesh`).
Nothing is imported here, so `rvehom.crack.topology` loads without DOLFINx.
"""
