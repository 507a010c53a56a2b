"""Homogenised strength law from RVE peaks: yield surface, Modified Mohr-Coulomb fit, DIF, cards.

Pure numpy/scipy (no DOLFINx), SI units (Pa, s^-1, N/m, m). The stages:

* peaks (sig11, sig22, sig12 per run) -> in-plane principal stresses -> yield-surface points;
* Modified Mohr-Coulomb (eq 19, f = k sigma_1 - sigma_3 - sigma_c with
  k = (1 + sin phi)/(1 - sin phi), sigma_c = 2 c cos phi/(1 - sin phi)) with the Rankine
  tension cut-off (eq 20, sigma_1 - sigma_t = 0), fitted by least squares: the MC line on the
  points it governs, the cut-off on the others; eq 21 and the apex condition checked;
* dilation angle from the inelastic strain increments after the peak (when curves exist);
* homogenised fracture energy from the area of the curve times the cell size;
* dynamic increase factor DIF(rate) = strength(rate)/strength(reference), JH-2 style
  1 + C ln(rate/1 s^-1) and a Malvar-Ross-like bilinear law in log-log;
* material cards: Abaqus keywords and a JSON card (written by rvehom.cards, re-exported here).

Principal ordering (stated choice): the RVE is 2D plane strain and its out-of-plane stress
sigma_33 is not an output of the explicit pass, so by default (`out_of_plane="ignore"`) the
law is fitted in the plane of the paper's 2D surface: sigma_1 = major, sigma_3 = minor
IN-PLANE principal stress. `"zero"` adds sigma_33 = 0 as a third principal value (the
classic plane-stress hexagon); a float nu adds sigma_33 = nu (sigma_a + sigma_b) (elastic
plane strain estimate). Tension is positive throughout.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from .cards import abaqus_card, json_card  # noqa: F401  (fit.abaqus_card / fit.json_card)
from .errors import InputError, check_range

#: default strain-rate normalisation of the JH-2 style law (1/s)
JH2_RATE0 = 1.0
#: the rate key of quasi-static results (`"rate": "static"`, `"method": "static"`)
STATIC = "static"
#: refusal rules of the MC line: at least this many failure points on it, whose directions in
#: the (sigma_1, sigma_3) plane span at least this many degrees (else c, phi are not reported)
MIN_MC_POINTS = 3
MIN_MC_SPAN_DEG = 5.0
#: the paper's Table 4 (rate 1/s: DIF, sigma_t Pa) and its quasi-static sigma_t (Table 3)
PAPER_TABLE4 = {1.0: (1.20, 252.40e6), 10.0: (1.25, 262.93e6), 100.0: (1.35, 283.96e6), 1000.0: (1.70, 357.58e6)}
PAPER_SIGMA_T_STATIC = 210e6


class FitWarning(UserWarning):
    """A fitted law violates a consistency condition (eq 21, apex) or is poorly determined."""


# ---------------------------------------------------------------------------------------
# input validation

def _as_finite(name: str, a, ndim: int = 1) -> np.ndarray:
    """Float array of finite values, else InputError naming the input."""
    try:
        x = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise InputError(name, a, "an array of numbers") from None
    if x.ndim == 0:
        x = x.reshape(1)
    if x.ndim != ndim:
        raise InputError(name, f"shape {x.shape}", f"a {ndim}-d array")
    bad = ~np.isfinite(x)
    if bad.any():
        raise InputError(name, x[bad][0] if x.ndim == 1 else "non-finite entries", "finite numbers")
    return x


def _same_length(**arrays) -> int:
    """Common length of 1-d arrays, else InputError naming them."""
    n = {k: len(v) for k, v in arrays.items()}
    if len(set(n.values())) > 1:
        raise InputError("array lengths", n, "arrays of equal length")
    return next(iter(n.values()))


def check_mc(c: float, phi_deg: float, sigma_t: float | None = None) -> None:
    """Validate MC parameters: c > 0 (Pa), 0 < phi < 90 (deg), sigma_t > 0 (Pa)."""
    check_range("c", c, 0.0, None, lo_open=True)
    check_range("phi_deg", phi_deg, 0.0, 90.0, lo_open=True, hi_open=True)
    if sigma_t is not None:
        check_range("sigma_t", sigma_t, 0.0, None, lo_open=True)


# ---------------------------------------------------------------------------------------
# stresses

def principal_in_plane(s11, s22, s12):
    """In-plane principal stresses (Pa) sigma_a >= sigma_b and the angle of sigma_a from x (rad)."""
    s11, s22, s12 = (_as_finite(n, v) for n, v in (("sig11", s11), ("sig22", s22), ("sig12", s12)))
    _same_length(sig11=s11, sig22=s22, sig12=s12)
    m = 0.5 * (s11 + s22)
    r = np.hypot(0.5 * (s11 - s22), s12)
    ang = 0.5 * np.arctan2(2.0 * s12, s11 - s22)
    return m + r, m - r, ang


def surface_points(s11, s22, s12) -> np.ndarray:
    """Yield-surface points (n, 2) in principal space, axis 1 = the principal direction nearer x (Pa).

    With no shear this is (sig11, sig22) exactly, so the paper's eq 27 paths map to the
    quadrants of the (sigma_1, sigma_2) plane they load.
    """
    a, b, ang = principal_in_plane(s11, s22, s12)
    near_x = np.abs(ang) <= 0.25 * np.pi
    return np.column_stack([np.where(near_x, a, b), np.where(near_x, b, a)])


def major_minor(points, out_of_plane="ignore") -> tuple[np.ndarray, np.ndarray]:
    """(sigma_1, sigma_3) = major and minor principal stress (Pa) of 2D surface points (n, 2).

    out_of_plane: "ignore" (in-plane only, default), "zero" (add sigma_33 = 0) or a Poisson
    ratio nu in (-1, 0.5) (add sigma_33 = nu (sigma_a + sigma_b), elastic plane strain).
    """
    p = _as_finite("points", points, ndim=2)
    if p.shape[1] != 2:
        raise InputError("points", f"shape {p.shape}", "an (n, 2) array of principal stresses")
    hi, lo = p.max(axis=1), p.min(axis=1)
    if isinstance(out_of_plane, str):
        if out_of_plane == "ignore":
            return hi, lo
        if out_of_plane == "zero":
            return np.maximum(hi, 0.0), np.minimum(lo, 0.0)
        raise InputError("out_of_plane", out_of_plane, "'ignore', 'zero' or a Poisson ratio in (-1, 0.5)")
    nu = check_range("out_of_plane", out_of_plane, -1.0, 0.5, lo_open=True, hi_open=True)
    s33 = nu * (hi + lo)
    return np.maximum(hi, s33), np.minimum(lo, s33)


# ---------------------------------------------------------------------------------------
# Modified Mohr-Coulomb

def mc_k_sigma_c(c: float, phi_deg: float) -> tuple[float, float]:
    """k = (1 + sin phi)/(1 - sin phi) and sigma_c = 2 c cos phi/(1 - sin phi) (Pa), eq 19."""
    check_mc(c, phi_deg)
    s, co = math.sin(math.radians(phi_deg)), math.cos(math.radians(phi_deg))
    return (1 + s) / (1 - s), 2 * c * co / (1 - s)


def mc_c_phi(k: float, sigma_c: float) -> tuple[float, float]:
    """Inverse of mc_k_sigma_c: (c in Pa, phi in deg) from k > 1 and sigma_c > 0 (Pa)."""
    check_range("k", k, 1.0, None, lo_open=True)
    check_range("sigma_c", sigma_c, 0.0, None, lo_open=True)
    s = (k - 1.0) / (k + 1.0)
    phi = math.asin(s)
    return sigma_c * (1 - s) / (2 * math.cos(phi)), math.degrees(phi)


def mmc_function(sig1, sig3, c, phi_deg, sigma_t):
    """Modified MC yield function max(k s1 - s3 - s_c, s1 - s_t) (Pa); <= 0 inside."""
    check_mc(c, phi_deg, sigma_t)
    k, sc = mc_k_sigma_c(c, phi_deg)
    s1, s3 = np.asarray(sig1, float), np.asarray(sig3, float)
    return np.maximum(k * s1 - s3 - sc, s1 - sigma_t)


def ray_limits(sig1, sig3, k: float, sigma_c: float, sigma_t: float | None):
    """Scale factors lambda at which the ray t*(sig1, sig3) meets the MC line and the cut-off (inf: never)."""
    s1, s3 = np.asarray(sig1, float), np.asarray(sig3, float)
    g = k * s1 - s3
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_mc = np.where(g > 0, sigma_c / np.where(g > 0, g, 1.0), np.inf)
        if sigma_t is None:
            lam_r = np.full_like(s1, np.inf)
        else:
            lam_r = np.where(s1 > 0, sigma_t / np.where(s1 > 0, s1, 1.0), np.inf)
    return lam_mc, lam_r


def envelope_2d(c: float, phi_deg: float, sigma_t: float | None, out_of_plane="ignore",
                n: int = 721, scale_cap: float | None = None) -> np.ndarray:
    """The Modified MC envelope in the 2D principal plane as a closed polyline (m, 2), Pa.

    Rays from the origin at n angles; on each, the first surface it meets. Rays that never
    meet a surface (e.g. biaxial compression with out_of_plane="ignore": the in-plane MC
    is open there) or meet it beyond scale_cap (Pa, default 3 sigma_c) are NaN, so a plot
    shows a gap there instead of an invented cap.
    """
    k, sc = mc_k_sigma_c(c, phi_deg)
    cap = 3.0 * sc if scale_cap is None else float(scale_cap)
    a = np.linspace(0.0, 2 * np.pi, n)
    d = np.column_stack([np.cos(a), np.sin(a)])
    s1, s3 = major_minor(d, out_of_plane)
    lam_mc, lam_r = ray_limits(s1, s3, k, sc, sigma_t)
    lam = np.minimum(lam_mc, lam_r)
    lam[lam > cap] = np.nan
    return d * lam[:, None]


@dataclass
class MCFit:
    """Fitted Modified MC + cut-off (Pa, deg) with the point assignment and quality measures."""

    c: float | None
    phi_deg: float | None
    sigma_t: float | None
    k: float | None
    sigma_c: float | None
    mc_points: list = field(default_factory=list)        # indices of points on the MC line
    cutoff_points: list = field(default_factory=list)    # indices of points on the cut-off
    rms_mc: float | None = None                           # rms distance to the MC line, Pa
    rms_cutoff: float | None = None                       # rms of sigma_1 - sigma_t, Pa
    iterations: int = 0
    out_of_plane: object = "ignore"
    checks: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    refused: str | None = None                            # why no MC line is reported (refusal rule)
    intervals: dict = field(default_factory=dict)         # {"c"|"phi_deg"|"sigma_t": {value, ci95, se, dof}}

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        return asdict(self)


def fit_line_mc(sig1, sig3) -> tuple[float, float, float]:
    """Least-squares MC line k s1 - s3 = s_c through points (Pa): (k, sigma_c, rms distance in Pa).

    Orthogonal distance in the (sigma_1, sigma_3) plane, k > 1 (phi > 0), sigma_c > 0.
    """
    from scipy.optimize import least_squares
    s1, s3 = _as_finite("sig1", sig1), _as_finite("sig3", sig3)
    _same_length(sig1=s1, sig3=s3)
    if len(s1) < 2:
        raise InputError("MC points", len(s1), "at least 2 points to fit c and phi")
    A = np.column_stack([s1, -np.ones_like(s1)])
    (k0, sc0), *_ = np.linalg.lstsq(A, s3, rcond=None)
    scale = max(float(np.max(np.abs(np.concatenate([s1, s3])))), 1.0)
    k0 = max(float(k0), 1.0 + 1e-3)
    sc0 = max(float(sc0), 1e-3 * scale)

    def res(x):
        k, sc = 1.0 + math.exp(x[0]), x[1] * scale
        return (k * s1 - s3 - sc) / math.sqrt(k * k + 1.0) / scale

    x0 = np.array([math.log(k0 - 1.0), sc0 / scale])
    sol = least_squares(res, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    k, sc = 1.0 + math.exp(sol.x[0]), sol.x[1] * scale
    rms = float(np.sqrt(np.mean(res(sol.x) ** 2)) * scale)
    return k, sc, rms


def check_consistency(c: float, phi_deg: float, sigma_t: float) -> dict:
    """Eq 21 (sigma_t <= c (1 - sin phi)/cos phi), the apex (sigma_t <= c cot phi) and whether the cut-off cuts."""
    check_mc(c, phi_deg, sigma_t)
    p = math.radians(phi_deg)
    k, sc = mc_k_sigma_c(c, phi_deg)
    eq21 = c * (1 - math.sin(p)) / math.cos(p)
    apex = c / math.tan(p)
    mc_tension = sc / k                                    # uniaxial tensile strength of plain MC
    out = {"eq21_bound_Pa": eq21, "eq21_ok": sigma_t <= eq21 * (1 + 1e-12),
           "apex_c_cot_phi_Pa": apex, "apex_ok": sigma_t <= apex * (1 + 1e-12),
           "mc_uniaxial_tension_Pa": mc_tension, "cutoff_active": sigma_t < mc_tension,
           "sigma_c_Pa": sc, "k": k}
    return out


def consistency_warnings(checks: dict, sigma_t: float) -> list[str]:
    """Human-readable warnings for violated eq 21 / apex / inactive cut-off (and warnings.warn them)."""
    msgs = []
    if not checks["eq21_ok"]:
        msgs.append(f"eq 21 violated: sigma_t = {sigma_t / 1e6:.4g} MPa > c (1 - sin phi)/cos phi = "
                    f"{checks['eq21_bound_Pa'] / 1e6:.4g} MPa (a compressive normal stress is then "
                    f"not guaranteed on the shear failure plane)")
    if not checks["apex_ok"]:
        msgs.append(f"tension cut-off sigma_t = {sigma_t / 1e6:.4g} MPa above the MC apex c cot phi = "
                    f"{checks['apex_c_cot_phi_Pa'] / 1e6:.4g} MPa: the cut-off is meaningless there")
    if not checks["cutoff_active"]:
        msgs.append(f"tension cut-off sigma_t = {sigma_t / 1e6:.4g} MPa is above the MC uniaxial tensile "
                    f"strength sigma_c/k = {checks['mc_uniaxial_tension_Pa'] / 1e6:.4g} MPa: it never "
                    f"cuts the MC surface")
    for m in msgs:
        warnings.warn(m, FitWarning, stacklevel=3)
    return msgs


def fit_modified_mc(points, out_of_plane="ignore", assign: str = "active", max_iter: int = 20,
                    warn: bool = True, min_spread_deg: float = MIN_MC_SPAN_DEG,
                    min_points: int = MIN_MC_POINTS) -> MCFit:
    """Fit MC (c, phi) + Rankine cut-off sigma_t to yield-surface points (n, 2) in Pa.

    assign="quadrant": points whose minor principal stress is >= 0 (all tension) go to the
    cut-off, the others to the MC line. assign="active" (default) starts from that and then
    gives each point to the surface its ray from the origin meets first, refitting until the
    assignment is stable (a tensile-compressive point can lie on the cut-off).
    Least squares: orthogonal distance to the MC line in (sigma_1, sigma_3); the cut-off is
    the mean major stress of its points (the least-squares solution of sigma_1 - sigma_t = 0).
    Refusal rule: the MC line needs >= min_points (3) failure points whose (sigma_1, sigma_3)
    directions span at least min_spread_deg (5 deg; mirror-image paths, e.g. theta 135 and
    315, give the same point); else c, phi are None and `refused` says why. Every fitted
    parameter gets a 95 % interval from the least-squares covariance (`intervals`).
    """
    if assign not in ("active", "quadrant"):
        raise InputError("assign", assign, "'active' or 'quadrant'")
    s1, s3 = major_minor(points, out_of_plane)
    n = len(s1)
    if n < 1:
        raise InputError("points", n, "at least one yield-surface point")
    cut = s3 >= 0.0
    notes: list[str] = []
    k = sc = st = None
    rms_mc = rms_cut = None
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007  (it is the iteration count after the loop)
        mc_idx, cut_idx = np.flatnonzero(~cut), np.flatnonzero(cut)
        st = float(np.mean(s1[cut_idx])) if cut_idx.size else None
        rms_cut = float(np.sqrt(np.mean((s1[cut_idx] - st) ** 2))) if cut_idx.size else None
        spread = math.degrees(float(np.ptp(np.arctan2(s3[mc_idx], s1[mc_idx])))) if mc_idx.size else 0.0
        if mc_idx.size >= min_points and spread >= min_spread_deg:
            k, sc, rms_mc = fit_line_mc(s1[mc_idx], s3[mc_idx])
        else:
            k = sc = rms_mc = None
        if assign == "quadrant" or k is None or st is None:
            break
        lam_mc, lam_r = ray_limits(s1, s3, k, sc, st)
        new = lam_r < lam_mc
        if np.array_equal(new, cut) or not new.any():
            break
        mc_new = np.flatnonzero(~new)
        span_new = math.degrees(float(np.ptp(np.arctan2(s3[mc_new], s1[mc_new])))) if mc_new.size else 0.0
        if mc_new.size < min_points or span_new < min_spread_deg:
            # the fitted surfaces put too many points on the cut-off: the rest cannot define the
            # MC line (refused below), the cut-off is refitted on its points
            cut, spread = new, span_new
            k = sc = rms_mc = None
            st = float(np.mean(s1[cut]))
            rms_cut = float(np.sqrt(np.mean((s1[cut] - st) ** 2)))
            break
        cut = new
    refused = None
    if k is None:
        refused = (f"MC line refused: {int((~cut).sum())} failure point(s) off the cut-off, spanning "
                   f"{spread:.2g} deg in (sigma_1, sigma_3) (need >= {min_points} spanning >= {min_spread_deg:g} deg)")
        notes.append(f"c, phi not determinable: {refused}")
    if st is None:
        notes.append("sigma_t not determinable: no point on the tension cut-off")
    c = phi = None
    checks: dict = {}
    if k is not None:
        c, phi = mc_c_phi(k, sc)
        failed_c = -np.min(s3) if np.min(s3) < 0 else 0.0
        if sc > 2.0 * failed_c:
            notes.append(f"sigma_c = {sc / 1e6:.4g} MPa (uniaxial compressive strength of the fitted MC) is an "
                         f"extrapolation: the most compressive fitted point has sigma_3 = {-failed_c / 1e6:.4g} MPa")
        if phi > 85.0:
            msg = (f"phi = {phi:.2f} deg: the MC line is nearly sigma_1 = const, i.e. the points off the "
                   f"cut-off fail in tension too; c and phi are ill-determined (no compressive failure)")
            notes.append(msg)
            if warn:
                warnings.warn(msg, FitWarning, stacklevel=2)
        if st is not None:
            checks = check_consistency(c, phi, st)
            notes += consistency_warnings(checks, st) if warn else []
    intervals = {}
    if c is not None:
        intervals.update(mc_intervals(s1[~cut], s3[~cut], c, phi))
    if st is not None:
        intervals["sigma_t"] = mean_interval(s1[cut])
    return MCFit(c=c, phi_deg=phi, sigma_t=st, k=k, sigma_c=sc,
                 mc_points=np.flatnonzero(~cut).tolist(), cutoff_points=np.flatnonzero(cut).tolist(),
                 rms_mc=rms_mc, rms_cutoff=rms_cut, iterations=it, out_of_plane=out_of_plane,
                 checks=checks, notes=notes, refused=refused, intervals=intervals)


# ---------------------------------------------------------------------------------------
# 95 % intervals (least-squares covariance; see docs/fit.md for why not the bootstrap)

def _t975(dof: int) -> float:
    """Two-sided 95 % Student-t quantile."""
    from scipy.stats import t
    return float(t.ppf(0.975, dof))


def param(value, ci95=None, **extra) -> dict:
    """A fitted parameter as stored in fit.json: {"value": v, "ci95": [lo, hi] or None, ...}."""
    return {"value": None if value is None else float(value),
            "ci95": None if ci95 is None else [float(ci95[0]), float(ci95[1])], **extra}


def mean_interval(x) -> dict:
    """sigma_t = mean of the cut-off points' major stress; t interval (n - 1 dof); None from 1 point."""
    x = np.asarray(x, float)
    n = len(x)
    if n < 2:
        return param(float(np.mean(x)) if n else None, None, se=None, dof=0,
                     note="no interval from a single point")
    se = float(np.std(x, ddof=1) / math.sqrt(n))
    h = _t975(n - 1) * se
    return param(float(np.mean(x)), (np.mean(x) - h, np.mean(x) + h), se=se, dof=n - 1)


