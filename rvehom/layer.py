"""The macro side of the multiscale loop: a 2D plane-strain layer of NX x NY cells, two ways.

* resolved: the RVE mesh tiled NX x NY times (coincident nodes merged, phase tags kept) with
  the full ceramic/polymer CellLaw (Rankine + rotating crack, crack band sqrt(2 area));
* homogenised: the same outline meshed coarse (structured right triangles, `per_cell`
  elements per cell side) with the homogenised law: anisotropic C* before damage, the card's
  tension cut-off sigma_t with its G_f as a crack band on the coarse elements, and the card's
  Mohr-Coulomb part (c, phi) as the compressive law when present (`HomogenisedLaw`).

Both run on the same small explicit engine (`run_model`): central differences, row-sum lumped
mass, P1 triangles, prescribed-velocity dofs and nodal loads, mass-proportional damping
(optional), the element bound of the stable step, an energy ledger (internal, kinetic, external
work, dissipated). It is NOT the periodic ExplicitRVE: a layer has boundary conditions and no
macro strain. It runs on any number of MPI ranks (numpy/scipy on each): every rank holds the
whole mesh; the material points (the expensive law updates) are split in contiguous blocks of
elements; every rank gathers all the stresses and assembles the nodal forces with the same
sparse product, so the sums, and the curves, are the same on 1 or N ranks (`run_model`).
Homogenised elements: P1 triangles, crossed triangles, or bilinear quadrilaterals with the
shear strain of the element centre (`ELEMENTS`; the quadrilateral does not lock in bending).

Loads (`LoadSpec`): "tension" (left end u_x = 0, right end u_x = U(t), one corner u_y = 0;
the load is the reaction at the right end), "bending" (three-point: bottom supports u_y = 0
within `patch` of both ends, u_x = 0 at the bottom-left corner, the top centre nodes within
`patch`/2 of mid-span moved down at the rate), "impulse" (a pressure pulse P sin(pi t/T),
t < T, on the left face, top and bottom on rollers u_y = 0 (uniaxial strain): the compressive
pulse reflects at the free right face as tension; gauge sigma_xx one cell inside the free
face; the first failed element gives the spall time and plane). U(t) follows the rate after a
smooth (half-cosine) velocity ramp. SI units: m, s, Pa, N per m thickness.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .errors import InputError, check_range
from .laws import CellLaw, band_width, from_materials

LOADS = ("tension", "bending", "impulse")
MODELS = ("resolved", "homogenised", "both")
BANDS = ("strength", "energy")

#: card parameters the homogenised law needs (parameters block of card.json)
CARD_NEEDS = ("sigma_t", "G_f")


# ----------------------------------------------------------------------------------------
# meshes
# ----------------------------------------------------------------------------------------

@dataclass
class LayerMesh:
    """A mesh of the layer (SI): nodes X (n, 2), elements `cells` (P1 triangles (m, 3) or
    bilinear quadrilaterals (m, 4), counter-clockwise), phase tag per element (1 ceramic,
    2 polymer; 0 for the homogenised material), the tile (cell) index per element, the outline
    (Lx, Ly) from the origin, the cell size (a, b)."""

    X: np.ndarray
    cells: np.ndarray
    tag: np.ndarray
    tile: np.ndarray
    lengths: tuple
    cell: tuple
    kind: str
    info: dict = field(default_factory=dict)

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return self.X.shape[0]

    @property
    def n_cells(self) -> int:
        """Number of triangles."""
        return self.cells.shape[0]

    def areas(self) -> np.ndarray:
        """Element areas (m^2)."""
        return np.abs(_signed_areas(self.X, self.cells))

    def centroids(self) -> np.ndarray:
        """Element vertex means (m, 2): the centroid of a triangle or a parallelogram."""
        return self.X[self.cells].mean(axis=1)

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """(triangles (t, 3), element of each triangle): quadrilaterals split along 0-2."""
        if self.cells.shape[1] == 3:
            return self.cells, np.arange(self.n_cells)
        c = self.cells
        return (np.vstack([c[:, [0, 1, 2]], c[:, [0, 2, 3]]]),
                np.concatenate([np.arange(self.n_cells)] * 2))

    def vf(self) -> float:
        """Ceramic (tag 1) area fraction."""
        a = self.areas()
        return float(a[self.tag == 1].sum() / a.sum())


def _signed_areas(X, cells):
    """Signed areas of the polygons cells (m, k) (k = 3 triangles, 4 quadrilaterals; shoelace)."""
    p = X[cells]
    if cells.shape[1] == 3:
        return 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                      - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    q = np.roll(p, -1, axis=1)
    return 0.5 * (p[:, :, 0] * q[:, :, 1] - q[:, :, 0] * p[:, :, 1]).sum(axis=1)


def rve_arrays(rve) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple, tuple]:
    """(X - x0 (n, 2), triangles (m, 3), tags (m,), x0, lengths) of a serial 2D RVEMesh (the
    cell loaded whole on every rank: comm=MPI.COMM_SELF)."""
    mesh = rve.mesh
    if mesh.comm.size > 1:
        raise InputError("cell mesh ranks", mesh.comm.size, "1: load the cell whole on every rank "
                         "(rvehom.mesh.load(path, comm=MPI.COMM_SELF)); the layer distributes its own elements")
    if rve.dim != 2:
        raise InputError("cell dimension", rve.dim, "2 (the layer model is 2D plane strain)")
    tdim = mesh.topology.dim
    n = mesh.topology.index_map(tdim).size_local
    cells = np.asarray(mesh.geometry.dofmaps[0][:n], np.int64)
    x0 = np.asarray(rve.x0, float)[:2]
    X = np.asarray(mesh.geometry.x[:, :2], float) - x0
    tag = np.zeros(n, np.int32)
    tag[rve.cell_tags.indices] = rve.cell_tags.values
    return X, cells, tag, tuple(x0), tuple(float(v) for v in rve.lengths[:2])


def _orient(X, cells):
    """Triangles (or quadrilaterals) counter-clockwise."""
    cells = cells.copy()
    neg = _signed_areas(X, cells) < 0
    cells[neg] = cells[neg][:, ::-1]
    return cells


def tile(X, cells, tag, lengths, nx: int, ny: int, tol_rel: float = 1e-7) -> LayerMesh:
    """The cell (nodes X from its low corner, triangles, tags, (a, b)) tiled nx x ny: cells
    translated by (i a, j b), coincident nodes (within tol_rel x min(a, b)) merged."""
    from scipy.spatial import cKDTree
    nx = int(check_range("nx", nx, 1, None))
    ny = int(check_range("ny", ny, 1, None))
    a, b = lengths
    tol = tol_rel * min(a, b)
    Xs, Cs, Ts, Ks = [], [], [], []
    n0 = X.shape[0]
    k = 0
    for j in range(ny):
        for i in range(nx):
            Xs.append(X + np.array([i * a, j * b]))
            Cs.append(cells + k * n0)
            Ts.append(tag)
            Ks.append(np.full(cells.shape[0], k, np.int32))
            k += 1
    Xa = np.concatenate(Xs)
    Ca = np.concatenate(Cs)
    # merge: every node maps to the lowest index of its coincident group
    pairs = cKDTree(Xa).query_pairs(tol, output_type="ndarray")
    rep = np.arange(Xa.shape[0])
    if pairs.size:
        g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(Xa),) * 2)
        _, lab = sp.csgraph.connected_components(g, directed=False)
        first = np.full(lab.max() + 1, len(Xa))
        np.minimum.at(first, lab, np.arange(len(Xa)))
        rep = first[lab]
    keep, new = np.unique(rep, return_inverse=True)
    Xm = Xa[keep]
    Cm = _orient(Xm, new[Ca])
    mesh = LayerMesh(Xm, Cm, np.concatenate(Ts), np.concatenate(Ks), (nx * a, ny * b), (a, b), "resolved",
                     {"nx": nx, "ny": ny, "merged_nodes": int(Xa.shape[0] - Xm.shape[0]),
                      "cell_triangles": int(cells.shape[0]), "merge_tol_m": tol})
    return mesh


#: elements of the homogenised (coarse) mesh: "tri" right triangles on alternating diagonals,
#: "cross" four triangles per square around a centre node (union jack), "quad" bilinear
#: quadrilaterals, 2 x 2 Gauss points, the shear strain taken at the element centre (selective
#: reduced integration of the shear: no parasitic shear in bending, no hourglass mode)
ELEMENTS = ("tri", "cross", "quad")


def rectangle(lengths_cell, nx: int, ny: int, per_cell: int, element: str = "tri") -> LayerMesh:
    """The outline of nx x ny cells meshed with per_cell x per_cell squares per cell: each split
    into two right triangles along alternating diagonals (element "tri": a pattern that keeps
    the mesh symmetric under a half-turn), into four triangles around its centre ("cross"), or
    kept as a bilinear quadrilateral ("quad")."""
    per_cell = int(check_range("per_cell", per_cell, 1, 64))
    if element not in ELEMENTS:
        raise InputError("layer element", element, f"one of {ELEMENTS}")
    a, b = lengths_cell
    mx, my = nx * per_cell, ny * per_cell
    xs = np.linspace(0.0, nx * a, mx + 1)
    ys = np.linspace(0.0, ny * b, my + 1)
    XX, YY = np.meshgrid(xs, ys)
    X = np.column_stack([XX.ravel(), YY.ravel()])
    idx = np.arange((mx + 1) * (my + 1)).reshape(my + 1, mx + 1)
    if element == "cross":
        XC, YC = np.meshgrid(0.5 * (xs[1:] + xs[:-1]), 0.5 * (ys[1:] + ys[:-1]))
        cidx = X.shape[0] + np.arange(mx * my).reshape(my, mx)
        X = np.vstack([X, np.column_stack([XC.ravel(), YC.ravel()])])
    tris = []
    for j in range(my):
        for i in range(mx):
            p0, p1, p2, p3 = idx[j, i], idx[j, i + 1], idx[j + 1, i + 1], idx[j + 1, i]
            if element == "quad":
                tris.append((p0, p1, p2, p3))
            elif element == "cross":
                c_ = cidx[j, i]
                tris += [(p0, p1, c_), (p1, p2, c_), (p2, p3, c_), (p3, p0, c_)]
            elif (i + j) % 2 == 0:
                tris += [(p0, p1, p2), (p0, p2, p3)]
            else:
                tris += [(p0, p1, p3), (p1, p2, p3)]
    cells = _orient(X, np.array(tris, np.int64))
    c = cells.shape[0]
    cen = X[cells].mean(axis=1)
    tile_of = (np.minimum((cen[:, 1] // b).astype(int), ny - 1) * nx
               + np.minimum((cen[:, 0] // a).astype(int), nx - 1)).astype(np.int32)
    return LayerMesh(X, cells, np.zeros(c, np.int32), tile_of, (nx * a, ny * b), (a, b), "homogenised",
                     {"nx": nx, "ny": ny, "per_cell": per_cell, "element": element})


# ----------------------------------------------------------------------------------------
# the homogenised law
# ----------------------------------------------------------------------------------------

def _spd_sqrt(S, inverse: bool = False) -> np.ndarray:
    """Symmetric square root (or its inverse) of a symmetric positive definite matrix."""
    S = 0.5 * (np.asarray(S, float) + np.asarray(S, float).T)
    w, V = np.linalg.eigh(S)
    if w.min() <= 0:
        raise InputError("C*", "not positive definite", "a positive definite 3x3 plane-strain stiffness")
    return (V * (w ** (-0.5 if inverse else 0.5))) @ V.T


@dataclass(frozen=True)
class HomogenisedLaw(CellLaw):
    """The isotropic CellLaw (Rankine + rotating crack, crack band, optional Mohr-Coulomb) in a
    mapped strain space that makes its undamaged stiffness the anisotropic D (3x3 Voigt [11, 22,
    12], engineering shear): eps~ = A eps, sigma = A^T sigma~(eps~), A = C0^-1/2 D^1/2 with C0
    the isotropic stand-in of D (M = max(D11, D22), lambda = D12, mu = (M - lambda)/2), so
    A^T C0 A = D. The free energy is the CellLaw's of eps~: stress, damage growth and dissipation
    stay consistent (the energy ledger closes) for any D.

    The approximation is in the failure surface: the Rankine criterion and the crack band act on
    sigma~ = A^-T sigma. For a cubic D (D11 = D22: square cells) A only scales the shear
    (sqrt(D33/mu)): a crack normal to x or y starts at sigma_nn = f_t and dissipates G_f / h
    exactly; a shear-loaded or inclined crack sees sigma~_12 = sqrt(mu/D33) sigma_12. For a
    strongly anisotropic D (laminates) the normal parts are mapped too."""

    D: np.ndarray = None
    A: np.ndarray = None

    def update(self, eps, state, out=None, inplace=False):
        et = np.ascontiguousarray(eps @ self.A.T)
        sig_t, st = CellLaw.update(self, et, state, None, inplace)
        res = sig_t @ self.A
        if out is None:
            return res, st
        out[:] = res
        return out, st

    def stress(self, eps, state):
        return CellLaw.stress(self, np.ascontiguousarray(eps @ self.A.T), state) @ self.A

    def energy_density(self, eps, state):
        return CellLaw.energy_density(self, np.ascontiguousarray(eps @ self.A.T), state)

    def crack_angles(self, eps, state):
        return CellLaw.crack_angles(self, np.ascontiguousarray(eps @ self.A.T), state)

    def stiffness(self):
        return np.broadcast_to(self.D, (self.n, 3, 3)).copy()

    def take(self, idx):
        return HomogenisedLaw(self.tensile.take(idx), self.compressive.take(idx), self.D, self.A)

    @classmethod
    def of(cls, base: CellLaw, D) -> HomogenisedLaw:
        """The mapped law of an isotropic base law (its lambda, mu: the stand-in C0) and D."""
        D = 0.5 * (np.asarray(D, float) + np.asarray(D, float).T)
        lam, mu = float(base.tensile.lam[0]), float(base.tensile.mu[0])
        C0 = np.array([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, mu]])
        A = _spd_sqrt(C0, inverse=True) @ _spd_sqrt(D)
        return cls(base.tensile, base.compressive, D, A)


def isotropic_standin(D) -> tuple[float, float]:
    """(lambda, mu) of the isotropic stand-in of a 3x3 plane-strain D (see HomogenisedLaw)."""
    M = max(D[0, 0], D[1, 1])
    lam = D[0, 1]
    return float(lam), float(0.5 * (M - lam))


@dataclass(frozen=True)
class HomogenisedParams:
    """What the homogenised model needs (SI): C* (3x3), density, sigma_t, G_f, and the
    Mohr-Coulomb part (uniaxial compressive strength f_c, friction angle, crushing energy) or
    None; `source` says where each value came from."""

    C: np.ndarray
    rho: float
    sigma_t: float
    G_f: float
    f_c: float | None = None
    phi_deg: float | None = None
    G_c: float | None = None
    source: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        d = dataclasses.asdict(self)
        d["C"] = np.asarray(self.C).tolist()
        return d

    def law(self, area, h=None, law: str = "linear", warn: bool = True, band: str = "strength",
            snap_margin: float = 0.05) -> HomogenisedLaw:
        """The law on cells of these areas (band width sqrt(2 area) unless h).

        band: what a coarse element wider than h_max = 2 M G_f / sigma_t^2 keeps: "strength"
        (sigma_t kept, its band G_f raised to (1 + snap_margin) h sigma_t^2 / (2 M): more energy
        than the card's G_f is dissipated) or "energy" (the package's snap-back rule: G_f kept,
        the element's strength reduced)."""
        if band not in BANDS:
            raise InputError("layer band", band, f"one of {BANDS}")
        n = len(area)
        lam, mu = isotropic_standin(self.C)
        hh = band_width(area) if h is None else np.broadcast_to(np.asarray(h, float), (n,))
        gf = np.full(n, self.G_f)
        if band == "strength":
            need = (1.0 + snap_margin) * (1.0 + 1e-6) * hh * self.sigma_t ** 2 / (2.0 * (lam + 2.0 * mu))
            gf = np.maximum(gf, need)
        fc = np.full(n, np.inf if self.f_c is None else self.f_c)
        base = CellLaw.build(np.full(n, lam), np.full(n, mu), np.full(n, self.sigma_t), gf, hh,
                             law=law, snap_margin=snap_margin, warn=warn, f_c=fc, phi_deg=np.full(n, self.phi_deg or 30.0),
                             G_c=np.full(n, self.G_c if self.G_c else 0.0))
        return HomogenisedLaw.of(base, self.C)


def params_from_card(card: dict, C, rho_cell: float, mohr_coulomb: bool = True, GC_ratio: float = 100.0,
                     where: str = "card", strain_rate: float | None = None) -> HomogenisedParams:
    """HomogenisedParams from a card.json dict (rvehom fit) and the cell's C* and mean density.

    Needs parameters.sigma_t and parameters.G_f (refused otherwise, naming what is missing);
    rho from the card when it holds one, else the cell's area average; the Mohr-Coulomb part
    from c and phi_deg when both are there (f_c = 2 c cos phi / (1 - sin phi), G_c = GC_ratio
    G_f: the card has no crushing energy). strain_rate (1/s): scale sigma_t once by the card's
    JH-2 DIF at that rate, max(1, 1 + C ln(rate / rate0)) (the law itself stays
    rate-independent); refused when the card has no fitted DIF."""
    if not isinstance(card, dict) or not isinstance(card.get("parameters"), dict):
        raise InputError(where, type(card).__name__, "a card.json with a 'parameters' table (rvehom fit)")
    p = card["parameters"]
    missing = [k for k in CARD_NEEDS if p.get(k) is None]
    if missing:
        raise InputError(f"{where} parameters", ", ".join(missing) + " missing",
                         f"a card with {' and '.join(CARD_NEEDS)} (the tension cut-off in Pa and its fracture "
                         f"energy in N/m)", "refit with tension cases that soften, or give them in the card")
    st = check_range(f"{where} sigma_t", p["sigma_t"], 0.0, None, lo_open=True)
    gf = check_range(f"{where} G_f", p["G_f"], 0.0, None, lo_open=True)
    src = {"C": "rvehom.elastic periodic C* of the cell", "sigma_t": where, "G_f": where}
    if strain_rate is not None:
        rate = check_range(f"{where} strain_rate", strain_rate, 0.0, None, lo_open=True)
        jh = ((card.get("dif") or {}).get("jh2") or {})
        if jh.get("C") is None or jh.get("rate0") is None:
            raise InputError(f"{where} dif.jh2", None, "a card with a fitted DIF (dif.jh2.C, rate0) for strain_rate",
                             "fit several rates, or drop strain_rate")
        dif = max(1.0, 1.0 + float(jh["C"]) * math.log(rate / float(jh["rate0"])))
        st *= dif
        src["sigma_t"] = (f"{where} x DIF {dif:.4f} (JH-2: 1 + {float(jh['C']):.4g} ln({rate:g} / "
                          f"{float(jh['rate0']):g}))")
    rho = p.get("rho")
    if rho is None:
        rho, src["rho"] = rho_cell, "cell area average (card has no rho)"
    else:
        rho, src["rho"] = check_range(f"{where} rho", rho, 0.0, None, lo_open=True), where
    fc = phi = gc = None
    if mohr_coulomb and p.get("c") is not None and p.get("phi_deg") is not None:
        phi = check_range(f"{where} phi_deg", p["phi_deg"], 0.0, 90.0, lo_open=True, hi_open=True)
        c = check_range(f"{where} c", p["c"], 0.0, None, lo_open=True)
        s = math.sin(math.radians(phi))
        fc = 2.0 * c * math.cos(math.radians(phi)) / (1.0 - s)
        gc = GC_ratio * gf
        src["mohr_coulomb"] = f"{where} c, phi_deg; f_c = 2 c cos phi/(1 - sin phi); G_c = {GC_ratio:g} G_f (assumed)"
    else:
        src["mohr_coulomb"] = "off" if not mohr_coulomb else "off: the card has no c, phi_deg"
    return HomogenisedParams(np.asarray(C, float), float(rho), st, gf, fc, phi, gc, src)


# ----------------------------------------------------------------------------------------
# operators and the explicit engine
# ----------------------------------------------------------------------------------------

_G = 1.0 / math.sqrt(3.0)
#: 2 x 2 Gauss points of the reference square [-1, 1]^2 (counter-clockwise, weight 1 each)
_GAUSS_Q4 = np.array([[-_G, -_G], [_G, -_G], [_G, _G], [-_G, _G]])
_XI_Q4 = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def _q4_grad(p, xi, eta):
    """(dN/dx, dN/dy (m, 4), det J (m,)) of bilinear quadrilaterals p (m, 4, 2) at (xi, eta)."""
    dxi = 0.25 * _XI_Q4[:, 0] * (1.0 + eta * _XI_Q4[:, 1])
    deta = 0.25 * _XI_Q4[:, 1] * (1.0 + xi * _XI_Q4[:, 0])
    J = np.stack([np.einsum("k,mkd->md", dxi, p), np.einsum("k,mkd->md", deta, p)], axis=1)  # (m, 2, 2)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    # [dN/dx; dN/dy] = J^-1 [dN/dxi; dN/deta]
    gx = (J[:, 1, 1, None] * dxi - J[:, 0, 1, None] * deta) / det[:, None]
    gy = (-J[:, 1, 0, None] * dxi + J[:, 0, 0, None] * deta) / det[:, None]
    return gx, gy, det


class Operators:
    """Strain and force operators of a P1 triangle or a bilinear quadrilateral mesh on its
    material points (one per triangle; 2 x 2 Gauss points per quadrilateral with the shear
    strain of the element centre, a B-bar: selective reduced integration of the shear, exact in
    pure bending of rectangles): Se (3 p x 2 n, strain at the points, component-major rows [e11
    of all points, e22, g12]), S = diag(w) Se with the point weights w (area), ST = S^T; the
    lumped (row-sum) nodal mass; pt_xy, pt_elem: place and element of each point."""

    def __init__(self, mesh: LayerMesh, rho_cell: np.ndarray):
        X, T = mesh.X, mesh.cells
        ne, k = T.shape
        p = X[T]
        if np.any(_signed_areas(X, T) <= 0):
            raise InputError("mesh", "degenerate elements", "elements with a positive area")
        self.n = X.shape[0]
        self.n_elem, self.nodes_per = ne, k
        if k == 3:
            A2 = _signed_areas(X, T) * 2.0
            # gradients of the shape functions: dN_i/dx = (y_j - y_k)/2A, dN_i/dy = (x_k - x_j)/2A
            bx = np.stack([p[:, 1, 1] - p[:, 2, 1], p[:, 2, 1] - p[:, 0, 1], p[:, 0, 1] - p[:, 1, 1]], 1) / A2[:, None]
            by = np.stack([p[:, 2, 0] - p[:, 1, 0], p[:, 0, 0] - p[:, 2, 0], p[:, 1, 0] - p[:, 0, 0]], 1) / A2[:, None]
            w = 0.5 * A2
            bxs, bys = bx, by                     # shear row: the same (constant strain)
            nodes = T
            pt_elem = np.arange(ne)
            pt_xy = p.mean(axis=1)
            mass_w = np.repeat((rho_cell * w / 3.0)[:, None], 3, axis=1)
        elif k == 4:
            gxc, gyc, _ = _q4_grad(p, 0.0, 0.0)
            bx, by, bxs, bys, w, xy, mw = [], [], [], [], [], [], []
            for xi, eta in _GAUSS_Q4:
                gx, gy, det = _q4_grad(p, xi, eta)
                N = 0.25 * (1.0 + xi * _XI_Q4[:, 0]) * (1.0 + eta * _XI_Q4[:, 1])
                bx.append(gx)
                by.append(gy)
                bxs.append(gxc)
                bys.append(gyc)
                w.append(det)
                xy.append(np.einsum("k,mkd->md", N, p))
                mw.append(rho_cell[:, None] * det[:, None] * N[None, :])
            # points ordered element-major (the 4 points of an element together)
            def em(a):
                return np.stack(a, axis=1).reshape(4 * ne, *a[0].shape[1:])
            bx, by, bxs, bys, w, pt_xy = em(bx), em(by), em(bxs), em(bys), em(w), em(xy)
            nodes = np.repeat(T, 4, axis=0)
            pt_elem = np.repeat(np.arange(ne), 4)
            mass_w = np.stack(mw, axis=1).sum(axis=1)          # (ne, 4): row sums of the mass
            mass_w = np.repeat(mass_w / 4.0, 4, axis=0)        # spread over the element's 4 points
        else:
            raise InputError("mesh element", f"{k} nodes", "triangles (3) or quadrilaterals (4)")
        m = nodes.shape[0]
        self.m = m
        self.area = w
        self.pt_xy, self.pt_elem = pt_xy, pt_elem
        c = np.repeat(np.arange(m), k)
        nx_ = 2 * nodes.ravel()
        rows = np.concatenate([c, m + c, 2 * m + c, 2 * m + c])
        cols = np.concatenate([nx_, nx_ + 1, nx_, nx_ + 1])
        vals = np.concatenate([bx.ravel(), by.ravel(), bys.ravel(), bxs.ravel()])
        Be = sp.csr_matrix((vals, (rows, cols)), shape=(3 * m, 2 * self.n))
        self.Se = Be
        self.S = (sp.diags(np.tile(self.area, 3)) @ Be).tocsr()
        self.ST = self.S.T.tocsr()
        self.bx, self.by, self.bxs, self.bys, self.nodes = bx, by, bxs, bys, nodes
        mn = np.zeros(self.n)
        np.add.at(mn, nodes.ravel(), mass_w.ravel())
        self.m_node = mn
        self.m_dof = np.repeat(mn, 2)

    def to_elements(self, a: np.ndarray, how: str = "max") -> np.ndarray:
        """A per-point array reduced per element (max, or any for booleans)."""
        if self.m == self.n_elem:
            return a
        r = np.asarray(a).reshape(self.n_elem, -1)
        return r.any(axis=1) if how == "any" else r.max(axis=1)

    def stiffness(self, C: np.ndarray) -> sp.csr_matrix:
        """K = sum_points w B^T C_p B (C: (p, 3, 3) Pa), N/m per m."""
        m = self.m
        r, c, v = [], [], []
        for i in range(3):
            for j in range(3):
                r.append(i * m + np.arange(m))
                c.append(j * m + np.arange(m))
                v.append(C[:, i, j] * self.area)
        Dm = sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(3 * m, 3 * m))
        return (self.Se.T @ Dm @ self.Se).tocsr()

    def element_bound(self, C: np.ndarray, rho_cell: np.ndarray) -> float:
        """max over elements of lambda_max(K_e, M_e) (lumped), >= omega_max^2 (1/s^2)."""
        m, k = self.m, self.nodes_per
        B = np.zeros((m, 3, 2 * k))
        B[:, 0, 0::2] = self.bx
        B[:, 1, 1::2] = self.by
        B[:, 2, 0::2] = self.bys
        B[:, 2, 1::2] = self.bxs
        Ke = np.einsum("cki,ckl,clj->cij", B, C, B) * self.area[:, None, None]
        Ke = Ke.reshape(self.n_elem, -1, 2 * k, 2 * k).sum(axis=1)
        # the element's share of the lumped mass: its row sums (the nodal mass of this element)
        if k == 3:
            me = np.repeat((rho_cell * self.area / 3.0)[:, None], 3, axis=1)
        else:
            me = np.zeros((self.n_elem, 4))
            for g, (xi, eta) in enumerate(_GAUSS_Q4):
                N = 0.25 * (1.0 + xi * _XI_Q4[:, 0]) * (1.0 + eta * _XI_Q4[:, 1])
                me += rho_cell[:, None] * self.area[g::4][:, None] * N[None, :]
        md = np.repeat(me, 2, axis=1) ** -0.5
        Ks = Ke * md[:, :, None] * md[:, None, :]
        return float(np.linalg.eigvalsh(Ks)[:, -1].max())


