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
                    warn: bool = True, min_spread_deg: float = 2.0) -> MCFit:
    """Fit MC (c, phi) + Rankine cut-off sigma_t to yield-surface points (n, 2) in Pa.

    assign="quadrant": points whose minor principal stress is >= 0 (all tension) go to the
    cut-off, the others to the MC line. assign="active" (default) starts from that and then
    gives each point to the surface its ray from the origin meets first, refitting until the
    assignment is stable (a tensile-compressive point can lie on the cut-off).
    Least squares: orthogonal distance to the MC line in (sigma_1, sigma_3); the cut-off is
    the mean major stress of its points (the least-squares solution of sigma_1 - sigma_t = 0).
    The MC line needs >= 2 points whose (sigma_1, sigma_3) directions differ by at least
    min_spread_deg (mirror-image paths, e.g. theta 135 and 315, give the same point).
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
    for it in range(1, max_iter + 1):
        mc_idx, cut_idx = np.flatnonzero(~cut), np.flatnonzero(cut)
        st = float(np.mean(s1[cut_idx])) if cut_idx.size else None
        rms_cut = float(np.sqrt(np.mean((s1[cut_idx] - st) ** 2))) if cut_idx.size else None
        spread = math.degrees(float(np.ptp(np.arctan2(s3[mc_idx], s1[mc_idx])))) if mc_idx.size else 0.0
        if mc_idx.size >= 2 and spread >= min_spread_deg:
            k, sc, rms_mc = fit_line_mc(s1[mc_idx], s3[mc_idx])
        else:
            k = sc = rms_mc = None
        if assign == "quadrant" or k is None or st is None:
            break
        lam_mc, lam_r = ray_limits(s1, s3, k, sc, st)
        new = lam_r < lam_mc
        # keep the last assignment that leaves both surfaces determined
        if np.array_equal(new, cut) or not new.any() or new.all():
            break
        mc_new = np.flatnonzero(~new)
        if mc_new.size < 2 or math.degrees(float(np.ptp(np.arctan2(s3[mc_new], s1[mc_new])))) < min_spread_deg:
            break
        cut = new
    if k is None:
        notes.append(f"c, phi not determinable: {int((~cut).sum())} point(s) off the cut-off, spanning "
                     f"{spread:.2g} deg in (sigma_1, sigma_3) (need >= 2 spanning >= {min_spread_deg:g} deg)")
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
    return MCFit(c=c, phi_deg=phi, sigma_t=st, k=k, sigma_c=sc,
                 mc_points=np.flatnonzero(~cut).tolist(), cutoff_points=np.flatnonzero(cut).tolist(),
                 rms_mc=rms_mc, rms_cutoff=rms_cut, iterations=it, out_of_plane=out_of_plane,
                 checks=checks, notes=notes)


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
    a, _, _ = principal_in_plane(curve["sig11"], curve["sig22"], s12)
    n = len(a)
    if n == 0:
        raise InputError("curve rows", 0, "at least one row")
    ia = int(np.argmax(a))
    if a[ia] > 0 and ia < n - 1 and np.min(a[ia:]) <= (1.0 - min_drop) * a[ia]:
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
        e, s = path_measures(cv, d)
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


def dif_markdown(table: dict, strength_name: str = "sigma_t") -> str:
    """Markdown table (rate, DIF, strength MPa, fitted DIFs) like the paper's Table 4."""
    head = f"| rate (1/s) | DIF | {strength_name} (MPa) | DIF JH-2 | DIF bilinear |\n|---|---|---|---|---|\n"
    lines = []
    for r in table["rows"]:
        lines.append(f"| {r['rate']:g} | {r['dif']:.3f} | {r['strength'] / 1e6:.2f} | "
                     f"{r.get('dif_jh2', float('nan')):.3f} | {r.get('dif_bilinear', float('nan')):.3f} |")
    jh, bl = table["jh2"], table["bilinear"]
    foot = [f"\nReference: {table['reference_strength'] / 1e6:.2f} MPa at rate {table['reference_rate']:g} 1/s."]
    if jh["C"] is not None:
        foot.append(f"JH-2 style: DIF = 1 + {jh['C']:.4g} ln(rate / {jh['rate0']:g} 1/s), rms {jh['rms']:.3g}.")
    if bl["law"] is not None:
        foot.append(f"Bilinear log-log ({bl['law']}): log10 DIF = {bl['log_dif_t']:.4g} + "
                    f"({bl['slope_lo']:.4g} below, {bl['slope_hi']:.4g} above) x log10(rate / {bl['rate_t']:.4g} 1/s), "
                    f"rms(log10) {bl['rms_log']:.3g}.")
    return head + "\n".join(lines) + "\n" + "\n".join(foot) + "\n"


