"""Emission: a derived model -> CasADi Functions (one per registry entry) and C sources.

Each component template (hub, blade with its drag, ball) is translated from sympy to
SX once, as CasADi Functions of its own coordinates and the parameters.  The system is
composed at the MX level by calling these Functions for every blade and ball on slices
of the state.  The generated C therefore holds one copy of each component's code,
whatever the number of blades: its size and compile time do not grow with N_b.

The mass matrix is an arrowhead: every blade and ball couples to the hub (v_h, w_h,
phi) and to nothing else.  ``rhs`` solves M q_dd = F by the Schur complement on the
hub block: O(N_b N_m^3) operations instead of O(N^3).
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from . import components, drag, modes
from .integrals import parse_integral_symbol, BladeIntegral
from .lagrange import Model
from ..registry import REGISTRY, sizes
from ..parameters import GLOBAL_PARAMETERS, BLADE_PARAMETERS
from .symbols import blade_symbols, global_symbol
from .translate import Translator

N_GLOBAL = len(GLOBAL_PARAMETERS)
N_BLADE = len(BLADE_PARAMETERS)


def _hat(m, f, s, c) -> float:
    return modes.dimensionless(m, f, s, c)


HUB = [0, 1, 2]


class _PowerTable:
    """base^k for SX bases, each power built once (SX does not merge repeated subtrees)."""

    def __init__(self):
        self._memo = {}

    def __call__(self, base, k: int):
        if k == 0:
            return 1.0
        key = (id(base), k)
        if key not in self._memo:
            if k == 1:
                self._memo[key] = base
            elif k < 0:
                self._memo[key] = 1.0 / self(base, -k)
            else:
                self._memo[key] = self(base, k - 1) * base
        return self._memo[key]


class ComponentSX:
    """A component kind translated to SX Functions of its own slice of the state.

    Inputs (all kinds): q_hub (3), qd_hub (3), q_own (n), qd_own (n), qdd (3 + n),
    p_global, p_blade.  Blocks are over [hub; own] coordinates.  Named integrals become
    polynomials in R_h and the blade's L with the dimensionless mode integrals as
    constants (``integrals.BladeIntegral.scaled``).  Derivatives are the exact polynomial
    derivatives of the derivation, in Horner form, not AD of the emitted graph (which
    is several times larger).  The exact form's drag is the exception: its forces are
    bilinear forms over a numeric table of blade integrals or, at 3-5 modes, a Gauss-Legendre
    rule on the blade (``drag.force``; for the forces at 3 modes 2.5x and 4.4x fewer
    operations than the expanded polynomial), their derivatives by the chain rule (``drag.jacobians``);
    ``symbolic_drag=True`` keeps the expanded derivation.
    """

    INPUTS = ["q_hub", "qd_hub", "q_own", "qd_own", "qdd", "p_global", "p_blade"]

    def __init__(self, kind: str, templates: list[components.Template], symbolic_drag: bool = False):
        self.kind = kind
        n = len(templates[0].coordinates) - 3
        self.n_own = n
        self.args = [ca.SX.sym("q_hub", 3), ca.SX.sym("qd_hub", 3), ca.SX.sym("q_own", n), ca.SX.sym("qd_own", n),
                     ca.SX.sym("qdd", 3 + n), ca.SX.sym("p_global", N_GLOBAL), ca.SX.sym("p_blade", N_BLADE)]
        qh, qdh, ql, qdl, qdd, pg, pb = self.args
        q, qd = ca.vertcat(qh, ql), ca.vertcat(qdh, qdl)
        zero = lambda: ca.SX.zeros(3 + n, 3 + n)
        self.mass, self.force = zero(), ca.SX.zeros(3 + n)
        self.dE_dq, self.dE_dqd = zero(), zero()
        self.energies = [ca.SX(0), ca.SX(0), ca.SX(0)]
        for t in templates:
            if t.name == "drag_exact" and not symbolic_drag:
                # numeric table or Gauss rule instead of the expanded polynomial (derive/drag.py)
                Q = drag.force(n, q, qd, pg, pb)
                self.force += Q
                dq, dqd = drag.jacobians(n, q, qd, pg, pb)
                self.dE_dq -= dq
                self.dE_dqd -= dqd
                continue
            inst = t.instance(t.label, nested=True)
            tr = Translator(self._values(t, inst, q, qd, qdd, pg, pb))
            self.mass += tr.matrix(inst.mass)
            self.force += ca.vertcat(*[tr(e) for e in inst.forcing])
            jq, jqd = inst.residual_jacobian
            self.dE_dq += tr.matrix(jq)
            self.dE_dqd += tr.matrix(jqd)
            if not t.name.startswith("drag"):
                self.energies = [a + tr(e) for a, e in zip(self.energies, (inst.kinetic, inst.potential, inst.jacobi))]

    @staticmethod
    def _values(template, inst, q, qd, qdd, pg, pb) -> dict:
        values = {}
        for i, c in enumerate(inst.coordinates):
            values.update({c.q: q[i], c.qd: qd[i], c.qdd: qdd[i]})
        values.update({global_symbol(name): pg[i] for i, (name, _, _) in enumerate(GLOBAL_PARAMETERS)})
        if template.label == components.TEMPLATE_BLADE:
            bs = blade_symbols(template.label)
            values.update({bs[name]: pb[i] for i, (name, _, _) in enumerate(BLADE_PARAMETERS)})
            R_h, L = values[global_symbol("R_h")], values[bs["L"]]
            powers = _PowerTable()
            for key in template_integrals(template):
                values[key.symbol(template.label)] = key.scaled(R_h, L, _hat, powers)
        return values

    def functions(self) -> dict[str, ca.Function]:
        """``<kind>_blocks``, ``<kind>_jacobian``, ``<kind>_energy`` and, for leaves, ``<kind>_elim``."""
        kind, n, M, F = self.kind, self.n_own, self.mass, self.force
        fn = lambda name, outs, names: ca.Function(f"{kind}_{name}", self.args, outs, self.INPUTS, names)
        out = {
            "blocks": fn("blocks", [M, F], ["M", "F"]),
            "jacobian": fn("jacobian", [self.dE_dq, self.dE_dqd], ["dE_dq", "dE_dqd"]),
            "energy": fn("energy", self.energies, ["T", "V", "h"]),
        }
        if n:
            # Eliminate the own coordinates: X = M_ll^-1 [M_lh, F_l], S = M_hh - M_hl X.  A
            # function of the blocks only, so the model's expressions are emitted once (in
            # <kind>_blocks) and this stays small.
            Mb, Fb = ca.SX.sym("M", 3 + n, 3 + n), ca.SX.sym("F", 3 + n)
            own = list(range(3, 3 + n))
            Minv = _solve(Mb[own, own], ca.SX.eye(n))
            X = Minv @ ca.horzcat(Mb[own, HUB], Fb[own])
            S = Mb[HUB, HUB] - Mb[HUB, own] @ X[:, :3]
            g = Fb[HUB] - Mb[HUB, own] @ X[:, 3]
            out["elim"] = ca.Function(f"{kind}_elim", [Mb, Fb], [S, g, X, Minv, Mb[HUB, own]],
                                      ["M", "F"], ["S", "g", "X", "M_ll_inv", "M_hl"])
        return out


def template_integrals(template: components.Template):
    """The named blade integrals a template uses (sorted)."""
    keys = set()
    for e in template.rows + (template.kinetic, template.potential, template.jacobi):
        keys |= {k for k in e.terms if k is not None and not k.has_closed_form}
    return sorted(keys)


def _solve(A: ca.SX, B: ca.SX) -> ca.SX:
    if A.shape == (1, 1):
        return B / A
    return ca.solve(A, B)


def component_functions(structure, symbolic_drag: bool = False) -> dict[str, dict[str, ca.Function]]:
    """SX Functions of the hub, the generic blade (inertia + drag) and the generic ball.

    ``symbolic_drag``: the exact form's drag from the expanded sympy derivation (the path before
    ``derive/drag.py``; kept as the tests' oracle) instead of the numeric table or Gauss rule."""
    form, n = structure.form, structure.n_modes
    groups = {"hub": [components.hub(form)]}
    if structure.present:
        groups["blade"] = [components.blade(n, form), components.blade_drag(n, form)]
    if structure.n_balls:
        groups["ball"] = [components.ball(form)]
    return {kind: ComponentSX(kind, ts, symbolic_drag).functions() for kind, ts in groups.items()}


