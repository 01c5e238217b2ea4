"""Time integration inside compiled code: SUNDIALS CVODES through CasADi.

The phase's ODE is the model's compiled right-hand side, called by CasADi as an ``external``
of the generated library (or, without a library, the serialized function in CasADi's virtual
machine); its Jacobian is the compiled ``rhs_jacobian``, given to CasADi as the custom
Jacobian of the right-hand side (so CVODES's Newton matrices come from the generated code,
not from AD or finite differences).  The whole phase, stepping and dense output on the grid,
runs in one call into CasADi: no Python between steps.

Error control is that of ``simulate.integrate_phase`` (LSODA): relative tolerance ``rtol`` and
absolute tolerance ``rtol * state_scale`` per state.  CasADi's CVODES takes one scalar
absolute tolerance, so the integrator works on the scaled state z = x / scale (scale =
``tolerances.state_scale``); CVODES's weights 1 / (rtol |z_i| + atol) are then exactly LSODA's
1 / (rtol |x_i| + rtol scale_i) divided by scale_i.

IDAS (``integrate_phase_idas``) works on the residual form E(q, q_d, q_dd) = 0, whose Jacobian
blocks (dE/dq, dE/dq_d, M) are block-arrow: each blade couples to the hub only.  The compiled
library exports ``jac_dynamic_residual`` (and ``jac_rhs``) with those blocks' sparsity, so the
Newton matrices CasADi forms from the external are sparse and CSparse factors them without
fill (leaves first, hub last).  Measured (BENCHMARKS.md, steps): before that export CasADi took
the external's Jacobian pattern as dense, and IDAS's step cost grew with exponent 1.58.

State order: that of the phase's model (``CompiledModel.coordinates``), x = [q; q_d].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import IntegrationError
from .tolerances import phase_grid, state_scale

#: CVODES settings, chosen by measurement on the Table 3 phases (bench.py, ``table3_integrators``):
#: BDF capped at order 3 with Newton iterations on the compiled Jacobian.  The blades' second and
#: third modes (1.4 and 3.7 kHz, damping ratios 0.04 and 0.1 at 15000 rpm) sit about 84 degrees
#: from the negative real axis: BDF orders 4 and 5 (stable only within 73 and 52 degrees) reject
#: steps there, Adams (orders up to 12) is held to small steps by its bounded stability region.
#: On the 1.5 s after the first loss (rtol 1e-6): BDF-3 (86 degrees) 34800 f and 1841 Jacobians,
#: Adams 33066 f and 3571 Jacobians (25% more time), uncapped BDF 46920 f and 3536 (47% more).
#: The Newton systems are solved by LAPACK's dense LU (CasADi's default sparse QR cost as much
#: as the model itself).
DEFAULT_OPTIONS = {
    "linear_multistep_method": "bdf",
    "max_order": 3,
    "nonlinear_solver_iteration": "newton",
    "linear_solver": "lapacklu",
    "max_num_steps": 10_000_000,
}


@dataclass
class Stats:
    """Counters of one phase (from CVODES), and the wall time spent inside the integrator call."""

    n_rhs: int = 0
    n_jac: int = 0
    n_steps: int = 0
    n_lin_setups: int = 0
    seconds_inside: float = 0.0
    seconds_build: float = 0.0
    raw: dict = field(default_factory=dict)


def _functions(model, p):
    """(f, J) as casadi Functions of x alone (p folded in as a constant), f with J as its Jacobian."""
    import casadi as ca

    ext_f, ext_j = model.casadi_function("rhs"), model.casadi_function("rhs_jacobian")
    n = model.n_state
    pv = ca.DM(np.asarray(p, dtype=float))
    X, O = ca.MX.sym("x", n), ca.MX.sym("out_xdot", n)
    jac = ca.Function("jac_phase_rhs", [X, O], [ext_j(X, pv)], ["x", "out_xdot"], ["jac_xdot_x"])
    f = ca.Function("phase_rhs", [X], [ext_f(X, pv)], ["x"], ["xdot"],
                    {"custom_jacobian": jac, "jac_penalty": 0})
    return f


def integrator(model, p, t0: float, grid, rtol: float = 1e-8, options: dict | None = None):
    """A CasADi CVODES integrator of one phase on ``grid`` (absolute times, increasing, > t0)
    for the scaled state z = x / scale; returns (integrator, scale)."""
    import casadi as ca

    scale = state_scale(model.coordinates)
    f = _functions(model, p)
    Z = ca.MX.sym("z", model.n_state)
    s = ca.DM(scale)
    dae = {"x": Z, "ode": f(Z * s) / s}
    opts = dict(DEFAULT_OPTIONS, reltol=rtol, abstol=rtol, **(options or {}))
    return ca.integrator("phase", "cvodes", dae, float(t0), [float(t) for t in grid], opts), scale


def integrate_phase(model, p, x0, t0, t1, dt, rtol=1e-8, options=None, progress=None):
    """Integrate one phase on the grid t0, t0 + dt, ..., t1 (t1 included), as
    ``simulate.integrate_phase``; returns (t, x (len(t), 2N), n_rhs, n_jac, Stats)."""
    t = phase_grid(t0, t1, dt)
    tb = time.perf_counter()
    I, scale = integrator(model, p, t0, t[1:], rtol, options)
    stats = Stats(seconds_build=time.perf_counter() - tb)
    ti = time.perf_counter()
    try:
        z = np.array(I(x0=np.asarray(x0, dtype=float) / scale)["xf"])
    except RuntimeError as e:
        raise IntegrationError(f"CVODES failed in [{t0:.6g}, {t1:.6g}] s: {str(e).splitlines()[-1][:200]}", t_reached=t0) from None
    stats.seconds_inside = time.perf_counter() - ti
    x = np.vstack([np.asarray(x0, dtype=float)[None, :], (z * scale[:, None]).T])
    if not np.all(np.isfinite(x)):
        raise IntegrationError(f"CVODES gave a non-finite state in [{t0:.6g}, {t1:.6g}] s", t_reached=t0)
    raw = I.stats()
    stats.raw = {k: v for k, v in raw.items() if isinstance(v, (int, float))}
    stats.n_rhs = int(raw.get("nfevals", 0))
    stats.n_jac = int(raw.get("njevals", 0)) if "njevals" in raw else int(raw.get("nlinsetups", 0))
    stats.n_steps = int(raw.get("nsteps", 0))
    stats.n_lin_setups = int(raw.get("nlinsetups", 0))
    if progress is not None:
        progress(t1 - t0)
    return t, x, stats.n_rhs, stats.n_jac, stats


def outputs_on_grid(model, p, xs) -> tuple[np.ndarray, np.ndarray]:
    """(bearing load (len(xs), 1), blade tips (len(xs), present blades)) in one call of the compiled
    ``outputs`` mapped over the grid (no Python per point); the shapes of ``simulate.Phase``."""
    import casadi as ca

    xs = np.asarray(xs, dtype=float)
    fn = model.casadi_function("outputs").map(len(xs))
    load, tips = fn(ca.DM(xs.T), ca.DM(np.asarray(p, dtype=float)))
    return np.array(load, dtype=float).reshape(-1, 1), np.array(tips, dtype=float).T.reshape(len(xs), -1)


# -- IDAS on the residual form: Newton matrices that keep the block-arrow structure -------------------

#: IDAS settings: variable-order BDF on the semi-explicit index-1 DAE q' = qd, qd' = a,
#: 0 = E(q, qd, a); the accelerations a are algebraic (left out of the error test), the Newton
#: systems are solved by CSparse's sparse LU.  The values of [dE/dq, dE/dqd, M] are the compiled
#: sparse ones, but CasADi takes the Jacobian *pattern* of an external function as dense unless
#: the library exports jac_<name> (measured: IDAS's jac_alg_x is 80 x 160 with every entry
#: present at 16 blades x 5 modes), so the factorisation is not yet the O(N_b) one the
#: arrowhead allows (a standalone CSparse LU of the leaves-first pattern at 64 blades x 5 modes
#: takes 0.16 ms, the dense-pattern one 27-31 ms).
IDAS_OPTIONS = {
    "max_order": 3,  # as DEFAULT_OPTIONS (measured on the 0.2 s transient: 0.24 s against 0.29 s at order 5)
    "linear_solver": "csparse",
    "suppress_algebraic": True,
    "max_num_steps": 10_000_000,
}


def _residual_function(model, p):
    """E(q, qd, qdd) as a casadi Function with p folded in, whose Jacobian is the compiled one:
    (residual_jacobian's dE/dq, dE/dqd and mass_matrix's M = dE/dqdd), sparse."""
    import casadi as ca

    n = model.n_dof
    pv = ca.DM(np.asarray(p, dtype=float))
    E, RJ, M = (model.casadi_function(k) for k in ("dynamic_residual", "residual_jacobian", "mass_matrix"))
    Q, QD, A, O = (ca.MX.sym(k, n) for k in ("q", "qd", "qdd", "out_E"))
    dq, dqd = RJ(Q, QD, A, pv)
    jac = ca.Function("jac_phase_E", [Q, QD, A, O], [dq, dqd, M(Q, pv)], ["q", "qd", "qdd", "out_E"],
                      ["jac_E_q", "jac_E_qd", "jac_E_qdd"])
    return ca.Function("phase_E", [Q, QD, A], [E(Q, QD, A, pv)], ["q", "qd", "qdd"], ["E"],
                       {"custom_jacobian": jac, "jac_penalty": 0})


def idas_integrator(model, p, t0: float, grid, rtol: float = 1e-8, options: dict | None = None):
    """A CasADi IDAS integrator of one phase on ``grid`` (absolute times > t0): differential state
    x = [q; qd] (2N), algebraic state a = qdd (N)."""
    import casadi as ca

    n = model.n_dof
    P = leaves_first(model.coordinates)
    Pinv = np.argsort(P)
    E = _residual_function(model, p)
    # the integrator's unknowns in the order "leaves first, hub last", y = [q[P]; qd[P]], z = a[P]
    Y, Z = ca.MX.sym("y", 2 * n), ca.MX.sym("z", n)
    q, qd, a = Y[:n][list(Pinv)], Y[n:][list(Pinv)], Z[list(Pinv)]
    dae = {"x": Y, "z": Z, "ode": ca.vertcat(Y[n:], Z), "alg": E(q, qd, a)[list(P)]}
    scale = state_scale(model.coordinates)
    sq = scale[:n][P]
    atol = np.concatenate([rtol * sq, rtol * 1e3 * sq, rtol * 1e6 * sq])  # rates ~ 1000 x, accelerations ~ 10^6 x
    opts = dict(IDAS_OPTIONS, reltol=rtol, abstolv=list(map(float, atol)), **(options or {}))
    return ca.integrator("phase_idas", "idas", dae, float(t0), [float(t) for t in grid], opts), P


def leaves_first(coordinates) -> np.ndarray:
    """A permutation of q putting the blades' and balls' coordinates first and the hub's (v_h, w_h,
    phi) last: eliminating the leaves first keeps an arrowhead's LU factors free of fill."""
    hub = [i for i, c in enumerate(coordinates) if c in ("v_h", "w_h", "phi")]
    return np.array([i for i in range(len(coordinates)) if i not in hub] + hub)