@dataclass(frozen=True)
class LoadSpec:
    """A layer load (SI): kind, rate (m/s: the end or load point velocity), pressure (Pa) and
    duration (s) of the pulse, run time t_end (s), velocity ramp (s), patch width (m: supports
    and load point of the bending test; default one cell), damping (mass-proportional, 1/s),
    dt factor of the stable step (and the factor once a cell is damaged: softening cells need
    a smaller step for the energy to balance, as in ExplicitRVE), n_out curve rows over the run (same times in both models)."""

    kind: str = "tension"
    rate: float = 1.0
    pressure: float = 0.0
    duration: float = 0.0
    t_end: float = 1e-4
    ramp: float | None = None
    patch: float | None = None
    damping: float = 0.0
    dt_factor: float = 0.8
    dt_factor_damaged: float | None = 0.35
    n_out: int = 400

    def __post_init__(self):
        if self.kind not in LOADS:
            raise InputError("layer load", self.kind, f"one of {LOADS}")
        check_range("layer t_end", self.t_end, 0.0, 1.0, lo_open=True)
        check_range("layer dt_factor", self.dt_factor, 0.0, 1.0, lo_open=True)
        if self.dt_factor_damaged is not None:
            check_range("layer dt_factor_damaged", self.dt_factor_damaged, 0.0, 1.0, lo_open=True)
        check_range("layer damping", self.damping, 0.0, None)
        if self.kind == "impulse":
            check_range("layer pressure", self.pressure, 0.0, None, lo_open=True)
            check_range("layer duration", self.duration, 0.0, self.t_end, lo_open=True)
        else:
            check_range("layer rate", self.rate, 0.0, None, lo_open=True)
        if self.ramp is not None:
            check_range("layer ramp", self.ramp, 0.0, self.t_end)
        if self.patch is not None:
            check_range("layer patch", self.patch, 0.0, None, lo_open=True)

    def velocity(self, t: float) -> float:
        """Prescribed velocity (m/s) at t: half-cosine ramp to the rate, then constant."""
        tr = self.ramp if self.ramp is not None else 0.1 * self.t_end
        if tr > 0 and t < tr:
            return self.rate * 0.5 * (1.0 - math.cos(math.pi * t / tr))
        return self.rate

    def displacement(self, t: float) -> float:
        """Integral of velocity(t) (m)."""
        tr = self.ramp if self.ramp is not None else 0.1 * self.t_end
        if tr > 0 and t < tr:
            return self.rate * 0.5 * (t - tr / math.pi * math.sin(math.pi * t / tr))
        return self.rate * (t - 0.5 * tr)

    def pulse(self, t: float) -> float:
        """Pulse pressure (Pa) at t."""
        return self.pressure * math.sin(math.pi * t / self.duration) if t < self.duration else 0.0


