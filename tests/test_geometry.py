"""Unit-cell generators: exact volume fractions, periodic meshes, resolved strips, bad input."""

import math

import numpy as np
import pytest

from rvehom import geometry
from rvehom.errors import InputError

SIDE = geometry.SIDE
TILED = ("laminate", "rectangular", "diamond", "hexagonal")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Build each (config, vf) once with the default sizes; cache summaries per module."""
    folder = tmp_path_factory.mktemp("geom")
    cache = {}

    def get(config, vf, **kw):
        key = (config, vf, tuple(sorted(kw.items())))
        if key not in cache:
            name = f"{config}_{vf}_{len(cache)}.msh"
            cache[key] = geometry.build(config, vf, folder / name, **kw)
        return cache[key]
    return get


@pytest.mark.parametrize("config", TILED)
@pytest.mark.parametrize("vf", [0.90, 0.95, 0.99])
def test_vf_and_periodicity(built, config, vf):
    """Measured VF within 0.5 % of the request, opposite nodes match to < 1e-12 side."""
    s = built(config, vf)
    assert abs(s["vf"] - vf) / vf < 0.005
    assert abs(s["vf_geometry"] - vf) < 1e-12          # the analytic geometry is exact
    assert s["periodic_mismatch"] is not None
    assert s["periodic_mismatch"] < 1e-12 * SIDE
    assert s["periodic_curve_pairs"] >= 2
    assert s["min_angle_deg"] > 15.0
    assert s["cells_per_tag"][1] > 0 and s["cells_per_tag"][2] > 0


@pytest.mark.parametrize("config", TILED)
def test_strips_resolved_at_99(built, config):
    """At 99 % every mesh path across a polymer strip has >= 2 edges (>= 2 elements)."""
    s = built(config, 0.99)
    assert s["strip"] < 2.1e-4                          # about 0.1 mm strips
    assert s["strip_spanning_edges"] == 0
    assert s["strip_elements_bound"] >= 1.8
    assert s["cells"] < 60000                           # graded ceramic keeps it sane


def test_spanning_edges_detect_thin_strips(tmp_path):
    """The strip measure is not vacuous: h = 1.5 x strip gives one-element-thick spots."""
    lay = geometry.layout("hexagonal", 0.95)
    s = geometry.build("hexagonal", 0.95, tmp_path / "h.msh", h=1.5 * lay.strip)
    assert s["strip_spanning_edges"] > 0


def test_hexagonal_cell_is_a_by_a_sqrt3(built):
    """Hexagonal cells are side x side*sqrt(3) (two tiles), reported as lengths."""
    s = built("hexagonal", 0.95)
    assert s["lengths"][0] == pytest.approx(SIDE, rel=1e-12)
    assert s["lengths"][1] == pytest.approx(SIDE * math.sqrt(3), rel=1e-12)


def test_pellets_70(built):
    """Pellets reach 0.7: VF within 0.5 %, periodic, mixed sizes wrapped across edges."""
    s = built("pellets", 0.70)
    assert abs(s["vf"] - 0.70) / 0.70 < 0.005
    assert s["periodic_mismatch"] < 1e-12 * SIDE
    assert s["strip_spanning_edges"] == 0
    lay = geometry.layout("pellets", 0.70)
    radii = sorted({round(r, 12) for _, _, r in lay.pellets})
    assert len(radii) >= 3                               # mixed diameters
    assert len(lay.circles) > len(lay.pellets)           # some pellets wrap across edges


def test_pellet_layout_rules_and_seed():
    """Gaps >= gap between pellets (periodic), seeds reproduce, other seeds differ."""
    a = np.array(geometry.layout("pellets", 0.7, seed=3).pellets)
    b = np.array(geometry.layout("pellets", 0.7, seed=3).pellets)
    c = np.array(geometry.layout("pellets", 0.7, seed=4).pellets)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    L = SIDE
    gap = geometry.default_gap(SIDE)
    d = a[:, None, :2] - a[None, :, :2]
    d -= L * np.round(d / L)
    dist = np.hypot(d[..., 0], d[..., 1]) + np.diag(np.full(len(a), np.inf))
    assert (dist - a[:, None, 2] - a[None, :, 2]).min() >= gap * (1 - 1e-9)
    assert math.pi * (a[:, 2] ** 2).sum() / L**2 == pytest.approx(0.7, rel=1e-12)


@pytest.mark.parametrize("config", TILED)
@pytest.mark.parametrize("vf", [0.3, 0.9, 0.995])
def test_layout_vf_exact(config, vf):
    """The analytic layouts hit the volume fraction exactly over the buildable range."""
    assert geometry.layout(config, vf).vf == pytest.approx(vf, rel=1e-13)
    assert geometry.layout(config, vf, tiles=3).vf == pytest.approx(vf, rel=1e-13)


def test_tiles(tmp_path):
    """tiles=2 doubles the cell, keeps the volume fraction and the periodicity."""
    s = geometry.build("rectangular", 0.95, tmp_path / "r2.msh", tiles=2, h_ceramic=SIDE / 6)
    assert s["lengths"] == pytest.approx([2 * SIDE, 2 * SIDE], rel=1e-12)
    assert abs(s["vf"] - 0.95) < 1e-9
    assert s["periodic_mismatch"] < 1e-12 * SIDE


@pytest.mark.parametrize("kw, name", [
    (dict(config="octagonal", vf=0.9), "config"),
    (dict(config="rectangular", vf=0.999), "vf"),
    (dict(config="laminate", vf=0.1), "vf"),
    (dict(config="pellets", vf=0.9), "vf"),
    (dict(config="diamond", vf=float("nan")), "vf"),
    (dict(config="rectangular", vf=0.9, side=-0.02), "side"),
    (dict(config="rectangular", vf=0.9, h=-1e-4), "h"),
    (dict(config="rectangular", vf=0.9, h=0.0), "h"),
    (dict(config="rectangular", vf=0.9, h=1e-3, h_ceramic=1e-4), "h_ceramic"),
    (dict(config="rectangular", vf=0.9, tiles=0), "tiles"),
    (dict(config="rectangular", vf=0.9, grading=-1), "grading"),
    (dict(config="pellets", vf=0.5, gap=-1e-4), "gap"),
    (dict(config="rectangular", vf=0.9, h=2e-4, h_corner=3e-4), "h_corner"),
    (dict(config="rectangular", vf=0.9, h_corner=-1e-5), "h_corner"),
    (dict(config="laminate", vf=0.9, h_corner=1e-5), "h_corner"),
])
def test_bad_inputs(tmp_path, kw, name):
    """Bad input stops with an InputError naming the input, its value and the range."""
    kw = dict(kw)
    with pytest.raises(InputError) as e:
        geometry.build(kw.pop("config"), kw.pop("vf"), tmp_path / "x.msh", **kw)
    assert e.value.name == name
    assert "expected" in str(e.value)
    assert not (tmp_path / "x.msh").exists()


def test_vf_error_names_range():
    """The VF message gives the configuration's buildable interval."""
    with pytest.raises(InputError, match=r"\[0\.3, 0\.995\] for diamond"):
        geometry.layout("diamond", 0.999)


