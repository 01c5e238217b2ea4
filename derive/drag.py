"""The exact form's blade drag, emitted with precomputed numeric coefficients: a table of triple
integrals (bilinear forms) or a Gauss-Legendre rule on the blade, whichever is cheaper.

The drag of blade i (Eq. 8a, exact kinematics, ``components.blade_drag(n, "exact")``) is

    Q_k = -c_d int_0^L v_n(x)^2 lever_k(x) dx,
    v_n     = p3 + (r - s) rate + w_d,          (r = R_h + x, s = eta^T S eta / 2, w_d = Phi . eta_d)
    lever   = [-sin psi, cos psi, r - s + v_h cos psi + w_h sin psi, Phi_1 .. Phi_n]   (v_h, w_h, phi, eta).

On the unit blade (x = L xi, Phi_j(x) = phi_j(xi), S_jl(x) = S_hat_jl(xi) / L) both v_n and the
levers are combinations of one basis of fields,

    g = [1, xi, S_hat_jl (j <= l), phi_j]             (nb = 2 + n(n+1)/2 + n functions),

with state-dependent coefficients (``coefficients``).

The table.  Q_k = -c_d L sum_c lambda_kc u_c,   u_c = sum_ab c_a c_b T_abc,   T_abc = int_0^1 g_a g_b g_c dxi,

and T is a table of numbers, the same dimensionless integrals (``modes.dimensionless``) that the
symbolic path evaluates per blade as polynomials in R_h and L.  Nothing about the blade's length or
the hub radius is integrated at run time, and the expansion of v_n^2 lever into monomials of degree
up to 6 in eta (what ``components`` derives; 5048 SX instructions for the forces at 3 modes) becomes
1998.  Its cost grows as nb^3 / 2 (the nb (nb + 1) / 2 products c_a c_b, each in nb sums).

The Gauss rule (``_gauss``).  With M nodes xi_m, weights w_m and the node values phi_j(xi_m),
S_hat_jl(xi_m) precomputed (``node_values``),

    Q_k = -c_d L sum_m w_m v_n(xi_m)^2 lever_k(xi_m),

v_n and the twist lever at each node from the state in O(n^2) operations; the Jacobians in closed
form through dv_n(xi_m)/dx (each entry one sum over the nodes).  The table is itself the 120-point
rule of ``modes.dimensionless`` (T_abc = sum_m w_m g_a g_b g_c(xi_m)): at 120 nodes the two agree to
rounding, and fewer nodes suffice because the integrands are entire.  The node count per mode count
(``GAUSS_NODES``): on random states far from the origin (the tests' states: eta ~ 3e-2 m on blades 0.05-0.4 m long) the
largest relative difference to the table, forces and Jacobians alike, falls below 1e-12 at 22, 28
and 34 nodes for 3, 4 and 5 modes, then by a factor ~40 per two nodes; two nodes more (24, 30, 36)
put the truncation under the rounding (measured: 5.7e-14, 6.1e-14, 8.3e-14 over 200 states).

Emitted where it is measured cheaper (SX instructions of the drag alone, ``n_instructions()``,
table -> Gauss rule at the count above; 1 and 2 modes at 12 and 18 nodes):

    modes   forces            Jacobians (dQ/dq, dQ/dqd)
    1         171 ->   285      303 ->  609     table
    2         610 ->   613      875 -> 1494     table
    3        1998 ->  1146     2509 -> 3072     Gauss forces, table Jacobians
    4        5651 ->  1938     6576 -> 5559     Gauss
    5       14006 ->  3043    15578 -> 9171     Gauss

At 3 modes the two parts use different schemes; the Jacobians are then those of the table's forces,
which differ from the rule's by ~1e-13 relative.  Per blade at 5 modes (inertia + drag): blade_blocks
20103 -> 9261 instructions, blade_jacobian 26232 -> 19952.  Whole models, bare C, table -> Gauss rule
(one blade lost, 2 balls; medians): 64 blades x 5 modes rhs 297 -> 145 us, dynamic_residual 282 -> 130,
residual_jacobian 417 -> 330 (its blade inertia part is unchanged), rhs_jacobian 2.49 -> 2.25 ms (mostly
M^-1 dE/dx); 8 x 5 rhs 33.7 -> 16.5 us; 8 x 3 rhs 4.1 -> 3.0 us, dynamic_residual 3.9 -> 2.7 us.

Every number baked into the emitted drag (the table's entries, the nodes, weights and node values of the
rule) comes from ``modes``, computed in mpmath and rounded once to a float, and is combined here only by
single IEEE operations on Python floats: the emitted constants are the same bits on every CPU.

The values equal the symbolic derivation's to rounding (a test checks 1e-12 relative, 1-3 modes;
the Gauss rule against the table at 3-5 modes); the symbolic path stays selectable
(``emit.component_functions(..., symbolic_drag=True)``), and each scheme through ``rule``.
"""

