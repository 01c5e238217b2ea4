"""Region II: what the balls do where no fixed point is stable (beyond the paper).

Built on ``dynamics`` with the compiled model: f = ``rhs``, its Jacobian =
``rhs_jacobian`` (so the variational equations are compiled too), the ball angles as
the angle components, and the integrator's state scales.  State order is the model's
(q then q_dot, ``CompiledModel.coordinates``); ball angles are relative to the rotor (rad).

- ``long_run``: settle, then run; the motion's kind (``dynamics.classify`` on a
  Poincare section at each relative revolution of ball 1, with the largest Lyapunov
  exponent), the time-averaged bearing load with a 95% confidence interval from block
  means, the peak load, each ball's mean rate relative to the rotor and the tip ranges.
- ``hopf``: the speed where the balanced equilibrium changes stability, and its critical
  eigenvalue.
- ``orbit_from_run``: a periodic orbit by shooting from a settled run whose motion is
  periodic; ``analyse_speed(s)`` combine it with ``long_run`` (the ``limit-cycle`` fields).
- ``hopf_branch_start`` / ``continue_from_hopf``: the orbit born at the Hopf point, with
  ball 1's swing as the continuation parameter and the speed as an unknown (single or
  multiple shooting by the orbit's instability), step control, located stability changes.
- ``basins``: a grid of initial ball angles, each run until it settles and labelled by
  the attractor it reaches; the points run through ``executor.run_pieces``.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ...files import atomic_write
from ..engine import dynamics as dyn
from ..engine import equilibrium as eqm
from ..engine.analysis import model_of
from ..engine.config import Config
from ..engine.simulate import grid_step
from ..engine.tolerances import state_scale
from .experiments import window_mean

#: defaults (s) of a long run at one speed
SETTLE_S = 3.0
RUN_S = 4.0
LYAPUNOV_S = 2.0
RTOL = 1e-8
#: shooting on the rotor: integrator tolerance, and the converged residual (x / scale: 1e-7 rad
#: of ball angle, 1e-10 m of hub deflection), a decade above the integration noise
ORBIT_RTOL = 1e-9
ORBIT_TOL = 1e-7
#: an orbit's balls "dwell" at a fixed point while within this distance of it (deg, balls' phase plane)
NEAR_DEG = 30.0


@dataclass(frozen=True)
class Rotor:
    """The rotor at one speed as a ``dynamics.VectorField`` plus what maps its state to outputs."""

    cfg: Config
    rpm: float
    model: object
    p: np.ndarray
    field: dyn.VectorField

    @classmethod
    def of(cls, cfg: Config, rpm: float) -> "Rotor":
        if cfg.structure.n_balls == 0:
            raise ValueError("region II needs an autobalancer ([autobalancer] balls > 0)")
        model = model_of(cfg.structure)
        p = cfg.parameters(rpm, cfg.structure.present)
        balls = tuple(i for i, c in enumerate(model.coordinates) if c.startswith("phi_b"))
        vf = dyn.VectorField(lambda x: model.rhs(x, p), lambda x: model.rhs_jacobian(x, p), model.n_state, balls,
                             state_scale(model.coordinates), compiled=(model, p))
        return cls(cfg, rpm, model, p, vf)

    @property
    def balls(self) -> list[int]:
        return list(self.field.angles)

    def loads(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(bearing load (k,) N, tip deflections (k, blades) m) along states xs (k, 2N)."""
        out = [self.model.outputs(x, self.p) for x in xs]
        return np.array([o[0] for o in out], float), np.array([np.atleast_1d(o[1]) for o in out], float)

    def grid(self, duration: float, points_per_rev: int = 20) -> np.ndarray:
        dt = grid_step(self.rpm, points_per_rev)
        return np.linspace(0.0, duration, max(2, int(math.ceil(duration / dt)) + 1))

    def equilibrium(self, branch: str = "balanced") -> eqm.Equilibrium | None:
        sols = [e for e in eqm.equilibria(self.model, self.p, branch) if e.q is not None and e.converged]
        return sols[0] if sols else None


def start_state(rotor: Rotor, ball_angles_deg=None, kick_deg=(5.0, -3.0)) -> np.ndarray:
    """Where the runs start: the balanced equilibrium (or the no-AB one with the balls
    opposed) with the balls moved to ``ball_angles_deg``, or kicked by ``kick_deg``."""
    from ..engine.simulate import initial_state

    x0, _ = initial_state(rotor.cfg, rotor.rpm)
    b = rotor.balls
    if ball_angles_deg is not None:
        x0[b] = np.radians(ball_angles_deg)
    else:
        x0[b] += np.radians(np.resize(np.asarray(kick_deg, float), len(b)))
    return x0


# -- the long-time motion at one speed --------------------------------------------------------------


@dataclass(frozen=True)
class LongRun:
    """The settled motion at one speed (SI; rates in rev/s relative to the rotor)."""

    rpm: float
    motion: dyn.Motion
    mean_load: float
    mean_load_ci: float
    peak_load: float
    ball_rates: np.ndarray
    tip_range: np.ndarray  # (blades, 2) min and max tip deflection, m
    blades: list[int]
    x_end: np.ndarray
    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    load: np.ndarray = field(repr=False)


