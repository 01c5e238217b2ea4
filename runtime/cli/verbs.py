"""Analysis commands of the command line: equilibrium, modes, simulate, sweep, min-damping.

Each parses its arguments, calls the library (``analysis``, ``simulate``) and prints
the interface's JSON (or a short table without --json).
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from .common import (MAX_RPM, NumericalFailure, UserError, parse_rpm, print_json, read_config, warn_implausible,
                     writable_dir, writing, wrote)

BRANCHES = ("balanced", "merged", "opposed", "all", "none")
SWEEP_METHODS = ("continuation", "search")  # sweep.SWEEP_METHODS, here so that --help needs no numpy


def _checked(check, *args):
    """``check(*args)``, an engine check (``config.check_*``), its ``ValueError`` as a ``UserError``:
    the command line and the Python API refuse the same values with the same words."""
    try:
        return check(*args)
    except ValueError as e:
        raise UserError(str(e)) from None


def _strict_speeds(args, cfg, rpms) -> None:
    """--strict (``main._plausibility``) for speeds that are not in --rpm, --rpm-from or --rpm-to: a
    speed profile's, a branches range.  Warns without --strict, as the others."""
    warn_implausible(cfg, rpms, getattr(args, "strict", False))


def _emit(args, payload: dict, text: str) -> None:
    if args.json:
        print_json(payload)
    else:
        print(text)
    if isinstance(getattr(args, "outputs", None), list):
        args.outputs.clear()  # the result is out: its files are the user's, whatever comes next


def _check_converged(result_solutions, where: str, payload: dict):
    bad = [s for s in result_solutions if not s["converged"]]
    if bad:
        s = bad[0]
        raise NumericalFailure(f"{where}: Newton did not converge on branch {s['branch']} "
                               f"({s.get('message', '')}; residual {s['residual']:.3g})", payload)


# -- equilibrium -----------------------------------------------------------------------------


def cmd_equilibrium(args) -> int:
    from ..engine.rotor import Rotor

    rotor = Rotor(read_config(args.config))
    rpm = parse_rpm(args.rpm)
    # the search's progress bar on stderr when that is a terminal (BadRequest: exit 2)
    result = rotor.equilibria(rpm, args.branch, progress=sys.stderr.isatty())
    payload = result.to_dict()
    _check_converged(payload["solutions"], f"equilibrium at {rpm:g} rpm", payload)
    lines = [f"{rpm:g} rpm"]
    for s in result.solutions:
        lines.append(f"  {s.branch:9s} F_b = {s.bearing_load_N:10.4g} N  balls = "
                     f"{', '.join(f'{a:7.2f}' for a in s.ball_angles_deg)} deg  "
                     f"{'stable' if s.stable else 'unstable'} (max Re = {s.max_real_eig:.4g} 1/s)")
    for a in result.absent:
        lines.append(f"  {a['branch']:9s} absent: {a['reason']}")
    _emit(args, payload, "\n".join(lines))
    return 0


# -- modes ------------------------------------------------------------------------------------


def cmd_modes(args) -> int:
    from ..engine import analysis
    from ..engine.rotor import Rotor

    rotor = Rotor(read_config(args.config))
    rpm = parse_rpm(args.rpm)
    try:
        result = rotor.modes(rpm)
    except analysis.EquilibriumFailure as e:
        raise NumericalFailure(str(e), {"rpm": rpm, "converged": False}) from None
    whirl = {"forward": "F", "backward": "B", "none": "-"}
    text = f"{rpm:g} rpm, about the {result['equilibrium']} equilibrium: " + ", ".join(
        f"{f:.2f}" for f in result["frequencies_hz"]) + " Hz\n" + "\n".join(
        f"  {m['frequency_rotating_hz']:10.2f} Hz rotating  "
        + (f"{m['frequency_fixed_hz']:10.2f} Hz fixed  " if m["frequency_fixed_hz"] is not None else " " * 22)
        + f"whirl {whirl[m['whirl']]}  zeta = {m['damping_ratio'] if m['damping_ratio'] is not None else float('nan'):.4f}"
        f" ({m['damping_frame']})" for m in result["modes"])
    _emit(args, result, text)
    return 0


# -- min-damping -----------------------------------------------------------------------------


