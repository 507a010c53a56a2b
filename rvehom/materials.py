"""Materials: Table 1 presets, fracture energy (eq 25), plane-strain Lame constants. SI units.

The ceramic's tensile strength f_t is not in the paper's Table 1. Default 250 MPa: the
homogenised tension cut-off the paper reports is 210-252 MPa (Tables 3-4, quasi-static to
1 s^-1), and 250 MPa sits in the usual 200-300 MPa range of dense structural ceramics
(alumina, silicon nitride). It is an input (`f_t`), not a constant of the code.
The polymer is linear elastic by default (f_t = None), as in the paper.

Optional compressive (Mohr-Coulomb shear) failure, off by default (f_c = None): f_c is
the uniaxial compressive strength (Pa), phi_deg the internal friction angle (deg, default
30: a common value for dense ceramics in Mohr-Coulomb/Drucker-Prager fits and the order of
the paper's homogenised 35.64 deg), G_c the crushing energy (N/m; default
GC_RATIO_DEFAULT x G_f). The paper (section 5.1) estimates the ceramic's compressive
strength at 10 x its tensile strength; that is a suggestion for f_c, not a default (the
law stays off unless f_c is given). See docs/compression.md.

Optional strength scatter, off by default (f_t_weibull_m = None): every tile of a phase (a
connected component of its cells, connected across the periodic sides) gets f_t x X with X
Weibull of modulus f_t_weibull_m scaled to mean 1, drawn from a numpy Generator seeded by
strength_seed (rvehom.laws.scatter, docs/fit.md "Size of the cell for strength").
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, check_range

#: default ceramic tensile strength (Pa); see the module docstring for its source
CERAMIC_FT_DEFAULT = 250e6

#: default crushing energy G_c / G_f when f_c is given and G_c is not (stated choice:
#: quasi-brittle compressive fracture energies are one to two orders of magnitude above G_f;
#: concrete practice uses G_c ~ 50-100 G_f); see docs/compression.md
GC_RATIO_DEFAULT = 100.0

#: default friction angle (deg) of the compressive law
PHI_DEG_DEFAULT = 30.0


@dataclass(frozen=True)
class Material:
    """An isotropic linear elastic phase, optionally brittle (f_t) with K_IC or G_f."""

    name: str
    E: float            # Young's modulus, Pa
    nu: float           # Poisson's ratio, -
    rho: float          # density, kg/m^3
    K_IC: float | None = None   # fracture toughness, Pa*m^0.5
    f_t: float | None = None    # tensile strength, Pa (None: never cracks)
    G_f_given: float | None = None  # fracture energy override, N/m
    f_c: float | None = None    # uniaxial compressive strength, Pa (None: compression never fails)
    phi_deg: float = PHI_DEG_DEFAULT  # Mohr-Coulomb friction angle, deg (used when f_c is given)
    G_c_given: float | None = None  # crushing energy override, N/m (default GC_RATIO_DEFAULT x G_f)
    f_t_weibull_m: float | None = None  # Weibull modulus of the per-tile f_t scatter (None: uniform f_t)
    strength_seed: int = 0          # seed of the per-tile draw (used with f_t_weibull_m)

    def __post_init__(self):
        check_range(f"{self.name}.E", self.E, 0.0, None, lo_open=True)
        check_range(f"{self.name}.nu", self.nu, -1.0, 0.5, lo_open=True, hi_open=True)
        check_range(f"{self.name}.rho", self.rho, 0.0, None, lo_open=True)
        if self.K_IC is not None:
            check_range(f"{self.name}.K_IC", self.K_IC, 0.0, None, lo_open=True)
        if self.f_t is not None:
            check_range(f"{self.name}.f_t", self.f_t, 0.0, None, lo_open=True)
        if self.G_f_given is not None:
            check_range(f"{self.name}.G_f", self.G_f_given, 0.0, None, lo_open=True)
        check_range(f"{self.name}.phi_deg", self.phi_deg, 0.0, 90.0, lo_open=True, hi_open=True)
        if self.G_c_given is not None:
            check_range(f"{self.name}.G_c", self.G_c_given, 0.0, None, lo_open=True)
        if self.f_t_weibull_m is not None:
            check_range(f"{self.name}.f_t_weibull_m", self.f_t_weibull_m, 0.5, 1000.0)
            if self.f_t is None:
                raise InputError(f"{self.name}.f_t_weibull_m", self.f_t_weibull_m, "none for a phase without f_t",
                                 "the scatter multiplies f_t")
        if not isinstance(self.strength_seed, (int, float)) or isinstance(self.strength_seed, bool) \
                or not float(self.strength_seed).is_integer() or not 0 <= self.strength_seed < 2 ** 63:
            raise InputError(f"{self.name}.strength_seed", self.strength_seed, "an integer in [0, 2^63)")
        object.__setattr__(self, "strength_seed", int(self.strength_seed))
        if self.f_c is not None:
            check_range(f"{self.name}.f_c", self.f_c, 0.0, None, lo_open=True)
            if self.f_t is not None and not self.f_c > self.f_t:
                raise InputError(f"{self.name}.f_c", self.f_c, f"> f_t = {self.f_t:g} Pa",
                                 "the compressive strength of a brittle phase exceeds its tensile one")
            if self.G_c is None:
                raise InputError(f"{self.name}.G_c", None, "a crushing energy > 0 N/m",
                                 "give G_c, or G_f / K_IC (then G_c = "
                                 f"{GC_RATIO_DEFAULT:g} x G_f)")

    @property
    def scatter(self) -> bool:
        """True when this phase's f_t scatters per tile (f_t_weibull_m given)."""
        return self.f_t_weibull_m is not None

    @property
    def G_f(self) -> float | None:
        """Fracture energy, N/m: the given one, else plane-strain (1 - nu^2) K_IC^2 / E (eq 25)."""
        if self.G_f_given is not None:
            return self.G_f_given
        if self.K_IC is None:
            return None
        return fracture_energy(self.E, self.nu, self.K_IC)

    @property
    def G_c(self) -> float | None:
        """Crushing energy, N/m: the given one, else GC_RATIO_DEFAULT x G_f (None without either)."""
        if self.G_c_given is not None:
            return self.G_c_given
        g = self.G_f
        return None if g is None else GC_RATIO_DEFAULT * g

    @property
    def compressive(self) -> bool:
        """True when the Mohr-Coulomb compressive failure law is on (f_c given)."""
        return self.f_c is not None

    @property
    def mc_k(self) -> float:
        """Mohr-Coulomb k = (1 + sin phi)/(1 - sin phi), - (eq 19)."""
        sp = math.sin(math.radians(self.phi_deg))
        return (1.0 + sp) / (1.0 - sp)

    def mc_cohesion(self) -> float | None:
        """Cohesion c = f_c (1 - sin phi)/(2 cos phi), Pa, from f_c = 2 c cos phi/(1 - sin phi)."""
        if self.f_c is None:
            return None
        p = math.radians(self.phi_deg)
        return self.f_c * (1.0 - math.sin(p)) / (2.0 * math.cos(p))

    @property
    def lame(self) -> tuple[float, float]:
        """Lame constants (lambda, mu), Pa; the 3D ones, used as such in plane strain."""
        return lame(self.E, self.nu)

    def C_plane_strain(self):
        """3x3 plane-strain stiffness in Voigt [11, 22, 12] with engineering shear, Pa."""
        return plane_strain_C(self.E, self.nu)

    @property
    def wave_speed(self) -> float:
        """P-wave speed sqrt((lambda + 2 mu)/rho), m/s (sets the explicit time step)."""
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu) / self.rho)

    def snapback_size(self) -> float | None:
        """Largest crack-band width without snap-back for linear softening, 2 E G_f / f_t^2, m."""
        if self.f_t is None or self.G_f is None:
            return None
        return 2.0 * self.E * self.G_f / self.f_t ** 2

    def replace(self, **kw) -> "Material":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        """Plain dict with the derived G_f, for result files."""
        d = dataclasses.asdict(self)
        d["G_f"] = self.G_f
        d["G_c"] = self.G_c if self.f_c is not None else None
        if self.f_t_weibull_m is None:       # no scatter: the dict (result files, keys, hashes) as before
            del d["f_t_weibull_m"], d["strength_seed"]
        return d