from __future__ import annotations

from functools import lru_cache
from itertools import combinations_with_replacement

import casadi as ca
import numpy as np

from . import modes
from .symbols import BLADE_PARAMETERS, GLOBAL_PARAMETERS

#: Gauss-Legendre nodes of the drag's forces and of their Jacobians, per mode count (``_gauss``); a mode
#: count not listed uses the table.  Chosen by measurement (module docstring).
GAUSS_NODES: dict[str, dict[int, int]] = {"force": {3: 24, 4: 30, 5: 36}, "jacobian": {4: 30, 5: 36}}

_G = [n for n, _, _ in GLOBAL_PARAMETERS]
_B = [n for n, _, _ in BLADE_PARAMETERS]


def basis(n_modes: int) -> list[tuple[int, tuple, tuple]]:
    """The fields g as (xi power, mode factors, strain factors): 1, xi, S_hat_jl (j <= l), phi_j."""
    out = [(0, (), ()), (1, (), ())]
    out += [(0, (), ((j, l),)) for j in range(1, n_modes + 1) for l in range(j, n_modes + 1)]
    out += [(0, (j,), ()) for j in range(1, n_modes + 1)]
    return out


@lru_cache(maxsize=None)
def triple_table(n_modes: int) -> np.ndarray:
    """T[c, k] = (2 - [a == b]) int_0^1 g_a g_b g_c dxi for the k-th pair a <= b (``pairs``).

    Shape (len(basis), len(pairs)); the factor 2 counts the pair (a, b) and (b, a) once."""
    g = basis(n_modes)
    pairs = list(combinations_with_replacement(range(len(g)), 2))
    T = np.empty((len(g), len(pairs)))
    for k, (a, b) in enumerate(pairs):
        for c in range(len(g)):
            m = g[a][0] + g[b][0] + g[c][0]
            f = g[a][1] + g[b][1] + g[c][1]
            s = g[a][2] + g[b][2] + g[c][2]
            T[c, k] = (1.0 if a == b else 2.0) * modes.dimensionless(m, tuple(sorted(f)), tuple(sorted(s)))
    return T


def coefficients(n_modes: int, q, qd, p_global, p_blade):
    """(c, lever_twist, sigma): the basis coefficients of v_n and of the twist lever, and
    sigma_jl = eta_j eta_l (1/2 on the diagonal), so that s = sum sigma_jl S_jl.

    ``q``, ``qd``: [v_h, w_h, phi, eta_1..n] and their rates (m, rad, m/s, rad/s)."""
    Om, R_h = p_global[_G.index("Omega")], p_global[_G.index("R_h")]
    psi, L = p_blade[_B.index("psi")], p_blade[_B.index("L")]
    v, w = q[0], q[1]
    eta, eta_d = [q[3 + j] for j in range(n_modes)], [qd[3 + j] for j in range(n_modes)]
    rate = Om + qd[2]
    cp, sn = ca.cos(psi), ca.sin(psi)
    h2, h3 = qd[0] - rate * w, qd[1] + rate * v  # absolute rate of the hub centre, frame h
    p3 = -sn * h2 + cp * h3
    sigma = [(0.5 if j == l else 1.0) * eta[j] * eta[l] for j in range(n_modes) for l in range(j, n_modes)]
    c = [p3 + R_h * rate, rate * L] + [-(rate / L) * s for s in sigma] + eta_d
    lever = [R_h + v * cp + w * sn, L] + [-s / L for s in sigma]
    return c, lever, sigma, (cp, sn, L)


