"""The fractured run's fixed costs (issue 12): the fracture check inside the compiled step loop,
the contact springs inside dt_crit's power iteration, the warm-started iteration after a remesh."""

import numpy as np
import pytest


def _scene():
    """The weak-row explicit scene of tests/mpi_fracture.py (imported here: it loads DOLFINx)."""
    import mpi_fracture
    return mpi_fracture


def _compiled():
    from rvehom import fused
    if not fused.available():
        pytest.skip("compiled kernel unavailable here")


def test_watch_in_the_step_loop_same_run_fewer_hook_calls():
    """With the check in the compiled loop the hook is called only where a cell failed, and the
    run is the same to the bit as the hook called every `every` steps (watch off)."""
    _compiled()
    mod = _scene()
    runs = {}
    for name in ("watch", "every"):
        def setup(model, hook, name=name):
            if name == "every":
                hook.watch = lambda model: None          # no compiled form: called every 5 steps
        runs[name] = mod.explicit_run(n=12, setup=setup)
    (ma, ha, ra), (mb, hb, rb) = runs["watch"], runs["every"]
    assert ma._watch() is not None and mb._watch() is None
    assert [(e["step"], e["new_facets"]) for e in ha.events] == [(e["step"], e["new_facets"]) for e in hb.events]
    assert len(ha.events) >= 1 and ma.nstep == mb.nstep
    assert np.array_equal(ma.u_r, mb.u_r) and np.array_equal(ma.state.kappa, mb.state.kappa)
    assert [r["sig22"] for r in ra.rows] == [r["sig22"] for r in rb.rows]
    ea, eb = ma.energy(), mb.energy()
    assert all(ea[k] == eb[k] for k in ("kinetic", "elastic", "external", "contact", "dissipated"))
    calls_a, calls_b = ma.timings()["callbacks"], mb.timings()["callbacks"]
    assert calls_b >= ma.nstep // 5 - 1                  # every 5 steps
    assert calls_a <= 3 * len(ha.events) + 2             # only at the checks where something failed


def test_contact_springs_in_the_power_iteration():
    """After an insertion dt_crit's eigenvalue is that of M^-1 (K + K_c) (the springs taken
    closed, the damping reduction in them): between the bulk alone and the old sum bound, close
    to a long cold iteration, and the reported element bound stays below dt_crit."""
    _compiled()
    from rvehom.explicit import stable
    mod = _scene()
    m, hook, _ = mod.explicit_run(n=12)
    assert len(hook.events) >= 1 and m.timings()["rebuilds"] == len(hook.events)
    lin = hook.contact.linear_stiffness(m)
    assert lin is not None and lin[0] is hook.contact.pc
    couple = m._couple([lin[1]])
    lam_true = stable.power_lambda(m.ops, m.law.effective, 1500, couple)
    lam_bulk = stable.power_lambda(m.ops, m.law.effective, 1500)
    gersh = hook.contact.omega2_bound(m)
    s = m._stable_cache[1]
    assert s.extra == 0.0 and s.extra_bound == pytest.approx(gersh, rel=1e-12)
    assert lam_bulk < lam_true < lam_bulk + gersh
    assert lam_true < 0.85 * (lam_bulk + gersh)         # the sum bound (before) was >15 % pessimistic
    assert 0.99 * lam_true <= m.lambda_K <= lam_true * (1 + 1e-9)
    assert m.dt_crit == pytest.approx(2.0 / np.sqrt(m.lambda_K), rel=1e-12)
    assert m.dt_crit_element <= m.dt_crit
    # warm started after the remesh: the bulk and the coupled iteration together take fewer than
    # one cold iteration's 100
    assert s.iterations < m.options.power_iterations
    assert m.timings()["rebuild_power_iterations"] < m.options.power_iterations * len(hook.events)
    # the bulk alone (the cells' dt_crit): carried over the remesh, a lower bound, close
    assert 0.99 * lam_bulk <= m.lambda_bulk <= lam_bulk * (1 + 1e-9)
    # dt once damaged: dt_factor_damaged x the cells' own dt_crit, below dt_factor x the coupled one
    o = m.options
    assert m.dt == pytest.approx(min(o.dt_factor * m.dt_crit, o.dt_factor_damaged * m.dt_crit_bulk), rel=1e-12)
    assert m.dt < o.dt_factor * m.dt_crit


def test_fractured_run_takes_the_smeared_runs_steps_and_keeps_its_balance():
    """With the default factors the contact springs do not lower dt (dt_factor_damaged x the
    cells' dt_crit is below dt_factor x the coupled one): about as many steps as the smeared run,
    and the energy balances stay closed."""
    _compiled()
    mod = _scene()
    m0 = mod.weak_row_model(24)[0]
    m0.run(1.5e-4, n_output=150)
    m, hook, hist = mod.explicit_run(n=24)
    assert len(hook.events) >= 1
    assert m.nstep <= 1.01 * m0.nstep
    assert max(r["energy_error"] for r in hist.rows) < 0.01
    e, c = m.energy(), hook.contact.energy(m)
    tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + c["contact_stored"] + c["contact_dissipated"]
    assert abs(tot - e["external"]) < 0.01 * e["external"]
