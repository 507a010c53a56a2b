"""rvehom: numerical homogenisation of protective ceramic composite layers.

Periodic 2D unit cells (gmsh) -> implicit elastic homogenisation (DOLFINx/PETSc) ->
explicit lumped-mass dynamics with Rankine/rotating-crack softening and discrete
fracture -> averaged curves, yield surface, Mohr-Coulomb fit and DIF table. SI units.

The Python API, one entry point per stage (docs/api.md walks through them):

    import rvehom
    rve = rvehom.MeshSource(config="rectangular", vf=0.95).load()     # or rvehom.load_mesh("cell.msh")
    el = rvehom.homogenise(rve, rvehom.MaterialSet())                  # C*, E*, nu* (Pa)
    run = rvehom.run_strength(rve, rvehom.MaterialSet(), rvehom.StrengthParams(rate=100), "curve.csv")
    summary = rvehom.run_sweep(rvehom.load_scene("scene.toml"), "out/sweep")
    law = rvehom.analyse_cases(cases)                                  # [(result, curve)] -> law, DIF
    study = rvehom.run_study(rvehom.load_study("study.toml"), "out/study")   # all of it, cached

The names are imported on first use (importing rvehom itself loads neither DOLFINx nor gmsh).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> (module, attribute): the library entry points of each stage
_EXPORTS = {
    # errors
    "InputError": ("rvehom.errors", "InputError"),
    "MeshCheckError": ("rvehom.errors", "MeshCheckError"),
    "SimulationError": ("rvehom.errors", "SimulationError"),
    # materials and loading
    "Material": ("rvehom.materials", "Material"),
    "MaterialSet": ("rvehom.materials", "MaterialSet"),
    "load_materials": ("rvehom.materials", "load_materials"),
    "StrainPath": ("rvehom.loading", "StrainPath"),
    # meshes
    "MeshSource": ("rvehom.source", "MeshSource"),
    "RVEMesh": ("rvehom.mesh", "RVEMesh"),
    "load_mesh": ("rvehom.mesh", "load"),
    "mesh_from_config": ("rvehom.mesh", "from_config"),
    "build_mesh": ("rvehom.geometry", "build"),
    # elastic homogenisation
    "homogenise": ("rvehom.elastic", "homogenise"),
    "ElasticResult": ("rvehom.elastic", "ElasticResult"),
    # field files for ParaView (XDMF + HDF5)
    "write_elastic_fields": ("rvehom.fields", "write_elastic_fields"),
    "read_fields": ("rvehom.fields", "read_fields"),
    # one strength run
    "ExplicitOptions": ("rvehom.explicit", "ExplicitOptions"),
    "FractureParams": ("rvehom.crack.hook", "FractureParams"),
    "ContactParams": ("rvehom.crack.contact", "ContactParams"),
    "StrengthParams": ("rvehom.strength", "StrengthParams"),
    "StrengthRun": ("rvehom.strength", "StrengthRun"),
    "Checkpoint": ("rvehom.strength", "Checkpoint"),
    "run_strength": ("rvehom.strength", "run_strength"),
    # curves
    "CSV_COLUMNS": ("rvehom.averaging", "CSV_COLUMNS"),
    "COLUMN_UNITS": ("rvehom.averaging", "COLUMN_UNITS"),
    "read_curve": ("rvehom.averaging", "read_curve"),
    "plot_curve": ("rvehom.averaging", "plot_curve"),
    # sweep and fit
    "Scene": ("rvehom.sweep", "Scene"),
    "load_scene": ("rvehom.sweep", "load_scene"),
    "parse_scene": ("rvehom.sweep", "parse_scene"),
    "run_sweep": ("rvehom.sweep", "run_sweep"),
    "analyse_cases": ("rvehom.fit", "analyse_cases"),
    # a whole study with cached stages
    "Study": ("rvehom.study", "Study"),
    "load_study": ("rvehom.study", "load_study"),
    "parse_study": ("rvehom.study", "parse_study"),
    "plan_study": ("rvehom.study", "plan_study"),
    "run_study": ("rvehom.study", "run_study"),
    "sweep_cases": ("rvehom.study", "sweep_cases"),
    "ReportStage": ("rvehom.study", "ReportStage"),
    # the paper regenerated (Tables 2-4, Figs 4-7 beside the paper's values)
    "report_scene": ("rvehom.report", "report_scene"),
    "paper_report": ("rvehom.report", "paper_report"),
    # the macro side: a layer of cells, resolved vs homogenised
    "load_layer_scene": ("rvehom.layer", "load_layer_scene"),
    "run_layer_scene": ("rvehom.layer", "run_scene"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    """Import a public name on first use (PEP 562) and keep it in the module namespace."""
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'rvehom' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public names and the module's own attributes."""
    return sorted(set(globals()) | set(__all__))
