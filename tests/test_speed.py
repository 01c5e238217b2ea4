"""A varying speed (issue 17): Omega_dot in Lagrange's equations, speed profiles inside the
integrator, and the limited-power drive.

Oracles: the committed functions as they stood before Omega_dot existed (stored outputs,
``tests/data/make_omega_dot_reference.py``), and the energy balance of the rotor with its drive
angle as a coordinate (T + V changes by the drive's work less the dissipated and drag work).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autobal.structure import Structure
from conftest import loaded

REFERENCE = Path(__file__).parent / "data" / "omega_dot_reference.npz"
COMMITTED = {"b8m3-k2-exact": Structure(), "b8m3-x3-k2-exact": Structure(missing=(3,)),
             "b8m3-x3_4-k2-exact": Structure(missing=(3, 4))}


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max |b| over the whole output (entries of a matrix share one scale)."""
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("slug", sorted(COMMITTED))
def test_omega_dot_zero_is_the_constant_speed_model(slug):
    """Every registry function of the regenerated committed models, at Omega_dot = 0, equals the
    function before Omega_dot existed to 1e-13 relative; and Omega_dot != 0 changes rhs (so the
    comparison would see a wrong or missing Omega_dot slot)."""
    ref = np.load(REFERENCE)
    model = _load(COMMITTED[slug])
    old_names = list(ref[f"{slug}/parameter_names"])
    new_names = model.parameter_names
    assert set(new_names) - set(old_names) == {"Omega_dot"}
    where = [old_names.index(n) if n in old_names else None for n in new_names]
    n_checked = 0
    worst = 0.0
    for spec_name in ("mass_matrix", "rhs", "rhs_jacobian", "static_residual", "static_jacobian",
                      "dynamic_residual", "outputs", "energy"):
        fn = getattr(model, spec_name)
        k = 0
        while f"{slug}/{spec_name}/{k}/in/p" in ref:
            p_old = ref[f"{slug}/{spec_name}/{k}/in/p"]
            p = np.array([p_old[i] if i is not None else 0.0 for i in where])
            order = {"mass_matrix": ("q",), "static_residual": ("q",), "static_jacobian": ("q",),
                     "dynamic_residual": ("q", "qd", "qdd")}.get(spec_name, ("x",))
            args = [ref[f"{slug}/{spec_name}/{k}/in/{a}"] for a in order]
            got = fn(*args, p)
            got = got if isinstance(got, tuple) else (got,)
            outs = sorted(key for key in ref.files if key.startswith(f"{slug}/{spec_name}/{k}/out/"))
            assert len(outs) == len(got)
            for g, name in zip(got, _output_order(spec_name)):
                want = ref[f"{slug}/{spec_name}/{k}/out/{name}"]
                err = _relative_error(np.asarray(g, float).reshape(want.shape), want)
                worst = max(worst, err)
                assert err < 1e-13, (spec_name, name, k, err)
                n_checked += 1
            k += 1
    assert n_checked >= 8 * 4
    # The new slot is read, and means what it should: T depends on Omega and phi_d only through
    # the hub's absolute rate Omega + phi_d, so a drive acceleration a moves the twist acceleration
    # by exactly -a (the hub's absolute acceleration, and every other coordinate's, stays).
    x = ref[f"{slug}/rhs/0/in/x"]
    p_old = ref[f"{slug}/rhs/0/in/p"]
    p = np.array([p_old[i] if i is not None else 0.0 for i in where])
    for a in (100.0, -3.0e4):
        pa = p.copy()
        pa[new_names.index("Omega_dot")] = a
        shift = model.rhs(x, pa) - model.rhs(x, p)
        want = np.zeros_like(shift)
        want[model.n_dof + model.index("phi")] = -a
        scale = np.max(np.abs(model.rhs(x, p)))
        assert np.max(np.abs(shift - want)) < 1e-12 * scale, np.max(np.abs(shift - want)) / scale


def _load(structure):
    return loaded(n_blades=structure.n_blades, n_modes=structure.n_modes, missing=structure.missing,
                  n_balls=structure.n_balls, form=structure.form)


def _output_order(name: str) -> tuple[str, ...]:
    from autobal.registry import by_name

    return tuple(o.name for o in by_name(name).outputs)


