"""Time integration with blade-loss events (paper Sec. V).

Each phase runs from one event to the next on the compiled model of the blades present
then, by default on IDAS called from C on the compiled library (``DEFAULT_INTEGRATOR``,
``direct.py``: no Python between steps, a speed profile evaluated in C too); or on LSODA
(``scipy.integrate.odeint``, the compiled right-hand side and Jacobian called from Python), which
a limited-power drive (``drive.py``) runs on.  At an event t:n the lost blade's coordinates and
rates are removed and every other coordinate and rate carries over unchanged (docs/modelling.md,
"Blade loss in time").

State order of each phase is that of its model (``CompiledModel.coordinates``).  Output
is on a uniform grid of at least ``points_per_rev`` points per revolution; ball angles
are unwrapped in the series (radians) and reduced to [0, 360) degrees in the summaries.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from .equilibrium import wrap_degrees
from .errors import BadRequest, IntegrationError
from .tolerances import empty_phase, phase_grid, state_scale


@dataclass(frozen=True)
class Event:
    time: float
    blade: int


@dataclass
class Phase:
    t_start: float
    t_end: float
    blades_lost: list[int]
    coordinates: list[str]
    t: np.ndarray
    x: np.ndarray  # (len(t), 2N) states of this phase's model
    bearing_load: np.ndarray
    tips: np.ndarray  # (len(t), present blades) tip deflections, m
    blades: list[int]
    n_rhs: int = 0
    n_jac: int = 0
    n_steps: int = 0  # integrator steps (counted by CVODES; 0 under LSODA, which does not report them here)
    seconds_inside: float = 0.0  # CVODES: wall time inside the one integrator call and the mapped outputs
    rpm: np.ndarray | None = None  # (len(t),) the speed, rpm, where it varies (a profile or a drive)

    @property
    def n_dof(self) -> int:
        return len(self.coordinates)

    def ball_angles(self) -> np.ndarray:
        idx = [i for i, c in enumerate(self.coordinates) if c.startswith("phi_b")]
        return self.x[:, idx]

    def summary(self, window: float = 0.1) -> dict:
        last = self.t >= self.t_end - window - 1e-12
        balls = self.ball_angles()
        at_speed = {} if self.rpm is None else {"rpm_at_peak": float(self.rpm[int(np.argmax(self.bearing_load))])}
        return {
            "t_start": self.t_start,
            "t_end": self.t_end,
            "blades_lost": list(self.blades_lost),
            "peak_bearing_load_N": float(self.bearing_load.max()),
            "final_bearing_load_N": float(self.bearing_load[last].mean()),
            "final_ball_angles_deg": [float(v) for v in wrap_degrees(np.degrees(balls[-1]))] if balls.size else [],
        } | at_speed


def check_events(events, t_end: float, cfg, name: str = "events") -> list[Event]:
    """``events`` ((time s, blade number) pairs or ``Event``s) checked against ``cfg`` and ``t_end``:
    each time finite in [0, t_end], each blade a present blade lost once, and not every blade lost.
    Returns them as ``Event``s in time order; ``BadRequest`` (a ``ValueError``) otherwise."""
    import numbers

    from .config import real, shown

    out, seen = [], set(cfg.structure.missing)
    n_b = cfg.get("blades", "count")
    for ev in events:
        try:
            t, b = (ev.time, ev.blade) if isinstance(ev, Event) else ev
        except (TypeError, ValueError):
            raise BadRequest(f"{name}: {shown(repr(ev))} is not a (time s, blade number) pair") from None
        t = real(t, f"{name}: the time")
        if isinstance(b, bool) or not isinstance(b, numbers.Integral):
            raise BadRequest(f"{name}: the blade must be a whole blade number, got {shown(repr(b))}")
        b = int(b)
        if not (math.isfinite(t) and 0.0 <= t <= t_end):
            raise BadRequest(f"{name}: time {t:g} s outside [0, {t_end:g}] (the run's t_end)")
        if not 1 <= b <= n_b:
            raise BadRequest(f"{name}: blade {b} outside 1..{n_b}")
        if b in seen:
            raise BadRequest(f"{name}: blade {b} is lost twice (or already missing)")
        seen.add(b)
        out.append(Event(t, b))
    if out and len(seen) == n_b:
        raise BadRequest(f"{name}: that would remove every blade")
    return sorted(out, key=lambda e: e.time)


#: The most output points of a run (every phase's grid together): 2e7 points hold about 9 GiB of
#: states for the paper's rotor (58 of them) and take hours to integrate.
MAX_GRID_POINTS = 20_000_000


def check_grid(t_end: float, dt: float, n_states: int, rpm: float, points_per_rev: int) -> int:
    """The number of output points of a run of ``t_end`` s on a grid of step ``dt``; ``BadRequest``
    (before anything is allocated) beyond ``MAX_GRID_POINTS``."""
    n = math.ceil(t_end / dt) + 1
    if n > MAX_GRID_POINTS:
        gib = n * (n_states + 2) * 8 / 2 ** 30
        longest = (MAX_GRID_POINTS - 1) * dt
        limit = f"{MAX_GRID_POINTS:.0e}".replace("e+0", "e")
        raise BadRequest(f"the output grid would hold {n:.3g} points (about {gib:.3g} GiB: {points_per_rev} points per "
                         f"revolution at {rpm:g} rpm over {t_end:g} s); the limit is {limit} points "
                         f"(MAX_GRID_POINTS): shorten t_end (--t-end) to at most {longest:.4g} s at this speed")
    return n


def remove_blade(coordinates: list[str], x: np.ndarray, blade: int) -> np.ndarray:
    """The state without blade ``blade``'s modal coordinates and rates."""
    n = len(coordinates)
    keep = [i for i, c in enumerate(coordinates) if not c.startswith(f"eta_{blade}_")]
    if len(keep) == n:
        raise ValueError(f"blade {blade} is not in the state")
    return np.concatenate([x[:n][keep], x[n:][keep]])