#: 2D idealisations: plane strain (eps33 = 0, the paper's and the default) or plane stress (sigma33 = 0)
PLANES = ("strain", "stress")


def check_plane(plane: str, name: str = "--plane") -> str:
    """plane, or InputError naming it."""
    if plane not in PLANES:
        raise InputError(name, plane, f"one of {PLANES}")
    return plane


def plane_stress_equivalent(m: Material) -> Material:
    """The phase whose plane-strain law (the package's 2D operators) is m's plane-stress law:
    nu' = nu / (1 + nu), E' = E (1 + 2 nu) / (1 + nu)^2, i.e. mu' = mu and lambda' = lambda* =
    2 lambda mu / (lambda + 2 mu) (the reduced in-plane modulus); so the P-wave speed (stable step),
    the cell law and the elastic operators are those of plane stress. The fracture energy is kept
    as the phase's: the given G_f, else the plane-stress K_IC^2 / E (eq 25 with sigma33 = 0).
    f_t, rho and the compressive parameters are unchanged."""
    G = m.G_f_given if m.G_f_given is not None else (None if m.K_IC is None else m.K_IC ** 2 / m.E)
    return m.replace(E=m.E * (1 + 2 * m.nu) / (1 + m.nu) ** 2, nu=m.nu / (1 + m.nu), G_f_given=G)