@pytest.mark.parametrize("form", ["exact", "paper"])
def test_omega_dot_terms_are_the_twist_column_of_the_mass_matrix(form):
    """In the derivation itself (sympy, both forms): the coefficient of Omega_dot in every row of
    Lagrange's residual is that row's exact mass-matrix entry of the twist phi, because T depends
    on the drive rate and the twist rate only through their sum (the hub's absolute rate).  The
    paper form keeps it to first order in the small coordinates (Omega_dot is not small, so
    Omega_dot w_h stays where phi_dd w_h goes)."""
    import sympy as sp

    from autobal.derive.lagrange import derive
    from autobal.derive.symbols import global_symbol

    st = Structure(n_blades=2, n_modes=1, n_balls=1, form=form)
    model, exact = derive(st), derive(Structure(n_blades=2, n_modes=1, n_balls=1))
    od = global_symbol("Omega_dot")
    i_phi = [c.q.name for c in model.coordinates].index("phi")
    small = [c.q for c in model.coordinates if not c.q.name.startswith("phi_b")]
    eps = sp.Symbol("eps")

    def first_order(e):
        if form == "exact":
            return e
        e = sp.expand(e.xreplace({s_: eps * s_ for s_ in small}))
        return sum(e.coeff(eps, k) for k in (0, 1))

    assert any(od in e.free_symbols for e in model.residual)
    for i, row in enumerate(model.residual):
        coefficient = sp.diff(row, od)
        assert sp.expand(coefficient - first_order(exact.mass_matrix[i, i_phi])) == 0, model.coordinates[i].q
        assert sp.diff(coefficient, od) == 0  # linear in Omega_dot


def _energy_balance(model, x0, p_at, t_end, tcrit, rtol=1e-10, p_rhs=None):
    """(change of T + V, W_drive, W_diss, W_drag) over [0, t_end], J: the powers of ``drive.powers``
    integrated as extra quadrature states beside the motion (``p_rhs(t)``: the parameters the
    motion uses, default ``p_at``)."""
    from scipy.integrate import odeint

    from autobal.runtime.engine import drive
    from autobal.runtime.engine.simulate import state_scale

    p_rhs = p_rhs or p_at
    n2 = 2 * model.n_dof

    def f(y, t):
        return np.r_[model.rhs(y[:n2], p_rhs(t)), drive.powers(model, y[:n2], p_at(t))]

    def jac(y, t):
        J = np.zeros((n2 + 3, n2 + 3))
        J[:n2, :n2] = model.rhs_jacobian(y[:n2], p_rhs(t))
        return J

    atol = np.r_[rtol * state_scale(model.coordinates), 1e-9, 1e-9, 1e-9]
    ys, info = odeint(f, np.r_[x0, 0.0, 0.0, 0.0], [0.0, t_end], Dfun=jac, rtol=rtol, atol=atol, full_output=True,
                      mxstep=10**7, tcrit=tcrit)
    assert info["message"] == "Integration successful."
    e0 = float(np.sum([np.ravel(e) for e in model.energy(x0, p_at(0.0))[:2]]))
    e1 = float(np.sum([np.ravel(e) for e in model.energy(ys[-1, :n2], p_at(t_end))[:2]]))
    return (e1 - e0, *map(float, ys[-1, n2:]))


def test_energy_balance_along_a_ramp():
    """Along a ramp through 4000-4600 rpm at 6000 rpm/s (balls, blade 3 lost, damping and drag as
    configured) the change of T + V equals the drive's work less the dissipated work plus the drag's
    (negative) work to 1e-8 of the drive work.  The drive torque is -(k_t phi + c_t phi_d), the
    residual of the drive angle's equation.  Without the Omega_dot terms in the motion the balance
    fails by orders of magnitude more (so the test sees them)."""
    from autobal.runtime.engine import config, simulate as sim, speed
    from autobal.runtime.engine.analysis import model_of

    cfg = config.defaults().replace(blades__missing=[3])
    model = model_of(cfg.structure)
    prof = speed.Ramp(4000.0, 4600.0, 6000.0)
    x0, _ = sim.initial_state(cfg, prof.start_rpm)
    names = model.parameter_names
    p = cfg.parameters(prof.start_rpm, cfg.structure.present)
    p_at = prof.apply(p, names.index("Omega"), names.index("Omega_dot"))
    dE, w_drive, w_diss, w_drag = _energy_balance(model, x0, p_at, 0.12, [prof.duration])
    assert w_drive > 0 and w_diss > 0 and w_drag < 0 and dE > 0
    assert abs(dE - (w_drive - w_diss + w_drag)) < 1e-8 * w_drive, (dE, w_drive, w_diss, w_drag)

    steady_rate = speed.Ramp(4000.0, 4600.0, 6000.0).apply(p, names.index("Omega"), names.index("Omega_dot"))

    def without_omega_dot(t):
        q = steady_rate(t)
        q[names.index("Omega_dot")] = 0.0
        return q

    dE, w_drive, w_diss, w_drag = _energy_balance(model, x0, p_at, 0.12, [prof.duration], p_rhs=without_omega_dot)
    assert abs(dE - (w_drive - w_diss + w_drag)) > 1e-5 * abs(w_drive)


