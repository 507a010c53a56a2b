"""Per-tile random tensile strength (rvehom.laws.scatter): tiles across the periodic sides, a
partition-, order- and refinement-independent Weibull draw of mean 1, no change without it."""

import argparse
import json
import math

import numpy as np
import pytest
from mpi4py import MPI

from conftest import MESHES
from rvehom import laws, mesh, studies
from rvehom.commands.options import add_material_arguments, materials_from_args
from rvehom.errors import InputError
from rvehom.explicit import ExplicitRVE
from rvehom.laws.scatter import strength_field, tile_labels, weibull_factors
from rvehom.loading import StrainPath
from rvehom.materials import MaterialSet, ceramic, load_materials, polymer
from rvehom.strength import StrengthParams, checkpoint_key, run_strength

SCATTER = MaterialSet(ceramic(f_t_weibull_m=10.0, strength_seed=3))


def cells_of(name):
    """(xy (n, 3, 2), tags (n,), lengths, x0) of a committed mesh, serial."""
    rve = mesh.load(MESHES / f"{name}.msh", MPI.COMM_SELF)
    msh = rve.mesh
    n = msh.topology.index_map(2).size_local
    xy = msh.geometry.x[np.asarray(msh.geometry.dofmaps[0])[:n], :2]
    tag = np.zeros(n, np.int32)
    tag[rve.cell_tags.indices] = rve.cell_tags.values
    return xy, tag, np.asarray(rve.lengths), np.asarray(rve.x0)


@pytest.mark.parametrize("name, tiles, pieces", [("rectangular_95", 1, 1), ("laminate_95", 1, 1),
                                                 ("diamond_95", 2, 5), ("hexagonal_95", 2, 5),
                                                 ("pellets_70", 16, 22)])
def test_tile_count_of_committed_meshes(name, tiles, pieces):
    """A tile cut by the cell's sides counts once: diamond_95 has a centre tile and four corner
    pieces (one tile), hexagonal_95 two tiles in five pieces; the pieces are what a count without
    the periodic identification finds (a box three times larger: no node has an image)."""
    xy, tag, L, x0 = cells_of(name)
    lab, nt = tile_labels(xy, tag == 1, L, x0)
    assert nt == tiles
    assert set(lab[tag == 1]) == set(range(nt)) and np.all(lab[tag != 1] == -1)
    assert tile_labels(xy, tag == 1, 3 * L, x0)[1] == pieces


@pytest.mark.parametrize("n", [2, 3])
def test_tiled_cell_has_n2_tiles(n):
    xy, tag, L, x0 = cells_of("rectangular_95")
    nodes = xy.reshape(-1, 2)
    cells = np.arange(len(nodes)).reshape(-1, 3)
    tc, tx, tt = studies.tile_arrays(cells, nodes, tag, x0, L, n)
    lab, nt = tile_labels(tx[tc], tt == 1, n * L, x0)
    assert nt == n * n
    f, info = strength_field(SCATTER.by_tag(), tt, tx[tc], n * L, x0)
    assert info["ceramic"]["tiles"] == n * n and len(set(f[tt == 1])) == n * n


def test_field_independent_of_cell_and_vertex_order():
    xy, tag, L, x0 = cells_of("pellets_70")
    f, info = strength_field(SCATTER.by_tag(), tag, xy, L, x0)
    rng = np.random.default_rng(1)
    p = rng.permutation(len(tag))
    xs = xy[p][:, rng.permutation(3)]
    g, info2 = strength_field(SCATTER.by_tag(), tag[p], xs, L, x0)
    assert np.array_equal(g, f[p]) and info2 == info
    assert info["ceramic"]["tiles"] == 16
    assert np.all(f[tag == 2] == np.inf)                    # the polymer stays elastic
    assert len(np.unique(f[tag == 1])) == 16


