"""SUNDIALS called from C on the compiled model (runtime/engine/direct.py) against LSODA, the CasADi
path and the compiled blocks; and its refusals.

SUNDIALS comes from the sundials4py wheel the Makefile installs: nothing here is skipped for want of
it (a missing driver fails).
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from autobal.runtime.engine import analysis, direct, dynamics as dyn, simulate as sim, sundials
from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.errors import IntegrationError, SettingError

RPM = 15000.0


@pytest.fixture(scope="module")
def transient():
    """Blade 3 lost at t = 0 at 15000 rpm, with the balls, 0.02 s at rtol 1e-10."""
    cfg = defaults()
    x0, _ = sim.initial_state(cfg, RPM)
    runs = {integ: sim.run(cfg, RPM, x0, 0.02, [sim.Event(0.0, 3)], rtol=1e-10, integrator=integ)
            for integ in ("lsoda", "cvodes", "cvodes-direct", "idas-direct")}
    return cfg, runs


@pytest.mark.parametrize("integrator", ["cvodes-direct", "idas-direct"])
def test_direct_integrators_agree_with_lsoda_on_a_blade_loss_transient(transient, integrator):
    _, runs = transient
    a, b = runs["lsoda"][-1], runs[integrator][-1]
    assert a.coordinates == b.coordinates and np.array_equal(a.t, b.t)
    assert a.bearing_load.max() > 100.0  # the loss really shook the rotor
    scale = sim.state_scale(a.coordinates)
    # bounds: about 10 x what they agree to (measured: state 2.8e-6 / 2.0e-6 of its scale, largest load
    # 8.5e-8 / 6.1e-8, CVODES / IDAS; LSODA and CasADi's CVODES agree to the same 2.8e-6)
    err = np.max(np.abs(a.x - b.x) / scale)
    load = np.max(np.abs(a.bearing_load - b.bearing_load)) / a.bearing_load.max()
    assert err < 3e-5 and load < 1e-6, (err, load)
    assert b.n_rhs > 0 and b.n_jac > 0 and b.n_steps > 0


def test_direct_cvodes_takes_the_steps_of_casadis_cvodes(transient):
    """The same method (BDF-3, Newton on the compiled Jacobian, the same tolerances) in two bindings
    (CasADi's bundled SUNDIALS on the scaled state, the system's on x): measured 8.6e-9 of the scale."""
    _, runs = transient
    a, b = runs["cvodes"][-1], runs["cvodes-direct"][-1]
    assert np.max(np.abs(a.x - b.x) / sim.state_scale(a.coordinates)) < 1e-7


def test_idas_newton_solvers_take_the_same_run(transient):
    """The block-arrow solve (the default) against one dense LU of K.  The solves differ by rounding,
    which moves the step sequence, so the runs agree to what the error control allows, not bit for
    bit (against 2e-6 of the state scale between IDAS and LSODA)."""
    newton = "dense"
    cfg, runs = transient
    x0, _ = sim.initial_state(cfg, RPM)
    other = sim.simulate(analysis.model_of, cfg.structure, lambda m: cfg.parameters(RPM, m.structure.present), x0,
                         0.02, [sim.Event(0.0, 3)], RPM, 40, 1e-10, integrator="idas-direct",
                         options={"newton": newton})[-1]
    a = runs["idas-direct"][-1]
    err = np.max(np.abs(a.x - other.x) / sim.state_scale(a.coordinates))
    assert err < 3e-6, err
    assert abs(a.n_steps - other.n_steps) <= 0.1 * a.n_steps


def _newton_matrix(model, p, x, xd, cj: float) -> np.ndarray:
    """IDAS's Newton matrix dF/dy + cj dF/dy' = [cj I, -I; dE/dq, dE/dq_d + cj M] (2N, 2N), dense, from
    the compiled blocks."""
    n = model.n_dof
    dq, dqd = model.residual_jacobian(x[:n], x[n:], xd[n:], p)
    M = model.mass_matrix(x[:n], p)
    return np.block([[cj * np.eye(n), -np.eye(n)], [dq, dqd + cj * M]])


@pytest.mark.parametrize("newton", direct.NEWTON_SOLVERS)
@pytest.mark.parametrize("cj", [1e2, 3e4, 1e6])
def test_idas_newton_solves_agree_with_a_dense_solve_of_the_assembled_matrix(newton, cj):
    """Each solver on its own: one Newton system J x = b at a state off the equilibrium, against
    numpy's dense LU of the 2N x 2N J (measured: 5e-14 relative at cj = 1e6, where the reduced forms
    lose most to v = cj u - b1)."""
    cfg = defaults().replace(blades__missing=[3])
    model, p, x = _state(cfg)
    xd = model.rhs(x, p) + 0.1 * np.random.default_rng(2).standard_normal(model.n_state)
    J = _newton_matrix(model, p, x, xd, cj)
    b = np.random.default_rng(3).standard_normal(model.n_state)
    want = np.linalg.solve(J, b)
    got = direct.idas_newton_solve(model, p, x, xd, cj, b, newton)
    assert np.max(np.abs(got - want)) < 1e-10 * np.max(np.abs(want))


def _hand_made_model(dq, dqd, M, sizes):
    """A model of hand-made constant blocks dE/dq, dE/dq_d and M, components of ``sizes`` (what
    direct.idas_newton_solve reads of a model, and the blocks as the compiled model gives them)."""
    nq = dq.shape[0]

    class Model:
        n_dof, n_state = nq, 2 * nq
        functions = {"residual_jacobian": _FakeFunction(4, [dq, dqd]), "mass_matrix": _FakeFunction(2, [M])}

        class structure:
            component_sizes = sizes

        @staticmethod
        def residual_jacobian(q, qd, qdd, p):
            return dq, dqd

        @staticmethod
        def mass_matrix(q, p):
            return M

    return Model


def test_arrow_solve_pivots_inside_a_component_and_refuses_a_coupling_between_two():
    """Hub 2 x 2 and components of 2 and 1, or one of 3: component blocks that need row interchanges
    (a zero first pivot; a zero second pivot after the first elimination), against a dense solve;
    then an entry coupling two components, which the arrow solve refuses (the Schur complement would
    be wrong) while the dense solve takes it."""
    z = np.zeros((5, 5))
    cj = 3.0
    b = np.arange(1.0, 11.0)
    zero_first = np.array([[4., 1, 1, 0, 2], [1, 3, 0, 1, 1], [1, 0, 0, 2, 0], [0, 1, 3, 1, 0], [2, 1, 0, 0, 5]])
    zero_second = np.array([[4., 1, 1, 0, 0], [1, 3, 0, 1, 0], [1, 0, 1, 2, 0], [0, 1, 1, 2, 1], [0, 0, 0, 1, 3]])
    for dq, sizes in ((zero_first, (2, 2, 1)), (zero_second, (2, 3))):
        model = _hand_made_model(dq, z, z, sizes)
        J = _newton_matrix(model, np.zeros(1), np.zeros(10), np.zeros(10), cj)
        got = direct.idas_newton_solve(model, np.zeros(1), np.zeros(10), np.zeros(10), cj, b, "arrow")
        assert np.allclose(got, np.linalg.solve(J, b), rtol=1e-12, atol=1e-12), sizes
    dq = zero_first
    coupled = dq.copy()
    coupled[3, 4] = coupled[4, 3] = 0.5  # component 1 (rows 2-3) to component 2 (row 4)
    model = _hand_made_model(coupled, z, z, (2, 2, 1))
    with pytest.raises(IntegrationError, match="not block-arrow"):
        direct.idas_newton_solve(model, np.zeros(1), np.zeros(10), np.zeros(10), cj, b, "arrow")
    J = _newton_matrix(model, np.zeros(1), np.zeros(10), np.zeros(10), cj)
    got = direct.idas_newton_solve(model, np.zeros(1), np.zeros(10), np.zeros(10), cj, b, "dense")
    assert np.allclose(got, np.linalg.solve(J, b), rtol=1e-12, atol=1e-12)


def test_idas_refuses_an_unknown_newton_solver():
    model, p, x = _state(defaults())
    with pytest.raises(ValueError, match="newton must be one of"):
        direct.integrate_phase_idas(model, p, x, 0.0, 1e-3, 1e-4, 1e-6, options={"newton": "lapack"})


def test_idas_and_cvodes_agree(transient):
    """IDAS with the block-arrow solve on the residual form against CVODES with a dense LU on the
    explicit form (measured: 7.7e-7 of the state scale, 2.5e-8 of the largest tip deflection)."""
    _, runs = transient
    a, b = runs["idas-direct"][-1], runs["cvodes-direct"][-1]
    assert np.max(np.abs(a.x - b.x) / sim.state_scale(a.coordinates)) < 1e-5
    assert np.max(np.abs(a.tips - b.tips)) < 3e-7 * np.abs(a.tips).max()


def _state(cfg, rpm=RPM, seed=0):
    model = analysis.model_of(cfg.structure)
    p = cfg.parameters(rpm, model.structure.present)
    x0, _ = sim.initial_state(cfg, rpm)
    rng = np.random.default_rng(seed)
    return model, p, x0 + 1e-3 * rng.standard_normal(model.n_state) * sim.state_scale(model.coordinates)


def test_the_newton_matrix_of_the_compiled_blocks_is_the_residuals_jacobian():
    """[cj I, -I; dE/dq, dE/dq_d + cj M] from the compiled blocks (what the reduced solves eliminate)
    against central differences of F(y, y') = [q' - q_d; E(q, q_d, q_d')] along y + e, y' + cj e."""
    cfg = defaults().replace(blades__missing=[3])
    model, p, x = _state(cfg)
    n = model.n_dof
    xd = model.rhs(x, p) + 0.1 * np.random.default_rng(1).standard_normal(2 * n)  # y' off the solution too
    cj = 1234.5
    got = _newton_matrix(model, p, x, xd, cj)

    def F(y, yp):
        return np.concatenate([yp[:n] - y[n:], model.dynamic_residual(y[:n], y[n:], yp[n:], p)])
    h = 1e-7 * sim.state_scale(model.coordinates)
    fd = np.column_stack([(F(x + e, xd + cj * e) - F(x - e, xd - cj * e)) / 2 for e in np.diag(h)]) / h
    assert np.max(np.abs(fd - got)) < 1e-5 * np.max(np.abs(got))


class _FakeFunction:
    """A CasADi C API (<name>, <name>_work, <name>_sparsity_out) in Python, with given sparse constant
    outputs: lets the driver's assembly meet patterns the model does not have."""

    _FN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.POINTER(ctypes.c_double)),
                           ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int)
    _WORK = ctypes.CFUNCTYPE(ctypes.c_int, *[ctypes.POINTER(ctypes.c_longlong)] * 4)
    _SP = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_longlong)

    def __init__(self, n_in: int, outputs: list[np.ndarray]):
        self.outputs = outputs
        self.patterns = []
        for A in outputs:  # compressed column, CasADi's layout [nrow, ncol, colind..., row...]
            cols = [np.flatnonzero(A[:, j]) for j in range(A.shape[1])]
            colind = np.cumsum([0] + [len(c) for c in cols])
            self.patterns.append((ctypes.c_longlong * (3 + A.shape[1] + colind[-1]))(
                *A.shape, *colind, *np.concatenate(cols)))
        self.values = [np.concatenate([A[np.flatnonzero(A[:, j]), j] for j in range(A.shape[1])]) for A in outputs]
        self.n_in = n_in
        self.c = (self._FN(self._call), self._WORK(self._work), self._SP(self._sparsity))
        self.addresses = tuple(ctypes.cast(f, ctypes.c_void_p).value for f in self.c)

    def _call(self, arg, res, iw, w, mem):
        for i, v in enumerate(self.values):
            for k, x in enumerate(v):
                res[i][k] = x
        return 0

    def _work(self, n_arg, n_res, n_iw, n_w):
        n_arg[0], n_res[0], n_iw[0], n_w[0] = self.n_in, len(self.outputs), 0, 0
        return 0

    def _sparsity(self, i):
        return ctypes.addressof(self.patterns[i])