# -- the profiles ------------------------------------------------------------------------------------


def test_profiles_speed_and_rate():
    """Each profile's Omega_dot is the time derivative of its Omega (central differences), its first
    speed is the spec's, a ramp holds TO after reaching it, and a table passes through its points
    without overshoot."""
    from autobal.runtime.engine import speed

    ramp, down = speed.parse("ramp:2000:7000:500"), speed.parse("ramp:7000:2000:500")
    coast = speed.parse("coast:15000:2.0")
    table = speed.Table([0.0, 0.5, 1.0, 2.0], [3000.0, 5000.0, 4000.0, 4000.0])
    for prof, first in ((ramp, 2000.0), (down, 7000.0), (coast, 15000.0), (table, 3000.0)):
        assert prof.start_rpm == first
        for t in (0.1, 0.37, 0.8, 1.5, 4.0, 9.0):
            if any(abs(t - b) < 1e-3 for b in prof.breaks):
                continue
            h = 1e-6
            fd = (prof.omega(t + h) - prof.omega(t - h)) / (2 * h)
            assert prof.omega_dot(t) == pytest.approx(fd, rel=1e-6, abs=1e-6)
    assert ramp.rpm(10.0) == pytest.approx(7000.0) and ramp.rpm(20.0) == pytest.approx(7000.0)
    assert ramp.omega_dot(20.0) == 0.0 and down.omega_dot(1.0) < 0
    assert coast.rpm(2.0) == pytest.approx(15000.0 * math.exp(-1.0))
    assert table.rpm(np.array([0.0, 0.5, 1.0])) == pytest.approx([3000.0, 5000.0, 4000.0])
    ts = np.linspace(0.0, 2.0, 2001)
    assert table.rpm(ts).max() <= 5000.0 + 1e-9 and table.rpm(ts).min() >= 3000.0 - 1e-9
    # Omega_dot continuous inside the table (C^1): no jump across an interior point
    assert table.omega_dot(0.5 - 1e-9) == pytest.approx(table.omega_dot(0.5 + 1e-9), abs=1e-3)


RAMP_RATES = (125.0, 500.0, 2000.0)  # rpm/s, on a 3500 -> 5500 rpm ramp


@pytest.fixture(scope="module")
def passages():
    """No balls, blade 3 lost: the steady no-AB peak over 3500-5500 rpm and the ramps through it."""
    from autobal.runtime.engine import config
    from autobal.runtime.studies import transients

    cfg = config.defaults().replace(blades__missing=[3], autobalancer__balls=0)
    steady = transients.steady_peak(cfg, 3500.0, 5500.0)
    runs = [transients.ramp_passage(cfg, r, lo=3500.0, hi=5500.0) for r in RAMP_RATES]
    return cfg, steady, runs


def test_ramp_through_the_critical_speed_trend(passages):
    """No balls, blade 3 lost: a slow ramp's peak approaches the steady peak of the no-AB equilibria
    (within 0.5 % at 125 rpm/s), and faster ramps give a lower peak at a higher speed (the classical
    passage result)."""
    _, steady, runs = passages
    assert 4000 < steady["rpm"] < 4600 and 1300 < steady["bearing_load_N"] < 1700
    assert runs[0]["peak_bearing_load_N"] == pytest.approx(steady["bearing_load_N"], rel=5e-3)
    assert runs[0]["rpm_at_peak"] == pytest.approx(steady["rpm"], rel=5e-3)
    peaks = [r["peak_bearing_load_N"] for r in runs]
    speeds = [r["rpm_at_peak"] for r in runs]
    assert peaks[0] > peaks[1] > peaks[2] and speeds[0] < speeds[1] < speeds[2]
    assert peaks[2] < 0.95 * steady["bearing_load_N"]


