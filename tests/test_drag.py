"""The exact form's drag from the numeric triple-product table (derive/drag.py) against the
expanded symbolic derivation it replaces (``symbolic_drag=True``, the emission path before), and
the Gauss-Legendre rule (3-5 modes) against the table."""

from __future__ import annotations

import numpy as np
import pytest

from autobal.derive import drag, emit as emit_sx, modes
from autobal.structure import Structure
from autobal.parameters import BLADE_PARAMETERS, GLOBAL_PARAMETERS

from conftest import model_of, params

REL = 1e-12


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _random_blade_args(rng, n):
    """Inputs of <kind>_blocks / _jacobian: far from the origin, so every term of the drag counts."""
    pg = np.abs(rng.normal(size=len(GLOBAL_PARAMETERS))) + 0.1
    pg[0] = rng.uniform(100.0, 2000.0)  # Omega, rad/s
    pb = np.array([rng.uniform(0.0, 2 * np.pi), rng.uniform(0.05, 0.4), rng.uniform(0.5, 3.0), rng.uniform(10, 500)])
    return [rng.normal(size=3) * 1e-3, rng.normal(size=3) * 0.1, rng.normal(size=n) * 3e-2, rng.normal(size=n),
            rng.normal(size=3 + n), pg, pb]


@pytest.mark.parametrize("n_modes", [1, 2, 3])
def test_blade_component_matches_symbolic_drag(n_modes, rng):
    st = Structure(n_blades=2, n_modes=n_modes, missing=(), n_balls=0, form="exact")
    new = emit_sx.component_functions(st)["blade"]
    old = emit_sx.component_functions(st, symbolic_drag=True)["blade"]
    worst = {}
    for _ in range(25):
        args = _random_blade_args(rng, n_modes)
        for name in ("blocks", "jacobian"):
            for a, b in zip(new[name](*args), old[name](*args)):
                worst[name] = max(worst.get(name, 0.0), _rel(a, b))
    assert worst["blocks"] < REL and worst["jacobian"] < REL, worst


def test_drag_alone_matches_and_is_not_zero(rng):
    """The drag share itself (not only blade inertia + drag) agrees, and is a sizeable force."""
    import casadi as ca

    from autobal.derive import components

    n = 3
    c = emit_sx.ComponentSX("d", [components.blade_drag(n, "exact")])
    c_old = emit_sx.ComponentSX("d", [components.blade_drag(n, "exact")], symbolic_drag=True)
    f_new = ca.Function("f", c.args, [c.force, c.dE_dq, c.dE_dqd])
    f_old = ca.Function("f", c_old.args, [c_old.force, c_old.dE_dq, c_old.dE_dqd])
    for _ in range(10):
        args = _random_blade_args(rng, n)
        for a, b in zip(f_new(*args), f_old(*args)):
            assert np.max(np.abs(np.array(b))) > 0
            assert _rel(a, b) < REL


def test_system_rhs_and_jacobian_match_symbolic_drag(rng):
    """f and df/dx of a whole system (3 blades, one lost, 2 balls) on random states."""
    model = model_of(n_blades=3, n_modes=3, missing=(2,), n_balls=2, form="exact")
    new, old = emit_sx.functions(model), emit_sx.functions(model, symbolic_drag=True)
    p = params(model.structure)
    for _ in range(10):
        x = rng.normal(size=2 * model.n_dof) * np.r_[np.full(model.n_dof, 1e-3), np.full(model.n_dof, 1e-1)]
        for name in ("rhs", "rhs_jacobian", "static_residual", "static_jacobian"):
            arg = x if name.startswith("rhs") else x[:model.n_dof]
            assert _rel(new[name](arg, p), old[name](arg, p)) < REL, name


def test_triple_table_is_the_dimensionless_integrals():
    """Entries are modes.dimensionless of the merged factors (the symmetric table and the pair table agree)."""
    n = 2
    T, P = drag.full_table(n), drag.triple_table(n)
    g = drag.basis(n)
    assert np.allclose(T, T.transpose(1, 0, 2)) and np.allclose(T, T.transpose(2, 1, 0))
    # int_0^1 phi_1 phi_1 xi dxi: pair (phi_1, phi_1), c = xi
    a = g.index((0, (1,), ()))
    assert T[a, a, 1] == pytest.approx(modes.dimensionless(1, (1, 1)), rel=1e-15)
    k = [(i, j) for i in range(len(g)) for j in range(i, len(g))].index((a, a))
    assert P[1, k] == T[a, a, 1]