@dataclass
class Boundary:
    """Prescribed dofs: fixed (u = 0), moved (u = sign x U(t)) and their load dofs; nodal
    pressure weights (impulse); gauge cells."""

    fixed: np.ndarray
    moved: np.ndarray
    sign: float
    pressure_dofs: np.ndarray
    pressure_w: np.ndarray
    gauge: np.ndarray
    gauge_x: float | None


def boundary(mesh: LayerMesh, load: LoadSpec) -> Boundary:
    """The dofs and weights of a load on this mesh (see the module docstring)."""
    X = mesh.X
    Lx, Ly = mesh.lengths
    a = mesh.cell[0]
    tol = 1e-7 * min(mesh.cell)
    left = np.flatnonzero(np.abs(X[:, 0]) < tol)
    right = np.flatnonzero(np.abs(X[:, 0] - Lx) < tol)
    bottom = np.flatnonzero(np.abs(X[:, 1]) < tol)
    top = np.flatnonzero(np.abs(X[:, 1] - Ly) < tol)
    corner = left[np.argmin(X[left, 1])]
    empty = np.zeros(0, np.int64)
    gauge, gx = empty, None
    pd, pw = empty, np.zeros(0)
    if load.kind == "tension":
        fixed = np.union1d(2 * left, [2 * corner + 1])
        moved, sign = 2 * right, 1.0
    elif load.kind == "bending":
        patch = a if load.patch is None else load.patch
        sup = bottom[(X[bottom, 0] <= 0.5 * patch + tol) | (X[bottom, 0] >= Lx - 0.5 * patch - tol)]
        cl = bottom[np.argmin(X[bottom, 0])]
        fixed = np.union1d(2 * sup + 1, [2 * cl])
        lp = top[np.abs(X[top, 0] - 0.5 * Lx) <= 0.5 * patch + tol]
        moved, sign = 2 * lp + 1, -1.0
    else:
        fixed = np.union1d(2 * bottom + 1, 2 * top + 1)
        moved, sign = empty, 1.0
        # tributary lengths of the left-face nodes (lumped pressure), from the element edges on
        # that face: right after a node duplication each copy gets the share of its own edges
        order = left[np.argsort(X[left, 1], kind="stable")]
        k_ = mesh.cells.shape[1]
        e = np.concatenate([mesh.cells[:, [i, (i + 1) % k_]] for i in range(k_)])
        on = np.abs(X[e, 0]).max(axis=1) < tol
        e = e[on]
        es = np.sort(e, axis=1)
        _, inv_, cnt = np.unique(es, axis=0, return_inverse=True, return_counts=True)
        e = e[cnt[inv_.ravel()] == 1]                  # outline edges only
        pos = np.full(mesh.n_nodes, -1, np.int64)
        pos[order] = np.arange(order.size)
        w = np.zeros(order.size)
        half = 0.5 * np.abs(X[e[:, 1], 1] - X[e[:, 0], 1])
        np.add.at(w, pos[e[:, 0]], half)
        np.add.at(w, pos[e[:, 1]], half)
        pd, pw = 2 * order, w
        cen = mesh.centroids()
        gx = Lx - a
        gauge = np.flatnonzero(np.abs(cen[:, 0] - gx) <= 0.5 * a)
    return Boundary(np.asarray(fixed, np.int64), np.asarray(moved, np.int64), sign, pd, pw, gauge, gx)