def dif_csv(table: dict) -> str:
    """CSV text of the DIF table (SI units)."""
    cols = ["rate", "dif", "strength", "dif_jh2", "dif_bilinear"]
    out = [",".join(cols)]
    for r in table["rows"]:
        out.append(",".join(repr(float(r[c])) if c in r else "" for c in cols))
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------
# a whole sweep: cases (result dicts with their curves) -> law, DIF, card properties

def _cell_size(res: dict) -> float:
    """Cell size L = sqrt(a b) (m) of a case result."""
    a, b = res.get("cell_lengths") or (0.0204, 0.0204)
    return math.sqrt(a * b)


def case_points(cases: list, min_drop: float = 0.05) -> list[dict]:
    """Strength point of each case: {case, theta, rate, index, kind, reached, sig11, sig22, sig12, point}."""
    out = []
    for res, cv in cases:
        sp = strength_point(cv, res["direction"], min_drop)
        i = sp["index"]
        s = {k: float(cv[k][i]) if k in cv else 0.0 for k in ("sig11", "sig22", "sig12", "eps11", "eps22")}
        p = surface_points([s["sig11"]], [s["sig22"]], [s["sig12"]])[0]
        out.append({"case": res["case"], "theta_deg": res["theta_deg"], "rate": res["rate"], **sp, **s,
                    "point": p.tolist()})
    return out