def long_run(rotor: Rotor, x0=None, settle: float = SETTLE_S, run: float = RUN_S, lyapunov_s: float = LYAPUNOV_S,
             rtol: float = RTOL, points_per_rev: int = 20) -> LongRun:
    """Settle for ``settle`` s, then record ``run`` s and classify (Lyapunov over ``lyapunov_s`` s)."""
    vf = rotor.field
    x0 = start_state(rotor) if x0 is None else np.asarray(x0, float)
    x_settled = dyn.flow(vf, x0, np.array([0.0, settle]), rtol=rtol)[0][-1] if settle > 0 else x0
    t = rotor.grid(run, points_per_rev)
    xs = dyn.flow(vf, x_settled, t, rtol=rtol)[0]
    load, tips = rotor.loads(xs)
    index, angle, direction = section_of(rotor, t, xs)
    motion = dyn.classify(vf, t, xs, index, 0.0, angle=angle, direction=direction)
    if motion.speed >= dyn.FIXED_POINT_SPEED:  # not at rest: the exponent decides
        interval = min(max(motion.return_time, 0.005), 0.05) if math.isfinite(motion.return_time) else 0.01
        lyap = dyn.lyapunov(vf, xs[-1], lyapunov_s, interval, rtol=rtol)
        motion = dyn.classify(vf, t, xs, index, 0.0, angle=angle, lyap=lyap, direction=direction)
    mean, ci = window_mean(t, load, t[0], t[-1])
    rates = np.array([np.polyfit(t, xs[:, i], 1)[0] / (2 * math.pi) for i in rotor.balls])
    return LongRun(rotor.rpm, motion, mean, ci, float(load.max()), rates,
                   np.column_stack([tips.min(axis=0), tips.max(axis=0)]), list(rotor.model.structure.present),
                   xs[-1].copy(), t, xs, load)


def section_of(rotor: Rotor, t, xs, min_crossings: int = 10) -> tuple[int, bool, int]:
    """(index, angle, direction) of the Poincare section: each relative revolution of ball 1
    when it circulates (at least ``min_crossings`` in the run), else each maximum of its
    angle (its rate through 0, decreasing) when it swings."""
    b0 = rotor.balls[0]
    if len(dyn.section(t, xs, b0, 0.0, angle=True)[0]) >= min_crossings:
        return b0, True, 0
    return b0 + rotor.model.n_dof, False, -1


# -- the Hopf point of the balanced branch -------------------------------------------------------------


@dataclass(frozen=True)
class Hopf:
    rpm: float
    eigenvalue: complex
    eigenvector: np.ndarray
    x: np.ndarray  # the balanced state there

    @property
    def period(self) -> float:
        return 2 * math.pi / abs(self.eigenvalue.imag)


def _balanced_state(cfg: Config, rpm: float) -> np.ndarray:
    """The balanced equilibrium at ``rpm`` as a state (q, 0)."""
    e = Rotor.of(cfg, rpm).equilibrium("balanced")
    if e is None:
        raise ValueError(f"no balanced equilibrium at {rpm:g} rpm")
    return np.concatenate([e.q, np.zeros_like(e.q)])


def _balanced_spectrum(cfg: Config, rpm: float):
    """(state, eigenvalues, eigenvectors) of the balanced equilibrium at ``rpm``."""
    rotor = Rotor.of(cfg, rpm)
    x = _balanced_state(cfg, rpm)
    ev, V = np.linalg.eig(rotor.model.rhs_jacobian(x, rotor.p))
    return x, ev, V


def _growth(cfg: Config, rpm: float) -> float:
    """Largest real part (1/s) of the balanced equilibrium's eigenvalues."""
    return float(_balanced_spectrum(cfg, rpm)[1].real.max())


def hopf(cfg: Config, rpm_lo: float, rpm_hi: float) -> Hopf:
    """The speed in [rpm_lo, rpm_hi] where the balanced branch's largest real part crosses 0."""
    if _growth(cfg, rpm_lo) * _growth(cfg, rpm_hi) > 0:
        raise ValueError(f"the balanced branch does not change stability between {rpm_lo:g} and {rpm_hi:g} rpm")
    r = brentq(lambda rpm: _growth(cfg, rpm), rpm_lo, rpm_hi, xtol=1e-6)
    x, ev, V = _balanced_spectrum(cfg, r)
    k = int(np.argmax(ev.real + 1e-9 * (ev.imag > 0)))  # the critical pair, upper member
    if ev[k].imag < 0:
        k = int(np.argmin(np.abs(ev - np.conj(ev[k]))))
    return Hopf(r, complex(ev[k]), V[:, k], x)


