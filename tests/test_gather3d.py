"""The compiled 3D strain/force passes (rvehom.gather3d) against the numpy path's CSR mat-vecs."""

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import fused, mesh
from rvehom.explicit import ExplicitOptions, ExplicitRVE
from rvehom.gather3d import Gather3D, rebuilt_operator
from rvehom.loading import StrainPath
from rvehom.materials import ceramic, polymer

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba does not run here")


def model(kernel, rate=1.0, direction=30):
    rve = mesh.load(MESHES / "3d" / "hexagonal_3d_80.msh")
    return ExplicitRVE(rve, {1: ceramic(), 2: polymer()}, StrainPath(direction, rate, dim=3),
                       ExplicitOptions(kernel=kernel))


def test_the_per_cell_arrays_rebuild_the_model_operator():
    m = model("auto")
    g3 = m._g3
    assert g3 is not None and m._g3_reason == ""
    S = m.ops.S.tocsr()
    R = rebuilt_operator(g3.dofs, g3.g, S.shape[1])
    assert abs(R - S).max() <= 1e-13 * abs(S).max()
    # the passes equal the CSR products on a random field (sums in another order only)
    rng = np.random.default_rng(3)
    u = rng.standard_normal(S.shape[1])
    E = rng.standard_normal(6)
    eps = np.empty((6, m.nc))
    g3.strain(u, E, eps)
    ref = (E[:, None] + (m.ops.Se @ u).reshape(6, m.nc))
    assert np.abs(eps - ref).max() <= 1e-13 * np.abs(ref).max()
    sig = rng.standard_normal((6, m.nc))
    f = np.zeros(S.shape[1])
    g3.force(sig, f)
    fr = m.ops.ST @ sig.ravel()
    assert np.abs(f - fr).max() <= 1e-13 * np.abs(fr).max()


def test_compiled_3d_steps_equal_the_numpy_path_and_report_their_kernel():
    """Two phases, 400 steps: the fields agree to round-off; the numpy kernel keeps the CSR path."""
    a, b = model("numpy"), model("auto")
    assert a._g3 is None and b._g3 is not None
    a.step(400)
    b.step(400)
    assert np.abs(a.sig - b.sig).max() <= 1e-12 * np.abs(a.sig).max()
    assert np.abs(a.u_r - b.u_r).max() <= 1e-11 * np.abs(a.u_r).max()
    assert a.info()["kernel"] == "numpy" and b.info()["kernel"] == "compiled-3d"


def test_compiled_3d_damage_onset_equals_the_numpy_path():
    """At a rate that cracks cells: the same cells damage in the first damaged step."""
    a, b = model("numpy", rate=1000.0), model("auto", rate=1000.0)
    for _ in range(40):
        a.step(5)
        b.step(5)
        if a.law.damaged_count(a.state):
            break
    assert a.law.damaged_count(a.state) > 0
    assert np.array_equal(np.flatnonzero(a.state.omega > 0), np.flatnonzero(b.state.omega > 0))
    assert np.abs(a.sig - b.sig).max() <= 1e-9 * np.abs(a.sig).max()


def test_build_refuses_a_2d_model():
    from rvehom.periodic import box_rve
    m = ExplicitRVE(box_rve((4, 4), (0.01, 0.01)), {1: ceramic(), 2: ceramic()}, StrainPath(0, 1.0),
                    ExplicitOptions(kernel="numpy"))
    g, why = Gather3D.build(m.ops)
    assert g is None and "3D" in why
