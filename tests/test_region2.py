"""Region II on the compiled rotor (blade 3 lost, c_b = 0.02): the Hopf point of the
balanced branch, the orbit born there, long-run statistics, basins and the commands."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autobal.runtime.engine import dynamics as dyn
from autobal.runtime.engine import equilibrium as eqm
from autobal.runtime.studies import region2 as r2
from autobal.runtime.studies.reproduction import paper_config


@pytest.fixture(scope="module")
def one():
    return paper_config().replace(blades__missing=[3])


@pytest.fixture(scope="module")
def hopf(one):
    return r2.hopf(one, 9000.0, 9500.0)


def test_hopf_point_is_a_stability_change_of_the_balanced_branch(one, hopf):
    assert 9000 < hopf.rpm < 9500
    below = r2._balanced_spectrum(one, hopf.rpm - 5)[1].real.max()
    above = r2._balanced_spectrum(one, hopf.rpm + 5)[1].real.max()
    assert below > 0 > above
    assert abs(hopf.eigenvalue.real) < 1e-6 and hopf.eigenvalue.imag > 0


@pytest.fixture(scope="module")
def small_orbits(one, hopf):
    # 100x tighter than the defaults: the 0.5 deg orbit sits 0.15 rpm below the Hopf point, and at the
    # default tolerances its speed carries an error of 0.01 rpm (7% of that gap)
    return [r2.hopf_branch_start(one, hopf, a, tol=r2.ORBIT_TOL / 100, rtol=r2.ORBIT_RTOL / 100)
            for a in (0.5, 1.0, 2.0)]


@pytest.mark.slow
def test_orbit_amplitude_vanishes_at_the_hopf_point(hopf, small_orbits):
    """Branch end at the Hopf point: swing -> 0 as the speed -> rpm_H, period -> 2 pi / Im(lambda)."""
    gaps = [hopf.rpm - op.mu for op in small_orbits]
    assert all(g > 0 for g in gaps)  # born below the Hopf speed: supercritical
    # normal form: swing^2 proportional to the distance from the Hopf speed
    ratios = [g / a ** 2 for g, a in zip(gaps, (0.5, 1.0, 2.0))]
    assert ratios[0] == pytest.approx(ratios[1], rel=0.05)
    periods = [op.orbit.period for op in small_orbits]
    assert abs(periods[0] - hopf.period) < abs(periods[2] - hopf.period)
    assert periods[0] == pytest.approx(hopf.period, rel=1e-4)


def test_floquet_trivial_multiplier_and_stability(small_orbits):
    # next to the Hopf point the amplitude multiplier is itself near 1 (0.99997 at 0.5 deg), and two
    # nearly equal multipliers are ill-conditioned eigenvalues; at 2 deg they are 1 and 0.9995
    assert small_orbits[2].orbit.trivial_error < 1e-6
    for op in small_orbits:
        assert op.orbit.stable()  # the small orbits of a supercritical Hopf attract
        assert op.orbit.trivial_error < 1e-4


def test_a_simulation_started_on_the_stable_orbit_stays_on_it(one, small_orbits):
    op = small_orbits[1]
    rotor = r2.Rotor.of(one, op.mu)
    T = op.orbit.period
    t = np.linspace(0.0, 6 * T, 6 * 100 + 1)
    xs = dyn.flow(rotor.field, op.orbit.x0, t, rtol=1e-10)[0]
    sc = rotor.field.scales
    for k in range(1, 7):
        assert np.max(np.abs(xs[100 * k] - op.orbit.x0) / sc) < 1e-5


def test_fixed_speed_shooting_reproduces_the_parametric_orbit(one, small_orbits):
    op = small_orbits[2]
    rotor = r2.Rotor.of(one, op.mu)
    x0 = op.orbit.x0.copy()
    x0[rotor.balls[0]] += 1e-3  # a perturbed guess
    orb = dyn.shoot(rotor.field, x0, op.orbit.period * 1.001, tol=r2.ORBIT_TOL, rtol=r2.ORBIT_RTOL, segments=2)
    assert orb.period == pytest.approx(op.orbit.period, rel=1e-6)
    assert orb.trivial_error < 1e-6


def test_long_run_statistics_and_classification(one):
    rotor = r2.Rotor.of(one, 7500.0)
    # 2 s + 1 s: after a shorter settle the chaotic section can still look as if closing in ("unsettled",
    # depending on the last bits of the start state, which the chaos amplifies at 89 1/s): 0.5 + 0.5 s did
    # with the first emission, 1 + 1 s with the drag-table emission of issue 16 (f equal to rounding);
    # 1.5 + 1, 2 + 1 and 1 + 2 s all read "chaotic" there
    lr = r2.long_run(rotor, settle=2.0, run=1.0, lyapunov_s=0.1)
    assert lr.motion.kind in ("periodic", "quasi-periodic", "chaotic")
    assert lr.mean_load > 0 and lr.mean_load_ci >= 0 and lr.peak_load >= lr.mean_load
    assert lr.tip_range.shape == (7, 2) and np.all(lr.tip_range[:, 0] <= lr.tip_range[:, 1])
    assert lr.load.min() >= 0


def test_stable_balanced_rotor_is_a_fixed_point(one):
    rotor = r2.Rotor.of(one, 12000.0)
    x0 = r2.start_state(rotor, kick_deg=(0.5, -0.5))
    lr = r2.long_run(rotor, x0, settle=3.0, run=3.0, lyapunov_s=0.1)  # the speed decays 6x over the run
    assert lr.motion.kind == "fixed point", lr.motion.reason
    assert lr.mean_load < 1.0


def test_basins_do_not_depend_on_the_executor(one):
    kw = dict(settle=0.2, window=0.1, progress=False)
    serial = r2.basins(one, 7500.0, 2, executor="serial", **kw)
    pooled = r2.basins(one, 7500.0, 2, executor="process", **kw)
    assert serial["labels"] == pooled["labels"]
    assert sum(serial["shares"].values()) == pytest.approx(1.0)


def _cli(*args):
    exe = Path(sys.executable).parent / "autobal"  # the installed entry point (as a user runs it)
    return subprocess.run([str(exe), *args], capture_output=True, text=True)


def test_limit_cycle_command_json(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[blades]\nmissing = [3]\n")
    out = _cli("limit-cycle", "--config", str(cfg), "--rpm", "7500", "--settle", "0.2", "--run", "0.3",
               "--lyapunov", "0.05", "--json")
    assert out.returncode in (0, 3), out.stderr
    d = json.loads(out.stdout)
    for k in ("motion", "mean_bearing_load_N", "mean_bearing_load_ci_N", "peak_bearing_load_N", "ball_rate_rev_s"):
        assert k in d
    assert d["motion"] in ("fixed point", "periodic", "quasi-periodic", "chaotic", "unsettled")


@pytest.mark.parametrize("args", [
    ["limit-cycle", "--rpm", "0", "--json"],
    ["limit-cycle", "--rpm", "7500", "--rpm-from", "1", "--json"],
    ["limit-cycle", "--rpm-from", "7000", "--rpm-to", "8000", "--json"],
    ["limit-cycle", "--rpm", "7500", "--run", "-1", "--json"],
    ["basins", "--rpm", "7500", "--grid", "0", "--json"],
    ["basins", "--rpm", "abc", "--json"],
])
def test_region2_commands_reject_bad_input(args):
    out = _cli(*args)
    assert out.returncode == 2, out.stderr
    assert out.stdout == "" and len(out.stderr.strip().splitlines()) == 1


def test_basins_command_needs_two_balls(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[autobalancer]\nballs = 3\n")
    out = _cli("basins", "--config", str(cfg), "--rpm", "7500", "--grid", "2", "--json")
    assert out.returncode == 2 and "two balls" in out.stderr


@pytest.mark.slow
def test_limit_cycle_branch_command(tmp_path):
    """--rpm-from/--rpm-to: the Hopf point, then the branch down to the range's end, with the loss of
    stability located and named."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[blades]\nmissing = [3]\n")
    out = _cli("limit-cycle", "--config", str(cfg), "--rpm-from", "9120", "--rpm-to", "9300", "--steps", "4",
               "--motion", "--settle", "0.2", "--run", "0.2", "--lyapunov", "0.05", "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert 9150 < d["hopf"]["rpm"] < 9250
    rows = d["branch"]
    assert len(rows) >= 2 and all(r["rpm"] < d["hopf"]["rpm"] for r in rows)
    assert rows[0]["stable"] and not rows[-1]["stable"]
    assert all(abs(r["trivial_multiplier_error"]) < 1e-4 and r["residual"] < 1e-6 for r in rows)
    (change,) = d["stability_changes"]
    assert change["becomes"] == "unstable" and rows[0]["rpm"] > change["rpm"] > rows[-1]["rpm"]
    assert "multiplier" in change["crossing"] or "pair" in change["crossing"]
    assert "left the speed range" in d["end"]
    assert [p["rpm"] for p in d["points"]] == pytest.approx([9120, 9180, 9240, 9300])
    assert all(p["motion"] in ("fixed point", "periodic", "quasi-periodic", "chaotic", "unsettled") for p in d["points"])


@pytest.fixture(scope="module")
def branch_end_orbits(one):
    """Five orbits of the branch, in branch order, re-converged at their speeds from the nodes
    stored by ``tests/data/make_region2_branch_orbits.py``: near 5320 and 5120 rpm, and three
    about the first speed fold near 4968 rpm (a few rpm before it, the turning orbit, one past it)."""
    ops = r2.load_orbits(one, Path(__file__).parent / "data" / "region2_branch_orbits.npz")
    return [(op, r2.summarize(r2.Rotor.of(one, op.mu), op.orbit)) for op in ops]


@pytest.mark.slow
def test_branch_end_period_grows_as_the_balls_linger_at_the_merged_saddle(one, hopf, branch_end_orbits):
    """How the branch ends (not at a Hopf point): the period grows without bound, and the
    growth is time the two balls spend together near the merged fixed point, a saddle-focus
    whose leading stable pair decays more slowly than its unstable direction grows
    (Shilnikov's condition): the approach to a homoclinic orbit of that saddle."""
    sums = [s for _, s in branch_end_orbits]
    assert all(s.residual < r2.ORBIT_TOL and not s.stable for s in sums)
    periods = [s.period for s in sums]
    assert all(b > a for a, b in zip(periods, periods[1:]))
    assert periods[-1] > 5 * hopf.period
    near = [r2.nearest_fixed_point(one, s) for s in sums[:3]]
    assert all(a.branch == "merged" and a.ball_angles_deg[0] == pytest.approx(a.ball_angles_deg[1]) for a in near)
    assert near[0].distance_deg > near[1].distance_deg > near[2].distance_deg
    # most of the period gained is spent near the saddle
    assert near[2].dwell_s - near[0].dwell_s > 0.6 * (periods[2] - periods[0])
    rotor = r2.Rotor.of(one, sums[2].rpm)
    b = rotor.balls
    (saddle,) = [e for e in eqm.equilibria(rotor.model, rotor.p, "merged")
                 if e.converged and abs(np.angle(np.exp(1j * (e.q[b[0]] - np.radians(near[2].ball_angles_deg[0]))))) < 1e-6]
    ev = saddle.stability.eigenvalues
    unstable = ev[ev.real > 0].real
    stable = ev[ev.real < 0]
    lead = stable[np.argmax(stable.real)]
    assert len(unstable) >= 1 and abs(lead.imag) > 0  # a saddle-focus
    assert -lead.real < unstable.min()  # Shilnikov: rho < lambda_u


def test_branch_speed_turns_while_the_period_grows(branch_end_orbits):
    """Near the homoclinic end the speed folds (two orbits merge: a multiplier at +1) and turns
    back while the period keeps growing: the snake of a Shilnikov homoclinic orbit."""
    (_, before), (_, at), (_, after) = branch_end_orbits[2:]
    assert at.rpm < before.rpm and at.rpm < after.rpm
    assert before.period < at.period < after.period
    assert r2.speed_folds([before, at, after])[0]["speed"] == "minimum"

    assert abs(at.orbit.nearest_one - 1.0) < 0.15 < 0.5 < abs(before.orbit.nearest_one - 1.0)