def hopf_branch_start(cfg: Config, h: Hopf, amplitude_deg: float, log=None, tol: float = None,
                      rtol: float = None) -> dyn.OrbitPoint:
    """The orbit born at the Hopf point with ball 1 swinging ``amplitude_deg`` about its
    balanced angle; the speed is an unknown.  Phase: ball 1's rate is 0 at t = 0.

    The guess is the linear cycle x_H + a Re(v e^{i w t}) at t = 0, with v scaled so that
    ball 1's component is real: ball 1 is then at its extreme (rate 0).
    """
    b1 = Rotor.of(cfg, h.rpm).balls[0]
    v = h.eigenvector / h.eigenvector[b1]
    x0 = h.x + math.radians(amplitude_deg) * v.real
    return dyn.shoot_in_parameter(_family(cfg), x0, h.period, h.rpm, _swing_pins(cfg, amplitude_deg),
                                  tol=ORBIT_TOL if tol is None else tol, rtol=ORBIT_RTOL if rtol is None else rtol,
                                  d_mu=0.05, log=log)


def _family(cfg: Config):
    """The rotor's vector field as a function of the speed (rpm)."""
    return lambda rpm: Rotor.of(cfg, rpm).field


def _swing_pins(cfg: Config, amplitude_deg: float) -> dict:
    """The two pinned components of an orbit on the swing-parametrised branch: ball 1's
    rate is 0 (phase) and its angle is the balanced one + ``amplitude_deg`` (swing)."""
    model = model_of(cfg.structure)
    b1 = model.index("phi_b1")
    return {b1 + model.n_dof: lambda rpm: 0.0,
            b1: lambda rpm: balanced_angle(cfg, rpm, b1) + math.radians(amplitude_deg)}


def balanced_angle(cfg: Config, rpm: float, index: int) -> float:
    return float(_balanced_state(cfg, rpm)[index])


# -- periodic orbits: one speed, and the branch from the Hopf point --------------------------------------


@dataclass(frozen=True)
class OrbitSummary:
    """One periodic orbit of the rotor, in the units of the interface (SI, degrees)."""

    rpm: float
    period: float
    ball_amplitude_deg: list[float]
    peak_load: float
    mean_load: float
    tip_range: np.ndarray  # (blades, 2), m
    multipliers: np.ndarray
    trivial_error: float
    stable: bool
    residual: float
    winding: tuple[int, ...]
    orbit: dyn.PeriodicOrbit = field(repr=False)

    def to_dict(self) -> dict:
        return {"rpm": self.rpm, "period_s": self.period, "ball_amplitude_deg": self.ball_amplitude_deg,
                "peak_bearing_load_N": self.peak_load, "mean_bearing_load_N": self.mean_load,
                "blade_tip_range_m": self.tip_range.tolist(),
                "multipliers": [[float(m.real), float(m.imag)] for m in self.multipliers],
                "max_multiplier_modulus": float(np.max(np.abs(self.orbit.nontrivial))),
                "trivial_multiplier_error": self.trivial_error, "stable": self.stable,
                "residual": self.residual, "winding": list(self.winding)}


def summarize(rotor: Rotor, orbit: dyn.PeriodicOrbit, samples: int = 400) -> OrbitSummary:
    t, xs = dyn.orbit_samples(rotor.field, orbit, samples, rtol=ORBIT_RTOL)
    load, tips = rotor.loads(xs)
    b = rotor.balls
    if any(orbit.winding):
        amp = [180.0] * len(b)  # a circulating ball sweeps the whole track
    else:
        amp = [float(v) for v in np.degrees(np.ptp(xs[:, b], axis=0) / 2)]
    return OrbitSummary(rotor.rpm, orbit.period, amp, float(load.max()), float(load.mean()),
                        np.column_stack([tips.min(axis=0), tips.max(axis=0)]), orbit.multipliers,
                        orbit.trivial_error, orbit.stable(), orbit.residual, orbit.winding, orbit)


@dataclass(frozen=True)
class Branch:
    """Orbits along a branch, ordered as continued, and how the branch ended."""

    points: list[OrbitSummary]
    amplitudes_deg: list[float]
    end: str
    hopf: Hopf | None = None
    stability_changes: list[dict] = field(default_factory=list)
    speed_folds: list[dict] = field(default_factory=list)


def _turns(rpm_a: float, rpm_b: float, rpm_c: float) -> bool:
    """Whether the speed turns at the middle of three consecutive orbits."""
    return (rpm_b - rpm_a) * (rpm_c - rpm_b) < 0


def speed_folds(points: list[OrbitSummary]) -> list[dict]:
    """Where the speed turns along a branch (a fold of periodic orbits: two orbits merge there),
    with the period and the nontrivial multiplier nearest 1 at the turning orbit."""
    out = []
    for a, b, c in zip(points, points[1:], points[2:]):
        if _turns(a.rpm, b.rpm, c.rpm):
            m = b.orbit.nearest_one
            out.append({"rpm": b.rpm, "period_s": b.period, "speed": "minimum" if b.rpm < a.rpm else "maximum",
                        "multiplier_nearest_1": [float(m.real), float(m.imag)]})
    return out