def mc_intervals(s1, s3, c: float, phi_deg: float) -> dict:
    """95 % intervals of c (Pa) and phi (deg) of an orthogonal-distance MC line fit.

    Covariance s^2 (J^T J)^-1 with J the Jacobian of the orthogonal residuals
    (k s1 - s3 - sigma_c)/sqrt(k^2 + 1) with respect to (c, phi) at the solution,
    s^2 = RSS/(n - 2); half-width t_{0.975, n-2} x standard error.
    """
    s1, s3 = np.asarray(s1, float), np.asarray(s3, float)
    n = len(s1)

    def res(x):
        k, sc = mc_k_sigma_c(x[0], x[1])
        return (k * s1 - s3 - sc) / math.sqrt(k * k + 1.0)

    x0 = np.array([c, phi_deg])
    h = np.array([1e-6 * c, 1e-6 * max(phi_deg, 1e-3)])
    h[1] = min(h[1], 0.5 * (90.0 - phi_deg), 0.5 * phi_deg)
    J = np.column_stack([(res(x0 + h[i] * np.eye(2)[i]) - res(x0 - h[i] * np.eye(2)[i])) / (2 * h[i])
                         for i in range(2)])
    dof = n - 2
    if dof < 1:
        return {"c": param(c, None, se=None, dof=0), "phi_deg": param(phi_deg, None, se=None, dof=0)}
    s2 = float(np.sum(res(x0) ** 2) / dof)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return {"c": param(c, None, se=None, dof=dof), "phi_deg": param(phi_deg, None, se=None, dof=dof)}
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    t = _t975(dof)
    return {"c": param(c, (c - t * se[0], c + t * se[0]), se=float(se[0]), dof=dof),
            "phi_deg": param(phi_deg, (phi_deg - t * se[1], phi_deg + t * se[1]), se=float(se[1]), dof=dof),
            "corr_c_phi": float(cov[0, 1] / (se[0] * se[1])) if se[0] > 0 and se[1] > 0 else None}