def in_plane(materials, plane: str):
    """The phases to hand to the 2D operators for `plane` (a MaterialSet or {tag: Material}): the
    same for plane strain, the plane-stress equivalents (plane_stress_equivalent) for plane stress.
    Plane stress refuses a phase with the compressive law (its out-of-plane stress is plane strain's)."""
    check_plane(plane)
    if plane == "strain":
        return materials
    phases = materials.by_tag() if hasattr(materials, "by_tag") else dict(materials)
    for m in phases.values():
        if m.f_c is not None:
            raise InputError("--plane", plane, "plane strain with a compressive phase (f_c given)",
                             f"{m.name}: the Mohr-Coulomb law uses the plane-strain sigma33 = nu (sigma11 + sigma22)")
    eq = {t: plane_stress_equivalent(m) for t, m in phases.items()}
    return MaterialSet(eq[1], eq[2]) if hasattr(materials, "by_tag") else eq


def E_nu_plane_stress(C) -> tuple[float, float]:
    """In-plane E, nu of a plane-stress 3x3 Voigt C from C11, C12: nu = C12/C11, E = (C11^2 - C12^2)/C11
    (exact for an isotropic or square-symmetric C; the analogue of eqs 14-15)."""
    C11, C12 = float(C[0][0]), float(C[0][1])
    return (C11 ** 2 - C12 ** 2) / C11, C12 / C11


def fracture_energy(E: float, nu: float, K_IC: float) -> float:
    """Plane-strain fracture energy G_f = (1 - nu^2) K_IC^2 / E (eq 25), N/m."""
    return (1.0 - nu ** 2) * K_IC ** 2 / E


def lame(E: float, nu: float) -> tuple[float, float]:
    """Lame constants (lambda, mu) in Pa from E (Pa) and nu."""
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def plane_strain_C(E: float, nu: float):
    """Plane-strain stiffness (eqs 8-9) as 3x3 numpy array, Voigt [11,22,12], eng. shear."""
    import numpy as np
    lam, mu = lame(E, nu)
    return np.array([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, mu]])


def E_nu_from_C(C) -> tuple[float, float]:
    """E*, nu* from the uniaxial-strain case (eqs 14-15): C11, C12 of a 3x3 Voigt C."""
    C11, C12 = float(C[0][0]), float(C[0][1])
    return (C11 + 2 * C12) * (C11 - C12) / (C11 + C12), C12 / (C11 + C12)


def ceramic(**kw) -> Material:
    """Table 1 ceramic: E 304 GPa, nu 0.21, rho 3163 kg/m^3, K_IC 3.5 MPa m^0.5; f_t 250 MPa."""
    base = dict(name="ceramic", E=304e9, nu=0.21, rho=3163.0, K_IC=3.5e6, f_t=CERAMIC_FT_DEFAULT)
    base.update(kw)
    return Material(**base)


