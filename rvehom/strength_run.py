"""The value a strength run returns (explicit or static): shared by rvehom.strength and rvehom.static."""

from __future__ import annotations

from dataclasses import dataclass

#: the strain magnitude a strength run ends at when neither --strain-end nor --t-end is given
DEFAULT_STRAIN_END = 2.0e-3


@dataclass
class StrengthRun:
    """A finished run: the model, its history and peak, the fracture hook (or None), the CSV
    columns, the result fields (JSON) and the set-up warnings."""

    model: object            # ExplicitRVE (explicit path) or None (static path)
    hist: object
    peak: dict
    hook: object
    columns: tuple
    result: dict
    warnings: list
