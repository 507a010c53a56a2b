"""Small studies behind the homogenised law: tiled cells (RVE size) and the volume fraction at
which square tiles give a target E* (the paper's Table 2 hypothesis).

* ``tile_rve(rve, n)``: the n x n periodic tiling of a 2D cell built from its own nodes and
  cells (every tile is the same mesh, shifted; coincident nodes on the shared sides merged).
  The periodic problem on the tiling has the tiled single-cell solution as its solution, so
  C* is the same to round-off (tests/test_studies.py), and any difference in a strength run
  is the cell size, not the mesh.
* ``vf_for_E(target)``: bisection on the ceramic volume fraction of a configuration (default
  square tiles, ``rectangular``) until the implicit periodic E* equals the target (default the
  paper's implicit 269 GPa); reports nu*, C11 there.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .errors import InputError, check_range

#: the paper's Table 2 (implicit and explicit E*, nu*) and its "from the stress-strain curve" E
PAPER_TABLE2 = {"empirical": (296e9, 0.213), "implicit": (269e9, 0.195), "explicit": (271e9, 0.197),
                "curve_E": 295e9}


def tile_arrays(cells: np.ndarray, coords: np.ndarray, tags: np.ndarray, x0, lengths, n: int,
                tol_rel: float = 1e-9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells, coords, tags) of the n x n tiling of a periodic 2D cell given as global arrays.

    Tile (i, j) is the cell shifted by (i a, j b); nodes closer than tol_rel x max(a, b) are
    merged (the shared sides of neighbouring tiles), so the tiling is one conforming mesh.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree
    n = int(check_range("tiles", n, 1, 16))
    cells = np.asarray(cells, np.int64)
    coords = np.asarray(coords, float)[:, :2]
    a, b = float(lengths[0]), float(lengths[1])
    nn = len(coords)
    X, C, T = [], [], []
    for i in range(n):
        for j in range(n):
            k = i * n + j
            X.append(coords + np.array([i * a, j * b]))
            C.append(cells + k * nn)
            T.append(np.asarray(tags))
    X, C, T = np.vstack(X), np.vstack(C), np.concatenate(T)
    pairs = cKDTree(X - np.asarray(x0, float)[:2]).query_pairs(tol_rel * max(a, b), output_type="ndarray")
    m = len(X)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) else \
        coo_matrix((m, m))
    _, label = connected_components(g, directed=False)
    # one representative (the first node) per merged group, in first-seen order
    uniq, first = np.unique(label, return_index=True)
    order = np.argsort(first)
    new_of_label = np.empty(len(uniq), np.int64)
    new_of_label[uniq[order]] = np.arange(len(uniq))
    return new_of_label[label][C], X[first[order]], T


def tile_rve(rve, n: int):
    """The n x n periodic tiling of a 2D RVEMesh (same comm), as a new RVEMesh.

    Collective. Lengths n a x n b, same x0 and volume fraction; report['tiles'] = n.
    """
    from .crack.distributed import gather_mesh, rebuild_mesh
    if rve.mesh.topology.dim != 2:
        raise InputError("tile_rve cell", f"{rve.mesh.topology.dim}D", "a 2D cell")
    n = int(check_range("tiles", n, 1, 16))
    gm = gather_mesh(rve.mesh, rve.cell_tags)
    cells, coords, tags = tile_arrays(gm.cells, gm.coords, gm.tags, rve.x0, rve.lengths, n)
    L = (n * rve.lengths[0], n * rve.lengths[1])
    out = rebuild_mesh(rve.mesh.comm, cells, coords, tags, rve.x0, L, path=rve.path, sha256=rve.sha256)
    out.report = {**{k: v for k, v in (rve.report or {}).items() if k in ("vf", "config", "vf_requested")},
                  "cells": out.report["cells"], "tiles": n, "source_cells": len(gm.cells),
                  "source": "tile_rve: the source cell's mesh repeated n x n"}
    return out


def vf_for_E(target_E: float = PAPER_TABLE2["implicit"][0], config: str = "rectangular",
             lo: float = 0.95, hi: float = 0.995, tol: float = 2e-4, materials=None, comm=None,
             cache=None, h: float | None = None, h_ceramic: float | None = None, max_iter: int = 20) -> dict:
    """The ceramic volume fraction at which the implicit periodic E* of `config` equals target_E (Pa).

    Bisection on vf in [lo, hi] (E* grows with vf), stopped when the bracket is narrower than
    tol; each step meshes the configuration (rvehom.mesh.from_config, default sizes unless h,
    h_ceramic given) and homogenises it. Returns vf, E*, nu*, C11 (Pa) at the final vf, every
    step, and the paper's Table 2 values beside them. Collective over comm.
    """
    from .elastic import homogenise
    from .mesh import from_config
    check_range("target_E", target_E, 0.0, None, lo_open=True)
    check_range("lo", lo, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("hi", hi, lo, 1.0, lo_open=True, hi_open=True)
    check_range("tol", tol, 0.0, 0.1, lo_open=True)
    kw = {k: v for k, v in (("h", h), ("h_ceramic", h_ceramic)) if v is not None}
    steps = []
    t0 = time.perf_counter()

    def E_at(vf):
        r = homogenise(from_config(config, vf, comm=comm, cache=cache, **kw), materials)
        C = np.asarray(r.C, float)
        steps.append({"vf": vf, "vf_measured": r.vf, "E_star": r.E_star, "nu_star": r.nu_star, "C11": C[0, 0],
                      "cells": r.ndofs // 2})
        return r.E_star

    E_lo, E_hi = E_at(lo), E_at(hi)
    if not E_lo <= target_E <= E_hi:
        raise InputError("target_E", target_E, f"between E*(vf={lo:g}) = {E_lo:.4g} and E*(vf={hi:g}) = {E_hi:.4g} Pa")
    a, b = lo, hi
    for _ in range(max_iter):
        if b - a <= tol:
            break
        m = 0.5 * (a + b)
        if E_at(m) < target_E:
            a = m
        else:
            b = m
    # linear interpolation inside the final bracket, then one check solve there
    sa = min((s for s in steps if math.isclose(s["vf"], a)), key=lambda s: 0)
    sb = min((s for s in steps if math.isclose(s["vf"], b)), key=lambda s: 0)
    vf = a + (target_E - sa["E_star"]) * (b - a) / (sb["E_star"] - sa["E_star"])
    E_at(vf)
    last = steps[-1]
    return {"target_E": target_E, "config": config, "vf": vf, "E_star": last["E_star"], "nu_star": last["nu_star"],
            "C11": last["C11"], "steps": steps, "wall_s": time.perf_counter() - t0,
            "paper": {"E_implicit": PAPER_TABLE2["implicit"][0], "nu_implicit": PAPER_TABLE2["implicit"][1],
                      "C11_from_curve": PAPER_TABLE2["curve_E"]},
            "note": "E* by the contract formula (C11, C12); the paper's 'E from the stress-strain curve' of a "
                    "uniaxial strain test is sigma11/eps11 = C11"}
