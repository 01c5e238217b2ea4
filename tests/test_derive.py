"""Checks of the symbolic derivation (issue: derive/)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from autobal.derive import components
from autobal.derive.lagrange import derive
from autobal.derive.check.lambdified import Lambdified
from autobal.derive.check.eq12 import eq12
from autobal.structure import Structure, StructureError
from autobal.derive.symbols import blade_symbols, global_symbol, hub_coordinates

from conftest import model_of, params


def _numeric_subs(model, p):
    """sympy substitution dict: parameters and named integrals at the values p."""
    sub = {s: float(v) for s, v in zip(model.parameters, p)}
    sub.update({s: float(e.xreplace(sub)) for s, e in model.integral_values().items()})
    return sub


def _random_state(model, rng, scale=1e-3):
    n = model.n_dof
    q = rng.normal(size=n) * scale
    qd = rng.normal(size=n) * scale * 100
    k = model.structure.n_balls
    if k:
        q[n - k:] = rng.uniform(0, 2 * np.pi, k)
        qd[n - k:] = rng.normal(size=k)
    return q, qd


@pytest.mark.parametrize("form", ["exact", "paper"])
def test_mass_matrix_symmetric_positive_definite(form, rng):
    st = Structure(n_blades=5, n_modes=2, missing=(2,), n_balls=2, form=form)
    model = model_of(n_blades=5, n_modes=2, missing=(2,), n_balls=2, form=form)
    lam = Lambdified(model)
    p = params(st, 12000.0, blades__count=5, blades__modes=2, blades__missing=[2])
    for _ in range(5):
        q, _ = _random_state(model, rng)
        if form == "paper":
            q[: model.n_dof - 2] = 0.0  # the paper form's M is symmetric at s = 0 only (see derive/check/eq12.py)
        M = lam.mass_matrix(q, p)
        assert np.allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0


def test_paper_form_mass_matrix_asymmetric_off_zero(rng):
    """The paper form keeps M(v_h, w_h) of Eq. (12a) only in the twist row: not symmetric."""
    model = model_of(n_blades=3, n_modes=1, missing=(), n_balls=1, form="paper")
    st = model.structure
    p = params(st, 9000.0, blades__count=3, blades__modes=1, autobalancer__balls=1)
    q, _ = _random_state(model, rng)
    M = Lambdified(model).mass_matrix(q, p)
    assert not np.allclose(M, M.T, atol=1e-12)


def _linear_velocity_matrix(model, p, ball_angles):
    """C = dE/dq_d at the zero small state, ball rates zero (the linearised paper form)."""
    sub = _numeric_subs(model, p)
    n_b = model.structure.n_balls
    zero = {s: 0 for c in model.coordinates[: model.n_dof - n_b] for s in (c.q, c.qd, c.qdd)}
    zero.update({c.qd: 0 for c in model.coordinates[model.n_dof - n_b:]})
    zero.update({c.qdd: 0 for c in model.coordinates})
    zero.update({c.q: a for c, a in zip(model.coordinates[model.n_dof - n_b:], ball_angles)})
    E = sp.Matrix(model.residual)
    C = E.jacobian(model.qd).xreplace(zero).xreplace(sub)
    return np.array(C.evalf(), dtype=float)


@pytest.mark.parametrize("damped", [False, True])
def test_gyroscopic_split(damped):
    """C = G + D with G skew (Coriolis); D vanishes with all damping and drag zero."""
    st = Structure(n_blades=4, n_modes=2, missing=(1,), n_balls=2, form="paper")
    model = model_of(n_blades=4, n_modes=2, missing=(1,), n_balls=2, form="paper")
    changes = dict(blades__count=4, blades__modes=2, blades__missing=[1])
    if not damped:
        changes.update(bearing__damping=0.0, shaft__torsional_damping=0.0, blades__loss_factor=0.0,
                       blades__drag=0.0, autobalancer__damping=0.0)
    p = params(st, 11000.0, **changes)
    C = _linear_velocity_matrix(model, p, [0.4, 2.9])
    sym = 0.5 * (C + C.T)
    scale = np.abs(C).max()
    if damped:
        assert np.abs(sym).max() > 1e-6 * scale
    else:
        assert np.abs(sym).max() < 1e-13 * scale
        assert np.abs(0.5 * (C - C.T)).max() > 0.1 * scale


def _hub_forces(model, p):
    d = eq12(model)
    sub = _numeric_subs(model, p)
    zero = {s: 0 for c in model.coordinates for s in (c.q, c.qd)}
    get = lambda k: np.array(d[k][:2, 0].xreplace(zero).xreplace(sub).evalf(), dtype=float).ravel()
    return get("F_imb"), get("F_aero")


@pytest.mark.slow
def test_hub_forces_vanish_for_symmetric_blades():
    model = model_of(n_blades=8, n_modes=2, missing=(), n_balls=0, form="paper")
    for rpm in (3000.0, 15000.0):
        p = params(model.structure, rpm, blades__modes=2, autobalancer__balls=0, hub__eccentricity=0.0)
        f_imb, f_aero = _hub_forces(model, p)
        assert np.abs(f_imb).max() < 1e-12
        assert np.abs(f_aero).max() < 1e-12


def test_hub_forces_equal_eq13_with_one_blade_lost():
    model = model_of(n_blades=8, n_modes=2, missing=(3,), n_balls=0, form="paper")
    rpm = 15000.0
    p = params(model.structure, rpm, blades__modes=2, blades__missing=[3], autobalancer__balls=0,
               hub__eccentricity=0.0)
    f_imb, f_aero = _hub_forces(model, p)
    Om, R_h, L, m, c_d = rpm * np.pi / 30, 0.025, 0.08, 2800 * 0.02 * 0.0015, 0.05
    psi = np.array([(b - 1) * np.pi / 4 for b in model.structure.present])
    eq13a = Om**2 * m * L * (L / 2 + R_h) * np.array([np.cos(psi).sum(), np.sin(psi).sum()])
    eq13b = c_d * Om**2 / 3 * ((L + R_h) ** 3 - R_h**3) * np.array([np.sin(psi).sum(), -np.cos(psi).sum()])
    assert np.abs(f_imb).max() > 1.0  # a real force, not a trivial zero
    np.testing.assert_allclose(f_imb, eq13a, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(f_aero, eq13b, rtol=1e-12, atol=1e-9)


def _first_order(model, p, rng):
    """E and its derivatives in the small coordinates/rates/accelerations at s = 0."""
    sub = _numeric_subs(model, p)
    n_b = model.structure.n_balls
    small = [s for c in model.coordinates[: model.n_dof - n_b] for s in (c.q, c.qd, c.qdd)]
    balls = {c.q: 0.7 + k for k, c in enumerate(model.coordinates[model.n_dof - n_b:])}
    balls.update({c.qd: 0.3 * (k + 1) for k, c in enumerate(model.coordinates[model.n_dof - n_b:])})
    balls.update({c.qdd: -0.2 for c in model.coordinates[model.n_dof - n_b:]})
    zero = {s: 0 for s in small}
    E = sp.Matrix(model.residual)
    J = E.jacobian(small)
    ev = lambda X: np.array(X.xreplace(zero).xreplace(balls).xreplace(sub).evalf(), dtype=float)
    return ev(E), ev(J), small


@pytest.mark.slow
@pytest.mark.parametrize("case", ["no_drag", "symmetric", "lost_blade"])
def test_exact_and_paper_agree_to_first_order(case, rng):
    missing = () if case == "symmetric" else (2,)
    kw = dict(n_blades=4, n_modes=1, missing=missing, n_balls=2)
    exact, paper = model_of(form="exact", **kw), model_of(form="paper", **kw)
    changes = dict(blades__count=4, blades__modes=1, blades__missing=list(missing))
    if case == "no_drag":
        changes["blades__drag"] = 0.0
    p = params(exact.structure, 13000.0, **changes)
    E0_x, J_x, small = _first_order(exact, p, rng)
    E0_p, J_p, _ = _first_order(paper, p, rng)
    scale = np.abs(J_x).max()
    np.testing.assert_allclose(E0_x, E0_p, rtol=1e-12, atol=1e-12 * np.abs(E0_x).max())
    diff = J_x - J_p
    if case != "lost_blade":
        assert np.abs(diff).max() < 1e-12 * scale
        return
    # The difference is exactly the drag lever arm of docs/modelling.md §6: in the twist row,
    # dQ_phi/dv_h = -c_d Omega^2 sum_i cos(psi_i) int r^2 dx (and sin for w_h).
    Om, R_h, L, c_d = 13000.0 * np.pi / 30, 0.025, 0.08, 0.05
    psi = np.array([(b - 1) * np.pi / 2 for b in exact.structure.present])
    lever = c_d * Om**2 * ((L + R_h) ** 3 - R_h**3) / 3
    expected = np.zeros_like(diff)
    v, w, _ = hub_coordinates()
    expected[2, small.index(v.q)] = lever * np.cos(psi).sum()
    expected[2, small.index(w.q)] = lever * np.sin(psi).sum()
    assert abs(expected[2, small.index(w.q)]) > 1.0  # N per m: a real term
    np.testing.assert_allclose(diff, expected, rtol=1e-10, atol=1e-12 * scale)


# -- composition against a whole-system derivation -----------------------------------------


def _whole_system_residual(st: Structure):
    """Lagrange's equations of the whole system at once, in plain sympy (an independent path).

    Each blade integrand is expanded in field atoms r, Phi_j, S_jl, then renamed into the
    named integrals; T, V, D and Q are summed over all blades and balls before any derivative.
    """
    from autobal.derive.integrals import BladeIntegral
    from autobal.derive.lagrange import system_coordinates
    from autobal.derive.symbols import ball_coordinate, blade_coordinates

    coords = system_coordinates(st)
    g = global_symbol
    Om = g("Omega")
    v, w, ph = hub_coordinates()
    rate = Om + ph.qd
    absvel = lambda a, b, ad, bd: (ad - rate * b, bd + rate * a)
    half = sp.Rational(1, 2)
    g2, g3 = absvel(v.q + g("e_cc"), w.q, v.qd, w.qd)
    c2, c3 = absvel(v.q, w.q, v.qd, w.qd)
    T = half * g("m_h") * (g2**2 + g3**2) + half * g("J_h") * rate**2
    V = half * g("k_s") * (v.q**2 + w.q**2) + half * g("k_t") * ph.q**2
    D = half * g("c_s") * (c2**2 + c3**2) + half * g("c_t") * ph.qd**2
    Q = {c.q: 0 for c in coords}
    r = sp.Symbol("r_field")
    for b in st.present:
        eta = blade_coordinates(b, st.n_modes)
        bs = blade_symbols(b)
        Phi = [sp.Symbol(f"Phi_field_{j}") for j in range(1, st.n_modes + 1)]
        S = {(j, l): sp.Symbol(f"S_field_{min(j, l)}{max(j, l)}") for j in range(1, st.n_modes + 1) for l in range(1, st.n_modes + 1)}
        wdef = sum(Phi[j] * eta[j].q for j in range(st.n_modes))
        wdot = sum(Phi[j] * eta[j].qd for j in range(st.n_modes))
        s = half * sum(S[j + 1, l + 1] * eta[j].q * eta[l].q for j in range(st.n_modes) for l in range(st.n_modes))
        sdot = sum(S[j + 1, l + 1] * eta[j].q * eta[l].qd for j in range(st.n_modes) for l in range(st.n_modes))
        cp, sn = sp.cos(bs["psi"]), sp.sin(bs["psi"])
        h2, h3 = absvel(v.q, w.q, v.qd, w.qd)
        p2, p3 = cp * h2 + sn * h3, -sn * h2 + cp * h3
        P2 = p2 - sdot - wdef * rate
        P3 = p3 + (r - s) * rate + wdot
        atoms = [r] + Phi + sorted(set(S.values()), key=str)

        def integrate(expr):
            poly = sp.Poly(sp.expand(expr), *atoms)
            out = 0
            for mon, coeff in poly.terms():
                k = mon[0]
                modes = [j + 1 for j in range(st.n_modes) for _ in range(mon[1 + j])]
                strains = []
                for idx, a in enumerate(atoms[1 + st.n_modes:]):
                    jl = (int(a.name[-2]), int(a.name[-1]))
                    strains += [jl] * mon[1 + st.n_modes + idx]
                out += coeff * BladeIntegral.make(k, modes, strains).symbol(b)
            return out

        T += bs["m"] / 2 * integrate(P2**2 + P3**2)
        for j in range(st.n_modes):
            for l in range(st.n_modes):
                B = BladeIntegral.make(0, (j + 1, l + 1), curvature=True).symbol(b)
                V += bs["EI"] / 2 * B * eta[j].q * eta[l].q
                D += g("xi") * bs["EI"] / 2 * B * eta[j].qd * eta[l].qd
        v_n = P3
        levers = {v.q: -sn, w.q: cp, ph.q: r - s + v.q * cp + w.q * sn}
        levers.update({eta[j].q: Phi[j] for j in range(st.n_modes)})
        for qk, lev in levers.items():
            Q[qk] += -g("c_d") * integrate(v_n**2 * lev)
    for k in range(1, st.n_balls + 1):
        bq = ball_coordinate(k)
        R_b = g("R_b")
        u2, u3 = absvel(v.q + R_b * sp.cos(bq.q), w.q + R_b * sp.sin(bq.q),
                        v.qd - R_b * sp.sin(bq.q) * bq.qd, w.qd + R_b * sp.cos(bq.q) * bq.qd)
        T += g("m_b") / 2 * (u2**2 + u3**2)
        D += g("c_b") * R_b**2 / 2 * bq.qd**2
    rows = []
    # d/dt along the motion, with the speed a function of time (Omega_dot; 0 for the paper's case)
    dt = lambda e: (sum(sp.diff(e, c.q) * c.qd + sp.diff(e, c.qd) * c.qdd for c in coords)
                    + sp.diff(e, g("Omega")) * g("Omega_dot"))
    for c in coords:
        rows.append(dt(sp.diff(T, c.qd)) - sp.diff(T, c.q) + sp.diff(V, c.q) + sp.diff(D, c.qd) - Q[c.q])
    return rows


@pytest.mark.slow
def test_composition_equals_whole_system_derivation(rng):
    st = Structure(n_blades=3, n_modes=2, missing=(), n_balls=2, form="exact")
    composed = derive(st)
    whole = _whole_system_residual(st)
    symbols = set(composed.parameters) | set(composed.integral_symbols)
    symbols |= {s for c in composed.coordinates for s in (c.q, c.qd, c.qdd)}
    for e in whole:
        assert e.free_symbols <= symbols
    for trial in range(3):
        point = {s: sp.Float(rng.uniform(-1, 1), 30) for s in symbols}
        for a, b in zip(composed.residual, whole):
            va, vb = a.xreplace(point).evalf(30), b.xreplace(point).evalf(30)
            assert abs(va - vb) <= 1e-20 * max(1, abs(vb))


# -- bad structures ----------------------------------------------------------------------


@pytest.mark.parametrize("kw, text", [
    (dict(n_modes=0), "n_modes"),
    (dict(n_modes=6), "n_modes"),
    (dict(n_blades=0), "n_blades"),
    (dict(missing=(9,)), "missing blade 9"),
    (dict(missing=(2, 2)), "given twice"),
    (dict(n_blades=2, missing=(1, 2)), "no blades"),
    (dict(n_balls=-1), "n_balls"),
    (dict(form="approx"), "form"),
])
def test_bad_structure(kw, text):
    with pytest.raises(StructureError, match=text):
        Structure(**kw)


def test_template_rows_are_polynomials_in_named_integrals():
    t = components.blade(3, "paper")
    names = {k.paper_name for row in t.rows for k in row.terms if k is not None and not k.has_closed_form}
    assert names <= set("ABCDFGH")
