"""--fields: XDMF field files read back with the values of the in-memory fields (1 and 2 ranks)."""

import json

import pytest

from conftest import MESHES

MESH = str(MESHES / "rectangular_95.msh")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from conftest import run_mpi
    out = {}
    for n in (1, 2):
        d = tmp_path_factory.mktemp(f"fields{n}")
        run_mpi(n, ["tests/mpi_fields.py", MESH, str(d), str(d / "res.json")], timeout=300)
        out[n] = json.loads((d / "res.json").read_text())
    return out


@pytest.mark.parametrize("n", [1, 2])
def test_elastic_fields_read_back(runs, n):
    res = runs[n]
    assert res["ranks"] == n
    assert [e["case"] for e in res["elastic"]] == ["11", "22", "12"]
    for e in res["elastic"]:
        for k in ("u", "strain", "stress", "phase"):
            err, pos = e[k]
            assert pos < 1e-12 and err <= 1e-12 * (1e12 if k == "stress" else 1.0), (e["case"], k, e[k])
        # the file's area-averaged stress is C*'s column of that case
        scale = max(abs(v) for v in e["C_column"])
        assert max(abs(a - c) for a, c in zip(e["avg_stress"], e["C_column"])) < 1e-9 * scale
        assert e["n_nodes"] == 1405 and e["n_cells"] == 2492


@pytest.mark.parametrize("n", [1, 2])
def test_strength_fields_read_back(runs, n):
    s = runs[n]["strength"]
    assert s["times"] == s["row_times"] and len(s["times"]) == 5 and s["files"] == 1
    assert s["scale"]["damage"] > 0.5          # some cells damaged: the damage check is not vacuous
    for k in ("u", "strain", "stress", "damage"):
        err, pos = s[k]
        assert pos < 1e-12 and err <= 1e-12 * s["scale"].get(k, 1.0), (k, s[k])


@pytest.mark.parametrize("n", [1, 2])
def test_fractured_fields_one_file_per_stage(runs, n):
    f = runs[n]["fracture"]
    assert f["opened_facets"] > 0 and f["files"] >= 2 and f["n_nodes_file"] > 1405   # the split mesh
    assert f["last_time"] == f["row_time"]
    for k in ("u_corners", "stress", "damage"):
        err, pos = f[k]
        assert pos < 1e-12 and err <= 1e-12 * f["scale"].get(k.split("_")[0], 1.0), (k, f[k])


def test_one_and_two_ranks_write_the_same_fields(runs):
    a, b = runs[1], runs[2]
    assert a["strength"]["times"] == pytest.approx(b["strength"]["times"], rel=1e-12)
    assert a["strength"]["scale"]["stress"] == pytest.approx(b["strength"]["scale"]["stress"], rel=1e-9)


def test_cli_elastic_fields_and_index(tmp_path):
    from rvehom.cli import main
    from rvehom.fields import read_fields
    out = tmp_path / "f"
    assert main(["elastic", "--mesh", MESH, "--fields", str(out), "--json", str(tmp_path / "e.json"), "--quiet"]) == 0
    idx = json.loads((out / "fields.json").read_text())
    assert [f["file"] for f in idx["files"]] == ["elastic_11.xdmf", "elastic_22.xdmf", "elastic_12.xdmf"]
    assert idx["format"] == "xdmf" and idx["units"]["stress"] == "Pa" and "inputs" in idx
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["fields"]["files"] == idx["files"]
    d = read_fields(out / "elastic_22.xdmf")
    assert set(d["frames"][0]) == {"u", "strain", "stress", "phase"}
    S = d["frames"][0]["stress"].reshape(-1, 3, 3)
    # plane strain: sigma33 = lambda (eps11 + eps22) is written, not zero
    assert abs(S[:, 2, 2]).max() > 1e9