def test_reduced_solve_takes_the_union_of_the_three_patterns():
    """Rows that only dE/dq_d has, rows that only M has, shared rows (summed) and a column that only
    dE/dq fills: the model's own dE/dq_d and M happen to share one pattern, so the test builds these
    by hand; the reduced dense solve against numpy on the 2N matrix."""
    nq, cj = 4, 7.0
    dq = np.array([[1., 0, 0, 2], [0, 3, 0, 0], [0, 0, 1, 0], [4, 0, 0, 5]])
    dqd = np.array([[1., 0, 0, 0], [2, 0, 0, 6], [0, 0, 0, 0], [0, 3, 0, 0]])
    M = np.array([[5., 0, 0, 0], [0, 0, 0, 1], [3, 0, 0, 0], [0, 0, 0, 2]])  # column 2 empty in M and dE/dq_d
    model = _hand_made_model(dq, dqd, M, (nq,))
    b = np.arange(1.0, 2 * nq + 1)
    J = _newton_matrix(model, np.zeros(1), np.zeros(2 * nq), np.zeros(2 * nq), cj)
    for newton in direct.NEWTON_SOLVERS:
        got = direct.idas_newton_solve(model, np.zeros(1), np.zeros(2 * nq), np.zeros(2 * nq), cj, b, newton)
        assert np.allclose(got, np.linalg.solve(J, b), rtol=1e-12, atol=1e-12), newton


