"""3D explicit smeared damage: the peak of a uniform cell is f_t, the energy balances, 1 = 2 ranks,
3D refusals."""

import json

import numpy as np
import pytest

from rvehom.errors import InputError
from rvehom.materials import ceramic
from rvehom.periodic import box_rve
from rvehom.strength import StrengthParams, run_strength

from conftest import MESHES

L = 0.0204


@pytest.mark.parametrize("direction", [(1, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (1, 1, 0, 0, 0, 0)])
def test_uniform_cell_peaks_at_f_t_and_balances(tmp_path, direction):
    """Uniaxial (x, z) and biaxial strain of a uniform ductile-band cell: the major principal stress
    at the peak is f_t within 2 %, the slope is the implicit C*, the energy balance holds."""
    mat = ceramic(G_f_given=4000.0)
    rve = box_rve((3, 3, 3), (L, L, L))
    r = run_strength(rve, {1: mat, 2: mat}, StrengthParams(rate=100.0, strain_end=2e-3, direction=direction,
                                                           refine=False, n_output=400), tmp_path / "c.csv").result
    p = r["peak"]
    S = np.array([[p["sig11"], p["sig12"], p["sig13"]], [p["sig12"], p["sig22"], p["sig23"]],
                  [p["sig13"], p["sig23"], p["sig33"]]])
    assert np.linalg.eigvalsh(S)[-1] == pytest.approx(mat.f_t, rel=0.02)
    assert r["peak_found"] and r["dim"] == 3
    assert abs(r["initial_slope"]["ratio"] - 1) < 1e-9                   # homogeneous: no inertia
    assert r["energy_balance_error_max"] < 1e-3
    assert r["dissipated_end"] > 0
    assert [c["name"] for c in r["columns"]][:7] == ["t", "eps11", "eps22", "eps33", "eps23", "eps13", "eps12"]


def test_one_vs_two_ranks_3d(mpi, tmp_path):
    out = {}
    for n in (1, 2):
        f = tmp_path / f"r{n}.json"
        mpi(n, ["tests/mpi_explicit3d.py", str(f)])
        out[n] = json.loads(f.read_text())
    assert out[1]["peak"]["sig11"] == pytest.approx(out[2]["peak"]["sig11"], rel=1e-12)
    a, b = np.array(out[1]["rows"]), np.array(out[2]["rows"])
    k = int(np.argmax(a[:, 0]))                                          # to the peak: round-off
    np.testing.assert_allclose(b[: k + 1], a[: k + 1], rtol=1e-10, atol=1e-6)
    assert a[-1, 2] > 0


def test_3d_refusals_and_committed_mesh(tmp_path):
    rve = box_rve((2, 2, 2), (L, L, L))
    from rvehom.crack.hook import FractureParams
    with pytest.raises(InputError, match="--fracture"):
        run_strength(rve, {1: ceramic(), 2: ceramic()}, StrengthParams(fracture=FractureParams()), tmp_path / "c.csv")
    with pytest.raises(InputError, match="f_c"):
        run_strength(rve, {1: ceramic(f_c=2.5e9), 2: ceramic()}, StrengthParams(refine=False), tmp_path / "c.csv")
    from rvehom.cli import main
    assert main(["strength", "--mesh", str(MESHES / "3d" / "laminate_3d_80.msh"), "--direction", "0", "0", "1", "0",
                 "0", "0", "--rate", "100", "--strain-end", "1.5e-3", "-o", str(tmp_path / "o"), "--quiet"]) == 0
    r = json.loads((tmp_path / "o" / "peak.json").read_text())
    assert r["dim"] == 3 and r["peak"]["sig33"] > 0 and len(r["elastic"]["C_Pa"]) == 6