# ---------------------------------------------------------------------------------------
# curves: strength point, elastic part, dilation, fracture energy

def strength_point(curve: dict, direction, min_drop: float = 0.05) -> dict:
    """The row where the specimen fails (its strength), with whether failure was reached.

    Rule (stated choice): if the major in-plane principal stress is tensile somewhere and
    falls by at least min_drop of its maximum after it, the strength point is that
    maximum (the tensile failure of a tension or tension-compression path: on the latter
    the compressive component keeps growing elastically after the crack has formed, so
    the stress along the path would never peak). Otherwise it is the maximum of the stress
    along the path, sig . d (rvehom.averaging.find_peak's measure); `reached` says whether
    the curve fell by min_drop after it (False: the run ended before failure, the point
    is only a lower bound and is not fitted).
    """
    check_range("min_drop", min_drop, 0.0, 1.0, lo_open=True, hi_open=True)
    s12 = curve.get("sig12", np.zeros_like(curve["sig11"]))
    a, b, _ = principal_in_plane(curve["sig11"], curve["sig22"], s12)
    n = len(a)
    if n == 0:
        raise InputError("curve rows", 0, "at least one row")
    ia = int(np.argmax(a))
    tiny = 1e-6 * float(max(np.max(np.abs(a)), np.max(np.abs(b))))   # round-off is not tension
    if a[ia] > tiny and ia < n - 1 and np.min(a[ia:]) <= (1.0 - min_drop) * a[ia]:
        return {"index": ia, "kind": "tension_peak", "reached": True,
                "drop": float(1.0 - a[-1] / a[ia])}
    _, s = path_measures(curve, direction)
    i = int(np.argmax(s))
    drop = float(1.0 - np.min(s[i:]) / s[i]) if s[i] > 0 else 0.0
    return {"index": i, "kind": "path_peak", "reached": bool(s[i] > 0 and drop >= min_drop), "drop": drop}

