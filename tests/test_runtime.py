"""Runtime: equilibria, stability, simulation and the command line, against the paper.

The semi-analytic cross-checks of Sec. III (Eqs. 18-33) take K_ss and F_ss only from the
compiled static residual r(q) = K_ss s - F_ss(theta) and its Jacobian at a reference
state (hub, twist and blades at zero, balls opposed at 0 and pi so that the ball force of
Eq. 23b vanishes), never from the runtime's own branch seeds.  Numbers quoted from the
paper are those of the table in ``docs/modelling.md`` (with m_h = 0.0704 kg).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autobal.structure import Structure
from autobal.runtime.engine import analysis
from autobal.runtime.engine import equilibrium as eqm
from autobal.runtime.engine import simulate as sim
from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.sweep import sweep

from conftest import loaded, params

X3 = dict(missing=(3,), n_balls=2)  # the paper's case: blade 3 lost, dual-ball AB, exact form
X3_PAPER = dict(missing=(3,), n_balls=2, form="paper")  # the same, linear Eq. (18) structure
L_BLADE = defaults().get("blades", "length")
TWO_PI = 2 * math.pi


# -- helpers ----------------------------------------------------------------------------------


def _p(model, p, name):
    return float(p[model.parameter_names.index(name)])


def _groups(model):
    """Index lists by coordinate name (not from the runtime's Layout)."""
    c = model.coordinates
    hub = [c.index("v_h"), c.index("w_h")]
    shaft = [c.index("phi")]
    blades = [i for i, n in enumerate(c) if n.startswith("eta_")]
    balls = [i for i, n in enumerate(c) if n.startswith("phi_b")]
    non_ball = [i for i in range(len(c)) if i not in balls]
    return hub, shaft, blades, balls, non_ball


def _circ(a, b):
    d = np.mod(np.asarray(a, float) - np.asarray(b, float), TWO_PI)
    return np.minimum(d, TWO_PI - d)


def _set_distance(a, b) -> float:
    """Largest angular distance (rad) between two equally long sets of angles, best pairing."""
    a, b = list(a), list(b)
    assert len(a) == len(b), (a, b)
    if not a:
        return 0.0
    return min(float(np.max(_circ(a, [b[i] for i in perm]))) for perm in itertools.permutations(range(len(b))))


def _ab_force_scale(model, p) -> float:
    """f_AB,max = 2 m_b R_b Omega^2 (Sec. III.B)."""
    return 2 * _p(model, p, "m_b") * _p(model, p, "R_b") * _p(model, p, "Omega") ** 2


def _eq26(F_sync, f_max):
    """Ball angles of Eq. (26), or None when gamma > 1."""
    gamma = math.hypot(*F_sync) / f_max
    if gamma > 1:
        return None
    ang, half = math.atan2(F_sync[1], F_sync[0]), math.acos(-gamma)
    return [(ang + half) % TWO_PI, (ang - half) % TWO_PI]


def _reference_state(model):
    """Hub, twist and blades at zero; balls opposed at 0 and pi (zero ball force, Eq. 23b)."""
    q = np.zeros(model.n_dof)
    q[_groups(model)[3]] = [0.0, math.pi]
    return q


def semi_analytic(model, p) -> dict:
    """Sec. III.B-D on the paper form, from K_ss and F_ss of Eq. (18) read off the compiled
    residual/Jacobian at the reference state."""
    hub, shaft, blades, balls, nb = _groups(model)
    q = _reference_state(model)
    r = model.static_residual(q, p)
    J = model.static_jacobian(q, p)
    F = -r  # r = K_ss s - F_ss: at s = 0 the residual is -F_ss (F_hat = 0 at balls 0, pi)
    K = J
    # Eq. (18) has K_{H,S} = K_{B,S} = 0 (checked in test_paper_form_has_the_structure_of_eq18):
    # the twist does not enter the hub or blade rows, so Eq. (24a) needs only K_HB K_BB^-1.
    F_sync = F[hub] - K[np.ix_(hub, blades)] @ np.linalg.solve(K[np.ix_(blades, blades)], F[blades])  # Eq. 24a
    f_max = _ab_force_scale(model, p)
    gamma = math.hypot(*F_sync) / f_max  # Eq. 27
    # Eq. (22a)
    q_shaft = np.linalg.solve(K[np.ix_(shaft, shaft)], F[shaft])
    q_blade = np.linalg.solve(K[np.ix_(blades, blades)], F[blades])
    # Eqs. (29a, 29b): nominal hub response and hub transfer matrix (K_HH holds the 2 m_b)
    Knb = K[np.ix_(nb, nb)]
    pos = [nb.index(i) for i in hub]
    E2 = np.zeros((len(nb), 2))
    E2[pos, [0, 1]] = 1.0
    sol = np.linalg.solve(Knb, np.column_stack([F[nb], E2]))
    v0, w0 = sol[pos, 0]
    T = sol[np.ix_(pos, [1, 2])]
    merged = merged_angles(v0, w0, T, f_max)
    phi0 = math.atan2(w0, v0)  # Eqs. (32), (33)
    return dict(F_bar=F, K=K, F_sync=F_sync, f_max=f_max, gamma=gamma, balanced=_eq26(F_sync, f_max),
                q_shaft=q_shaft, q_blade=q_blade, v0=v0, w0=w0, T=T, merged=merged,
                opposed=[phi0 % TWO_PI, (phi0 + math.pi) % TWO_PI])


def quartic(v0, w0, T, a, printed: bool = False):
    """Coefficients [c4, c3, c2, c1, c0] of Eq. (31a), a = 2 m_b R_b Omega^2.

    Derived here from Eq. (30) with (v, w) of Eq. (29a): sin(theta) v - cos(theta) w = 0
    with z = cos(theta), s = sin(theta):
        s (v0 + a D z) = w0 z - a T_vw + a S z^2,   D = T_vv - T_ww,  S = T_vw + T_wv,
    squared with s^2 = 1 - z^2.  c1..c4 agree with Eq. (31b) as printed; the printed c0,
    v0^2 - 2 m_b R_b Omega^2 T_vw^2, is a typo for v0^2 - (2 m_b R_b Omega^2)^2 T_vw^2
    (``printed=True`` gives the printed one; test_printed_c0_is_a_typo shows it fails).
    Eq. (30) as printed also drops the factor 2 m_b R_b Omega^2 of Eq. (29a) in front of T.
    """
    (Tvv, Tvw), (Twv, Tww) = T
    D, S = Tvv - Tww, Tvw + Twv
    c4 = -a * a * (D * D + S * S)
    c3 = -2 * a * (D * v0 + S * w0)
    c2 = a * a * (D * D + 2 * Tvw * S) - (v0 * v0 + w0 * w0)
    c1 = 2 * a * (D * v0 + Tvw * w0)
    c0 = v0 * v0 - (a if printed else a * a) * Tvw * Tvw
    return [c4, c3, c2, c1, c0]


def merged_angles(v0, w0, T, a, printed: bool = False):
    """Merged ball angles: real roots |z| <= 1 of Eq. (31), theta = +-acos z, kept where
    Eq. (30) (unsquared) holds."""
    out = []
    for z in np.roots(quartic(v0, w0, T, a, printed)):
        if abs(z.imag) > 1e-9 or abs(z.real) > 1.0 + 1e-12:
            continue
        base = math.acos(min(1.0, max(-1.0, z.real)))
        for th in {base, -base}:
            c, s = math.cos(th), math.sin(th)
            v = v0 + a * (T[0, 0] * c + T[0, 1] * s)
            w = w0 + a * (T[1, 0] * c + T[1, 1] * s)
            if abs(s * v - c * w) <= 1e-8 * math.hypot(v, w):
                out.append(th % TWO_PI)
    return sorted(out)


def clamped_sync_force(model, p, tol: float = 1e-15):
    """F_sync of Eq. (22b) on any form: hub held at zero, balls opposed (no ball force),
    twist and blade rows solved by a plain Newton iteration of our own; F_sync is then
    minus the hub residual.  Returns (F_sync, q)."""
    hub, shaft, blades, balls, nb = _groups(model)
    E = shaft + blades
    q = _reference_state(model)
    for _ in range(50):
        r = model.static_residual(q, p)
        J = model.static_jacobian(q, p)
        step = np.linalg.solve(J[np.ix_(E, E)], -r[E])
        q[E] += step
        if np.all(np.abs(step) <= tol * (1 + np.abs(q[E]))):
            break
    else:  # pragma: no cover
        raise AssertionError("clamped-hub Newton did not converge")
    r = model.static_residual(q, p)
    assert np.abs(r[E]).max() <= 1e-12 * (np.abs(J[np.ix_(E, E)]) @ np.abs(q[E])).max()
    return -r[hub], q


def _tips(model, p, q):
    return np.atleast_1d(model.outputs(np.concatenate([q, np.zeros_like(q)]), p)[1])


def _converged(eqs):
    return [e for e in eqs if e.converged]


# -- 1. the paper's numbers -----------------------------------------------------------------------


@pytest.mark.parametrize("missing, rpm, paper_N", [((3,), 15000.0, 90.0), ((3, 4), 15000.0, 178.0),
                                                    ((3,), 7500.0, 126.0)])
def test_no_ab_bearing_load_matches_paper(missing, rpm, paper_N):
    """Fig. 16 (90 N, then 178 N after blades 3 and 4) and Fig. 19 (126 N at 7500 rpm)."""
    m = loaded(missing=missing, n_balls=0)
    p = params(m.structure, rpm)
    (e,) = eqm.equilibria(m, p, "none")
    assert e.converged and e.branch == "none"
    load = _p(m, p, "k_s") * math.hypot(e.q[0], e.q[1])
    reported = np.asarray(m.outputs(np.concatenate([e.q, 0 * e.q]), p)[0]).item()
    assert reported == pytest.approx(load, rel=1e-12)
    assert load == pytest.approx(paper_N, rel=0.05), f"{load:.2f} N vs the paper's {paper_N} N"
    assert e.stability.stable  # the paper reports these as steady states


def test_balanced_at_15000_cancels_the_load_with_eq26_angles():
    cfg = defaults().replace(blades__missing=[3])
    res = analysis.equilibrium_set(cfg, 15000.0, "balanced")
    (s,) = res["solutions"]
    assert s["branch"] == "balanced" and s["converged"]
    assert s["bearing_load_N"] < 1e-6
    assert s["stable"]
    m = loaded(**X3)
    p = params(m.structure, 15000.0)
    F_sync, q_clamped = clamped_sync_force(m, p)
    expected = _eq26(F_sync, _ab_force_scale(m, p))
    assert expected is not None
    assert _set_distance(np.radians(s["ball_angles_deg"]), expected) < 1e-8
    # the rest of the state is Eq. (22a) solved on the exact form (hub clamped)
    assert s["twist_rad"] == pytest.approx(q_clamped[2], rel=1e-9)


# -- 2. semi-analytic cross-checks (Sec. III.B-D) --------------------------------------------------------


@pytest.mark.parametrize("rpm", [15000.0, 3000.0])
def test_paper_form_has_the_structure_of_eq18(rpm):
    """Affine in s for fixed balls, K_ss independent of the ball angles, the zero blocks of
    Eq. (18), the ball rows of Eq. (19b), F_hat of Eq. (23b) and F_bar_hub of Eq. (23a)."""
    m = loaded(**X3_PAPER)
    p = params(m.structure, rpm)
    hub, shaft, blades, balls, nb = _groups(m)
    q0 = _reference_state(m)
    r0, J0 = m.static_residual(q0, p), m.static_jacobian(q0, p)
    rng = np.random.default_rng(3)
    th = rng.uniform(0, TWO_PI, 2)
    q1 = q0.copy()
    q1[balls] = th
    r1, J1 = m.static_residual(q1, p), m.static_jacobian(q1, p)
    assert np.array_equal(J1[np.ix_(nb, nb)], J0[np.ix_(nb, nb)])
    s = np.zeros(m.n_dof)
    s[nb] = rng.normal(size=len(nb)) * 1e-4
    r2 = m.static_residual(q1 + s, p)
    assert np.abs(r2 - (r1 + J1 @ s)).max() <= 1e-12 * np.abs(r2).max()
    K = J0
    scale = np.abs(K).max()
    for rows, cols in ((hub, shaft), (blades, shaft), (shaft, blades), (balls, shaft + blades)):
        assert np.abs(K[np.ix_(rows, cols)]).max() <= 1e-14 * scale, (rows, cols)
    assert np.abs(K[np.ix_(shaft, hub)]).max() > 0  # K_{S,H}: the drag moment of a hub offset
    # Eq. (19b): the ball rows are m_b R_b Omega^2 (v sin(theta) - w cos(theta)) (up to sign)
    for k, i in enumerate(balls):
        row = J1[i, hub]
        assert abs(row[0] * math.cos(th[k]) + row[1] * math.sin(th[k])) <= 1e-12 * np.abs(row).max()
        assert math.hypot(*row) == pytest.approx(0.5 * _ab_force_scale(m, p), rel=1e-12)
    # Eq. (23b): the hub residual changes by -F_hat(theta); nothing else depends on the balls
    F_hat = 0.5 * _ab_force_scale(m, p) * np.array([np.cos(th).sum(), np.sin(th).sum()])
    assert np.allclose(r1[hub] - r0[hub], -F_hat, rtol=1e-12, atol=1e-12 * np.abs(F_hat).max())
    assert np.array_equal(r1[shaft + blades], r0[shaft + blades])
    # Eq. (23a) over the present blades, plus the hub's own offset m_h e_cc Omega^2 along h2
    cfg = defaults()
    Om, R_h = _p(m, p, "Omega"), _p(m, p, "R_h")
    mL = cfg.blade_mass_per_length()
    F23 = np.zeros(2)
    for b in m.structure.present:
        psi = (b - 1) * TWO_PI / 8
        F23 += Om ** 2 * mL * L_BLADE * (L_BLADE / 2 + R_h) * np.array([math.cos(psi), math.sin(psi)])
        F23 += Om ** 2 * _p(m, p, "c_d") / 3 * ((L_BLADE + R_h) ** 3 - R_h ** 3) * np.array([math.sin(psi), -math.cos(psi)])
    F23[0] += _p(m, p, "m_h") * _p(m, p, "e_cc") * Om ** 2
    assert np.allclose(-r0[hub], F23, rtol=1e-10, atol=1e-10 * np.abs(F23).max())


@pytest.mark.parametrize("rpm", [15000.0, 3000.0])
def test_paper_form_branches_match_semi_analytic(rpm):
    """Balanced (Eqs. 22a, 24a, 26), merged (Eqs. 29-31) and opposed (Eq. 32) against Newton."""
    m = loaded(**X3_PAPER)
    p = params(m.structure, rpm)
    sa = semi_analytic(m, p)
    hub, shaft, blades, balls, nb = _groups(m)
    # balanced
    assert sa["balanced"] is not None, sa["gamma"]
    (b,) = eqm.equilibria(m, p, "balanced")
    assert b.converged
    assert b.gamma == pytest.approx(sa["gamma"], rel=1e-10)
    assert _set_distance(b.q[balls], sa["balanced"]) < 1e-8
    assert np.abs(b.q[hub]).max() < 1e-12
    assert b.q[shaft] == pytest.approx(sa["q_shaft"], rel=1e-9)
    assert np.abs(b.q[blades] - sa["q_blade"]).max() <= 1e-9 * np.abs(sa["q_blade"]).max()
    # merged: the same set of angles (both balls together)
    merged = _converged(eqm.equilibria(m, p, "merged"))
    assert len(sa["merged"]) >= 1  # subcritical and supercritical alike, in this case
    for e in merged:
        assert _circ(e.q[balls[0]], e.q[balls[1]]) < 1e-10
    assert _set_distance([e.q[balls[0]] for e in merged], sa["merged"]) < 1e-8
    # opposed
    (o,) = eqm.equilibria(m, p, "opposed")
    assert o.converged
    assert _set_distance(o.q[balls], sa["opposed"]) < 1e-8


def test_printed_c0_is_a_typo():
    """With c0 as printed in Eq. (31b) the quartic misses the merged solutions."""
    m = loaded(**X3_PAPER)
    p = params(m.structure, 15000.0)
    sa = semi_analytic(m, p)
    printed = merged_angles(sa["v0"], sa["w0"], sa["T"], sa["f_max"], printed=True)
    assert len(printed) != len(sa["merged"]) or _set_distance(printed, sa["merged"]) > 1e-6


def _second_order_size(model, p, e) -> float:
    """epsilon = max(|hub deflection|, |blade tip|) / L: the exact form differs from the
    paper form by terms of relative order epsilon^2."""
    return max(math.hypot(e.q[0], e.q[1]), float(np.abs(_tips(model, p, e.q)).max())) / L_BLADE


#: |theta_exact - theta_paper| <= KAPPA epsilon^2.  Measured ratio (c_d 0 .. 0.05, 3000 and
#: 15000 rpm, every branch): at most 0.97, on the balanced branch (whose angles carry the
#: 1/sqrt(1 - gamma^2) ~ 4 sensitivity of Eq. 26 at gamma = 0.97); merged/opposed <= 0.13.
KAPPA = 2.0


@pytest.mark.parametrize("rpm", [15000.0, 3000.0])
def test_exact_form_branches_close_to_paper_form(rpm):
    paper = loaded(**X3_PAPER)
    m = loaded(**X3)
    p = params(m.structure, rpm)
    sa = semi_analytic(paper, p)
    balls = _groups(m)[3]
    (b,) = eqm.equilibria(m, p, "balanced")
    (o,) = eqm.equilibria(m, p, "opposed")
    merged = _converged(eqm.equilibria(m, p, "merged"))
    assert b.converged and o.converged and len(merged) == len(sa["merged"])
    for e, expected in [(b, sa["balanced"]), (o, sa["opposed"])]:
        d, eps = _set_distance(e.q[balls], expected), _second_order_size(m, p, e)
        assert d <= KAPPA * eps ** 2, (e.branch, d, eps)
    for e in merged:
        th = e.q[balls[0]]
        d = float(np.min(_circ(th, sa["merged"])))
        eps = _second_order_size(m, p, e)
        assert d <= KAPPA * eps ** 2, ("merged", th, d, eps)
    assert _set_distance([e.q[balls[0]] for e in merged], sa["merged"]) < 5e-3


@pytest.mark.parametrize("rpm", [15000.0, 3000.0])
def test_exact_minus_paper_balanced_is_second_order_in_drag(rpm):
    """On the balanced branch the hub is still, so the blades deflect only under drag: halving
    c_d quarters the exact-paper difference (measured ratio 4.1), and c_d = 0 removes it."""
    paper, m = loaded(**X3_PAPER), loaded(**X3)
    balls = _groups(m)[3]

    def gap(c_d):
        p = params(m.structure, rpm, blades__drag=c_d)
        (b,) = eqm.equilibria(m, p, "balanced")
        return _set_distance(b.q[balls], semi_analytic(paper, p)["balanced"])

    full, half, none = gap(0.05), gap(0.025), gap(0.0)
    assert 3.0 < full / half < 5.0, (full, half)
    assert none < 1e-10


# -- 3. stability ----------------------------------------------------------------------------------


def test_7500_rpm_with_ab_has_no_stable_fixed_point():
    """Region II (Fig. 20): fixed points exist, none is stable (the balls end in a limit cycle)."""
    m = loaded(**X3)
    p = params(m.structure, 7500.0)
    eqs = eqm.equilibria(m, p, "all")
    assert {e.branch for e in eqs} >= {"balanced", "merged", "opposed"}
    for e in eqs:
        assert e.converged
        assert not e.stability.stable, (e.branch, e.stability.max_real)
        assert e.stability.max_real > 0
    mind = analysis.min_damping(defaults().replace(blades__missing=[3]), 7500.0)
    assert not mind.possible and mind.c_b_min is None and mind.reason == "unstable for every c_b"


def test_15000_rpm_with_ab_only_balanced_is_stable():
    m = loaded(**X3)
    p = params(m.structure, 15000.0)
    eqs = eqm.equilibria(m, p, "all")
    stable = [e for e in eqs if e.stability.stable]
    assert [e.branch for e in stable] == ["balanced"]
    assert {e.branch for e in eqs} >= {"merged", "opposed"}


class _FixedJacobian:
    """A stand-in model whose linearisation is a given matrix."""

    def __init__(self, eigenvalues):
        self.A = np.diag(np.asarray(eigenvalues, float))

    def rhs_jacobian(self, x, p):
        return self.A


class _Pairs(_FixedJacobian):
    """A linearisation with the complex pairs re +- i im (and real eigenvalues where im = 0)."""

    def __init__(self, pairs):
        blocks = [np.array([[re, im], [-im, re]]) for re, im in pairs]
        n = 2 * len(blocks)
        self.A = np.zeros((n, n))
        for k, b in enumerate(blocks):
            self.A[2 * k: 2 * k + 2, 2 * k: 2 * k + 2] = b


def test_stability_tolerance_is_per_mode_not_the_stiffest_modes():
    q = np.zeros(2)  # state of size 4: a slow pair and a stiff mode
    for scale in (1.0, 1e3, 1e-3):
        slow = 1e2 * scale  # |lambda| of the slow pair
        tol = eqm.STABILITY_RTOL * slow
        inside = eqm.stability(_Pairs([(-0.5 * tol, slow), (-1.0, 0.0)]), None, q)
        outside = eqm.stability(_Pairs([(-2.0 * tol, slow), (-1.0, 0.0)]), None, q)
        assert not inside.stable  # decays, but slower than its own resolution
        assert outside.stable
    # a slowly decaying mode stays stable however stiff another mode is (old rule: tol = 1e-9 rho)
    for stiff in (1e3, 1e6, 1e9):
        st = eqm.stability(_FixedJacobian([-1e-3, -50.0, -stiff, -1.0]), None, q)
        assert st.stable, stiff
        assert st.stable == (st.max_real < -st.tolerance)
    # the eigensolver's absolute resolution still applies: eps rho
    assert not eqm.stability(_FixedJacobian([-1e-3, -1.0, -1e16, -1.0]), None, q).stable


def test_stub_below_the_limit_has_a_stable_balanced_rotor_at_15000_rpm():
    """Issue 14 item 8: at length_loss 0.9-0.95 the merged (balancing) fixed point at 15000 rpm is
    stable as at 0.5; the old tolerance (1e-9 x spectral radius) called it unstable from 0.98 on,
    and at 0.95 its tolerance was already 0.75 1/s against a decay of 1.1 1/s."""
    base = defaults().replace(blades__missing=[3])
    m = loaded(**X3)
    verdicts = {}
    for loss in (0.5, 0.9, 0.95):
        p = base.replace(blades__length_loss={"2": loss}).parameters(15000.0)
        sols = [e for e in eqm.equilibria(m, p, "all") if e.converged]
        verdicts[loss] = sorted(bool(e.stability.stable) for e in sols)
        tol = [e.stability.tolerance for e in sols if e.stability.stable]
        assert tol and max(tol) < 1e-3, (loss, tol)
    assert verdicts[0.9] == verdicts[0.5] == verdicts[0.95]
    assert True in verdicts[0.95]


@pytest.mark.parametrize("rpm", [7500.0, 15000.0])
def test_reported_stability_flag_matches_reported_tolerance(rpm):
    cfg = defaults().replace(blades__missing=[3])
    m = loaded(**X3)
    p = params(m.structure, rpm)
    for e in eqm.equilibria(m, p, "all"):
        st = e.stability
        own = eqm.STABILITY_RTOL * np.abs(st.eigenvalues) + 1e3 * np.finfo(float).eps * np.abs(st.eigenvalues).max()
        assert st.tolerance == pytest.approx(np.max(st.eigenvalues.real + own) - st.max_real, rel=1e-9)
        assert st.max_real == pytest.approx(st.eigenvalues.real.max(), rel=1e-15)
        assert st.stable == (st.max_real < -st.tolerance)
    for s in analysis.equilibrium_set(cfg, rpm, "all")["solutions"]:
        assert s["stable"] == (s["max_real_eig"] < -s["stability_tolerance"])
        assert s["stability_tolerance"] > 0


# -- 4. the degenerate symmetric rotor ------------------------------------------------------------------


def test_symmetric_rotor_without_imbalance_is_a_continuum():
    m = loaded(n_balls=2)
    p = params(m.structure, 15000.0, hub__eccentricity=0.0)
    (e,) = eqm.equilibria(m, p, "balanced")
    assert e.exists and e.converged
    assert "continuum" in e.note
    assert e.gamma < 1e-9
    assert math.hypot(e.q[0], e.q[1]) < 1e-12
    assert np.abs(m.static_residual(e.q, p)).max() < 1e-9
    # no eigenvalue decays at the continuum's neutral direction: not asymptotically stable
    assert abs(e.stability.max_real) <= e.stability.tolerance
    res = analysis.equilibrium_set(defaults().replace(hub__eccentricity=0.0), 15000.0, "balanced")
    (s,) = res["solutions"]
    assert s["converged"] and "continuum" in s["note"] and s["bearing_load_N"] < 1e-6
    assert isinstance(eqm.equilibria(m, p, "all"), list)  # no exception on the "all" search either


# -- 5. blade loss in time ------------------------------------------------------------------------------------


def test_blade_loss_event_carries_the_state_over():
    rpm, t_event, t_end = 15000.0, 0.02, 0.05
    cfg = defaults().replace(blades__missing=[3], autobalancer__balls=0)
    x0, _ = sim.initial_state(cfg, rpm)
    one, two = sim.run(cfg, rpm, x0, t_end, [sim.Event(t_event, 4)], rtol=1e-8)
    assert (one.t_start, one.t_end, one.blades_lost) == (0.0, t_event, [])
    assert (two.t_start, two.t_end, two.blades_lost) == (t_event, t_end, [4])
    assert one.t[-1] == two.t[0] == t_event
    assert two.blades == [1, 2, 5, 6, 7, 8]
    assert two.coordinates == [c for c in one.coordinates if not c.startswith("eta_4_")]
    # by name: every remaining coordinate and rate carries over unchanged
    n1, n2 = len(one.coordinates), len(two.coordinates)
    last = dict(zip(one.coordinates, one.x[-1][:n1])), dict(zip(one.coordinates, one.x[-1][n1:]))
    expected = np.array([last[0][c] for c in two.coordinates] + [last[1][c] for c in two.coordinates])
    assert np.array_equal(two.x[0], expected)
    assert np.array_equal(two.x[0], sim.remove_blade(one.coordinates, one.x[-1], 4))
    # the rest of the run is the reduced model's run from that state (autonomous system)
    reduced = Structure(missing=(3, 4), n_balls=0)
    (alone,) = sim.simulate(analysis.model_of, reduced, lambda mm: cfg.parameters(rpm, mm.structure.present),
                            two.x[0], t_end - t_event, [], rpm, rtol=1e-8)
    assert alone.coordinates == two.coordinates
    assert alone.t.shape == two.t.shape
    assert np.abs(alone.t + t_event - two.t).max() < 1e-12
    for part in (slice(0, n2), slice(n2, 2 * n2)):
        a, b = alone.x[:, part], two.x[:, part]
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max()
    assert np.abs(alone.bearing_load - two.bearing_load).max() <= 1e-6 * two.bearing_load.max()
    assert two.bearing_load.max() > one.bearing_load.max()  # a second blade lost: a larger load


# -- 6. symmetry -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("rpm", [5000.0, 15000.0])
def test_symmetric_rotor_has_a_still_hub_and_equal_blades(rpm):
    m = loaded(n_balls=0)
    p = params(m.structure, rpm, hub__eccentricity=0.0)
    (e,) = eqm.equilibria(m, p, "none")
    assert e.converged
    assert abs(e.q[0]) < 1e-12 and abs(e.q[1]) < 1e-12
    tips = _tips(m, p, e.q)
    assert len(tips) == 8
    assert np.all(tips < 0)  # a drag lag is negative (interface: positive along a3)
    assert np.ptp(tips) <= 1e-12 * np.abs(tips).max()
    etas = e.q[_groups(m)[2]].reshape(8, -1)
    assert np.abs(etas - etas[0]).max() <= 1e-12 * np.abs(etas).max()


# -- 7. rotating the pattern -----------------------------------------------------------------------------------


def test_losing_the_next_blade_rotates_the_balls_by_45_degrees():
    out = {}
    for lost in (3, 4):
        m = loaded(missing=(lost,), n_balls=2)
        p = params(m.structure, 15000.0, hub__eccentricity=0.0)
        (e,) = eqm.equilibria(m, p, "balanced")
        assert e.converged
        out[lost] = (m, p, e)
    (m3, p3, e3), (m4, p4, e4) = out[3], out[4]
    b3, b4 = _groups(m3)[3], _groups(m4)[3]
    assert _set_distance(e4.q[b4], e3.q[b3] + math.pi / 4) < 1e-9
    assert e4.gamma == pytest.approx(e3.gamma, rel=1e-10)
    assert e4.q[2] == pytest.approx(e3.q[2], rel=1e-10)
    # blade n without blade 3 behaves as blade n + 1 without blade 4
    t3 = dict(zip(m3.structure.present, _tips(m3, p3, e3.q)))
    t4 = dict(zip(m4.structure.present, _tips(m4, p4, e4.q)))
    for n, tip in t3.items():
        assert t4[n % 8 + 1] == pytest.approx(tip, rel=1e-9)


# -- 8. the command line --------------------------------------------------------------------------------------


def _autobal():
    exe = Path(sys.executable).with_name("autobal")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "autobal.runtime.cli"]


