"""The compiled fused explicit kernel (rvehom.fused) against the numpy path (rvehom.damage /
rvehom.explicit): the law cell by cell, 500-step runs with damage on a two-phase mesh with the
compressive law (1 and 2 ranks), the deterministic assembly (bit-identical on 1 and 2 ranks),
the on-disk cache across processes and the fallback to numpy."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401
from mpi4py import MPI

from rvehom import fused
from rvehom.errors import InputError
from rvehom.explicit import ExplicitOptions, ExplicitRVE
from rvehom.laws import CellLaw
from rvehom.loading import StrainPath
from rvehom.materials import ceramic, lame, polymer
from rvehom.periodic import box_rve

from conftest import ROOT

L = 0.0204
E_C, NU_C, FT, GF = 304e9, 0.21, 250e6, 38.5
HISTORY = ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc")

needs_numba = pytest.mark.skipif(not fused.available(), reason="compiled kernel unavailable here")


def _history(rng, n, nstep, e0):
    """Strain paths (nstep, 3, n): loading past e0 (some cells in one step), unloading,
    rotating principal axes, compression; random per-cell amplitudes and axes."""
    t = np.linspace(0.0, 1.0, nstep)[:, None]
    e1 = rng.uniform(0.3, 5.0, n) * e0 * (np.sin(2.2 * np.pi * t) + 0.4 * np.sin(6.1 * np.pi * t))
    jump = rng.random(n) < 0.15
    e1[:, jump] = np.where(t > 0.4, 2.5 * e0, 0.4 * e0)
    e2 = rng.uniform(-1.2, 1.0, n) * e1
    phi = rng.uniform(0, np.pi, n) + rng.uniform(-1.5, 1.5, n) * t
    c, s = np.cos(phi), np.sin(phi)
    eps = np.stack([e1 * c * c + e2 * s * s, e1 * s * s + e2 * c * c, 2 * (e1 - e2) * c * s], axis=1)
    return eps + rng.normal(0.0, 0.03 * e0, eps.shape)


def _two_phase_law(n, rng, law="linear", compressive=True, snapback=False) -> CellLaw:
    """A per-cell composed law: every 4th cell polymer-like (elastic), the others ceramic."""
    lam_c, mu_c = lame(E_C, NU_C)
    soft = np.arange(n) % 4 == 0
    lam, mu = np.where(soft, 2.0e9, lam_c), np.where(soft, 0.8e9, mu_c)
    h = rng.uniform(2e-5, 1.5e-3 if snapback else 1.5e-4, n)
    kw = dict(law=law, warn=False)
    if compressive:
        kw.update(f_c=np.where(soft, np.inf, 0.9 * FT), phi_deg=30.0, G_c=5 * GF)
    return CellLaw.build(lam, mu, np.where(soft, np.inf, FT), np.full(n, GF), h, **kw)


@needs_numba
@pytest.mark.parametrize("variant", ["linear", "exponential", "tensile-only", "snapback"])
def test_law_cell_by_cell_equals_numpy_law(variant):
    """fused.law_stress on strain histories gives the numpy law's (CellLaw.update) stresses and
    history: bit-identical (exponential: numpy's exp may round differently from libm's, so to
    1e-13 of each field's largest value; the initiation angle angle0, an output field, to 1 ulp:
    numpy's arctan2 vs libm's atan2)."""
    rng = np.random.default_rng(3)
    n, nstep = 800, 90
    law = _two_phase_law(n, rng, law="exponential" if variant == "exponential" else "linear",
                         compressive=variant != "tensile-only", snapback=variant == "snapback")
    ref = law.initial_state()
    mine = ref.copy()
    lawp, flags = fused.law_arrays(law, mine)
    st = fused.state_tuple({k: getattr(mine, k) for k in fused.STATE_FIELDS})
    ptab, phase = fused.phase_table(lawp)
    assert ptab.shape[0] == 2
    sig_f, sig_n = np.empty((3, n)), np.empty((3, n))
    exp_law = law.tensile.law == "exponential"
    tol = 0.0 if not exp_law else 1e-13
    for eps in _history(rng, n, nstep, FT / law.tensile.M.max()):
        eps = np.ascontiguousarray(eps)
        _, ref = law.update(eps.T, ref, out=sig_n.T, inplace=True)
        fused.law_stress(eps, sig_f, phase, ptab, lawp, st, flags, exp_law, law.has_compressive, True)
        np.testing.assert_allclose(sig_f, sig_n, rtol=tol, atol=tol * np.abs(sig_n).max())
    for k in fused.STATE_FIELDS:
        a, b = getattr(mine, k), getattr(ref, k)
        rt = max(tol, 2 * np.finfo(float).eps) if k == "angle0" else tol
        big = np.max(np.abs(b[np.isfinite(b)]), initial=0.0)
        np.testing.assert_allclose(a, b, rtol=rt, atol=tol * big, err_msg=k, equal_nan=True)
    np.testing.assert_array_equal(np.flatnonzero(flags & fused.F_DAM), ref.damaged)
    np.testing.assert_array_equal(np.flatnonzero(flags & fused.F_CRUSH), ref.crushed)
    # the histories are not trivial: damaged, broken, elastic, crushed cells
    om = ref.omega[law.tensile.brittle]
    assert np.count_nonzero(om > 0) > 100 and np.count_nonzero(om == 0) > 20 and np.count_nonzero(om > 0.99) > 5
    if variant != "tensile-only":
        assert np.count_nonzero(ref.omega_c > 0) > 10
    if variant == "snapback":
        assert law.tensile.n_snapback > 50



@needs_numba
def test_fused_step_fast_path_equals_numpy_law():
    """fused_step's elastic fast path (cells below both bounds skip the law) and its _slow_cell
    give the numpy law's stresses and history bit for bit: n separate cells (3 nodes each,
    gradients (1, 0) and (0, 1), so the strain from u is exact) on the strain histories of
    the law test, two phases, compressive law on, linear softening."""
    rng = np.random.default_rng(5)
    n, nstep = 800, 90
    law = _two_phase_law(n, rng)
    ref = law.initial_state()
    mine = ref.copy()
    lawp, flags = fused.law_arrays(law, mine)
    st = fused.state_tuple({k: getattr(mine, k) for k in fused.STATE_FIELDS})
    ptab, phase = fused.phase_table(lawp)
    dofs = 2 * np.arange(3 * n, dtype=np.uint32)
    grad = np.tile([1.0, 0.0, 0.0, 1.0], n)
    area, rows = np.ones(n), np.arange(n, dtype=np.int64)
    u, f = np.zeros(6 * n), np.zeros(6 * n)
    eps_f, sig_f, sig_n = np.empty((3, n)), np.empty((3, n)), np.empty((3, n))
    nod = (np.zeros(6 * n), np.zeros(6 * n), np.ones(3 * n), np.ones(3 * n))
    fast = 0
    for eps in _history(rng, n, nstep, FT / law.tensile.M.max()):
        eps = np.ascontiguousarray(eps)
        _, ref = law.update(eps.T, ref, out=sig_n.T, inplace=True)
        u[2::6], u[3::6], u[5::6] = eps[0], eps[2], eps[1]        # node 1 (e11, gamma), node 2 (0, e22)
        fast += np.count_nonzero(~(flags & (fused.F_DAM | fused.F_CRUSH)).astype(bool)
                                 & (np.maximum(sig_n[0], sig_n[1]) + np.abs(sig_n[2]) < st[fused.S_THR_LO]))
        fused.fused_step(np.zeros(3), np.zeros(3), u, f, dofs, grad, area, phase, ptab, lawp, st, flags, False,
                         law.has_compressive, rows, st, False, eps_f, sig_f, True, False, *nod, 1.0, 1.0, 0.0)
        np.testing.assert_array_equal(eps_f, eps)
        np.testing.assert_array_equal(sig_f, sig_n)
    for k in fused.STATE_FIELDS:
        np.testing.assert_array_equal(getattr(mine, k), getattr(ref, k), err_msg=k)
    np.testing.assert_array_equal(np.flatnonzero(flags & fused.F_DAM), ref.damaged)
    np.testing.assert_array_equal(np.flatnonzero(flags & fused.F_CRUSH), ref.crushed)
    assert fast > n * nstep // 10 and ref.damaged.size > 100 and ref.crushed.size > 10    # both paths taken


def _two_phase_model(comm, kernel="numpy", assembly="deterministic", damping=0.0, n=12, rate=6000.0):
    """Ceramic tile (compressive law on) in a polymer frame, loaded at -60 deg (tension in x,
    compression in y) so that both laws act within 500 steps; dt fixed (rank independent)."""
    tile = lambda m: (np.abs(m[0] - L / 2) < 0.3 * L) & (np.abs(m[1] - L / 2) < 0.3 * L)  # noqa: E731
    rve = box_rve((n, n), lengths=(L, L), comm=comm, ceramic=tile, diagonal="crossed")
    mats = {1: ceramic(G_f_given=400.0, f_c=1.2e9), 2: polymer()}
    return ExplicitRVE(rve, mats, StrainPath(-60.0, rate),
                       ExplicitOptions(dt=2e-9, damping=damping, kernel=kernel, assembly=assembly))


def _rel(a, b) -> float:
    """max |a - b| / max |b| (0 when both vanish); NaN entries must coincide."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(b)
    assert np.array_equal(ok, np.isfinite(a))
    s = np.max(np.abs(b[ok]), initial=0.0)
    return 0.0 if s == 0 else float(np.max(np.abs(a[ok] - b[ok]), initial=0.0) / s)