def static_stiffness(mesh: LayerMesh, ops: Operators, C: np.ndarray, load: LoadSpec) -> float | None:
    """Linear static stiffness of the loaded structure (N/m per m: load per unit displacement of
    the moved dofs); None for the impulse (no displacement control)."""
    from scipy.sparse.linalg import spsolve
    bc = boundary(mesh, load)
    if bc.moved.size == 0:
        return None
    K = ops.stiffness(C)
    nd = 2 * mesh.n_nodes
    pres = np.union1d(bc.fixed, bc.moved)
    free = np.setdiff1d(np.arange(nd), pres)
    u = np.zeros(nd)
    u[bc.moved] = bc.sign * 1.0
    rhs = -(K[free][:, pres] @ u[pres])
    u[free] = spsolve(K[free][:, free].tocsc(), rhs)
    f = K @ u
    return float(bc.sign * f[bc.moved].sum())


@dataclass
class ModelRun:
    """One model's run: curves (t, displacement, load / gauge stress, energies), the final law
    state (damage per element), first damage / failure (time, x, y), timing, sizes, and the
    damage per element when the first failure was detected (None without a failure)."""

    curves: dict
    omega: np.ndarray
    failed: np.ndarray
    first_damage: dict | None
    first_failure: dict | None
    wall_s: float
    steps: int
    dt: float
    info: dict
    omega_first_failure: np.ndarray | None = None
    fracture: dict | None = None


class _Points:
    """The material points of one rank: a contiguous block [r0, r1) of the points (whole
    elements, element order), its law and state. Each update one all-gather gives every rank
    the stresses of all points (point order) and the damaged-point counts; every rank then
    computes the one force product ST sig (each row summed in the same order as on one rank),
    or with split_rows its contiguous block of rows, gathered in a second exchange. Either way
    the nodal forces, and so the curves, do not depend on the rank count (owner computes +
    all-gather; the node update itself is replicated)."""

    def __init__(self, ops: Operators, law, comm, split_rows: bool = False):
        self.comm = comm
        size = 1 if comm is None else comm.size
        rank = 0 if comm is None else comm.rank
        m = ops.m
        # contiguous blocks of whole elements (points of one element stay on one rank)
        per = m // ops.n_elem
        eb = np.linspace(0, ops.n_elem, size + 1).round().astype(np.int64)
        self.bounds = eb * per
        self.r0, self.r1 = int(self.bounds[rank]), int(self.bounds[rank + 1])
        self.counts = np.diff(self.bounds)
        self.parallel = size > 1
        self.m = m
        nb = np.linspace(0, ops.n, size + 1).round().astype(np.int64)
        self.dof_bounds = 2 * nb
        self.d0, self.d1 = int(self.dof_bounds[rank]), int(self.dof_bounds[rank + 1])
        self.ST = ops.ST
        if self.parallel:
            own = np.arange(self.r0, self.r1)
            self.law = law.take(own)
            rows = np.concatenate([own, m + own, 2 * m + own])
            self.Se = ops.Se[rows].tocsr()
            self.STr = ops.ST[self.d0:self.d1].tocsr()
            self.fi = np.zeros(2 * ops.n)
        else:
            self.law, self.Se = law, ops.Se
        self.n = self.r1 - self.r0
        self.eps = np.zeros((3, self.n))
        self.sig_own = np.zeros((3, self.n))
        self.sig = np.zeros((3, m)) if self.parallel else self.sig_own
        self.state = self.law.initial_state()
        self._cnt = 3 * self.counts + 1
        self._dsp = np.concatenate([[0], np.cumsum(self._cnt)[:-1]])
        self._buf = np.zeros(int(self._cnt.sum()))
        self._send = np.zeros(3 * self.n + 1)
        self._n_damaged = 0
        self.split_rows = split_rows

    def set_operators(self, ops: Operators) -> None:
        """New strain / force operators on the same material points (after a node duplication:
        the elements and their order are unchanged, only their nodes are renumbered)."""
        if ops.m != self.m:
            raise InputError("material points after a remesh", ops.m, f"{self.m} (the same elements)")
        self.ST = ops.ST
        if self.parallel:
            own = np.arange(self.r0, self.r1)
            m = self.m
            self.Se = ops.Se[np.concatenate([own, m + own, 2 * m + own])].tocsr()
            nb = np.linspace(0, ops.n, self.counts.size + 1).round().astype(np.int64)
            self.dof_bounds = 2 * nb
            rank = self.comm.rank
            self.d0, self.d1 = int(self.dof_bounds[rank]), int(self.dof_bounds[rank + 1])
            self.STr = ops.ST[self.d0:self.d1].tocsr()
            self.fi = np.zeros(2 * ops.n)
        else:
            self.Se = ops.Se

    def update(self, u):
        """Strains of the own points, their law update (in place), and the stresses of all points."""
        self.eps[:] = (self.Se @ u).reshape(3, self.n)
        self.law.update(self.eps.T, self.state, out=self.sig_own.T, inplace=True)
        if self.parallel:
            # one exchange: the own stresses and the own damaged-point count (the step control)
            from mpi4py import MPI
            self._send[:-1] = self.sig_own.ravel()
            self._send[-1] = self.state.damaged.size
            self.comm.Allgatherv(self._send, [self._buf, self._cnt, self._dsp, MPI.DOUBLE])
            for q in range(self.counts.size):
                o0, o1, d = self.bounds[q], self.bounds[q + 1], self._dsp[q]
                self.sig[:, o0:o1] = self._buf[d:d + 3 * (o1 - o0)].reshape(3, o1 - o0)
            self._n_damaged = int(self._buf[self._dsp + self._cnt - 1].sum())
        return self.sig

    def forces(self, u):
        """Internal nodal forces of all dofs at the displacement u (the same on every rank)."""
        sig = self.update(u)
        if not (self.parallel and self.split_rows):
            return self.ST @ sig.ravel()
        from mpi4py import MPI
        fo = self.STr @ sig.ravel()
        db = self.dof_bounds
        self.comm.Allgatherv(fo, [self.fi, np.diff(db), db[:-1], MPI.DOUBLE])
        return self.fi.copy()

    def gather(self, a):
        """A per-point array of the own points -> the array of all points (point order)."""
        if not self.parallel:
            return np.asarray(a)
        from mpi4py import MPI
        a = np.ascontiguousarray(a)
        if a.dtype == bool:
            return self.gather(a.astype(np.uint8)).astype(bool)
        out = np.empty(self.m, dtype=a.dtype)
        mt = {np.dtype(np.float64): MPI.DOUBLE, np.dtype(np.uint8): MPI.UNSIGNED_CHAR}[a.dtype]
        self.comm.Allgatherv(a, [out, self.counts, self.bounds[:-1], mt])
        return out

    def any_damaged(self) -> bool:
        """Has any point (of any rank) damage (at the last update)?"""
        return bool(self._n_damaged if self.parallel else self.state.damaged.size)

    def damaged_indices(self) -> np.ndarray:
        """Sorted indices (all points) of the damaged points."""
        i = np.sort(np.asarray(self.state.damaged, np.int64)) + self.r0
        if self.parallel:
            i = np.concatenate(self.comm.allgather(i))
        return i

    def psi(self):
        """Free energy density of all points (Pa)."""
        return self.gather(self.law.energy_density(np.ascontiguousarray(self.eps.T), self.state))

    def dissipation(self):
        """Dissipated energy density of all points (Pa)."""
        return self.gather(self.law.dissipation_density(self.state))

    def failed(self, residual: float = 1e-3, damaged_only: bool = False):
        """Failed flags of all points: f(kappa) <= residual f_t (damaged_only: look at the damaged
        points only, the only ones that can have failed)."""
        cand = self.state.damaged if damaged_only else None
        return self.gather(np.asarray(self.law.failed(self.state, residual, cand), bool))

    def crack_angles(self):
        """Crack normal angle of all points (rad, NaN undamaged)."""
        return self.gather(np.asarray(self.law.crack_angles(np.ascontiguousarray(self.eps.T), self.state), float))

    def omega(self):
        """Damage of all points."""
        return self.gather(np.asarray(self.state.omega, float))