def path_measures(curve: dict, direction) -> tuple[np.ndarray, np.ndarray]:
    """(strain along the path, stress along the path) per row: eps.d and sig.d, d the unit direction."""
    d = _as_finite("direction", direction)
    nd = np.linalg.norm(d[:2]) or 1.0
    d = d / nd
    e = curve["eps11"] * d[0] + curve["eps22"] * d[1] + 2.0 * curve.get("eps12", 0 * curve["eps11"]) * (d[2] if len(d) > 2 else 0.0)
    s = curve["sig11"] * d[0] + curve["sig22"] * d[1] + curve.get("sig12", 0 * curve["sig11"]) * (d[2] if len(d) > 2 else 0.0)
    return np.asarray(e, float), np.asarray(s, float)


def elastic_from_curves(curves, peaks_index, directions, frac: float = 0.5) -> np.ndarray:
    """In-plane stiffness [[C11, C12], [C12, C22]] (Pa) fitted to the rows before frac x peak of every curve.

    sigma11 = C11 eps11 + C12 eps22, sigma22 = C12 eps11 + C22 eps22 (paths without shear).
    """
    check_range("frac", frac, 0.0, 1.0, lo_open=True)
    rows_A, rows_b = [], []
    for cv, ip, d in zip(curves, peaks_index, directions):
        _, s = path_measures(cv, d)
        if ip is None or s[ip] <= 0:
            continue
        sel = np.flatnonzero((np.arange(len(s)) <= ip) & (s <= frac * s[ip]) & (np.hypot(cv["eps11"], cv["eps22"]) > 0))
        for i in sel:
            e11, e22 = cv["eps11"][i], cv["eps22"][i]
            rows_A += [[e11, e22, 0.0], [0.0, e11, e22]]
            rows_b += [cv["sig11"][i], cv["sig22"][i]]
    if len(rows_b) < 3:
        raise InputError("curves", f"{len(rows_b) // 2} elastic rows", "at least 2 elastic rows in 2 directions")
    A = np.asarray(rows_A)
    if np.linalg.matrix_rank(A) < 3:
        raise InputError("curves", "one loading direction", "curves in at least 2 independent directions to fit C")
    x, *_ = np.linalg.lstsq(A, np.asarray(rows_b), rcond=None)
    return np.array([[x[0], x[1]], [x[1], x[2]]])


def E_nu_from_C2(C2) -> tuple[float, float]:
    """E*, nu* (contract formula with C11, C12) from the in-plane 2x2 stiffness, Pa."""
    C11, C12 = float(C2[0][0]), float(C2[0][1])
    return (C11 + 2 * C12) * (C11 - C12) / (C11 + C12), C12 / (C11 + C12)


def inelastic_strain(curve: dict, C2) -> np.ndarray:
    """Inelastic (plastic + crack) in-plane strain eps - C^-1 sigma per row, (n, 2) [eps11, eps22]."""
    S = np.linalg.inv(np.asarray(C2, float))
    sig = np.column_stack([curve["sig11"], curve["sig22"]])
    eps = np.column_stack([curve["eps11"], curve["eps22"]])
    return eps - sig @ S.T


def dilation_angle(curve: dict, C2, peak_index: int, window: float = 1.0,
                   min_shear: float = 1e-7) -> dict:
    """Dilation angle psi (deg) from the inelastic strain increment after the peak.

    sin psi = d eps_v^p / d gamma_max^p with d eps_v^p = d eps_a + d eps_b, d gamma_max^p =
    d eps_a - d eps_b (principal increments of the in-plane inelastic strain from the peak to
    the end of the window: the path strain grows to (1 + window) x its peak value, or the
    last row). For the MC potential g = k_psi sigma_1 - sigma_3 this ratio is exactly sin psi.
    Returns {"psi_deg": value or None, "reason": ...}.
    """
    check_range("window", window, 0.0, None, lo_open=True)
    n = len(curve["sig11"])
    if peak_index is None or peak_index >= n - 1:
        return {"psi_deg": None, "reason": "no rows after the peak"}
    ep = inelastic_strain(curve, C2)
    mag = np.hypot(curve["eps11"], curve["eps22"])
    after = np.flatnonzero(np.arange(n) > peak_index)
    within = after[mag[after] <= (1.0 + window) * mag[peak_index]]
    j = int(within[-1]) if within.size else int(after[0])
    d = ep[j] - ep[peak_index]
    a, b = max(d[0], d[1]), min(d[0], d[1])      # no shear on these paths: principal = components
    if a - b < min_shear:
        return {"psi_deg": None, "reason": f"inelastic shear increment {a - b:.3g} below {min_shear:g}"}
    s = float(np.clip((a + b) / (a - b), -1.0, 1.0))
    return {"psi_deg": math.degrees(math.asin(s)), "reason": "ok", "d_eps_v": float(a + b),
            "d_gamma": float(a - b), "rows": [int(peak_index), j]}


def fracture_energy_from_curve(eps_path, s_path, cell_size: float, complete_drop: float = 0.9) -> dict:
    """Homogenised G_f (N/m) = L [int_0^e_end s de - s_end^2 / (2 M)], L the cell size (m).

    s, e: stress (Pa) and strain along the loading path; M = s_peak/e_peak (secant at the
    peak). The bracket is the work per unit volume that elastic unloading from the last
    row would not give back (the area between the curve and the unloading line); for a
    curve that softens to zero it is the whole area under the curve. Multiplying by the
    cell size turns energy per volume into energy per crack area for one crack across the
    cell (crack band of width L). A run that ends before the stress fell by complete_drop
    gives a lower bound (`complete: False`).
    """
    e, s = _as_finite("eps_path", eps_path), _as_finite("s_path", s_path)
    _same_length(eps_path=e, s_path=s)
    L = check_range("cell_size", cell_size, 0.0, None, lo_open=True)
    if len(e) < 3:
        raise InputError("curve rows", len(e), "at least 3 rows")
    ip = int(np.argmax(s))
    if s[ip] <= 0 or e[ip] <= 0:
        return {"G_f": None, "reason": "no positive peak"}
    M = s[ip] / e[ip]
    w = float(np.sum(0.5 * (s[1:] + s[:-1]) * np.diff(e)))
    w -= 0.5 * s[-1] ** 2 / M
    drop = 1.0 - s[-1] / s[ip]
    return {"G_f": L * w, "complete": bool(drop >= complete_drop), "post_peak_drop": float(drop),
            "cell_size": L, "secant_modulus": float(M), "work_density": w, "reason": "ok"}


# ---------------------------------------------------------------------------------------
# dynamic increase factor

def dif_values(rates, strengths, reference_rate: float | None = None,
               reference_strength: float | None = None) -> tuple[np.ndarray, float, float]:
    """DIF = strength/strength(reference) per rate; (dif, reference rate, reference strength).

    Reference: the given strength (e.g. a quasi-static value), else the strength at
    reference_rate, else at the lowest rate.
    """
    r, s = _as_finite("rates", rates), _as_finite("strengths", strengths)
    _same_length(rates=r, strengths=s)
    if (r <= 0).any():
        raise InputError("rates", r[r <= 0][0], "strain rates > 0 (1/s)")
    if (s <= 0).any():
        raise InputError("strengths", s[s <= 0][0], "strengths > 0 (Pa)")
    if reference_strength is not None:
        ref_s = check_range("reference_strength", reference_strength, 0.0, None, lo_open=True)
        ref_r = float("nan") if reference_rate is None else float(reference_rate)
    else:
        ref_r = float(np.min(r)) if reference_rate is None else check_range(
            "reference_rate", reference_rate, 0.0, None, lo_open=True)
        hit = np.flatnonzero(np.isclose(r, ref_r, rtol=1e-9))
        if not hit.size:
            raise InputError("reference_rate", reference_rate, f"one of the rates {sorted(set(r.tolist()))}")
        ref_s = float(np.mean(s[hit]))
    return s / ref_s, ref_r, ref_s


def fit_jh2(rates, dif, rate0: float = JH2_RATE0) -> dict:
    """JH-2 style DIF = 1 + C ln(rate/rate0), C by least squares; rate0 in 1/s (default 1)."""
    r, d = _as_finite("rates", rates), _as_finite("dif", dif)
    _same_length(rates=r, dif=d)
    check_range("rate0", rate0, 0.0, None, lo_open=True)
    if (r <= 0).any():
        raise InputError("rates", r[r <= 0][0], "strain rates > 0 (1/s)")
    x = np.log(r / rate0)
    if not np.any(x != 0):
        return {"C": None, "rate0": rate0, "rms": None, "reason": "all rates equal rate0"}
    C = float(np.dot(x, d - 1.0) / np.dot(x, x))
    rms = float(np.sqrt(np.mean((1.0 + C * x - d) ** 2)))
    return {"C": C, "rate0": rate0, "rms": rms, "reason": "ok"}