def scheme(n_modes: int, rule="auto", output: str = "force"):
    """The scheme of ``force`` or ``jacobians`` (``output``): "table", or the number of Gauss nodes
    ("auto": ``GAUSS_NODES[output]``, else the table)."""
    if rule == "auto":
        return GAUSS_NODES[output].get(n_modes, "table")
    if rule != "table" and not (isinstance(rule, int) and rule > 0):
        raise ValueError(f"drag rule must be 'auto', 'table' or a node count, not {rule!r}")
    return rule


def force(n_modes: int, q, qd, p_global, p_blade, rule="auto") -> ca.SX:
    """Q (3 + n_modes), the generalised drag forces on [v_h, w_h, phi, eta_1..n] (N, N, N m, N).

    ``rule``: "table", a number of Gauss nodes, or "auto" (``GAUSS_NODES["force"]``, else the table)."""
    scheme_ = scheme(n_modes, rule)
    if scheme_ != "table":
        return _gauss(n_modes, q, qd, p_global, p_blade, scheme_, jacobian=False)
    c, lever, _, (cp, sn, L) = coefficients(n_modes, q, qd, p_global, p_blade)
    T = triple_table(n_modes)
    nb = len(c)
    pairs = list(combinations_with_replacement(range(nb), 2))
    prod = [c[a] * c[b] for a, b in pairs]
    u = []
    for row in T:
        acc = 0
        for k, t in enumerate(row):
            if t != 0.0:
                acc = acc + float(t) * prod[k]
        u.append(acc)
    scale = -p_global[_G.index("c_d")] * L
    twist = sum((lever[i] * u[i] for i in range(len(lever))), ca.SX(0))
    Q = [scale * (-sn) * u[0], scale * cp * u[0], scale * twist]
    Q += [scale * u[nb - n_modes + j] for j in range(n_modes)]
    return ca.vertcat(*Q)


@lru_cache(maxsize=None)
def full_table(n_modes: int) -> np.ndarray:
    """T[a, b, c] = int_0^1 g_a g_b g_c dxi, fully symmetric, shape (len(basis),) * 3."""
    g = basis(n_modes)
    nb = len(g)
    T = np.empty((nb, nb, nb))
    for a, b, c in combinations_with_replacement(range(nb), 3):
        m = g[a][0] + g[b][0] + g[c][0]
        f = tuple(sorted(g[a][1] + g[b][1] + g[c][1]))
        s = tuple(sorted(g[a][2] + g[b][2] + g[c][2]))
        val = modes.dimensionless(m, f, s)
        for i, j, k in {(a, b, c), (a, c, b), (b, a, c), (b, c, a), (c, a, b), (c, b, a)}:
            T[i, j, k] = val
    return T


def jacobians(n_modes: int, q, qd, p_global, p_blade, rule="auto") -> tuple[ca.SX, ca.SX]:
    """(dQ/dq, dQ/dqd), each (3 + n_modes) x (3 + n_modes); ``q`` and ``qd`` must be SX symbols.

    ``rule`` as for ``force`` ("auto": ``GAUSS_NODES["jacobian"]``); the Gauss rule's derivatives are ``_gauss``'s closed forms.  The table's:
    by the chain rule through the basis coefficients: du_c/dc_a = 2 sum_b T_abc c_b (one
    symmetric matrix, about 1/4 of the operations of AD through ``force``), and dc/dx, d lever/dx
    from CasADi on the short coefficient expressions."""
    scheme_ = scheme(n_modes, rule, "jacobian")
    if scheme_ != "table":
        return _gauss(n_modes, q, qd, p_global, p_blade, scheme_, jacobian=True)
    c, lever, _, (cp, sn, L) = coefficients(n_modes, q, qd, p_global, p_blade)
    T = full_table(n_modes)
    nb = len(c)
    J = [[None] * nb for _ in range(nb)]  # J[c][a] = du_c / dc_a, symmetric
    for i in range(nb):
        for a in range(i, nb):
            acc = 0
            for b in range(nb):
                if T[a, b, i] != 0.0:
                    acc = acc + 2.0 * float(T[a, b, i]) * c[b]
            J[i][a] = J[a][i] = acc
    u = [0.5 * sum((J[i][a] * c[a] for a in range(nb)), ca.SX(0)) for i in range(nb)]
    nl = len(lever)
    # rows of du/dc combined with each generalised coordinate's lever: v_h, w_h -> u_1; phi -> lever . u; eta_j -> u_phi_j
    twist_row = [sum((lever[i] * J[i][a] for i in range(nl)), ca.SX(0)) for a in range(nb)]
    rows = [[-sn * J[0][a] for a in range(nb)], [cp * J[0][a] for a in range(nb)], twist_row]
    rows += [J[nb - n_modes + j] for j in range(n_modes)]
    R = ca.vertcat(*[ca.horzcat(*r) for r in rows])  # (3 + n) x nb
    cv, lv = ca.vertcat(*c), ca.vertcat(*lever)
    scale = -p_global[_G.index("c_d")] * L
    out = []
    for x in (q, qd):
        dlever = ca.jacobian(lv, x)  # nl x (3 + n)
        extra = ca.SX.zeros(3 + n_modes, x.shape[0])
        extra[2, :] = ca.horzcat(*u[:nl]) @ dlever
        out.append(scale * (R @ ca.jacobian(cv, x) + extra))
    return out[0], out[1]