def analyse_cases(cases: list, out_of_plane="ignore", min_drop: float = 0.05, reference_rate=None,
                  reference_strength=None, rate0: float = JH2_RATE0, dilation_window: float = 1.0,
                  rho: float | None = None) -> dict:
    """Fit one material (mesh) from its cases [(result dict, curve dict)]: law per rate, DIF, card.

    The law of the reference rate (lowest unless given) is the card's; sigma_t per rate
    gives the DIF table. E*, nu* from the elastic rows of the reference-rate curves.
    """
    if not cases:
        raise InputError("cases", 0, "at least one successful case")
    pts = case_points(cases, min_drop)
    rates = sorted({p["rate"] for p in pts})
    ref = float(min(rates)) if reference_rate is None else float(reference_rate)
    if not any(math.isclose(r, ref, rel_tol=1e-9) for r in rates):
        raise InputError("reference_rate", reference_rate, f"one of the swept rates {rates}")
    per_rate = {}
    for r in rates:
        idx = [i for i, p in enumerate(pts) if p["rate"] == r and p["reached"]]
        entry = {"rate": r, "cases": [pts[i]["case"] for i in idx],
                 "censored": [p["case"] for p in pts if p["rate"] == r and not p["reached"]]}
        if idx:
            P = np.array([pts[i]["point"] for i in idx])
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", FitWarning)
                f = fit_modified_mc(P, out_of_plane=out_of_plane)
            d = f.to_dict()
            d["mc_points"] = [entry["cases"][j] for j in f.mc_points]
            d["cutoff_points"] = [entry["cases"][j] for j in f.cutoff_points]
            entry["fit"] = d
            entry["warnings"] = [str(w.message) for w in caught]
        else:
            entry["fit"] = None
            entry["warnings"] = ["no case reached failure at this rate"]
        per_rate[r] = entry
    ref_entry = per_rate[[r for r in rates if math.isclose(r, ref, rel_tol=1e-9)][0]]
    law = ref_entry["fit"] or {}
    # elastic stiffness from the reference-rate curves
    ref_cases = [(res, cv) for res, cv in cases if math.isclose(res["rate"], ref, rel_tol=1e-9)]
    peak_idx = {p["case"]: p["index"] for p in pts}
    C2 = E = nu = None
    try:
        C2 = elastic_from_curves([cv for _, cv in ref_cases], [peak_idx[res["case"]] for res, _ in ref_cases],
                                 [res["direction"] for res, _ in ref_cases])
        E, nu = E_nu_from_C2(C2)
    except InputError as e:
        law.setdefault("notes", []).append(f"E*, nu* not determinable: {e}")
    # dilation on the MC-governed reference-rate cases
    dil = {}
    if C2 is not None and law.get("mc_points"):
        for res, cv in ref_cases:
            if res["case"] in law["mc_points"]:
                dil[res["case"]] = dilation_angle(cv, C2, peak_idx[res["case"]], window=dilation_window)
    psis = [d["psi_deg"] for d in dil.values() if d.get("psi_deg") is not None]
    psi = float(np.median(psis)) if psis else None
    psi_reason = "median over MC-governed cases" if psis else (
        "not determinable: no MC-governed case with inelastic strain after its peak" if C2 is not None
        else "not determinable: no elastic stiffness")
    # fracture energy on the cut-off (tension) cases of the reference rate
    gfs = {}
    for res, cv in ref_cases:
        if res["case"] in (law.get("cutoff_points") or []):
            e, s = path_measures(cv, res["direction"])
            g = fracture_energy_from_curve(e, s, _cell_size(res))
            if res.get("dissipated_end") is not None:   # cross-check: dissipated energy (J/m) / L
                g["G_f_dissipated"] = float(res["dissipated_end"]) / _cell_size(res)
            gfs[res["case"]] = g
    def _mean(key, done):
        v = [g[key] for g in gfs.values() if g.get(key) is not None and g.get("G_f") is not None
             and g["complete"] == done]
        return float(np.mean(v)) if v else None

    G_f_curve = _mean("G_f", True)
    G_f_diss = _mean("G_f_dissipated", True)
    basis = "mean over tension cases softened to < 10 % of their peak"
    if G_f_curve is None:
        G_f_curve, G_f_diss = _mean("G_f", False), _mean("G_f_dissipated", False)
        basis = "LOWER BOUND: mean over tension cases that ended before full softening"
    # the card takes the dissipated energy when the runs report it: the curve area of an
    # undamped dynamic run also holds the kinetic energy released at the snap
    G_f = G_f_diss if G_f_diss is not None else G_f_curve
    G_f_basis = ("not determinable: no tension case" if G_f is None else
                 f"{basis}; {'dissipated energy / L' if G_f_diss is not None else 'curve area x L'}")
    # DIF of sigma_t
    dif = None
    st_rates = [(r, per_rate[r]["fit"]["sigma_t"]) for r in rates
                if per_rate[r]["fit"] and per_rate[r]["fit"].get("sigma_t")]
    if st_rates and (len(st_rates) >= 2 or reference_strength is not None):
        rr, ss = zip(*st_rates)
        dif = dif_table(rr, ss, reference_rate=None if reference_strength is not None else ref,
                        reference_strength=reference_strength, rate0=rate0)
    props = {"E": E, "nu": nu, "rho": rho, "c": law.get("c"), "phi_deg": law.get("phi_deg"), "psi_deg": psi,
             "sigma_t": law.get("sigma_t"), "sigma_c": law.get("sigma_c"), "k": law.get("k"), "G_f": G_f}
    return {"reference_rate": ref, "rates": rates, "points": pts, "per_rate": {f"{r:g}": v for r, v in per_rate.items()},
            "law": law, "C2": None if C2 is None else C2.tolist(), "dilation": {"psi_deg": psi, "basis": psi_reason,
                                                                              "cases": dil},
            "fracture_energy": {"G_f": G_f, "G_f_curve": G_f_curve, "G_f_dissipated": G_f_diss,
                                "basis": G_f_basis, "formula_curve":
                                "G_f = L [int_0^e_end s de - s_end^2/(2 s_peak/e_peak)], L = sqrt(a b)",
                                "formula_dissipated": "G_f = D_end / L (D_end: dissipated energy, J/m; "
                                                      "= dissipated energy per volume x L)",
                                "cases": gfs},
            "dif": dif, "properties": props,
            "options": {"out_of_plane": out_of_plane, "min_drop": min_drop, "reference_strength": reference_strength,
                        "rate0": rate0, "dilation_window": dilation_window}}