def _differences(a: ExplicitRVE, b: ExplicitRVE) -> dict:
    """Relative differences of b's state (state_dict, cell strain/stress) from a's."""
    da, db = a.state_dict(), b.state_dict()
    assert set(da) == set(db)
    out = {k: _rel(db[k], v) for k, v in da.items()}
    out.update(eps=_rel(b.eps, a.eps), sig=_rel(b.sig, a.sig))
    return out


@needs_numba
@pytest.mark.parametrize("assembly", fused.ASSEMBLIES)
def test_500_steps_equal_numpy_path(assembly):
    """500 steps with tensile and compressive damage on a two-phase mesh: the compiled kernel
    equals the numpy path to 1e-12 relative (u, v, cell strain/stress, every law-state field,
    the work and damping ledgers), with and without damping; the row and energies too."""
    for damping in (0.0, 2e5):
        ref = _two_phase_model(MPI.COMM_SELF, damping=damping)
        com = _two_phase_model(MPI.COMM_SELF, "compiled", assembly, damping=damping)
        assert ref.kernel == "numpy" and com.kernel == "compiled" and com.info()["assembly"] == assembly
        for chunk in (1, 99, 150, 250):          # uneven chunks: the compiled loop's restarts
            ref.step(chunk)
            com.step(chunk)
        d = _differences(ref, com)
        bad = {k: v for k, v in d.items() if not v <= 1e-12}
        assert not bad, bad
        ra, rb = ref.row(), com.row()
        scale = {p: max(abs(v) for k, v in ra.items() if k.startswith(p)) for p in ("sig", "eps")}
        off = {k: (v, rb[k]) for k, v in ra.items() if k not in ("energy_error", "energy_error_work")
               and not abs(rb[k] - v) <= 1e-12 * scale.get(k[:3], abs(v))}   # sig/eps: of the largest
        assert not off, off
        st = ref.state
        assert np.count_nonzero(st.omega > 0.5) > 20 and np.count_nonzero(st.omega_c > 0.1) > 20
        assert np.count_nonzero(st.omega == 0) > 100               # polymer and intact cells too
        np.testing.assert_array_equal(com.state.damaged, st.damaged)
        np.testing.assert_array_equal(com.state.crushed, st.crushed)
        if damping:
            assert ref.ledger.damping > 0