class LayerFracture:
    """Discrete fracture of a triangle layer in the layer engine (the resolved model): the RVE's
    criterion and insertion (`rvehom.crack`: failed points -> `topology.open_failed_cells` ->
    node duplication of the ORIGINAL mesh with the cumulative set of opened facets) and its
    penalty contact (`contact.PenaltyContact` on the face pairs, state carried by
    `contact.transfer_contact`). Not periodic: a layer's outline is a free boundary or a grip,
    and boundary edges never open. Every rank holds the whole mesh and runs the same numpy
    steps on gathered arrays, so the split (and the curves) do not depend on the rank count.
    E per cell from the law's (lambda, mu); h = sqrt(2 area), as the RVE's FractureHook."""

    def __init__(self, mesh: LayerMesh, law, params):
        from .crack.topology import build_topology, cell_areas
        if mesh.cells.shape[1] != 3:
            raise InputError("layer fracture mesh", f"{mesh.cells.shape[1]}-node elements",
                             "P1 triangles (the resolved, tiled mesh)")
        self.params = params
        self.mesh0 = mesh
        self.topo = build_topology(mesh.cells, mesh.X)
        lam, mu = np.asarray(law.tensile.lam, float), np.asarray(law.tensile.mu, float)
        self.E_cell = mu * (3.0 * lam + 2.0 * mu) / (lam + mu)
        self.h_cell = np.sqrt(2.0 * cell_areas(mesh.cells, mesh.X))
        self.opened = np.zeros(0, np.int64)
        self.processed = np.zeros(mesh.n_cells, bool)
        self.split = None
        self.cells_cur = mesh.cells
        self.contact = None
        self.events: list[dict] = []
        self.work = 0.0                 # work of the contact forces on the crack faces, J/m (ledger)
        self.stiffness_ratio = 1.0      # lambda_max(M^-1 (K + K_c)) / lambda_max(M^-1 K)

    def check(self, pts: _Points, t: float, step: int):
        """An insertion event at this step: (prev, split) with prev the previous node of every
        new node, or None (nothing new has failed, or nothing new opens). Collective."""
        from .crack.topology import open_failed_cells
        failed = pts.failed(self.params.residual, damaged_only=True)
        cid = np.flatnonzero(failed & ~self.processed)
        if cid.size == 0:
            return None
        t0 = time.perf_counter()
        ang = pts.crack_angles()[cid]
        ev = open_failed_cells(self.topo, self.opened, self.processed, cid, ang, self.params.continue_cos,
                               self.params.shadow_cos, self.params.max_per_event)
        if ev is None:
            return None
        f, opened, split = ev
        prev = np.empty(len(split.coords), np.int64)
        prev[split.cells.ravel()] = self.cells_cur.ravel()
        self.events.append({"t": float(t), "step": int(step), "new_facets": int(len(f)),
                            "opened_facets": int(len(opened)), "new_nodes": int(split.n_new_nodes),
                            "nodes": int(len(split.coords)), "time_s": time.perf_counter() - t0})
        self.opened, self.split, self.cells_cur = opened, split, split.cells
        return prev, split

    def new_contact(self, split, m_node, u) -> np.ndarray:
        """The contact on the new pairs (state of the old matched pairs carried over); returns
        the pair forces now on the body (nd,), N/m: the carried pairs' last forces."""
        from .crack.contact import PenaltyContact, transfer_contact
        old = self.contact
        new = PenaltyContact(split.pairs, split.coords, m_node, self.E_cell, self.h_cell, self.params.contact)
        transfer_contact(old, new, None if old is None else self._facets, split.pairs.facet, u.reshape(-1, 2))
        self.contact, self._facets = new, split.pairs.facet
        f = np.zeros((len(split.coords), 2))
        np.add.at(f, new.j, new.F)
        np.add.at(f, new.i, -new.F)
        return f.ravel()

    def spring_matrix(self, nd: int) -> sp.csr_matrix:
        """K_c (nd x nd): every live pair closed, isotropic max(k_n, k_t) / (damping reduction)^2
        (the stiffness the RVE's dt_crit power iteration takes, CrackContact.linear_stiffness)."""
        pc = self.contact
        k = np.maximum(pc.kn, pc.kt) / pc.damping_dt_factor() ** 2
        r, c, v = [], [], []
        for d in (0, 1):
            i, j = 2 * pc.i + d, 2 * pc.j + d
            r += [i, j, i, j]
            c += [i, j, j, i]
            v += [k, k, -k, -k]
        return sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(nd, nd))

    def coupled_ratio(self, ops: Operators, C: np.ndarray, comm) -> float:
        """lambda_max(M^-1 (K + K_c)) / lambda_max(M^-1 K) (Lanczos, fixed start; rank 0's value
        on every rank), K the undamaged stiffness: scales the element bound of the stable step."""
        from scipy.sparse.linalg import eigsh
        ratio = None
        if comm is None or comm.rank == 0:
            s = sp.diags(1.0 / np.sqrt(ops.m_dof))
            A0 = (s @ ops.stiffness(C) @ s).tocsr()
            A1 = (A0 + s @ self.spring_matrix(A0.shape[0]) @ s).tocsr()
            v0 = np.ones(A0.shape[0])
            l0 = eigsh(A0, k=1, which="LA", tol=1e-6, v0=v0, return_eigenvectors=False)[0]
            l1 = eigsh(A1, k=1, which="LA", tol=1e-6, v0=v0, return_eigenvectors=False)[0]
            ratio = max(1.0, float(l1 / l0))
        if comm is not None and comm.size > 1:
            ratio = comm.bcast(ratio, root=0)
        self.stiffness_ratio = ratio
        return ratio

    def summary(self) -> dict:
        """Counts, crack length and contact accounts for layer.json (J/m, m)."""
        pc = self.contact
        p = self.split.pairs if self.split is not None else None
        live = 0 if pc is None else len(pc)
        stored = 0.0 if pc is None else float(pc.stored)
        diss = 0.0 if pc is None else float(pc.dissipated)
        return {"enabled": True, "opened_facets": int(len(self.opened)), "events": len(self.events),
                "crack_length_m": float(np.sum(p.length)) if p is not None else 0.0,
                "nodes_added": int(0 if self.split is None else self.split.n_new_nodes),
                "contact_pairs": int(0 if pc is None else len(pc.i)), "contact_pairs_live": int(live),
                "contact_work": float(self.work), "contact_stored": stored, "contact_dissipated": diss,
                "contact_energy_gain": float(self.work - stored - diss),
                "contact_closed_pairs": int(0 if pc is None else pc.n_closed),
                "contact_max_penetration_m": float(0.0 if pc is None else pc.max_penetration),
                "contact_stiffness_ratio": float(self.stiffness_ratio),
                "time_events_s": float(sum(e["time_s"] for e in self.events)),
                "event_log": self.events,
                "params": dataclasses.asdict(self.params)}


def run_model(mesh: LayerMesh, law, rho_cell: np.ndarray, load: LoadSpec, progress=None, comm=None,
              split_rows: bool = False, fracture=None) -> ModelRun:
    """Run one model of the layer to load.t_end (explicit central differences).

    law: on the material points of Operators(mesh) (one per triangle; 4 per quadrilateral);
    comm: an MPI communicator to distribute the law updates over its ranks (contiguous blocks
    of elements; every rank gathers all stresses and assembles and integrates the same nodal
    forces in the same order: the curves do not depend on the rank count), or None (serial);
    split_rows: each rank computes its block of the force rows and they are gathered (two
    exchanges per step), or False: every rank computes all rows (one exchange per step);
    fracture: a crack.hook.FractureParams (triangle meshes): every `every` steps the failed
    points open facets (LayerFracture: node duplication, penalty contact on the faces; the
    boundary conditions are re-found on the new nodes by place), or None (smeared only)."""
    t0 = time.perf_counter()
    ops = Operators(mesh, rho_cell)
    C = law.stiffness()
    lam_max = ops.element_bound(C, rho_cell)
    dt = dt0 = load.dt_factor * 2.0 / math.sqrt(lam_max)
    bc = boundary(mesh, load)
    nd = 2 * mesh.n_nodes
    inv_m = 1.0 / ops.m_dof
    u, v = np.zeros(nd), np.zeros(nd)
    pts = _Points(ops, law, comm, split_rows)
    sig = pts.sig
    alpha = load.damping
    cen = ops.pt_xy
    keys = ("t", "disp", "load", "gauge_sxx", "W_int", "E_kin", "W_ext", "D", "D_visc")
    rows = {k: [] for k in keys}
    first_d = first_f = None
    f_ext = np.zeros(nd)
    W_ext = D_visc = 0.0
    u_prev = u.copy()
    area = ops.area
    gauge = np.flatnonzero(np.isin(ops.pt_elem, bc.gauge)) if bc.gauge.size else bc.gauge
    frac = None if fracture is None else LayerFracture(mesh, law, fracture)
    fc = fc_prev = None                       # contact forces on the body (nd,), once pairs exist
    if frac is not None:
        keys = keys + ("W_contact", "contact_stored", "contact_dissipated", "opened_facets")
        rows = {k: [] for k in keys}

    def forces(t):
        fi = pts.forces(u)
        f_ext[:] = 0.0
        if bc.pressure_dofs.size:
            f_ext[bc.pressure_dofs] = load.pulse(t) * bc.pressure_w
        return fi

    def record(t, fi, vk):
        rows["t"].append(t)
        rows["disp"].append(load.displacement(t) if bc.moved.size else 0.0)
        if fc is not None:
            fi = fi - fc                      # the grip's reaction: internal minus contact forces
        rows["load"].append(float(bc.sign * fi[bc.moved].sum()) if bc.moved.size else 0.0)
        rows["gauge_sxx"].append(float(np.dot(sig[0, gauge], area[gauge]) / area[gauge].sum())
                                 if gauge.size else 0.0)
        rows["W_int"].append(float(np.dot(pts.psi(), area)))
        rows["E_kin"].append(float(0.5 * np.dot(ops.m_dof * vk, vk)))   # v at the full step
        rows["W_ext"].append(W_ext)
        rows["D"].append(float(np.dot(pts.dissipation(), area)))
        rows["D_visc"].append(D_visc)
        if frac is not None:
            pc = frac.contact
            rows["W_contact"].append(frac.work)
            rows["contact_stored"].append(0.0 if pc is None else float(pc.stored))
            rows["contact_dissipated"].append(0.0 if pc is None else float(pc.dissipated))
            rows["opened_facets"].append(float(len(frac.opened)))

    fi = forces(0.0)
    record(0.0, fi, v)
    # leapfrog with a variable step: v at half steps, prescribed dofs take the prescribed velocity;
    # the step drops to dt_factor_damaged / dt_factor of itself at the first damage (softening)
    h = min(dt, load.t_end)
    dt_dam = dt_dam0 = dt if load.dt_factor_damaged is None else dt * min(1.0, load.dt_factor_damaged / load.dt_factor)
    a_ = (f_ext - fi) * inv_m
    v += 0.5 * h * a_
    v[bc.fixed] = 0.0
    if bc.moved.size:
        v[bc.moved] = bc.sign * load.velocity(0.5 * h)
    pres = np.concatenate([bc.fixed, bc.moved])
    f_prev = f_ext.copy()
    dt_out = load.t_end / max(1, int(load.n_out))
    next_out = dt_out
    t, k, t_end = 0.0, 0, load.t_end
    done = False
    damaged = False
    n_damaged = 0
    omega_ff = None
    while not done:
        k += 1
        u_prev[:] = u
        u += h * v
        t += h
        done = t >= t_end * (1.0 - 1e-12)
        if bc.moved.size:
            u[bc.moved] = bc.sign * load.displacement(t)
        u[bc.fixed] = 0.0
        fi = forces(t)
        damaged = damaged or pts.any_damaged()     # damage never heals: one check per step until then
        h_new = dt_dam if damaged else dt
        h_new = min(h_new, max(t_end - t, 1e-3 * h_new))
        hm_ = 0.5 * (h + h_new)
        if fc is not None:                         # contact at u_{n+1}, damping on the half-step v
            fc = frac.contact.forces(u.reshape(-1, 2), v.reshape(-1, 2), h).ravel()
            a_ = (f_ext + fc - fi) * inv_m
            frac.work -= 0.5 * float(np.dot(fc_prev + fc, u - u_prev))
            fc_prev = fc
        else:
            a_ = (f_ext - fi) * inv_m
        v_old = v.copy()
        if alpha > 0:
            v[:] = ((1.0 - 0.5 * alpha * hm_) * v + hm_ * a_) / (1.0 + 0.5 * alpha * hm_)
            vm = 0.5 * (v + v_old)
            vm[pres] = 0.0
            D_visc += alpha * hm_ * float(np.dot(ops.m_dof * vm, vm))
        else:
            v += hm_ * a_
        v[bc.fixed] = 0.0
        if bc.moved.size:
            v[bc.moved] = bc.sign * load.velocity(t + 0.5 * h_new)
        # work of the applied loads and of the reactions at the prescribed dofs (f_int + inertia
        # there), trapezoid over the step's displacement increment
        react = np.zeros(nd)
        react[pres] = fi[pres] + ops.m_dof[pres] * (v[pres] - v_old[pres]) / hm_
        if fc is not None:
            react[pres] -= fc[pres]
        fnow = f_ext + react
        W_ext += 0.5 * float(np.dot(f_prev + fnow, u - u_prev))
        f_prev = fnow
        if damaged and (first_d is None or first_f is None):
            if first_d is None:
                i = pts.damaged_indices()
                first_d = {"t": t, "x": float(cen[i, 0].mean()), "y": float(cen[i, 1].mean()), "cells": int(i.size)}
            if first_f is None and k % 5 == 0:
                fl = np.flatnonzero(pts.failed())
                if fl.size:
                    first_f = {"t": t, "x": float(cen[fl, 0].mean()), "y": float(cen[fl, 1].mean()),
                               "cells": int(fl.size)}
                    omega_ff = ops.to_elements(pts.omega())
        if t >= next_out * (1.0 - 1e-9) or done:
            next_out += dt_out * max(1.0, math.floor((t - next_out) / dt_out + 1.0))
            record(t, fi, (h_new * v_old + h * v) / (h + h_new))
            if not np.isfinite(rows["load"][-1]) or not np.isfinite(rows["E_kin"][-1]):
                from .errors import SimulationError
                raise SimulationError(f"layer {mesh.kind}: non-finite state at t = {t:.3e} s")
            if progress is not None and len(rows["t"]) % 100 == 0:
                n_damaged = int(pts.damaged_indices().size)
                progress(f"  {mesh.kind}: step {k}, t {t:.3e} s of {t_end:.3e} s, damaged {n_damaged}"
                         + (f", opened facets {len(frac.opened)}" if frac is not None else ""))
        if frac is not None and damaged and not done and k % frac.params.every == 0:
            ev = frac.check(pts, t, k)
            if ev is not None:
                # node duplication: the same elements (and material points) on split nodes; u, v
                # copied to the copies (exact); the operators, masses and boundary dofs re-found
                # on the new nodes by place; the last step's reaction and contact forces rebuilt
                # in the new numbering, so the trapezoid work terms of the next step stay exact
                prev, split = ev
                mesh = dataclasses.replace(mesh, X=split.coords, cells=split.cells,
                                           info={**mesh.info, "opened_facets": int(len(frac.opened))})
                ops = Operators(mesh, rho_cell)
                bc = boundary(mesh, load)
                nd = 2 * mesh.n_nodes
                dof = (2 * prev[:, None] + np.arange(2)).ravel()
                u, v, u_prev, v_old = u[dof], v[dof], u_prev[dof], v_old[dof]
                inv_m = 1.0 / ops.m_dof
                pres = np.concatenate([bc.fixed, bc.moved])
                pts.set_operators(ops)
                fc = frac.new_contact(split, ops.m_node, u)
                fc_prev = fc
                fi = ops.ST @ sig.ravel()
                f_ext = np.zeros(nd)
                if bc.pressure_dofs.size:
                    f_ext[bc.pressure_dofs] = load.pulse(t) * bc.pressure_w
                react = np.zeros(nd)
                react[pres] = fi[pres] - fc[pres] + ops.m_dof[pres] * (v[pres] - v_old[pres]) / hm_
                f_prev = f_ext + react
                ratio = frac.coupled_ratio(ops, C, comm)
                dt_c = load.dt_factor * 2.0 / math.sqrt(lam_max * ratio)
                dt, dt_dam = min(dt, dt_c), min(dt_dam, dt_c)
        h = h_new
    nsteps = k
    wall = time.perf_counter() - t0
    if pts.parallel:
        wall = float(comm.allreduce(wall, op=__import__("mpi4py").MPI.MAX))
    curves = {k: np.asarray(v_) for k, v_ in rows.items()}
    omega = ops.to_elements(pts.omega())
    failed = ops.to_elements(pts.failed(), "any")
    fr = None
    if frac is not None:
        fr = frac.summary()
        fr["energy_balance_error_independent"] = energy_error(curves, independent=True)
        fr["dt_final_s"], fr["dt_damaged_final_s"] = dt, dt_dam
        fr["final"] = {"cells": mesh.cells, "coords": mesh.X, "u": u.reshape(-1, 2).copy(),
                       "crack_nodes": _crack_nodes(frac.split)}
    return ModelRun(curves, omega, failed, first_d, first_f, wall, nsteps, dt0,
                    {"nodes": mesh.n_nodes, "triangles": mesh.n_cells, "elements": mesh.n_cells,
                     "element": "tri" if mesh.cells.shape[1] == 3 else "quad", "points": ops.m,
                     "ranks": 1 if comm is None else comm.size, "dt_s": dt0,
                     "dt_damaged_s": dt_dam0, "steps": nsteps,
                     "lambda_max_element": lam_max, "energy_balance_error": energy_error(curves),
                     "snapback_reduced_triangles": int(law.tensile.n_snapback),
                     "G_f_range_N_per_m": _range(law.tensile.G_f[law.tensile.brittle]),
                     "f_t_eff_range_Pa": _range(law.tensile.f_t[law.tensile.brittle])}, omega_ff, fr)