def test_outputs_on_grid_equal_the_per_point_outputs_and_casadis(transient):
    cfg, runs = transient
    ph = runs["idas-direct"][-1]
    model = analysis.model_of(cfg.structure.without(3))
    p = cfg.parameters(RPM, model.structure.present)
    load, tips = direct.outputs_on_grid(model, p, ph.x[::20])
    ref = [model.outputs(x, p) for x in ph.x[::20]]
    assert load.shape == (len(ref), 1) and tips.shape == (len(ref), 7)
    assert np.array_equal(load[:, 0], [r[0][0] for r in ref]) and np.array_equal(tips, [r[1] for r in ref])
    l2, t2 = sundials.outputs_on_grid(model, p, ph.x[::20])
    assert np.allclose(load, l2, rtol=1e-14, atol=0) and np.allclose(tips, t2, rtol=1e-13, atol=1e-18)


def test_sensitivities_give_the_state_transition_matrix():
    """CVODES's forward sensitivities against LSODA's augmented variational system and against
    central differences of the direct flow."""
    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg, 7500.0)
    sc = sim.state_scale(model.coordinates)
    vf = dyn.VectorField(lambda x: model.rhs(x, p), lambda x: model.rhs_jacobian(x, p), model.n_state, (),
                         sc, compiled=(model, p))
    t = np.array([0.0, 0.004])
    xa, Va = dyn.flow(vf, x0, t, np.diag(sc), rtol=1e-10, method="lsoda")
    xb, Vb = dyn.flow(vf, x0, t, np.diag(sc), rtol=1e-10, method="direct")
    Ma, Mb = (V / sc[None, :] * sc[None, :] / sc[:, None] for V in (Va, Vb))  # D^-1 Phi D
    assert np.max(np.abs(xa[-1] - xb[-1]) / sc) < 1e-7
    assert np.max(np.abs(Ma - Mb)) < 1e-5 * np.max(np.abs(Ma))
    # x itself does not depend on whether tangents ride along (they stay out of the error test)
    xc = dyn.flow(vf, x0, t, rtol=1e-10, method="direct")[0]
    assert np.array_equal(xb[-1], xc[-1])
    # in the error test they change the steps (so x, within the tolerance) and agree as well
    xd, Vd, _ = direct.cvodes(model, p, x0, t[1:], 0.0, 1e-10, 1e-10 * sc, dyn.FLOW_OPTIONS, np.diag(sc),
                              tangents_in_error_test=True)
    assert not np.array_equal(xd[-1], xb[-1]) and np.max(np.abs(xd[-1] - xb[-1]) / sc) < 1e-7
    assert np.max(np.abs(Vd - Vb)) < 1e-5 * np.max(np.abs(Vb))
    j = int(np.argmax(np.abs(Mb).sum(axis=0)))  # the most amplified direction
    e = 1e-6 * sc[j] * np.eye(model.n_state)[j]
    fd = (dyn.flow(vf, x0 + e, t, rtol=1e-12, method="direct")[0][-1]
          - dyn.flow(vf, x0 - e, t, rtol=1e-12, method="direct")[0][-1]) / (2e-6 * sc[j])
    assert np.max(np.abs(fd - Vb[:, j] / sc[j])) < 1e-4 * np.max(np.abs(fd))