@needs_numba
def test_checkpoints_cross_between_kernels():
    """A compiled run's state_dict continues on the numpy path and back: 150 + 150 steps equal
    300 steps of either (to 1e-12)."""
    ref = _two_phase_model(MPI.COMM_SELF)
    ref.step(300)
    for first, second in (("compiled", "numpy"), ("numpy", "compiled")):
        a, b = _two_phase_model(MPI.COMM_SELF, first), _two_phase_model(MPI.COMM_SELF, second)
        a.step(150)
        b.load_state(a.state_dict())
        b.step(150)
        bad = {k: v for k, v in _differences(ref, b).items() if not v <= 1e-12}
        assert not bad, (first, second, bad)


@needs_numba
@pytest.mark.parametrize("assembly", fused.ASSEMBLIES)
def test_force_contributor_on_the_compiled_path(assembly):
    """A nodal-access force contributor (a stiff spring, the contact contract) on the compiled
    path: the same forces, work ledger and state as the numpy path (1e-12)."""
    class Spring:
        """A stiff spring between two nodes through nodes / force_at / omega2_bound / needs_dt_update."""

        def __init__(self, model, k):
            X = model.ops.X
            self.i = int(np.argmin(np.linalg.norm(X - [0.3 * L, 0.3 * L], axis=1)))
            self.j = int(np.argmin(np.linalg.norm(X - [0.7 * L, 0.6 * L], axis=1)))
            self.k = k

        def nodes(self, model):
            return model.V.dofmap.index_map.local_to_global(np.array([self.i, self.j], np.int32)).astype(np.int64)

        def force_at(self, model, u, v):
            d = u[0] - u[1]
            return np.array([-self.k * d, self.k * d])

        def omega2_bound(self, model):
            mass = model.nodal_mass()
            return self.k * (1 / mass[self.i] + 1 / mass[self.j])

        def needs_dt_update(self, model):
            return False

    models = []
    for kernel in ("numpy", "compiled"):
        m = _two_phase_model(MPI.COMM_SELF, kernel, assembly, rate=3000.0)
        m.add_force(Spring(m, 20 * ceramic().E))           # lowers dt below the requested 2e-9 s
        m.step(300)
        models.append(m)
    a, b = models
    assert a.ledger.contact != 0.0
    bad = {k: v for k, v in _differences(a, b).items() if not v <= 1e-12}
    assert not bad, bad