def cmd_min_damping(args) -> int:
    from ..engine import analysis
    from ..engine.config import check_c_b_max
    from ..engine.rotor import Rotor

    rotor = Rotor(read_config(args.config))
    rpm = parse_rpm(args.rpm)
    c_max = _checked(check_c_b_max, args.c_b_max, "--c-b-max")
    try:
        res = rotor.min_damping(rpm, c_max)
    except analysis.EquilibriumFailure as e:
        raise NumericalFailure(str(e), {"rpm": rpm, "c_b_min": None, "possible": False, "converged": False}) from None
    d = res.to_dict()
    text = (f"{rpm:g} rpm: c_b* = {d['c_b_min']:.4g} kg/s" if d["possible"] else f"{rpm:g} rpm: no c_b works ({d['reason']})")
    _emit(args, d, text)
    return 0


# -- sweep ------------------------------------------------------------------------------------


def cmd_sweep(args) -> int:
    import numpy as np

    from ..engine.continuation import branch_ends
    from ..engine.rotor import Rotor

    rotor = Rotor(read_config(args.config))
    a, b = parse_rpm(args.rpm_from, "--rpm-from"), parse_rpm(args.rpm_to, "--rpm-to")
    if not 1 <= args.steps <= 100_000:
        raise UserError("--steps must lie in 1..100000")
    out_dir = writable_dir(Path(args.out)) if args.out else None
    rpms = list(np.linspace(a, b, args.steps)) if args.steps > 1 else [a]
    result, traced = rotor.sweep_sets(rpms, args.branch, executor=args.executor, scheduler=args.scheduler,
                                      method=args.method, progress=True)
    points = [pt.to_dict() for pt in result.points]
    payload = dict(result.to_dict(), method="continuation" if traced is not None else "search")
    if traced is not None:
        payload["branches"] = branch_ends(traced)
    if out_dir is not None:
        with writing(out_dir):
            out_dir.mkdir(parents=True, exist_ok=True)
            payload["netcdf"] = str(wrote(args, result.to_netcdf(out_dir / "sweep.nc")))
    bad = [(pt["rpm"], s) for pt in points for s in pt["solutions"] if not s["converged"]]
    if bad:
        rpm, s = bad[0]
        raise NumericalFailure(f"sweep: Newton did not converge on branch {s['branch']} at {rpm:g} rpm "
                               f"(residual {s['residual']:.3g})", payload)
    lines = []
    for pt in points:
        lines.append(f"{pt['rpm']:9.1f} rpm  " + "  ".join(
            f"{s['branch']}: {s['bearing_load_N']:.4g} N {'S' if s['stable'] else 'U'}" for s in pt["solutions"]))
    _emit(args, payload, "\n".join(lines))
    return 0


# -- simulate -----------------------------------------------------------------------------------


def parse_events(text: str | None, t_end: float, cfg) -> list:
    """--events TIME:BLADE,... as ``Event``s, checked by the engine's rules (``simulate.check_events``)."""
    from ..engine.simulate import check_events

    if not text:
        return []
    pairs = []
    for item in text.split(","):
        item = item.strip()
        try:
            t_s, b_s = item.split(":")
            pairs.append((float(t_s), int(b_s)))
        except ValueError:
            raise UserError(f"--events: {item!r} is not TIME:BLADE (e.g. 0.5:3)") from None
    return _checked(check_events, pairs, t_end, cfg, "--events")


TIMESERIES_FORMATS = ("npz", "csv", "netcdf")


