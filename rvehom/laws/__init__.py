"""Constitutive laws in the state-update shape: frozen per-cell parameters, an explicit state.

    law = from_materials(materials_by_tag, cell_tag, area)     # CellLaw (frozen parameters)
    state = law.initial_state()                                # LawState (arrays per cell)
    sig, state = law.update(eps, state)                        # pure: the old state is kept
    sig, state = law.update(eps, state, out=buf, inplace=True) # explicit step: no copies

Parameters and state are `take`n by cell index (remesh, redistribution, checkpoints). The
Rankine / rotating-crack tensile law (`tensile.py`) and the optional Mohr-Coulomb compressive
damage (`compressive.py`) are composed by `CellLaw` (`cell_law.py`). SI units.
"""

from .cell_law import CellLaw, band_width, from_materials, law_fields, law_from_fields, principal
from .scatter import local_strength, strength_field, tile_labels
from .crack3d import CellLaw3D, band_width_3d, from_materials_3d
from .state import LawState
from .tensile import LAWS

__all__ = ["CellLaw", "CellLaw3D", "LawState", "band_width_3d", "from_materials_3d", "LAWS", "band_width", "from_materials", "law_fields", "law_from_fields",
           "local_strength", "principal", "strength_field", "tile_labels"]