def _within_accuracy(peak_ratio, shift_rpm, closed):
    """The closed form's stated accuracy (docs/speed_profiles.md §6): the peak ratio to within
    ``accuracy`` = sqrt(alpha)/omega, the speed shift to within that fraction of itself."""
    assert abs(peak_ratio - closed["peak_ratio"]) <= closed["accuracy"], (peak_ratio, closed)
    assert abs(shift_rpm - closed["speed_shift_rpm"]) <= closed["accuracy"] * closed["speed_shift_rpm"], (shift_rpm, closed)


def test_jeffcott_closed_form_against_its_equation():
    """The slow-passage closed form against the Jeffcott equation integrated directly, for a rotor
    like the model's (72 Hz, zeta 0.028) and one with 4x the damping; and the steady limit."""
    from autobal.runtime.studies import passage

    assert passage.slow_passage(12.5, 450.0, 1e-3)["peak_ratio"] == pytest.approx(1.0, abs=1e-6)
    for damping in (2.98, 11.9):
        rotor = passage.Jeffcott(0.1194, 24160.0, damping, 4.37e-4)
        for rate in (500.0, 2000.0):
            run = rotor.ramp(rate, 3500.0, 5500.0)
            closed = passage.slow_passage(rotor.sigma, rotor.omega, rate)
            _within_accuracy(run["peak_bearing_load_N"] / run["steady_peak_load_N"],
                             run["rpm_at_peak"] - run["steady_peak_rpm"], closed)
            assert closed["leading_peak_ratio"] < 1.0  # the lag alone always lowers the peak


def test_jeffcott_ramp_in_the_rotor_frame_is_the_fixed_frame_equation():
    """``Jeffcott.ramp`` integrates w = z e^(-i theta) with LSODA; the same ramp integrated for z
    itself with DOP853 (an independent frame and method) gives the same peak and its speed."""
    from scipy.integrate import solve_ivp

    from autobal.runtime.studies import passage

    rotor = passage.Jeffcott(0.1194, 24160.0, 2.98, 4.37e-4)
    rate, lo, hi = 2000.0, 3500.0, 5500.0
    run = rotor.ramp(rate, lo, hi)
    m, k, c, U = rotor.mass, rotor.stiffness, rotor.damping, rotor.imbalance
    alpha, w0 = rate * passage.RPM, lo * passage.RPM
    t_end = (hi - lo) * passage.RPM / alpha

    def f(t, y):
        z, zd = y[0] + 1j * y[1], y[2] + 1j * y[3]
        om, th = w0 + alpha * t, w0 * t + 0.5 * alpha * t * t
        zdd = (U * (om * om - 1j * alpha) * np.exp(1j * th) - c * zd - k * z) / m
        return [zd.real, zd.imag, zdd.real, zdd.imag]

    z0 = U * w0 ** 2 / (k - m * w0 ** 2 + 1j * c * w0)
    zd0 = 1j * w0 * z0
    ts = np.linspace(0.0, t_end, int(t_end * 40 * hi / 60.0) + 2)
    sol = solve_ivp(f, (0.0, t_end), [z0.real, z0.imag, zd0.real, zd0.imag], t_eval=ts, method="DOP853",
                    rtol=1e-10, atol=1e-12 * abs(z0))
    load = k * np.hypot(sol.y[0], sol.y[1])
    i = int(np.argmax(load))
    assert run["peak_bearing_load_N"] == pytest.approx(load[i], rel=1e-8)
    assert run["rpm_at_peak"] == pytest.approx((w0 + alpha * ts[i]) / passage.RPM, abs=1e-6)


def test_ramp_passage_matches_the_jeffcott_asymptotics(passages):
    """The model's ramps through its first critical speed (no balls, blade 3 lost) against the
    closed-form slow passage of the Jeffcott rotor of its lateral mode: the peak over the steady
    peak and the speed of the peak above the steady one, each within the closed form's accuracy."""
    from autobal.runtime.studies import passage

    cfg, steady, runs = passages
    rotor = passage.equivalent_jeffcott(cfg, steady["rpm"])
    # the lateral mode's frequency is the critical speed (to the grid of steady_peak's maximiser)
    assert rotor.omega / passage.RPM == pytest.approx(steady["rpm"], abs=2.0)
    for run in runs:
        closed = passage.slow_passage(rotor.sigma, rotor.omega, run["rate_rpm_s"])
        _within_accuracy(run["peak_bearing_load_N"] / steady["bearing_load_N"], run["rpm_at_peak"] - steady["rpm"], closed)