def cmd_simulate(args) -> int:
    from ..engine import analysis
    from ..engine import simulate as sim
    from ..engine.results import Simulation

    from ..engine import drive as drv, speed

    cfg = read_config(args.config)
    profile = speed.parse(args.speed_profile) if args.speed_profile is not None else None
    motor = drv.motor_of(cfg, args.drive, args.drive_inertia, args.drive_resisting)
    if profile is not None and motor is not None:
        raise UserError("--speed-profile prescribes the speed and --drive (or [drive] stall_torque) makes it a degree "
                        "of freedom: give one of them")
    if profile is not None and args.rpm is not None:
        raise UserError("--rpm is not used with --speed-profile (the run starts at the profile's first speed)")
    if args.rpm is None and profile is None and motor is None:
        raise UserError("simulate needs --rpm (or --speed-profile, or --drive to start from rest)")
    from ..engine.config import check_ball_angles, check_rtol, check_t_end

    rpm = profile.start_rpm if profile is not None else (parse_rpm(args.rpm) if args.rpm is not None else 0.0)
    t_end = _checked(check_t_end, args.t_end, "--t-end")
    _checked(check_rtol, args.rtol, "--rtol")
    if profile is not None:
        _strict_speeds(args, cfg, [profile.start_rpm, profile.max_rpm(t_end)])
    events = parse_events(args.events, t_end, cfg)
    balls = None
    if args.ball_angles is not None:
        try:
            balls = [float(v) for v in args.ball_angles.split(",")]
        except ValueError:
            raise UserError(f"--ball-angles must be comma-separated degrees, got {args.ball_angles!r}") from None
        balls = _checked(check_ball_angles, cfg, balls, "--ball-angles")
    top = profile.max_rpm(t_end) if profile is not None else (max(motor.top_rpm, rpm) if motor is not None else rpm)
    n_states = 2 * analysis.model_of(cfg.structure).n_dof + (motor is not None)
    _checked(sim.check_grid, t_end, sim.grid_step(top, 40), n_states, top, 40)  # before the equilibrium
    out_dir = writable_dir(Path(args.out)) if args.out else None
    if args.format not in TIMESERIES_FORMATS:
        raise UserError(f"--format must be one of {', '.join(TIMESERIES_FORMATS)}, got {args.format!r}")
    if args.integrator is not None and args.integrator not in sim.INTEGRATORS:
        raise UserError(f"--integrator must be one of {', '.join(sim.INTEGRATORS)}, got {args.integrator!r}")
    try:
        integrator = sim.resolve_integrator(args.integrator, profile, driven=motor is not None)
    except ValueError as e:
        raise UserError(f"--integrator: {e}") from None
    if integrator.endswith("-direct"):
        from ..engine import direct

        direct.driver()  # before any output: SettingError (exit 2) when SUNDIALS or a compiler is missing
    try:
        if motor is not None and args.rpm is None:  # a drive without --rpm starts from rest
            x0, start = drv.rest_state(analysis.model_of(cfg.structure)), "at rest, balls evenly spaced"
            if balls is not None:
                x0[[i for i, c in enumerate(analysis.model_of(cfg.structure).coordinates) if c.startswith("phi_b")]] = \
                    [math.radians(a) for a in balls]
                start = "at rest, balls set to " + ", ".join(f"{a:g}" for a in balls) + " deg"
        else:
            x0, start = sim.initial_state(cfg, rpm, balls)
    except analysis.EquilibriumFailure as e:
        raise NumericalFailure(str(e), {"phases": [], "converged": False}) from None
    if integrator == "lsoda":
        import scipy.integrate  # noqa: F401  imported where LSODA runs; here, so wall_time_s is the run's alone
    t0 = time.perf_counter()
    bar = not args.json or sys.stderr.isatty()
    try:
        if motor is not None:
            phases = drv.run_driven(cfg, x0, rpm, t_end, events, motor, progress=bar, rtol=args.rtol,
                                    integrator=integrator)
        else:
            phases = sim.run(cfg, rpm, x0, t_end, events, progress=bar, rtol=args.rtol, profile=profile,
                             integrator=integrator)
    except sim.IntegrationError as e:
        raise NumericalFailure(f"simulate: {e} (reached t = {e.t_reached:.6g} s)",
                               {"phases": [], "converged": False, "t_reached": e.t_reached}) from None
    wall = time.perf_counter() - t0
    result = Simulation(rpm, tuple(phases), start)
    payload = result.to_dict()
    if profile is not None:
        payload["speed_profile"] = args.speed_profile
    if motor is not None:
        payload["drive"] = motor.describe()
    payload.update({"integrator": integrator, "rtol": args.rtol, "wall_time_s": wall, "n_rhs": sum(ph.n_rhs for ph in phases),
                    "n_jacobian": sum(ph.n_jac for ph in phases)})
    if out_dir is not None:
        with writing(out_dir):
            payload["timeseries"] = str(wrote(args, result.write(out_dir, args.format)))
    lines = [f"{ph['t_start']:.3f}-{ph['t_end']:.3f} s  lost {ph['blades_lost']}  peak {ph['peak_bearing_load_N']:.1f} N  "
             + (f"at {ph['rpm_at_peak']:.0f} rpm  " if "rpm_at_peak" in ph else "") +
             f"final {ph['final_bearing_load_N']:.2f} N  balls {ph['final_ball_angles_deg']}" for ph in payload["phases"]]
    _emit(args, payload, "\n".join(lines))
    return 0


