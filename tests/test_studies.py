"""rvehom.studies: tiled cells keep C* to round-off; the vf at which square tiles give a target E*."""

import numpy as np
import pytest
from conftest import MESHES

from rvehom import mesh, studies
from rvehom.elastic import homogenise
from rvehom.errors import InputError


def test_tiled_cells_have_the_same_C_to_round_off():
    rve = mesh.load(MESHES / "rectangular_95.msh")
    C1 = np.asarray(homogenise(rve).C)
    for n in (2, 3):
        t = studies.tile_rve(rve, n)
        assert t.lengths == pytest.approx((n * rve.lengths[0], n * rve.lengths[1]))
        assert t.report["cells"] == n * n * rve.report["cells"]
        r = homogenise(t)
        assert r.vf == pytest.approx(homogenise(rve).vf, rel=1e-12)
        Cn = np.asarray(r.C)
        assert np.max(np.abs(Cn - C1)) / np.max(np.abs(C1)) < 1e-9, (n, Cn, C1)
    # not vacuous: a different mesh of the same cell (another size) differs far above round-off
    other = homogenise(mesh.from_config("rectangular", 0.95, h_ceramic=0.0204 / 6, h=0.0204 / 60))
    assert np.max(np.abs(np.asarray(other.C) - C1)) / np.max(np.abs(C1)) > 1e-5


def test_tile_arrays_merges_shared_nodes():
    # one square of two triangles: 2 x 2 tiling has 3 x 3 nodes and 8 triangles
    cells = np.array([[0, 1, 2], [0, 2, 3]])
    coords = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    c, x, t = studies.tile_arrays(cells, coords, np.array([1, 2]), (0.0, 0.0), (1.0, 1.0), 2)
    assert len(x) == 9 and len(c) == 8 and list(t) == [1, 2] * 4
    assert np.allclose(np.sort(np.unique(x[:, 0])), [0, 1, 2])
    with pytest.raises(InputError, match="tiles"):
        studies.tile_arrays(cells, coords, np.array([1, 2]), (0.0, 0.0), (1.0, 1.0), 0)


def test_vf_for_E_brackets_and_refuses(tmp_path):
    r = studies.vf_for_E(269e9, lo=0.97, hi=0.985, tol=4e-3, cache=tmp_path)
    assert 0.97 < r["vf"] < 0.985
    assert r["E_star"] == pytest.approx(269e9, rel=3e-3)
    assert r["C11"] > r["E_star"] and 0.15 < r["nu_star"] < 0.25
    with pytest.raises(InputError, match="target_E"):
        studies.vf_for_E(400e9, lo=0.97, hi=0.975, tol=4e-3, cache=tmp_path)