def test_capture_scan_reports_a_band(monkeypatch):
    """capture_scan: monotone only if no captured torque lies above a passing one; the band's ends."""
    from autobal.runtime.studies import transients

    outcome = {}
    monkeypatch.setattr(transients, "drive_passes",
                        lambda cfg, tau, **kw: {"tau0_N_m": tau, "passed": outcome[tau], "series": {}})
    outcome.update({1.0: False, 2.0: False, 3.0: True, 4.0: True})
    sc = transients.capture_scan(None, [1.0, 2.0, 3.0, 4.0])
    assert sc["monotone"] and sc["largest_captured_N_m"] == 2.0 and sc["smallest_passing_N_m"] == 3.0
    assert all("series" not in r for r in sc["runs"])
    outcome.update({2.0: True, 3.0: False})
    sc = transients.capture_scan(None, [1.0, 2.0, 3.0, 4.0])
    assert not sc["monotone"] and sc["largest_captured_N_m"] == 3.0 and sc["smallest_passing_N_m"] == 2.0


# -- the command line --------------------------------------------------------------------------------


def _cli(*args):
    import os
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("autobal")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "autobal.runtime.cli"]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, env=dict(os.environ))


@pytest.mark.parametrize("args, words", [
    (["--speed-profile", "ramp:1000:2000"], "ramp:FROM:TO:RATE"),
    (["--speed-profile", "ramp:x:2000:5"], "not a number"),
    (["--speed-profile", "ramp:1000:2000:-5"], "RATE must be > 0"),
    (["--speed-profile", "coast:15000:0"], "TAU must be > 0"),
    (["--speed-profile", "spin:1"], "unknown kind"),
    (["--speed-profile", "table:/nonexistent/profile.txt"], "cannot read"),
    (["--speed-profile", "ramp:1000:2000:5", "--rpm", "1000"], "not used with --speed-profile"),
    (["--speed-profile", "ramp:1000:2000:5", "--drive", "motor:3:20000"], "give one of them"),
    (["--drive", "motor:3"], "motor:TAU0:RPM0"),
    (["--drive", "motor:0:20000"], "TAU0 must be"),
    (["--drive", "motor:3:20000", "--drive-inertia", "-1"], "--drive-inertia"),
    (["--drive", "generator:3:20000"], "unknown kind"),
    ([], "needs --rpm"),
])
def test_bad_profile_and_drive_options(args, words):
    r = _cli("simulate", "--t-end", "0.01", *args, "--json")
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_bad_table_files(tmp_path):
    cases = {"one row": "0 3000\n", "not numbers": "0 3000\n1 fast\n", "three columns": "0 1 2\n1 2 3\n",
             "not from zero": "0.5 3000\n1 4000\n", "times backwards": "0 3000\n1 4000\n0.5 2000\n",
             "negative speed": "0 3000\n1 -4000\n"}
    for name, text in cases.items():
        f = tmp_path / (name.replace(" ", "_") + ".txt")
        f.write_text(text)
        r = _cli("simulate", "--t-end", "0.01", "--speed-profile", f"table:{f}", "--json")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, (name, r.stderr)