#: Characteristic magnitudes of the coordinates (absolute tolerance = rtol x scale):
#: hub and blade deflections ~1 mm, twist ~0.01 rad, ball angles ~1 rad; rates x 1000 1/s.
def grid_step(rpm: float, points_per_rev: int) -> float:
    rev = abs(rpm) / 60.0
    return 1.0 / (points_per_rev * rev) if rev > 0 else 1e-3


def integrate_phase(model, p, x0, t0, t1, dt, rtol=1e-8, atol=None, progress=None, p_at=None,
                    tcrit=None) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Integrate one phase on the grid t0, t0 + dt, ..., t1 (t1 included).

    ``p_at(t)``: the parameter vector at time t, for a speed that varies (``speed.Profile.apply``;
    None: ``p`` throughout, the constant-speed path); ``tcrit``: times where it has a kink.
    """
    t = phase_grid(t0, t1, dt)
    if atol is None:
        atol = rtol * state_scale(model.coordinates)
    counts = [0, 0]
    last = [t0]

    def f(x, tt):  # with p_at, p(t) inside f: the speed changes continuously, not between phases
        counts[0] += 1
        if progress is not None and tt - last[0] > 0.002:
            progress(tt - last[0])
            last[0] = tt
        return model.rhs(x, p if p_at is None else p_at(tt))

    def jac(x, tt):
        counts[1] += 1
        return model.rhs_jacobian(x, p if p_at is None else p_at(tt))

    from scipy.integrate import odeint  # here: scipy.integrate costs 0.3 s to import, the direct integrators skip it

    crit = [c for c in (tcrit or ()) if t0 < c < t1]
    x, info = odeint(f, x0, t, Dfun=jac, rtol=rtol, atol=atol, full_output=True, mxstep=5_000_000,
                     tcrit=crit or None)
    ok = info.get("message", "") == "Integration successful." and np.all(np.isfinite(x))
    if not ok:
        # tcur is valid only up to the last output time reached; later entries are not set
        tcur = np.asarray(info.get("tcur", []), dtype=float)
        good = np.flatnonzero(np.isfinite(tcur) & (tcur >= t0) & (tcur <= t1 + 1e-12) & np.all(np.isfinite(x[1:]), axis=1))
        reached = float(tcur[good[:np.argmax(np.diff(np.r_[good, -9]) != 1) + 1]].max()) if good.size and good[0] == 0 else t0
        why = info.get("message", "") if info.get("message", "") != "Integration successful." else "non-finite state"
        raise IntegrationError(f"integration failed near t = {reached:.6g} s: {why}", t_reached=reached)
    if progress is not None:
        progress(t1 - last[0])
    return t, x, counts[0], counts[1]


INTEGRATORS = ("lsoda", "cvodes", "idas", "cvodes-direct", "idas-direct")
#: The integrator of a run, with or without a speed profile: measured fastest at the same tolerances
#: (BENCHMARKS.md, table3_integrators, transient and paper stages).  A limited-power drive (the speed a
#: degree of freedom, ``drive.py``) runs on one of ``DRIVE_INTEGRATORS``, the first by default; a
#: profile with no law the driver evaluates on LSODA.
DEFAULT_INTEGRATOR = "idas-direct"
DRIVE_INTEGRATORS = ("cvodes-direct", "lsoda")
PROFILE_INTEGRATORS = ("lsoda", "cvodes-direct", "idas-direct")


def resolve_integrator(integrator: str | None, profile=None, driven: bool = False) -> str:
    """The integrator a run uses: ``integrator``, or (None) the default for its kind of run (a speed
    ``profile``, a ``driven`` speed).  ``ValueError`` for a name not in ``INTEGRATORS`` or one that
    cannot run that kind."""
    if integrator is not None and integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, not {integrator!r}")
    if driven:
        if integrator not in (None, *DRIVE_INTEGRATORS):
            raise ValueError(f"a limited-power drive runs on {' or '.join(DRIVE_INTEGRATORS)}, not on {integrator}")
        return integrator or DRIVE_INTEGRATORS[0]
    if profile is not None:
        try:
            profile.law()
        except NotImplementedError:
            if integrator not in (None, "lsoda"):
                raise ValueError(f"this speed profile runs on lsoda only, not on {integrator}") from None
            return "lsoda"
        if integrator not in (None, *PROFILE_INTEGRATORS):
            raise ValueError(f"a speed profile runs on {', '.join(PROFILE_INTEGRATORS)}, not on {integrator}")
    return DEFAULT_INTEGRATOR if integrator is None else integrator


def sundials_phase(integrator: str):
    """The phase function of a SUNDIALS integrator of ``INTEGRATORS`` (all but "lsoda"): called as
    ``integrate_phase``, it returns (t, x, n_rhs, n_jac, Stats)."""
    from . import direct, sundials

    return {"cvodes": sundials.integrate_phase, "idas": sundials.integrate_phase_idas,
            "cvodes-direct": direct.integrate_phase, "idas-direct": direct.integrate_phase_idas}[integrator]


def simulate(load_model, structure, p_of, x0, t_end: float, events: list[Event], rpm: float,
             points_per_rev: int = 40, rtol: float = 1e-8, progress=None, integrator: str | None = None,
             profile=None, options=None) -> list[Phase]:
    """Run the phases.

    ``load_model(structure)`` gives the runtime model of a structure; ``p_of(model)``
    its parameter vector; ``x0`` the initial state of ``structure``'s model.
    ``integrator``: None (``resolve_integrator``: "idas-direct"; "lsoda" for a profile without a law),
    "lsoda" (scipy, compiled f and Jacobian called from Python), "cvodes"
    (SUNDIALS through CasADi on the compiled functions, no Python between steps) or "idas"
    (SUNDIALS IDAS on the residual form with sparse Newton solves), ``runtime/engine/sundials.py``;
    "cvodes-direct" and "idas-direct": the same methods with SUNDIALS called from C on the compiled
    library (no CasADi; IDAS with block-arrow Newton solves), ``runtime/engine/direct.py``.
    ``options``: the SUNDIALS integrator's settings (``direct.DEFAULT_OPTIONS``, ``sundials.DEFAULT_OPTIONS``).
    The same tolerances every way.  ``profile`` (a ``speed.Profile``): the speed follows it
    inside the integrator (``rpm`` is then ignored; LSODA evaluates it in Python, the direct
    integrators in C).
    """
    integrator = resolve_integrator(integrator, profile)
    if options and integrator == "lsoda":
        raise ValueError("integrator options are for the SUNDIALS integrators, not LSODA")
    if integrator != "lsoda":
        from . import direct, sundials

        if integrator.endswith("-direct"):
            direct.driver()  # SettingError now, before any phase, if SUNDIALS is missing
    events = sorted(events, key=lambda e: e.time)
    top = profile.max_rpm(t_end) if profile is not None else rpm
    dt = grid_step(top, points_per_rev)
    check_grid(t_end, dt, len(np.asarray(x0)), top, points_per_rev)
    phases: list[Phase] = []
    st, x, t0, lost = structure, np.asarray(x0, float), 0.0, []
    bounds = [e.time for e in events] + [t_end]
    for k, t1 in enumerate(bounds):
        model = load_model(st)
        p = p_of(model)
        stats, p_at = None, None
        if profile is not None:
            names = model.parameter_names
            p_at = profile.apply(p, names.index("Omega"), names.index("Omega_dot"))
        if empty_phase(t0, t1, dt):  # an event at the start time (or within an instant of it): no step
            t, xs, n_rhs, n_jac = np.array([t0]), x[None, :], 0, 0
        elif integrator != "lsoda":
            kw = {} if profile is None else {"profile": profile}
            t, xs, n_rhs, n_jac, stats = sundials_phase(integrator)(model, p, x, t0, t1, dt, rtol, options=options,
                                                                    progress=progress, **kw)
        else:
            t, xs, n_rhs, n_jac = integrate_phase(model, p, x, t0, t1, dt, rtol, progress=progress, p_at=p_at,
                                                  tcrit=profile.breaks if profile is not None else None)
        if integrator != "lsoda" and len(xs) > 1:
            t_out = time.perf_counter()
            load, tips = (direct.outputs_on_grid if integrator.endswith("-direct") else sundials.outputs_on_grid)(model, p, xs)
            stats.seconds_inside += time.perf_counter() - t_out
        else:
            out = np.array([model.outputs(xi, p if p_at is None else p_at(ti)) for ti, xi in zip(t, xs)], dtype=object)
            load = np.array([o[0] for o in out], dtype=float)
            tips = np.array([np.atleast_1d(o[1]) for o in out], dtype=float)
        phases.append(Phase(t0, t1, list(lost), list(model.coordinates), t, xs, load, tips,
                            list(st.present), n_rhs, n_jac, n_steps=stats.n_steps if stats else 0,
                            seconds_inside=stats.seconds_inside if stats else 0.0,
                            rpm=None if profile is None else profile.rpm(t)))
        if k < len(events):
            blade = events[k].blade
            x = remove_blade(model.coordinates, xs[-1], blade)
            lost.append(blade)
            st = st.without(blade)
            t0 = t1
    return phases


# -- configuration-level entry points (used by the command line and the paper) -------------------


def initial_state(cfg, rpm: float, ball_angles_deg=None):
    """(x0, label): the equilibrium of the configured rotor at ``rpm``.

    With balls: the balanced equilibrium where it exists, else the no-AB equilibrium (the
    rotor without balls) with the balls diametrically opposite along its hub deflection,
    so that their net force is zero.  ``ball_angles_deg`` puts the balls there instead,
    the rest of the state staying at that equilibrium.
    """
    from . import analysis
    from . import equilibrium as eqm

    model, p, e, label = analysis.reference_equilibrium(cfg, rpm)
    if not e.converged:
        raise analysis.eqm_failure(e, rpm)
    q = e.q.copy()
    if cfg.structure.n_balls and label != "balanced":
        lay = eqm.Layout.of(model)
        m0, p0, e0, _ = analysis.reference_equilibrium(analysis.no_ab(cfg), rpm)
        if not e0.converged:
            raise analysis.eqm_failure(e0, rpm)
        q = np.zeros(model.n_dof)
        q[lay.non_ball] = e0.q
        phi0 = math.atan2(e0.q[1], e0.q[0])
        q[lay.balls] = eqm._wrap(phi0 + np.arange(lay.n_balls) * 2 * np.pi / lay.n_balls)
        label = "no-AB equilibrium with the balls opposed (no balanced equilibrium)"
    if ball_angles_deg is not None:
        q[eqm.Layout.of(model).balls] = np.radians(ball_angles_deg)
        label += ", balls set to " + ", ".join(f"{a:g}" for a in ball_angles_deg) + " deg"
    return np.concatenate([q, np.zeros_like(q)]), label


def run(cfg, rpm: float, x0, t_end: float, events, progress: bool = False, rtol: float = 1e-6,
        points_per_rev: int = 40, integrator: str | None = None, profile=None) -> list[Phase]:
    """The phases of a run of ``cfg`` at ``rpm`` (or following ``profile``, a ``speed.Profile``).

    The arguments are checked as the command line's (``config.check_*``, ``check_events``):
    ``BadRequest``, a ``ValueError``, names the one that is not usable."""
    from .analysis import model_of
    from .config import check_rpm, check_t_end, check_rtol

    rpm = check_rpm(rpm)
    t_end = check_t_end(t_end)
    rtol = check_rtol(rtol)
    events = check_events(events, t_end, cfg)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=t_end, unit="s", desc=f"simulate {rpm:g} rpm" if profile is None else "simulate (profile)",
                   file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s [{elapsed}<{remaining}]")
    try:
        step = (lambda dt: bar.update(max(0.0, min(dt, bar.total - bar.n)))) if bar else None
        return simulate(model_of, cfg.structure, lambda m: cfg.parameters(rpm, m.structure.present), x0, t_end,
                        events, rpm, points_per_rev, rtol, step, integrator, profile)
    finally:
        if bar:
            bar.close()