def test_adams_with_fixed_point_iteration_agrees_with_lsoda():
    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg)
    dt = sim.grid_step(RPM, 40)
    ta, xa, *_ = sim.integrate_phase(model, p, x0, 0.0, 0.004, dt, 1e-10)
    tb, xb, n_rhs, n_jac, st = direct.integrate_phase(model, p, x0, 0.0, 0.004, dt, 1e-10,
                                                      options={"method": "adams", "max_order": 12})
    assert np.array_equal(ta, tb) and n_jac == 0 and n_rhs > 0  # no Jacobian: fixed-point iteration
    # measured 3.8e-9 of the state scale
    assert np.max(np.abs(xa - xb) / sim.state_scale(model.coordinates)) < 4e-8
    with pytest.raises(ValueError, match="method"):
        direct.integrate_phase(model, p, x0, 0.0, 0.004, dt, 1e-10, options={"method": "rk4"})


@pytest.mark.parametrize("step", [direct.integrate_phase, direct.integrate_phase_idas])
def test_progress_moves_during_a_phase_and_ctrl_c_stops_it_in_c(step):
    """The driver calls back at most every 0.1 s of wall time: the bar moves, and an exception raised
    there (KeyboardInterrupt from Ctrl-C) stops the run inside C and is re-raised."""
    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg)
    step(model, p, x0, 0.0, 1e-3, sim.grid_step(RPM, 40), 1e-10)  # the driver built and loaded: not timed below
    seen = []
    t = time.perf_counter()
    step(model, p, x0, 0.0, 0.2, sim.grid_step(RPM, 40), 1e-10, progress=seen.append)
    wall = time.perf_counter() - t
    assert abs(sum(seen) - 0.2) < 1e-12 and min(seen) >= 0
    assert len(seen) >= int(wall / 0.1) // 2 + 1  # called back during the run, not only at its end

    def interrupt(dt):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        step(model, p, x0, 0.0, 10.0, sim.grid_step(RPM, 40), 1e-10, progress=interrupt)  # minutes if not stopped