def _range(a):
    return [float(a.min()), float(a.max())] if a.size else None


def _crack_nodes(split) -> np.ndarray:
    """(k, 2, 2) node ids [[a1, b1], [a2, b2]] of both faces of each opened facet."""
    if split is None or len(split.pairs) == 0:
        return np.zeros((0, 2, 2), np.int64)
    p = split.pairs
    return np.stack([np.c_[p.a1, p.b1], np.c_[p.a2, p.b2]], axis=1)


def energy_error(c: dict, independent: bool = False) -> float:
    """max |W_int + E_kin + D + D_visc (+ W_contact) - W_ext| / max(W_ext, the sum) over the run;
    W_contact (with fracture) is the work of the contact forces, or with independent=True the
    contact's own accounts (stored + friction/damping dissipated) instead."""
    tot = c["W_int"] + c["E_kin"] + c["D"] + c["D_visc"]
    if "W_contact" in c:
        tot = tot + (c["contact_stored"] + c["contact_dissipated"] if independent else c["W_contact"])
    scale = max(float(np.max(np.abs(c["W_ext"]))), float(np.max(np.abs(tot))), 1e-300)
    return float(np.max(np.abs(tot - c["W_ext"])) / scale)


# ----------------------------------------------------------------------------------------
# the two models and their comparison
# ----------------------------------------------------------------------------------------

def resolved_model(rve_arrays_, materials, nx: int, ny: int, law: str = "linear"):
    """(mesh, law, rho per triangle) of the resolved layer: tiled cell, phase laws."""
    X, cells, tag, _, lengths = rve_arrays_
    mesh = tile(X, _orient(X, cells), tag, lengths, nx, ny)
    area = mesh.areas()
    by_tag = materials.by_tag()
    cl = from_materials(by_tag, mesh.tag, area, law=law, warn=False)
    rho = np.zeros(mesh.n_cells)
    for t, mat in by_tag.items():
        rho[mesh.tag == t] = mat.rho
    return mesh, cl, rho


def homogenised_model(params: HomogenisedParams, lengths, nx: int, ny: int, per_cell: int = 2,
                      law: str = "linear", mesh: LayerMesh | None = None, band: str = "strength",
                      element: str = "tri"):
    """(mesh, law on its material points, rho per element) of the homogenised layer (coarse
    rectangle of `element`s unless mesh). Crack band: sqrt(2 area) on triangles, sqrt(area) (the
    side) on quadrilaterals (for all 4 points of the element)."""
    mesh = rectangle(lengths, nx, ny, per_cell, element) if mesh is None else mesh
    ae = mesh.areas()
    if mesh.cells.shape[1] == 4:
        k = len(_GAUSS_Q4)
        hl = params.law(np.repeat(ae / k, k), h=np.repeat(np.sqrt(ae), k), law=law, warn=False, band=band)
    else:
        hl = params.law(ae, law=law, warn=False, band=band)
    return mesh, hl, np.full(mesh.n_cells, params.rho)


def initial_slope(disp, load, frac: float = 0.3) -> float | None:
    """Least-squares slope through the origin of load vs displacement up to frac x peak load
    (after the ramp's first tenth); None when undetermined."""
    disp, load = np.asarray(disp), np.asarray(load)
    if load.size < 3 or np.max(load) <= 0:
        return None
    ip = int(np.argmax(load))
    sel = (np.arange(load.size) <= ip) & (load <= frac * load[ip]) & (disp > 0)
    if np.count_nonzero(sel) < 3:
        sel = (np.arange(load.size) <= ip) & (disp > 0)
    d, f = disp[sel], load[sel]
    den = float(np.dot(d, d))
    return float(np.dot(d, f) / den) if den > 0 else None


def summary(run: ModelRun, load: LoadSpec, static_K: float | None) -> dict:
    """Measures of one model: static and curve stiffness, peak load and its displacement, gauge
    stress extremes, first damage / failure."""
    c = run.curves
    out = {"stiffness_static_N_per_m2": static_K, "wall_s": run.wall_s, **run.info,
           "first_damage": run.first_damage, "first_failure": run.first_failure,
           "failed_triangles": int(np.count_nonzero(run.failed)),
           "damaged_triangles": int(np.count_nonzero(run.omega > 0))}
    if run.fracture is not None:
        out["fracture"] = {k: v for k, v in run.fracture.items() if k != "final"}
    if load.kind != "impulse":
        ip = int(np.argmax(c["load"]))
        out.update({"stiffness_curve_N_per_m2": initial_slope(c["disp"], c["load"]),
                    "peak_load_N_per_m": float(c["load"][ip]), "disp_at_peak_m": float(c["disp"][ip]),
                    "t_at_peak_s": float(c["t"][ip]),
                    # the peak is a real one when the load fell by 10 % after it before t_end
                    "peak_reached": bool(c["load"][ip] > 0 and np.min(c["load"][ip:]) < 0.9 * c["load"][ip])})
    else:
        out.update({"gauge_min_Pa": float(np.min(c["gauge_sxx"])), "gauge_max_Pa": float(np.max(c["gauge_sxx"])),
                    "t_gauge_max_s": float(c["t"][int(np.argmax(c["gauge_sxx"]))])})
    return out


def _rel(h, r):
    if h is None or r is None or r == 0:
        return None
    return float((h - r) / abs(r))