def polymer(**kw) -> Material:
    """Table 1 polymer: E 25 GPa, nu 0.16, rho 1783 kg/m^3, K_IC 2.5 MPa m^0.5; linear elastic."""
    base = dict(name="polymer", E=25e9, nu=0.16, rho=1783.0, K_IC=2.5e6, f_t=None)
    base.update(kw)
    return Material(**base)


@dataclass(frozen=True)
class MaterialSet:
    """The two phases of a cell, by the tag contract: 1 ceramic, 2 polymer."""

    ceramic: Material = dataclasses.field(default_factory=ceramic)
    polymer: Material = dataclasses.field(default_factory=polymer)

    def by_tag(self) -> dict[int, Material]:
        """Map physical surface tag -> Material (1 ceramic, 2 polymer)."""
        return {1: self.ceramic, 2: self.polymer}

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        return {"ceramic": self.ceramic.to_dict(), "polymer": self.polymer.to_dict()}


#: the keys of a phase table (TOML) or of the --ceramic-X / --polymer-X options
_FIELDS = {"E", "nu", "rho", "K_IC", "f_t", "G_f", "f_c", "phi_deg", "G_c", "f_t_weibull_m", "strength_seed"}
_RENAME = {"G_f": "G_f_given", "G_c": "G_c_given"}


def _phase_from_dict(base: Material, d: dict, name_of) -> Material:
    """base with the phase table d applied; name_of(key) names a key in messages."""
    unknown = set(d) - _FIELDS
    if unknown:
        raise InputError(name_of(sorted(unknown)[0]), sorted(unknown), f"keys in {sorted(_FIELDS)}")
    for k, v in d.items():
        if isinstance(v, bool) or not (isinstance(v, (int, float)) or v in ("none", "None")):
            raise InputError(name_of(k), v, "a number in SI units (or \"none\" where a value is optional)")
    kw = {_RENAME.get(k, k): (None if v in ("none", "None") else v) for k, v in d.items()}
    if kw.get("phi_deg", 0.0) is None:
        raise InputError(name_of("phi_deg"), None, "an angle in (0, 90) deg")
    if kw.get("strength_seed", 0) is None:
        raise InputError(name_of("strength_seed"), None, "an integer in [0, 2^63)")
    try:
        return base.replace(**kw)
    except InputError as e:          # name the key as the user wrote it
        raise InputError(name_of(e.name.split(".")[-1]), e.value, e.allowed, e.hint) from None


def load_materials(path=None, overrides: dict | None = None,
                   override_name: str = "{phase} overrides {key}") -> MaterialSet:
    """Table 1 defaults, then a materials TOML ([ceramic]/[polymer] tables), then overrides.

    overrides: {"ceramic": {"E": ...}, "polymer": {...}} (e.g. from --ceramic-E); override_name
    formats the name of an override in messages (e.g. "--{phase}-{key}").
    """
    cer, pol = ceramic(), polymer()
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise InputError("--materials", str(path), "an existing TOML file")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise InputError("--materials", str(path), "valid TOML", str(e)) from None
        unknown = set(data) - {"ceramic", "polymer"}
        if unknown or not all(isinstance(data.get(k, {}), dict) for k in ("ceramic", "polymer")):
            raise InputError(f"{path} tables", sorted(data), "[ceramic] and/or [polymer] tables")
        cer = _phase_from_dict(cer, data.get("ceramic", {}), lambda k: f"{path} [ceramic] {k}")
        pol = _phase_from_dict(pol, data.get("polymer", {}), lambda k: f"{path} [polymer] {k}")
    phases = {"ceramic": cer, "polymer": pol}
    for phase, d in (overrides or {}).items():
        if phase not in phases or not isinstance(d, dict):
            raise InputError("material phase", phase, "'ceramic' or 'polymer' with a table of values")
        d = {k: v for k, v in d.items() if v is not None}
        phases[phase] = _phase_from_dict(phases[phase], d,
                                         lambda k, ph=phase: override_name.format(phase=ph, key=k))
    return MaterialSet(phases["ceramic"], phases["polymer"])