def crossing_kind(unstable: dyn.PeriodicOrbit) -> tuple[str, float]:
    """How an orbit loses stability, from the nontrivial multiplier of largest modulus of
    the orbit just past the change."""
    rest = unstable.nontrivial
    m = rest[int(np.argmax(np.abs(rest)))]
    arg = float(np.angle(m))
    if abs(arg) < 0.02:
        return "a real multiplier through +1 (fold or symmetry-breaking)", arg
    if abs(abs(arg) - math.pi) < 0.02:
        return "a real multiplier through -1 (period doubling)", arg
    return f"a complex pair through the unit circle at angle {math.degrees(arg):.1f} deg (Neimark-Sacker: a torus)", arg


def continue_from_hopf(cfg: Config, h: Hopf, rpm_min: float, rpm_max: float = math.inf, amplitude_max_deg: float = 170.0,
                       first_deg: float = 1.0, step_deg: float = 2.0, min_step_deg: float = 0.5,
                       max_points: int = 120, arclength_points: int = 120, max_folds: int = 1, progress=None) -> Branch:
    """Follow the orbit born at the Hopf point with ball 1's swing as the continuation
    parameter (a fold in speed is then a regular point) and the speed as an unknown.

    Stops when the speed leaves [rpm_min, rpm_max], the swing reaches ``amplitude_max_deg``, the
    period grows past 20 x its Hopf value (a homoclinic end), or the corrector fails with
    the step below ``min_step_deg`` (reported with the residual).  When the swing corrector
    fails (the swing itself turns), the branch goes on by secant pseudo-arclength
    continuation (``arclength_points`` more orbits), which passes folds in either, until
    the speed has turned ``max_folds`` times (near a homoclinic orbit of a saddle-focus the
    branch snakes: the speed turns again each time the period grows by about pi / omega).
    """
    pts, amps, changes = [], [], []
    a, step = first_deg, step_deg
    prev = prev2 = None
    end = ""
    while len(pts) < max_points:
        try:
            op = _branch_point(cfg, h, a, prev, prev2)
        except dyn.ShootingError as e:
            if step <= min_step_deg or prev is None:
                end = f"corrector failed at swing {a:.3g} deg ({e}); last orbit at {pts[-1].rpm:.1f} rpm" if pts else str(e)
                break
            step /= 2
            a = amps[-1] + step
            continue
        rotor = Rotor.of(cfg, op.mu)
        s = summarize(rotor, op.orbit)
        if pts and s.stable != pts[-1].stable:
            changes.append(_locate_change(cfg, h, prev, (op, a), s.stable))
        pts.append(s)
        amps.append(a)
        if progress:
            progress(s)
        prev, prev2 = (op, a), prev
        end = _stop_reason(op.mu, s.period, rpm_min, rpm_max, h)
        if end:
            break
        if a >= amplitude_max_deg:
            end = f"ball swing reached {amplitude_max_deg:g} deg"
            break
        a = min(a + step, amplitude_max_deg)
        step = min(step * 1.5, 4 * step_deg)
    else:
        end = f"stopped after {max_points} orbits"
    if end.startswith("corrector failed") and prev2 is not None and arclength_points > 0:
        more, end2 = continue_arclength(cfg, h, prev2[0], prev[0], rpm_min, rpm_max, arclength_points, progress,
                                        max_folds=max_folds)
        for op, s in more:
            if s.stable != pts[-1].stable:
                changes.append({"rpm": 0.5 * (s.rpm + pts[-1].rpm), "rpm_bracket": sorted([s.rpm, pts[-1].rpm]),
                                "becomes": "stable" if s.stable else "unstable",
                                "crossing": crossing_kind((s if not s.stable else pts[-1]).orbit)[0],
                                "swing_deg": math.nan})
            pts.append(s)
            amps.append(_swing_parameter(cfg, op))
        end = f"{end}; then by pseudo-arclength: {end2}"
    if len(pts) >= 2:
        end += "; " + end_diagnostics(cfg, pts, amps, h)
    return Branch(pts, amps, end, h, changes, speed_folds(pts))


def _stop_reason(rpm: float, period: float, rpm_min: float, rpm_max: float, h: Hopf) -> str:
    if not rpm_min <= rpm <= rpm_max:
        return f"left the speed range [{rpm_min:g}, {rpm_max:g}] rpm"
    if period > 20 * h.period:
        return f"period {period:.4g} s > 20 x the Hopf period: approaching a homoclinic orbit"
    return ""


def _swing_parameter(cfg: Config, op: dyn.OrbitPoint) -> float:
    """Ball 1's offset from its balanced angle at the orbit's phase point (deg)."""
    rotor = Rotor.of(cfg, op.mu)
    b1 = rotor.balls[0]
    return math.degrees(op.orbit.x0[b1] - balanced_angle(cfg, op.mu, b1))