def compare(res: dict, hom: dict, lengths) -> dict:
    """Relative errors homogenised vs resolved ((h - r)/|r|); place errors relative to Lx."""
    e = {}
    for name, key in (("stiffness", "stiffness_static_N_per_m2"), ("stiffness_curve", "stiffness_curve_N_per_m2"),
                      ("peak_load", "peak_load_N_per_m"), ("disp_at_peak", "disp_at_peak_m"),
                      ("gauge_max", "gauge_max_Pa"), ("gauge_min", "gauge_min_Pa")):
        if key in res and key in hom:
            e[name] = _rel(hom[key], res[key])
    for ev in ("first_damage", "first_failure"):
        r, h = res.get(ev), hom.get(ev)
        e[f"{ev}_time"] = _rel(h["t"], r["t"]) if (r and h) else None
        e[f"{ev}_x_over_Lx"] = float((h["x"] - r["x"]) / lengths[0]) if (r and h) else None
    return e


def check_fracture(fracture, model: str) -> None:
    """Refuse what the layer's discrete fracture does not do: the homogenised model alone (it keeps
    its crack-band law), the buffer-zone contact search (partner node-to-node contact only)."""
    if fracture is None:
        return
    from .crack.hook import FractureParams
    if not isinstance(fracture, FractureParams):
        raise InputError("layer fracture", type(fracture).__name__, "a rvehom.crack.hook.FractureParams or None")
    if model == "homogenised":
        raise InputError("--fracture with --model", model, "resolved or both",
                         "discrete fracture is for the resolved (tiled) model; the homogenised model keeps its "
                         "crack-band law")
    if fracture.contact.search:
        raise InputError("layer fracture contact search", True, "false (the layer has partner node-to-node "
                         "contact only)")


def run_layer(rve, materials, params_fn, nx: int, ny: int, load: LoadSpec, model: str = "both",
              per_cell: int = 2, hom_mesh: str = "coarse", law: str = "linear", band: str = "strength",
              progress=None, element: str = "tri", comm=None, fracture=None) -> dict:
    """Both (or one) models of the layer: {mesh, runs, summaries, errors, wall_s, speedup}.

    rve: a serial RVEMesh; params_fn(): the HomogenisedParams (called only when the homogenised
    model runs); hom_mesh "coarse" (rectangle of `element`s, per_cell per cell side: ELEMENTS)
    or "tiled" (the resolved mesh, for checks); comm: the ranks that share each model's law
    updates (default MPI.COMM_WORLD; every rank holds the meshes and the results, the curves
    do not depend on the rank count: see run_model); fracture: a crack.hook.FractureParams for
    discrete fracture in the resolved model (the homogenised model keeps its crack band), or None."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD if comm is None else comm
    if model not in MODELS:
        raise InputError("--model", model, f"one of {MODELS}")
    check_fracture(fracture, model)
    if hom_mesh not in ("coarse", "tiled"):
        raise InputError("layer hom_mesh", hom_mesh, "'coarse' or 'tiled'")
    arrs = rve_arrays(rve)
    lengths = arrs[4]
    out = {"runs": {}, "summaries": {}, "meshes": {}}
    res_mesh = None
    if model in ("resolved", "both") or hom_mesh == "tiled":
        res_mesh, res_law, res_rho = resolved_model(arrs, materials, nx, ny, law)
    if model in ("resolved", "both"):
        Ks = static_stiffness(res_mesh, Operators(res_mesh, res_rho), res_law.stiffness(), load)
        r = run_model(res_mesh, res_law, res_rho, load, progress, comm, fracture=fracture)
        out["runs"]["resolved"] = r
        out["summaries"]["resolved"] = summary(r, load, Ks)
        out["meshes"]["resolved"] = res_mesh
    if model in ("homogenised", "both"):
        params = params_fn()
        hm, hlaw, hrho = homogenised_model(params, lengths, nx, ny, per_cell, law, band=band,
                                           mesh=dataclasses.replace(res_mesh, kind="homogenised")
                                           if hom_mesh == "tiled" else None, element=element)
        Kh = static_stiffness(hm, Operators(hm, hrho), hlaw.stiffness(), load)
        r = run_model(hm, hlaw, hrho, load, progress, comm)
        out["runs"]["homogenised"] = r
        out["summaries"]["homogenised"] = summary(r, load, Kh)
        if fracture is not None:
            out["summaries"]["homogenised"]["fracture"] = {
                "enabled": False, "note": "crack band (smeared) law: the homogenised model has no discrete cracks"}
        out["meshes"]["homogenised"] = hm
        out["params"] = params.to_dict()
    if model == "both":
        rs, hs = out["summaries"]["resolved"], out["summaries"]["homogenised"]
        out["errors"] = compare(rs, hs, (nx * lengths[0], ny * lengths[1]))
        out["speedup"] = rs["wall_s"] / hs["wall_s"] if hs["wall_s"] > 0 else None
    out["wall_s"] = {k: s["wall_s"] for k, s in out["summaries"].items()}
    out["ranks"] = comm.size
    out["lengths"] = [nx * lengths[0], ny * lengths[1]]
    out["cell_lengths"] = list(lengths)
    return out


def mean_density(rve_arrays_, materials) -> float:
    """Area-averaged density of the cell (kg/m^3)."""
    X, cells, tag, _, _ = rve_arrays_
    a = np.abs(_signed_areas(X, cells))
    rho = np.zeros(tag.size)
    for t, mat in materials.by_tag().items():
        rho[tag == t] = mat.rho
    return float(np.dot(a, rho) / a.sum())


# ----------------------------------------------------------------------------------------
# scenes and outputs
# ----------------------------------------------------------------------------------------

#: keys of the scene tables
SCENE_TABLES = {"cell", "materials", "layer", "card", "fracture"}
LAYER_KEYS = {"nx", "ny", "load", "rate", "pressure", "duration", "t_end", "ramp", "patch", "damping",
              "dt_factor", "dt_factor_damaged", "n_out", "per_cell", "hom_mesh", "band", "softening", "element",
              "fracture"}
CARD_KEYS = {"file", "mohr_coulomb", "GC_ratio", "strain_rate", "sigma_t", "G_f", "rho", "c", "phi_deg"}


@dataclass(frozen=True)
class LayerScene:
    """A layer scene (TOML, SI): the cell source, the phases, the layer and its load, the card
    (a card.json file, or inline parameters), and the scene's provenance."""

    source: object
    materials: object
    nx: int
    ny: int
    load: LoadSpec
    per_cell: int
    hom_mesh: str
    band: str
    softening: str
    card: dict | None
    card_where: str
    mohr_coulomb: bool
    GC_ratio: float
    inputs: dict
    strain_rate: float | None = None
    element: str = "tri"
    fracture: object = None        # crack.hook.FractureParams ([layer] fracture = true) or None


def load_layer_scene(path) -> LayerScene:
    """Read and check a layer scene file (see docs/layer.md)."""
    from pathlib import Path

    from . import provenance
    from .materials import load_materials
    from .source import MeshSource
    data, sha = provenance.read_toml(path, "SCENE.toml")
    base = Path(path).resolve().parent
    bad = set(data) - SCENE_TABLES
    if bad:
        raise InputError(f"{path} tables", sorted(bad), f"a subset of {sorted(SCENE_TABLES)}")
    cell = dict(data.get("cell") or {})
    if "mesh" in cell:
        cell["file"] = cell.pop("mesh")
    source = MeshSource.from_table(cell, base, where=f"{path} [cell]")
    mats = data.get("materials") or {}
    materials = load_materials(None, mats, override_name=f"{path} [materials.{{phase}}] {{key}}")
    lay = data.get("layer")
    if not isinstance(lay, dict):
        raise InputError(f"{path} [layer]", lay, "a table with nx, ny, load and its parameters")
    bad = set(lay) - LAYER_KEYS
    if bad:
        raise InputError(f"{path} [layer] keys", sorted(bad), f"a subset of {sorted(LAYER_KEYS)}")
    for k in ("nx", "ny", "load"):
        if k not in lay:
            raise InputError(f"{path} [layer] {k}", None, "a value (nx, ny: cells along x, y; load: one of "
                             f"{LOADS})")
    nx, ny = (int(check_range(f"[layer] {k}", lay[k], 1, 1000)) for k in ("nx", "ny"))
    lk = {k: lay[k] for k in ("rate", "pressure", "duration", "t_end", "ramp", "patch", "damping", "dt_factor",
                              "dt_factor_damaged", "n_out") if k in lay}
    try:
        load = LoadSpec(kind=lay["load"], **lk)
    except InputError as e:
        raise InputError(f"{path} [layer] {e.name.removeprefix('layer ')}", e.value, e.allowed, e.hint) from None
    per_cell = int(check_range("[layer] per_cell", lay.get("per_cell", 2), 1, 64))
    hom_mesh = lay.get("hom_mesh", "coarse")
    if hom_mesh not in ("coarse", "tiled"):
        raise InputError(f"{path} [layer] hom_mesh", hom_mesh, "'coarse' or 'tiled'")
    element = lay.get("element", "tri")
    if element not in ELEMENTS:
        raise InputError(f"{path} [layer] element", element, f"one of {ELEMENTS}")
    band = lay.get("band", "strength")
    if band not in BANDS:
        raise InputError(f"{path} [layer] band", band, f"one of {BANDS}")
    from .laws import LAWS
    soft = lay.get("softening", "linear")
    if soft not in LAWS:
        raise InputError(f"{path} [layer] softening", soft, f"one of {LAWS}")
    fr_on = lay.get("fracture", False)
    if not isinstance(fr_on, bool):
        raise InputError(f"{path} [layer] fracture", fr_on, "true or false (discrete fracture in the resolved model)")
    ft = data.get("fracture")
    if ft is not None and not isinstance(ft, dict):
        raise InputError(f"{path} [fracture]", ft, "a table of fracture / contact options (docs/fracture.md)")
    if ft and not fr_on:
        raise InputError(f"{path} [layer] fracture", fr_on, "true (a [fracture] table needs it)")
    fracture = None
    if fr_on:
        from .sweep import fracture_params_from_table
        if "enabled" in (ft or {}):
            raise InputError(f"{path} [fracture] enabled", ft["enabled"], "absent: [layer] fracture = true turns it on")
        fracture = fracture_params_from_table({**(ft or {}), "enabled": True})
        check_fracture(fracture, "resolved")
    ct = data.get("card")
    card, where, mc, gcr, dif_rate = None, "card", True, 100.0, None
    inputs = {"scene": str(path), "scene_sha256": sha, "mesh": source.to_dict(), "materials": materials.to_dict()}
    if ct is not None:
        if not isinstance(ct, dict):
            raise InputError(f"{path} [card]", ct, "a table: file = \"card.json\" or inline sigma_t, G_f, ...")
        bad = set(ct) - CARD_KEYS
        if bad:
            raise InputError(f"{path} [card] keys", sorted(bad), f"a subset of {sorted(CARD_KEYS)}")
        mc = bool(ct.get("mohr_coulomb", True))
        dif_rate = ct.get("strain_rate")
        if dif_rate is not None:
            dif_rate = check_range(f"{path} [card] strain_rate", dif_rate, 0.0, None, lo_open=True)
        gcr = check_range("[card] GC_ratio", ct.get("GC_ratio", 100.0), 0.0, None, lo_open=True)
        inline = {k: ct[k] for k in ("sigma_t", "G_f", "rho", "c", "phi_deg") if k in ct}
        if ct.get("file"):
            f = Path(ct["file"])
            f = f if f.is_absolute() or f.exists() else base / f
            import json
            if not f.is_file():
                raise InputError(f"{path} [card] file", str(ct["file"]), "an existing card.json (rvehom fit)")
            try:
                card = json.loads(f.read_text())
            except ValueError as e:
                raise InputError(f"{path} [card] file", str(f), "a JSON card", str(e)) from None
            if inline:
                card = {**card, "parameters": {**(card.get("parameters") or {}), **inline}}
            where = f"card {f}"
            inputs["card"] = {"file": str(f), "sha256": provenance.file_sha256(f), "inline": inline}
        else:
            card, where = {"parameters": inline}, f"{path} [card]"
            inputs["card"] = {"inline": inline}
    return LayerScene(source, materials, nx, ny, load, per_cell, hom_mesh, band, soft, card, where, mc, gcr,
                      inputs, dif_rate, element, fracture)