def test_refined_cells_keep_their_tile_value():
    """Every triangle split in four (edge midpoints): the same tiles, the same value per tile."""
    xy, tag, L, x0 = cells_of("diamond_95")
    m = 0.5 * (xy[:, [0, 1, 2]] + xy[:, [1, 2, 0]])          # midpoints of edges 01, 12, 20
    kids = np.concatenate([np.stack([xy[:, 0], m[:, 0], m[:, 2]], 1), np.stack([m[:, 0], xy[:, 1], m[:, 1]], 1),
                           np.stack([m[:, 2], m[:, 1], xy[:, 2]], 1), np.stack([m[:, 0], m[:, 1], m[:, 2]], 1)])
    f, info = strength_field(SCATTER.by_tag(), tag, xy, L, x0)
    g, info4 = strength_field(SCATTER.by_tag(), np.tile(tag, 4), kids, L, x0)
    assert info4["ceramic"]["tile_f_t_Pa"] == info["ceramic"]["tile_f_t_Pa"]
    assert np.array_equal(g, np.tile(f, 4))


@pytest.mark.parametrize("m", [3.0, 10.0, 30.0])
def test_weibull_factors_have_mean_one(m):
    x = weibull_factors(40000, m, seed=5)
    cv = math.sqrt(math.gamma(1 + 2 / m) / math.gamma(1 + 1 / m) ** 2 - 1)   # of a Weibull of modulus m
    assert abs(x.mean() - 1.0) < 4 * cv / math.sqrt(x.size)
    assert x.std() == pytest.approx(cv, rel=0.03)
    # the k-th number does not depend on how many are drawn; another seed, other numbers
    assert np.array_equal(weibull_factors(7, m, 5), x[:7])
    assert not np.array_equal(weibull_factors(7, m, 6), x[:7])


def test_no_scatter_is_the_uniform_law():
    """Without f_t_weibull_m: no field, the same law arrays, the result dicts and keys as before."""
    xy, tag, L, x0 = cells_of("rectangular_90")
    mats = MaterialSet()
    assert strength_field(mats.by_tag(), tag, xy, L, x0) == (None, None)
    area = np.full(tag.size, 1e-7)
    a = laws.from_materials(mats.by_tag(), tag, area)
    b = laws.from_materials(mats.by_tag(), tag, area, f_t=np.where(tag == 1, mats.ceramic.f_t, np.inf))
    for k, v in laws.law_fields(a).items():
        assert np.array_equal(v, laws.law_fields(b)[k], equal_nan=True), k
    assert "f_t_weibull_m" not in mats.to_dict()["ceramic"] and "strength_seed" not in mats.to_dict()["ceramic"]
    with pytest.raises(InputError, match="strength field"):
        laws.from_materials(SCATTER.by_tag(), tag, area)


def test_material_inputs():
    with pytest.raises(InputError, match="polymer.f_t_weibull_m"):
        polymer(f_t_weibull_m=10.0)                         # no f_t to scatter
    with pytest.raises(InputError, match="strength_seed"):
        ceramic(f_t_weibull_m=10.0, strength_seed=-1)
    with pytest.raises(InputError, match="strength_seed"):
        ceramic(strength_seed=1.5)
    with pytest.raises(InputError, match="f_t_weibull_m"):
        ceramic(f_t_weibull_m=0.0)
    assert ceramic(strength_seed=4.0).strength_seed == 4
    p = argparse.ArgumentParser()
    add_material_arguments(p)
    ms = materials_from_args(p.parse_args(["--ceramic-f_t_weibull_m", "8", "--strength-seed", "11"]))
    assert (ms.ceramic.f_t_weibull_m, ms.ceramic.strength_seed) == (8.0, 11)
    assert ms.to_dict()["ceramic"]["f_t_weibull_m"] == 8.0
    assert materials_from_args(p.parse_args([])) == MaterialSet()