def test_simulate_profile_json_and_series(tmp_path):
    """A ramp with a blade loss on the way: each phase has rpm_at_peak (a speed the ramp passed in
    that phase), the series has the speed column following the ramp, and the speed keeps going
    across the event."""
    import json

    r = _cli("simulate", "--speed-profile", "ramp:3000:3600:3000", "--t-end", "0.3", "--events", "0.1:3",
             "--out", tmp_path, "--format", "npz", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["speed_profile"] == "ramp:3000:3600:3000" and out["rpm"] == 3000.0
    first, second = out["phases"]
    assert 3000.0 <= first["rpm_at_peak"] <= 3300.0 + 1e-6 and 3300.0 - 1e-6 <= second["rpm_at_peak"] <= 3600.0
    data = np.load(tmp_path / "timeseries.npz")
    want = np.minimum(3000.0 + 3000.0 * data["t"], 3600.0)
    assert np.max(np.abs(data["rpm"] - want)) < 1e-6
    assert np.all(np.isfinite(data["bearing_load"]))


def test_simulate_driven_from_rest_accelerates():
    """A driven run from rest: the speed rises from 0, stays below the motor's no-load speed, and the
    JSON names the drive."""
    import json

    r = _cli("simulate", "--drive", "motor:3:20000", "--t-end", "0.05", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["drive"]["kind"] == "motor" and out["drive"]["tau0_N_m"] == 3.0
    assert out["initial_state"].startswith("at rest")
    assert 0.0 < out["phases"][0]["rpm_at_peak"] < 20000.0


# -- the limited-power drive ------------------------------------------------------------------------


def _driven_setup(balls: int = 2):
    from autobal.runtime.engine import config, drive, simulate as sim
    from autobal.runtime.engine.analysis import model_of

    cfg = config.defaults().replace(blades__missing=[3], autobalancer__balls=balls)
    model = model_of(cfg.structure)
    motor = drive.Motor(6.0, 20000.0, J_m=2e-4, c_r=1e-4)
    x0, _ = sim.initial_state(cfg, 4000.0)
    p = cfg.parameters(4000.0, cfg.structure.present)
    return model, drive.DrivenModel(model, motor), motor, np.r_[x0, 4000.0 * np.pi / 30], p


def test_driven_jacobian_matches_differences():
    """The augmented Jacobian (compiled df/dx, differences in Omega and Omega_dot) against central
    differences of the augmented rhs, at a state off the equilibrium."""
    model, driven, motor, y, p = _driven_setup()
    rng = np.random.default_rng(5)
    y = y + np.r_[1e-4 * rng.normal(size=2 * model.n_dof), 3.0]
    J = driven.rhs_jacobian(y, p)
    scale = np.r_[np.full(2 * model.n_dof, 1e-7), 1e-4]
    fd = np.column_stack([(driven.rhs(y + h * e, p) - driven.rhs(y - h * e, p)) / (2 * h)
                          for h, e in zip(scale, np.eye(len(y)))])
    assert np.max(np.abs(J - fd)) < 1e-5 * np.max(np.abs(J))


def test_driven_energy_balance():
    """With the drive a degree of freedom: the change of T + V + J_m Omega^2 / 2 equals the motor's
    work less the resisting torque's, the dissipation and the drag's, to 1e-8 of the motor's work."""
    from scipy.integrate import odeint

    from autobal.runtime.engine import drive
    from autobal.runtime.engine.simulate import state_scale

    model, driven, motor, y0, p = _driven_setup()
    n2 = 2 * model.n_dof

    def f(z, t):
        y = z[:n2 + 1]
        pp = driven.parameters(y, p)
        _, p_diss, p_drag = drive.powers(model, y[:n2], pp)
        om = y[-1]
        return np.r_[driven.rhs(y, p), motor.torque(om) * om, motor.c_r * om * om, p_diss, p_drag]

    def jac(z, t):
        J = np.zeros((n2 + 5, n2 + 5))
        J[:n2 + 1, :n2 + 1] = driven.rhs_jacobian(z[:n2 + 1], p)
        return J

    rtol = 1e-10
    atol = np.r_[rtol * state_scale(model.coordinates), rtol * 1e3, 1e-9, 1e-9, 1e-9, 1e-9]
    zs, info = odeint(f, np.r_[y0, 0, 0, 0, 0], [0.0, 0.05], Dfun=jac, rtol=rtol, atol=atol, full_output=True,
                      mxstep=10**7)
    assert info["message"] == "Integration successful."

    def energy(y):
        T, V, _ = model.energy(y[:n2], driven.parameters(y, p))
        return float(np.ravel(T)[0] + np.ravel(V)[0]) + 0.5 * motor.J_m * y[-1] ** 2

    w_motor, w_resist, w_diss, w_drag = zs[-1, n2 + 1:]
    dE = energy(zs[-1, :n2 + 1]) - energy(y0)
    assert zs[-1, n2] > y0[-1]  # the motor accelerates the rotor
    assert abs(dE - (w_motor - w_resist - w_diss + w_drag)) < 1e-8 * w_motor, (dE, w_motor, w_resist, w_diss, w_drag)