def continue_arclength(cfg: Config, h: Hopf, first: dyn.OrbitPoint, second: dyn.OrbitPoint, rpm_min: float,
                       rpm_max: float, max_points: int, progress=None, min_fraction: float = 1 / 32,
                       max_folds: int | None = None):
    """Secant pseudo-arclength continuation from two orbits of a branch (``second`` the later);
    unknowns nodes, T and the speed, with the phase condition ball-1 rate = 0 at the first
    node.  The first chord sets the largest step; a failed corrector halves it, down to
    ``min_fraction``.  Stops after ``max_folds`` turns of the speed (None: never).  Returns
    ([(OrbitPoint, OrbitSummary)], why it stopped)."""
    rotor = Rotor.of(cfg, second.mu)
    sc = rotor.field.scales
    rate = rotor.balls[0] + rotor.model.n_dof
    row = np.zeros(rotor.field.n)
    row[rate] = 1.0
    phase = [dyn.Condition(row, lambda _rpm: 0.0)]
    family = _family(cfg)
    out = []
    a, b = first, second
    ds0 = None
    frac, folds = 1.0, 0
    while len(out) < max_points:
        m = segments_for(b.orbit)
        pa = a.orbit if a.orbit.segments == m else _resampled(cfg, a, m)
        pb = b.orbit if b.orbit.segments == m else _resampled(cfg, b, m)
        za, zb = dyn.orbit_vector(pa, a.mu, sc), dyn.orbit_vector(pb, b.mu, sc)
        chord = zb - za
        ds = float(np.linalg.norm(chord))
        ds0 = ds0 or ds
        tau = chord / ds
        frac = min(frac, ds0 / ds)  # steps regrow after a failure, up to the first chord
        try:
            op = dyn.shoot_arclength(family, pb.points + frac * (pb.points - pa.points), pb.period + frac * (pb.period - pa.period),
                                     b.mu + frac * (b.mu - a.mu), phase, tau, zb + frac * chord, tol=ORBIT_TOL,
                                     rtol=ORBIT_RTOL, d_mu=0.05)
        except dyn.ShootingError as e:
            frac /= 2
            if frac < min_fraction:
                return out, f"corrector failed with the step at 1/32 of the last chord ({e}) near {b.mu:.1f} rpm"
            continue
        s = summarize(Rotor.of(cfg, op.mu), op.orbit)
        out.append((op, s))
        if progress:
            progress(s)
        stop = _stop_reason(op.mu, s.period, rpm_min, rpm_max, h)
        if stop:
            return out, stop
        if _turns(a.mu, b.mu, op.mu):
            folds += 1
            if max_folds is not None and folds >= max_folds:
                return out, (f"the speed turned at {b.mu:.1f} rpm (a fold) with the period still growing "
                             f"({s.period / h.period:.2f} x the Hopf period); stopped after {folds} fold(s)")
        a, b = b, op
        frac = min(2.0, 1.5 * frac)
    return out, f"stopped after {max_points} orbits"


def save_orbits(path, orbits: list[dyn.OrbitPoint]) -> None:
    """Write orbits of a branch (nodes, period, speed, winding) to an .npz, atomically, so that a
    continuation can be resumed from them (``load_orbits``, then ``continue_arclength``)."""
    buf = io.BytesIO()
    arrays = {}
    for k, op in enumerate(orbits):
        arrays.update({f"nodes{k}": op.orbit.points, f"period{k}": op.orbit.period, f"rpm{k}": op.mu,
                       f"winding{k}": np.asarray(op.orbit.winding, int)})
    np.savez(buf, count=len(orbits), **arrays)
    atomic_write(path, buf.getvalue())


def load_orbits(cfg: Config, path) -> list[dyn.OrbitPoint]:
    """Orbits written by ``save_orbits``, each re-converged at its speed by multiple shooting
    from the stored nodes (so their multipliers are computed, not read).  Raises
    ``ShootingError`` if the stored nodes are no longer near an orbit of this model."""
    with np.load(path) as z:
        rows = [(z[f"nodes{k}"], float(z[f"period{k}"]), float(z[f"rpm{k}"]), tuple(int(w) for w in z[f"winding{k}"]))
                for k in range(int(z["count"]))]
    out = []
    for nodes, period, rpm, winding in rows:
        vf = Rotor.of(cfg, rpm).field
        orbit = dyn.shoot(vf, nodes[0], period, winding, segments=len(nodes), nodes=nodes, tol=ORBIT_TOL, rtol=ORBIT_RTOL)
        out.append(dyn.OrbitPoint(orbit, rpm))
    return out


def _resampled(cfg: Config, op: dyn.OrbitPoint, m: int) -> dyn.PeriodicOrbit:
    """The orbit with its nodes at m equal intervals (its multipliers unchanged)."""
    import dataclasses

    nodes = dyn.resample_nodes(Rotor.of(cfg, op.mu).field, op.orbit, m, ORBIT_RTOL)
    return dataclasses.replace(op.orbit, points=nodes, segments=m)