def test_toml_keys(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text("[ceramic]\nf_t_weibull_m = 12\nstrength_seed = 2\n")
    ms = load_materials(f)
    assert (ms.ceramic.f_t_weibull_m, ms.ceramic.strength_seed) == (12, 2)
    f.write_text("[ceramic]\nf_t_weibull_m = 12\nstrength_seed = \"none\"\n")
    with pytest.raises(InputError, match="strength_seed"):
        load_materials(f)


def test_explicit_model_result_and_keys(tmp_path):
    """The explicit model carries the field: per-cell nominal f_t, the result's strength_field
    block, the checkpoint key (a different seed is a different run) and the sweep case hash."""
    from rvehom import sweep
    rve = mesh.load(MESHES / "diamond_95.msh", MPI.COMM_WORLD)
    params = StrengthParams(theta_deg=0.0, rate=1000.0, strain_end=5e-4, n_output=20, refine=False)
    sr = run_strength(rve, SCATTER, params, tmp_path / "c.csv")
    sf = sr.result["strength_field"]["ceramic"]
    assert sf["tiles"] == 2 and sf["m"] == 10.0 and sf["seed"] == 3
    assert sf["f_t_min_Pa"] <= sf["f_t_mean_Pa"] <= sf["f_t_max_Pa"] and sf["f_t_min_Pa"] < sf["f_t_max_Pa"]
    ft = sr.model.law.tensile.f_t_nominal[sr.model.cell_tag == 1]
    assert set(np.unique(ft).tolist()) == set(sf["tile_f_t_Pa"])
    json.dumps(sr.result, default=str)
    k1 = checkpoint_key(rve, SCATTER, params, 1, sr.model.strength_field)
    other = MaterialSet(ceramic(f_t_weibull_m=10.0, strength_seed=4))
    m2 = ExplicitRVE(rve, other, StrainPath(0.0, 1000.0))
    k2 = checkpoint_key(rve, other, params, 1, m2.strength_field)
    assert k1["strength_field"] != k2["strength_field"] and k1["materials"] != k2["materials"]
    assert "strength_field" not in checkpoint_key(rve, MaterialSet(), params, 1)
    scene = {"mesh": {"file": str(MESHES / "diamond_95.msh")}, "load": {"thetas": [0], "rates": [1000]}}
    hashes = []
    for mat in ({}, {"ceramic": {"f_t_weibull_m": 10}}, {"ceramic": {"f_t_weibull_m": 10, "strength_seed": 1}}):
        sc = sweep.parse_scene({**scene, "materials": mat})
        c = sweep.make_cases(sc)[0]
        c.mesh_sha256 = "x"
        hashes.append(sweep.case_hash(c, sc))
    assert len(set(hashes)) == 3


@pytest.mark.slow
def test_same_field_on_one_and_two_ranks(mpi, tmp_path):
    """The field of an explicit model (pellets_70, 16 tiles) and of a refined diamond_90 cell
    (the refined mesh keeps the parent tile values) by cell centroid: the same on 1 and 2 ranks."""
    out1, out2 = tmp_path / "r1.json", tmp_path / "r2.json"
    mpi(1, ["tests/mpi_scatter.py", str(out1)])
    mpi(2, ["tests/mpi_scatter.py", str(out2)])
    a, b = json.loads(out1.read_text()), json.loads(out2.read_text())
    assert (a["ranks"], b["ranks"]) == (1, 2)
    assert a["pellets"]["info"]["ceramic"]["tiles"] == 16
    for k in ("pellets", "refined"):
        assert a[k]["field"] == b[k]["field"] and a[k]["info"] == b[k]["info"]
    assert a["refined"]["rounds"] >= 1 and a["refined"]["cells"] > 1760
    assert a["refined"]["info"]["ceramic"]["tile_f_t_Pa"] == a["unrefined_info"]["ceramic"]["tile_f_t_Pa"]


def test_static_path_uses_the_same_field():
    """The static model (rank-0 canonical cells) gets the explicit model's per-tile f_t, cell by
    cell (matched by centroid), and refuses nothing: the field is passed to from_materials."""
    import dolfinx
    from rvehom import static
    rve = mesh.load(MESHES / "pellets_70.msh", MPI.COMM_WORLD)
    by_tag = SCATTER.by_tag()
    gathered, (n_red, lengths, _) = static._gather_cells(rve, by_tag, "periodic")
    prob = static._canonical(*gathered, n_red, lengths, "periodic")
    sm = static.StaticModel(prob, by_tag, (1.0, 0.0, 0.0), "linear", 0.05)
    em = ExplicitRVE(rve, SCATTER, StrainPath(0.0, 100.0))
    assert sm.strength_field == em.strength_field and sm.strength_field["ceramic"]["tiles"] == 16
    cs = np.round(prob.X.mean(axis=1), 9)
    ce = np.round(dolfinx.mesh.compute_midpoints(em.mesh, 2, em.cells)[:, :2] - np.asarray(em.x0)[:2], 9)
    a = np.column_stack([cs, sm.law.tensile.f_t_nominal])
    b = np.column_stack([ce, em.law.tensile.f_t_nominal])
    a, b = a[np.lexsort((a[:, 1], a[:, 0]))], b[np.lexsort((b[:, 1], b[:, 0]))]
    assert np.array_equal(a, b)
