"""Long-time dynamics of an autonomous system x' = f(x): periodic orbits, Floquet
multipliers, Lyapunov exponents and the classification of the motion.

Generic on purpose: a ``VectorField`` is f, its Jacobian and the indices of the
components that are angles (defined modulo 2 pi), so the same code runs on the rotor
(compiled ``rhs`` / ``rhs_jacobian``, see ``region2``) and on the test systems whose
answers are known (van der Pol, Lorenz).

- ``flow`` integrates x and, optionally, tangent vectors V (V' = J(x) V, the
  variational equations) with LSODA; the iteration matrix of the augmented system is
  block diagonal, passed to LSODA as a banded Jacobian, so the cost grows linearly
  with the number of tangent vectors.
- ``shoot`` solves for a periodic orbit by (multiple) shooting: unknowns the segment
  start points and the period T, a phase condition, Newton with a backtracking line
  search on the scaled residual.  The monodromy matrix is the product of the segments'
  state-transition matrices from the variational equations, never finite differences
  of trajectories.  Angles may advance by whole turns over a period ("winding").
- ``shoot_in_parameter`` (two components pinned, the parameter free: the start of a
  branch at a Hopf point) and ``shoot_arclength`` (secant pseudo-arclength) follow
  orbits through a family x' = f(x; mu) on the same Newton core.
- ``lyapunov`` estimates the largest Lyapunov exponent (Benettin: one tangent vector,
  renormalised at fixed intervals; the exponent is the regression slope of the
  accumulated log-growth, which removes the bounded transient).
- ``classify`` names the motion of a trajectory from its Poincare section and the
  exponent: "fixed point", "periodic", "quasi-periodic" or "chaotic".

Units are the system's own; the rotor uses SI (s, m, rad).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import odeint

from .errors import IntegrationError, NumericalError

TWO_PI = 2.0 * math.pi


class ShootingError(NumericalError):
    """Shooting did not converge; ``residual`` is the last scaled residual."""


@dataclass(frozen=True)
class VectorField:
    """x' = f(x) with Jacobian ``jac`` (n x n); ``angles`` index components taken modulo 2 pi.

    ``scale`` (n,) is the characteristic magnitude of each component: absolute
    tolerances, the norms of residuals and tangent vectors are taken in x / scale.
    """

    f: Callable[[np.ndarray], np.ndarray]
    jac: Callable[[np.ndarray], np.ndarray]
    n: int
    angles: tuple[int, ...] = ()
    scale: np.ndarray | None = None
    #: (model, p) when f and jac are exactly ``model.rhs(., p)`` and ``model.rhs_jacobian(., p)`` of a
    #: compiled model: shooting then integrates in C (``direct.py``'s CVODES with sensitivities)
    compiled: tuple | None = None

    @property
    def scales(self) -> np.ndarray:
        return np.ones(self.n) if self.scale is None else np.asarray(self.scale, float)


def _banded(J: np.ndarray, blocks: int) -> np.ndarray:
    """LSODA's banded storage (ml = mu = n - 1) of block-diagonal blocks of J."""
    n = J.shape[0]
    ab = np.zeros((2 * n - 1, n * blocks))
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for b in range(blocks):
        ab[n - 1 + i - j, b * n + j] = J
    return ab


#: CVODES settings of ``flow(method="direct")``: BDF up to order 5.  Shooting runs at rtol 1e-10, where
#: the steps are small enough for BDF-5's stability wedge; capped at order 3 (the transients' setting)
#: the end states of a 16 ms segment were 1e-7 (scaled) from LSODA's and Newton stalled at that level.
FLOW_OPTIONS = {"max_order": 5}


#: How shooting integrates ("lsoda" or "direct").  Measured 2026-12-16, the whole 7500 rpm orbit (2
#: segments, 52 tangents, rtol 1e-10): LSODA's augmented system 3.06 s, CVODES in C with BDF-5
#: sensitivities 1.04 s before the multipliers' run with the tangents in the error test, 1.60-1.92 s
#: with it (4.3 s until the driver solved the Newton systems itself: Debian's SUNDIALS is built without
#: optimisation).  LSODA stays the default: without that run CVODES gave the 1 and 2 degree orbits
#: next to the Hopf point a spurious multiplier pair (130, 279; LSODA 0.99989, 0.99959), and with it
#: its trivial multiplier is still the less accurate (4e-7 against 4e-8 on the stable orbit).
SHOOTING_METHOD = "lsoda"
#: How a plain flow (no tangents: settling, orbit points, basins) integrates where it can: CVODES in C,
#: at the same tolerances as LSODA and measured faster (BENCHMARKS.md, region2).
FLOW_METHOD = "direct"


