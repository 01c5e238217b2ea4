"""Entry-by-entry comparison of the derived paper form with the appendix AS PRINTED.

docs/modelling.md §3: the appendix (A1)-(A15) has typesetting errors; every disagreement
between the derived Eq. (12) matrices (``paper.eq12`` of the paper form) and the
transcription (``appendix.printed_matrices``) is listed with the derived entry, the
printed entry and a verdict from the curated table ``RULES``:

- ``"typo"``: a typesetting error of the paper; the rule states the correction and
  checks that the corrected printed entry equals the derived one;
- ``"modelling"``: a different modelling choice (the rule says which) and checks the
  difference is exactly the part that choice accounts for;
- ``"ours"``: an error in our derivation (none is known; the table has no such rule);
- ``"UNEXPLAINED"``: no rule matches, or a rule's check fails.  Never acceptable.

Entry equality is an exact symbolic test (``is_identically_zero``): expand
derived - printed (hub eccentricity e_cc = 0, the paper has none), write sin/cos of
every angle as s, c and reduce modulo s^2 + c^2 - 1.  The result is a canonical form
(the relations s_k^2 + c_k^2 - 1 of independent angles are a Groebner basis), so it is
zero iff the entries agree as functions.  The blade integrals A..H are symbols on both
sides.  Each disagreement is also evaluated at a random point (mpmath, 30 digits,
integrals at their mode-shape values) to show the difference is numerically nonzero.

Hub forces (13a), (13b), (23a) are compared the same way; (24b) F_sync against
F_hub - K_HB K_BB^-1 F_blade of the derived matrices (Eq. 24a) by exact rational
evaluation at random points (``_check_24b``).

``write_report(out_dir)`` writes ``compare-paper.md``.
"""

from __future__ import annotations

import pathlib
import random
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, NamedTuple

import mpmath
import sympy as sp
from sympy.polys.matrices import DomainMatrix

from . import appendix
from ... import files
from .. import modes
from ..integrals import BladeIntegral, parse_integral_symbol
from ..lagrange import Model, derive
from .eq12 import eq12, subsystem_coordinates
from ...structure import Structure
from ..symbols import ball_coordinate, blade_symbols, global_symbol

__all__ = [
    "Disagreement",
    "Comparison",
    "HubForceCheck",
    "Rule",
    "RULES",
    "MATRICES",
    "compare",
    "render_markdown",
    "write_report",
    "is_identically_zero",
]

#: The compared matrices, in report order, with the coordinate set of their rows/cols.
MATRICES: tuple[tuple[str, str], ...] = (
    ("M_blisk", "blisk"),
    ("C_blisk", "blisk"),
    ("K_blisk", "blisk"),
    ("F_imb", "blisk"),
    ("C_aero", "blisk"),
    ("K_aero", "blisk"),
    ("F_aero", "blisk"),
    ("M_AB", "AB"),
    ("C_AB", "AB"),
    ("K_AB", "AB"),
    ("F_AB", "AB"),
)

VERDICTS = ("typo", "modelling", "ours", "UNEXPLAINED")

_E_CC = global_symbol("e_cc")
TRUNCATE = 200


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Disagreement:
    """One entry where the derived and the printed matrices differ."""

    matrix: str
    row: int
    col: int
    row_name: str
    col_name: str
    derived: str  # sympy sstr, e_cc = 0
    printed: str
    verdict: str  # "typo", "modelling", "ours" or "UNEXPLAINED"
    reason: str
    rule: str = ""  # key of the rule that gave the verdict ("" if none)
    difference: str = ""  # sstr of derived - printed (expanded)
    numeric: str = ""  # |derived - printed| at a random point (evidence it is nonzero)


class HubForceCheck(NamedTuple):
    """(equation, derived, printed, agrees, note) for one hub-force equation."""

    equation: str
    derived: str
    printed: str
    agrees: bool
    note: str


