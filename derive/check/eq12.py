"""The paper form's split of Eq. (12): M q_dd + C q_d + K q = F, and its subsystems.

The paper form is linear in the small coordinates s (v_h, w_h, phi, blade modes and
their rates) and exact in the ball angles and rates.  Its residual E therefore splits as

    M       = dE/dq_dd
    C_s     = dG/ds_d,  K_s = dG/ds              (G = E - M q_dd, affine in s)
    C_ball  = dG0/dphi_b_d at phi_b_d = 0        (G0 = G at s = 0)
    K_ball  = 0
    F       = -(G0 - C_ball phi_b_d)

so that E = M q_dd + C q_d + K q - F identically at a constant speed (Omega_dot = 0, the
paper's case; the Omega_dot terms of a varying speed are not part of Eq. 12).  This is the paper's convention: the
centrifugal ball force m_b R_b (Omega + phi_b_d)^2 is split into F_AB (Omega^2 + phi_b_d^2)
and C_AB (the 2 Omega phi_b_d part), and K_AB has no ball columns.

Subsystems (Eq. 12b): "blisk" = hub + blade inertia/elasticity on [v_h, w_h, phi, eta...],
"aero" = blade drag on the same coordinates, "AB" = balls on [v_h, w_h, phi, phi_b...].
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ..lagrange import Model, assemble
from ..symbols import global_symbol


@dataclass(frozen=True)
class Split:
    coordinates: tuple  # Coordinate objects, rows/cols of the matrices
    M: sp.Matrix
    C: sp.Matrix
    K: sp.Matrix
    F: sp.Matrix


def split(rows, coords, ball_coords=()) -> Split:
    """The split above of residual ``rows`` over ``coords`` (balls: ``ball_coords``)."""
    # The paper holds the speed constant: its Eq. (12) is the residual at Omega_dot = 0.
    steady = {global_symbol("Omega_dot"): 0}
    E = sp.Matrix([sp.expand(e.xreplace(steady)) for e in rows])
    balls = {c.q for c in ball_coords}
    small = [c for c in coords if c.q not in balls]
    ball = [c for c in coords if c.q in balls]
    n = len(coords)
    # E is linear in q_dd: M's rows are its slopes there and G its value at q_dd = 0
    M, G = sp.zeros(n, n), sp.zeros(n, 1)
    col = {c.qdd: j for j, c in enumerate(coords)}
    for i in range(n):
        G[i], slopes = _at_zero(E[i], set(col))
        for x, slope in slopes.items():
            M[i, col[x]] = slope
    C, K = sp.zeros(n, n), sp.zeros(n, n)
    pos = {c.q: i for i, c in enumerate(coords)}
    where = {c.qd: (C, pos[c.q]) for c in small} | {c.q: (K, pos[c.q]) for c in small}
    G0 = sp.zeros(n, 1)
    for i in range(n):
        G0[i], slopes = _at_zero(G[i], set(where))
        for x, slope in slopes.items():
            mat, j = where[x]
            mat[i, j] = slope
    rest = G0
    zero_rates = {c.qd: 0 for c in ball}
    for c in ball:
        col = G0.diff(c.qd).xreplace(zero_rates)
        C[:, pos[c.q]] = col
        rest = rest - col * c.qd
    F = -rest.applyfunc(sp.expand)
    return Split(tuple(coords), M.applyfunc(sp.expand), C.applyfunc(sp.expand), K.applyfunc(sp.expand), F)


def _at_zero(e: sp.Expr, small: set) -> tuple[sp.Expr, dict]:
    """(e, {x: de/dx}) at every x of ``small`` = 0, for an expanded sum ``e``: term by term, as
    ``e.xreplace(zero)`` and ``e.diff(x).xreplace(zero)`` give them (the same expressions), ten
    times faster than differentiating the whole sum once per coordinate."""
    zero = {x: 0 for x in small}
    const, slopes = [], {}
    for term in sp.Add.make_args(e):
        present = term.free_symbols & small
        if not present:
            const.append(term)
            continue
        if len(present) == 1:
            (x,) = present
            coeff, rest = term.as_independent(x, as_Add=False)
            if rest == x:  # linear: the slope is its coefficient, nothing at zero
                slopes.setdefault(x, []).append(coeff)
                continue
            if rest.is_Pow and rest.base == x and rest.exp.is_Integer and rest.exp >= 2:
                continue  # x^k, k >= 2: zero, and so is its slope
        for x in present:  # any other term: differentiated and evaluated
            slopes.setdefault(x, []).append(term.diff(x).xreplace(zero))
        const.append(term.xreplace(zero))
    return sp.Add(*const), {x: sp.Add(*parts) for x, parts in slopes.items()}


def _subsystem_coords(model: Model, kind: str):
    n_hub = 3
    n_blade = model.n_dof - n_hub - model.structure.n_balls
    if kind == "AB":
        return model.coordinates[:n_hub] + model.coordinates[n_hub + n_blade:]
    return model.coordinates[: n_hub + n_blade]


def eq12(model: Model) -> dict[str, sp.Matrix]:
    """The paper's M, C, K, F and the subsystem pieces M_blisk ... F_AB.

    Only for the paper form (the exact form is not linear in the small coordinates).
    Keys: "M", "C", "K", "F" (whole system), and "M_blisk", "C_blisk", "K_blisk",
    "F_imb", "C_aero", "K_aero", "F_aero", "M_aero", "M_AB", "C_AB", "K_AB", "F_AB".
    """
    if model.structure.form != "paper":
        raise ValueError("the Eq. (12) split exists only for form = 'paper'")
    balls = model.coordinates[model.n_dof - model.structure.n_balls:]
    out = {}
    whole = split(model.residual, model.coordinates, balls)
    out.update(M=whole.M, C=whole.C, K=whole.K, F=whole.F)
    groups = {"blisk": ("hub", "blade"), "aero": ("drag",), "AB": ("ball",)}
    for name, kinds in groups.items():
        coords = _subsystem_coords(model, "AB" if name == "AB" else "blisk")
        pieces = [p for p in model.pieces if p.kind in kinds]
        s = split(assemble(coords, pieces), coords, balls if name == "AB" else ())
        force = {"blisk": "F_imb", "aero": "F_aero", "AB": "F_AB"}[name]
        out.update({f"M_{name}": s.M, f"C_{name}": s.C, f"K_{name}": s.K, force: s.F})
    return out


def subsystem_coordinates(model: Model) -> dict[str, tuple]:
    """Row/column coordinates of the blisk/aero and AB matrices."""
    return {"blisk": _subsystem_coords(model, "blisk"), "AB": _subsystem_coords(model, "AB")}