def test_mpi_equal_and_rank_count_independent(mpi, tmp_path):
    """tests/mpi_fused.py on 1 and 2 ranks: both assemblies equal the numpy path to 1e-12 on
    each; the deterministic one is bit-identical between 1 and 2 ranks (u at every cell vertex,
    strain, stress, all law-state fields, per cell by position), also on a two-phase gmsh cell
    with the power-iteration dt (rounded); the numpy path is not."""
    if not fused.available():
        pytest.skip("compiled kernel unavailable here")
    out = {}
    for n in (1, 2):
        p = tmp_path / f"r{n}.npz"
        mpi(n, ["tests/mpi_fused.py", str(p)])
        out[n] = dict(np.load(p))
    for n, d in out.items():
        worst = {k: float(v) for k, v in d.items() if k.startswith("rel_") and not float(v) <= 1e-12}
        assert not worst, (n, worst)
        assert int(d["damaged"]) > 20 and int(d["crushed"]) > 20
    one, two = out[1], out[2]
    assert np.array_equal(one["key"], two["key"])
    fields = [k for k in one if k.startswith(("det_", "gmsh_"))]
    assert len(fields) >= 20 and int(one["gmsh_damaged"]) > 10
    for k in fields:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    d = np.max(np.abs(one["numpy_sig"] - two["numpy_sig"])) / np.max(np.abs(one["numpy_sig"]))
    print(f"numpy path, 1 vs 2 ranks after 500 steps: max stress difference {d:.2e} of the largest")
    assert d > 0