@dataclass(frozen=True)
class Comparison:
    structure: Structure
    agree: dict[str, int]
    not_printed: dict[str, int]
    disagreements: list[Disagreement]
    hub_force_checks: list[HubForceCheck]
    #: per matrix: number of entries (rows x cols)
    entries: dict[str, int] = field(default_factory=dict)
    #: per matrix: agreeing entries whose printed value rests on a transcription reading
    #: ("sym:" or "garbled:" note of ``appendix.printed_notes``)
    agree_by_reading: dict[str, int] = field(default_factory=dict)
    #: rule key -> number of entries it explained
    rule_hits: dict[str, int] = field(default_factory=dict)
    #: further checks, one sentence each (M_aero = 0, twist coupling, ...)
    checks: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def n_agree(self) -> int:
        return sum(self.agree.values())

    @property
    def n_not_printed(self) -> int:
        return sum(self.not_printed.values())

    def by_verdict(self) -> dict[str, int]:
        out = {v: 0 for v in VERDICTS}
        for d in self.disagreements:
            out[d.verdict] = out.get(d.verdict, 0) + 1
        return out

    def unexplained(self) -> list[Disagreement]:
        return [d for d in self.disagreements if d.verdict == "UNEXPLAINED"]


# ----------------------------------------------------------------------------- exact zero test


def _trig_generators(expr: sp.Expr) -> sp.Expr:
    """``expr`` with sin/cos of sums and multiples expanded (arguments become symbols)."""
    trig = expr.atoms(sp.sin, sp.cos)
    if all(a.args[0].is_Symbol for a in trig):
        return expr
    return sp.expand(sp.expand_trig(expr))