def jh2(rate, C: float, rate0: float = JH2_RATE0):
    """JH-2 style DIF 1 + C ln(rate/rate0)."""
    return 1.0 + C * np.log(np.asarray(rate, float) / rate0)


def bilinear_loglog(rate, log_dif_t: float, slope_lo: float, slope_hi: float, rate_t: float):
    """Malvar-Ross-like law: log10 DIF piecewise linear in log10 rate, continuous at rate_t."""
    x = np.log10(np.asarray(rate, float)) - math.log10(rate_t)
    return 10.0 ** (log_dif_t + np.where(x <= 0, slope_lo, slope_hi) * x)


def fit_bilinear_loglog(rates, dif, n_grid: int = 401) -> dict:
    """Fit the Malvar-Ross-like bilinear log-log DIF law; transition rate by a grid scan.

    >= 4 distinct rates: free transition inside the rate range (linear least squares for the
    other three parameters at each candidate); 3: transition at the middle rate;
    2: one power law; fewer: not determinable.
    """
    r, d = _as_finite("rates", rates), _as_finite("dif", dif)
    _same_length(rates=r, dif=d)
    if (r <= 0).any() or (d <= 0).any():
        raise InputError("rates/dif", "non-positive entries", "rates > 0 and DIF > 0")
    x, y = np.log10(r), np.log10(d)
    ux = np.unique(x)
    if ux.size < 2:
        return {"law": None, "reason": "fewer than 2 distinct rates"}
    if ux.size == 2:
        b, a = np.polyfit(x, y, 1)
        xt = float(np.mean(ux))
        return {"law": "power", "rate_t": 10 ** xt, "log_dif_t": float(a + b * xt), "slope_lo": float(b),
                "slope_hi": float(b), "rms_log": float(np.sqrt(np.mean((a + b * x - y) ** 2))), "reason": "ok"}
    cands = [ux[1]] if ux.size == 3 else np.linspace(ux[1], ux[-2], n_grid)
    best = None
    for xt in cands:
        t = x - xt
        A = np.column_stack([np.ones_like(t), np.minimum(t, 0.0), np.maximum(t, 0.0)])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        rms = float(np.sqrt(np.mean((A @ coef - y) ** 2)))
        if best is None or rms < best[0] - 1e-15:
            best = (rms, float(xt), coef)
    rms, xt, (a, b1, b2) = best
    return {"law": "bilinear", "rate_t": 10 ** xt, "log_dif_t": float(a), "slope_lo": float(b1),
            "slope_hi": float(b2), "rms_log": rms, "reason": "ok"}


def dif_table(rates, strengths, reference_rate=None, reference_strength=None, rate0=JH2_RATE0) -> dict:
    """The paper's Table 4 shape: per rate DIF and strength, plus the JH-2 and bilinear fits."""
    r = _as_finite("rates", rates)
    s = _as_finite("strengths", strengths)
    dif, ref_r, ref_s = dif_values(r, s, reference_rate, reference_strength)
    jh = fit_jh2(r, dif, rate0)
    bl = fit_bilinear_loglog(r, dif)
    order = np.argsort(r)
    rows = []
    for i in order:
        row = {"rate": float(r[i]), "dif": float(dif[i]), "strength": float(s[i])}
        if jh["C"] is not None:
            row["dif_jh2"] = float(jh2(r[i], jh["C"], rate0))
        if bl["law"] is not None:
            row["dif_bilinear"] = float(bilinear_loglog(r[i], bl["log_dif_t"], bl["slope_lo"], bl["slope_hi"], bl["rate_t"]))
        rows.append(row)
    return {"rows": rows, "reference_rate": ref_r, "reference_strength": ref_s, "jh2": jh, "bilinear": bl}


def _rate_text(rate) -> str:
    """A rate key as text: 'static' (or another word, e.g. 'given') or the number (1/s) in %g."""
    if isinstance(rate, str):
        return STATIC if is_static(rate) else rate
    return f"{float(rate):g}"


def dif_markdown(table: dict, strength_name: str = "sigma_t") -> str:
    """Markdown table like the paper's Table 4: rate, DIF, strength (MPa) with its 95 % interval,
    the fitted DIFs, the validity flags, the mesh spread and the paper's values in both
    normalisations (relative to its quasi-static 210 MPa and to its 1 1/s row)."""
    head = (f"| rate (1/s) | DIF | {strength_name} (MPa) | 95 % interval (MPa) | DIF JH-2 | DIF bilinear | "
            "RVE valid | peaks found | mesh spread | paper DIF (ref static) | paper DIF (ref 1 1/s) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")

    def f(v, fmt=".3f"):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:{fmt}}"

    lines = []
    for r in table["rows"]:
        ci = r.get("strength_ci95")
        ci_t = "-" if not ci else f"{ci[0] / 1e6:.1f} - {ci[1] / 1e6:.1f}"
        val = r.get("rve_valid")
        val_t = "-" if val is None else ("yes" if val else f"NO ({r.get('n_rve_invalid', '?')} pts)")
        pk = r.get("peak_found")
        mc = r.get("mesh_convergence")
        lines.append(f"| {_rate_text(r['rate'])} | {f(r['dif'])} | {r['strength'] / 1e6:.2f} | {ci_t} | "
                     f"{f(r.get('dif_jh2'))} | {f(r.get('dif_bilinear'))} | {val_t} | "
                     f"{'-' if pk is None else ('yes' if pk else 'NO')} | "
                     f"{'-' if not mc else f(100 * mc['spread'], '.1f') + ' %'} | "
                     f"{f(r.get('paper_dif'), '.2f')} | {f(r.get('paper_dif_rel_1'), '.2f')} |")
    jh, bl = table["jh2"], table["bilinear"]
    ref = table["reference_rate"]
    foot = [(f"\nReference: {table['reference_strength'] / 1e6:.2f} MPa at rate {_rate_text(ref)}"
             f"{'' if isinstance(ref, str) else ' 1/s'} ({table.get('reference_note', '')}).")]
    if jh.get("C") is not None:
        ci = jh.get("C_ci95")
        foot.append(f"JH-2 style: DIF = 1 + {jh['C']:.4g} ln(rate / {jh['rate0']:g} 1/s)"
                    f"{'' if not ci else f' (C 95 % interval {ci[0]:.3g} - {ci[1]:.3g})'}, rms {jh['rms']:.3g}.")
    if bl.get("law") is not None:
        foot.append(f"Bilinear log-log ({bl['law']}): log10 DIF = {bl['log_dif_t']:.4g} + "
                    f"({bl['slope_lo']:.4g} below, {bl['slope_hi']:.4g} above) x log10(rate / {bl['rate_t']:.4g} 1/s), "
                    f"rms(log10) {bl['rms_log']:.3g}.")
    foot.append("RVE valid: every fitted point of the rate passes rve_validity (t_peak >= 8 transit times, "
                "K_fluct <= 5 % of the internal energy); NO: the strength is a structural response of one cell.")
    foot.append(f"Paper Table 4: DIF relative to its quasi-static sigma_t {PAPER_SIGMA_T_STATIC / 1e6:g} MPa, "
                "and the same rows relative to its 1 1/s row.")
    return head + "\n".join(lines) + "\n" + "\n".join(foot) + "\n"


def dif_csv(table: dict) -> str:
    """CSV text of the DIF table (SI units; empty cells where a value does not exist)."""
    cols = ["rate", "dif", "strength", "strength_ci95_lo", "strength_ci95_hi", "dif_jh2", "dif_bilinear",
            "rve_valid", "peak_found", "mesh_spread", "paper_dif", "paper_dif_rel_1"]
    out = [",".join(cols)]
    for r in table["rows"]:
        ci = r.get("strength_ci95") or (None, None)
        mc = r.get("mesh_convergence") or {}
        vals = {**r, "strength_ci95_lo": ci[0], "strength_ci95_hi": ci[1], "mesh_spread": mc.get("spread")}
        cells = []
        for c in cols:
            v = vals.get(c)
            if c == "rate":
                cells.append(_rate_text(v))
            elif v is None:
                cells.append("")
            elif isinstance(v, bool):
                cells.append("1" if v else "0")
            else:
                cells.append(repr(float(v)))
        out.append(",".join(cells))
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------
# rates: numbers (1/s) and the quasi-static key "static"