def run_scene(scene: LayerScene, model: str = "both", progress=None, fracture=None) -> dict:
    """Run a scene: the cell (whole on every rank), its C* (rvehom.elastic, periodic, on every
    rank) when the homogenised model runs, and run_layer on MPI.COMM_WORLD. fracture: the
    FractureParams of the command line (`--fracture`), or None: the scene's ([layer] fracture)."""
    from mpi4py import MPI

    from . import elastic
    if model not in MODELS:
        raise InputError("--model", model, f"one of {MODELS}")
    fracture = scene.fracture if fracture is None else fracture
    check_fracture(fracture, model)
    if model != "resolved" and scene.card is None:
        raise InputError("[card]", None, "a [card] table (file = \"card.json\" or inline sigma_t, G_f) for the "
                         "homogenised model", "or run --model resolved")
    if model != "resolved":     # refuse a bad card before anything runs
        params_from_card(scene.card, np.eye(3), 1.0, scene.mohr_coulomb, scene.GC_ratio, scene.card_where,
                         scene.strain_rate)
    rve = scene.source.load(MPI.COMM_SELF)
    arrs = rve_arrays(rve)
    t0 = time.perf_counter()
    cache = {}

    def params_fn():
        t = time.perf_counter()
        er = elastic.homogenise(rve, scene.materials, bc="periodic")
        cache["elastic_s"] = time.perf_counter() - t
        cache["C"] = np.asarray(er.C)
        return params_from_card(scene.card, er.C, mean_density(arrs, scene.materials), scene.mohr_coulomb,
                                scene.GC_ratio, scene.card_where, scene.strain_rate)

    out = run_layer(rve, scene.materials, params_fn, scene.nx, scene.ny, scene.load, model, scene.per_cell,
                    scene.hom_mesh, scene.softening, scene.band, progress, scene.element, fracture=fracture)
    out["fracture_params"] = None if fracture is None else dataclasses.asdict(fracture)
    out["elastic_s"] = cache.get("elastic_s")
    out["total_s"] = time.perf_counter() - t0
    out["cell"] = {"path": rve.path, "sha256": rve.sha256, "lengths": list(arrs[4]), "vf": rve.vf,
                   "triangles": int(arrs[1].shape[0])}
    return out


def result_dict(scene: LayerScene, out: dict, files: list) -> dict:
    """The layer.json content: inputs, the layer, errors, wall_s, speedup, per-model summaries."""
    from . import provenance
    ld = dataclasses.asdict(scene.load)
    return {"inputs": provenance.provenance({**scene.inputs, "model_options": {
                "per_cell": scene.per_cell, "element": scene.element, "hom_mesh": scene.hom_mesh, "band": scene.band,
                "softening": scene.softening, "mohr_coulomb": scene.mohr_coulomb, "GC_ratio": scene.GC_ratio,
                "dif_strain_rate": scene.strain_rate}}),
            "units": {"load": "N/m (per m thickness)", "stiffness": "N/m per m", "stress": "Pa", "time": "s",
                      "length": "m"},
            "layer": {"nx": scene.nx, "ny": scene.ny, "lengths_m": out["lengths"], "cell_lengths_m": out["cell_lengths"],
                      "load": ld},
            "cell": out.get("cell"),
            "errors": out.get("errors"), "wall_s": out["wall_s"], "speedup": out.get("speedup"),
            "elastic_s": out.get("elastic_s"),
            "homogenised_params": out.get("params"),
            "models": out["summaries"],
            "fracture": _fracture_block(out),
            "notes": [("errors are relative, (homogenised - resolved) / |resolved|; *_x_over_Lx are differences of "
                       "the first damaged / failed place divided by the layer length"),
                      ("wall_s: the explicit run of each model (mesh, operators, stable step, steps); the cell's "
                       "C* solve (elastic_s) is outside it and done once per cell"),
                      (f"ranks: {out.get('ranks', 1)} (law updates distributed over contiguous blocks of elements, "
                       "every nodal force row summed in one fixed order from all stresses: the same curves on any "
                       "rank count); wall_s is the slowest rank's")],
            "files": files}


def _fracture_block(out: dict) -> dict:
    """layer.json `fracture`: on/off per model, the resolved model's counts, crack length and
    contact energies (the full block is in models.resolved.fracture)."""
    fp = out.get("fracture_params")
    r = out["runs"].get("resolved")
    blk = {"enabled": fp is not None, "params": fp,
           "resolved": ("discrete: failed facets open (node duplication), penalty contact on the faces"
                        if fp is not None else "smeared (crack band) only"),
           "homogenised": "crack band (smeared) law, no discrete cracks"}
    if r is not None and r.fracture is not None:
        f = r.fracture
        blk.update({k: f[k] for k in ("opened_facets", "events", "crack_length_m", "nodes_added", "contact_pairs",
                                      "contact_pairs_live", "contact_work", "contact_stored", "contact_dissipated",
                                      "contact_energy_gain", "contact_max_penetration_m",
                                      "energy_balance_error_independent")})
        blk["energy_balance_error"] = r.info["energy_balance_error"]
        blk["energy_ledger_J_per_m"] = {k: float(r.curves[k][-1]) for k in
                                        ("W_ext", "W_int", "E_kin", "D", "D_visc", "W_contact", "contact_stored",
                                         "contact_dissipated")}
    return blk


def write_outputs(scene: LayerScene, out: dict, folder) -> dict:
    """DIR/layer.json, curves_<model>.csv, curves.png, damage_<model>.png (t_end) and
    damage_<model>_first_failure.png; returns the result dict."""
    from pathlib import Path

    from . import provenance
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for name, r in out["runs"].items():
        c = r.curves
        cols = list(c)
        lines = [",".join(cols)] + [",".join(repr(float(c[k][i])) for k in cols) for i in range(len(c["t"]))]
        provenance.atomic_write_text(folder / f"curves_{name}.csv", "\n".join(lines) + "\n")
        files.append(f"curves_{name}.csv")
    files.append(plot_curves(out, scene.load, folder / "curves.png").name)
    for name, r in out["runs"].items():
        files.append(plot_damage(out["meshes"][name], r, folder / f"damage_{name}.png",
                                 f"{name}: damage omega at t_end").name)
        if r.fracture is not None:
            from .crack.picture import render_crack_picture
            fin = r.fracture["final"]
            n_open = r.fracture["opened_facets"]
            render_crack_picture(folder / f"crack_{name}.png", fin["cells"], fin["coords"], fin["u"], r.omega,
                                 fin["crack_nodes"], tags=out["meshes"][name].tag,
                                 title=f"{name}: {n_open} opened facets at t_end (displacement magnified)")
            files.append(f"crack_{name}.png")
        if r.omega_first_failure is not None:
            ff = r.first_failure
            files.append(plot_damage(out["meshes"][name], r, folder / f"damage_{name}_first_failure.png",
                                     f"{name}: damage omega at the first failure, t = {ff['t'] * 1e6:.4g} us "
                                     f"(x = {ff['x'] * 1e3:.4g} mm)", omega=r.omega_first_failure).name)
    res = result_dict(scene, out, files + ["layer.json"])
    provenance.write_json(folder / "layer.json", res)
    return res


def plot_curves(out: dict, load: LoadSpec, png):
    """Both models' load-displacement (tension, bending) or gauge stress-time (impulse) curves."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, r in out["runs"].items():
        c = r.curves
        ls = "-" if name == "resolved" else "--"
        if load.kind == "impulse":
            ax.plot(c["t"] * 1e6, c["gauge_sxx"] / 1e6, ls, label=name)
            ff = r.first_failure
            if ff:
                ax.axvline(ff["t"] * 1e6, ls=ls, lw=0.8, color=ax.lines[-1].get_color())
        else:
            ax.plot(c["disp"] * 1e3, c["load"] / 1e3, ls, label=name)
    if load.kind == "impulse":
        ax.set_xlabel("time (us)")
        ax.set_ylabel("gauge sigma_xx one cell inside the free face (MPa)")
    else:
        ax.set_xlabel("displacement (mm)")
        ax.set_ylabel("load (kN per m thickness)")
    ax.set_title(f"layer {load.kind}")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    from pathlib import Path
    return Path(png)


def plot_damage(mesh: LayerMesh, run: ModelRun, png, title: str, omega: np.ndarray | None = None):
    """The damage map (omega per element: run.omega at t_end unless omega) of one model."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation
    Lx, Ly = mesh.lengths
    fig, ax = plt.subplots(figsize=(min(12.0, 2.0 + 8.0 * Lx / max(Lx, Ly)), 1.2 + 8.0 * Ly / max(Lx, Ly)))
    tris, el = mesh.triangles()
    tri = Triangulation(mesh.X[:, 0] * 1e3, mesh.X[:, 1] * 1e3, tris)
    om = run.omega if omega is None else omega
    pc = ax.tripcolor(tri, facecolors=om[el], vmin=0.0, vmax=1.0, cmap="inferno_r", edgecolors="none")
    if mesh.kind == "resolved":
        poly = mesh.tag == 2
        if poly.any():
            ax.tripcolor(Triangulation(mesh.X[:, 0] * 1e3, mesh.X[:, 1] * 1e3, mesh.cells[poly]),
                         facecolors=np.full(int(poly.sum()), 0.15), cmap="Blues",
                         vmin=0, vmax=1, alpha=0.25, edgecolors="none")
    fig.colorbar(pc, ax=ax, label="omega", shrink=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    from pathlib import Path
    return Path(png)


__all__ = [
    "CARD_NEEDS",
    "ELEMENTS",
    "LOADS",
    "MODELS",
    "HomogenisedLaw",
    "HomogenisedParams",
    "LayerMesh",
    "LayerScene",
    "LoadSpec",
    "ModelRun",
    "Operators",
    "boundary",
    "compare",
    "homogenised_model",
    "initial_slope",
    "isotropic_standin",
    "load_layer_scene",
    "mean_density",
    "params_from_card",
    "rectangle",
    "resolved_model",
    "run_layer",
    "run_model",
    "run_scene",
    "rve_arrays",
    "static_stiffness",
    "summary",
    "tile",
    "write_outputs",
]