def test_sigint_during_a_phase_in_c_raises_keyboard_interrupt_promptly():
    """The interrupt handler's KeyboardInterrupt fires as the driver's callback is entered (reported
    by ctypes as unraisable): it must stop the run in C and come back as KeyboardInterrupt."""
    import signal
    import threading

    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg)
    seen = []
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            # 100 s at rtol 1e-10 takes minutes; stopped, it returns after about 0.5 s
            direct.integrate_phase_idas(model, p, x0, 0.0, 100.0, sim.grid_step(RPM, 40), 1e-10, progress=seen.append)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert seen and sum(seen) < 100.0  # it ran, in C, and stopped before its end


def test_flow_refuses_an_unknown_method():
    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg)
    vf = dyn.VectorField(lambda x: model.rhs(x, p), lambda x: model.rhs_jacobian(x, p), model.n_state)
    with pytest.raises(ValueError, match="method"):
        dyn.flow(vf, x0, np.array([0.0, 1e-4]), method="direct")  # not a compiled model's field
    with pytest.raises(ValueError, match="method"):
        dyn.flow(vf, x0, np.array([0.0, 1e-4]), method="lsodar")


def test_a_failed_phase_raises_with_the_time_reached():
    cfg = defaults().replace(blades__missing=[3])
    model, p, x0 = _state(cfg)
    with pytest.raises(IntegrationError, match="CVODES failed near t") as e:
        direct.integrate_phase(model, p, x0, 0.0, 0.01, 1e-3, 1e-8, options={"max_steps": 5})
    assert 0.0 < e.value.t_reached < 0.01
    with pytest.raises(IntegrationError, match="IDAS failed near t"):
        direct.integrate_phase_idas(model, p, x0, 0.0, 0.01, 1e-3, 1e-8, options={"max_steps": 5})
    # the failure's own message, not one from collecting the statistics afterwards (Adams has no
    # linear solver, whose getters fail)
    with pytest.raises(IntegrationError, match="mxstep") as e:
        direct.integrate_phase(model, p, x0, 0.0, 0.01, 1e-3, 1e-8, options={"method": "adams", "max_steps": 5})
    assert "Linear solver" not in str(e.value)
    with pytest.raises(ValueError, match="unknown direct-integrator options"):
        direct.integrate_phase(model, p, x0, 0.0, 0.01, 1e-3, 1e-8, options={"order": 5})