@pytest.mark.parametrize("config", ["rectangular", "hexagonal"])
def test_corner_size(tmp_path, config):
    """h_corner refines at the tile corners only: the smallest edge there is about h_corner, edges
    away from every corner keep the strip size, VF and periodicity are unchanged."""
    import meshio
    h, hc = 4e-4, 8e-4
    base = geometry.build(config, 0.95, tmp_path / "a.msh", h=h, h_ceramic=hc)
    fine = geometry.build(config, 0.95, tmp_path / "b.msh", h=h, h_ceramic=hc, h_corner=h / 8)
    assert fine["h_corner"] == h / 8 and base["h_corner"] is None
    assert fine["periodic_mismatch"] < 1e-12 * SIDE
    assert abs(fine["vf"] - base["vf"]) < 1e-9
    assert base["edge_min"] > h / 4 and fine["edge_min"] < h / 4
    m = meshio.read(tmp_path / "b.msh")
    x, tri = m.points[:, :2], m.cells_dict["triangle"]
    lay = geometry.layout(config, 0.95)
    corners = np.concatenate(lay.polygons)
    cen = x[tri].mean(axis=1)
    d = np.min(np.linalg.norm(cen[:, None, :] - corners[None, :, :], axis=2), axis=1)
    a, b = x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]]
    size = np.sqrt(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))        # sqrt(2 x area)
    assert np.min(size[d < h / 8]) < h / 4          # refined at a corner
    assert np.min(size[d > 5 * h]) > h / 4          # not far from the corners
