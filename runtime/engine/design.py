"""Design of the autobalancer for an operating envelope and a set of damage cases (issue 18).

Beyond the paper, which sizes the balls by one inequality (Eq. 38, gamma <= 1 for one lost
blade).  Here: choose the ball diameter D_b (m), the track radius R_b (m) and the ball damping
c_b (kg/s) (any subset, ``vary``; the rest from the config), with two balls, so that for every
damage case and every speed in [rpm_min, rpm_max]

- **existence with a margin**: the balanced state still exists, on the nonlinear residual,
  with the balls' mass scaled by gamma_max (default 0.8).  With the hub centred the twist and
  blade rows do not involve the balls and the balls' hub force is m_b R_b Omega^2 (cos, sin)
  per ball (docs/fixed_points.md §1), so gamma_nl = |F(Omega)| / (N m_b R_b Omega^2) with F the
  hub-clamped rotor's force, which does not depend on (m_b, R_b, c_b).  Two balls exist iff
  gamma_nl <= 1, so existence at gamma_max m_b is gamma_nl(m_b) <= gamma_max, i.e.
  m_b R_b >= K / gamma_max with K = max over the range of gamma_nl m_b R_b, one number per
  case computed once (``Case.k_gamma``; the factorisation is a test);
- **stability with a speed margin**: the balanced branch is stable from rpm_max down to
  rpm_min (1 - margin).  Its lower edge is the Hopf point of ``hopf.HopfSystem``; the
  constraint is edge(design) <= rpm_min (1 - margin), with the gradient from AD and the
  implicit function theorem.  Stability at rpm_max and the absence of any other crossing
  between the edge and rpm_max are checked by the scan of ``hopf.locate_edge`` (relative steps
  4% while searching, 1% when verifying the optimum).

The objective is the balls' total mass N m_b (kg), or a weighted sum of the design variables
each divided by the paper's value (``weights``).  The NLP is solved by IPOPT through
``casadi.nlpsol`` (limited-memory Hessian), in variables scaled by the paper's design, started
from the lightest feasible point of a coarse grid.  The Hopf speeds enter as a
``casadi.Callback`` whose Jacobian is the IFT derivative.  After IPOPT the optimum is verified
by a fresh scan of every case; a case whose edge then violates (another eigenvalue pair, one
not tracked) gets its Hopf point tracked too and the NLP is solved again (at most
``ROUNDS`` rounds).

Symmetry: blades are identical and equally spaced, so a damage case rotated by k blade pitches
is the same rotor rotated, up to the hub's eccentricity e_cc (fixed to the hub along h2).
Equivalent cases are solved once (``canonical``), on the representative whose first damaged
blade is blade 3 (the paper's, whose models are committed).  With e_cc = 0 that is exact; with
e_cc = 1e-7 m the equivalent cases' edges differ by the tolerance stated in docs/design.md.

Number of balls: N = 2 is designed.  N = 1 balances only where gamma = 1 exactly (no margin can
hold: infeasible by construction); N >= 3 balances on a family of dimension N - 2 whose neutral
directions make the Hopf system singular: not designed here (reported so).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import equilibrium as eqm
from . import errors
from . import hopf as hp
from .analysis import BadRequest, model_of
from .config import Config

#: the design variables: (config key, parameter entry, unit, default bounds)
VARIABLES = {
    "ball_diameter": ("m_b", "m", (0.003, 0.020)),
    "track_radius": ("R_b", "m", (0.0125, 0.025)),
    "damping": ("c_b", "kg/s", (0.002, 0.2)),
}
PAPER = {"ball_diameter": 0.013, "track_radius": 0.025, "damping": 0.02}
GAMMA_MAX = 0.8
SPEED_MARGIN = 0.05
ROUNDS = 4
#: a limit counts as met within this relative tolerance (IPOPT's constraint tolerance is 1e-8 on the
#: scaled constraints, which are 1 at their limits)
VERIFY_RTOL = 1e-7
BALL_REASONS = {
    1: "one ball balances only where gamma = 1 exactly: no existence margin can hold (infeasible by construction)",
    3: "three or more balls balance on a family of dimension N - 2; its neutral directions make the Hopf system "
       "singular: not designed",
}
GRID = {"ball_diameter": 6, "track_radius": 3, "damping": 5}  # coarse start grid, levels per variable


# -- damage cases ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """A damage case: blades lost entirely and blades shortened (fraction of length lost)."""

    missing: tuple[int, ...]
    loss: tuple[tuple[int, float], ...] = ()

    @property
    def label(self) -> str:
        parts = []
        if self.missing:
            parts.append(("blade " if len(self.missing) == 1 else "blades ") + "+".join(map(str, self.missing)) + " lost")
        for b, f in self.loss:
            parts.append(f"blade {b} {f:g} short")
        return ", ".join(parts) or "undamaged"

    def rotated(self, k: int, n: int) -> "Case":
        r = lambda b: (b - 1 + k) % n + 1
        return Case(tuple(sorted(r(b) for b in self.missing)), tuple(sorted((r(b), f) for b, f in self.loss)))

    def config(self, cfg: Config) -> Config:
        return cfg.replace(blades__missing=list(self.missing), blades__length_loss={str(b): f for b, f in self.loss})


def check_undamaged(cfg: Config) -> None:
    """The design's rotor must be intact: the damage comes from its cases (each case replaces [blades]
    missing and length_loss).  ``BadRequest`` naming the key of the config that is set (not the cases)."""
    missing, loss = cfg.get("blades", "missing"), cfg.get("blades", "length_loss")
    if missing or loss:
        key = (f"[blades] missing = {list(missing)}" if missing else
               "[blades] length_loss = {" + ", ".join(f'"{b}" = {f:g}' for b, f in sorted(loss.items())) + "}")
        raise BadRequest(f"{key} in the config: design takes the damage from its cases (--cases or [design] cases) "
                         "and needs the intact rotor; remove [blades] missing and length_loss from the config")


def canonical(case: Case, n: int) -> Case:
    """The representative of ``case``'s rotation class: the least rotation (sorted blade
    numbers), turned so that its first damaged blade is blade 3 (blade 1 if n < 3)."""
    key = lambda c: (c.missing, c.loss)
    least = min((case.rotated(k, n) for k in range(n)), key=key)
    first = min(list(least.missing) + [b for b, _ in least.loss])
    return least.rotated((3 if n >= 3 else 1) - first, n)


def parse_cases(spec: str, n: int) -> list[Case]:
    """``1..8`` each blade in the range lost; ``5`` blade 5 lost; ``partial:F,...`` each blade
    shortened by each fraction F (0 < F <= 0.95); ``adjacent`` each pair of neighbouring blades
    lost; ``3+4`` that pair lost; separated by ``;``.  Raises BadRequest (exit 2)."""
    out: list[Case] = []
    if not spec or not spec.strip():
        raise BadRequest("--cases is empty")

    def blade(text):
        try:
            b = int(text)
        except ValueError:
            raise BadRequest(f"--cases: {text!r} is not a blade number") from None
        if not 1 <= b <= n:
            raise BadRequest(f"--cases: blade {b} outside 1..{n}")
        return b

    for item in (s.strip() for s in spec.split(";")):
        if not item:
            raise BadRequest(f"--cases {spec!r}: an empty case between ';'")
        if item.startswith("partial:"):
            fr = []
            for t in item[len("partial:"):].split(","):
                try:
                    f = float(t)
                except ValueError:
                    raise BadRequest(f"--cases: partial fraction {t!r} is not a number") from None
                if not 0.0 < f <= 0.95:
                    raise BadRequest(f"--cases: partial fraction {f:g} outside (0, 0.95] (a shorter stub: list it as lost)")
                fr.append(f)
            out += [Case((), ((b, f),)) for f in fr for b in range(1, n + 1)]
        elif item == "adjacent":
            if n < 3:
                raise BadRequest("--cases adjacent needs at least 3 blades")
            out += [Case(tuple(sorted((b, b % n + 1)))) for b in range(1, n + 1)]
        elif ".." in item:
            a, _, b = item.partition("..")
            a, b = blade(a), blade(b)
            if a > b:
                raise BadRequest(f"--cases {item!r}: the range is empty")
            out += [Case((k,)) for k in range(a, b + 1)]
        elif "+" in item:
            bs = sorted({blade(t) for t in item.split("+")})
            if len(bs) >= n - 1:
                raise BadRequest(f"--cases {item!r}: at least two blades must remain")
            out.append(Case(tuple(bs)))
        else:
            out.append(Case((blade(item),)))
    seen, uniq = set(), []
    for c in out:
        if c not in seen:
            seen.add(c)
            uniq.append(c)
    return uniq


# -- one case: existence constant and stability edge ---------------------------------------------


@dataclass
class CaseModel:
    """The representative rotor of a class of equivalent cases, with its Hopf system."""

    case: Case
    members: list
    cfg: Config
    model: object
    p: np.ndarray  # parameters at rpm_max (Omega replaced where used)
    system: hp.HopfSystem
    k_gamma: float = 0.0  # max over the range of gamma_nl m_b R_b (kg m), design-independent
    k_rpm: float = 0.0  # the speed of that maximum
    gamma_lin_k: float = 0.0  # the same for the linearised gamma of Eq. (26)
    y: np.ndarray | None = None  # the tracked Hopf point (last converged)
    tracked: bool = False

    def p_design(self, d) -> np.ndarray:
        p = self.p.copy()
        for name, v in zip(self.system.design, d):
            p[self.model.parameter_names.index(name)] = v
        return p


def gamma_factor(model, p, rpm: float) -> tuple[float, float]:
    """(gamma_nl m_b R_b, gamma m_b R_b) in kg m at ``rpm``: design-independent (module docstring)."""
    lay = eqm.Layout.of(model)
    pp = hp._p_at(model, p, rpm)
    cl = eqm.clamped_rotor(model, pp, lay)
    if not cl.newton.converged:
        raise BadRequest(f"the hub-clamped rotor does not converge at {rpm:g} rpm ({cl.newton.message})")
    mr = eqm._p(model, pp, "m_b") * eqm._p(model, pp, "R_b")
    return cl.gamma * mr, eqm.linear_gamma(model, pp, lay) * mr


def existence_constant(model, p, rpm_lo: float, rpm_hi: float, n: int = 17) -> tuple[float, float, float]:
    """(K, rpm at K, K of the linearised gamma): max of gamma_nl m_b R_b over [rpm_lo, rpm_hi]
    (a grid of n speeds, then the bounded scalar maximum between the grid neighbours)."""
    from scipy.optimize import minimize_scalar

    rpms = np.linspace(rpm_lo, rpm_hi, n)
    vals = [gamma_factor(model, p, r) for r in rpms]
    k = int(np.argmax([v[0] for v in vals]))
    a, b = rpms[max(0, k - 1)], rpms[min(n - 1, k + 1)]
    res = minimize_scalar(lambda r: -gamma_factor(model, p, r)[0], bounds=(a, b), method="bounded",
                          options={"xatol": 1.0})
    best = (vals[k][0], rpms[k]) if vals[k][0] >= -res.fun else (-res.fun, float(res.x))
    return best[0], float(best[1]), max(v[1] for v in vals)


# -- the problem ----------------------------------------------------------------------------------


@dataclass
class Problem:
    cfg: Config
    rpm_min: float
    rpm_max: float
    cases: list
    vary: tuple = ("ball_diameter", "track_radius", "damping")
    bounds: dict = field(default_factory=dict)
    gamma_max: float = GAMMA_MAX
    speed_margin: float = SPEED_MARGIN
    weights: dict | None = None  # None: total ball mass; else {variable or "mass": weight}
    symmetry: bool = True
    built: list | None = None  # the CaseModels of the last ``design`` run (reused by the charts)

    @property
    def rpm_limit(self) -> float:
        """The lower edge must lie at or below this speed."""
        return self.rpm_min * (1.0 - self.speed_margin)

    @property
    def rpm_limit_high(self) -> float:
        """An upper edge (stability lost going up) must lie at or above this speed."""
        return self.rpm_max * (1.0 + self.speed_margin)

    def bound(self, v):
        return self.bounds.get(v, VARIABLES[v][2])


def check_bounds(cfg: Config, vary, bounds: dict, name: str = "bounds") -> dict:
    """The bound interval of every varied variable (``bounds``, else its default), checked before
    any work, so that the NLP (which keeps to its bounds) never evaluates a design the model does
    not take.  Each interval must be finite with 0 < LO < HI, and each of its ends must be accepted
    by the config's own checks for its key (``config.merge``: the key's range and the
    cross-checks, e.g. ball_diameter < track_radius, the ball mass finite) with the variables not
    varied at their config values and the other varied ones somewhere in their intervals (the
    relation between two varied variables, D_b <= R_b, is a constraint of the NLP).  The track
    lies within the hub: the upper bound of track_radius is at most [hub] radius (the paper's
    track runs at the hub's radius, the top of the default interval; docs/design.md §3).

    Returns {variable: (LO, HI)} of every varied variable; raises ``BadRequest`` naming ``name``
    (the option or argument), the variable, the end and the limit."""
    from itertools import product

    from .config import SCHEMA, ConfigError, _check_value, real

    vary = tuple(vary)
    for v in vary:
        if v not in VARIABLES:
            raise BadRequest(f"design variable {v!r} is not one of {', '.join(VARIABLES)}")
    for key in bounds:
        if key not in VARIABLES:
            raise BadRequest(f"{name}: {key!r} is not a design variable (one of {', '.join(VARIABLES)})")
        if key not in vary:
            raise BadRequest(f"{name} {key}: the variable is not varied")
    iv, told = {}, {}
    for v in vary:
        given = v in bounds
        told[v] = f"{name} {v}" if given else f"{name} {v} (the default {VARIABLES[v][2][0]:g}:{VARIABLES[v][2][1]:g})"
        try:
            lo, hi = bounds[v] if given else VARIABLES[v][2]
        except (TypeError, ValueError):
            raise BadRequest(f"{name} {v} must be a pair (LO, HI), got {bounds[v]!r}") from None
        lo, hi = real(lo, f"{name} {v} low"), real(hi, f"{name} {v} high")
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise BadRequest(f"{told[v]}: need finite 0 < LO < HI, got {lo:g}:{hi:g}")
        iv[v] = (lo, hi)
    order = sorted(vary, key=lambda u: u not in bounds)  # the bounds given first: the culprit, not a default
    for v in order:  # each end in its key's own range first: the ends tried below as corners are then valid
        for end, x in (("low", iv[v][0]), ("high", iv[v][1])):
            try:
                _check_value("autobalancer", v, SCHEMA["autobalancer"][v], x)
            except ConfigError as e:
                raise BadRequest(f"{told[v]}: the {end} end {x:g} {VARIABLES[v][1]} is outside the config's range "
                                 f"({e})") from None
    for v in order:  # then with the config's cross-checks
        unit = VARIABLES[v][1]
        others = [u for u in vary if u != v]
        for end, x in (("low", iv[v][0]), ("high", iv[v][1])):
            error = None
            for corner in product(*(iv[u] for u in others)):  # the config's rules are monotone in each key
                try:
                    cfg.replace(**{f"autobalancer__{u}": c for u, c in zip(others, corner)}, **{f"autobalancer__{v}": x})
                except ConfigError as e:
                    error = e
                    continue
                error = None
                break
            if error is not None:
                near = [u for u in others if u in str(error)]  # the varied keys the config's rule involves
                within = " with " + " and ".join(f"{u} anywhere in {iv[u][0]:g}:{iv[u][1]:g}" for u in near) if near else ""
                raise BadRequest(f"{told[v]}: the {end} end {x:g} {unit} is outside what the config accepts{within} "
                                 f"({error})")
    if "track_radius" in iv:
        r_h = cfg.get("hub", "radius")
        if iv["track_radius"][1] > r_h:
            raise BadRequest(f"{told['track_radius']}: the high end {iv['track_radius'][1]:g} m is beyond the hub: "
                             f"the ball track lies within [hub] radius = {r_h:g} m")
    return iv


def _physical(prob: Problem, x_scaled) -> dict:
    """Design-variable values (config units) from the scaled NLP variables (x / paper value)."""
    vals = {v: float(prob.cfg.get("autobalancer", v)) for v in VARIABLES}
    for v, xs in zip(prob.vary, x_scaled):
        vals[v] = float(xs) * PAPER[v]
    return vals


def _d_of(prob: Problem, vals: dict) -> np.ndarray:
    """(m_b, R_b, c_b) in p's units from design-variable values."""
    rho = prob.cfg.get("autobalancer", "ball_density")
    return np.array([rho * math.pi * vals["ball_diameter"] ** 3 / 6.0, vals["track_radius"], vals["damping"]])


def _dd_dx(prob: Problem, vals: dict) -> np.ndarray:
    """d(m_b, R_b, c_b)/d(scaled varied variables), (3, len(vary))."""
    rho = prob.cfg.get("autobalancer", "ball_density")
    full = {"ball_diameter": np.array([rho * math.pi * vals["ball_diameter"] ** 2 / 2.0, 0, 0]),
            "track_radius": np.array([0, 1.0, 0]), "damping": np.array([0, 0, 1.0])}
    return np.column_stack([full[v] * PAPER[v] for v in prob.vary])


def objective_value(prob: Problem, vals: dict) -> float:
    n = prob.cfg.get("autobalancer", "balls")
    mass = n * _d_of(prob, vals)[0]
    if prob.weights is None:
        return mass
    paper_mass = n * prob.cfg.get("autobalancer", "ball_density") * math.pi * PAPER["ball_diameter"] ** 3 / 6.0
    w = prob.weights
    return w.get("mass", 0.0) * mass / paper_mass + sum(w.get(v, 0.0) * vals[v] / PAPER[v] for v in VARIABLES)


def build_cases(prob: Problem, log=None) -> list[CaseModel]:
    """One ``CaseModel`` per class of equivalent cases (or per case without symmetry)."""
    n = prob.cfg.get("blades", "count")
    classes: dict = {}
    for c in prob.cases:
        rep = canonical(c, n) if prob.symmetry else c
        classes.setdefault(rep, []).append(c)
    out = []
    for rep, members in classes.items():
        ccfg = rep.config(prob.cfg)
        model = model_of(ccfg.structure)
        p = ccfg.parameters(prob.rpm_max)
        cm = CaseModel(rep, members, ccfg, model, p, hp.HopfSystem(model, p))
        cm.k_gamma, cm.k_rpm, cm.gamma_lin_k = existence_constant(model, p, prob.rpm_limit, prob.rpm_max)
        out.append(cm)
        if log:
            log(f"case {rep.label} ({len(members)} equivalent): K = {cm.k_gamma:.5g} kg m at {cm.k_rpm:.0f} rpm")
    return out


def existence_ok(prob: Problem, cm: CaseModel, vals: dict) -> float:
    """gamma_nl at the worst speed, for design ``vals``."""
    d = _d_of(prob, vals)
    return cm.k_gamma / (d[0] * d[1])


# -- the NLP ---------------------------------------------------------------------------------------


@dataclass
class Tracked:
    """One Hopf point followed through the NLP: case, side ("lower": must lie at or below
    rpm_limit; "upper": at or above rpm_limit_high), the last converged y and its normalisation w."""

    cm: CaseModel
    side: str
    y: np.ndarray
    w: np.ndarray


class _Edges:
    """The tracked Hopf speeds (rpm) as functions of the scaled variables, by Newton on the Hopf
    system from the last converged point; Jacobian by the implicit function theorem."""

    def __init__(self, prob: Problem, tracked: list):
        self.prob, self.tracked = prob, tracked
        self.evals = 0

    def _solve(self, x):
        vals = _physical(self.prob, x)
        d = _d_of(self.prob, vals)
        ys = []
        for t in self.tracked:
            y, ok, res, _ = t.cm.system.solve(t.y, d, w=t.w)
            if not ok:
                return vals, d, None
            ys.append(y)
        for t, y in zip(self.tracked, ys):
            t.y = y
        self.evals += 1
        return vals, d, ys

    def value(self, x):
        if errors.interrupted.is_set():  # stopping: finite, cheap and never used (see ``solve_nlp``)
            return np.zeros(len(self.tracked))
        _, _, ys = self._solve(x)
        if ys is None:
            return np.full(len(self.tracked), np.nan)
        return np.array([t.cm.system.rpm(y) for t, y in zip(self.tracked, ys)])

    def jacobian(self, x):
        if errors.interrupted.is_set():
            return np.zeros((len(self.tracked), len(self.prob.vary)))
        vals, d, ys = self._solve(x)
        if ys is None:
            return np.full((len(self.tracked), len(self.prob.vary)), np.nan)
        J = _dd_dx(self.prob, vals)
        return np.vstack([t.cm.system.rpm_gradient(y, d, t.w) @ J for t, y in zip(self.tracked, ys)])


def _callback(edges: _Edges):
    """The Hopf speeds as a CasADi function of the scaled design x (nx -> nc), with its
    Jacobian (x, out -> nc x nx) from the implicit function theorem."""
    import casadi as ca

    nx, nc = len(edges.prob.vary), len(edges.tracked)

    class Dense(ca.Callback):
        """A dense function ``fn`` of dense inputs of sizes ``in_sizes``, output shape ``out``."""

        def __init__(self, name, in_sizes, out, fn, opts=None):
            ca.Callback.__init__(self)
            self.in_sizes, self.out, self.fn = in_sizes, out, fn
            self.construct(name, opts or {})

        def get_n_in(self):
            return len(self.in_sizes)

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(self.in_sizes[i], 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(*self.out)

        def eval(self, arg):
            return [self.fn(np.array(arg[0]).ravel())]

    class Edges(Dense):
        def has_jacobian(self):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            # keep a reference: CasADi does not own Python callbacks
            self._jac = Dense(name, (nx, nc), (nc, nx), edges.jacobian, opts)
            return self._jac

    return Edges("hopf_edges", (nx,), (nc, 1), edges.value)


def _stop_callback(nx: int, ng: int):
    """IPOPT's iteration callback: asks IPOPT to stop (User_Requested_Stop) once an interrupt is flagged."""
    import casadi as ca

    class Stop(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("stop_on_interrupt", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            n = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1}.get(ca.nlpsol_out(i))
            return ca.Sparsity.dense(n, 1) if n is not None else ca.Sparsity(0, 0)

        def eval(self, arg):
            return [1 if errors.interrupted.is_set() else 0]

    return Stop()


def solve_nlp(prob: Problem, cms: list, x0: np.ndarray, tracked: list, mass_cap: float | None = None):
    """IPOPT from x0 (scaled variables).  Constraints, each scaled to 1 at its limit:
    existence m_b R_b gamma_max / K >= 1 per case; each tracked Hopf speed / its limit <= 1
    (lower) or >= 1 (upper).  Returns (x, stats, lam_g, lam_x, g, names, Hopf solves)."""
    import casadi as ca

    nx = len(prob.vary)
    x = ca.MX.sym("x", nx)
    vals = {v: float(prob.cfg.get("autobalancer", v)) for v in VARIABLES}
    for k, v in enumerate(prob.vary):
        vals[v] = x[k] * PAPER[v]
    rho = prob.cfg.get("autobalancer", "ball_density")
    n_balls = prob.cfg.get("autobalancer", "balls")
    m_b = rho * math.pi * vals["ball_diameter"] ** 3 / 6.0
    paper_mass = n_balls * rho * math.pi * PAPER["ball_diameter"] ** 3 / 6.0
    g, lbg, ubg, names = [], [], [], []
    if mass_cap is not None:  # second stage: the least damping at (at most) the optimal mass
        f = vals["damping"] / PAPER["damping"]
        g.append(n_balls * m_b / mass_cap)
        lbg.append(-ca.inf)
        ubg.append(1.0)
        names.append(("mass", None, None))
    elif prob.weights is None:
        f = n_balls * m_b / paper_mass  # scaled by the paper's mass (the optimum is the same)
    else:
        w = prob.weights
        f = w.get("mass", 0.0) * n_balls * m_b / paper_mass + sum(w.get(v, 0.0) * vals[v] / PAPER[v] for v in VARIABLES)
    # the config's own check: a ball fits its track (D_b < R_b), as D_b / R_b <= 1
    g.append(vals["ball_diameter"] / vals["track_radius"])
    lbg.append(-ca.inf)
    ubg.append(1.0)
    names.append(("fit", None, None))
    for cm in cms:
        g.append(m_b * vals["track_radius"] * prob.gamma_max / cm.k_gamma)
        lbg.append(1.0)
        ubg.append(ca.inf)
        names.append(("existence", cm, None))
    edges = _Edges(prob, tracked)
    cb = None
    if tracked:
        cb = _callback(edges)
        e = cb(x)
        for k, t in enumerate(tracked):
            if t.side == "lower":
                g.append(e[k] / prob.rpm_limit)
                lbg.append(-ca.inf)
                ubg.append(1.0)
            else:
                g.append(e[k] / prob.rpm_limit_high)
                lbg.append(1.0)
                ubg.append(ca.inf)
            names.append(("stability", t.cm, t.side))
    lbx = [prob.bound(v)[0] / PAPER[v] for v in prob.vary]
    ubx = [prob.bound(v)[1] / PAPER[v] for v in prob.vary]
    nlp = {"x": x, "f": f, "g": ca.vertcat(*g)}
    opts = {"ipopt.hessian_approximation": "limited-memory", "ipopt.print_level": 0, "print_time": False,
            "ipopt.sb": "yes", "ipopt.bound_relax_factor": 0.0, "ipopt.tol": 1e-9, "ipopt.acceptable_tol": 1e-7, "ipopt.max_iter": 200}
    stop = _stop_callback(nx, len(g))  # kept referenced while the solver lives: CasADi does not own it
    opts["iteration_callback"] = stop
    solver = ca.nlpsol("design", "ipopt", nlp, opts)
    # Ctrl-C while IPOPT runs: a Python exception raised inside a callback would be swallowed by
    # CasADi (a warning and a solver status, and the design went on to report a result), so the
    # signal only flags the interrupt here; the callbacks return at once, the iteration callback
    # stops IPOPT, and leaving the block raises the interrupt.  No interrupted solve is used.
    with errors.deferred_interrupts():
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    st = solver.stats()
    if st["return_status"] == "User_Requested_Stop":  # only our callback asks: an interrupt
        errors.raise_if_interrupted()
        raise KeyboardInterrupt()
    return (np.array(sol["x"]).ravel(), st, np.array(sol["lam_g"]).ravel(), np.array(sol["lam_x"]).ravel(),
            np.array(sol["g"]).ravel(), names, edges.evals)


# -- the whole design ------------------------------------------------------------------------------


#: ball-diameter levels of the start grid, as multiples of the least diameter that exists with the margin
D_FACTORS = (1.0 + 1e-6, 1.03, 1.07, 1.15, 1.3, 1.5)


def least_diameter(prob: Problem, cms: list, track_radius: float) -> float:
    """The least D_b (m) with gamma_nl <= gamma_max in every case at ``track_radius``:
    m_b R_b >= K / gamma_max (closed form, module docstring)."""
    k = max(cm.k_gamma for cm in cms)
    rho = prob.cfg.get("autobalancer", "ball_density")
    return (6.0 * k / (prob.gamma_max * track_radius * rho * math.pi)) ** (1.0 / 3.0)


def grid_points(prob: Problem, cms: list, levels: dict | None = None) -> list[dict]:
    """The coarse start grid: geometric levels within the bounds of the track radius and the
    damping; the ball diameter (if varied) at ``D_FACTORS`` times the least diameter that
    exists with the margin at that track radius (so existence holds by construction),
    within its bounds."""
    levels = GRID if levels is None else levels
    others = [v for v in prob.vary if v != "ball_diameter"]
    lv = [np.geomspace(*prob.bound(v), levels[v]) for v in others]
    pts = []
    combos = np.array(np.meshgrid(*lv, indexing="ij")).reshape(len(others), -1).T if others else [()]
    for combo in combos:
        vals = {v: float(prob.cfg.get("autobalancer", v)) for v in VARIABLES}
        vals.update({v: float(c) for v, c in zip(others, combo)})
        if "ball_diameter" not in prob.vary:
            pts.append(vals)
            continue
        lo, hi = prob.bound("ball_diameter")
        d_min = least_diameter(prob, cms, vals["track_radius"])
        for f in D_FACTORS[: levels["ball_diameter"]]:
            d = max(lo, d_min * f)
            if d <= hi and d < vals["track_radius"]:
                pts.append({**vals, "ball_diameter": d})
    return pts


@dataclass
class Verdict:
    """One case at one design: gamma_nl at the worst speed, the lower and upper edges, and
    whether every constraint holds."""

    cm: CaseModel
    gamma: float
    lower: hp.Edge | None = None
    upper: hp.Edge | None = None
    ok: bool = False
    why: str = ""


def check_case(prob: Problem, cm: CaseModel, vals: dict, step: float = 0.04) -> Verdict:
    """Existence with the margin, then the scan down from rpm_max (to a quarter of rpm_min)
    and up (to 1.5 rpm_max): stable on [rpm_limit, rpm_limit_high]?"""
    g = existence_ok(prob, cm, vals)
    v = Verdict(cm, g)
    if g > prob.gamma_max * (1 + VERIFY_RTOL):
        v.why = f"gamma_nl = {g:.4g} > {prob.gamma_max:g} at {cm.k_rpm:.0f} rpm"
        return v
    p = cm.p_design(_d_of(prob, vals))
    v.lower = hp.locate_edge(cm.model, p, prob.rpm_max, 0.25 * prob.rpm_min, step=step, system=cm.system)
    if v.lower.kind == "unstable":
        v.why = v.lower.note
        return v
    if not v.lower.rpm <= prob.rpm_limit * (1 + VERIFY_RTOL):
        v.why = f"lower edge ({v.lower.kind}) at {v.lower.rpm:.2f} rpm > {prob.rpm_limit:g} ({v.lower.note})"
        return v
    v.upper = hp.locate_edge(cm.model, p, prob.rpm_max, 1.5 * prob.rpm_max, step=step, system=cm.system)
    if not v.upper.rpm >= prob.rpm_limit_high * (1 - VERIFY_RTOL):
        v.why = f"upper edge ({v.upper.kind}) at {v.upper.rpm:.2f} rpm < {prob.rpm_limit_high:g} ({v.upper.note})"
        return v
    v.ok = True
    return v


def feasible(prob: Problem, cms: list, vals: dict, step: float = 0.04, stop: bool = True) -> tuple[bool, list]:
    """(every case satisfied?, [Verdict]); ``stop``: at the first violated case."""
    out = []
    for cm in cms:
        out.append(check_case(prob, cm, vals, step))
        if stop and not out[-1].ok:
            return False, out
    return all(v.ok for v in out), out


def _track(prob: Problem, verdicts: list, tracked: list) -> bool:
    """Add the Hopf points of ``verdicts`` (at a feasible design) to ``tracked``, one per case and
    side (replacing one of another pair); True if anything changed."""
    changed = False
    for v in verdicts:
        for side, e in (("lower", v.lower), ("upper", v.upper)):
            if e is None or e.kind != "hopf" or e.y is None:
                continue
            old = [t for t in tracked if t.cm is v.cm and t.side == side]
            if old and abs(old[0].cm.system.rpm(old[0].y) - e.rpm) < 1e-3:
                continue
            for t in old:
                tracked.remove(t)
            tracked.append(Tracked(v.cm, side, e.y, e.w))
            changed = True
    return changed


def _rounds(prob: Problem, cms: list, x_start, tracked: list, mass_cap, log) -> dict:
    """IPOPT, then a fresh verification scan of every case at its answer (1% steps); if a pair
    not tracked limits there, track it (from that scan) and solve again, ``ROUNDS`` at most."""
    x, rounds, evals, t_nlp = np.array(x_start, float), [], 0, 0.0
    x_ok = x.copy()  # x_start is feasible (verified by the caller)
    for rnd in range(ROUNDS):
        ts = time.perf_counter()
        x, st, lam_g, lam_x, gval, names, ev = solve_nlp(prob, cms, x, tracked, mass_cap)
        t_nlp += time.perf_counter() - ts
        evals += ev
        vals = _physical(prob, x)
        ok, rows = feasible(prob, cms, vals, step=0.01, stop=False)
        rounds.append({"stage": "mass" if mass_cap is None else "least damping at that mass",
                       "status": st["return_status"], "iterations": int(st["iter_count"]), "x": vals,
                       "verified": ok, "tracked": [f"{t.cm.case.label} ({t.side})" for t in tracked]})
        if log:
            log(f"{rounds[-1]['stage']}, round {rnd + 1}: IPOPT {st['return_status']} after {st['iter_count']} "
                f"iterations, verified: {ok}")
        if ok:
            break
        if not _track(prob, [v for v in rows if v.lower is not None], tracked):
            # the limiting crossing was not found at the answer (e.g. unstable at rpm_max): bisect
            # toward the last verified point for the feasible design nearest the answer, whose scan
            # finds that crossing next to its limit, and track it from there
            a, b, rows_a = 0.0, 1.0, None
            for _ in range(10):
                mid = 0.5 * (a + b)
                ok_m, rows_m = feasible(prob, cms, _physical(prob, x_ok + mid * (x - x_ok)), step=0.01, stop=False)
                a, b, rows_a = (mid, b, rows_m) if ok_m else (a, mid, rows_a)
            if rows_a is None or not _track(prob, rows_a, tracked):
                break
            x = x_ok + a * (x - x_ok)
            x_ok = x.copy()
    ok = ok and st["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    return {"x": x, "lam_g": lam_g, "lam_x": lam_x, "g": gval, "names": names, "rows": rows, "ok": ok,
            "rounds": rounds, "evals": evals, "time": t_nlp, "status": st["return_status"]}


def design(prob: Problem, log=None) -> dict:
    """Solve the design problem; the JSON-ready result (see ``autobal design``).  The balanced
    states solved on the way are kept for the run (``hopf.memo_states``): the scans ask for the
    same speeds again."""
    with hp.memo_states():
        return _design(prob, log)


def _design(prob: Problem, log=None) -> dict:
    t0 = time.perf_counter()
    n_balls = prob.cfg.get("autobalancer", "balls")
    if n_balls != 2:
        raise BadRequest(f"design needs [autobalancer] balls = 2 (got {n_balls}): one ball balances only where "
                         "gamma = 1, and 3 or more balance on a family (see docs/design.md)")
    check_undamaged(prob.cfg)
    check_bounds(prob.cfg, prob.vary, prob.bounds)  # before any work: the NLP keeps to the bounds
    cms = build_cases(prob, log)
    prob.built = cms
    t_cases = time.perf_counter() - t0
    # the coarse grid, lightest first; the first feasible point starts the NLP
    pts = sorted(grid_points(prob, cms), key=lambda v: objective_value(prob, v))
    start, scanned, start_rows = None, 0, None
    for vals in pts:
        if any(existence_ok(prob, cm, vals) > prob.gamma_max for cm in cms):
            continue
        scanned += 1
        ok, rows = feasible(prob, cms, vals)
        if log:
            log(f"  grid point {vals}: {'feasible' if ok else rows[-1].why}")
        if not ok:  # the case that failed is tried first next time (early rejection)
            cms.remove(rows[-1].cm)
            cms.insert(0, rows[-1].cm)
            continue
        start, start_rows = vals, rows
        break
    t_grid = time.perf_counter() - t0 - t_cases
    if log:
        log(f"start grid: {len(pts)} points, {scanned} scanned, start {start}")
    base = {"rpm_from": prob.rpm_min, "rpm_to": prob.rpm_max, "rpm_limit": prob.rpm_limit,
            "rpm_limit_high": prob.rpm_limit_high, "gamma_max": prob.gamma_max, "speed_margin": prob.speed_margin,
            "vary": list(prob.vary), "bounds": {v: list(prob.bound(v)) for v in prob.vary},
            "classes": [{"representative": cm.case.label, "members": [c.label for c in cm.members]} for cm in cms],
            "grid": {"points": len(pts), "edge_scans": scanned}}
    if start is None:
        base.update({"feasible": False, "converged": True, "optimum": None,
                     "reason": "no point of the start grid satisfies every case",
                     "timing_s": {"cases": t_cases, "grid": t_grid, "total": time.perf_counter() - t0}})
        return base
    tracked: list = []
    _track(prob, start_rows, tracked)
    x0 = np.array([start[v] / PAPER[v] for v in prob.vary])
    res = _rounds(prob, cms, x0, tracked, None, log)
    stages = [res]
    if prob.weights is None and "damping" in prob.vary and res["ok"]:
        # the mass objective leaves the damping free within the feasible interval: fix it as the
        # least damping at the optimal mass (a second NLP), so the optimum is one design
        mass = objective_value(prob, _physical(prob, res["x"]))
        res2 = _rounds(prob, cms, res["x"], tracked, mass * (1 + 1e-9), log)
        stages.append(res2)
        if res2["ok"]:
            res = res2
    x, lam_g, lam_x, gval, names, rows, ok = (res[k] for k in ("x", "lam_g", "lam_x", "g", "names", "rows", "ok"))
    rounds = [r for st in stages for r in st["rounds"]]
    evals = sum(st["evals"] for st in stages)
    t_nlp = sum(st["time"] for st in stages)
    t_total = time.perf_counter() - t0
    vals = _physical(prob, x)
    per_case, active = [], []
    dm = _d_of(prob, vals)
    for v in rows:
        for member in v.cm.members:
            per_case.append({
                "case": member.label, "representative": v.cm.case.label, "ok": v.ok, "why": v.why,
                "stability_edge_rpm": None if v.lower is None or v.lower.kind == "unstable" else v.lower.rpm,
                "edge_kind": None if v.lower is None else v.lower.kind,
                "hopf_frequency_hz": None if v.lower is None else v.lower.frequency_hz,
                "upper_edge_rpm": None if v.upper is None else v.upper.rpm,
                "upper_edge_kind": None if v.upper is None else v.upper.kind,
                "gamma_nonlinear_max": v.gamma, "gamma_max_rpm": v.cm.k_rpm,
                "gamma_linear_max": v.cm.gamma_lin_k / (dm[0] * dm[1])})
    tol = 1e-6
    for (kind, cm, side), gv, lg in zip(names, gval, lam_g):
        if kind == "fit":
            if abs(gv - 1.0) <= 1e-5 or abs(lg) > tol:
                active.append({"constraint": "ball fits its track (D_b <= R_b)", "value": float(gv),
                               "multiplier": float(lg)})
            continue
        if kind == "mass":
            if abs(gv - 1.0) <= 1e-5 or abs(lg) > tol:
                active.append({"constraint": "mass (at most the optimal mass: the least-damping stage)",
                               "value": float(gv), "multiplier": float(lg)})
            continue
        if abs(gv - 1.0) <= 1e-5 or abs(lg) > tol:
            limit = {"existence": f"gamma_nl <= {prob.gamma_max:g}", "lower": f"edge <= {prob.rpm_limit:g} rpm",
                     "upper": f"upper edge >= {prob.rpm_limit_high:g} rpm"}[kind if side is None else side]
            active.append({"constraint": kind if side is None else f"stability ({side} edge)", "case": cm.case.label,
                           "members": [c.label for c in cm.members],
                           "speed_rpm": cm.k_rpm if kind == "existence" else
                           gv * (prob.rpm_limit if side == "lower" else prob.rpm_limit_high),
                           "limit": limit, "value": float(gv), "multiplier": float(lg)})
    for v, xv, lx in zip(prob.vary, x, lam_x):
        lo, hi = prob.bound(v)
        val = xv * PAPER[v]
        if abs(lx) > tol or abs(val - lo) <= 1e-7 * hi or abs(val - hi) <= 1e-7 * hi:
            side = "lower" if abs(val - lo) < abs(val - hi) else "upper"
            active.append({"constraint": f"{side} bound", "variable": v, "value": val, "multiplier": float(lx)})
    errors.raise_if_interrupted()  # never a result of an interrupted solve
    optimum = {"balls": 2, **{v: vals[v] for v in VARIABLES}, "ball_density": prob.cfg.get("autobalancer", "ball_density")}
    status = res["status"]
    base.update({
        "feasible": bool(ok), "converged": status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and bool(ok),
        "optimum": optimum, "ball_mass_kg": float(dm[0]),
        "objective": {"kind": "total ball mass (kg)" if prob.weights is None else "weighted",
                      "weights": prob.weights, "value": objective_value(prob, vals)},
        "start": {v: start[v] for v in VARIABLES}, "active_constraints": active, "cases": per_case,
        "ipopt": {"status": status, "rounds": rounds, "hopf_solves": evals},
        "timing_s": {"cases": t_cases, "grid": t_grid, "nlp": t_nlp, "total": t_total},
    })
    return base