def test_without_sundials4py_the_driver_says_what_to_install_once(monkeypatch, tmp_path):
    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(direct, "SUNDIALS_DISTRIBUTION", "sundials4py-not-here")
    monkeypatch.setattr(direct, "_LOADED", {})
    monkeypatch.setattr(direct, "_FAILED", {})
    with pytest.raises(SettingError, match="pip install sundials4py-not-here") as e:
        direct.driver()
    assert "\n" not in str(e.value)
    assert not direct.available()


def test_a_failed_driver_build_is_said_once_in_words_and_not_retried(monkeypatch, tmp_path):
    """A compile or link failure: one line naming the driver's own file, no staging path, and the
    compiler runs once per process however often the integrators are asked for."""
    from autobal.runtime.engine import cache

    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(direct, "DRIVER_LIBS", (*direct.DRIVER_LIBS, "-lsundials_not_here"))
    monkeypatch.setattr(direct, "_LOADED", {})
    monkeypatch.setattr(direct, "_FAILED", {})
    calls = []
    real = cache.ensure_library
    monkeypatch.setattr(cache, "ensure_library", lambda *a, **k: calls.append(1) or real(*a, **k))
    messages = set()
    for _ in range(3):
        with pytest.raises(SettingError) as e:
            direct.driver()
        messages.add(str(e.value))
    assert len(calls) == 1 and len(messages) == 1
    (msg,) = messages
    assert "\n" not in msg and "sundials_not_here" in msg and "SUNDIALS driver" in msg
    assert str(tmp_path) not in msg and "autobal_model.c" not in msg and "/" not in msg.split(":", 1)[1]


def test_cli_direct_integrator_without_a_compiled_library_is_one_line_exit_2(tmp_path):
    env = dict(os.environ, AUTOBAL_CC="/nonexistent/cc", AUTOBAL_CACHE_DIR=str(tmp_path / "c"))
    out = subprocess.run([sys.executable, "-m", "autobal.runtime.cli.main", "simulate", "--rpm", "15000",
                          "--t-end", "0.001", "--integrator", "idas-direct"], capture_output=True, text=True, env=env)
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "warning" not in ln.lower()]
    assert len(lines) == 1 and "direct" in lines[0] and "Traceback" not in out.stderr
    assert out.stdout == ""


def test_ctrl_c_stops_a_direct_run_promptly_with_exit_130(tmp_path):
    """SIGINT while a phase runs in C: the interrupt surfaces at the driver's next callback (0.1 s)."""
    import signal

    cmd = [sys.executable, "-m", "autobal.runtime.cli.main", "simulate", "--rpm", "15000", "--t-end", "1200",
           "--events", "0:3", "--json", "--integrator", "idas-direct", "--rtol", "1e-9"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)  # start-up, the equilibrium, then into the phase (the whole phase takes minutes)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=60)  # before the change the run went on to its end
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("Ctrl-C was not honoured while the phase ran in C") from None
    assert proc.returncode == 130, err
    assert out == "" and "Traceback" not in err and "Exception ignored" not in err


def test_cvodes_dense_solve_reduces_the_first_order_form_and_factors_anything_else():
    """I - gamma df/dx on x = [q; q_d] is [I, -gamma I; D, E]: solved on N x N; perturb one entry of its
    upper half and the whole matrix is factored instead (both against numpy, pivoting needed)."""
    rng = np.random.default_rng(5)
    h, gamma = 6, 0.3
    D, E = rng.standard_normal((h, h)), rng.standard_normal((h, h))
    E[0, 0] = 0.0  # E - cD still needs row interchanges
    A = np.block([[np.eye(h), -gamma * np.eye(h)], [D, E]])
    b = rng.standard_normal(2 * h)
    x, reduced = direct.cvodes_dense_solve(A, b)
    assert reduced and np.allclose(A @ x, b, rtol=0, atol=1e-12)
    A[1, 0] = 1e-9
    x, reduced = direct.cvodes_dense_solve(A, b)
    assert not reduced and np.allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    x, reduced = direct.cvodes_dense_solve(A[:-1, :-1], b[:-1])  # odd size
    assert not reduced and np.allclose(x, np.linalg.solve(A[:-1, :-1], b[:-1]), rtol=1e-10, atol=1e-12)