def is_static(rate) -> bool:
    """Whether a result's rate is the quasi-static key."""
    return isinstance(rate, str) and rate.strip().lower() == STATIC


def rate_value(rate):
    """A result's rate: 'static' or a float > 0 (1/s), else InputError."""
    if is_static(rate):
        return STATIC
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise InputError("rate", rate, "a strain rate > 0 (1/s) or 'static'") from None
    return check_range("rate", r, 0.0, None, lo_open=True)


def rate_key(rate) -> str:
    """The key of a rate in fit.json: 'static' or '%g' of the number."""
    return _rate_text(rate_value(rate))


def _rate_order(rate):
    return (0, 0.0) if is_static(rate) else (1, float(rate))


def _same_rate(a, b) -> bool:
    if is_static(a) or is_static(b):
        return is_static(a) and is_static(b)
    return math.isclose(float(a), float(b), rel_tol=1e-9)


# ---------------------------------------------------------------------------------------
# a whole sweep: cases (result dicts with their curves) -> law, DIF, card properties

def _cell_size(res: dict) -> float:
    """Cell size L = sqrt(a b) (m) of a case result."""
    a, b = res.get("cell_lengths") or (0.0204, 0.0204)
    return math.sqrt(a * b)


def case_validity(res: dict) -> dict:
    """The validity flags of a case: peak_found (None: not recorded), rve_valid (None: not
    applicable, e.g. a static result, or not recorded), the ratio t_peak / t_transit."""
    rv = res.get("rve_validity")
    static = is_static(res.get("rate")) or res.get("method") == "static"
    if static:
        valid, ratio, note = None, None, "quasi-static: no inertia, rve_validity not applicable"
    elif isinstance(rv, dict) and "verdict" in rv:
        valid, ratio, note = rv["verdict"] == "valid", rv.get("ratio"), None
    else:
        valid, ratio, note = None, None, "no rve_validity block in the result (older result)"
    pf = res.get("peak_found")
    return {"peak_found": None if pf is None else bool(pf), "rve_valid": valid, "transit_ratio": ratio,
            "validity_note": note}


def case_points(cases: list, min_drop: float = 0.05) -> list[dict]:
    """Strength point of each case: {case, theta, rate, index, kind, reached, sig11, sig22, sig12,
    point, peak_found, rve_valid, transit_ratio}."""
    out = []
    for res, cv in cases:
        sp = strength_point(cv, res["direction"], min_drop)
        i = sp["index"]
        s = {k: float(cv[k][i]) if k in cv else 0.0 for k in ("sig11", "sig22", "sig12", "eps11", "eps22")}
        p = surface_points([s["sig11"]], [s["sig22"]], [s["sig12"]])[0]
        out.append({"case": res["case"], "theta_deg": res["theta_deg"], "rate": rate_value(res["rate"]),
                    "method": res.get("method", "explicit"), **sp, **s, "point": p.tolist(), **case_validity(res)})
    return out


def _use_point(p: dict, invalid: str) -> str | None:
    """Why a point is excluded from the fit (None: it is fitted)."""
    if not p["reached"]:
        return "censored: the curve did not fall after its peak (a lower bound, not a failure)"
    if p["peak_found"] is False:
        return "peak_found false: the run ended at or near its peak"
    if p["rve_valid"] is False and invalid == "exclude":
        ratio = "?" if p["transit_ratio"] is None else f"{p['transit_ratio']:.3g}"
        return f"rve_validity failed (t_peak / t_transit {ratio}: needs >= 8 and a kinetic share <= 5 %)"
    return None


def _fit_params(fd: dict, psi: dict | None = None) -> dict:
    """{c, phi_deg, sigma_t[, psi_deg]} as {value, ci95} objects from an MCFit dict."""
    iv = fd.get("intervals") or {}
    out = {}
    for k in ("c", "phi_deg", "sigma_t"):
        out[k] = iv.get(k) or param(fd.get(k), None, note="not determined" if fd.get(k) is None else None)
    if psi is not None:
        out["psi_deg"] = psi
    return out


