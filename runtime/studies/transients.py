"""Studies of a varying speed (issue 17): passage through the critical speed on a ramp, the
coast-down after a blade loss, and the torque a limited-power drive needs to pass the critical
speed.  Each takes a ``Config`` and returns plain data (no plotting); ``main`` runs them all and
prints JSON (``python -m autobal.runtime.studies.transients``).

The critical speed meant is the first lateral one of the rotor without balls (the peak of its
steady bearing load over speed, ``steady_peak``), about 4300 rpm for the paper's rotor.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from ..engine import analysis, drive, simulate as sim, speed


def no_balls(cfg):
    return cfg.replace(autobalancer__balls=0)


def steady_load(cfg, rpm: float) -> float:
    """The bearing load (N) of the reference equilibrium of ``cfg`` at ``rpm`` (``analysis.reference_equilibrium``)."""
    model, p, e, _ = analysis.reference_equilibrium(cfg, rpm)
    if not e.converged:
        raise analysis.eqm_failure(e, rpm)
    return float(p[model.parameter_names.index("k_s")] * math.hypot(e.q[0], e.q[1]))


def steady_peak(cfg, lo: float = 3000.0, hi: float = 6000.0) -> dict:
    """The largest steady bearing load over [lo, hi] rpm and where it is (a grid, then a bounded
    scalar maximisation around the grid's best point), for a rotor without balls."""
    from scipy.optimize import minimize_scalar

    grid = np.linspace(lo, hi, 31)
    loads = [steady_load(cfg, r) for r in grid]
    k = int(np.argmax(loads))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = minimize_scalar(lambda r: -steady_load(cfg, r), bounds=(a, b), method="bounded", options={"xatol": 0.5})
    return {"rpm": float(res.x), "bearing_load_N": float(-res.fun)}


SERIES_POINTS = 2000  # samples kept of a run's series for a figure


def series(ph, n: int = SERIES_POINTS) -> dict:
    """Every k-th sample of a phase (about ``n``), as lists: t (s), rpm, bearing load (N) and the
    ball angles relative to the rotor (deg, unwrapped; one list per ball)."""
    k = max(1, len(ph.t) // n)
    balls = np.degrees(ph.ball_angles()[::k])
    return {"t": ph.t[::k].tolist(), "rpm": np.ravel(ph.rpm)[::k].tolist(),
            "bearing_load_N": np.ravel(ph.bearing_load)[::k].tolist(), "ball_angles_deg": balls.T.tolist()}


def ramp_passage(cfg, rate: float, lo: float = 3000.0, hi: float = 6000.0, rtol: float = 1e-6,
                 keep_series: bool = False) -> dict:
    """A linear ramp lo -> hi at ``rate`` rpm/s from the equilibrium at lo: the peak bearing load and
    the speed there (and the run's ``series`` with ``keep_series``)."""
    prof = speed.Ramp(lo, hi, rate)
    x0, _ = sim.initial_state(cfg, lo)
    ph = sim.run(cfg, lo, x0, prof.duration, [], rtol=rtol, profile=prof)[0]
    load = np.ravel(ph.bearing_load)
    k = int(np.argmax(load))
    out = {"rate_rpm_s": rate, "peak_bearing_load_N": float(load[k]), "rpm_at_peak": float(ph.rpm[k])}
    return dict(out, series=series(ph)) if keep_series else out


def coast_down(cfg, blade: int = 3, rpm0: float = 15000.0, tau: float = 2.0, t_loss: float = 0.05,
               rpm_end: float = 500.0, region2_rpm: float = 9200.0, critical=(3000.0, 4800.0),
               rtol: float = 1e-6, keep_series: bool = False) -> dict:
    """Blade ``blade`` lost at ``t_loss`` while coasting down from ``rpm0`` with time constant ``tau``,
    from the equilibrium at rpm0 (balanced with balls); run until the speed is ``rpm_end``.  The
    largest bearing load after the loss, below ``region2_rpm``, in region II above the ``critical``
    band, and within that band (wide enough for the critical speed with balls, about 4000 rpm, and
    without, about 4300 rpm, and for the lag of a deceleration), with the speeds and times."""
    prof = speed.Coast(rpm0, tau)
    t_end = tau * math.log(rpm0 / rpm_end)
    x0, start = sim.initial_state(cfg, rpm0)
    phases = sim.run(cfg, rpm0, x0, t_end, [sim.Event(t_loss, blade)], rtol=rtol, profile=prof)
    after = phases[-1]
    load = np.ravel(after.bearing_load)

    def peak(mask):
        if not np.any(mask):
            return None
        i = np.flatnonzero(mask)[int(np.argmax(load[mask]))]
        return {"bearing_load_N": float(load[i]), "rpm": float(after.rpm[i]), "t_s": float(after.t[i])}

    out = {"initial_state": start, "t_end_s": t_end,
           "peak_after_loss": peak(np.ones_like(after.t, dtype=bool)),
           "peak_below_region2_rpm": peak(after.rpm < region2_rpm),
           "peak_region2_above_critical_band": peak((after.rpm > critical[1]) & (after.rpm < region2_rpm)),
           "peak_in_critical_band": peak((after.rpm >= critical[0]) & (after.rpm <= critical[1])),
           "critical_band_rpm": list(critical),
           "final_bearing_load_N": float(load[-1]), "t_loss_s": t_loss}
    return dict(out, series=series(after)) if keep_series else out


PASS_WINDOW = 0.5  # s: the end of a driven run over which its speed is averaged


def drive_passes(cfg, tau0: float, rpm0_motor: float = 20000.0, start_rpm: float = 3000.0, t_end: float = 3.0,
                 J_m: float = 1e-4, c_r: float = 0.0, passed_rpm: float = 4500.0, rtol: float = 1e-6,
                 keep_series: bool = False) -> dict:
    """A linear motor (stall torque ``tau0`` N m, no-load ``rpm0_motor``) from the equilibrium at
    ``start_rpm``: the final speed, the peak load and whether the speed's mean over the last
    ``PASS_WINDOW`` s is above ``passed_rpm`` (the mean: with balls a passed rotor's speed
    fluctuates by a few hundred rpm as the balls circulate)
    (4500 rpm: above the critical speeds with balls, about 3940 rpm, and without, 4296 rpm, and in
    the gap between the captured and the passed speeds of the paper's rotor, docs/speed_profiles.md)."""
    motor = drive.Motor(tau0, rpm0_motor, J_m, c_r)
    x0, _ = sim.initial_state(cfg, start_rpm)
    ph = drive.run_driven(cfg, x0, start_rpm, t_end, [], motor, rtol=rtol)[0]
    load = np.ravel(ph.bearing_load)
    k = int(np.argmax(load))
    late = float(np.mean(ph.rpm[ph.t >= ph.t[-1] - PASS_WINDOW]))
    out = {"tau0_N_m": tau0, "final_rpm": float(ph.rpm[-1]), "mean_final_rpm": late, "peak_bearing_load_N": float(load[k]),
           "rpm_at_peak": float(ph.rpm[k]), "passed": bool(late > passed_rpm)}
    return dict(out, series=series(ph)) if keep_series else out


def passing_torque(cfg, lo: float, hi: float, tol: float = 0.01, **kw) -> dict:
    """Bisection on tau0 in [lo, hi] (N m) between a motor that stays below the critical speed and one
    that passes it (``drive_passes``); the runs on either side of the final bracket are returned."""
    below, above = drive_passes(cfg, lo, **kw), drive_passes(cfg, hi, **kw)
    if below["passed"] or not above["passed"]:
        return {"bracket": [lo, hi], "found": False, "low": below, "high": above}
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        r = drive_passes(cfg, mid, **kw)
        if r["passed"]:
            hi, above = mid, r
        else:
            lo, below = mid, r
    return {"bracket": [lo, hi], "found": True, "captured": below, "passed": above}


def capture_scan(cfg, taus, **kw) -> dict:
    """``drive_passes`` at each stall torque of ``taus`` (N m, ascending): whether passing is monotone
    in tau0 there, the largest captured and the smallest passing torque, and the runs (no series)."""
    runs = [drive_passes(cfg, float(t), **kw) for t in taus]
    passed = [r["passed"] for r in runs]
    captured_max = max((r["tau0_N_m"] for r in runs if not r["passed"]), default=None)
    passing_min = min((r["tau0_N_m"] for r in runs if r["passed"]), default=None)
    monotone = all(not a or b for a, b in zip(passed, passed[1:]))
    for r in runs:
        r.pop("series", None)
    return {"monotone": monotone, "largest_captured_N_m": captured_max, "smallest_passing_N_m": passing_min,
            "runs": runs}


RAMP_RATES = (250.0, 500.0, 1000.0, 2000.0)  # rpm/s: the report's ramps (issue 17)
SPEED_PARTS = ("ramps", "coast", "drive")  # speed_study's independent parts


def speed_study(intact, fine: bool = False, log=None, parts=SPEED_PARTS) -> dict:
    """The report's section on a varying speed (issue 17), for the undamaged rotor ``intact`` (the
    paper's: ``reproduction.paper_config()``) and it with blade 3 lost: plain data for
    ``figures.ramp_loads``, ``ramp_peaks``, ``coast_down``, ``drive_capture`` and the template.

    - "ramps": 3000 -> 6000 rpm at ``RAMP_RATES`` (and 125 rpm/s without balls), blade 3 lost, with and
      without balls, against the steady no-AB peak and the Jeffcott closed form (``passage``);
    - "coast": the coast-down from 15000 rpm (tau 2 s) with blade 3 lost at 0.05 s, with and without
      balls, and with balls for other loss instants (the spread of the chaotic passage through region II);
    - "drive": the motor torque that just passes the critical speed (bisection), with and without balls,
      and a scan around the bracket with balls that says whether passing is monotone in tau0.

    ``parts``: which of them (independent: the report runs each as a task of its own).
    """
    say = log or (lambda _m: None)
    out: dict = {}
    for part in parts:
        say(f"speed study: {part}")
        out.update(_SPEED_PARTS[part](intact, fine))
    return out


def _ramps(intact, fine: bool) -> dict:
    from . import passage

    nb = no_balls(intact.replace(blades__missing=[3]))
    one = intact.replace(blades__missing=[3])
    out: dict = {}
    grid = np.linspace(3000.0, 6000.0, 61)
    out["steady_curve"] = {"rpm": grid.tolist(), "bearing_load_N": [steady_load(nb, r) for r in grid]}
    out["steady_peak"] = steady_peak(nb)
    out["ramps"] = {"no_balls": [ramp_passage(nb, r, keep_series=True) for r in (125.0,) + RAMP_RATES],
                    "with_balls": [ramp_passage(one, r, keep_series=True) for r in RAMP_RATES]}
    rotor = passage.equivalent_jeffcott(nb, out["steady_peak"]["rpm"])
    closed = [passage.slow_passage(rotor.sigma, rotor.omega, r["rate_rpm_s"]) for r in out["ramps"]["no_balls"]]
    steady = out["steady_peak"]
    rows = []
    for r, c in zip(out["ramps"]["no_balls"], closed):
        ratio, shift = r["peak_bearing_load_N"] / steady["bearing_load_N"], r["rpm_at_peak"] - steady["rpm"]
        jr = rotor.ramp(r["rate_rpm_s"], 3000.0, 6000.0)  # the Jeffcott equation itself, integrated
        rows.append({"rate_rpm_s": r["rate_rpm_s"], "model_peak_ratio": ratio, "model_speed_shift_rpm": shift,
                     "closed_peak_ratio": c["peak_ratio"], "closed_speed_shift_rpm": c["speed_shift_rpm"],
                     "jeffcott_peak_ratio": jr["peak_bearing_load_N"] / jr["steady_peak_load_N"],
                     "jeffcott_speed_shift_rpm": jr["rpm_at_peak"] - jr["steady_peak_rpm"],
                     "accuracy": c["accuracy"],
                     "within": bool(abs(ratio - c["peak_ratio"]) <= c["accuracy"]
                                    and abs(shift - c["speed_shift_rpm"]) <= c["accuracy"] * c["speed_shift_rpm"])})
    out["jeffcott"] = {"rotor": rotor.to_dict(), "closed_form": closed, "comparison": rows}
    return out


def _coast(intact, fine: bool) -> dict:
    kw = dict(blade=3, rpm0=15000.0, tau=2.0)
    coast = {"blade": 3, "rpm0": 15000.0, "tau_s": 2.0, "region2_rpm": 9200.0, "critical_band_rpm": [3000.0, 4800.0],
             "with_balls": coast_down(intact, keep_series=True, **kw),
             "no_balls": coast_down(no_balls(intact), keep_series=True, **kw)}
    spread = []
    for t_loss in ((0.03, 0.07, 0.09, 0.11) if fine else (0.03, 0.07)):
        c = coast_down(intact, t_loss=t_loss, **kw)
        spread.append({"t_loss_s": t_loss, "peak_in_critical_band": c["peak_in_critical_band"],
                       "peak_region2_above_critical_band": c["peak_region2_above_critical_band"]})
    coast["with_balls_other_loss_times"] = spread
    return {"coast": coast}


def _drive(intact, fine: bool) -> dict:
    one = intact.replace(blades__missing=[3])
    nb = no_balls(one)
    tol = 0.01 if fine else 0.04
    drive_ = {"passed_rpm": 4500.0, "no_balls": passing_torque(nb, 2.0, 12.0, tol=tol, keep_series=True),
              "with_balls": passing_torque(one, 2.0, 12.0, tol=tol, keep_series=True)}
    wb = drive_["with_balls"]
    if wb["found"]:
        mid = 0.5 * sum(wb["bracket"])
        # fine enough to see the mixed band (about 0.3 N m wide on the paper's rotor, docs/speed_profiles.md §5)
        drive_["with_balls_scan"] = capture_scan(one, np.linspace(mid - 0.2, mid + 0.2, 41 if fine else 21))
    return {"drive": drive_}


_SPEED_PARTS = {"ramps": _ramps, "coast": _coast, "drive": _drive}


def main(argv=None) -> int:
    from ..engine.config import defaults  # = reproduction.paper_config(); reproduction imports this module

    one = defaults().replace(blades__missing=[3])
    which = set(argv or sys.argv[1:]) or {"ramp", "coast", "drive"}
    out: dict = {}
    if "ramp" in which:
        out["steady_peak_no_balls"] = steady_peak(no_balls(one))
        out["ramps_no_balls"] = [ramp_passage(no_balls(one), r) for r in (125.0, 250.0, 500.0, 1000.0, 2000.0)]
        out["ramps_with_balls"] = [ramp_passage(one, r) for r in (250.0, 500.0, 1000.0, 2000.0)]
        print(json.dumps(out, indent=1), flush=True)
    if "coast" in which:
        intact = defaults()
        out["coast_with_balls"] = coast_down(intact)
        print(json.dumps(out["coast_with_balls"], indent=1), flush=True)
        out["coast_no_balls"] = coast_down(no_balls(intact))
        print(json.dumps(out["coast_no_balls"], indent=1), flush=True)
    if "drive" in which:
        out["drive_no_balls"] = passing_torque(no_balls(one), 2.0, 12.0)
        print(json.dumps(out["drive_no_balls"], indent=1), flush=True)
        out["drive_with_balls"] = passing_torque(one, 2.0, 12.0)
        print(json.dumps(out["drive_with_balls"], indent=1), flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