def end_diagnostics(cfg: Config, pts: list[OrbitSummary], amps: list[float], h: Hopf) -> str:
    """What the last orbits say about how the branch ends: the slope of speed against swing
    (-> 0 at a fold in speed), the period against the Hopf period (-> infinity at a
    homoclinic end, where the orbit passes ever closer to a saddle), the nontrivial
    multiplier nearest 1 (-> 1 at a fold) and the fixed point the last orbit passes nearest."""
    a, b = pts[-2], pts[-1]
    slope = (b.rpm - a.rpm) / (amps[-1] - amps[-2]) if amps[-1] != amps[-2] else math.nan
    one = b.orbit.nearest_one
    text = (f"last orbit {b.rpm:.1f} rpm, d(rpm)/d(swing) {slope:.3g} rpm/deg, period {b.period / h.period:.2f} x the "
            f"Hopf period, nontrivial multiplier nearest 1: {one.real:.4g}{one.imag:+.3g}i, largest "
            f"{np.max(np.abs(b.multipliers)):.4g}")
    near = nearest_fixed_point(cfg, b)
    if near:
        text += (f"; its balls pass within {near.distance_deg:.3g} deg of the {near.branch} fixed point at "
                 f"{', '.join(f'{v:.1f}' for v in near.ball_angles_deg)} deg ({near.distance_scaled:.3g} in x / scale) "
                 f"and spend {near.dwell_s * 1e3:.3g} ms of the period within {NEAR_DEG:g} deg of it")
    return text


@dataclass(frozen=True)
class Approach:
    """Where an orbit comes nearest a fixed point.  The distance is in the balls' phase plane,
    largest over the balls of |(angle - angle*, rate / Omega)| (deg; a ball that sweeps
    through the fixed point's angle at speed is not near it); ``distance_scaled`` is the
    whole state's max |x - x*| / scale there, and ``dwell_s`` the time per period within
    ``near_deg`` of it."""

    branch: str
    ball_angles_deg: tuple[float, ...]
    distance_deg: float
    distance_scaled: float
    dwell_s: float


def nearest_fixed_point(cfg: Config, s: OrbitSummary, near_deg: float = NEAR_DEG, samples: int = 4000) -> Approach | None:
    """The fixed point the orbit's balls come nearest (balls interchangeable)."""
    rotor = Rotor.of(cfg, s.rpm)
    _, xs = dyn.orbit_samples(rotor.field, s.orbit, samples, rtol=ORBIT_RTOL)
    sc, b, n = rotor.field.scales, rotor.balls, rotor.model.n_dof
    spin = rotor.rpm * math.pi / 30
    rates = xs[:, [i + n for i in b]] / spin
    best = None
    for e in eqm.equilibria(rotor.model, rotor.p, "all"):
        if e.q is None or not e.converged:
            continue
        for y in relabelled(np.concatenate([e.q, np.zeros_like(e.q)]), b):
            d = (xs - y) / sc
            d[:, b] = np.angle(np.exp(1j * (xs[:, b] - y[b])))
            ball = np.degrees(np.max(np.hypot(d[:, b], rates), axis=1))
            k = int(np.argmin(ball))
            if best is None or ball[k] < best.distance_deg:
                best = Approach(e.branch, tuple(float(v) for v in np.degrees(y[b])), float(ball[k]),
                                float(np.max(np.abs(d[k]))), float(np.mean(ball < near_deg) * s.period))
    return best


def _locate_change(cfg: Config, h: Hopf, before, after, stable_after: bool, iterations: int = 5) -> dict:
    """Bisect the swing between two orbits of different stability; name the crossing."""
    lo, hi = before, after  # (OrbitPoint, swing) pairs; lo has the stability of ``before``
    for _ in range(iterations):
        mid_a = 0.5 * (lo[1] + hi[1])
        try:
            op = _branch_point(cfg, h, mid_a, lo)
        except dyn.ShootingError:
            break
        if op.orbit.stable() == stable_after:
            hi = (op, mid_a)
        else:
            lo = (op, mid_a)
    unstable = hi if not stable_after else lo
    kind, arg = crossing_kind(unstable[0].orbit)
    return {"rpm": 0.5 * (lo[0].mu + hi[0].mu), "swing_deg": 0.5 * (lo[1] + hi[1]),
            "rpm_bracket": sorted([lo[0].mu, hi[0].mu]), "becomes": "stable" if stable_after else "unstable",
            "crossing": kind, "multiplier_angle_rad": arg}