def test_direct_shooting_gives_lsodas_multipliers_next_to_the_hopf_point():
    """The 1 degree orbit below the Hopf point: with the sensitivities out of the error test CVODES's
    BDF-5 gave it a spurious multiplier pair of 130 (the tangents unstable in modes x does not excite);
    shoot(method="direct") takes the multipliers from a run with them in the error test."""
    from autobal.runtime.studies import region2 as r2
    from autobal.runtime.studies.reproduction import paper_config

    one = paper_config().replace(blades__missing=[3])
    h = r2.hopf(one, 9000.0, 9500.0)
    near = r2.hopf_branch_start(one, h, 1.0)  # LSODA, the default
    rotor = r2.Rotor.of(one, near.mu)
    o = dyn.shoot(rotor.field, near.orbit.x0, near.orbit.period, tol=r2.ORBIT_TOL, rtol=r2.ORBIT_RTOL, method="direct")
    assert o.period == pytest.approx(near.orbit.period, rel=1e-8)
    want, got = np.sort(np.abs(near.orbit.multipliers))[::-1][:3], np.sort(np.abs(o.multipliers))[::-1][:3]
    assert np.max(np.abs(got - want)) < 1e-5, (got, want)
    assert o.stable() and near.orbit.stable()


def _table_profile():
    from autobal.runtime.engine import speed

    return speed.Table([0.0, 0.004, 0.01, 0.02], [15000.0, 15400.0, 14800.0, 14000.0], "test")


@pytest.mark.parametrize("integrator", ["cvodes-direct", "idas-direct"])
@pytest.mark.parametrize("which", ["ramp", "coast", "table"])
def test_a_speed_profile_evaluated_in_c_gives_lsodas_run(integrator, which):
    """Omega(t) and its rate written into p inside the driver (the law of ``Profile.law``), the
    integrators stopped exactly at the breaks (the ramp's end at 0.012 s, on a grid point of neither
    grid), against LSODA with the profile evaluated in Python, at rtol 1e-10; blade 3 lost at 0.005 s."""
    from autobal.runtime.engine import speed

    prof = {"ramp": speed.Ramp(15000.0, 13800.0, 1e5), "coast": speed.Coast(15000.0, 0.05),
            "table": _table_profile()}[which]
    cfg = defaults()
    x0, _ = sim.initial_state(cfg, prof.start_rpm)
    runs = [sim.run(cfg, prof.start_rpm, x0, 0.02, [sim.Event(0.005, 3)], rtol=1e-10, integrator=integ, profile=prof)
            for integ in ("lsoda", integrator)]
    a, b = runs[0][-1], runs[1][-1]
    assert np.array_equal(a.t, b.t) and np.array_equal(a.rpm, b.rpm)
    assert abs(a.rpm[-1] - a.rpm[0]) > 300.0  # the speed really moved
    err = np.max(np.abs(a.x - b.x) / sim.state_scale(a.coordinates))
    assert err < 3e-5, err  # the constant-speed bound of test_direct_integrators_agree_with_lsoda...
    assert np.max(np.abs(a.bearing_load - b.bearing_load)) < 1e-6 * a.bearing_load.max()


def test_the_speed_law_in_c_is_the_profiles():
    """The driver's Omega(t), Omega'(t) of ``Profile.law`` against the profiles' own omega and
    omega_dot over the run (t >= 0, the breaks included): ramps up, down and flat, the coast-down and
    a PCHIP table."""
    from autobal.runtime.engine import speed

    for prof in (speed.Ramp(3000.0, 6000.0, 250.0), speed.Ramp(6000.0, 3000.0, 500.0), speed.Ramp(4000.0, 4000.0, 1.0),
                 speed.Coast(15000.0, 2.0), _table_profile()):
        t = np.r_[np.linspace(0.0, 15.0, 301), 0.004, 0.01, 0.02, 12.0, 6.0]
        w, wd = direct.law_at(prof.law(), t)
        for k, tk in enumerate(t):
            assert w[k] == pytest.approx(prof.omega(float(tk)), rel=1e-12, abs=1e-9), (prof, tk)
            assert wd[k] == pytest.approx(prof.omega_dot(float(tk)), rel=1e-9, abs=1e-9), (prof, tk)


