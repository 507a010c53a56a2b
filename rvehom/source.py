"""Where a cell comes from: a contract-following .msh file, or a configuration built by gmsh.

One resolver for every command and the sweep: `MeshSource(...).load(comm)` returns the
RVEMesh (a built configuration comes from the mesh cache, rvehom.mesh.from_config).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

from .errors import InputError, check_range
from .geometry import CONFIGS


@dataclass(frozen=True)
class MeshSource:
    """A .msh file, or config + ceramic volume fraction vf (+ h, h_ceramic, side, h_corner in m)."""

    file: str | None = None
    config: str | None = None
    vf: float | None = None
    h: float | None = None
    h_ceramic: float | None = None
    side: float | None = None
    label: str | None = None
    h_corner: float | None = None
    units: str = "m"

    #: length units of a mesh file and their factor to metres
    UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
    #: plausible cell sizes (m): outside, the file is probably in other units
    SIZE_RANGE = (1e-6, 1.0)

    def __post_init__(self):
        if self.units not in self.UNITS:
            raise InputError("--units", self.units, f"one of {sorted(self.UNITS)}")
        if bool(self.file) == bool(self.config):
            raise InputError("mesh source", self.file or self.config,
                             "exactly one of a mesh file (--mesh FILE) or a configuration (--config NAME --vf VF)")
        if self.file:
            p = Path(self.file)
            if p.is_dir():
                raise InputError("--mesh", self.file, "a .msh file, not a directory")
            if not p.is_file():
                raise InputError("--mesh", self.file, "an existing .msh file")
            return
        if self.config not in CONFIGS:
            raise InputError("--config", self.config, "one of " + ", ".join(CONFIGS))
        if self.vf is None:
            raise InputError("--vf", None, "a ceramic volume fraction in (0, 1) with --config")
        check_range("--vf", self.vf, 0.0, 1.0, lo_open=True, hi_open=True)
        for k in ("h", "h_ceramic", "side", "h_corner"):
            v = getattr(self, k)
            if v is not None:
                check_range(f"--{k.replace('_', '-')}", v, 0.0, 1.0, lo_open=True)

    @property
    def name(self) -> str:
        """The label, or the file stem, or config_VF%."""
        if self.label:
            return self.label
        if self.file:
            return Path(self.file).stem
        return f"{self.config}_{round(100 * float(self.vf), 3):g}"

    def geometry_kw(self) -> dict:
        """Keyword arguments of rvehom.mesh.from_config (the sizes that were given)."""
        return {k: getattr(self, k) for k in ("h", "h_ceramic", "side", "h_corner") if getattr(self, k) is not None}

    def load(self, comm=None, cache: bool | None = None):
        """The RVEMesh on comm (COMM_WORLD by default); checked on load, scaled to metres from
        `units`, refused when the cell size is implausible (a file in other units). cache: a file's
        binary copy (rvehom.mesh.load; None: automatic, for large 3D files)."""
        from . import mesh as meshmod
        if not self.file:
            return meshmod.from_config(self.config, self.vf, comm=comm, **self.geometry_kw())
        rve = meshmod.load(self.file, comm=comm, cache=cache)
        f = self.UNITS[self.units]
        if f != 1.0:
            rve.mesh.geometry.x[:] *= f
            rve = dataclasses.replace(rve, x0=tuple(f * v for v in rve.x0), lengths=tuple(f * v for v in rve.lengths),
                                      report={**rve.report, "units": self.units, "scale_to_m": f})
        lo, hi = self.SIZE_RANGE
        size = max(rve.lengths)
        if not lo <= size <= hi:
            raise InputError("--mesh", self.file, f"a cell between {lo:g} m and {hi:g} m (this one: {size:.4g} m)",
                             "a file in other units: give --units mm or --units um")
        return rve

    @staticmethod
    def check_phases(rve, materials, warn: bool = True) -> list[str]:
        """Warnings about a cell whose tag 1 (ceramic) covers less than half the cell while
        being the stiffer phase: the phase tags may be swapped. warn: also issue them as a
        UserWarning (library callers); the commands print the returned lines themselves.
        A cell of exactly half ceramic (a 50 % laminate; its measured vf 1e-16 below 0.5) is not
        flagged."""
        vf = rve.report.get("vf")
        if vf is not None and vf < 0.5 - 1e-9 and materials.ceramic.E > materials.polymer.E:
            msg = (f"tag 1 (ceramic, E {materials.ceramic.E / 1e9:g} GPa) covers only {100 * vf:.1f} % of the "
                   f"cell, the softer tag 2 the rest: are the phase tags of {rve.path} swapped?")
            if warn:
                warnings.warn(msg, stacklevel=2)
            return [msg]
        return []

    def to_dict(self) -> dict:
        """Plain dict for result files and hashes."""
        return asdict(self)

    @classmethod
    def from_table(cls, d: dict, base: Path | str = ".", where: str = "scene mesh") -> "MeshSource":
        """From a scene's [mesh] table (keys file | config, vf, h, h_ceramic, side, h_corner, label); a
        relative file is looked up from the current directory, then from base."""
        if not isinstance(d, dict):
            raise InputError(where, d, "a table with file = ... or config = ..., vf = ...")
        allowed = {"file", "config", "vf", "h", "h_ceramic", "side", "label", "h_corner"}
        bad = set(d) - allowed
        if bad:
            raise InputError(f"{where} keys", sorted(bad), f"a subset of {sorted(allowed)}")
        f = d.get("file")
        if f:
            p = Path(f)
            f = str(p if p.is_absolute() or p.exists() else Path(base) / p)
        try:
            return cls(file=f, config=d.get("config"), vf=d.get("vf"), h=d.get("h"),
                       h_ceramic=d.get("h_ceramic"), side=d.get("side"), h_corner=d.get("h_corner"),
                       label=None if d.get("label") is None else str(d["label"]))
        except InputError as e:          # the scene's key names instead of the CLI options
            key = {"--mesh": "file"}.get(e.name, e.name.lstrip("-").replace("-", "_"))
            raise InputError(f"{where} {key}", e.value, e.allowed, e.hint) from None