def integrate_phase_idas(model, p, x0, t0, t1, dt, rtol=1e-8, options=None, progress=None):
    """As ``integrate_phase`` (same grid, tolerances and return values), with IDAS on the residual
    form and sparse Newton solves."""
    t = phase_grid(t0, t1, dt)
    x0 = np.asarray(x0, dtype=float)
    tb = time.perf_counter()
    I, P = idas_integrator(model, p, t0, t[1:], rtol, options)
    n = model.n_dof
    a0 = np.asarray(model.rhs(x0, p))[n:]  # consistent accelerations: M a0 = F
    stats = Stats(seconds_build=time.perf_counter() - tb)
    ti = time.perf_counter()
    try:
        yf = np.array(I(x0=np.concatenate([x0[:n][P], x0[n:][P]]), z0=a0[P])["xf"])
        xf = np.empty_like(yf)
        xf[np.concatenate([P, n + P])] = yf
    except RuntimeError as e:
        raise IntegrationError(f"IDAS failed in [{t0:.6g}, {t1:.6g}] s: {str(e).splitlines()[-1][:200]}", t_reached=t0) from None
    stats.seconds_inside = time.perf_counter() - ti
    x = np.vstack([x0[None, :], xf.T])
    if not np.all(np.isfinite(x)):
        raise IntegrationError(f"IDAS gave a non-finite state in [{t0:.6g}, {t1:.6g}] s", t_reached=t0)
    raw = I.stats()
    stats.raw = {k: v for k, v in raw.items() if isinstance(v, (int, float))}
    stats.n_rhs = int(raw.get("nrevals", raw.get("n_call_daeF", 0)))
    stats.n_jac = int(raw.get("n_call_jacF", raw.get("nlinsetups", 0)))
    stats.n_steps = int(raw.get("nsteps", 0))
    stats.n_lin_setups = int(raw.get("nlinsetups", 0))
    if progress is not None:
        progress(t1 - t0)
    return t, x, stats.n_rhs, stats.n_jac, stats