def _run_py(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run a Python snippet with the repo on the path; its stdout/stderr."""
    e = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", **(env or {}))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, cwd=ROOT,
                          timeout=600)


def test_compiled_kernels_cached_across_processes(tmp_path):
    """A fresh cache directory: the first process compiles (first-call time reported), the
    second loads every kernel from the cache (hits, no misses) and starts faster."""
    if fused.numba is None:
        pytest.skip("numba not installed")
    code = "import json; from rvehom import fused; print(json.dumps(fused.kernel_report()))"
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = []
    for _ in range(2):
        r = _run_py(code, env)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert first["available"] and first["cache_misses"] > 0 and first["cache_dir"] == env["NUMBA_CACHE_DIR"]
    assert second["cache_misses"] == 0 and second["cache_hits"] >= len(fused._dispatchers())
    assert second["first_call_s"] < first["first_call_s"]
    assert any((tmp_path / "cache").rglob("*.nbi"))
    print(f"first call: compile {first['first_call_s']:.2f} s, from cache {second['first_call_s']:.2f} s")


def test_fallback_without_numba_one_line():
    """numba missing: select_kernel gives 'numpy' and says why in exactly one line (once)."""
    code = ("import sys; sys.modules['numba'] = None\n"
            "from rvehom import fused\n"
            "print(fused.select_kernel(None), fused.select_kernel('compiled'), fused.select_kernel('numpy'),"
            " fused.available())")
    r = _run_py(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["numpy", "numpy", "numpy", "False"]
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "compiled kernel unavailable" in lines[0] and "numba" in lines[0], r.stderr


def test_fallback_when_compilation_fails(monkeypatch, capsys):
    """A compilation error: numpy path, one line naming the error; the compiled stepper refuses."""
    def broken():
        raise RuntimeError("no LLVM target here")
    monkeypatch.setattr(fused, "_STATUS", {})
    monkeypatch.setattr(fused, "_warm_up", broken)
    assert fused.select_kernel("compiled") == "numpy"
    assert fused.select_kernel(None) == "numpy"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "compilation failed" in err[0] and "no LLVM target here" in err[0]
    with pytest.raises(InputError, match="kernel"):
        fused.FusedStep(None)


def test_select_kernel_and_inputs_checked():
    """Unknown kernel/assembly names stop with InputError; non-periodic cells take the numpy path."""
    with pytest.raises(InputError, match="kernel"):
        fused.select_kernel("fortran")
    with pytest.raises(InputError, match="kernel"):
        ExplicitOptions(kernel="fortran")
    with pytest.raises(InputError, match="assembly"):
        ExplicitOptions(assembly="sorted")
    if fused.available():
        assert fused.select_kernel(None) == "compiled"
    rve = box_rve((4, 4), lengths=(L, L), comm=MPI.COMM_SELF)
    mat = ceramic(G_f_given=4000.0)
    m = ExplicitRVE(rve, {1: mat, 2: mat}, StrainPath(0, 100.0), ExplicitOptions(bc="simplified", kernel="compiled"))
    assert m.kernel == "numpy"
    with pytest.raises(InputError, match="bc"):
        fused.cells_from_model(m)
    with pytest.raises(InputError, match="assembly"):
        fused.cells_from_model(m, "sorted")


def test_round_dt():
    """round_dt: below dt by < 2^-35 relative; values 1e-15 apart (power-iteration noise) agree."""
    rng = np.random.default_rng(0)
    dt = rng.uniform(1e-10, 1e-7, 2000)
    r = np.array([fused.round_dt(x) for x in dt])
    assert np.all(r <= dt) and np.all((dt - r) / dt < 2.0 ** -35)
    same = np.array([fused.round_dt(x * (1 + 1e-15)) == fused.round_dt(x) for x in dt])
    assert same.mean() > 0.99