def _branch_point(cfg: Config, h: Hopf, amplitude_deg: float, prev, prev2=None) -> dyn.OrbitPoint:
    """The orbit of swing ``amplitude_deg`` from the last one (and a secant through the one
    before it, when both have the same shooting segments)."""
    if prev is None:
        return hopf_branch_start(cfg, h, amplitude_deg)
    op, a0 = prev
    b1 = Rotor.of(cfg, op.mu).balls[0]
    m = segments_for(op.orbit)
    P = (op.orbit if op.orbit.segments == m else _resampled(cfg, op, m)).points
    T, mu = op.orbit.period, op.mu
    if prev2 is not None and prev2[0].orbit.segments == op.orbit.segments == m and prev2[1] != a0:
        o2, a2 = prev2
        w = (amplitude_deg - a0) / (a0 - a2)
        P, T, mu = P + w * (P - o2.orbit.points), T + w * (T - o2.orbit.period), mu + w * (mu - o2.mu)
    else:
        P = P.copy()
        P[0, b1] += math.radians(amplitude_deg - a0)
    return dyn.shoot_in_parameter(_family(cfg), P[0], T, mu, _swing_pins(cfg, amplitude_deg),
                                  tol=ORBIT_TOL, rtol=ORBIT_RTOL, d_mu=0.05, segments=m, nodes=P)


def segments_for(orbit: dyn.PeriodicOrbit, growth: float = 10.0) -> int:
    """Multiple-shooting segments so that each grows perturbations by about ``growth`` at most:
    single shooting while the largest multiplier is moderate, more segments as it grows."""
    mu = float(np.max(np.abs(orbit.multipliers)))
    return 1 if mu <= growth else int(math.ceil(math.log(mu) / math.log(growth)))


def orbit_from_run(rotor: Rotor, lr: LongRun, segments: int = 1) -> dyn.PeriodicOrbit:
    """Shoot from a settled run whose motion is periodic: the guess is the last section
    point, the period the time between its returns, the winding from the angles then."""
    vf = rotor.field
    index, angle, direction = section_of(rotor, lr.t, lr.x)
    tc, xc = dyn.section(lr.t, lr.x, index, 0.0, direction, angle)
    p = max(1, lr.motion.distinct)
    if len(tc) < p + 1:
        raise dyn.ShootingError("too few section crossings in the run to guess a period", residual=math.nan)
    x0, x1 = xc[-1 - p], xc[-1]
    return dyn.shoot(vf, x0, float(tc[-1] - tc[-1 - p]), dyn.winding_of(vf, x0, x1), segments=segments,
                     tol=ORBIT_TOL, rtol=ORBIT_RTOL)


def speed_report(rotor: Rotor, lr: LongRun, orbit: OrbitSummary | None) -> dict:
    """The ``limit-cycle`` JSON fields at one speed."""
    out = {"rpm": rotor.rpm, "motion": lr.motion.kind, "evidence": lr.motion.reason,
           "mean_bearing_load_N": lr.mean_load, "mean_bearing_load_ci_N": lr.mean_load_ci,
           "peak_bearing_load_N": lr.peak_load, "ball_rate_rev_s": [float(r) for r in lr.ball_rates],
           "blade_tip_range_m": lr.tip_range.tolist(), "blades": lr.blades,
           "section_points": int(len(lr.motion.section_points)), "section_distinct": int(lr.motion.distinct),
           "lyapunov_exponent_1_s": lr.motion.lyapunov.exponent if lr.motion.lyapunov else None,
           "lyapunov_stderr_1_s": lr.motion.lyapunov.stderr if lr.motion.lyapunov else None,
           "orbit_found": orbit is not None}
    if orbit is not None:
        d = orbit.to_dict()
        out.update({k: d[k] for k in ("period_s", "ball_amplitude_deg", "multipliers", "stable", "residual",
                                      "trivial_multiplier_error", "winding", "max_multiplier_modulus")})
        out["orbit_peak_bearing_load_N"] = d["peak_bearing_load_N"]
        out["orbit_mean_bearing_load_N"] = d["mean_bearing_load_N"]
    return out


def analyse_speed(cfg: Config, rpm: float, settle: float = SETTLE_S, run: float = RUN_S,
                  lyapunov_s: float = LYAPUNOV_S, x0=None) -> dict:
    """Long run at one speed; a periodic orbit by shooting where the motion is periodic."""
    rotor = Rotor.of(cfg, rpm)
    lr = long_run(rotor, x0, settle, run, lyapunov_s)
    orbit = None
    note = None
    if lr.motion.kind == "periodic":
        try:
            orbit = summarize(rotor, orbit_from_run(rotor, lr))
        except dyn.ShootingError as e:
            note = f"shooting from the settled run did not converge at {rpm:g} rpm (scaled residual {e.residual:.3g})"
    out = speed_report(rotor, lr, orbit)
    if note:
        out["shooting_failure"] = note
    return out


def _speed_piece(piece):
    cfg, rpm, settle, run, lyap = piece
    return analyse_speed(cfg, rpm, settle, run, lyap)


def analyse_speeds(cfg: Config, rpms, settle: float = SETTLE_S, run: float = RUN_S, lyapunov_s: float = LYAPUNOV_S,
                   executor: str = "process", scheduler: str | None = None, progress: bool = False) -> list[dict]:
    """``analyse_speed`` at each speed, through the executor (one speed per piece)."""
    from ..engine.executor import run_pieces

    return run_pieces(_speed_piece, [(cfg, float(r), settle, run, lyapunov_s) for r in rpms], executor, scheduler,
                      progress="long runs" if progress else None)