# -- region II: limit cycles and basins -------------------------------------------------------------


def _positive(value: float, name: str, lo: float, hi: float) -> float:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise UserError(f"{name} must lie in [{lo:g}, {hi:g}], got {value}")
    return float(value)


def _needs_balls(cfg, what: str) -> None:
    if cfg.structure.n_balls == 0:
        raise UserError(f"{what} needs an autobalancer: set [autobalancer] balls > 0")


def cmd_limit_cycle(args) -> int:
    import numpy as np
    from ..studies import region2 as r2

    cfg = read_config(args.config)
    _needs_balls(cfg, "limit-cycle")
    settle = _positive(args.settle, "--settle", 0.0, 1e3)
    run = _positive(args.run, "--run", 0.05, 1e3)
    lyap = _positive(args.lyapunov, "--lyapunov", 0.01, 1e3)
    single = args.rpm is not None
    if single == (args.rpm_from is not None or args.rpm_to is not None):
        raise UserError("give either --rpm R, or --rpm-from A --rpm-to B --steps N")
    if single:
        rpm = parse_rpm(args.rpm)
        if rpm == 0:
            raise UserError("--rpm must be > 0: at rest the balls have no centrifugal force")
        try:
            payload = r2.analyse_speed(cfg, rpm, settle, run, lyap)
        except FloatingPointError as e:
            raise NumericalFailure(f"limit-cycle: integration failed at {rpm:g} rpm ({e})",
                                   {"rpm": rpm, "converged": False}) from None
        payload["converged"] = True
        text = (f"{rpm:g} rpm: {payload['motion']} ({payload['evidence']}); mean load {payload['mean_bearing_load_N']:.2f} "
                f"+- {payload['mean_bearing_load_ci_N']:.2f} N, peak {payload['peak_bearing_load_N']:.1f} N, "
                f"ball rates {', '.join(f'{r:.2f}' for r in payload['ball_rate_rev_s'])} rev/s")
        if payload["orbit_found"]:
            text += f"; orbit T = {payload['period_s']:.5g} s, stable {payload['stable']}"
        if "shooting_failure" in payload:  # one object with --json: the failure's
            if not args.json:
                print(text)
            raise NumericalFailure("limit-cycle: " + payload["shooting_failure"], {**payload, "converged": False})
        _emit(args, payload, text)
        return 0
    if args.rpm_from is None or args.rpm_to is None or args.steps is None:
        raise UserError("a branch needs --rpm-from, --rpm-to and --steps")
    a, b = parse_rpm(args.rpm_from, "--rpm-from"), parse_rpm(args.rpm_to, "--rpm-to")
    if not 2 <= args.steps <= 10_000:
        raise UserError("--steps must lie in 2..10000")
    if min(a, b) <= 0:
        raise UserError("the speed range must be above 0 rpm")
    rpms = np.linspace(a, b, args.steps)
    lo, hi = float(min(a, b)), float(max(a, b))
    h = r2.find_hopf(cfg, rpms)
    payload = {"rpm_from": a, "rpm_to": b, "steps": args.steps}
    if h is None:
        payload.update({"hopf": None, "branch": [], "stability_changes": [], "speed_folds": [],
                        "end": "no change of stability of the balanced branch in the range"})
    else:
        bar = None
        if not args.json or sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(desc="orbit branch", file=sys.stderr, unit="orbit")
        try:
            br = r2.continue_from_hopf(cfg, h, lo, hi, progress=(lambda s: bar.update()) if bar is not None else None)
        finally:
            if bar is not None:  # a tqdm without a total has no truth value
                bar.close()
        payload.update({"hopf": {"rpm": h.rpm, "eigenvalue": [h.eigenvalue.real, h.eigenvalue.imag],
                                 "period_s": h.period},
                        "branch": [dict(s.to_dict(), swing_parameter_deg=amp) for s, amp in zip(br.points, br.amplitudes_deg)],
                        "stability_changes": br.stability_changes, "speed_folds": br.speed_folds, "end": br.end})
    if args.motion:
        payload["points"] = r2.analyse_speeds(cfg, rpms, settle, run, lyap, args.executor, args.scheduler,
                                              progress=not args.json or sys.stderr.isatty())
    payload["converged"] = True
    lines = [f"Hopf point of the balanced branch: {h.rpm:.2f} rpm, period {h.period:.5g} s" if h else payload["end"]]
    for s in payload["branch"]:
        lines.append(f"  {s['rpm']:9.2f} rpm  T {s['period_s']:.5g} s  swing {s['ball_amplitude_deg'][0]:6.2f} deg  "
                     f"peak {s['peak_bearing_load_N']:7.2f} N  |mu|max {s['max_multiplier_modulus']:.5f}  "
                     f"{'stable' if s['stable'] else 'unstable'}")
    for c in payload["stability_changes"]:
        lines.append(f"  becomes {c['becomes']} at {c['rpm']:.2f} rpm (swing {c['swing_deg']:.2f} deg): {c['crossing']}")
    for f in payload["speed_folds"]:
        lines.append(f"  the speed turns ({f['speed']}) at {f['rpm']:.2f} rpm, period {f['period_s']:.5g} s")
    if h:
        lines.append("branch end: " + payload["end"])
    for p in payload.get("points", []):
        lines.append(f"  {p['rpm']:9.1f} rpm  {p['motion']:15s} mean load {p['mean_bearing_load_N']:.2f} N")
    _emit(args, payload, "\n".join(lines))
    return 0


