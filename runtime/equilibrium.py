"""Fixed points of the rotating-frame equations (paper Sec. III) and their stability.

A fixed point has q_d = q_dd = 0, so it solves the static residual r(q) = 0 (compiled,
with its compiled Jacobian).  Newton's method with a backtracking line search is run
from a guess of each branch:

- ``none``: no balls;
- ``balanced``: hub deflection zero, ball angles from Eq. (26) with F_sync from a
  linearisation of the model itself (hub clamped, twist and blades solved);
- ``merged``: all balls together, at each root of the ball condition of Eq. (30)
  (found by bracketing on the circle, not by squaring into the quartic, which adds roots);
- ``opposed``: two balls diametrically opposite along the hub deflection (Eq. 32);
- ``all``: Newton from a grid of ball angles plus the seeds above, deduplicated and
  classified.

Arrays are SI: q in m and rad, residuals in N and N m.  Stability comes from the
eigenvalues of A = df/dx at (q, 0) (compiled Jacobian): stable when the largest real
part is below -tol, tol = ``STABILITY_RTOL`` times the spectral radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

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
    gamma: float | None = None
    note: str = ""
    stability: Stability | None = None

    @property
    def converged(self) -> bool:
        return self.newton is not None and self.newton.converged


def _p(model, p, name) -> float:
    return float(p[model.parameter_names.index(name)])


def newton(model, p, q0, max_it: int = NEWTON_MAX_IT) -> NewtonResult:
    """Damped Newton on r(q) = 0 with a backtracking (Armijo) line search.

    Rows are scaled by the largest entry of their Jacobian row at the start, so the
    merit function is in displacement units.  A singular Jacobian stops the iteration
    with a message instead of an exception.
    """
    q = np.array(q0, dtype=float)
    r = model.static_residual(q, p)
    J = model.static_jacobian(q, p)
    scale = np.abs(J).max(axis=1)
    scale[scale == 0] = 1.0
    merit = lambda res: float(np.max(np.abs(res) / scale))
    m0 = merit(r)
    message = ""
    for it in range(1, max_it + 1):
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            return NewtonResult(q, False, math.inf, math.inf, it, "non-finite residual or Jacobian")
        step = _solve_equilibrated(J, -r)
        if step is None:
            return NewtonResult(q, False, m0, float(np.abs(r).max()), it, "singular Jacobian")
        alpha = 1.0
        while True:
            q_new = q + alpha * step
            r_new = model.static_residual(q_new, p)
            m_new = merit(r_new)
            if m_new <= (1 - 1e-4 * alpha) * m0 or alpha < 1e-6:
                break
            alpha *= 0.5
        q, r, m0 = q_new, r_new, m_new
        if np.all(np.abs(alpha * step) <= STEP_TOL * (1 + np.abs(q))) and m0 < RESIDUAL_TOL:
            return NewtonResult(q, True, m0, float(np.abs(r).max()), it)
        if alpha < 1e-6 and m_new > 0:
            message = "line search failed"
        J = model.static_jacobian(q, p)
    return NewtonResult(q, False, m0, float(np.abs(r).max()), max_it, message or "no convergence")


SINGULAR_COND = 1e14


def _solve_equilibrated(J, b):
    """Solve J z = b after scaling rows and columns to unit max (units differ by 1e10
    between a blade's stiffness row and a ball's row); None when the scaled matrix is
    singular to working precision."""
    rs = np.abs(J).max(axis=1)
    rs[rs == 0] = 1.0
    Js = J / rs[:, None]
    cs = np.abs(Js).max(axis=0)
    cs[cs == 0] = 1.0
    Js = Js / cs[None, :]
    try:
        if np.linalg.cond(Js) > SINGULAR_COND:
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
    ev = np.linalg.eigvals(model.rhs_jacobian(x, p))
    noise = 1e3 * np.finfo(float).eps * float(np.abs(ev).max())  # STABILITY_NOISE
    margin = float(np.max(ev.real + STABILITY_RTOL * np.abs(ev) + noise))
    max_re = float(ev.real.max())
    return Stability(ev, max_re, margin - max_re, margin < 0)


# -- branch seeds --------------------------------------------------------------------------


def _linear_response(model, p, q0, lay: Layout, clamp_hub: bool):
    """Linearised static response about q0 (balls fixed): (delta, J0, r0)."""
    r0 = model.static_residual(q0, p)
    J0 = model.static_jacobian(q0, p)
    idx = lay.elastic if clamp_hub else lay.non_ball
    delta = np.zeros(lay.n_dof)
    delta[idx] = np.linalg.solve(J0[np.ix_(idx, idx)], -r0[idx])
    return delta, J0, r0


def _wrap(a):
    """Angles reduced to [0, 2 pi) (np.mod can return 2 pi itself for tiny negatives)."""
    w = np.mod(a, 2 * np.pi)
    return np.where(w >= 2 * np.pi, 0.0, w)


def wrap_degrees(a):
    """Angles in degrees reduced to [0, 360)."""
    w = np.mod(a, 360.0)
    return np.where(w >= 360.0, 0.0, w)


def sync_force(model, p, lay: Layout):
    """(u, q_base): u = F_sync / (N_ball m_b R_b Omega^2) direction/size, as the ball
    resultant sum(cos, sin) / N_ball needed to balance, from the model linearised with
    the hub clamped; q_base is that linear state with opposed balls."""
    q0 = np.zeros(lay.n_dof)
    if lay.n_balls >= 2:
        q0[lay.balls] = np.linspace(0, 2 * np.pi, lay.n_balls, endpoint=False)  # zero net ball force
    delta, J0, r0 = _linear_response(model, p, q0, lay, clamp_hub=True)
    r_hub = r0[lay.hub] + J0[np.ix_(lay.hub, lay.elastic)] @ delta[lay.elastic]
    cap = lay.n_balls * _p(model, p, "m_b") * _p(model, p, "R_b") * _p(model, p, "Omega") ** 2
    if not cap > 0:  # at standstill the balls carry no force: nothing to balance with
        return np.array([math.inf, 0.0]), q0 + delta
    return r_hub / cap, q0 + delta


def balanced_seed(model, p, lay: Layout):
    """(q guess or None, gamma): Eq. (26) for two balls."""
    u, q = sync_force(model, p, lay)
    gamma = float(np.hypot(*u))
    if lay.n_balls != 2 or not gamma <= 1:
        return None, gamma
    alpha, half = math.atan2(u[1], u[0]), math.acos(min(1.0, gamma))
    q = q.copy()
    q[lay.balls] = _wrap(np.array([alpha + half, alpha - half]))
    q[lay.hub] = 0.0
    return q, gamma


def _hub_response(model, p, lay: Layout):
    """v(theta), w(theta) of the linearised rotor with all balls at theta (merged)."""
    q0 = np.zeros(lay.n_dof)
    if lay.n_balls >= 2:
        q0[lay.balls] = np.linspace(0, 2 * np.pi, lay.n_balls, endpoint=False)
    delta, J0, r0 = _linear_response(model, p, q0, lay, clamp_hub=False)
    idx = lay.non_ball
    Kinv_hub = np.linalg.solve(J0[np.ix_(idx, idx)], np.eye(len(idx))[:, :2])  # columns: unit hub forces
    force = lay.n_balls * _p(model, p, "m_b") * _p(model, p, "R_b") * _p(model, p, "Omega") ** 2

    def state(theta):
        q = q0.copy()
        q[idx] = delta[idx] + Kinv_hub @ (force * np.array([math.cos(theta), math.sin(theta)]))
        q[lay.balls] = theta
        return q

    return state, delta


def merged_seeds(model, p, lay: Layout) -> list[np.ndarray]:
    if lay.n_balls < 1:
        return []
    state, _ = _hub_response(model, p, lay)
    g = lambda th: (lambda q: math.sin(th) * q[0] - math.cos(th) * q[1])(state(th))
    grid = np.linspace(0, 2 * np.pi, 721)
    vals = np.array([g(t) for t in grid])
    seeds = []
    for a, b, ga, gb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
        if ga == 0 or ga * gb < 0:
            seeds.append(state(brentq(g, a, b, xtol=1e-14)))
    return seeds


def opposed_seed(model, p, lay: Layout) -> np.ndarray | None:
    if lay.n_balls != 2:
        return None
    _, delta = _hub_response(model, p, lay)
    phi0 = math.atan2(delta[1], delta[0])
    q = delta.copy()
    q[lay.balls] = _wrap(np.array([phi0, phi0 + np.pi]))
    return q


# -- classification and deduplication -------------------------------------------------------------


def classify(q, lay: Layout, hub_tol: float = 1e-9) -> str:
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


def _finish(model, p, branch, q_guess, lay, gamma=None, note="") -> Equilibrium:
    res = newton(model, p, q_guess)
    q = res.q.copy()
    if lay.n_balls:
        q[lay.balls] = _wrap(q[lay.balls])
    res.q = q
    eq = Equilibrium(branch, q, res, True, gamma, note)
    if res.converged:
        eq.stability = stability(model, p, q)
    return eq


def equilibria(model, p, branch: str = "balanced", grid: int = 8) -> list[Equilibrium]:
    """The fixed points of ``branch`` ("none", "balanced", "merged", "opposed" or "all")."""
    lay = Layout.of(model)
    if lay.n_balls == 0:
        return [_finish(model, p, "none", np.zeros(lay.n_dof), lay)]
    if branch == "none":
        raise ValueError("branch 'none' needs a model without balls")
    if branch == "balanced":
        return [balanced(model, p, lay)]
    if branch == "merged":
        return _dedupe([_finish(model, p, "merged", s, lay) for s in merged_seeds(model, p, lay)], lay)
    if branch == "opposed":
        s = opposed_seed(model, p, lay)
        if s is None:
            return [Equilibrium("opposed", None, None, False, note="needs exactly two balls")]
        return [_finish(model, p, "opposed", s, lay)]
    if branch == "all":
        return all_equilibria(model, p, lay, grid)
    raise ValueError(f"unknown branch {branch!r}")


def balanced(model, p, lay: Layout) -> Equilibrium:
    seed, gamma = balanced_seed(model, p, lay)
    if lay.n_balls != 2:
        return Equilibrium("balanced", None, None, False, gamma,
                           "balanced states form a continuum for 3+ balls" if lay.n_balls > 2 else
                           "one ball balances only when gamma = 1")
    if seed is None:
        return Equilibrium("balanced", None, None, False, gamma,
                           f"no balanced equilibrium: gamma = |F_sync| / (2 m_b R_b Omega^2) = {gamma:.4g} > 1")
    if gamma < CONTINUUM_GAMMA:
        seed[lay.balls] = [np.pi / 2, 3 * np.pi / 2]
        eq = _finish_fixed_balls(model, p, seed, lay)
        eq.gamma = gamma
        eq.note = "continuum: with no imbalance every opposed ball pair is a balanced equilibrium"
        return eq
    return _finish(model, p, "balanced", seed, lay, gamma)


def _finish_fixed_balls(model, p, seed, lay) -> Equilibrium:
    """Newton on the non-ball coordinates with the balls held (the degenerate balanced case)."""
    idx = lay.non_ball

    class Reduced:
        parameter_names = model.parameter_names

        @staticmethod
        def static_residual(z, p):
            q = seed.copy()
            q[idx] = z
            return model.static_residual(q, p)[idx]

        @staticmethod
        def static_jacobian(z, p):
            q = seed.copy()
            q[idx] = z
            return model.static_jacobian(q, p)[np.ix_(idx, idx)]

    res = newton(Reduced, p, seed[idx])
    q = seed.copy()
    q[idx] = res.q
    full = model.static_residual(q, p)
    res = NewtonResult(q, res.converged and float(np.abs(full).max()) <= max(1e-9, 10 * res.residual_raw),
                       res.residual, float(np.abs(full).max()), res.iterations, res.message)
    eq = Equilibrium("balanced", q, res, True)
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


def all_equilibria(model, p, lay: Layout, grid: int = 8) -> list[Equilibrium]:
    seeds = []
    found: list[Equilibrium] = []
    b, gamma = balanced_seed(model, p, lay)
    if b is not None and gamma >= CONTINUUM_GAMMA:
        seeds.append(b)
    elif b is not None and lay.n_balls == 2:  # the degenerate continuum: reported once, as balanced() does
        found.append(balanced(model, p, lay))
    seeds += merged_seeds(model, p, lay)
    o = opposed_seed(model, p, lay)
    if o is not None:
        seeds.append(o)
    state, _ = _hub_response(model, p, lay)
    angles = np.linspace(0, 2 * np.pi, grid, endpoint=False)
    if lay.n_balls == 2:
        for a in angles:
            for c in angles:
                if c <= a:
                    continue
                q = state(0.0)
                q[lay.hub] = 0.0
                q[lay.balls] = [a, c]
                seeds.append(q)
    failures = []
    for s in seeds:
        e = _finish(model, p, "?", s, lay, gamma)
        if not e.converged:
            failures.append(e)
            continue
        if any(_same(e.q, f.q, lay) for f in found):
            continue
        e.branch = classify(e.q, lay)
        found.append(e)
    if not found and failures:  # nothing converged: report the best failure, never an empty success
        best = min(failures, key=lambda e: e.newton.residual)
        best.branch = "none found"
        return [best]
    order = {"balanced": 0, "merged": 1, "opposed": 2, "other": 3}
    found.sort(key=lambda e: (order.get(e.branch, 9), tuple(np.round(e.q[lay.balls], 6))))
    return found
