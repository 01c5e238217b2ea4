"""Emission: a derived model -> CasADi Functions (one per registry entry) and C sources.

Each component template (hub, blade, blade drag, ball) is translated from sympy to SX
once, as a CasADi Function of its own coordinates and the parameters.  The system is
composed by calling these Functions for every blade and ball on slices of the state;
on SX arguments the calls inline, so the result is one flat SX graph per registry
function, linear in the number of blades.

The mass matrix is an arrowhead: every blade and ball couples to the hub (v_h, w_h,
phi) and to nothing else.  ``rhs`` solves M q_dd = F by the Schur complement on the
hub block: O(N_b N_m^3) operations instead of O(N^3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import sympy as sp

from . import components, modes
from .integrals import parse_integral_symbol, BladeIntegral
from .model import Model
from .registry import REGISTRY, sizes
from .symbols import GLOBAL_PARAMETERS, BLADE_PARAMETERS, blade_symbols, global_symbol
from .translate import Translator

N_GLOBAL = len(GLOBAL_PARAMETERS)
N_BLADE = len(BLADE_PARAMETERS)


def _hat(m, f, s, c) -> float:
    return modes.dimensionless(m, f, s, c)


def component_function(template: components.Template) -> ca.Function:
    """The template as a Function (q_c, qd_c, p_global, p_blade) -> (M_c, F_c, T, V, h).

    Named integrals become polynomials in R_h and the blade's L with the dimensionless
    mode integrals as constants (``integrals.BladeIntegral.scaled``).
    """
    inst = template.instance(template.label, nested=True)
    n = len(template.coordinates)
    qc, qdc = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    pg, pb = ca.SX.sym("p_global", N_GLOBAL), ca.SX.sym("p_blade", N_BLADE)
    values = {c.q: qc[i] for i, c in enumerate(inst.coordinates)}
    values.update({c.qd: qdc[i] for i, c in enumerate(inst.coordinates)})
    values.update({global_symbol(name): pg[i] for i, (name, _, _) in enumerate(GLOBAL_PARAMETERS)})
    blade = template.label if template.label == components.TEMPLATE_BLADE else None
    if blade is not None:
        bs = blade_symbols(blade)
        values.update({bs[name]: pb[i] for i, (name, _, _) in enumerate(BLADE_PARAMETERS)})
    exprs = list(inst.forcing) + [e for row in inst.mass for e in row] + [inst.kinetic, inst.potential, inst.jacobi]
    for sym in set().union(*(sp.sympify(e).free_symbols for e in exprs)):
        parsed = parse_integral_symbol(sym)
        if parsed:
            key = BladeIntegral.from_label(parsed[0])
            values[sym] = key.scaled(values[global_symbol("R_h")], values[blade_symbols(blade)["L"]], _hat)
    tr = Translator(values)
    M = tr.matrix(inst.mass)
    F = ca.vertcat(*[tr(e) for e in inst.forcing])
    energies = [tr(inst.kinetic), tr(inst.potential), tr(inst.jacobi)]
    return ca.Function(template.name, [qc, qdc, pg, pb], [M, F] + energies,
                       ["q", "qd", "p_global", "p_blade"], ["M", "F", "T", "V", "h"])


@dataclass
class System:
    """The composed system as SX expressions (state order of ``model.Model``)."""

    x: ca.SX
    qdd: ca.SX
    p: ca.SX
    n_dof: int
    mass: ca.SX = None
    forcing: ca.SX = None
    static: ca.SX = None
    accel: ca.SX = None
    energies: list = field(default_factory=list)
    tips: ca.SX = None

    @property
    def q(self):
        return self.x[: self.n_dof]

    @property
    def qd(self):
        return self.x[self.n_dof:]


def _solve(A: ca.SX, B: ca.SX) -> ca.SX:
    if A.shape == (1, 1):
        return B / A
    return ca.solve(A, B)


def compose_system(model: Model) -> System:
    """Call every component Function on its slice of (x, p) and solve for q_dd."""
    st = model.structure
    N, P = model.n_dof, len(model.parameters)
    sysm = System(ca.SX.sym("x", 2 * N), ca.SX.sym("qdd", N), ca.SX.sym("p", P), N)
    q, qd, p = sysm.q, sysm.qd, sysm.p
    pg = p[:N_GLOBAL]
    index = {c.q: i for i, c in enumerate(model.coordinates)}
    blade_slot = {b: N_GLOBAL + N_BLADE * k for k, b in enumerate(st.present)}
    fns: dict[int, ca.Function] = {}
    M = ca.SX.zeros(N, N)
    F, F0 = ca.SX.zeros(N), ca.SX.zeros(N)
    energies = [ca.SX(0), ca.SX(0), ca.SX(0)]
    leaves: dict = {}  # label -> own indices (blades and balls)
    for piece in model.pieces:
        tmpl = piece.template
        if id(tmpl) not in fns:
            fns[id(tmpl)] = component_function(tmpl)
        fn = fns[id(tmpl)]
        idx = [index[c.q] for c in piece.instance.coordinates]
        pb = p[blade_slot[piece.label]: blade_slot[piece.label] + N_BLADE] if piece.kind in ("blade", "drag") else ca.SX.zeros(N_BLADE)
        Mc, Fc, T, V, h = fn(q[idx], qd[idx], pg, pb)
        Fc0 = fn(q[idx], ca.SX.zeros(len(idx)), pg, pb)[1]
        M[idx, idx] += Mc
        F[idx] += Fc
        F0[idx] += Fc0
        if piece.kind != "drag":
            energies = [a + b for a, b in zip(energies, (T, V, h))]
        if piece.kind != "hub":
            leaves[(piece.kind == "ball", piece.label)] = idx[3:]
    sysm.mass, sysm.forcing, sysm.static, sysm.energies = M, F, -F0, energies
    # Schur complement on the hub block (indices 0..2).
    hub = [0, 1, 2]
    S, g = M[hub, hub], F[hub]
    solved = {}
    for key, own in leaves.items():
        X = _solve(M[own, own], ca.horzcat(M[own, hub], F[own]))
        solved[key] = X
        S = S - M[hub, own] @ X[:, :3]
        g = g - M[hub, own] @ X[:, 3]
    a_hub = ca.solve(S, g)
    accel = ca.SX.zeros(N)
    accel[hub] = a_hub
    for key, own in leaves.items():
        X = solved[key]
        accel[own] = X[:, 3] - X[:, :3] @ a_hub
    sysm.accel = accel
    tip = modes.tip_values(st.n_modes)
    sysm.tips = ca.vertcat(*[
        sum(float(t) * q[index[c.q]] for t, c in zip(tip, model.coordinates[3 + k * st.n_modes: 3 + (k + 1) * st.n_modes]))
        for k in range(len(st.present))
    ]) if st.present else ca.SX.zeros(0)
    return sysm


def _outputs(sysm: System, model: Model) -> dict[str, ca.SX]:
    """SX of every registry output name."""
    k_s = sysm.p[[n for n, _, _ in GLOBAL_PARAMETERS].index("k_s")]
    f = ca.vertcat(sysm.qd, sysm.accel)
    r = sysm.static
    return {
        "M": sysm.mass,
        "xdot": f,
        "A": ca.jacobian(f, sysm.x),
        "r": r,
        "dr_dq": ca.jacobian(r, sysm.q),
        "E": sysm.mass @ sysm.qdd - sysm.forcing,
        "bearing_load": k_s * ca.sqrt(sysm.q[0] ** 2 + sysm.q[1] ** 2),
        "blade_tips": sysm.tips,
        "kinetic": sysm.energies[0],
        "potential": sysm.energies[1],
        "jacobi": sysm.energies[2],
    }


def functions(model: Model, bake: dict[str, float] | None = None) -> dict[str, ca.Function]:
    """One CasADi SX Function per registry entry, named and ordered as the registry says.

    With ``bake`` (parameter name -> value, all of them), the values are folded into
    the expressions as constants; the functions keep their ``p`` input (ignored) so that
    the calling convention does not change.
    """
    sysm = compose_system(model)
    args = {"q": sysm.q, "qd": sysm.qd, "qdd": sysm.qdd, "x": sysm.x, "p": sysm.p}
    outs = _outputs(sysm, model)
    if bake is not None:
        missing = [n for n in model.parameter_names if n not in bake]
        if missing:
            raise ValueError(f"bake needs every parameter; missing {missing}")
        values = ca.DM([bake[n] for n in model.parameter_names])
        outs = {k: ca.substitute(v, sysm.p, values) for k, v in outs.items()}
    result = {}
    for spec in REGISTRY:
        result[spec.name] = ca.Function(
            spec.name, [args[a] for a in spec.inputs], [outs[o.name] for o in spec.outputs],
            list(spec.inputs), [o.name for o in spec.outputs])
    return result


def model_sizes(model: Model) -> dict[str, int]:
    return sizes(model.n_dof, len(model.parameters), len(model.structure.present))