def cmd_basins(args) -> int:
    from ..studies import region2 as r2

    cfg = read_config(args.config)
    if cfg.structure.n_balls != 2:
        raise UserError("basins needs exactly two balls ([autobalancer] balls = 2): the map is over their angles")
    rpm = parse_rpm(args.rpm)
    if rpm == 0:
        raise UserError("--rpm must be > 0: at rest the balls have no centrifugal force")
    if not 1 <= args.grid <= 200:
        raise UserError("--grid must lie in 1..200")
    settle = _positive(args.settle, "--settle", 0.01, 1e3)
    window = _positive(args.window, "--window", 0.01, 1e3)
    if args.plot:
        writable_dir(Path(args.plot).parent, "--plot")
    result = r2.basins(cfg, rpm, args.grid, settle, window, args.executor, args.scheduler,
                       progress=not args.json or sys.stderr.isatty())
    if args.plot:
        from ..studies.figures import basin_map

        result["plot"] = str(basin_map(result, Path(args.plot)))
    failed = sum(row.count("integration failed") for row in result["labels"])
    result["converged"] = failed == 0
    text = "\n".join([f"{rpm:g} rpm, {args.grid} x {args.grid} starts:"] +
                     [f"  {k:20s} {v * 100:6.2f} %" for k, v in result["shares"].items()])
    _emit(args, result, text)
    if failed:
        raise NumericalFailure(f"basins: {failed} of {args.grid ** 2} runs failed to integrate at {rpm:g} rpm", None)
    return 0


# -- branches -------------------------------------------------------------------------------------


