"""Fixed points of the rotating-frame equations (paper Sec. III) and their stability.

A fixed point has q_d = q_dd = 0, so it solves the static residual r(q) = 0 (compiled,
with its compiled Jacobian).  Every answer, including "this branch does not exist", is
decided on that nonlinear residual; the linearised gamma of Eq. (26) is only reported.

The structure of the solution set.  Ball k's row of r is m_b R_b Omega^2 (v sin th_k -
w cos th_k) (the ball's centrifugal force has no tangential part unless the hub is
deflected; checked in the tests).  So a fixed point either

- has the hub centred (``balanced``): then the twist and blade rows do not involve the
  balls, and the hub rows ask the balls' resultant to cancel the hub-clamped rotor's
  force exactly, sum_k e^(i th_k) = N gamma_nl e^(i alpha) (``Clamped``).  Two balls: one
  state (up to relabelling) when gamma_nl <= 1, none above, where the ball-mass homotopy
  ends at a located fold (the balls meet).  Three or more: a family of dimension N - 2;
  or
- has every ball on the line of the hub deflection: k balls at its angle psi and
  N - k at psi + pi (a ``Pattern``; all together is ``merged``, 1 + 1 is ``opposed``).
  With the hub at a (cos psi, sin psi) and the balls in the pattern, the ball rows vanish
  and the blades and twist are solved, which leaves the two hub rows F(a, psi): their
  zeros are sampled on a grid of (a, psi) and refined by full Newton (``pattern_states``).

``all`` adds a deflated multistart (Farrell, Birkisson & Funke, SIAM J. Sci. Comput.
37(4), 2015) from a grid of ball angles and rotor sheets as a safety net: it finds
nothing new when the tracing is complete, and any state it does find is reported too.

Arrays are SI: q in m and rad, residuals in N and N m.  Stability comes from the
eigenvalues of A = df/dx at (q, 0) (compiled Jacobian): stable when every eigenvalue
decays faster than its own resolution (a per-mode tolerance, ``stability``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from itertools import combinations_with_replacement, permutations

import numpy as np

STABILITY_RTOL = 1e-9  # per eigenvalue, relative to its own modulus (see ``stability``)
NEWTON_MAX_IT = 60
STEP_TOL = 1e-12  # Newton stops when the step is below STEP_TOL (1 + |q|) in every component
RESIDUAL_TOL = 1e-9  # ... and the scaled residual (m or rad) is below this
CONTINUUM_GAMMA = 1e-9  # F_sync this small against the balls' capacity: a continuum of balanced states


@dataclass(frozen=True)
class Layout:
    """Where the hub, blade and ball coordinates sit in q."""

    n_dof: int
    n_modes: int
    blades: tuple[int, ...]
    n_balls: int

    @classmethod
    def of(cls, model) -> "Layout":
        st = model.structure
        return cls(model.n_dof, st.n_modes, st.present, st.n_balls)

    @property
    def hub(self) -> list[int]:
        return [0, 1]

    @property
    def balls(self) -> list[int]:
        return list(range(self.n_dof - self.n_balls, self.n_dof))

    @property
    def elastic(self) -> list[int]:
        """Twist and blade coordinates."""
        return list(range(2, self.n_dof - self.n_balls))

    @property
    def non_ball(self) -> list[int]:
        return list(range(self.n_dof - self.n_balls))

    def blade_slice(self, k: int) -> slice:
        start = 3 + k * self.n_modes
        return slice(start, start + self.n_modes)


@dataclass
class NewtonResult:
    q: np.ndarray
    converged: bool
    residual: float  # scaled residual, max norm (m or rad)
    residual_raw: float  # max |r| (N or N m)
    iterations: int
    message: str = ""


@dataclass
class Stability:
    eigenvalues: np.ndarray
    max_real: float
    tolerance: float
    stable: bool


@dataclass
class Equilibrium:
    """One fixed point (or the reason a branch has none)."""

    branch: str
    q: np.ndarray | None
    newton: NewtonResult | None
    exists: bool = True
    gamma: float | None = None  # Eq. (26) from the hub-clamped linearisation: a diagnostic and a seed
    note: str = ""
    stability: Stability | None = None
    gamma_nonlinear: float | None = None  # the same ratio from the nonlinear hub-clamped rotor (decides)
    family: "Family | None" = None  # 3+ balls: the balanced states form a family; q is one member

    @property
    def converged(self) -> bool:
        return self.newton is not None and self.newton.converged


def _p(model, p, name) -> float:
    return float(p[model.parameter_names.index(name)])


def newton(model, p, q0, max_it: int = NEWTON_MAX_IT, deflation: "Deflation | None" = None) -> NewtonResult:
    """Damped Newton on r(q) = 0 with a backtracking (Armijo) line search.

    Rows are scaled by the largest entry of their Jacobian row at the start, so the
    merit function is in displacement units.  A singular Jacobian stops the iteration
    with a message instead of an exception.  With ``deflation`` the iteration runs on
    M(q) r(q), which the known solutions repel (``Deflation``); it converges only to a
    root of r itself.
    """
    q = np.array(q0, dtype=float)
    alpha_min = 1e-6 if deflation is None else 1e-2  # a deflated multistart seed is not worth long line searches
    r = model.static_residual(q, p)
    J = model.static_jacobian(q, p)
    scale = np.abs(J).max(axis=1)
    scale[scale == 0] = 1.0
    defl = (lambda x: 1.0) if deflation is None else deflation.factor
    merit = lambda res, x: float(np.max(np.abs(res) / scale)) * defl(x)
    m0 = merit(r, q)
    message = ""
    for it in range(1, max_it + 1):
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            return NewtonResult(q, False, math.inf, math.inf, it, "non-finite residual or Jacobian")
        step = _solve_equilibrated(J, -r)
        if step is None:
            return NewtonResult(q, False, m0, float(np.abs(r).max()), it, "singular Jacobian")
        if deflation is not None:
            step = deflation.scale_step(q, step)
        alpha = 1.0
        while True:
            q_new = q + alpha * step
            r_new = model.static_residual(q_new, p)
            m_new = merit(r_new, q_new)
            if m_new <= (1 - 1e-4 * alpha) * m0 or alpha < alpha_min:
                break
            alpha *= 0.5
        q, r, m0 = q_new, r_new, m_new
        plain = float(np.max(np.abs(r) / scale))
        if np.all(np.abs(alpha * step) <= STEP_TOL * (1 + np.abs(q))) and plain < RESIDUAL_TOL:
            return NewtonResult(q, True, plain, float(np.abs(r).max()), it)
        if alpha < alpha_min and m_new > 0:
            message = "line search failed"
        J = model.static_jacobian(q, p)
    return NewtonResult(q, False, float(np.max(np.abs(r) / scale)), float(np.abs(r).max()), max_it,
                        message or "no convergence")


SINGULAR_COND = 1e14


def _solve_equilibrated(J, b):
    """Solve J z = b after scaling rows and columns to unit max (units differ by 1e10
    between a blade's stiffness row and a ball's row); None when the scaled matrix's 2-norm
    condition number exceeds ``SINGULAR_COND`` (or it is singular).  The SVD of that condition
    number only where the exact 1-norm one (from the inverse, a third of the SVD's cost at this
    size) does not settle it, as cond_2 <= n cond_1."""
    rs = np.abs(J).max(axis=1)
    rs[rs == 0] = 1.0
    Js = J / rs[:, None]
    cs = np.abs(Js).max(axis=0)
    cs[cs == 0] = 1.0
    Js = Js / cs[None, :]
    try:
        bound = len(Js) * np.linalg.norm(Js, 1) * np.linalg.norm(np.linalg.inv(Js), 1)
        if not bound <= SINGULAR_COND and np.linalg.cond(Js) > SINGULAR_COND:
            return None
        z = np.linalg.solve(Js, b / rs) / cs
    except np.linalg.LinAlgError:
        return None
    return z if np.all(np.isfinite(z)) else None


def stability(model, p, q) -> Stability:
    """Stable when every eigenvalue lambda of A = df/dx at (q, 0) decays faster than its own
    resolution: Re lambda < -(STABILITY_RTOL |lambda| + STABILITY_NOISE eps rho), rho the
    spectral radius, STABILITY_NOISE = 1e3.  The first term is a damping-ratio floor per mode, so a slow mode's
    verdict does not depend on how stiff the stiffest (say a short stub's) mode is; the
    second is the eigensolver's absolute error on a balanced matrix.  ``tolerance`` is the
    margin that applies to ``max_real``: stable == (max_real < -tolerance)."""
    x = np.concatenate([q, np.zeros_like(q)])
    return _verdict(np.linalg.eigvals(model.rhs_jacobian(x, p)))


def _verdict(ev, judged=None) -> Stability:
    """The rule of ``stability`` applied to the eigenvalues ``judged`` (default: all of ``ev``;
    the resolution rho is always that of the whole spectrum)."""
    judged = ev if judged is None else judged
    noise = 1e3 * np.finfo(float).eps * float(np.abs(ev).max())  # STABILITY_NOISE
    margin = float(np.max(judged.real + STABILITY_RTOL * np.abs(judged) + noise))
    max_re = float(judged.real.max())
    return Stability(ev, max_re, margin - max_re, margin < 0)


# -- reduced problems and deflation ----------------------------------------------------------------


class Subproblem:
    """r[rows](q) over q[cols], the other coordinates held at ``q_fixed``: the duck type
    ``newton`` solves (static_residual / static_jacobian of the sub-vector)."""

    def __init__(self, model, q_fixed, rows, cols):
        self.model, self.q_fixed = model, np.array(q_fixed, float)
        self.rows, self.cols = list(rows), list(cols)
        self.parameter_names = model.parameter_names

    def full(self, z) -> np.ndarray:
        q = self.q_fixed.copy()
        q[self.cols] = z
        return q

    def static_residual(self, z, p):
        return self.model.static_residual(self.full(z), p)[self.rows]

    def static_jacobian(self, z, p):
        return self.model.static_jacobian(self.full(z), p)[np.ix_(self.rows, self.cols)]


@dataclass
class Deflation:
    """M(x) = prod_i (1 / |e_i|^2 + 1), e_i = (x - x_i) / scale with angle differences
    wrapped: Newton on M r is repelled from the known roots x_i (Farrell et al. 2015, with
    power 2 and shift 1).  ``scale`` makes the distance dimensionless (m, rad)."""

    scale: np.ndarray
    angles: list  # indices of periodic components
    known: list = field(default_factory=list)  # grows only (+=): its array is rebuilt when it has grown
    _stacked: tuple = field(default=(0, None), init=False, repr=False)

    def _known_array(self, n: int) -> np.ndarray:
        if self._stacked[0] != len(self.known) or self._stacked[1] is None:
            self._stacked = (len(self.known), np.asarray(self.known, float).reshape(-1, n))
        return self._stacked[1]

    def _e(self, x) -> np.ndarray:
        """Scaled distances to every known root, one row each."""
        d = x[None, :] - self._known_array(len(x))
        d[:, self.angles] = np.angle(np.exp(1j * d[:, self.angles]))
        return d / self.scale

    def factor(self, x) -> float:
        e = self._e(x)
        return float(np.prod(1.0 / np.maximum((e * e).sum(axis=1), 1e-300) + 1.0))

    def scale_step(self, x, step):
        """The Newton step of M r from the step of r: step / (1 - grad(M) . step / M)."""
        e = self._e(x)
        if not len(e):
            return step
        n2 = np.maximum((e * e).sum(axis=1), 1e-300)
        g = float(np.sum(-2.0 / n2 ** 2 * (e @ (step / self.scale)) / (1.0 / n2 + 1.0)))
        return step / (1.0 - g) if abs(1.0 - g) > 1e-12 else step


def _coordinate_scale(model, p, lay: Layout, qs) -> np.ndarray:
    """Characteristic sizes (m, rad) for distances and continuation steps: the hub by the
    larger of the balls' static deflection N m_b R_b Omega^2 / k_s and the largest hub
    deflection seen, every other coordinate by the largest value seen in its group."""
    qs = np.atleast_2d(np.asarray(qs, float))
    s = np.ones(lay.n_dof)
    f = max(lay.n_balls, 1) * _p(model, p, "m_b") * _p(model, p, "R_b") * _p(model, p, "Omega") ** 2 / _p(model, p, "k_s")
    s[lay.hub] = max(f, float(np.abs(qs[:, lay.hub]).max()), 1e-9)
    s[2] = max(float(np.abs(qs[:, 2]).max()), 1e-9)
    for k in range(len(lay.blades)):
        sl = lay.blade_slice(k)
        s[sl] = np.maximum(np.abs(qs[:, sl]).max(axis=0), 1e-3 * max(float(np.abs(qs[:, sl]).max()), 1e-9))
    s[lay.balls] = 1.0
    return s


# -- the balanced states (hub centred) --------------------------------------------------------------


@dataclass
class Clamped:
    """The rotor with the hub held centred, solved on the nonlinear residual.

    ``q``: that state, balls at zero resultant; ``target``: the resultant sum_k (cos th_k,
    sin th_k) that cancels the hub rows' force without the balls, = N gamma_nl (cos alpha,
    sin alpha)."""

    q: np.ndarray
    newton: NewtonResult
    target: np.ndarray
    gamma: float  # |target| / N: gamma_nl, the nonlinear counterpart of Eq. (26)


def _zero_resultant(lay: Layout) -> np.ndarray:
    """q = 0 with the balls equally spaced (no net ball force, for 2 or more balls)."""
    q0 = np.zeros(lay.n_dof)
    if lay.n_balls >= 2:
        q0[lay.balls] = np.linspace(0, 2 * np.pi, lay.n_balls, endpoint=False)
    return q0


def clamped_rotor(model, p, lay: Layout) -> Clamped:
    q0 = _zero_resultant(lay)
    delta, _, _ = _linear_response(model, p, q0, lay, clamp_hub=True)
    sub = Subproblem(model, q0, lay.elastic, lay.elastic)
    res = newton(sub, p, (q0 + delta)[lay.elastic])
    if not res.converged:  # large drag deflection: continue in the speed from a tenth of it
        res = _clamped_by_speed(model, p, sub, (q0 + delta)[lay.elastic])
    q = sub.full(res.q)
    res = NewtonResult(q, res.converged, res.residual, res.residual_raw, res.iterations, res.message)
    i1 = lay.balls[0]

    def hub_rows(th):
        qq = q.copy()
        qq[i1] = th
        return model.static_residual(qq, p)[lay.hub]

    # one ball's force is linear in (cos, sin) of its angle: two differences give B
    B = np.column_stack([(hub_rows(0.0) - hub_rows(np.pi)) / 2, (hub_rows(np.pi / 2) - hub_rows(-np.pi / 2)) / 2])
    balls = q[lay.balls]
    force = model.static_residual(q, p)[lay.hub] - B @ np.array([np.cos(balls).sum(), np.sin(balls).sum()])
    try:
        target = np.linalg.solve(B, -force)
    except np.linalg.LinAlgError:  # no ball force (standstill or massless balls)
        target = np.array([math.inf, 0.0])
    return Clamped(q, res, target, float(np.hypot(*target)) / lay.n_balls)


def _clamped_by_speed(model, p, sub: Subproblem, z0, steps: int = 10) -> NewtonResult:
    """The hub-clamped blades and twist by natural continuation in the speed, Omega from
    Omega / steps up to Omega (the drag and centrifugal loads grow as Omega^2); the last
    converged state when a step fails (with converged False)."""
    i_om = model.parameter_names.index("Omega")
    z, res = np.array(z0, float), None
    for k in range(1, steps + 1):
        pp = p.copy()
        pp[i_om] = p[i_om] * k / steps
        r = newton(sub, pp, z)
        if not r.converged:
            return NewtonResult(z, False, r.residual, r.residual_raw, r.iterations,
                                f"the hub-clamped rotor stops converging at {k / steps:.0%} of the speed")
        z, res = r.q, r
    return res


def _balanced_angles(target: np.ndarray, fixed=()) -> np.ndarray | None:
    """Two angles whose unit vectors add up to target - sum(fixed), or None."""
    R = np.asarray(target, float) - sum((np.array([math.cos(t), math.sin(t)]) for t in fixed), np.zeros(2))
    r = float(np.hypot(*R))
    if not r <= 2.0:
        return None
    a, h = math.atan2(R[1], R[0]), math.acos(min(1.0, r / 2))
    return np.array([a + h, a - h])


def linear_gamma(model, p, lay: Layout) -> float:
    """gamma of Eq. (26) from the hub-clamped linearisation (the paper's estimate; reported,
    never a decision: ``balanced`` decides on the nonlinear residual)."""
    return float(np.hypot(*sync_force(model, p, lay)[0]))


def _linear_response(model, p, q0, lay: Layout, clamp_hub: bool):
    """Linearised static response about q0 (balls fixed): (delta, J0, r0)."""
    r0 = model.static_residual(q0, p)
    J0 = model.static_jacobian(q0, p)
    idx = lay.elastic if clamp_hub else lay.non_ball
    delta = np.zeros(lay.n_dof)
    delta[idx] = np.linalg.solve(J0[np.ix_(idx, idx)], -r0[idx])
    return delta, J0, r0


def sync_force(model, p, lay: Layout):
    """(u, q_base): the ball resultant sum(cos, sin) / N_ball that balances, from the model
    linearised with the hub clamped (Eq. 26); q_base is that linear state."""
    q0 = _zero_resultant(lay)
    delta, J0, r0 = _linear_response(model, p, q0, lay, clamp_hub=True)
    r_hub = r0[lay.hub] + J0[np.ix_(lay.hub, lay.elastic)] @ delta[lay.elastic]
    cap = lay.n_balls * _p(model, p, "m_b") * _p(model, p, "R_b") * _p(model, p, "Omega") ** 2
    if not cap > 0:  # at standstill the balls carry no force: nothing to balance with
        return np.array([math.inf, 0.0]), q0 + delta
    return r_hub / cap, q0 + delta


@dataclass
class BallMassFold:
    """Where the balanced branch, continued in the ball mass m_b -> s m_b from s_start
    (where it exists) toward s = 1, turns back: s_fold m_b is the least ball mass that
    balances (the balls meet there)."""

    s_start: float
    s_fold: float | None
    reached_configured: np.ndarray | None  # the state at s = 1 if the branch got there
    steps: int
    message: str = ""


def ball_mass_continuation(model, p, lay: Layout, cl: Clamped, s_start: float) -> BallMassFold:
    """Pseudo-arclength continuation of the two-ball balanced states in s = m_b / m_b0 on
    the nonlinear residual: unknowns (twist and blades, both balls, s), equations (twist
    and blade rows, hub rows) with the hub centred."""
    from .palc import Curve

    i_mb = model.parameter_names.index("m_b")
    m0 = float(p[i_mb])
    rows = lay.elastic + lay.hub
    cols = lay.elastic + lay.balls

    def ps(s):
        pp = p.copy()
        pp[i_mb] = s * m0
        return pp

    def q_of(y):
        q = cl.q.copy()
        q[cols] = y[:-1]
        q[lay.hub] = 0.0
        return q

    H = lambda y: model.static_residual(q_of(y), ps(y[-1]))[rows]

    def J(y):
        q = q_of(y)
        Jq = model.static_jacobian(q, ps(y[-1]))[np.ix_(rows, cols)]
        h = 1e-6 * max(1.0, abs(y[-1]))
        d = (model.static_residual(q, ps(y[-1] + h))[rows] - model.static_residual(q, ps(y[-1] - h))[rows]) / (2 * h)
        return np.column_stack([Jq, d])

    th = _balanced_angles(cl.target * 1.0 / s_start)
    y0 = np.concatenate([cl.q[lay.elastic], th, [s_start]])
    scale = np.concatenate([_coordinate_scale(model, p, lay, cl.q)[lay.elastic], [1.0, 1.0], [max(1.0, s_start)]])
    curve = Curve(H, J, scale, h_max=0.1)
    t0 = np.zeros(len(y0))
    t0[-1] = -1.0  # toward smaller balls
    prev = None
    for n, pt in enumerate(curve.trace(y0, t0, 0.02)):
        if pt.y[-1] <= 1.0:  # the configured mass is on the branch: the state there decides
            a = prev if prev is not None else pt
            y = curve.land(a, pt, 1.0)
            return BallMassFold(s_start, None, None if y is None else q_of(y), n + 1,
                                "" if y is not None else "the ball-mass continuation could not land on s = 1")
        if prev is not None and pt.t[-1] > 0 >= prev.t[-1]:  # s turned: a fold
            hit = curve.locate(prev, pt, lambda x: x.t[-1] > 0, tol=1e-12)
            th = hit.y[-3:-1]
            if _circ(th[0], th[1]) > 1e-3:
                return BallMassFold(s_start, None, None, n + 1, "the ball-mass continuation turned where the balls "
                                    "do not meet (not the end of the balanced branch)")
            return BallMassFold(s_start, float(hit.y[-1]), None, n + 1)
        prev = pt
        if n > 2000:
            break
    return BallMassFold(s_start, None, None, n + 1 if prev is not None else 0,
                        "the ball-mass continuation stopped before a fold or s = 1")


@dataclass
class Family:
    """The balanced states of 3+ balls: N - 2 free ball angles (``parameters``), each within
    ``ranges_deg``; ``members`` sample it (parameter values in degrees, transversally
    stable?, largest transverse real part in 1/s)."""

    parameters: list
    ranges_deg: list
    members: list
    stable_ranges_deg: list
    states: list = field(default_factory=list)  # q of each member, in the order of ``members``

    @property
    def any_stable(self) -> bool:
        return any(m[1] for m in self.members)

    @property
    def all_stable(self) -> bool:
        return bool(self.members) and all(m[1] for m in self.members)

    def to_dict(self) -> dict:
        return {"family": True, "parameters": self.parameters, "ranges_deg": self.ranges_deg,
                "stable_ranges_deg": self.stable_ranges_deg, "any_stable": self.any_stable,
                "all_stable": self.all_stable, "members_sampled": len(self.members)}


def transverse_stability(model, p, q, n_neutral: int) -> Stability:
    """Stability with the ``n_neutral`` eigenvalues nearest zero left out (the directions
    along a family of equilibria, which are neutral by construction)."""
    st = stability(model, p, q)
    if n_neutral <= 0:
        return st
    ev = st.eigenvalues
    return _verdict(ev, ev[np.argsort(np.abs(ev))[n_neutral:]])


FAMILY_SAMPLES = 2000  # members sampled at most (the grid per free angle shrinks with the family's dimension)


def family_members(model, p, lay: Layout, cl: Clamped, n_sample: int = 48):
    """Balanced states of N >= 3 balls on a grid of the free angles (balls 3..N), each
    refined by Newton with those angles held; [(free angles, q, NewtonResult)]."""
    N = lay.n_balls
    n_sample = max(3, min(n_sample, int(FAMILY_SAMPLES ** (1.0 / (N - 2)))))
    a = math.atan2(cl.target[1], cl.target[0])
    r = float(np.hypot(*cl.target))
    # ball k alone can sit where the other N - 1 still reach the remainder: |target - e^(i th)| <= N - 1
    c = (r * r + 1 - (N - 1) ** 2) / (2 * r) if r > 0 else -2.0
    half = math.pi if c <= -1 else (math.acos(c) if c < 1 else 0.0)
    grid1 = a + np.linspace(-half, half, n_sample + 2)[1:-1] if half < math.pi else \
        a + np.linspace(-math.pi, math.pi, n_sample, endpoint=False)
    grids = [grid1] * (N - 2)
    out = []
    free = lay.balls[2:]
    rows = [i for i in range(lay.n_dof) if i not in free]
    for combo in (np.array(np.meshgrid(*grids, indexing="ij")).reshape(N - 2, -1).T):
        th = _balanced_angles(cl.target, combo)
        if th is None:
            continue
        q = cl.q.copy()
        q[lay.hub] = 0.0
        q[lay.balls[:2]] = th
        q[free] = combo
        res = newton_held(model, p, q, rows)
        out.append((combo, res.q, res))
    return out, (a - half, a + half) if half < math.pi else (a - math.pi, a + math.pi)


def _runs(values, flags):
    """Contiguous runs of True in ``flags`` as [first, last] of ``values``."""
    out, start = [], None
    for v, f in zip(values, flags):
        if f and start is None:
            start = v
        if not f and start is not None:
            out.append([start, prev])
            start = None
        prev = v
    if start is not None:
        out.append([start, prev])
    return out


def balanced(model, p, lay: Layout, cl: Clamped | None = None) -> Equilibrium:
    """The balanced state (hub centred), or why there is none, decided on the nonlinear
    residual; ``gamma`` is Eq. (26)'s linearised estimate, reported only.  ``cl``: the
    hub-clamped rotor, if already solved."""
    N = lay.n_balls
    gamma_lin = linear_gamma(model, p, lay)
    cl = clamped_rotor(model, p, lay) if cl is None else cl
    g = cl.gamma
    ratio = tip_ratio(model, p, cl.q)
    if ratio > TIP_RANGE:  # the blades alone deflect beyond the model's range: it cannot answer
        return Equilibrium("balanced", None, None, False, gamma_lin, OUT_OF_RANGE + (
            f": with the hub centred the blades' tips deflect {ratio:.3g} blade lengths "
            f"({'converged' if cl.newton.converged else cl.newton.message})"), gamma_nonlinear=g)
    if not cl.newton.converged:
        return Equilibrium("balanced", cl.q, cl.newton, True, gamma_lin,
                           f"the hub-clamped rotor did not converge ({cl.newton.message})", gamma_nonlinear=None)
    base = dict(gamma=gamma_lin, gamma_nonlinear=g)
    if not math.isfinite(g):
        return Equilibrium("balanced", None, None, False, note="the balls carry no force at this speed", **base)
    if N == 1:
        return Equilibrium("balanced", None, None, False,
                           note=f"one ball balances only where gamma = 1; here gamma (nonlinear) = {g:.6g}", **base)
    if N == 2 and g < CONTINUUM_GAMMA:
        seed = cl.q.copy()
        seed[lay.balls] = [np.pi / 2, 3 * np.pi / 2]
        eq = _finish_fixed_balls(model, p, seed, lay)
        eq.gamma, eq.gamma_nonlinear = gamma_lin, g
        eq.note = "continuum: with no imbalance every opposed ball pair is a balanced equilibrium"
        return eq
    if N >= 3:
        return balanced_family(model, p, lay, cl, base)
    if g <= 1.0:
        q = cl.q.copy()
        q[lay.hub] = 0.0
        q[lay.balls] = _balanced_angles(cl.target)
        eq = _finish(model, p, "balanced", q, lay, gamma_lin)
        eq.gamma_nonlinear = g
        return eq
    fold = ball_mass_continuation(model, p, lay, cl, s_start=g / 0.5)
    if fold.reached_configured is not None:  # the continuation reached the configured balls after all
        eq = _finish(model, p, "balanced", fold.reached_configured, lay, gamma_lin)
        eq.gamma_nonlinear = g
        return eq
    if fold.s_fold is None:
        res = NewtonResult(cl.q, False, math.inf, math.inf, fold.steps, fold.message)
        return Equilibrium("balanced", cl.q, res, True, note=fold.message, **base)
    m_b = _p(model, p, "m_b")
    return Equilibrium("balanced", None, None, False, note=(
        f"no balanced equilibrium: continued in the ball mass from {fold.s_start:.4g} m_b, the balanced branch "
        f"folds (the balls meet) at {fold.s_fold:.6g} m_b = {fold.s_fold * m_b:.5g} kg, above the configured "
        f"{m_b:.5g} kg; gamma = {gamma_lin:.4g} (Eq. 26, linearised), {g:.6g} (nonlinear)"), **base)


def balanced_family(model, p, lay: Layout, cl: Clamped, base: dict) -> Equilibrium:
    if cl.gamma > 1.0:  # |sum of N unit vectors| <= N: exact, no member can exist
        return Equilibrium("balanced", None, None, False, note=(
            f"no balanced equilibrium: the {lay.n_balls} balls can cancel at most {lay.n_balls} times one ball's force, "
            f"and the hub-clamped rotor needs gamma (nonlinear) = {cl.gamma:.6g} > 1 of that"), **base)
    members, (lo, hi) = family_members(model, p, lay, cl)
    if not members:
        res = NewtonResult(cl.q, False, math.inf, math.inf, 0, "no member of the balanced family was constructed")
        return Equilibrium("balanced", cl.q, res, True, note=res.message, **base)
    n_neutral = lay.n_balls - 2
    rows = []
    for combo, q, res in members:
        st = transverse_stability(model, p, q, n_neutral) if res.converged else None
        rows.append((combo, q, res, st))
    ok = [r for r in rows if r[2].converged]
    if not ok:
        combo, q, res, _ = rows[0]
        return Equilibrium("balanced", q, res, True, note="Newton did not converge on the balanced family", **base)
    names = [f"ball {k + 1} angle" for k in range(2, lay.n_balls)]
    deg = lambda v: float(np.degrees(v))
    samples = [([deg(v) for v in c], bool(st.stable), float(st.max_real)) for c, _, r, st in ok]
    stable_ranges = _runs([s[0][0] for s in samples], [s[1] for s in samples]) if n_neutral == 1 else []
    fam = Family(names, [[deg(lo), deg(hi)]] * n_neutral, samples, stable_ranges, [q for _, q, _, _ in ok])
    best = min(ok, key=lambda r: r[3].max_real)
    eq = Equilibrium("balanced", best[1], best[2], True, family=fam, **base)
    eq.stability = best[3]
    eq.note = (f"a family of balanced states ({n_neutral} free angle{'s' if n_neutral > 1 else ''}); "
               f"{'all' if fam.all_stable else ('part' if fam.any_stable else 'none')} of it transversally stable; "
               "this member is the most stable one sampled")
    return eq


def newton_held(model, p, q, free) -> NewtonResult:
    """Newton on the rows and coordinates ``free``, the others held at q; converged only if the
    whole residual is then as small (the held rows are satisfied by construction)."""
    sub = Subproblem(model, q, free, free)
    res = newton(sub, p, np.asarray(q, float)[free])
    qq = sub.full(res.q)
    full = float(np.abs(model.static_residual(qq, p)).max())
    return NewtonResult(qq, res.converged and full <= max(1e-9, 10 * res.residual_raw), res.residual, full,
                        res.iterations, res.message)


def _finish_fixed_balls(model, p, seed, lay) -> Equilibrium:
    """Newton on the non-ball coordinates with the balls held (the degenerate balanced case)."""
    res = newton_held(model, p, seed, lay.non_ball)
    q = res.q
    eq = Equilibrium("balanced", q, res, True)
    if res.converged:
        eq.stability = stability(model, p, q)
    return eq


# -- the patterned states (every ball on the line of the hub deflection) -------------------------------


@dataclass(frozen=True)
class Pattern:
    """k balls at theta, the other N - k at theta + pi."""

    n_balls: int
    k: int

    @property
    def offsets(self) -> np.ndarray:
        return np.array([0.0] * self.k + [np.pi] * (self.n_balls - self.k))


def patterns(n_balls: int) -> list[Pattern]:
    """k = N (merged) down to ceil(N / 2): k and N - k are the same states turned by pi."""
    return [Pattern(n_balls, k) for k in range(n_balls, (n_balls + 1) // 2 - 1, -1)]


PATTERN_AMPLITUDES = 32  # signed hub amplitudes of the (a, psi) grid
PATTERN_DIRECTIONS = 32  # directions in [0, 2 pi)
PROGRESS_DELAY = 2.0  # s: a search's progress bar appears only once it has run this long


class Progress:
    """The progress of a fixed-point search: a tqdm bar on stderr (never stdout), shown once the
    search has run ``PROGRESS_DELAY`` seconds, when ``enabled``; otherwise every call is a no-op.
    Its steps are the balanced state, the pattern grid's directions, the Newton refinements and the
    multistart's seeds; ``add`` grows the total as the later stages learn their size.  A ticker
    thread redraws it every half second, so the elapsed time runs on through a long step (the
    balanced state of a large model) and the bar appears on time."""

    def __init__(self, enabled: bool, desc: str = "fixed points"):
        self.bar = None
        if enabled:
            import threading

            from tqdm import tqdm

            self.bar = tqdm(total=0, desc=desc, unit="step", file=sys.stderr, delay=PROGRESS_DELAY, leave=False)
            self._lock, self._stop = threading.Lock(), threading.Event()
            self._ticker = threading.Thread(target=self._tick, name="autobal-progress", daemon=True)
            self._ticker.start()

    def _tick(self):
        while not self._stop.wait(0.5):
            with self._lock:
                self.bar.miniters = 0  # redraw even without a step (tqdm still waits for ``delay``)
                self.bar.update(0)

    def add(self, n: int) -> None:
        if self.bar is not None:
            with self._lock:
                self.bar.total += int(n)

    def step(self, n: int = 1) -> None:
        if self.bar is not None:
            with self._lock:
                self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self._stop.set()
            self._ticker.join()
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _elastic_at(model, p, q, rows, z0, max_it: int = 25):
    """Newton on the twist and blade rows with the hub and balls held (warm start z0);
    (z, converged).  Plain row-scaled steps: the grid needs many cheap solves."""
    z = np.array(z0, float)
    for _ in range(max_it):
        q[rows] = z
        r = model.static_residual(q, p)[rows]
        J = model.static_jacobian(q, p)[np.ix_(rows, rows)]
        rs = np.abs(J).max(axis=1)
        rs[rs == 0] = 1.0
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            return z, False
        if np.abs(r / rs).max() < 1e-11:
            return z, True
        try:
            z = z - np.linalg.solve(J / rs[:, None], r / rs)
        except np.linalg.LinAlgError:
            return z, False
    q[rows] = z
    r = model.static_residual(q, p)[rows]
    return z, bool(np.abs(r / rs).max() < 1e-9)


def _ray_in_c(model) -> bool:
    """Whether ``pattern_states`` can run its rays in C: a compiled library and the driver here."""
    if not hasattr(model.functions.get("static_residual"), "addresses"):
        return False
    from . import direct

    return direct.available()


def pattern_states(model, p, lay: Layout, pat: Pattern, cl: Clamped | None = None,
                   progress: Progress | None = None) -> list[Equilibrium]:
    """Every fixed point with the balls in ``pat`` (unclassified: branch "?").

    With the hub at a (cos psi, sin psi) and the balls in the pattern at psi, the ball rows
    vanish; solving the twist and blade rows leaves the two hub rows F(a, psi) = 0 to
    satisfy.  That map is sampled on a grid of signed amplitudes (finest near a = 0, out to
    the blade length; a < 0 is pattern N - k) and directions round the circle; every grid
    cell across which both components of F change sign seeds full Newton.  The blades'
    response is continued along each ray from the hub-clamped state (natural continuation in
    a: the blades' in-range sheet; their out-of-range roots are not followed, see
    ``tip_ratio``).  Completeness at this resolution is checked against the brute force of
    the tests.  ``cl``: the hub-clamped rotor, if already solved (the rays start from it);
    ``progress``: a ``Progress`` that counts the directions (the caller has them in its total)
    and the Newton refinements (added to the total here, once the grid has them)."""
    progress = progress or Progress(False)
    cl = clamped_rotor(model, p, lay) if cl is None else cl
    el = lay.elastic
    L = max(float(p[i]) for i, n in enumerate(model.parameter_names) if n.startswith("L_")) \
        if any(n.startswith("L_") for n in model.parameter_names) else 0.1
    u = np.sinh(np.linspace(-3.0, 3.0, PATTERN_AMPLITUDES)) / math.sinh(3.0)
    amps = L * u
    psis = np.linspace(0, 2 * np.pi, PATTERN_DIRECTIONS, endpoint=False)
    F = np.full((len(psis), len(amps), 2), np.nan)
    Z = np.zeros((len(psis), len(amps), len(el)))
    j0 = int(np.argmin(np.abs(amps)))
    in_c = _ray_in_c(model)
    for i, psi in enumerate(psis):
        e = np.array([math.cos(psi), math.sin(psi)])
        for order in (range(j0, len(amps)), range(j0, -1, -1)):
            js = list(order)
            if in_c:  # the same Newton in C, one call per ray (direct.elastic_ray)
                from . import direct

                z_ray, f_ray = direct.elastic_ray(model, p, cl.q, el, lay.hub, lay.balls, psi + pat.offsets, e,
                                                  amps[js], cl.q[el], 25)
                Z[i, js[:len(z_ray)]], F[i, js[:len(f_ray)]] = z_ray, f_ray
                continue
            z = cl.q[el].copy()
            for j in js:
                q = cl.q.copy()
                q[lay.hub] = amps[j] * e
                q[lay.balls] = psi + pat.offsets
                z, ok = _elastic_at(model, p, q, el, z)
                if not ok:
                    break
                Z[i, j] = z
                F[i, j] = model.static_residual(q, p)[lay.hub]
        progress.step()
    F_next = np.roll(F, -1, axis=0)  # the row after the last direction is the first
    seeds = []
    n = len(psis)
    for i in range(n):
        for j in range(len(amps) - 1):
            corners = np.array([F[i, j], F[i, j + 1], F_next[i, j], F_next[i, j + 1]])
            if not np.all(np.isfinite(corners)):
                continue
            if np.ptp(np.sign(corners[:, 0])) < 2 or np.ptp(np.sign(corners[:, 1])) < 2:
                continue
            k = int(np.argmin(np.abs(corners).sum(axis=1)))
            ii, jj = [(i, j), (i, j + 1), ((i + 1) % n, j), ((i + 1) % n, j + 1)][k]
            psi = psis[ii]
            q = cl.q.copy()
            q[lay.hub] = amps[jj] * np.array([math.cos(psi), math.sin(psi)])
            q[el] = Z[ii, jj]
            q[lay.balls] = psi + pat.offsets
            seeds.append(q)
    progress.add(len(seeds))
    out = []
    for q in seeds:
        e = _finish(model, p, "?", q, lay)
        progress.step()
        if e.converged:
            out.append(e)
    return out


# -- classification and deduplication -------------------------------------------------------------


def _wrap(a):
    """Angles reduced to [0, 2 pi) (np.mod can return 2 pi itself for tiny negatives)."""
    w = np.mod(a, 2 * np.pi)
    return np.where(w >= 2 * np.pi, 0.0, w)


def wrap_degrees(a):
    """Angles in degrees reduced to [0, 360)."""
    w = np.mod(a, 360.0)
    return np.where(w >= 360.0, 0.0, w)


HUB_TOL = 1e-9  # m: a hub this close to the centre is balanced
OUT_OF_RANGE = "outside the model's range"  # the start of a note: this model cannot answer there
TIP_RANGE = 0.5  # |blade tip deflection| / blade length beyond which a state is outside the model's range


def tip_ratio(model, p, q) -> float:
    """max |w_i(L_i)| / L_i over the present blades.

    The blades' kinematics are second order in the bending slope (the foreshortening
    1/2 int w'^2), so the centrifugal potential of a lone blade is quartic and has
    spurious minima near |w(L)| = 2.3-2.5 L (each blade: rest and three of those, at every
    speed we ran).  Combinations of them give thousands of fixed points of the equations
    (768 distinct ones from 1536 seeds at 7500 rpm, blade 3 lost) that no blade can
    reach.  States with a ratio above ``TIP_RANGE`` are reported as outside the model's
    range; in-range states have ratios below 0.1 in every case we ran."""
    tips = np.atleast_1d(model.outputs(np.concatenate([q, np.zeros_like(q)]), p)[1])
    lengths = np.array([float(p[i]) for i, n in enumerate(model.parameter_names) if n.startswith("L_")])
    if len(lengths) != len(tips) or not len(tips):
        return 0.0
    return float(np.max(np.abs(tips) / lengths))


def classify(q, lay: Layout, hub_tol: float = HUB_TOL) -> str:
    if lay.n_balls == 0:
        return "none"
    th = _wrap(q[lay.balls])
    if np.hypot(q[0], q[1]) < hub_tol:
        return "balanced"
    if all(_circ(t, th[0]) < 1e-6 for t in th):
        return "merged"
    if lay.n_balls == 2 and abs(_circ(th[0], th[1]) - np.pi) < 1e-6:
        return "opposed"
    return "other"


def _circ(a, b) -> float:
    d = abs(_wrap(a) - _wrap(b))
    return min(d, 2 * np.pi - d)


def _same(q1, q2, lay: Layout) -> bool:
    nb = lay.non_ball
    scale = max(1e-9, float(np.abs(q1[nb]).max()))
    if np.abs(q1[nb] - q2[nb]).max() > 1e-6 * scale:
        return False
    a, b = sorted(_wrap(q1[lay.balls])), sorted(_wrap(q2[lay.balls]))
    return all(_circ(x, y) < 1e-6 for x, y in zip(a, b))


MULTISTART_MAX_IT = 25  # a deflated multistart seed that needs more is abandoned


def _finish(model, p, branch, q_guess, lay, gamma=None, note="", deflation=None) -> Equilibrium:
    res = newton(model, p, q_guess, deflation=deflation) if deflation is None else \
        newton(model, p, q_guess, max_it=MULTISTART_MAX_IT, deflation=deflation)
    if deflation is not None and res.converged:  # polish on r itself
        res = newton(model, p, res.q)
    q = res.q.copy()
    if lay.n_balls:
        q[lay.balls] = _wrap(q[lay.balls])
    res.q = q
    eq = Equilibrium(branch, q, res, True, gamma, note)
    if res.converged:
        eq.stability = stability(model, p, q)
    return eq


def _dedupe(eqs: list[Equilibrium], lay: Layout) -> list[Equilibrium]:
    out = []
    for e in eqs:
        if e.converged and any(o.converged and _same(e.q, o.q, lay) for o in out):
            continue
        out.append(e)
    return out


ORDER = {"balanced": 0, "merged": 1, "opposed": 2, "other": 3}


def _sorted(eqs: list[Equilibrium], lay: Layout) -> list[Equilibrium]:
    return sorted(eqs, key=lambda e: (ORDER.get(e.branch, 9), tuple(np.round(e.q[lay.balls], 6))
                                      if e.q is not None else ()))


def _pattern_branch(model, p, lay: Layout, name: str, progress: Progress | None = None) -> list[Equilibrium]:
    """The states of one named branch ("merged", "opposed") from its pattern curves."""
    k = {"merged": lay.n_balls, "opposed": 1}[name]
    if progress is not None:
        progress.add(PATTERN_DIRECTIONS)
    found = pattern_states(model, p, lay, Pattern(lay.n_balls, k), progress=progress)
    out = []
    for e in found:
        e.branch = classify(e.q, lay)
        if e.branch == name and tip_ratio(model, p, e.q) <= TIP_RANGE:
            out.append(e)
    return _sorted(_dedupe(out, lay), lay)


def equilibria(model, p, branch: str = "balanced", grid: int = 6, progress: bool = False) -> list[Equilibrium]:
    """The fixed points of ``branch`` ("none", "balanced", "merged", "opposed" or "all").

    ``progress``: show the searches of the pattern branches ("merged", "opposed", "all") as a tqdm
    bar on stderr once they run longer than ``PROGRESS_DELAY`` (the caller decides, as for
    ``simulate.run``: the command line asks when stderr is a terminal)."""
    lay = Layout.of(model)
    if lay.n_balls == 0:
        return [_finish(model, p, "none", np.zeros(lay.n_dof), lay)]
    if branch == "none":
        raise ValueError("branch 'none' needs a model without balls")
    if branch == "balanced":
        return [balanced(model, p, lay)]
    if branch in ("merged", "opposed"):
        if branch == "opposed" and lay.n_balls != 2:
            return [Equilibrium("opposed", None, None, False, note="needs exactly two balls")]
        with Progress(progress, f"{branch} states") as bar:
            found = _pattern_branch(model, p, lay, branch, bar)
        return found or [Equilibrium(
            branch, None, None, False, note=f"no {branch} state in the model's range: the pattern's (a, psi) grid has no "
                                            "zero of the hub rows (see docs/fixed_points.md, Section 4)")]
    if branch == "all":
        with Progress(progress, "every fixed point") as bar:
            return all_equilibria(model, p, lay, grid, bar)
    raise ValueError(f"unknown branch {branch!r}")


def all_equilibria(model, p, lay: Layout, grid: int = 6, progress: Progress | None = None) -> list[Equilibrium]:
    """Every fixed point in the model's range (``tip_ratio`` <= ``TIP_RANGE``): the balanced
    state (or family), every pattern's states, then a deflated multistart over a grid of
    ball angles and rotor states that adds anything the first two missed.  Roots outside
    the range that a search meets are dropped (and deflated).  Unconverged searches are
    never reported as success: when nothing converges, the best failure is returned
    (converged False).  ``progress``: a ``Progress`` to count the steps on."""
    progress = progress or Progress(False)
    pats = patterns(lay.n_balls)
    progress.add(1 + PATTERN_DIRECTIONS * len(pats))  # the balanced state, every pattern's directions
    cl = clamped_rotor(model, p, lay)  # shared by the balanced state and every pattern's rays
    b = balanced(model, p, lay, cl)
    progress.step()
    found: list[Equilibrium] = [b] if b.q is not None and b.converged else []
    absent = [b] if b.q is None else []
    failures = [b] if b.q is not None and not b.converged else []
    for pat in pats:
        for e in pattern_states(model, p, lay, pat, cl, progress):
            e.branch = classify(e.q, lay)
            found.append(e)
    found = _dedupe(found, lay)
    defl_out = [e.q for e in found if e.family is None and tip_ratio(model, p, e.q) > TIP_RANGE]
    found = [e for e in found if e.family is not None or tip_ratio(model, p, e.q) <= TIP_RANGE]
    # safety net: deflated Newton from a grid of ball angles, rotor at rest and on the sheets
    scale = _coordinate_scale(model, p, lay, [e.q for e in found] or [np.zeros(lay.n_dof)])
    defl = Deflation(scale, lay.balls)
    for q in [e.q for e in found if e.family is None] + defl_out:
        defl.known += _relabellings(q, lay)
    angles = np.linspace(0, 2 * np.pi, grid, endpoint=False)
    # rotors: at rest and the most deflected state found (its blades on the upper sheet)
    rotors = [np.zeros(lay.n_dof)]
    if found:
        rotors.append(max(found, key=lambda e: float(np.hypot(*e.q[:2]))).q)
    seeds = []
    for combo in combinations_with_replacement(angles, lay.n_balls):
        for rq in rotors:
            q = rq.copy()
            q[lay.balls] = combo
            seeds.append(q)
    for e in found:  # near-merged: the balls split a little about each state's mean angle
        if e.family is None:
            seeds.append(np.concatenate([e.q[lay.non_ball], e.q[lay.balls].mean() + np.linspace(-0.1, 0.1, lay.n_balls)]))
    progress.add(len(seeds))
    for s in seeds:
        e = _finish(model, p, "?", s, lay, deflation=defl)
        progress.step()
        if not e.converged:
            failures.append(e)
            continue
        e.branch = classify(e.q, lay)
        if e.branch == "balanced" and b.converged and (b.family is not None or b.note.startswith("continuum")):
            continue  # a member of the family reported above
        if tip_ratio(model, p, e.q) > TIP_RANGE:
            continue  # a root of the truncated blade kinematics (docs/fixed_points.md, Section 3)
        if any(_same(e.q, f.q, lay) for f in found if f.family is None):
            continue
        e.note = "found by the deflated multistart (not by the pattern grid)"
        found.append(e)
        defl.known += _relabellings(e.q, lay)
    unconverged_balanced = [b] if b.q is not None and not b.converged else []
    if not found and failures:
        best = min(failures, key=lambda e: e.newton.residual)
        if best is not b:
            best.branch = "other"
            best.note = "no fixed point converged; this is the closest failed search"
        return [best] + ([b] if unconverged_balanced and best is not b else []) + absent
    return unconverged_balanced + _sorted(found, lay) + absent


def with_balanced(model, p, lay: Layout, others: list[Equilibrium]) -> list[Equilibrium] | None:
    """The fixed points at p in ``all_equilibria``'s order and form, from the balanced state (or
    why there is none), solved here, and ``others``: converged states found elsewhere (a branch
    read off by continuation).  As there, a state outside the model's range, a repeat, and a
    member of a balanced family or continuum are dropped.  None when nothing converged (only
    the complete search can then say what the closest failure is)."""
    b = balanced(model, p, lay)
    found = [b] if b.q is not None and b.converged else []
    for e in others:
        if e.branch == "balanced" and b.converged and (b.family is not None or b.note.startswith("continuum")):
            continue
        if tip_ratio(model, p, e.q) <= TIP_RANGE and not any(_same(e.q, f.q, lay) for f in found if f.family is None):
            found.append(e)
    if not found:
        return None
    unconverged = [b] if b.q is not None and not b.converged else []
    return unconverged + _sorted(found, lay) + ([b] if b.q is None else [])


def _relabellings(q, lay: Layout) -> list[np.ndarray]:
    out = []
    for perm in permutations(range(lay.n_balls)):
        qq = q.copy()
        qq[lay.balls] = q[lay.balls][list(perm)]
        if not any(np.array_equal(qq, o) for o in out):
            out.append(qq)
    return out