def cli(*args, cwd=None):
    return subprocess.run(_autobal() + [str(a) for a in args], capture_output=True, text=True,
                          env=dict(os.environ), cwd=cwd)


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "blade3.toml"
    path.write_text("[blades]\nmissing = [3]\n")
    return path


def _number(x):
    return type(x) in (int, float) and math.isfinite(x)


def _check_solution(s, present):
    assert s["branch"] in ("balanced", "merged", "opposed", "none", "other")
    for key in ("bearing_load_N", "hub_v_m", "hub_w_m", "twist_rad", "max_real_eig", "residual"):
        assert _number(s[key]), (key, s[key])
    assert s["bearing_load_N"] >= 0
    assert isinstance(s["ball_angles_deg"], list) and all(_number(a) and 0 <= a < 360 for a in s["ball_angles_deg"])
    assert s["blades"] == list(present)
    assert isinstance(s["blade_tip_m"], list) and len(s["blade_tip_m"]) == len(present)
    assert all(_number(t) for t in s["blade_tip_m"])
    assert type(s["stable"]) is bool and type(s["converged"]) is bool


def test_cli_equilibrium_json(config_file):
    r = cli("equilibrium", "--config", config_file, "--rpm", "15000", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)  # one object and nothing else (extra data would not parse)
    assert r.stdout.strip().startswith("{") and r.stdout.strip().endswith("}")
    assert isinstance(obj, dict) and obj["rpm"] == 15000
    sols = obj["solutions"]
    assert isinstance(sols, list) and sols
    for s in sols:
        _check_solution(s, (1, 2, 4, 5, 6, 7, 8))
        assert s["converged"]
        assert len(s["ball_angles_deg"]) == 2
    balanced = [s for s in sols if s["branch"] == "balanced"]
    assert len(balanced) == 1 and balanced[0]["stable"] and balanced[0]["bearing_load_N"] < 1e-6