def find_hopf(cfg: Config, rpms) -> Hopf | None:
    """The first change of stability of the balanced branch along the grid ``rpms``, refined."""
    rpms = sorted(float(r) for r in rpms)
    prev = None
    for r in rpms:
        try:
            g = _growth(cfg, r)
        except ValueError:
            prev = None
            continue
        if prev is not None and prev[1] * g < 0:
            return hopf(cfg, prev[0], r)
        prev = (r, g)
    return None


# -- basins of attraction -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Attractor:
    """A fixed point a basin point may settle to: its branch name and state."""

    name: str
    x: np.ndarray


def stable_fixed_points(rotor: Rotor) -> list[Attractor]:
    """The stable fixed points at this speed, each also with its balls relabelled: the balls
    are identical, so a state and its ball permutation are the same configuration."""
    out = []
    for e in eqm.equilibria(rotor.model, rotor.p, "all"):
        if e.q is not None and e.converged and e.stability is not None and e.stability.stable:
            out += [Attractor(e.branch, y) for y in relabelled(np.concatenate([e.q, np.zeros_like(e.q)]), rotor.balls)]
    return out


def relabelled(x: np.ndarray, balls: list[int]):
    """The state x with its (identical) balls in every order."""
    from itertools import permutations

    for perm in permutations(range(len(balls))):
        y = x.copy()
        y[balls] = x[[balls[k] for k in perm]]
        yield y


#: basin labels beyond the fixed points' branch names
CIRCULATING = "circulating"
OSCILLATING = "oscillating"


def _ball_distance(rotor: Rotor, xs, a: Attractor) -> np.ndarray:
    """Largest ball-angle distance (rad, modulo 2 pi) from each state in xs to a fixed point."""
    b = rotor.balls
    return np.max(np.abs(np.angle(np.exp(1j * (xs[:, b] - a.x[b])))), axis=1)


def basin_label(rotor: Rotor, t, xs, attractors: list[Attractor], near_deg: float = 3.0, rate_tol: float = 0.25) -> str:
    """The attractor a settled run (t, xs) is on.

    A stable fixed point when, over the last fifth of the window, the balls are on average
    within ``near_deg`` of it, or no ball circulates and their mean distance has fallen by a
    fifth since the window's first fifth (closing in; the slowest balanced modes decay at
    about 0.6 1/s); else "circulating" if a ball's mean rate relative to the rotor exceeds
    ``rate_tol`` rev/s; else "oscillating" (bounded, not at a stable fixed point).
    """
    rates = np.array([np.polyfit(t, xs[:, i], 1)[0] / (2 * math.pi) for i in rotor.balls])
    circulating = bool(np.any(np.abs(rates) > rate_tol))
    k = max(1, len(t) // 5)
    for a in attractors:
        d = _ball_distance(rotor, xs, a)
        first, last = float(d[:k].mean()), float(d[-k:].mean())
        if last < math.radians(near_deg) or (not circulating and last < 0.8 * first):
            return a.name
    return CIRCULATING if circulating else OSCILLATING


def _basin_piece(piece):
    cfg, rpm, angles_deg, settle, window, attractors = piece
    rotor = Rotor.of(cfg, rpm)
    x0 = start_state(rotor, angles_deg)
    vf = rotor.field
    try:
        x1 = dyn.flow(vf, x0, np.array([0.0, settle]), rtol=1e-7)[0][-1]
        t = rotor.grid(window, 10)
        xs = dyn.flow(vf, x1, t, rtol=1e-7)[0]
    except FloatingPointError:
        return "integration failed"
    return basin_label(rotor, t, xs, attractors)


def basins(cfg: Config, rpm: float, grid: int, settle: float = 3.0, window: float = 1.0,
           executor: str = "process", scheduler: str | None = None, progress: bool = True) -> dict:
    """Labels of a grid x grid map of initial ball angles (theta1, theta2) at ``rpm``.

    theta_k = k * 360 / grid degrees; the rest of the state starts at the reference
    equilibrium.  ``labels[i][j]`` is the start (theta_i, theta_j).
    """
    from ..engine.executor import run_pieces

    rotor = Rotor.of(cfg, rpm)
    if len(rotor.balls) != 2:
        raise ValueError("basin maps are over two ball angles ([autobalancer] balls = 2)")
    attractors = stable_fixed_points(rotor)
    angles = [k * 360.0 / grid for k in range(grid)]
    pieces = [(cfg, rpm, (a1, a2), settle, window, attractors) for a1 in angles for a2 in angles]
    flat = run_pieces(_basin_piece, pieces, executor, scheduler, progress="basins" if progress else None)
    labels = [flat[i * grid:(i + 1) * grid] for i in range(grid)]
    names = sorted(set(flat))
    shares = {n: flat.count(n) / len(flat) for n in names}
    return {"rpm": rpm, "grid": grid, "angles_deg": angles, "labels": labels, "shares": shares,
            "stable_fixed_points": sorted(set(a.name for a in attractors)), "settle_s": settle, "window_s": window}