def _drag_function(n, rule):
    import casadi as ca

    q, qd = ca.SX.sym("q", 3 + n), ca.SX.sym("qd", 3 + n)
    pg, pb = ca.SX.sym("pg", len(GLOBAL_PARAMETERS)), ca.SX.sym("pb", len(BLADE_PARAMETERS))
    outs = [drag.force(n, q, qd, pg, pb, rule), *drag.jacobians(n, q, qd, pg, pb, rule)]
    return ca.Function("drag", [q, qd, pg, pb], outs)


def _worst(n, rules, rng, states=40):
    """Max relative difference of (Q, dQ/dq, dQ/dqd) between the two rules on random blade states."""
    f, g = (_drag_function(n, r) for r in rules)
    worst = [0.0, 0.0, 0.0]
    for _ in range(states):
        a = _random_blade_args(rng, n)
        args = (np.r_[a[0], a[2]], np.r_[a[1], a[3]], a[5], a[6])
        worst = [max(w, _rel(x, y)) for w, x, y in zip(worst, f(*args), g(*args))]
    return worst


@pytest.mark.parametrize("n_modes", [3, 4, 5])
def test_gauss_rule_matches_table(n_modes, rng):
    """At the emitted node counts, the Gauss rule's forces and Jacobians equal the table's to 1e-12
    relative (the Jacobians at the force's count where they stay on the table)."""
    M = drag.GAUSS_NODES["force"][n_modes]
    assert drag.GAUSS_NODES["jacobian"].get(n_modes, M) == M
    worst = _worst(n_modes, ("table", M), rng)
    assert max(worst) < REL, worst


def _rule_error(n, M) -> float:
    """max |sum_m w_m g_a g_b g_c (xi_m) - T_abc| / (|g_a| |g_b| |g_c|) (L2 norms): the rule's error on the
    table, each basis field at unit size (independent of any state)."""
    xi, w, phi, S = drag.node_values(n, M)
    G = np.array([xi**p * np.prod([phi[:, j - 1] for j in f], axis=0) * np.prod([S[:, j - 1, l - 1] for j, l in s], axis=0)
                  for p, f, s in drag.basis(n)]).T
    T = drag.full_table(n)
    norm = np.sqrt(np.einsum("m,ma->a", w, G**2))
    err = np.abs(np.einsum("m,ma,mb,mc->abc", w, G, G, G) - T)
    return float((err / np.einsum("a,b,c->abc", norm, norm, norm)).max())


@pytest.mark.parametrize("n_modes", [3, 4, 5])
def test_node_counts_converged_not_padded(n_modes):
    """At the emitted count the rule's error on the table is at rounding (< 1e-12); four nodes fewer it is not."""
    M = drag.GAUSS_NODES["force"][n_modes]
    assert _rule_error(n_modes, M) < 1e-12
    assert _rule_error(n_modes, M - 4) > 1e-12


def test_emitted_scheme_per_mode_count():
    """The table at 1-2 modes (and for the Jacobians at 3), the Gauss rule above, as documented."""
    assert [drag.scheme(n, "auto", "force") for n in range(1, 6)] == ["table", "table", 24, 30, 36]
    assert [drag.scheme(n, "auto", "jacobian") for n in range(1, 6)] == ["table", "table", "table", 30, 36]
    with pytest.raises(ValueError):
        drag.scheme(3, "gauss")


@pytest.mark.parametrize("n_modes,order", [(1, 5), (3, 7), (5, 9)])
def test_gauss_jacobians_are_the_derivatives_of_its_forces(n_modes, order, rng):
    """The closed-form derivatives equal CasADi's AD of the same rule's forces (any order)."""
    import casadi as ca

    n = n_modes
    q, qd = ca.SX.sym("q", 3 + n), ca.SX.sym("qd", 3 + n)
    pg, pb = ca.SX.sym("pg", len(GLOBAL_PARAMETERS)), ca.SX.sym("pb", len(BLADE_PARAMETERS))
    Q = drag.force(n, q, qd, pg, pb, order)
    f = ca.Function("f", [q, qd, pg, pb], [*drag.jacobians(n, q, qd, pg, pb, order),
                                           ca.jacobian(Q, q), ca.jacobian(Q, qd)])
    for _ in range(10):
        a = _random_blade_args(rng, n)
        Jq, Jqd, Aq, Aqd = f(np.r_[a[0], a[2]], np.r_[a[1], a[3]], a[5], a[6])
        assert _rel(Jq, Aq) < 1e-13 and _rel(Jqd, Aqd) < 1e-13


def test_gauss_rule_at_the_table_order_is_the_table(rng):
    """The table is modes.dimensionless's 120-point rule: the 120-node Gauss emission reproduces it to rounding."""
    assert max(_worst(2, ("table", modes.OUTER_ORDER), rng, states=5)) < 1e-14
