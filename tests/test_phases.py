"""Per-phase averages and strain concentration tensors (the `phases` block of the elastic result)."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import mesh
from rvehom.anisotropy3d import isotropic_C3
from rvehom.elastic import homogenise
from rvehom.materials import MaterialSet, ceramic, polymer

_cache = {}


def rve(name):
    if name not in _cache:
        _cache[name] = mesh.load(MESHES / name)
    return _cache[name]


def _sums(r):
    """vf-weighted sum of A and of the mean stresses per case."""
    ph = [r.phases[k] for k in ("ceramic", "polymer")]
    sumA = sum(p["volume_fraction"] * np.array(p["strain_concentration"]) for p in ph)
    sig = sum(p["volume_fraction"] * np.array(p["mean_stress_Pa"]).T for p in ph)
    return sumA, sig


@pytest.mark.parametrize("name,bc", [("rectangular_95.msh", "periodic"), ("hexagonal_90.msh", "kinematic"),
                                     ("rectangular_95.msh", "traction"), ("3d/laminate_3d_80.msh", "periodic")])
def test_weighted_A_is_identity_and_mean_stress_is_C_E(name, bc):
    r = homogenise(rve(name), MaterialSet(), bc=bc)
    n = 6 if name.startswith("3d") else 3
    sumA, sig = _sums(r)
    A_c = np.array(r.phases["ceramic"]["strain_concentration"])
    assert A_c.shape == (n, n)
    assert np.abs(sumA - np.eye(n)).max() < 1e-9
    E = np.eye(n) if bc != "traction" else np.linalg.inv(r.C)
    CE = r.C @ E
    assert np.abs(sig - CE).max() < 1e-9 * np.abs(CE).max()
    # the stiff ceramic strains less than the mean, the polymer more (not the identity)
    assert np.trace(A_c) < n - 1e-3 and np.trace(np.array(r.phases["polymer"]["strain_concentration"])) > n + 1e-3
    assert r.phases["checks"]["sum_fA_minus_identity_max"] < 1e-9
    json.dumps(r.to_dict()["phases"])      # strict JSON


def _laminate_A(Cp, Cstar, a, b):
    """Exact concentration of a laminate phase of stiffness Cp: along-layer strains a uniform
    (rows = identity), on-plane tractions b uniform (sigma_b = C*_b: E)."""
    n = Cp.shape[0]
    A = np.zeros((n, n))
    A[a, :] = np.eye(n)[a, :]
    A[b, :] = np.linalg.solve(Cp[np.ix_(b, b)], Cstar[b, :] - Cp[np.ix_(b, a)] @ np.eye(n)[a, :])
    return A


def test_laminate_2d_A_is_exact():
    name = "laminate_95.msh"
    r = homogenise(rve(name), MaterialSet())
    # layer normal: the axis along which the along-layer strain is NOT uniform
    A_c = np.array(r.phases["ceramic"]["strain_concentration"])
    normal = 1 if abs(A_c[0, 0] - 1.0) < 1e-6 else 0
    a, b = [1 - normal], [normal, 2]
    for ph, m in (("ceramic", ceramic()), ("polymer", polymer())):
        exact = _laminate_A(m.C_plane_strain(), r.C, a, b)
        got = np.array(r.phases[ph]["strain_concentration"])
        assert np.abs(got - exact).max() < 1e-7, (ph, got, exact)


def test_laminate_3d_A_is_exact():
    r = homogenise(rve("3d/laminate_3d_80.msh"), MaterialSet())
    a, b = [0, 1, 5], [2, 3, 4]          # normal z: 11, 22, 12 along the layers; 33, 23, 13 across
    for ph, m in (("ceramic", ceramic()), ("polymer", polymer())):
        exact = _laminate_A(isotropic_C3(m.E, m.nu), r.C, a, b)
        got = np.array(r.phases[ph]["strain_concentration"])
        assert np.abs(got - exact).max() < 1e-7, (ph, np.abs(got - exact).max())


def test_simplified_gives_means_without_A():
    r = homogenise(rve("rectangular_95.msh"), MaterialSet(), bc="simplified")
    assert r.phases["ceramic"]["strain_concentration"] is None
    assert len(r.phases["ceramic"]["mean_strain"]) == 2
    assert r.phases["checks"] == {}


def test_single_phase_cell_has_A_identity():
    m = polymer(E=70e9, nu=0.3)
    r = homogenise(rve("hexagonal_90.msh"), MaterialSet(m, m))
    for ph in ("ceramic", "polymer"):
        assert np.abs(np.array(r.phases[ph]["strain_concentration"]) - np.eye(3)).max() < 1e-9