@lru_cache(maxsize=None)
def node_values(n_modes: int, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xi, w, phi, S): the ``order``-point Gauss-Legendre rule on the unit blade, phi[m, j] = phi_j(xi_m)
    and S[m, j, l] = S_hat_jl(xi_m) (symmetric in j, l).  Each value computed in mpmath and rounded
    once (``modes``): the same bits on every CPU."""
    xi, w = modes.gauss_legendre(order)
    phi = np.array([modes.shape_at_nodes(j, order) for j in range(1, n_modes + 1)]).T.reshape(order, n_modes)
    S = np.empty((order, n_modes, n_modes))
    for j in range(n_modes):
        for l in range(j, n_modes):
            S[:, j, l] = S[:, l, j] = modes.strain_at_nodes(j + 1, l + 1, order)
    return xi, w, phi, S


def _sum(terms):
    acc = terms[0]
    for t in terms[1:]:
        acc = acc + t
    return acc


def _gauss(n_modes: int, q, qd, p_global, p_blade, order: int, jacobian: bool):
    """The drag by the ``order``-point Gauss rule: Q, or (dQ/dq, dQ/dqd) in closed form.

    At node m: s_m = sum_(j<=l) S_hat_jl sigma_jl = z_m . eta / 2 (z_mi = sum_l S_hat_il eta_l = ds_m/deta_i),
    r_m = R_h + L xi_m - s_m / L, the normal velocity v_m = p3 + rate r_m + sum_j phi_j eta_d_j and the
    twist lever tw_m = r_m + v_h cos psi + w_h sin psi;

        Q = -c_d L sum_m w_m v_m^2 [-sin psi, cos psi, tw_m, phi_1 .. phi_n].

    The derivatives: dv_m/d(v_h, w_h, eta_i) = rate (cos psi, sin psi, -z_mi / L), dv_m/d(v_h', w_h',
    phi', eta_i') = (-sin psi, cos psi, tw_m, phi_i), and, for the twist row, dtw_m/d(v_h, w_h, eta_i) =
    (cos psi, sin psi, -z_mi / L); so each entry is one sum over the nodes."""
    n = n_modes
    xi, wts, PHI, S = node_values(n, order)
    Om, R_h, c_d = (p_global[_G.index(k)] for k in ("Omega", "R_h", "c_d"))
    psi, L = p_blade[_B.index("psi")], p_blade[_B.index("L")]
    v, w = q[0], q[1]
    eta, eta_d = [q[3 + j] for j in range(n)], [qd[3 + j] for j in range(n)]
    rate = Om + qd[2]
    cp, sn = ca.cos(psi), ca.sin(psi)
    p3 = -sn * (qd[0] - rate * w) + cp * (qd[1] + rate * v)
    base = cp * v + sn * w
    inv_L = 1.0 / L
    pairs = [(j, l) for j in range(n) for l in range(j, n)]
    sigma = [(0.5 if j == l else 1.0) * eta[j] * eta[l] for j, l in pairs]
    U = T = 0  # sum w v^2, sum w v^2 tw
    P = [0] * n  # sum w v^2 phi_j
    # Jacobian sums, h = w v and g = h (rate tw + v / 2) (the twist row's d(v^2 tw)/2 over dv/d(v_h, w_h, eta)):
    A0 = At = D = G0 = 0  # sum h, h tw, h tw^2, g
    Aj, E, B0, Bg = ([0] * n for _ in range(4))  # sum h phi_j, h tw phi_j, h z_i, g z_i
    Bj = [[0] * n for _ in range(n)]  # sum h phi_j z_i
    F = [[0] * n for _ in range(n)]  # sum h phi_j phi_i (j <= i)
    for m in range(order):
        # node constants as SX nodes, each built once (SX does not merge equal constants)
        phi_m = [ca.SX(float(x)) for x in PHI[m]]
        S_m = [[None] * n for _ in range(n)]
        for j, l in pairs:
            S_m[j][l] = S_m[l][j] = ca.SX(float(S[m, j, l]))
        if jacobian:
            z = [_sum([S_m[i][l] * eta[l] for l in range(n)]) for i in range(n)]
            s_m = 0.5 * _sum([z[i] * eta[i] for i in range(n)])
        else:
            s_m = _sum([S_m[j][l] * x for (j, l), x in zip(pairs, sigma)])
        r_m = (R_h + float(xi[m]) * L) - s_m * inv_L
        v_m = p3 + rate * r_m + _sum([phi_m[j] * eta_d[j] for j in range(n)])
        tw_m = base + r_m
        h_m = float(wts[m]) * v_m  # w_m v_m
        if not jacobian:
            e_m = h_m * v_m  # w_m v_m^2
            U, T = U + e_m, T + e_m * tw_m
            P = [P[j] + phi_m[j] * e_m for j in range(n)]
            continue
        ht = h_m * tw_m
        g_m = h_m * (rate * tw_m + 0.5 * v_m)
        hz = [h_m * z[i] for i in range(n)]
        A0, At, D, G0 = A0 + h_m, At + ht, D + ht * tw_m, G0 + g_m
        for i in range(n):
            Aj[i] = Aj[i] + phi_m[i] * h_m
            E[i] = E[i] + phi_m[i] * ht
            B0[i] = B0[i] + hz[i]
            Bg[i] = Bg[i] + g_m * z[i]
            for j in range(n):
                Bj[j][i] = Bj[j][i] + phi_m[j] * hz[i]
                if j <= i:
                    F[j][i] = F[j][i] + (float(PHI[m, j]) * float(PHI[m, i])) * h_m
    scale = -c_d * L
    if not jacobian:
        return ca.vertcat(*[scale * x for x in [-sn * U, cp * U, T] + P])
    # rows by lever: v_h, w_h -> (-sin psi, cos psi) x 1; phi -> tw; eta_j -> phi_j.  Factor 2: d(v^2) = 2 v dv
    dv_q = (cp * rate, sn * rate)  # dv/dv_h, dv/dw_h
    k_eta = -rate * inv_L  # dv/deta_i = k_eta z_i
    one_q = [A0 * dv_q[0], A0 * dv_q[1], 0] + [k_eta * B0[i] for i in range(n)]
    one_qd = [-sn * A0, cp * A0, At] + Aj
    Jq = [[-sn * x for x in one_q], [cp * x for x in one_q], [cp * G0, sn * G0, 0] + [-inv_L * x for x in Bg]]
    Jq += [[Aj[j] * dv_q[0], Aj[j] * dv_q[1], 0] + [k_eta * Bj[j][i] for i in range(n)] for j in range(n)]
    Jqd = [[-sn * x for x in one_qd], [cp * x for x in one_qd], [-sn * At, cp * At, D] + E]
    Jqd += [[-sn * Aj[j], cp * Aj[j], E[j]] + [F[min(i, j)][max(i, j)] for i in range(n)] for j in range(n)]
    two = 2.0 * scale
    mat = lambda rows: ca.vertcat(*[ca.horzcat(*[two * x for x in r]) for r in rows])
    return mat(Jq), mat(Jqd)