class Composition:
    """The system as MX calls of the component Functions on slices of (x, p).

    State order of ``lagrange.Model``.  The mass matrix is an arrowhead (every blade and
    ball couples to the hub only); M a = b is solved by the Schur complement on the hub
    block, for a vector b (``rhs``) and for a matrix b (``rhs_jacobian``, from
    df2/dx = -M^-1 dE/dx at q_dd = f2, E = M q_dd - F).
    """

    def __init__(self, model: Model, symbolic_drag: bool = False):
        st = model.structure
        self.model, self.N, self.P = model, model.n_dof, len(model.parameters)
        self.fns = component_functions(st, symbolic_drag)
        N = self.N
        self.x, self.qdd, self.p = ca.MX.sym("x", 2 * N), ca.MX.sym("qdd", N), ca.MX.sym("p", self.P)
        self.pg = self.p[:N_GLOBAL]
        self.leaves = []  # (kind, own indices, p_blade)
        for k, b in enumerate(st.present):
            own = list(range(3 + k * st.n_modes, 3 + (k + 1) * st.n_modes))
            self.leaves.append(("blade", own, self.p[N_GLOBAL + N_BLADE * k: N_GLOBAL + N_BLADE * (k + 1)]))
        first_ball = 3 + st.n_modes * len(st.present)
        self.leaves += [("ball", [first_ball + k], ca.MX.zeros(N_BLADE)) for k in range(st.n_balls)]
        self._hub_solvers: dict[int, ca.Function] = {}

    def hub_solve(self, S, G):
        """S^-1 G for the 3 x 3 Schur complement, one SX Function per width of G."""
        k = G.shape[1]
        if k not in self._hub_solvers:
            Ss, Gs = ca.SX.sym("S", 3, 3), ca.SX.sym("G", 3, k)
            name = "hub_solve" if k == 1 else f"hub_solve_{k}"
            self._hub_solvers[k] = ca.Function(name, [Ss, Gs], [_solve(Ss, Gs)], ["S", "G"], ["Y"])
        return self._hub_solvers[k](S, G)

    def _call(self, kind, which, q, qd, own, pb, qdd=None):
        idx = HUB + own
        qdd = ca.MX.zeros(len(idx)) if qdd is None else qdd[idx]
        args = [q[HUB], qd[HUB], q[own] if own else ca.MX(0, 1), qd[own] if own else ca.MX(0, 1), qdd, self.pg, pb]
        return self.fns[kind][which](*args)

    def _parts(self):
        return [("hub", [], ca.MX.zeros(N_BLADE))] + self.leaves

    def _vector(self, parts) -> ca.MX:
        """The N-vector of per-part rows [hub (3); own] (``parts`` in ``_parts`` order): the hub rows
        summed, each leaf's own rows in place.  Built by concatenation, O(N), where scattering each
        part into an N-vector (``v[idx] += part``) copies all of it once per part, O(N_b N)."""
        hub = parts[0][1][:3]
        for _, v in parts[1:]:
            hub = hub + v[:3]
        return ca.vertcat(hub, *[v[3:] for _, v in parts[1:]])

    def _arrow(self, parts) -> ca.MX:
        """The N x N arrowhead of per-part blocks over [hub; own], by concatenation (O(nnz)): the
        hub-hub block summed, leaf-leaf blocks on the diagonal, structural zeros elsewhere."""
        N = self.N
        hh = parts[0][1][:3, :3]
        for _, B in parts[1:]:
            hh = hh + B[:3, :3]
        rows = [ca.horzcat(hh, *[B[:3, 3:] for _, B in parts[1:]])]
        start = 3
        for own, B in parts[1:]:
            n = len(own)
            assert own == list(range(start, start + n)), "leaves must be consecutive, in state order"
            rows.append(ca.horzcat(B[3:, :3], ca.MX(n, start - 3), B[3:, 3:], ca.MX(n, N - start - n)))
            start += n
        return ca.vertcat(*rows)

    def blocks(self, q, qd):
        """(M, F) over all coordinates (M sparse: the arrowhead)."""
        out = [(own, self._call(kind, "blocks", q, qd, own, pb)) for kind, own, pb in self._parts()]
        return self._arrow([(own, c[0]) for own, c in out]), self._vector([(own, c[1]) for own, c in out])

    def residual(self, q, qd, qdd):
        """E = M(q) q_dd - F(q, q_d), assembled from the parts' own M_c q_dd_c - F_c (O(N))."""
        parts = []
        for kind, own, pb in self._parts():
            Mc, Fc = self._call(kind, "blocks", q, qd, own, pb)
            parts.append((own, Mc @ qdd[HUB + own] - Fc))
        return self._vector(parts)

    def residual_jacobian(self, q, qd, qdd):
        """(dE/dq, dE/dqd), N x N each (sparse arrowheads), E = M(q) q_dd - F(q, q_d)."""
        out = [(own, self._call(kind, "jacobian", q, qd, own, pb, qdd)) for kind, own, pb in self._parts()]
        return self._arrow([(own, j[0]) for own, j in out]), self._arrow([(own, j[1]) for own, j in out])

    def eliminate(self, q, qd):
        """The Schur complement S on the hub block and its right side g, with each leaf's
        (own indices, X = M_ll^-1 [M_lh, F_l], M_ll^-1, M_hl): computed once per state."""
        S, g = self._call("hub", "blocks", q, qd, [], ca.MX.zeros(N_BLADE))  # the hub's own M_hh, F_h
        leaves = []
        for kind, own, pb in self.leaves:
            Sc, gc, X, Minv, Mhl = self.fns[kind]["elim"](*self._call(kind, "blocks", q, qd, own, pb))
            S, g = S + Sc, g + gc  # each leaf's M_hh - M_hl X and F_h - M_hl X[:, 3]
            leaves.append((own, X, Minv, Mhl))
        return S, g, leaves

    def accelerations(self, elimination, rhs=None):
        """q_dd = M^-1 F from ``eliminate``'s result; with ``rhs`` (N x k), M^-1 rhs instead."""
        S, g, leaves = elimination
        if rhs is None:
            a_hub = self.hub_solve(S, g)
            return ca.vertcat(a_hub, *[X[:, 3] - X[:, :3] @ a_hub for _, X, _, _ in leaves])
        G = rhs[HUB, :]
        Ys = []
        for own, X, Minv, Mhl in leaves:
            Y = Minv @ rhs[own, :]
            G = G - Mhl @ Y
            Ys.append(Y)
        A_hub = self.hub_solve(S, G)
        return ca.vertcat(A_hub, *[Y - X[:, :3] @ A_hub for (_, X, _, _), Y in zip(leaves, Ys)])

    def energies(self, q, qd):
        tot = [ca.MX(0), ca.MX(0), ca.MX(0)]
        for kind, own, pb in self._parts():
            tot = [a + b for a, b in zip(tot, self._call(kind, "energy", q, qd, own, pb))]
        return tot

    def tips(self, q):
        tip = ca.DM(modes.tip_values(self.model.structure.n_modes)).T
        rows = [tip @ q[own] for kind, own, _ in self.leaves if kind == "blade"]
        return ca.vertcat(*rows) if rows else ca.MX(0, 1)

    def outputs(self) -> tuple[dict, dict]:
        """(arguments, outputs), each by its registry name."""
        N, x, p, qdd = self.N, self.x, self.p, self.qdd
        q, qd = x[:N], x[N:]
        elim = self.eliminate(q, qd)
        a = self.accelerations(elim)
        Jq, Jqd = self.residual_jacobian(q, qd, a)
        A = ca.vertcat(ca.horzcat(ca.MX(N, N), ca.MX.eye(N)), self.accelerations(elim, -ca.horzcat(Jq, Jqd)))
        qq, qqd = ca.MX.sym("q", N), ca.MX.sym("qd", N)
        zero = ca.MX.zeros(N)
        M_s, F_s = self.blocks(qq, zero)  # M does not depend on qd; F_s = F(q, 0)
        T, V, h = self.energies(q, qd)
        k_s = p[[n for n, _, _ in GLOBAL_PARAMETERS].index("k_s")]
        outs = {
            "M": M_s, "xdot": ca.vertcat(qd, a), "A": A, "r": -F_s,
            "dr_dq": self.residual_jacobian(qq, zero, zero)[0],
            "E": self.residual(qq, qqd, qdd),
            **dict(zip(("dE_dq", "dE_dqd"), self.residual_jacobian(qq, qqd, qdd))),
            "bearing_load": k_s * ca.sqrt(q[0] ** 2 + q[1] ** 2), "blade_tips": self.tips(q),
            "kinetic": T, "potential": V, "jacobi": h,
        }
        args = {"x": x, "p": p, "q": qq, "qd": qqd, "qdd": qdd}
        return args, outs


def functions(model: Model, bake: dict[str, float] | None = None, symbolic_drag: bool = False) -> dict[str, ca.Function]:
    """One CasADi Function per registry entry, named and ordered as the registry says.

    With ``bake`` (parameter name -> value, all of them), the values are folded into the
    graph as constants; the functions keep their ``p`` input (ignored) so that the
    calling convention does not change.  ``symbolic_drag``: see ``component_functions``.
    """
    comp = Composition(model, symbolic_drag)
    args, outs = comp.outputs()
    if bake is not None:
        missing = [n for n in model.parameter_names if n not in bake]
        if missing:
            raise ValueError(f"bake needs every parameter; missing {missing}")
        values = ca.DM([bake[n] for n in model.parameter_names])
        outs = {k: ca.substitute(v, comp.p, values) for k, v in outs.items()}
    return {
        spec.name: ca.Function(spec.name, [args[a] for a in spec.inputs], [outs[o.name] for o in spec.outputs],
                               list(spec.inputs), [o.name for o in spec.outputs])
        for spec in REGISTRY
    }


def model_sizes(model: Model) -> dict[str, int]:
    return sizes(model.n_dof, len(model.parameters), len(model.structure.present))