def cmd_branches(args) -> int:
    from ..engine import branches as brm
    from ..engine.rotor import Rotor

    cfg = read_config(args.config)
    if args.param == "rpm":
        if args.rpm is not None:
            raise UserError("--rpm is not used with --param rpm: the speed is the continuation parameter "
                            "(its range is --from and --to)")
        a, b = parse_rpm(args.from_value, "--from"), parse_rpm(args.to_value, "--to")
        if min(a, b) <= 0:
            raise UserError("the speed range must be above 0 rpm")
        _strict_speeds(args, cfg, [a, b])
        rpm = None
    else:
        try:
            a, b = float(args.from_value), float(args.to_value)
        except ValueError:
            raise UserError(f"--from and --to must be numbers, got {args.from_value!r}, {args.to_value!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise UserError("--from and --to must be finite")
        if args.rpm is None:
            raise UserError(f"--param {args.param} needs --rpm (the speed held fixed)")
        rpm = parse_rpm(args.rpm)
        if rpm == 0:
            raise UserError("--rpm must be > 0")
    if a == b:
        raise UserError("--from and --to must differ")
    try:  # the engine's checks of the parameter and its range, before any output
        brm.Parameter(cfg, args.param, rpm).check_range(a, b)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.plot:
        writable_dir(Path(args.plot).parent, "--plot")
    bar = None
    if not args.json or sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(desc="branches", file=sys.stderr, unit="step")
    try:
        res = Rotor(cfg).branches(args.param, a, b, rpm, progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    payload = res.to_dict()
    if not payload["branches"] and payload["failed_starts"]:
        raise NumericalFailure(f"branches: no fixed point converged at the start values ({payload['failed_starts']} "
                               "Newton runs failed)", {**payload, "converged": False})
    if args.plot:
        from ..studies.figures import bifurcation_diagram

        payload["plot"] = str(bifurcation_diagram(payload, Path(args.plot)))
    payload["converged"] = True
    lines = []
    for br in payload["branches"]:
        v = [p["value"] for p in br["points"]]
        lines.append(f"{br['kind']:9s} {min(v):.6g} .. {max(v):.6g}  ({len(v)} points)  ends: {'; '.join(br['ends'])}")
        for kind in ("folds", "hopf", "branch_points"):
            for s in br[kind]:
                lines.append(f"    {kind[:-1] if kind != 'hopf' else 'hopf':12s} at {s['value']:.6g} "
                             f"(rpm {s['rpm']:.6g}), load {s['bearing_load_N']:.4g} N")
    _emit(args, payload, "\n".join(lines) or "no fixed point in the range")
    return 0


# -- paper ----------------------------------------------------------------------------------------


def cmd_paper(args) -> int:
    from ..studies.reproduction import run_paper
    from ..studies.report import headline_text

    out = writable_dir(Path(args.out))
    with writing(out):
        result = run_paper(out, fine=args.fine, executor=args.executor)
    print(headline_text(result["rows"]))
    print(f"\nreport: {result['report']['report.md']} (and report.html); figures in {out}/")
    return 0


# -- registration -----------------------------------------------------------------------------


def _parallel_options(parser, scheduler: bool = True) -> None:
    """--executor (and --scheduler): how independent pieces run (``executor.run_pieces``)."""
    parser.add_argument("--executor", choices=("serial", "process", "dask"), default="process")
    if scheduler:
        parser.add_argument("--scheduler", help="dask.distributed scheduler address (with --executor dask)")


def add_commands(sub) -> None:
    e = sub.add_parser("equilibrium", help="fixed points at one speed, with stability")
    e.add_argument("--config")
    e.add_argument("--rpm", required=True)
    e.add_argument("--branch", choices=BRANCHES, default="all")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_equilibrium)

    m = sub.add_parser("modes", help="rotating-frame natural frequencies about the reference equilibrium")
    m.add_argument("--config")
    m.add_argument("--rpm", required=True)
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_modes)

    s = sub.add_parser("simulate", help="time simulation with blade-loss events")
    s.add_argument("--config")
    s.add_argument("--rpm", help="constant speed, rpm (with --drive: the starting speed; default at rest)")
    s.add_argument("--speed-profile", help='the speed follows: "ramp:FROM:TO:RATE" (rpm, rpm, rpm/s), '
                                           '"coast:FROM:TAU" (rpm, s) or "table:FILE" (columns s, rpm); '
                                           "default: constant --rpm")
    s.add_argument("--drive", help='the speed is driven by a motor: "motor:TAU0:RPM0" (stall torque N m, no-load '
                                   'rpm) or "motor-table:FILE" (columns rpm, N m); default: [drive] of the config '
                                   "(none: prescribed speed)")
    s.add_argument("--drive-inertia", type=float, help="J_m, kg m^2, the drive's own inertia (default [drive] "
                                                       "inertia, 1e-4)")
    s.add_argument("--drive-resisting", type=float, help="c_r, N m s, resisting torque c_r Omega (default [drive] "
                                                         "resisting, 0)")
    s.add_argument("--t-end", required=True, type=float)
    s.add_argument("--events", help='e.g. "0.5:3,2.0:4" (time in s : blade number)')
    s.add_argument("--ball-angles", help="initial ball angles in degrees, e.g. 90,270 or -90,90 (as "
                                         "--ball-angles -90,90 or --ball-angles=-90,90)")
    s.add_argument("--out", help="directory for the time series")
    s.add_argument("--format", default="npz", help="time series file: npz (default), csv or netcdf (an xarray "
                                                   "Dataset with units, timeseries.nc)")
    s.add_argument("--rtol", type=float, default=1e-6, help="integrator relative tolerance (default 1e-6)")
    s.add_argument("--integrator", help="idas-direct (the default: SUNDIALS's IDAS called from C on the compiled "
                   "library, block-arrow Newton solves), cvodes-direct (CVODES the same way; the default with --drive), "
                   "lsoda (scipy, compiled f and Jacobian called from Python), cvodes or idas (SUNDIALS through CasADi, "
                   "constant speed only)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_simulate)

    w = sub.add_parser("sweep", help="equilibria and stability over a speed range")
    w.add_argument("--config")
    w.add_argument("--rpm-from", required=True)
    w.add_argument("--rpm-to", required=True)
    w.add_argument("--steps", required=True, type=int)
    w.add_argument("--branch", choices=BRANCHES, default="all")
    _parallel_options(w, scheduler=False)
    w.add_argument("--method", choices=SWEEP_METHODS, default="continuation",
                   help="continuation (the default): the complete search at check speeds (the ends, about every "
                        "4000 rpm, next to folds and branch ends), every other speed read off the continued "
                        "branches; search: the complete search at every speed.  The JSON's checked_rpm lists the "
                        "speeds searched in full")
    w.add_argument("--scheduler", help="dask.distributed scheduler address (with --executor dask)")
    w.add_argument("--out", help="output directory: the sweep as sweep.nc (NetCDF, an xarray Dataset with units)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)

    pp = sub.add_parser("paper", help="reproduce the paper: headline table, figures and report")
    pp.add_argument("--out", default="out/paper")
    pp.add_argument("--fine", action="store_true", help="publication grids (slower)")
    _parallel_options(pp, scheduler=False)
    pp.set_defaults(func=cmd_paper)

    lc = sub.add_parser("limit-cycle", help="region II: long-time motion, periodic orbits, Floquet multipliers")
    lc.add_argument("--config")
    lc.add_argument("--rpm", help="one speed: classify the motion and shoot an orbit where it is periodic")
    lc.add_argument("--rpm-from", help="a speed range: continue the orbit branch from the Hopf point in it")
    lc.add_argument("--rpm-to")
    lc.add_argument("--steps", type=int)
    lc.add_argument("--motion", action="store_true", help="with a range: also classify the motion at every step")
    lc.add_argument("--settle", type=float, default=3.0, help="s simulated before recording (default 3)")
    lc.add_argument("--run", type=float, default=4.0, help="s recorded for the statistics (default 4)")
    lc.add_argument("--lyapunov", type=float, default=2.0, help="s for the largest Lyapunov exponent (default 2)")
    _parallel_options(lc)
    lc.add_argument("--json", action="store_true")
    lc.set_defaults(func=cmd_limit_cycle)

    bs = sub.add_parser("basins", help="basins of attraction over the two initial ball angles")
    bs.add_argument("--config")
    bs.add_argument("--rpm", required=True)
    bs.add_argument("--grid", type=int, default=24)
    bs.add_argument("--settle", type=float, default=3.0, help="s simulated before labelling (default 3)")
    bs.add_argument("--window", type=float, default=1.0, help="s over which the settled motion is labelled (default 1)")
    bs.add_argument("--plot", help="write the basin map to this PNG")
    _parallel_options(bs)
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=cmd_basins)

    br = sub.add_parser("branches", help="fixed-point branches continued in one parameter: folds, Hopf points, stability")
    br.add_argument("--config")
    br.add_argument("--param", default="rpm", help="rpm (default) or a numeric config key, e.g. blades.drag")
    br.add_argument("--from", dest="from_value", required=True, help="start of the parameter range")
    br.add_argument("--to", dest="to_value", required=True, help="end of the parameter range")
    br.add_argument("--rpm", help="the speed held fixed when --param is not rpm")
    br.add_argument("--plot", help="write the bifurcation diagram to this PNG")
    br.add_argument("--json", action="store_true")
    br.set_defaults(func=cmd_branches)

    d = sub.add_parser("min-damping", help="minimum ball damping c_b* for stable balancing (Eq. 40)")
    d.add_argument("--config")
    d.add_argument("--rpm", required=True)
    d.add_argument("--c-b-max", default=1.0, type=float)
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_min_damping)

    from .design_verb import add_design_command  # issue 18

    add_design_command(sub)

    from .fmu_verb import add_export_fmu_command  # issue 19

    add_export_fmu_command(sub)