def method_for(vf: VectorField, wanted: str | None = None) -> str:
    """``wanted`` (default ``SHOOTING_METHOD``) where it can run: "direct" (CVODES in C, ``direct.py``)
    needs ``vf`` to be a compiled model's field and SUNDIALS here; else "lsoda"."""
    if (wanted or SHOOTING_METHOD) != "direct" or vf.compiled is None or \
            not hasattr(vf.compiled[0].functions["rhs"], "addresses"):
        return "lsoda"
    from . import direct

    return "direct" if direct.available() else "lsoda"


def flow(vf: VectorField, x0, t, tangents=None, rtol: float = 1e-9, atol=None, method: str | None = None,
         tangents_in_error_test: bool = False):
    """Integrate over the grid ``t`` (t[0] is the start).

    Returns (x (len(t), n), V (n, k) at t[-1] or None).  ``tangents`` (n, k) are the
    initial tangent vectors, each of the state's magnitudes (``diag(scale)`` gives the
    state-transition matrix times diag(scale)).  ``method``: None (``FLOW_METHOD`` without tangents
    where it can run, ``method_for``; with tangents, shooting's ``SHOOTING_METHOD``), "lsoda" (scipy; the tangents as an
    augmented system, in the error test) or "direct" (``method_for``: CVODES in C, BDF up to
    order 5, the tangents as forward sensitivities left out of the error test, so that x is the
    same with or without them, unless ``tangents_in_error_test``; the same tolerances).  Out of the
    error test the tangents can be wrong, not only inexact: BDF-5 on steps chosen for x is unstable
    for them in lightly damped modes that x does not excite (``shoot`` therefore takes the multipliers
    from a run with them in it).
    """
    if method is None:
        method = method_for(vf, FLOW_METHOD if tangents is None else SHOOTING_METHOD)
    if method not in ("lsoda", "direct") or (method == "direct" and vf.compiled is None):
        raise ValueError(f"flow: method must be 'lsoda', or 'direct' on a compiled model's field, not {method!r}")
    x0 = np.asarray(x0, float)
    n = vf.n
    sc = vf.scales
    atol = rtol * sc if atol is None else atol
    if method == "direct":
        from . import direct

        model, p = vf.compiled
        try:
            xs, V, _ = direct.cvodes(model, p, x0, np.asarray(t, float)[1:], float(t[0]), rtol,
                                     np.broadcast_to(np.asarray(atol, float), (n,)), FLOW_OPTIONS, tangents=tangents,
                                     tangents_in_error_test=tangents_in_error_test)
        except IntegrationError as e:
            raise FloatingPointError(f"integration failed: {e}") from None
        return np.vstack([x0[None, :], xs]), V
    if tangents is None:
        xs, info = odeint(lambda x, _t: vf.f(x), x0, t, Dfun=lambda x, _t: vf.jac(x), rtol=rtol, atol=atol,
                          full_output=True, mxstep=10_000_000)
        _check(info, xs)
        return xs, None
    V0 = np.asarray(tangents, float).reshape(n, -1)
    k = V0.shape[1]
    cache = {}

    def jac_at(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = vf.jac(x)
        return cache[key]

    def rhs(y, _t):
        x = y[:n]
        J = jac_at(x)
        return np.concatenate([vf.f(x), (J @ y[n:].reshape(k, n).T).T.ravel()])

    # tangent columns follow the state, one after another; each is expected in the
    # state's own magnitudes (pass tangents scaled accordingly), so it shares its atol
    atol_aug = np.concatenate([atol, np.tile(atol, k)]) if np.ndim(atol) else atol
    y0 = np.concatenate([x0, V0.T.ravel()])
    ys, info = odeint(rhs, y0, t, Dfun=lambda y, _t: _banded(jac_at(y[:n]), k + 1), ml=n - 1, mu=n - 1,
                      rtol=rtol, atol=atol_aug, full_output=True, mxstep=10_000_000)
    _check(info, ys)
    return ys[:, :n], ys[-1, n:].reshape(k, n).T


def _check(info, ys):
    if info.get("message", "") != "Integration successful." or not np.all(np.isfinite(ys)):
        raise FloatingPointError(f"integration failed: {info.get('message', 'non-finite state')}")


# -- periodic orbits -------------------------------------------------------------------------------


@dataclass(frozen=True)
class PeriodicOrbit:
    """A converged periodic orbit: x(T) = x(0) + 2 pi ``winding`` on the angle components.

    ``points`` (segments, n) are the multiple-shooting nodes (the first is x(0));
    ``multipliers`` the Floquet multipliers (eigenvalues of ``monodromy``), sorted by
    decreasing modulus; ``trivial_error`` = min |mu - 1|, the check of the trivial one.
    """

    x0: np.ndarray
    period: float
    winding: tuple[int, ...]
    points: np.ndarray
    monodromy: np.ndarray
    multipliers: np.ndarray
    residual: float
    iterations: int
    segments: int

    @property
    def trivial_error(self) -> float:
        return float(np.min(np.abs(self.multipliers - 1.0)))

    @property
    def nontrivial(self) -> np.ndarray:
        """The multipliers without the trivial one."""
        k = int(np.argmin(np.abs(self.multipliers - 1.0)))
        return np.delete(self.multipliers, k)

    @property
    def nearest_one(self) -> complex:
        """The nontrivial multiplier nearest 1 (it reaches 1 at a fold of orbits)."""
        rest = self.nontrivial
        return complex(rest[int(np.argmin(np.abs(rest - 1.0)))])

    def stable(self, tol: float = 1e-6) -> bool:
        return bool(np.all(np.abs(self.nontrivial) < 1.0 - tol))


def _shift(vf: VectorField, winding) -> np.ndarray:
    s = np.zeros(vf.n)
    for i, w in zip(vf.angles, winding):
        s[i] = TWO_PI * w
    return s


def winding_of(vf: VectorField, x_start, x_end) -> tuple[int, ...]:
    """Whole turns each angle made between two states."""
    return tuple(int(round((x_end[i] - x_start[i]) / TWO_PI)) for i in vf.angles)


@dataclass(frozen=True)
class Condition:
    """One scalar equation on the first node: ``row`` . (x_0 / scale) = ``value(mu)``."""

    row: np.ndarray
    value: Callable[[float], float]


def _newton(family: Callable[[float], VectorField], X, T: float, mu: float, conditions: list[Condition],
            free_mu: bool, winding, tol: float, max_iter: int, rtol: float, d_mu: float, log, arc=None,
            method: str | None = None):
    """Damped Newton on the multiple-shooting equations (see ``shoot``); returns (X, T, mu, M, res, it).

    ``arc`` = (tau, z_pred) adds the pseudo-arclength equation tau . (z - z_pred) = 0 on
    z = [X / scale (flattened), T, mu] (needs ``free_mu``).

    Unknowns, scaled: the nodes X / scale, T, and mu when ``free_mu``.  The segment
    Jacobians are state-transition matrices from the variational equations; only the
    single direction d x / d mu is a central difference (step ``d_mu``).
    """
    vf = family(mu)
    n, m = vf.n, X.shape[0]
    sc = vf.scales
    shift = _shift(vf, winding)
    N = m * n + 1 + int(free_mu)

    how = method_for(vf, method)

    def evaluate(X, T, mu, with_jacobian):
        f = family(mu)
        ends, Ms = [], []
        for i in range(m):
            if with_jacobian:
                xs, V = flow(f, X[i], np.array([0.0, T / m]), np.diag(sc), rtol=rtol, method=how)
                Ms.append(V / sc[None, :])  # the state-transition matrix of segment i
            else:
                xs = flow(f, X[i], np.array([0.0, T / m]), rtol=rtol, method=how)[0]
            ends.append(xs[-1])
        nxt = np.vstack([X[1:], X[:1] + shift])
        r = np.concatenate([((np.array(ends) - nxt) / sc).ravel(),
                            [c.row @ (X[0] / sc) - c.value(mu) for c in conditions]])
        if arc is not None:
            r = np.append(r, arc[0] @ (np.concatenate([(X / sc).ravel(), [T, mu]]) - arc[1]))
        return r, np.array(ends), Ms, f

    r, ends, Ms, f = evaluate(X, T, mu, True)
    it = 0
    while True:
        res = float(np.max(np.abs(r)))
        if res < tol:
            break
        if it >= max_iter:
            raise ShootingError(f"shooting did not converge in {max_iter} iterations (scaled residual {res:.3g})",
                                residual=res)
        it += 1
        A = np.zeros((len(r), N))
        for i in range(m):
            rows = slice(i * n, (i + 1) * n)
            A[rows, i * n:(i + 1) * n] = Ms[i] * sc[None, :] / sc[:, None]  # D^-1 M D
            j = (i + 1) % m
            A[rows, j * n:(j + 1) * n] -= np.eye(n)
            A[rows, m * n] = f.f(ends[i]) / sc / m
            if free_mu:
                ep = flow(family(mu + d_mu), X[i], np.array([0.0, T / m]), rtol=rtol, method=how)[0][-1]
                em = flow(family(mu - d_mu), X[i], np.array([0.0, T / m]), rtol=rtol, method=how)[0][-1]
                A[rows, -1] = (ep - em) / (2 * d_mu) / sc
        for k, c in enumerate(conditions):
            A[m * n + k, :n] = c.row
            if free_mu:
                A[m * n + k, -1] = -(c.value(mu + d_mu) - c.value(mu - d_mu)) / (2 * d_mu)
        if arc is not None:
            A[-1] = arc[0]
        d = np.linalg.lstsq(A, -r, rcond=None)[0]
        step = 1.0
        while True:
            Xn = X + step * d[:m * n].reshape(m, n) * sc[None, :]
            Tn = T + step * d[m * n]
            mun = mu + step * d[-1] if free_mu else mu
            try:
                if Tn <= 0:
                    raise FloatingPointError
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # a trial step may leave the flow's domain
                    rn = evaluate(Xn, Tn, mun, False)[0]
                if np.max(np.abs(rn)) < (1 - 1e-4 * step) * res or step < 1 / 64:
                    break
            except FloatingPointError:
                if step < 1 / 64:
                    raise ShootingError(f"shooting left the region where the flow is defined (scaled residual {res:.3g})",
                                        residual=res)
            step /= 2
        X, T, mu = Xn, Tn, mun
        r, ends, Ms, f = evaluate(X, T, mu, True)
        if log is not None:
            log(it, float(np.max(np.abs(r))), step, T, mu)
    if how == "direct":
        # Newton's steps need the tangents only roughly; the multipliers take them under the error test
        # (out of it, orbits near the Hopf point got a spurious multiplier pair of 130; flow())
        Ms = [flow(f, X[i], np.array([0.0, T / m]), np.diag(sc), rtol=rtol, method=how,
                   tangents_in_error_test=True)[1] / sc[None, :] for i in range(m)]
    M = np.eye(n)
    for Mi in Ms:
        M = Mi @ M
    return X, T, mu, M, res, it


def _orbit(X, T, winding, M, res, it) -> PeriodicOrbit:
    mult = np.linalg.eigvals(M)
    mult = mult[np.argsort(-np.abs(mult))]
    return PeriodicOrbit(X[0].copy(), T, tuple(winding), X.copy(), M, mult, res, it, X.shape[0])


def _nodes(vf: VectorField, x0, period: float, m: int, rtol: float, method: str | None = None) -> np.ndarray:
    """Multiple-shooting nodes from integrating the guess (x0 alone for one segment)."""
    x0 = np.asarray(x0, float)
    if m <= 1:
        return x0[None, :].copy()
    return flow(vf, x0, np.linspace(0.0, period, m + 1), rtol=rtol, method=method_for(vf, method))[0][:m]


def shoot(vf: VectorField, x0, period: float, winding=None, segments: int = 1, tol: float = 1e-9,
          max_iter: int = 30, rtol: float = 1e-10, nodes=None, log=None, method: str | None = None) -> PeriodicOrbit:
    """Newton on the (multiple-)shooting residual from the guess (x0, period).

    Unknowns: ``segments`` start points and T.  Equations: each segment's end equals the
    next start (the last: x(0) + 2 pi winding), and the phase condition
    f(x0_guess) . (x_0 - x0_guess) = 0 (a section through the guess, across the flow).
    ``tol`` bounds the residual in x / scale.  ``nodes`` (segments, n) overrides the
    start points; by default they come from integrating the guess.  Several segments
    keep the Newton matrix well conditioned when the orbit is strongly unstable (each
    segment's transition matrix is moderate where their product is not).
    ``log(iteration, residual, step, period, mu)`` is called after each Newton step.
    ``method``: how the segments are integrated (``method_for``; default ``SHOOTING_METHOD``).
    Raises ``ShootingError`` if Newton does not converge.
    """
    sc = vf.scales
    winding = tuple(winding) if winding is not None else (0,) * len(vf.angles)
    x0 = np.asarray(x0, float)
    X = np.array(nodes, float).reshape(segments, vf.n) if nodes is not None else _nodes(vf, x0, period, segments, rtol, method)
    normal = vf.f(x0) / sc
    phase = Condition(normal, lambda _mu, c=float(normal @ (x0 / sc)): c)
    X, T, _, M, res, it = _newton(lambda _mu: vf, X, float(period), 0.0, [phase], False, winding, tol, max_iter,
                                  rtol, 0.0, log, method=method)
    return _orbit(X, T, winding, M, res, it)


@dataclass(frozen=True)
class OrbitPoint:
    """A periodic orbit of a family x' = f(x; mu) found with mu as an unknown."""

    orbit: PeriodicOrbit
    mu: float


def shoot_in_parameter(family: Callable[[float], VectorField], x0, period: float, mu: float, pinned: dict,
                       tol: float = 1e-9, max_iter: int = 20, rtol: float = 1e-10, d_mu: float | None = None,
                       segments: int = 1, nodes=None, log=None) -> OrbitPoint:
    """Newton for (nodes, T, mu) with two components of x(0) pinned: x0[i] = value(mu).

    ``pinned`` maps two indices to functions of mu (one is the phase condition, e.g. a
    rate = 0, the other sets the amplitude, e.g. an angle = its equilibrium value + a).
    Used to start and follow a branch from a Hopf point, where the amplitude, not the
    parameter, is the good coordinate: a fold in mu is then a regular point.
    ``nodes`` (segments, n) are the start points' guess (default: integrate from x0).
    """
    vf = family(mu)
    sc = vf.scales
    if len(pinned) != 2:
        raise ValueError("pin exactly two components (phase and amplitude)")
    conds = []
    for i, fn in pinned.items():
        row = np.zeros(vf.n)
        row[i] = 1.0
        conds.append(Condition(row, lambda m, fn=fn, s=sc[i]: fn(m) / s))
    X = np.array(nodes, float).reshape(segments, vf.n) if nodes is not None else _nodes(vf, x0, period, segments, rtol)
    winding = (0,) * len(vf.angles)
    h = d_mu if d_mu is not None else 1e-6 * max(1.0, abs(mu))
    X, T, mu, M, res, it = _newton(family, X, float(period), float(mu), conds, True, winding, tol, max_iter,
                                   rtol, h, log)
    return OrbitPoint(_orbit(X, T, winding, M, res, it), mu)


def shoot_arclength(family: Callable[[float], VectorField], nodes, period: float, mu: float, conditions: list[Condition],
                    tangent: np.ndarray, z_pred: np.ndarray, tol: float = 1e-9, max_iter: int = 20,
                    rtol: float = 1e-10, d_mu: float = 1e-6) -> OrbitPoint:
    """A periodic orbit of the family on the pseudo-arclength plane tangent . (z - z_pred) = 0,
    z = [nodes / scale, T, mu]: passes folds in mu and in the orbit's size alike.  One
    ``conditions`` entry is the phase condition."""
    vf = family(mu)
    X = np.array(nodes, float).reshape(-1, vf.n)
    winding = (0,) * len(vf.angles)
    X, T, mu, M, res, it = _newton(family, X, float(period), float(mu), conditions, True, winding, tol, max_iter,
                                   rtol, d_mu, None, arc=(np.asarray(tangent, float), np.asarray(z_pred, float)))
    return OrbitPoint(_orbit(X, T, winding, M, res, it), mu)


def orbit_vector(orbit: PeriodicOrbit, mu: float, scale: np.ndarray) -> np.ndarray:
    """z = [nodes / scale, T, mu]: the point of an orbit branch in the unknowns of ``shoot_arclength``."""
    return np.concatenate([(orbit.points / scale).ravel(), [orbit.period, mu]])


def resample_nodes(vf: VectorField, orbit: PeriodicOrbit, segments: int, rtol: float = 1e-10) -> np.ndarray:
    """The orbit's states at t = i T / segments, each integrated from the node before it."""
    h = orbit.period / orbit.segments
    out = []
    for i in range(segments):
        t = i * orbit.period / segments
        j = min(int(t // h), orbit.segments - 1)
        dt = t - j * h
        out.append(orbit.points[j] if dt <= 0 else flow(vf, orbit.points[j], np.array([0.0, dt]), rtol=rtol)[0][-1])
    return np.array(out)


def orbit_samples(vf: VectorField, orbit: PeriodicOrbit, points: int = 400, rtol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) along one period of ``orbit`` from its segment nodes (no drift across segments)."""
    m = orbit.segments
    per = max(2, points // m)
    ts, xs = [], []
    for i in range(m):
        tt = np.linspace(0.0, orbit.period / m, per + 1)
        x = flow(vf, orbit.points[i], tt, rtol=rtol)[0]
        ts.append(tt[:-1] + i * orbit.period / m)
        xs.append(x[:-1])
    return np.concatenate(ts), np.vstack(xs)


# -- Lyapunov exponent --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Lyapunov:
    """Largest Lyapunov exponent (1/time unit), its regression standard error, and the
    accumulated log-growth ``log_growth`` at the times ``t`` (for plots and checks)."""

    exponent: float
    stderr: float
    t: np.ndarray
    log_growth: np.ndarray
    x_end: np.ndarray


def lyapunov(vf: VectorField, x0, duration: float, interval: float, rtol: float = 1e-8, seed: int = 0) -> Lyapunov:
    """Benettin's method over ``duration`` with renormalisation every ``interval``.

    The tangent vector starts random (fixed ``seed``: reproducible) in scaled coordinates.
    The exponent is the least-squares slope of the log-growth over the second half.
    """
    sc = vf.scales
    rng = np.random.default_rng(seed)
    v = rng.standard_normal(vf.n)
    v /= np.linalg.norm(v)
    x = np.asarray(x0, float)
    steps = max(4, int(math.ceil(duration / interval)))
    ts, growth, acc = [0.0], [0.0], 0.0
    for k in range(steps):
        xs, V = flow(vf, x, np.array([0.0, interval]), (v * sc)[:, None], rtol=rtol)
        x, w = xs[-1], V[:, 0] / sc
        g = float(np.linalg.norm(w))
        if not np.isfinite(g) or g == 0.0:
            raise FloatingPointError("tangent vector vanished or overflowed")
        acc += math.log(g)
        v = w / g
        ts.append((k + 1) * interval)
        growth.append(acc)
    t, y = np.array(ts), np.array(growth)
    half = t >= t[-1] / 2
    A = np.column_stack([t[half], np.ones(half.sum())])
    coef, res, *_ = np.linalg.lstsq(A, y[half], rcond=None)
    dof = max(1, half.sum() - 2)
    sigma2 = float(np.sum((y[half] - A @ coef) ** 2)) / dof
    se = math.sqrt(sigma2 / max(np.sum((t[half] - t[half].mean()) ** 2), 1e-300))
    return Lyapunov(float(coef[0]), se, t, y, x)


# -- Poincare section and classification ---------------------------------------------------------------


def section(t, x, index: int, value: float = 0.0, direction: int = 0, angle: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of x[:, index] through ``value`` (modulo 2 pi if ``angle``), linearly interpolated.

    ``direction`` +1 / -1 keeps only increasing / decreasing crossings (0: both).
    Returns (times, states).
    """
    s = x[:, index] - value
    if angle:
        s = np.floor(s / TWO_PI)  # the turn counter changes at each crossing
        k = np.flatnonzero(np.diff(s) != 0)
        crossing_value = np.maximum(s[k], s[k + 1]) * TWO_PI + value
        frac = (crossing_value - x[k, index]) / (x[k + 1, index] - x[k, index])
        sign = np.sign(s[k + 1] - s[k])
    else:
        k = np.flatnonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)
        frac = -s[k] / (s[k + 1] - s[k])
        sign = np.sign(s[k + 1] - s[k])
    if direction:
        keep = sign == direction
        k, frac = k[keep], frac[keep]
    tc = t[k] + frac * (t[k + 1] - t[k])
    xc = x[k] + frac[:, None] * (x[k + 1] - x[k])
    return tc, xc


def distinct_points(points: np.ndarray, tol: float) -> int:
    """How many clusters of diameter ~tol the points form (greedy, in the given order)."""
    centres: list[np.ndarray] = []
    for p in points:
        if not any(np.max(np.abs(p - c)) < tol for c in centres):
            centres.append(p)
    return len(centres)


@dataclass(frozen=True)
class Motion:
    """The kind of motion and its evidence.

    ``kind``: "fixed point", "periodic", "quasi-periodic", "chaotic", or "unsettled" when
    the run is too short for a verdict.
    ``section_points`` (k, n) are the Poincare points used; ``distinct`` how many
    different points they form at the tolerance; ``return_time`` the mean time between
    crossings; ``lyapunov`` the largest exponent (None for a fixed point).
    """

    kind: str
    distinct: int
    section_points: np.ndarray
    return_time: float
    lyapunov: Lyapunov | None
    speed: float
    reason: str = field(default="")


#: thresholds of ``classify`` (dimensionless)
FIXED_POINT_SPEED = 1e-7     # max |f(x) / scale| over the last part: at rest
CHAOS_EXPONENT = 0.01        # lambda x return time above this (and 3 standard errors): chaotic
SECTION_TOL = 1e-4           # Poincare points closer than this (in x / scale) are the same point
MAX_PERIODIC_POINTS = 16     # a periodic orbit meets the section at most this often per period


DECAY_FACTOR = 0.25  # the state speed's envelope falls by at least this factor over the run: closing in


def speed_decay(vf: VectorField, t, x, windows: int = 8) -> float:
    """exp(slope x duration) of a log-linear fit to the peak state speed in ``windows`` windows:
    about 1 for stationary motion (periodic, torus, chaos), << 1 when closing in on a fixed point."""
    sc = vf.scales
    parts = np.array_split(np.arange(len(t)), windows)
    if min(len(p) for p in parts) < 2:
        return 1.0
    peaks, times = [], []
    for p in parts:
        idx = p[:: max(1, len(p) // 10)]
        peaks.append(max(float(np.max(np.abs(vf.f(x[i]) / sc))) for i in idx))
        times.append(float(t[p].mean()))
    peaks = np.maximum(np.array(peaks), 1e-300)
    slope = np.polyfit(times, np.log(peaks), 1)[0]
    return float(math.exp(slope * (t[-1] - t[0])))


MIN_CLOSING_RETURNS = 6  # section points needed to call a geometric approach


def closing_in(red: np.ndarray) -> tuple[int, float] | None:
    """(lag, factor per return) when the section points approach a cycle of ``lag`` points
    geometrically: the distances |p_(k+lag) - p_k| fall steadily (at least 80 % of the steps
    down, DECAY_FACTOR overall, a log-linear fit with negative slope); None for a torus or chaos,
    whose distances do not fall."""
    for lag in range(1, MAX_PERIODIC_POINTS + 1):
        if len(red) - lag < MIN_CLOSING_RETURNS:
            break
        d = np.maximum(np.max(np.abs(red[lag:] - red[:-lag]), axis=1), 1e-300)
        steps = d[lag:] < d[:-lag]  # compare a point of the cycle with the same point one turn later
        if not len(steps) or steps.mean() < 0.8 or d[-1] / d[0] > DECAY_FACTOR:
            continue
        slope = np.polyfit(np.arange(len(d)), np.log(d), 1)[0]
        if slope < 0:
            return lag, float(math.exp(slope * lag))
    return None


TREND_FACTOR = 0.7  # successive section points' distances fitted to fall by this over the run: unsettled


def section_trend(red: np.ndarray) -> float:
    """exp(slope x count) of a log-linear fit to the distances between successive section
    points: about 1 on a torus or a chaotic attractor, below 1 while the motion still closes in."""
    if len(red) < 2 * MIN_CLOSING_RETURNS:
        return 1.0
    d = np.maximum(np.max(np.abs(np.diff(red, axis=0)), axis=1), 1e-300)
    slope = np.polyfit(np.arange(len(d)), np.log(d), 1)[0]
    return float(math.exp(slope * len(d)))


def classify(vf: VectorField, t, x, section_index: int, section_value: float = 0.0, angle: bool = False,
             lyap: Lyapunov | None = None, direction: int = 0) -> Motion:
    """Classify the settled trajectory (t, x) (transient already discarded).

    In order: a fixed point if the state is at rest at the end, or if it is still closing in
    on one (the envelope of the state speed decays by DECAY_FACTOR over the run, or the
    largest Lyapunov exponent ``lyap`` is clearly negative);
    "unsettled" (no verdict: run longer) with fewer than 3 crossings of the section on
    ``section_index``; periodic with finitely many distinct Poincare points (at most
    MAX_PERIODIC_POINTS), or when the points still close in geometrically on such a cycle
    (``closing_in``: a slowly attracting orbit, not a torus); "unsettled" while the section
    points still drift in without a verdict (``section_trend``); else chaotic when the exponent is clearly positive
    (lambda T_return > CHAOS_EXPONENT and > 3 standard errors), quasi-periodic otherwise.
    """
    sc = vf.scales
    tail = x[len(x) * 3 // 4:]
    speed = float(max(np.max(np.abs(vf.f(xi) / sc)) for xi in tail[:: max(1, len(tail) // 20)]))
    decay = speed_decay(vf, t, x)
    tc, xc = section(t, x, section_index, section_value, direction, angle)
    red = xc / sc
    if angle:
        red = red.copy()
        for i in vf.angles:
            red[:, i] = np.mod(xc[:, i], TWO_PI) / sc[i]
    ret = float(np.mean(np.diff(tc))) if len(tc) > 1 else math.inf
    lam_text = f"lambda = {lyap.exponent:.3g} +- {lyap.stderr:.2g} 1/time" if lyap is not None else "no Lyapunov exponent"
    if speed < FIXED_POINT_SPEED:
        return Motion("fixed point", 0, red, ret, lyap, speed, f"at rest: state speed {speed:.2g} (scaled)")
    if decay < DECAY_FACTOR or (lyap is not None and lyap.exponent < -3 * lyap.stderr and lyap.exponent < 0):
        return Motion("fixed point", 0, red, ret, lyap, speed,
                      f"attracting, still closing in: the state speed fell by {decay:.2g} over the run; {lam_text}")
    if len(tc) < 3:
        return Motion("unsettled", len(tc), red, ret, lyap, speed,
                      f"{len(tc)} section crossings and not at rest ({lam_text}): run longer")
    distinct = distinct_points(red[len(red) // 2:], SECTION_TOL)
    if distinct <= MAX_PERIODIC_POINTS and len(red) // 2 >= 2 * distinct:
        return Motion("periodic", distinct, red, ret, lyap, speed, f"{distinct} distinct section points; {lam_text}")
    closing = closing_in(red)
    if closing is not None:  # a slowly attracting orbit: the run ended before its points met
        lag, ratio = closing
        return Motion("periodic", lag, red, ret, lyap, speed,
                      f"the section points close in on a cycle of {lag} by a factor {ratio:.3g} per return "
                      f"(a slowly attracting orbit); {lam_text}")
    trend = section_trend(red)
    if trend < TREND_FACTOR:  # still drifting in: neither a torus nor chaos can be told yet
        return Motion("unsettled", distinct, red, ret, lyap, speed,
                      f"{distinct} distinct section points, still closing in (their spread fell by {trend:.2g} "
                      f"over the run; {lam_text}): run longer (--settle, --run)")
    if lyap is None:
        return Motion("quasi-periodic", distinct, red, ret, None, speed,
                      f"{distinct} distinct section points; no Lyapunov exponent computed")
    lam = lyap.exponent * ret
    chaotic = lam > CHAOS_EXPONENT and lyap.exponent > 3 * lyap.stderr
    why = f"{distinct} distinct section points; {lam_text} (lambda T_return = {lam:.3g})"
    return Motion("chaotic" if chaotic else "quasi-periodic", distinct, red, ret, lyap, speed, why)