def test_fields_on_a_file_is_refused_before_computing(tmp_path, capsys):
    from rvehom.cli import main
    from rvehom.errors import InputError
    from rvehom.fields import check_fields_dir
    f = tmp_path / "x"
    f.write_text("")
    with pytest.raises(InputError, match="--fields"):
        check_fields_dir(f)
    for cmd in (["elastic", "--mesh", MESH], ["strength", "--mesh", MESH, "-o", str(tmp_path / "o")]):
        assert main([*cmd, "--fields", str(f), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "--fields" in err and "existing file" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "curve.csv").exists()


def _area_mean(d, comp):
    import numpy as np
    g, t = d["geometry"], d["topology"]
    p = g[t]
    a = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    S = d["frames"][0]["stress"].reshape(-1, 3, 3)
    return float((S[:, comp[0], comp[1]] * a).sum() / a.sum())


def test_p2_fields_written_at_the_vertices(tmp_path):
    """XDMF holds P1 nodal data: a P2 solution is written at the vertices; the cell stress (the
    centre value of the linear P2 strain: the cell mean) still averages to C*."""
    import rvehom
    from rvehom.fields import read_fields, write_elastic_fields
    rve = rvehom.load_mesh(MESH)
    r = rvehom.homogenise(rve, rvehom.MaterialSet(), degree=2, keep_fields=True)
    write_elastic_fields(rve, rvehom.MaterialSet(), r, tmp_path)
    d = read_fields(tmp_path / "elastic_11.xdmf")
    assert d["frames"][0]["u"].shape[0] == 1405
    assert abs(_area_mean(d, (0, 0)) - r.C[0, 0]) < 1e-9 * r.C[0, 0]


def test_plane_stress_fields_have_sigma33_zero_and_eps33(tmp_path):
    import numpy as np

    import rvehom
    from rvehom.fields import read_fields, write_elastic_fields
    from rvehom.materials import polymer
    m = polymer(E=70e9, nu=0.3)
    mats = rvehom.MaterialSet(m, m)
    rve = rvehom.load_mesh(MESH)
    r = rvehom.homogenise(rve, mats, plane="stress", keep_fields=True)
    idx = write_elastic_fields(rve, mats, r, tmp_path)
    assert idx["plane"] == "stress"
    d = read_fields(tmp_path / "elastic_11.xdmf")
    E = d["frames"][0]["strain"].reshape(-1, 3, 3)
    S = d["frames"][0]["stress"].reshape(-1, 3, 3)
    assert np.abs(S[:, 2, 2]).max() == 0.0
    assert np.allclose(E[:, 2, 2], -m.nu / (1 - m.nu) * (E[:, 0, 0] + E[:, 1, 1]), rtol=1e-10, atol=1e-14)
    assert np.allclose(S[:, 0, 0], m.E / (1 - m.nu ** 2), rtol=1e-9)     # homogeneous: uniform field


def test_3d_elastic_and_strength_fields(tmp_path):
    """A 3D cell: six load-case files whose volume-averaged stress is C*'s column; the explicit
    model's frames hold its cell strain (tensor shears) and a symmetric stress."""
    import numpy as np

    import rvehom
    from rvehom.explicit import ExplicitRVE
    from rvehom.fields import StrengthFields, read_fields, write_elastic_fields
    from rvehom.loading import StrainPath
    from rvehom.periodic import box_rve
    rve = box_rve((3, 3, 3), lengths=(1e-3, 1e-3, 1e-3), ceramic=lambda x: x[0] < 0.5e-3)
    mats = rvehom.MaterialSet()
    r = rvehom.homogenise(rve, mats, keep_fields=True)
    idx = write_elastic_fields(rve, mats, r, tmp_path / "e")
    assert [f["case"] for f in idx["files"]] == ["11", "22", "33", "23", "13", "12"]
    for j, f in enumerate(idx["files"]):
        d = read_fields(tmp_path / "e" / f["file"])
        p = d["geometry"][d["topology"]]
        vol = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6
        S = d["frames"][0]["stress"].reshape(-1, 3, 3)
        avg = [(S[:, i, k] * vol).sum() / vol.sum() for i, k in ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))]
        assert np.abs(np.array(avg) - r.C[:, j]).max() < 1e-9 * np.abs(r.C).max()
        assert np.abs(S - S.transpose(0, 2, 1)).max() == 0.0

    class NoCurve:
        def write(self, row):
            pass

        def close(self):
            pass
    m = ExplicitRVE(rve, mats, StrainPath(0.0, 100.0, dim=3))
    sf = StrengthFields(NoCurve(), m, tmp_path / "s")
    h = m.run(5e-8, writer=sf, n_output=3)
    sf.close()
    d = read_fields(tmp_path / "s" / "strength_stage0.xdmf")
    assert d["times"] == [row["t"] for row in h.rows] and len(d["times"]) >= 3
    mid = d["geometry"][d["topology"]].mean(axis=1)
    import dolfinx
    mem = dolfinx.mesh.compute_midpoints(m.mesh, 3, m.cells)
    o_f, o_m = np.lexsort(np.round(mid.T[::-1] * 1e9)), np.lexsort(np.round(mem.T[::-1] * 1e9))
    E = d["frames"][-1]["strain"].reshape(-1, 3, 3)[o_f]
    voigt = np.column_stack([E[:, 0, 0], E[:, 1, 1], E[:, 2, 2], 2 * E[:, 1, 2], 2 * E[:, 0, 2], 2 * E[:, 0, 1]])
    assert np.abs(voigt - m.eps.T[o_m]).max() <= 1e-15 * np.abs(m.eps).max()