@pytest.mark.parametrize("table", [False, True])
def test_a_limited_power_drive_in_c_gives_lsodas_run(table, tmp_path):
    """drive.DrivenModel's equations in C (y = [x; Omega], the dense Jacobian with d/dOmega by central
    differences) against LSODA on DrivenModel in Python, at rtol 1e-10 over 0.05 s from 3000 rpm, blade 3
    lost: the linear motor and a PCHIP torque table (measured: 1.0e-6 of the state scale, 1e-4 rpm)."""
    from autobal.runtime.engine import drive

    motor = drive.Motor(6.0, 20000.0, 1e-4, 0.01) if not table else \
        drive.Motor(J_m=1e-4, c_r=0.0, table=((0.0, 4000.0, 8000.0, 20000.0), (7.0, 6.0, 4.5, 0.0)), source="t")
    cfg = defaults().replace(blades__missing=[3])
    x0, _ = sim.initial_state(cfg, 3000.0)
    a, b = (drive.run_driven(cfg, x0, 3000.0, 0.05, [], motor, rtol=1e-10, integrator=integ)[0]
            for integ in ("lsoda", "cvodes-direct"))
    assert np.array_equal(a.t, b.t) and a.rpm[-1] - a.rpm[0] > 300.0  # the drive really accelerated it
    assert np.max(np.abs(a.x - b.x) / sim.state_scale(a.coordinates)) < 1e-5
    assert np.max(np.abs(a.rpm - b.rpm)) < 1e-3
    assert np.max(np.abs(a.bearing_load - b.bearing_load)) < 1e-6 * a.bearing_load.max()


def test_the_motor_law_in_c_is_the_motors_torque():
    from autobal.runtime.engine import drive
    from autobal.runtime.engine.speed import RPM

    for motor in (drive.Motor(6.0, 20000.0), drive.Motor(table=((500.0, 4000.0, 8000.0, 20000.0), (7.0, 6.0, 4.5, 0.0)))):
        om = np.r_[0.0, np.linspace(1.0, 25000.0, 401) * RPM, 4000.0 * RPM]
        tau, slope = direct.law_at(motor.law(), om)
        assert np.allclose(tau, [motor.torque(w) for w in om], rtol=1e-12, atol=1e-12)
        assert np.allclose(slope, [motor.torque_slope(w) for w in om], rtol=1e-9, atol=1e-12)


def test_pattern_rays_in_c_give_the_python_rays_states():
    """equilibrium.pattern_states with its rays in C (direct.elastic_ray) against the same Newton in
    Python (_elastic_at): the same grid values to rounding, and the same fixed points, at three speeds
    and both patterns of two balls."""
    from autobal.runtime.engine import equilibrium as eqm

    cfg = defaults().replace(blades__missing=[3])
    model = analysis.model_of(cfg.structure)
    lay = eqm.Layout.of(model)
    for rpm in (6000.0, 12000.0, 19000.0):
        p = cfg.parameters(rpm, model.structure.present)
        cl = eqm.clamped_rotor(model, p, lay)
        for pat in eqm.patterns(lay.n_balls):
            psi = 0.7
            e = np.array([np.cos(psi), np.sin(psi)])
            amps = np.linspace(0.0, 0.05, 9)
            Z, F = direct.elastic_ray(model, p, cl.q, lay.elastic, lay.hub, lay.balls, psi + pat.offsets, e, amps,
                                      cl.q[lay.elastic], 25)
            z = cl.q[lay.elastic].copy()
            for j, a in enumerate(amps):
                q = cl.q.copy()
                q[lay.hub] = a * e
                q[lay.balls] = psi + pat.offsets
                z, ok = eqm._elastic_at(model, p, q, lay.elastic, z)
                if not ok:
                    assert len(Z) == j
                    break
                assert np.allclose(Z[j], z, rtol=1e-9, atol=1e-15)
                assert np.allclose(F[j], model.static_residual(q, p)[lay.hub], rtol=1e-7, atol=1e-9)
            assert len(Z) >= 3
            in_c = eqm.pattern_states(model, p, lay, pat, cl)
            try:
                eqm._ray_in_c, saved = (lambda m: False), eqm._ray_in_c
                in_py = eqm.pattern_states(model, p, lay, pat, cl)
            finally:
                eqm._ray_in_c = saved
            assert len(in_c) == len(in_py)
            for a, b in zip(in_c, in_py):
                assert np.allclose(a.q, b.q, rtol=1e-9, atol=1e-12)