def _assert_user_error(r):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr


def test_cli_bad_config_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[blades]\nmisssing = [3]\n")
    r = cli("equilibrium", "--config", bad, "--rpm", "15000", "--json")
    _assert_user_error(r)
    assert "misssing" in r.stderr


@pytest.mark.parametrize("events", ["0.5:4", "0.05:9", "0.05:0"])
def test_cli_simulate_events_out_of_range(config_file, tmp_path, events):
    out = tmp_path / "series"
    r = cli("simulate", "--config", config_file, "--rpm", "15000", "--t-end", "0.1", "--events", events,
            "--out", out, "--json")
    _assert_user_error(r)
    assert not out.exists()


def test_cli_modes_json(config_file):
    r = cli("modes", "--config", config_file, "--rpm", "15000", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["rpm"] == 15000
    f = obj["frequencies_hz"]
    assert isinstance(f, list) and len(f) > 0 and all(_number(x) and x > 0 for x in f)
    assert f == sorted(f)
    ev = obj["eigenvalues"]
    n_dof = Structure(**X3).n_dof
    assert len(ev) == 2 * n_dof and all(len(z) == 2 and _number(z[0]) and _number(z[1]) for z in ev)
    assert len(f) == sum(1 for z in ev if z[1] > 1e-9 * max(abs(complex(*w)) for w in ev))


def test_cli_min_damping_json(config_file):
    r = cli("min-damping", "--config", config_file, "--rpm", "15000", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["rpm"] == 15000
    assert obj["possible"] is True and obj["reason"] is None
    assert _number(obj["c_b_min"]) and 0 < obj["c_b_min"] <= 1.0
    # c_b* is the stability boundary of the balanced state (Eq. 40), to the search's 1e-3
    m = loaded(**X3)
    p = params(m.structure, 15000.0)
    (b,) = eqm.equilibria(m, p, "balanced")
    i = m.parameter_names.index("c_b")
    for factor, stable in ((1.0, True), (0.99, False)):
        pp = p.copy()
        pp[i] = obj["c_b_min"] * factor
        assert eqm.stability(m, pp, b.q).stable is stable, factor


def test_cli_sweep_json(config_file):
    r = cli("sweep", "--config", config_file, "--rpm-from", "5000", "--rpm-to", "15000", "--steps", "3",
            "--executor", "serial", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    pts = obj["points"]
    assert [pt["rpm"] for pt in pts] == [5000, 10000, 15000]
    for pt in pts:
        assert pt["solutions"]
        for s in pt["solutions"]:
            _check_solution(s, (1, 2, 4, 5, 6, 7, 8))


# -- 9. executors ------------------------------------------------------------------------------------------------


def test_sweep_does_not_depend_on_the_executor():
    cfg = defaults().replace(blades__missing=[3])
    rpms = [3000.0, 7500.0, 10000.0, 15000.0]
    serial = sweep(cfg, rpms, "balanced", executor="serial")
    process = sweep(cfg, rpms, "balanced", executor="process")
    assert [pt["rpm"] for pt in serial] == rpms
    assert serial == process  # same numbers, same order
    assert json.dumps(serial) == json.dumps(process)