def trig_normal_form(expr: sp.Expr) -> sp.Expr:
    """Canonical form of a polynomial in sin/cos of independent angles.

    sin(x), cos(x) -> s_x, c_x; then s_x^(2k+r) -> (1 - c_x^2)^k s_x^r.  The relations
    s_x^2 + c_x^2 - 1 (one per angle, distinct variables) are a Groebner basis, so the
    remainder is zero iff ``expr`` vanishes identically.
    """
    expr = sp.expand(expr)
    if expr == 0:
        return sp.S.Zero
    expr = _trig_generators(expr)
    trig = expr.atoms(sp.sin, sp.cos)
    if not trig:
        return expr
    angles = sorted({a.args[0] for a in trig}, key=sp.default_sort_key)
    if not all(x.is_Symbol for x in angles):
        raise ValueError(f"trigonometric arguments that are not symbols: {angles}")
    S = {x: sp.Dummy(f"s_{x}") for x in angles}
    C = {x: sp.Dummy(f"c_{x}") for x in angles}
    sub = {}
    for x in angles:
        sub[sp.sin(x)] = S[x]
        sub[sp.cos(x)] = C[x]
    e = sp.expand(expr.xreplace(sub))
    if any(x in e.free_symbols for x in angles):
        raise ValueError("an angle appears outside sin/cos; the normal form does not apply")
    gens = [S[x] for x in angles]
    poly = sp.Poly(e, *gens)
    out = []
    for monom, coeff in poly.terms():
        term = coeff
        for x, k in zip(angles, monom):
            term = term * (1 - C[x] ** 2) ** (k // 2) * S[x] ** (k % 2)
        out.append(term)
    return sp.expand(sp.Add(*out))


def is_identically_zero(expr: sp.Expr) -> bool:
    """Exact test: ``expr`` (polynomial in symbols and sin/cos of symbols) is 0."""
    return trig_normal_form(expr) == 0


# ----------------------------------------------------------------------------- entries


@dataclass(frozen=True)
class Entry:
    """One compared entry, with sympy expressions (e_cc = 0)."""

    matrix: str
    row: int
    col: int
    row_name: str
    col_name: str
    derived: sp.Expr
    printed: sp.Expr
    blades: tuple[int, ...]

    @property
    def difference(self) -> sp.Expr:
        return sp.expand(self.derived - self.printed)


def _agrees(a: sp.Expr, b: sp.Expr) -> bool:
    return is_identically_zero(a - b)


def _at_rest_balls(expr: sp.Expr) -> sp.Expr:
    """``expr`` with the ball rates phi_b<k>_d = 0 (a fixed point of the balls)."""
    return expr.xreplace({ball_coordinate(k).qd: 0 for k in (1, 2)})


def _hub_centred(expr: sp.Expr) -> sp.Expr:
    """``expr`` with v_h = w_h = 0."""
    return expr.xreplace({sp.Symbol("v_h", real=True): 0, sp.Symbol("w_h", real=True): 0})


@dataclass(frozen=True)
class Rule:
    """A curated explanation: where it applies and an exact check that it explains."""

    key: str
    matrix: str
    where: Callable[[Entry], bool]  # location predicate
    explains: Callable[[Entry], bool]  # exact check that the explanation reconciles the entry
    verdict: str
    reason: str


def _cos_squared(e: Entry) -> bool:
    """K_aero (1,0) with cos psi_i -> cos^2 psi_i equals the derived entry."""
    fix = {sp.cos(blade_symbols(b)["psi"]): sp.cos(blade_symbols(b)["psi"]) ** 2 for b in e.blades}
    return _agrees(e.derived, e.printed.xreplace(fix))


def _swap(old: sp.Expr, new: sp.Expr) -> Callable[[Entry], bool]:
    def check(e: Entry) -> bool:
        return old in e.printed.atoms(sp.sin, sp.cos) and _agrees(e.derived, e.printed.xreplace({old: new}))

    return check


def _at(row_name: str, col_name: str) -> Callable[[Entry], bool]:
    return lambda e: (e.row_name, e.col_name) == (row_name, col_name)


def _ball_rate_terms(e: Entry) -> bool:
    """The difference is nonzero only through the ball rates (vanishes at phi_b_d = 0)."""
    return is_identically_zero(_at_rest_balls(e.difference))


def _hub_offset_terms(e: Entry) -> bool:
    """The difference is nonzero only through v_h, w_h (vanishes at v_h = w_h = 0)."""
    return is_identically_zero(_hub_centred(e.difference))


_pb1, _pb2 = ball_coordinate(1).q, ball_coordinate(2).q

#: The curated verdict table.  A disagreement takes the verdict of the first rule whose
#: ``where`` matches and whose ``explains`` check holds; otherwise "UNEXPLAINED".
RULES: tuple[Rule, ...] = (
    Rule(
        "K_aero (1,0): cos psi_i for cos^2 psi_i",
        "K_aero",
        _at("w_h", "v_h"),
        _cos_squared,
        "typo",
        "(A10) row w_h, col v_h prints a single cos psi_i; with cos^2 psi_i (the pattern of "
        "(A9) and of the drag model, K_aero(0,1) has sin^2) it equals the derived entry.",
    ),
    Rule(
        "C_AB (1,2): cos phi_b2 for sin phi_b2",
        "C_AB",
        _at("w_h", "phi"),
        _swap(sp.cos(_pb2), sp.sin(_pb2)),
        "typo",
        "(A13) row w_h, col phi prints (Omega + phi_b2_d) cos phi_b2; with sin phi_b2 (as for "
        "ball 1 in the same entry, cos for both balls in row v_h) it equals the derived entry.",
    ),
    Rule(
        "C_AB (4,1): sin phi_b1 for sin phi_b2",
        "C_AB",
        _at("phi_b2", "w_h"),
        _swap(sp.sin(_pb1), sp.sin(_pb2)),
        "typo",
        "(A13) ball-2 row, col w_h prints 2 m_b R_b Omega sin phi_b1; with sin phi_b2 (ball 2's "
        "own angle, as cos phi_b2 in col v_h and the ball-1 row) it equals the derived entry.",
    ),
    Rule(
        "K_AB twist row, terms in phi_b_d",
        "K_AB",
        lambda e: e.row_name == "phi" and e.col_name in ("v_h", "w_h"),
        _ball_rate_terms,
        "modelling",
        "Split convention, same physics: the twist equation holds m_b R_b (2 Omega + phi_b_d) "
        "phi_b_d (-sin phi_b v_h + cos phi_b w_h) per ball (moment about the bearing axis of the "
        "ball's extra centripetal force, lever = hub offset; checked by an independent Lagrange "
        "derivation outside this module). Our split (eq12.py) puts it in K_AB's v_h, w_h columns; Eq. (12b) makes "
        "K_AB depend on phi_b only but C_AB on (v_h, w_h, phi_b, phi_b_d), so the paper presumably "
        "carries it in C_AB's twist row, ball columns, which (A13) does not print. It vanishes at "
        "fixed points (phi_b_d = 0).",
    ),
    Rule(
        "M_AB twist row / ball columns, terms in v_h, w_h",
        "M_AB",
        lambda e: e.row_name == "phi" or e.col_name.startswith("phi_b"),
        _hub_offset_terms,
        "modelling",
        "Derived keeps the first-order inertia coupling m_b R_b (v_h cos phi_b + w_h sin phi_b) "
        "phi_b_dd in the twist row (Eq. 12b's M_AB(v_h, w_h, phi_b)); the printed entry has none.",
    ),
)


def _verdict(e: Entry) -> tuple[str, str, str]:
    located = [r for r in RULES if r.matrix == e.matrix and r.where(e)]
    for r in located:
        if r.explains(e):
            return r.verdict, r.reason, r.key
    if located:
        keys = "; ".join(r.key for r in located)
        return "UNEXPLAINED", f"rule(s) '{keys}' match the location but do not reconcile the entry", ""
    return "UNEXPLAINED", "no rule of the curated table matches this entry", ""


# ----------------------------------------------------------------------------- numeric evidence


def _integral_values(symbols, values: dict) -> dict:
    """Integral symbol -> value at the blade's length and the hub radius in ``values``."""
    out = {}
    for sym in symbols:
        parsed = parse_integral_symbol(sym)
        if not parsed:
            continue
        R_h = values[global_symbol("R_h")]
        label, blade = parsed
        key = BladeIntegral.from_label(label)
        L = values[blade_symbols(blade)["L"]]
        hat = lambda m, f, s, c: sp.Float(modes.dimensionless(m, f, s, c), 30)  # noqa: E731
        out[sym] = sp.Float(key.scaled(R_h, L, hat), 30)
    return out


def _random_point(symbols, seed: int) -> dict:
    """Random values (30 digits) for ``symbols``: plausible magnitudes, integrals consistent."""
    rng = random.Random(seed)
    symbols = sorted(symbols, key=sp.default_sort_key)  # a set's order changes with each process's hash seed
    plain = [s for s in symbols if not parse_integral_symbol(s)]
    values = {s: sp.Float(rng.uniform(0.2, 2.0), 30) for s in plain}
    # integrals need R_h and the blade lengths
    for s in symbols:
        parsed = parse_integral_symbol(s)
        if parsed:
            values.setdefault(global_symbol("R_h"), sp.Float(rng.uniform(0.2, 2.0), 30))
            values.setdefault(blade_symbols(parsed[1])["L"], sp.Float(rng.uniform(0.2, 2.0), 30))
    values.update(_integral_values(symbols, values))
    return values


def _numeric_difference(e: Entry, seed: int = 7) -> str:
    diff = e.derived - e.printed
    values = _random_point(e.derived.free_symbols | e.printed.free_symbols, seed)
    with mpmath.workdps(30):
        d = sp.N(diff.xreplace(values), 30)
        scale = abs(sp.N(e.derived.xreplace(values), 30)) + abs(sp.N(e.printed.xreplace(values), 30))
    rel = abs(d) / scale if scale != 0 else abs(d)
    return f"{sp.Float(d, 6)} (relative {sp.Float(rel, 3)})"


# ----------------------------------------------------------------------------- comparison


@lru_cache(maxsize=8)
def _derived(structure: Structure) -> tuple[Model, dict[str, sp.Matrix], dict[str, tuple]]:
    """The derived model, its Eq. (12) pieces and subsystem coordinates (cached: pure)."""
    model = derive(structure)
    return model, eq12(model), subsystem_coordinates(model)


def _names(coords) -> list[str]:
    return [c.q.name for c in coords]


def compare(n_blades: int = 8, n_modes: int = 3, missing=(3,)) -> Comparison:
    """Compare the derived paper form of (n_blades, n_modes, missing) with the appendix."""
    t0 = time.perf_counter()
    structure = Structure(n_blades, n_modes, tuple(missing), n_balls=2, form="paper")
    model, derived, coords = _derived(structure)
    blades = structure.present
    printed = appendix.printed_matrices(blades, n_modes)
    notes = appendix.printed_notes(blades, n_modes)
    names = {k: _names(v) for k, v in coords.items()}

    agree, not_printed, entries, by_reading = {}, {}, {}, {}
    disagreements: list[Disagreement] = []
    hits = {r.key: 0 for r in RULES}
    for name, kind in MATRICES:
        D = derived[name].xreplace({_E_CC: 0})
        P = printed[name]
        if D.shape != P.shape:
            raise ValueError(f"{name}: derived {D.shape} vs printed {P.shape}")
        rows = names[kind]
        cols = names[kind] if P.shape[1] > 1 else ["F"]
        n_agree = n_np = n_read = 0
        for i in range(P.shape[0]):
            for j in range(P.shape[1]):
                p = P[i, j]
                if p == appendix.NOT_PRINTED:
                    n_np += 1
                    continue
                e = Entry(name, i, j, rows[i], cols[j], sp.expand(D[i, j]), p, blades)
                if _agrees(e.derived, e.printed):
                    n_agree += 1
                    note = notes.get((name, i, j), "")
                    if note.startswith(("sym:", "garbled:")):
                        n_read += 1
                    continue
                verdict, reason, key = _verdict(e)
                if key:
                    hits[key] += 1
                disagreements.append(
                    Disagreement(name, i, j, e.row_name, e.col_name, sp.sstr(e.derived), sp.sstr(p),
                                 verdict, reason, key, sp.sstr(e.difference), _numeric_difference(e))
                )
        agree[name], not_printed[name], entries[name] = n_agree, n_np, P.shape[0] * P.shape[1]
        by_reading[name] = n_read

    checks = [_check_m_aero(derived), _check_e_cc(derived)]
    hub, hub_notes = _hub_force_checks(structure, derived, blades, n_modes)
    checks += hub_notes
    return Comparison(structure, agree, not_printed, disagreements, hub, entries, by_reading, hits, checks,
                      time.perf_counter() - t0)


def _check_m_aero(derived) -> str:
    zero = all(sp.expand(x) == 0 for x in derived["M_aero"])
    return f"M_aero (the drag's mass matrix, absent from the paper) is identically zero: {zero}."


def _check_e_cc(derived) -> str:
    parts = []
    for name, _ in MATRICES:
        M = derived[name]
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                x = sp.expand(M[i, j])
                if _E_CC in x.free_symbols:
                    part = sp.expand(x - x.xreplace({_E_CC: 0}))
                    parts.append(f"{name}({i},{j}): {sp.sstr(part)}")
    return (
        "The hub eccentricity e_cc (Table 3; a hub centre-of-mass offset along h2, docs/modelling.md) "
        f"appears in {len(parts)} derived entries: " + "; ".join(parts) + ". The appendix has no "
        "e_cc (its I_c, J_blisk, F_imb have no hub term), so every entry and hub force is compared "
        "with e_cc = 0."
    )


# ----------------------------------------------------------------------------- hub forces


def _zero_state(expr, coords):
    return expr.xreplace({s: 0 for c in coords for s in (c.q, c.qd, c.qdd)})


def _fmt_vec(v: sp.Matrix) -> str:
    return "[" + "; ".join(sp.sstr(x) for x in v) + "]"


def _hub_force_checks(structure, derived, blades, n_modes):
    model, _, coords = _derived(structure)
    printed = appendix.printed_hub_forces(blades, n_modes)
    allc = model.coordinates
    F_imb = _zero_state(derived["F_imb"].xreplace({_E_CC: 0}), allc)
    F_aero = _zero_state(derived["F_aero"].xreplace({_E_CC: 0}), allc)
    H = [0, 1]
    out = []
    for eq, vec, what in (
        ("13a", F_imb, "F_imb rows v_h, w_h"),
        ("13b", F_aero, "F_aero rows v_h, w_h"),
        ("23a", F_imb + F_aero, "(F_imb + F_aero) rows v_h, w_h"),
    ):
        d = sp.Matrix([sp.expand(vec[i]) for i in H])
        p = printed[eq]
        ok = all(_agrees(d[i], p[i]) for i in range(2))
        out.append(HubForceCheck(eq, _fmt_vec(d), _fmt_vec(p), ok,
                                 f"derived {what} at zero state, e_cc = 0; exact symbolic test."))
    check, notes = _check_24b(structure, derived, blades, n_modes, printed["24b"])
    out.append(check)
    return out, notes


def _block_inverse(K: sp.Matrix) -> sp.Matrix:
    """K^-1 as the adjugate inverse of a generic matrix with K's entries put in."""
    n = K.shape[0]
    g = sp.Matrix(n, n, lambda i, j: sp.Dummy(f"k{i}{j}"))
    return g.inv(method="ADJ").xreplace({g[i, j]: K[i, j] for i in range(n) for j in range(n)})


def _rational_point(symbols, rng: random.Random) -> dict:
    """Exact random values: rationals for symbols, rational points of the unit circle for
    sin/cos of the angles (so sin^2 + cos^2 = 1 holds exactly)."""
    out = {}
    for s in symbols:
        if s.name.startswith("psi_") or s.name.startswith("phi_b") and not s.name.endswith("_d"):
            t = sp.Rational(rng.randint(1, 50), rng.randint(1, 50))
            out[sp.cos(s)] = (1 - t**2) / (1 + t**2)
            out[sp.sin(s)] = 2 * t / (1 + t**2)
        else:
            out[s] = sp.Rational(rng.randint(1, 97), rng.randint(1, 97))
    return out


def _check_24b(structure, derived, blades, n_modes, printed_24b, points: int = 3):
    """(24b) against Eq. (24a) from the derived K = K_blisk + K_aero, F = F_imb + F_aero."""
    model = _derived(structure)[0]
    K = (derived["K_blisk"] + derived["K_aero"]).xreplace({_E_CC: 0})
    F = (derived["F_imb"] + derived["F_aero"]).xreplace({_E_CC: 0})
    K = _zero_state(K.applyfunc(sp.expand), model.coordinates)
    F = _zero_state(F.applyfunc(sp.expand), model.coordinates)
    N = K.shape[0]
    H, S, B = [0, 1], [2], list(range(3, N))
    notes = []
    twist_to_hb = [sp.sstr(K[i, 2]) for i in H + B if K[i, 2] != 0]
    s_h = sum(K[2, i] != 0 for i in H)
    s_b = sum(K[2, i] != 0 for i in B)
    notes.append(
        "Eq. (24a) partition: H = (v_h, w_h), S = phi, B = blade modes. Derived K_{H,S} and "
        f"K_{{B,S}} are {'zero' if not twist_to_hb else 'NONZERO: ' + ', '.join(twist_to_hb)}; "
        f"K_{{S,H}} has {s_h} nonzero entries (K_aero's twist row) and K_{{S,B}} {s_b}; they do not "
        "feed back into the H and B rows. So with q_hub = 0 the twist decouples "
        "(Eq. 21) and is left out of F_sync, as in Eq. (24a)."
    )
    KHB, KBB = K.extract(H, B), K.extract(B, B)
    FH, FB = F.extract(H, [0]), F.extract(B, [0])

    # the derived F_sync in closed form, blade block by blade block (if K_BB is block diagonal)
    block = all(
        KBB[i, j] == 0
        for i in range(len(B))
        for j in range(len(B))
        if i // n_modes != j // n_modes
    )
    if block:
        sync = FH
        for k in range(len(blades)):
            idx = list(range(k * n_modes, (k + 1) * n_modes))
            sync = sync - KHB.extract([0, 1], idx) * _block_inverse(KBB.extract(idx, idx)) * FB.extract(idx, [0])
        derived_text = _fmt_vec(sync)
    else:
        derived_text = "F_hub - K_HB K_BB^-1 F_blade (K_BB not block diagonal; not formed symbolically)"
    notes.append(f"Derived K_BB is block diagonal per blade: {block}.")

    # exact rational evaluation at random points
    rng = random.Random(20101)
    symbols = set().union(*(x.free_symbols for x in list(K) + list(F) + list(printed_24b)))
    ok = True
    for _ in range(points):
        val = _rational_point(symbols, rng)
        k_hb = KHB.xreplace(val)
        k_bb = KBB.xreplace(val)
        f_h, f_b = FH.xreplace(val), FB.xreplace(val)
        sol = DomainMatrix.from_Matrix(k_bb).to_field().lu_solve(DomainMatrix.from_Matrix(f_b).to_field()).to_Matrix()
        d = f_h - k_hb * sol
        p = printed_24b.xreplace(val)
        if any(x.free_symbols for x in list(d) + list(p)):
            raise ValueError("24b: symbols left after substitution")
        ok = ok and all(d[i] - p[i] == 0 for i in range(2))
    note = (
        f"F_sync = F_hub - K_HB K_BB^-1 F_blade (Eq. 24a) from the DERIVED K_blisk + K_aero and "
        f"F_imb + F_aero (e_cc = 0, zero state) vs the printed (24b), both evaluated EXACTLY (rational "
        f"arithmetic, full {len(B)}x{len(B)} solve) at {points} random rational points, angles at "
        "rational points of the unit circle: a probabilistic identity test (a nonzero rational "
        "function vanishes at a random point with negligible probability). The (24b) reading: see "
        "appendix.printed_hub_force_notes."
    )
    return HubForceCheck("24b", derived_text, _fmt_vec(printed_24b), ok, note), notes


# ----------------------------------------------------------------------------- report


def _short(text: str, n: int = TRUNCATE) -> str:
    text = " ".join(text.split())
    if len(text) > n:
        text = text[: n - 1] + "…"
    return text


def _cell(text: str, n: int = TRUNCATE) -> str:
    return "`" + _short(text, n).replace("|", "\\|").replace("`", "'") + "`"


def render_markdown(c: Comparison) -> str:
    s = c.structure
    bv = c.by_verdict()
    out = []
    a = out.append
    a("# Derived Eq. (12) (paper form) vs the appendix as printed")
    a("")
    a(f"Structure: N_b = {s.n_blades} blades, N_m = {s.n_modes} modes, missing {list(s.missing)} "
      f"(present {list(s.present)}), {s.n_balls} balls, form `{s.form}`. Comparison time {c.seconds:.1f} s.")
    a("")
    a("## What was compared and how")
    a("")
    a("- **Derived**: `paper.eq12(derive(Structure(..., form='paper')))`, the sub-matrices of Eq. (12b): "
      "M_blisk, C_blisk, K_blisk, F_imb, C_aero, K_aero, F_aero over [v_h, w_h, phi, eta_<b>_<j> ...] and "
      "M_AB, C_AB, K_AB, F_AB over [v_h, w_h, phi, phi_b1, phi_b2] (split convention: `eq12.py`).")
    a("- **Printed**: `appendix.printed_matrices(present blades, N_m)`, the transcription of "
      "(A1)-(A4), (A9)-(A15) AS PRINTED (typos kept; readings of garbled or 'sym' entries noted there).")
    a("- **Hub eccentricity**: the derived F_imb carries Omega^2 e_cc m_h (the appendix has no e_cc); "
      "all entries are compared with **e_cc = 0**.")
    a("- **Entry equality** (exact, not sampled): expand(derived - printed), write sin/cos of each angle "
      "(psi_i, phi_b1, phi_b2) as s, c and reduce modulo s^2 + c^2 - 1. This normal form is zero iff the "
      "entries are equal as functions. Blade integrals A..H (symbols such as `A_1_2__4`) are the same "
      "symbols on both sides; integrals without mode factors are closed forms in R_h, L_i. Each "
      "disagreement is also evaluated at one random point (30 digits, integrals at their clamped-free "
      "mode-shape values) to show the difference is nonzero there.")
    a("- **Not printed**: entries holding `NOT_PRINTED` (the columns phi_b1, phi_b2 of (A12), (A13)) are "
      "counted, never compared.")
    a("- **Verdicts**: every disagreement takes the verdict of a rule of the curated table "
      "(`compare.RULES`, below). A rule names a location and an exact check that its explanation "
      "reconciles the entry (typo: the corrected printed entry equals the derived one; modelling: the "
      "difference vanishes where the stated modelling difference vanishes). No rule, or a failed check: "
      "**UNEXPLAINED**.")
    a("")
    a("## Summary")
    a("")
    a("| matrix | entries | compared | agree | not printed | typo | modelling | ours | UNEXPLAINED | agree via a transcription reading |")
    a("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    tot = {k: 0 for k in ("entries", "compared", "agree", "np", "read", *VERDICTS)}
    for name, _ in MATRICES:
        ds = [d for d in c.disagreements if d.matrix == name]
        counts = {v: sum(d.verdict == v for d in ds) for v in VERDICTS}
        compared = c.agree[name] + len(ds)
        row = [c.entries.get(name, 0), compared, c.agree[name], c.not_printed[name],
               *(counts[v] for v in VERDICTS), c.agree_by_reading.get(name, 0)]
        a(f"| {name} | " + " | ".join(str(x) for x in row) + " |")
        for k, x in zip(("entries", "compared", "agree", "np", *VERDICTS, "read"), row):
            tot[k] += x
    a("| **total** | " + " | ".join(str(tot[k]) for k in ("entries", "compared", "agree", "np", *VERDICTS, "read"))
      + " |")
    a("")
    a("The last column counts agreeing entries whose printed value rests on a reading of the "
      "transcription (C_aero's 'sym' upper triangle and the garbled last block row of (A9)): the derivation "
      "confirms those readings.")
    a("")
    a("## Disagreements")
    a("")
    if not c.disagreements:
        a("None.")
    else:
        a("| matrix | (row, col) | coordinates | derived | printed | verdict | reason |")
        a("|---|---|---|---|---|---|---|")
        for d in c.disagreements:
            a(f"| {d.matrix} | ({d.row}, {d.col}) | {d.row_name}, {d.col_name} | {_cell(d.derived)} | "
              f"{_cell(d.printed)} | **{d.verdict}** | {d.reason.replace('|', '/')} |")
        a("")
        a("Differences derived - printed, and their value at a random point:")
        a("")
        a("| matrix | (row, col) | derived - printed | at a random point |")
        a("|---|---|---|---|")
        for d in c.disagreements:
            a(f"| {d.matrix} | ({d.row}, {d.col}) | {_cell(d.difference)} | {d.numeric} |")
    a("")
    a("## Verdict rules (`compare.RULES`)")
    a("")
    a("| rule | matrix | verdict | entries explained |")
    a("|---|---|---|---:|")
    for r in RULES:
        a(f"| {r.key} | {r.matrix} | {r.verdict} | {c.rule_hits.get(r.key, 0)} |")
    a("")
    a("A rule that explains no entry here is kept for other structures or transcriptions (e.g. the "
      "M_AB rule concerns the columns phi_b1, phi_b2, which (A12) does not print). The table has no "
      "'ours' rule: no error in our derivation was found.")
    a("")
    a("## Hub forces")
    a("")
    a("| equation | derived | printed | agrees | how |")
    a("|---|---|---|---|---|")
    for h in c.hub_force_checks:
        a(f"| ({h.equation}) | {_cell(h.derived)} | {_cell(h.printed)} | {'yes' if h.agrees else '**NO**'} | "
          f"{h.note.replace('|', '/')} |")
    a("")
    a("## Further checks")
    a("")
    for text in c.checks:
        a(f"- {text}")
    a("")
    a("## Overall")
    a("")
    n_dis = len(c.disagreements)
    line = (f"{c.n_agree} entries agree, {n_dis} disagree ({bv['typo']} typo, {bv['modelling']} modelling, "
            f"{bv['ours']} ours)")
    if bv["UNEXPLAINED"]:
        line += f", of which {bv['UNEXPLAINED']} UNEXPLAINED"
    a(line + f"; {c.n_not_printed} entries not printed.")
    a("")
    return "\n".join(out)


def write_report(out_dir, comparison: Comparison | None = None) -> pathlib.Path:
    """Write ``out_dir/compare-paper.md`` atomically (default structure unless given)."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    c = comparison if comparison is not None else compare()
    text = render_markdown(c)
    path = out_dir / "compare-paper.md"
    files.atomic_write(path, text)  # the umask's mode like every other output, via a temporary file and a rename
    return path


if __name__ == "__main__":  # pragma: no cover
    import sys

    print(write_report(sys.argv[1] if len(sys.argv) > 1 else "."))