def _fit_rate(P: np.ndarray, names: list, out_of_plane) -> tuple[dict, list]:
    """One MC + cut-off fit of points P (rows named by names); (fit dict, warnings)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitWarning)
        f = fit_modified_mc(P, out_of_plane=out_of_plane)
    d = f.to_dict()
    d["mc_points"] = [names[j] for j in f.mc_points]
    d["cutoff_points"] = [names[j] for j in f.cutoff_points]
    d["parameters"] = _fit_params(d)
    return d, [str(w.message) for w in caught]


def _psi_param(values: list) -> dict:
    """psi: the median of the per-case dilation angles; ci95 the t interval of their mean (n >= 2)."""
    if not values:
        return param(None, None, note="not determinable")
    v = np.asarray(values, float)
    if len(v) < 2:
        return param(float(np.median(v)), None, n=1, note="one case: no interval")
    h = _t975(len(v) - 1) * float(np.std(v, ddof=1)) / math.sqrt(len(v))
    return param(float(np.median(v)), (float(np.mean(v)) - h, float(np.mean(v)) + h), n=len(v),
                 note="value: median of the per-case psi; ci95: t interval of their mean")


def implicit_elastic(cases: list) -> dict | None:
    """The implicit C* of the group's mesh (the `elastic` block every strength result carries):
    {C (Voigt 3x3, Pa), C2, E, nu, source, cases}, or None when no result has one."""
    blocks = [(res["case"], res["elastic"]) for res, _ in cases if isinstance(res.get("elastic"), dict)
              and res["elastic"].get("C_Pa") is not None]
    if not blocks:
        return None
    C = np.asarray(blocks[0][1]["C_Pa"], float)
    spread = max(float(np.max(np.abs(np.asarray(b["C_Pa"], float) - C))) for _, b in blocks) / float(np.max(np.abs(C)))
    C2 = C[:2, :2]
    E, nu = E_nu_from_C2(C2)
    return {"C": C.tolist(), "C2": C2.tolist(), "E": E, "nu": nu,
            "E_star_Pa": blocks[0][1].get("E_star_Pa"), "nu_star": blocks[0][1].get("nu_star"),
            "source": "implicit homogenisation of the same mesh (the `elastic` block of the case results)",
            "cases": len(blocks), "max_rel_difference_between_cases": spread}


def _fracture_energy(ref_cases: list, cutoff: list) -> dict:
    """Homogenised G_f on the cut-off cases of the reference rate: dissipated energy per unit
    measured crack length (`crack_length`, m) when the result has it, else per cell side L."""
    gfs = {}
    for res, cv in ref_cases:
        if res["case"] not in cutoff:
            continue
        e, s = path_measures(cv, res["direction"])
        g = fracture_energy_from_curve(e, s, _cell_size(res))
        if res.get("dissipated_end") is not None:   # dissipated energy (J/m per unit thickness)
            D = float(res["dissipated_end"])
            g["G_f_dissipated"] = D / _cell_size(res)
            cl = res.get("crack_length")
            if cl is not None and float(cl) > 0:
                g["G_f_per_crack_length"] = D / float(cl)
                g["crack_length"] = float(cl)
        gfs[res["case"]] = g

    def _mean(key, done):
        v = [g[key] for g in gfs.values() if g.get(key) is not None and g.get("G_f") is not None
             and g["complete"] == done]
        return float(np.mean(v)) if v else None

    done = True
    if _mean("G_f", True) is None:
        done = False
    G_curve, G_side, G_crack = _mean("G_f", done), _mean("G_f_dissipated", done), _mean("G_f_per_crack_length", done)
    basis = ("mean over tension cases softened to < 10 % of their peak" if done
             else "LOWER BOUND: mean over tension cases that ended before full softening")
    if G_crack is not None:
        G, per = G_crack, "dissipated energy / measured crack length (crack_length of the result)"
    elif G_side is not None:
        G, per = G_side, ("dissipated energy / cell side L = sqrt(a b) (NOTE: no measured crack length in the "
                          "results; one straight crack across the cell assumed)")
    else:
        G, per = G_curve, "curve area x L (no dissipated energy in the results)"
    return {"G_f": G, "G_f_curve": G_curve, "G_f_dissipated": G_side, "G_f_per_crack_length": G_crack,
            "basis": "not determinable: no tension case" if G is None else f"{basis}; {per}",
            "localisation_note": "G_f is taken at the end of the run, after localisation: the cell is then one "
                                 "crack, not an RVE; it is the energy of that crack per unit length",
            "formula_curve": "G_f = L [int_0^e_end s de - s_end^2/(2 s_peak/e_peak)], L = sqrt(a b)",
            "formula_dissipated": "G_f = D_end / l_crack (D_end: dissipated energy, J/m; l_crack the measured "
                                  "crack length, else the cell side L)",
            "cases": gfs}


def _linear_law(x, y, se=None) -> dict | None:
    """y = a + b x by (weighted) least squares with 95 % intervals; None below 2 points.

    With per-point standard errors se: weights 1/se^2, covariance (A^T W A)^-1 scaled by the
    reduced chi^2 when it exceeds 1 (normal quantile when not scaled, else t); without: the
    residual variance (needs >= 3 points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    if n < 2 or np.ptp(x) == 0:
        return None
    A = np.column_stack([np.ones(n), x])
    dof = n - 2
    if se is not None and all(s is not None and s > 0 for s in se):
        w = 1.0 / np.asarray(se, float) ** 2
        cov = np.linalg.inv(A.T @ (A * w[:, None]))
        coef = cov @ (A.T @ (w * y))
        chi2 = float(np.sum(w * (A @ coef - y) ** 2))
        q = 1.959963984540054
        if dof > 0 and chi2 / dof > 1.0:
            cov, q = cov * chi2 / dof, _t975(dof)
        method = "weighted by the per-rate standard errors"
    else:
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        if dof < 1:
            return {"a": param(coef[0]), "b": param(coef[1]), "dof": 0, "method": "exact through 2 points: no interval"}
        cov = np.linalg.inv(A.T @ A) * float(np.sum((A @ coef - y) ** 2)) / dof
        q = _t975(dof)
        method = "unweighted, residual variance"
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {"a": param(coef[0], (coef[0] - q * sd[0], coef[0] + q * sd[0]), se=float(sd[0])),
            "b": param(coef[1], (coef[1] - q * sd[1], coef[1] + q * sd[1]), se=float(sd[1])),
            "cov_ab": float(cov[0, 1]), "quantile": float(q), "dof": dof, "method": method}


def rate_laws(per_rate: dict, rate0: float = JH2_RATE0) -> dict:
    """Fitted rate laws p(rate) = a + b ln(rate / rate0) of c, phi, sigma_t (and C = b / a, the
    JH-2 style coefficient) over the numeric rates where p is determined, 95 % intervals."""
    out = {"form": "p(rate) = a + b ln(rate / rate0); C = b / a (JH-2 style p = a (1 + C ln(rate/rate0)))",
           "rate0": rate0, "note": "static results are not in these laws (ln 0); see the dif block"}
    for k in ("c", "phi_deg", "sigma_t"):
        pts = [(float(e["rate"]), e["parameters"][k]) for e in per_rate.values()
               if not is_static(e["rate"]) and e.get("parameters") and e["parameters"][k]["value"] is not None]
        law = _linear_law([math.log(r / rate0) for r, _ in pts], [p["value"] for _, p in pts],
                          [p.get("se") for _, p in pts]) if pts else None
        if law is None:
            out[k] = {"law": None, "rates": [r for r, _ in pts], "reason": "fewer than 2 rates with a value"}
            continue
        a, b = law["a"], law["b"]
        C = b["value"] / a["value"] if a["value"] else None
        ci = None
        if C is not None and a.get("se") is not None and b.get("se") is not None:
            av, bv = a["value"], b["value"]
            var = (b["se"] / av) ** 2 + (bv * a["se"] / av ** 2) ** 2 - 2 * bv / av ** 3 * law["cov_ab"]
            hw = law["quantile"] * math.sqrt(max(var, 0.0))
            ci = (C - hw, C + hw)
        out[k] = {"law": law, "a": a, "b": b, "C": param(C, ci, note="delta method with the (a, b) covariance"),
                  "rates": [r for r, _ in pts]}
    return out


def _dif_block(per_rate: dict, ref_key: str, rate0: float, ref_note: str, reference_strength=None) -> dict | None:
    """The DIF table of sigma_t: reference the static strength when present (DIF(static) = 1 by
    construction), else the given reference rate; validity flags; the paper's Table 4 beside it."""
    have = {k: e for k, e in per_rate.items() if e.get("parameters") and e["parameters"]["sigma_t"]["value"]}
    if reference_strength is not None:
        ref_s, ref_r = float(reference_strength), "given"
        ref_note = "--reference-sigma-t given"
    elif ref_key in have:
        ref_s, ref_r = have[ref_key]["parameters"]["sigma_t"]["value"], per_rate[ref_key]["rate"]
    else:
        return None
    num = [(float(e["rate"]), e) for e in have.values() if not is_static(e["rate"])]
    if len(have) < 2 and reference_strength is None:
        return None
    rows = []
    one = next((e["parameters"]["sigma_t"]["value"] for r, e in num if math.isclose(r, 1.0)), None)
    for k in sorted(have, key=lambda k: _rate_order(have[k]["rate"])):
        e = have[k]
        st = e["parameters"]["sigma_t"]
        val = e.get("validity", {})
        rv = val.get("rve_valid")
        row = {"rate": e["rate"], "dif": st["value"] / ref_s, "strength": st["value"], "strength_ci95": st["ci95"],
               "rve_valid": rv, "n_rve_invalid": val.get("n_rve_invalid"),
               "rve_validity": {"verdict": "not applicable (static)" if is_static(e["rate"]) else
                                "not recorded" if rv is None else "valid" if rv else
                                f"not valid ({val.get('n_rve_invalid')} of {len(e['cases'])} points)", "valid": rv},
               "peak_found": val.get("peak_found"), "n_points": len(e["cases"])}
        if one is not None:
            row["dif_rel_1"] = st["value"] / one
        if not is_static(e["rate"]) and float(e["rate"]) in PAPER_TABLE4:
            pd, ps = PAPER_TABLE4[float(e["rate"])]
            row["paper_dif"], row["paper_sigma_t"] = pd, ps
            row["paper_dif_rel_1"] = ps / PAPER_TABLE4[1.0][1]
        rows.append(row)
    jh = {"C": None, "rate0": rate0, "rms": None, "reason": "fewer than 1 dynamic rate"}
    bl = {"law": None, "reason": "fewer than 2 distinct dynamic rates"}
    if num:
        r = np.array([x for x, _ in num])
        d = np.array([e["parameters"]["sigma_t"]["value"] / ref_s for _, e in num])
        xs = np.log(r / rate0)
        if np.any(xs != 0):
            jh = fit_jh2(r, d, rate0)
            n = len(r)
            if jh["C"] is not None and n >= 2:
                s2 = float(np.sum((1.0 + jh["C"] * xs - d) ** 2)) / (n - 1)
                se = math.sqrt(s2 / float(np.dot(xs, xs)))
                h = _t975(n - 1) * se
                jh["C_ci95"] = [jh["C"] - h, jh["C"] + h]
                jh["C_param"] = param(jh["C"], jh["C_ci95"], se=se, dof=n - 1)
        if len(set(r.tolist())) >= 2:
            bl = fit_bilinear_loglog(r, d)
        for row in rows:
            if not is_static(row["rate"]):
                if jh["C"] is not None:
                    row["dif_jh2"] = float(jh2(row["rate"], jh["C"], rate0))
                if bl.get("law") is not None:
                    row["dif_bilinear"] = float(bilinear_loglog(row["rate"], bl["log_dif_t"], bl["slope_lo"],
                                                                bl["slope_hi"], bl["rate_t"]))
    return {"rows": rows, "reference_rate": ref_r, "reference_strength": ref_s, "reference_note": ref_note,
            "jh2": jh, "bilinear": bl,
            "paper": {"table4": {f"{k:g}": {"dif": v[0], "sigma_t": v[1], "dif_rel_1": v[1] / PAPER_TABLE4[1.0][1]}
                                 for k, v in PAPER_TABLE4.items()},
                      "sigma_t_static": PAPER_SIGMA_T_STATIC,
                      "note": "the paper's DIF 1.20 at 1 1/s implies a quasi-static reference (252.40 / 210.33 MPa)"}}


def analyse_cases(cases: list, out_of_plane="ignore", min_drop: float = 0.05, reference_rate=None,
                  reference_strength: float | None = None, rate0: float = JH2_RATE0, dilation_window: float = 1.0,
                  rho: float | None = None, invalid: str = "keep") -> dict:
    """Fit one material (mesh) from its cases [(result dict, curve dict)]: law per rate (with 95 %
    intervals, both sigma_33 conventions side by side), rate laws, DIF, card.

    Rates are numbers (1/s) or "static". The card's law is the reference rate's: "static" when
    the cases have it, else the lowest rate (or reference_rate). E*, nu* are the implicit ones of
    the same mesh (the results' `elastic` block); the curves' elastic slope is only a check.
    invalid: "keep" (default: points failing rve_validity are fitted and flagged) or "exclude".
    Points with peak_found false and censored points are never fitted.
    """
    if not cases:
        raise InputError("cases", 0, "at least one successful case")
    if invalid not in ("keep", "exclude"):
        raise InputError("invalid", invalid, "'keep' or 'exclude'")
    pts = case_points(cases, min_drop)
    rates = sorted({rate_key(p["rate"]) for p in pts}, key=lambda k: _rate_order(rate_value(k)))
    if reference_rate is None:
        ref_key = STATIC if STATIC in rates else min((k for k in rates), key=lambda k: _rate_order(rate_value(k)))
        ref_note = ("the static strength" if ref_key == STATIC else
                    "NO static result in the sweep: the lowest rate is the reference (a dynamic one)")
    else:
        ref_key = rate_key(reference_rate)
        if ref_key not in rates:
            raise InputError("reference_rate", reference_rate, f"one of the swept rates {rates}")
        ref_note = "reference rate given"
    conventions = ["ignore", "zero"] + ([out_of_plane] if out_of_plane not in ("ignore", "zero") else [])
    per_rate = {}
    for key in rates:
        mine = [p for p in pts if rate_key(p["rate"]) == key]
        excl = {p["case"]: why for p in mine if (why := _use_point(p, invalid))}
        use = [p for p in mine if p["case"] not in excl]
        names = [p["case"] for p in use]
        bad = [p["case"] for p in use if p["rve_valid"] is False]
        vals = [p["rve_valid"] for p in use]
        entry = {"rate": rate_value(key), "cases": names, "censored": [p["case"] for p in mine if not p["reached"]],
                 "excluded": excl, "kept_rve_invalid": bad,
                 "validity": {"rve_valid": None if all(v is None for v in vals) else not bad,
                              "n_rve_invalid": len(bad),
                              "peak_found": all(p["peak_found"] is not False for p in mine),
                              "policy": f"points failing rve_validity are {'kept (flagged)' if invalid == 'keep' else 'excluded'}"
                                        "; censored points and peak_found false are excluded"},
                 "warnings": []}
        if use:
            P = np.array([p["point"] for p in use])
            entry["fit"], entry["warnings"] = _fit_rate(P, names, out_of_plane)
            entry["conventions"] = {}
            for conv in conventions:
                fd, _ = _fit_rate(P, names, conv) if conv != out_of_plane else (entry["fit"], None)
                entry["conventions"][str(conv)] = {"parameters": fd["parameters"], "refused": fd["refused"],
                                                   "mc_points": fd["mc_points"], "cutoff_points": fd["cutoff_points"]}
            entry["parameters"] = entry["fit"]["parameters"]
            if bad:
                entry["warnings"].append(f"{len(bad)} of {len(use)} fitted points fail rve_validity: at this rate "
                                         "the strength is a structural response of one cell, not a material property")
        else:
            entry["fit"] = None
            entry["parameters"] = None
            entry["warnings"] = ["no case reached failure at this rate"]
        per_rate[key] = entry
    ref_entry = per_rate[ref_key]
    law = ref_entry["fit"] or {}
    ref_cases = [(res, cv) for res, cv in cases if rate_key(res["rate"]) == ref_key]
    peak_idx = {p["case"]: p["index"] for p in pts}
    # elastic constants: the implicit solve of the same mesh; the curves' slope only as a check
    el = implicit_elastic(cases)
    check = {}
    try:
        Cc = elastic_from_curves([cv for _, cv in ref_cases], [peak_idx[res["case"]] for res, _ in ref_cases],
                                 [res["direction"] for res, _ in ref_cases])
        Ec, nuc = E_nu_from_C2(Cc)
        check = {"C2_curves": Cc.tolist(), "E_curves": Ec, "nu_curves": nuc}
        if el is not None:
            check["E_curves_over_implicit"] = Ec / el["E"]
    except InputError as e:
        check = {"note": f"no elastic slope from the curves: {e}"}
    if el is None:
        C2 = E = nu = None
        law.setdefault("notes", []).append("E*, nu* not on the card: the case results have no implicit `elastic` "
                                           "block (re-run the sweep with this version); never taken from the curves")
    else:
        C2, E, nu = np.asarray(el["C2"]), el["E"], el["nu"]
    # dilation on the MC-governed reference-rate cases
    dil = {}
    if C2 is not None and law.get("mc_points") and law.get("c") is not None:
        for res, cv in ref_cases:
            if res["case"] in law["mc_points"]:
                dil[res["case"]] = dilation_angle(cv, C2, peak_idx[res["case"]], window=dilation_window)
    psis = [d["psi_deg"] for d in dil.values() if d.get("psi_deg") is not None]
    psi_p = _psi_param(psis)
    psi = psi_p["value"]
    psi_reason = "median over MC-governed cases" if psis else (
        "not determinable: no elastic stiffness" if C2 is None else
        "not determinable: the MC line is refused at the reference rate" if law.get("refused") else
        "not determinable: no MC-governed case with inelastic strain after its peak")
    if ref_entry.get("parameters"):
        ref_entry["parameters"]["psi_deg"] = psi_p
    gf = _fracture_energy(ref_cases, law.get("cutoff_points") or [])
    dif = _dif_block(per_rate, ref_key, rate0, ref_note, reference_strength)
    props = {"E": E, "nu": nu, "rho": rho, "c": law.get("c"), "phi_deg": law.get("phi_deg"), "psi_deg": psi,
             "sigma_t": law.get("sigma_t"), "sigma_c": law.get("sigma_c"), "k": law.get("k"), "G_f": gf["G_f"]}
    kept = [p["case"] for e in per_rate.values() for p in pts if p["case"] in e["cases"]]
    excluded = {c: why for e in per_rate.values() for c, why in e["excluded"].items()}
    return {"reference_rate": ref_entry["rate"], "reference_note": ref_note, "rates": [per_rate[k]["rate"] for k in rates],
            "points": pts, "per_rate": per_rate, "law": law, "parameters": ref_entry.get("parameters"),
            "rate_laws": rate_laws(per_rate, rate0),
            "C2": None if C2 is None else np.asarray(C2).tolist(),
            "elastic": {"implicit": el, "curve_check": check,
                        "rule": "card E*, nu* from the implicit C* of the same mesh; the curves' slope is a check only"},
            "dilation": {"psi_deg": psi, "parameter": psi_p, "basis": psi_reason, "cases": dil},
            "fracture_energy": gf, "dif": dif, "properties": props,
            "selection": {"kept": kept, "excluded": excluded, "invalid_policy": invalid},
            "options": {"out_of_plane": out_of_plane, "min_drop": min_drop, "reference_strength": reference_strength,
                        "reference_rate": reference_rate, "rate0": rate0, "dilation_window": dilation_window,
                        "invalid": invalid, "min_mc_points": MIN_MC_POINTS, "min_mc_span_deg": MIN_MC_SPAN_DEG}}


def mesh_convergence(groups: dict) -> dict:
    """Per rate, sigma_t of every mesh label that has it and the spread (max - min)/mean; written
    into each group's DIF rows as `mesh_convergence` (needs >= 2 meshes)."""
    out = {}
    for label, g in groups.items():
        for key, e in g["per_rate"].items():
            st = (e.get("parameters") or {}).get("sigma_t", {}).get("value")
            if st:
                out.setdefault(key, {})[label] = st
    table = {}
    for key, by in out.items():
        if len(by) >= 2:
            v = np.array(list(by.values()))
            table[key] = {"sigma_t": by, "spread": float(np.ptp(v) / np.mean(v))}
    for g in groups.values():
        if g.get("dif"):
            for row in g["dif"]["rows"]:
                mc = table.get(_rate_text(row["rate"]))
                if mc:
                    row["mesh_convergence"] = mc
    return table
