"""Fixed-point branches continued in one numeric parameter, with their special points.

The parameter is the speed (``rpm``) or any numeric config key (``blades.drag``,
``autobalancer.damping``, ``hub.eccentricity``, ``autobalancer.ball_diameter``, ...), the
speed then held at ``rpm``.  Each branch is followed by pseudo-arclength continuation
(``palc``) of y = (q, value) on r(q, p(value)) = 0, so it passes folds; dr/dvalue is a
central difference of the compiled residual.  Along it, at every accepted point:

- stability from the eigenvalues of the compiled df/dx (``equilibrium.stability``);
- a **fold** (limit point) where the parameter component of the tangent changes sign,
  located by bisection on the step; there a real eigenvalue of r_q crosses zero;
- a **Hopf point** where the number of unstable complex eigenvalues changes, located the
  same way, with its critical eigenvalue;
- a **branch point** where a real eigenvalue crosses zero while the parameter goes on
  (the balls' symmetry breaks: the balanced branch ending on the merged one meets it here).

A branch ends at the range's ends, where it closes, where it leaves the model's range
(``equilibrium.TIP_RANGE``), at a fold where the balls meet (the balanced branch goes on
as its own relabelling: its end), or where the corrector fails; the reason is kept.
Starts are every fixed point (``--branch all``) at a few values across the range, so a
branch that exists only inside the range is found too; a start already on a traced
branch is skipped.

Example (a few seconds once the model is compiled)::

    from autobal.runtime.config import defaults
    res = trace(defaults().replace(blades__missing=[3]), "rpm", 9000, 9400)
    [h["value"] for b in res.branches for h in b.hopf]      # about 9198.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import analysis
from . import equilibrium as eqm
from .config import NON_MODEL_SECTIONS, Config, ConfigError, check_rpm, check_value
from .palc import Curve, Point
from .results import Serializable

STARTS = 5  # parameter values at which every fixed point seeds a branch
STEPS_PER_RANGE = 40  # the range spans this many scaled units
MAX_POINTS = 600  # per direction of one branch
MEET = "the balls meet: the balanced branch ends on the merged branch (a symmetry-breaking branch point)"
STRUCTURE_KEYS = {"blades.count", "blades.modes", "blades.missing", "autobalancer.balls", "model.form",
                  "blades.length_loss"}


class Parameter:
    """value -> parameter vector p (and the speed), through a validated config."""

    def __init__(self, cfg: Config, name: str, rpm: float | None):
        self.cfg, self.name = cfg, name
        if not isinstance(name, str):
            raise analysis.BadRequest(f"--param must be rpm or a config key such as blades.drag, got {name!r}")
        if name == "rpm":
            if rpm is not None:
                raise analysis.BadRequest("--rpm is not used with --param rpm: the speed is the continuation "
                                          "parameter (give its range with --from and --to)")
            self.rpm = None
        else:
            if name in STRUCTURE_KEYS or "." not in name:
                raise analysis.BadRequest(f"--param {name!r}: give rpm or a numeric config key such as blades.drag "
                                          "(structure keys need a new model)")
            section, key = name.split(".", 1)
            if section in NON_MODEL_SECTIONS:
                raise analysis.BadRequest(f"--param {name!r}: [{section}] keys ({NON_MODEL_SECTIONS[section]}) do not "
                                          "enter the model's parameter vector, so every branch would be flat; "
                                          "continue in rpm or a key of [hub], [bearing], [shaft], [blades] or "
                                          "[autobalancer]")
            try:
                value = cfg.get(section, key)
            except (KeyError, ConfigError):
                raise analysis.BadRequest(f"--param {name!r} is not a config key") from None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise analysis.BadRequest(f"--param {name!r} is not a numeric key")
            if rpm is None:
                raise analysis.BadRequest(f"--param {name} needs --rpm (the speed held fixed)")
            self.rpm = check_rpm(rpm, "--rpm")
            if self.rpm == 0:
                raise analysis.BadRequest("--rpm must be > 0 (at rest the balls have no centrifugal force)")
        self._p = lru_cache(maxsize=4096)(self._vector)

    def check_range(self, lo, hi) -> tuple[float, float]:
        """(lo, hi) as floats, each a usable value of the parameter: a speed in [0, MAX_RPM] rpm, or a
        value the config accepts for the key (its range and cross-checks); they must differ."""
        if self.rpm is None:
            lo, hi = check_rpm(lo, "--from"), check_rpm(hi, "--to")  # fixed points need a speed > 0: 0 is skipped
        else:
            section, key = self.name.split(".", 1)
            lo = check_value(self.cfg, section, key, lo, f"--from ({self.name})")
            hi = check_value(self.cfg, section, key, hi, f"--to ({self.name})")
        if lo == hi:
            raise analysis.BadRequest("--from and --to must differ")
        return lo, hi

    def _vector(self, value: float):
        if self.rpm is None:
            return self.cfg.parameters(value, self.cfg.structure.present)
        section, key = self.name.split(".", 1)
        try:
            c = self.cfg.replace(**{f"{section}__{key}": value})
        except ConfigError:
            return None
        return c.parameters(self.rpm, self.cfg.structure.present)

    def p(self, value: float):
        return self._p(float(value))

    def speed(self, value: float) -> float:
        return float(value) if self.rpm is None else self.rpm


@dataclass
class BranchPoint:
    value: float
    q: np.ndarray
    stability: eqm.Stability
    kind: str
    tangent_value: float  # the parameter component of the unit tangent (scaled)


@dataclass
class Branch:
    kind: str
    points: list = field(default_factory=list)  # BranchPoint, ascending arclength
    folds: list = field(default_factory=list)
    hopf: list = field(default_factory=list)
    branch_points: list = field(default_factory=list)
    ends: list = field(default_factory=list)  # why each end is an end


@dataclass
class Result(Serializable):
    """The branches of one run (``to_dict()``: the ``branches`` JSON)."""

    parameter: str
    value_from: float
    value_to: float
    rpm: float | None
    branches: list
    model: object = field(repr=False, default=None)
    par: Parameter | None = field(repr=False, default=None)
    failed_starts: int = 0  # fixed points whose Newton did not converge at the start values
    tracer: "_Tracer | None" = field(repr=False, default=None)  # the scales the branches were traced in

    def to_dict(self) -> dict:
        """The ``branches`` JSON: every point and special point has ``value`` and ``rpm``."""
        model, par = self.model, self.par
        out = []
        for b in self.branches:
            pts = [_point_dict(model, par, bp) for bp in b.points]
            out.append({"kind": b.kind, "points": pts,
                        "folds": [_special_dict(model, par, s) for s in b.folds],
                        "hopf": [_special_dict(model, par, s) for s in b.hopf],
                        "branch_points": [_special_dict(model, par, s) for s in b.branch_points],
                        "ends": b.ends})
        return {"parameter": self.parameter, "from": self.value_from, "to": self.value_to,
                "rpm": self.rpm, "branches": out, "failed_starts": self.failed_starts}


def _common(model, par: Parameter, value, q) -> dict:
    lay = eqm.Layout.of(model)
    p = par.p(value)
    k_s = float(p[model.parameter_names.index("k_s")])
    return {"value": float(value), "rpm": par.speed(value), "bearing_load_N": k_s * math.hypot(q[0], q[1]),
            "ball_angles_deg": [float(v) for v in eqm.wrap_degrees(np.degrees(q[lay.balls]))]}


def _point_dict(model, par, bp: BranchPoint) -> dict:
    d = _common(model, par, bp.value, bp.q)
    d.update({"stable": bool(bp.stability.stable), "max_real_eig": float(bp.stability.max_real), "kind": bp.kind})
    return d


def _special_dict(model, par, s: dict) -> dict:
    d = _common(model, par, s["value"], s["q"])
    d.update({k: v for k, v in s.items() if k not in ("q", "value")})
    return d


# -- counting eigenvalues -------------------------------------------------------------------------


def _unstable_count(st: eqm.Stability) -> int:
    """Eigenvalues with real part above the stability tolerance."""
    return int(np.sum(st.eigenvalues.real > st.tolerance))


def _crossing(st: eqm.Stability, complex_pair: bool = False) -> complex:
    """The eigenvalue nearest the imaginary axis (the one crossing at a located change),
    among the complex ones for a Hopf point."""
    ev = st.eigenvalues
    if complex_pair:
        c = ev[np.abs(ev.imag) > 1e-9 * max(1.0, float(np.abs(ev).max()))]
        ev = c if len(c) else ev
    return complex(ev[int(np.argmin(np.abs(ev.real)))])


# -- tracing ---------------------------------------------------------------------------------------


class _Tracer:
    def __init__(self, model, par: Parameter, lo: float, hi: float, scale_q: np.ndarray):
        self.model, self.par, self.lo, self.hi = model, par, lo, hi
        self.lay = eqm.Layout.of(model)
        self.n = model.n_dof
        span = max(hi - lo, 1e-12)
        self.scale = np.concatenate([scale_q, [span / STEPS_PER_RANGE]])
        self.dv = 1e-6 * max(abs(lo), abs(hi), span)
        self.curve = Curve(self.H, self.J, self.scale, h_max=0.5)

    def H(self, y):
        p = self.par.p(y[-1])
        if p is None:
            return np.full(self.n, np.nan)
        return self.model.static_residual(y[:-1], p)

    def J(self, y):
        """[r_q, dr/dvalue]: the parameter column by a central difference, one-sided at a
        bound of the key's range."""
        q, v = y[:-1], y[-1]
        p, pa, pb = self.par.p(v), self.par.p(v + self.dv), self.par.p(v - self.dv)
        if p is None or (pa is None and pb is None):
            return np.full((self.n, self.n + 1), np.nan)
        ra = self.model.static_residual(q, pa if pa is not None else p)
        rb = self.model.static_residual(q, pb if pb is not None else p)
        d = (ra - rb) / (self.dv * ((pa is not None) + (pb is not None)))
        return np.column_stack([self.model.static_jacobian(q, p), d])

    def point(self, pt: Point, direction: int = 1) -> BranchPoint:
        """A branch point; its tangent is oriented along the branch's order (``direction``
        -1 for the part traced toward lower values, which is stored reversed)."""
        q, v = pt.y[:-1], pt.y[-1]
        st = eqm.stability(self.model, self.par.p(v), q)
        return BranchPoint(float(v), q.copy(), st, eqm.classify(q, self.lay), float(direction * pt.t[-1]))

    def special(self, a: Point, b: Point, test, kind: str) -> dict:
        """The located point where ``test`` changes on the step a -> b."""
        hit = self.curve.locate(a, b, test, tol=1e-12)
        q, v = hit.y[:-1], hit.y[-1]
        st = eqm.stability(self.model, self.par.p(v), q)
        out = {"kind": kind, "value": float(v), "q": q.copy(), "max_real_eig": float(st.max_real)}
        z = _crossing(st, complex_pair=kind == "hopf")
        out["eigenvalue"] = [float(z.real), float(abs(z.imag))]
        if kind == "hopf":
            out["frequency_hz"] = float(abs(z.imag) / (2 * math.pi))
        return out

    def balls_meet(self, a: Point, b: Point) -> dict:
        """Where the balanced branch ends between a and b: gamma_nl = 1 (Section 2 of
        docs/fixed_points.md), located by Brent's method on the nonlinear clamped rotor;
        the state there has both balls at the resultant's angle."""
        from scipy.optimize import brentq

        g = lambda v: eqm.clamped_rotor(self.model, self.par.p(v), self.lay).gamma - 1.0
        va, vb = a.y[-1], b.y[-1]
        v = brentq(g, va, vb, xtol=1e-9 * max(1.0, abs(va))) if g(va) * g(vb) < 0 else va
        cl = eqm.clamped_rotor(self.model, self.par.p(v), self.lay)
        q = cl.q.copy()
        ref = a.y[:-1][self.lay.balls]  # unwrapped like the branch's own points
        q[self.lay.balls] = ref + np.angle(np.exp(1j * (math.atan2(cl.target[1], cl.target[0]) - ref)))
        st = eqm.stability(self.model, self.par.p(v), q)
        return {"kind": "branch_point", "value": float(v), "q": q, "max_real_eig": float(st.max_real),
                "eigenvalue": [float(_crossing(st).real), 0.0], "note": MEET}

    def run(self, y0, direction: int, branch: Branch) -> str:
        """Follow the curve from y0 with the parameter initially moving along ``direction``;
        adds its points (in the branch's order) to ``branch`` and returns why it stopped."""
        pts: list[BranchPoint] = []
        try:
            return self._run(y0, direction, branch, pts)
        finally:
            branch.points += pts if direction > 0 else pts[::-1]

    def _run(self, y0, direction: int, branch: Branch, pts: list) -> str:
        t0 = self.curve.tangent(y0)
        if t0 is None:
            return f"no tangent at the start ({y0[-1]:.6g}): a singular point"
        if t0[-1] * direction < 0 or (t0[-1] == 0 and direction < 0):
            t0 = -t0
        prev = Point(np.array(y0, float), t0)
        bp_prev = self.point(prev, direction)
        count_prev = _unstable_count(bp_prev.stability)
        for n, pt in enumerate(self.curve.trace(prev.y, prev.t, 0.05)):
            v = pt.y[-1]
            if v > self.hi or v < self.lo:  # land on the end of the range
                edge = self.hi if v > self.hi else self.lo
                if abs(edge - prev.y[-1]) <= 1e-9 * max(1.0, abs(edge)):
                    return f"reached the end of the range at {edge:g}"
                y = self.curve.land(prev, pt, edge)
                if y is not None:
                    pts.append(self.point(Point(y, pt.t), direction))
                return f"reached the end of the range at {edge:g}"
            bp = self.point(pt, direction)
            if eqm.tip_ratio(self.model, self.par.p(v), bp.q) > eqm.TIP_RANGE:
                return f"left the model's range (blade tips beyond {eqm.TIP_RANGE:g} L) at {v:.6g}"
            if branch.kind == "balanced" and self.lay.n_balls == 2 and \
                    eqm.clamped_rotor(self.model, self.par.p(v), self.lay).gamma > 1.0:
                # the balls met: the balanced branch crossed onto the merged one at a pitchfork
                s = self.balls_meet(prev, pt)
                branch.branch_points.append(s)
                st = eqm.stability(self.model, self.par.p(s["value"]), s["q"])
                pts.append(BranchPoint(s["value"], s["q"], st, "balanced", 0.0))
                return f"ends at {s['value']:.6g}, where the balls meet and the balanced branch joins the merged one"
            count = _unstable_count(bp.stability)
            fold = pt.t[-1] * prev.t[-1] < 0
            if fold:
                branch.folds.append(self.special(prev, pt, lambda x: x.t[-1] * prev.t[-1] > 0, "fold"))
            elif count != count_prev:
                # an odd change is a real eigenvalue crossing, an even one a complex pair (Hopf)
                c0 = count_prev
                kind = "hopf" if (count - count_prev) % 2 == 0 else "branch_point"
                s = self.special(prev, pt, lambda x: _unstable_count(
                    eqm.stability(self.model, self.par.p(x.y[-1]), x.y[:-1])) == c0, kind)
                (branch.hopf if kind == "hopf" else branch.branch_points).append(s)
            pts.append(bp)
            if n > 8 and _passes(prev.y, pt.y, y0, self.scale, self.lay, pt.h):
                return "closed: the branch returns to its start"
            if len(pts) > MAX_POINTS:
                return f"stopped after {MAX_POINTS} points at {v:.6g}"
            prev, bp_prev, count_prev = pt, bp, count
        return f"the corrector failed at {prev.y[-1]:.6g} (no step above the minimum)"


def _passes(a, b, y0, scale, lay, h: float) -> bool:
    """Does the step a -> b pass within half a step of y0 (scaled, angles wrapped)?"""
    d0 = scaled_difference(y0, a, scale, lay)
    seg = scaled_difference(b, a, scale, lay)
    w = float(np.clip(d0 @ seg / max(float(seg @ seg), 1e-300), 0.0, 1.0))
    return float(np.linalg.norm(d0 - w * seg)) < 0.5 * max(h, 1e-6)


def scaled_difference(y, y_ref, scale, lay) -> np.ndarray:
    """(y - y_ref) / scale with the ball angles' differences wrapped into (-pi, pi]."""
    d = (np.asarray(y, float) - y_ref) / scale
    d[lay.balls] = np.angle(np.exp(1j * (y[lay.balls] - y_ref[lay.balls]))) / scale[lay.balls]
    return d


def _on_branch(b: Branch, value: float, q, tracer: "_Tracer", tol: float = 1e-6) -> bool:
    """Is (q, value) on branch b (any ball labelling)?  Newton at ``value`` from the branch's
    state interpolated there, then a scaled comparison."""
    lay, scale = tracer.lay, tracer.scale[:-1]
    p = tracer.par.p(value)
    for a, c in zip(b.points[:-1], b.points[1:]):
        if (a.value - value) * (c.value - value) > 0 or a.value == c.value:
            continue
        w = (value - a.value) / (c.value - a.value)
        res = eqm.newton(tracer.model, p, a.q + w * (c.q - a.q))
        if not res.converged:
            continue
        for qq in eqm._relabellings(q, lay):
            if float(np.abs(scaled_difference(qq, res.q, scale, lay)).max()) < tol:
                return True
    return False


def trace(cfg: Config, param: str, lo: float, hi: float, rpm: float | None = None, starts: int = STARTS,
          progress=None, searched=None) -> Result:
    """Every fixed-point branch met in [lo, hi] of ``param`` (see the module docstring).

    ``param``, ``lo``, ``hi`` and ``rpm`` are checked first (``Parameter``, ``Parameter.check_range``):
    ``BadRequest``, a ``ValueError``, names what is not usable.  ``searched``: the complete
    searches the branches start from, [(value, [Equilibrium, ...]), ...] (``equilibrium.equilibria``
    with "all"); by default they are run here at ``starts`` values across the range."""
    par = Parameter(cfg, param, rpm)
    lo, hi = par.check_range(lo, hi)
    if not hi > lo:
        lo, hi = min(lo, hi), max(lo, hi)
    model = analysis.model_of(cfg.structure)
    lay = eqm.Layout.of(model)
    if searched is None:
        searched = []
        for v in np.linspace(lo, hi, max(2, starts)):
            p = par.p(v)
            if p is None or par.speed(v) <= 0:
                continue
            searched.append((float(v), eqm.equilibria(model, p, "all" if lay.n_balls else "none")))
            if progress:
                progress()
    res = Result(param, lo, hi, par.rpm, [], model, par)
    extend(res, searched, progress)
    return res


def extend(res: Result, searched, progress=None) -> int:
    """Add to ``res`` the branches through the states of ``searched`` (as in ``trace``) that lie on
    none of its branches; returns how many were added.  The first seeds fix the scales of the
    tracing (``_coordinate_scale``)."""
    seeds, failed = _seeds(searched)
    res.failed_starts += failed
    if not seeds:
        return 0
    if res.tracer is None:
        lay = eqm.Layout.of(res.model)
        res.tracer = _Tracer(res.model, res.par, res.value_from, res.value_to,
                             eqm._coordinate_scale(res.model, res.par.p(seeds[0][0]), lay, [e.q for _, e in seeds]))
    before = len(res.branches)
    new = _trace_seeds(res.tracer, seeds, res.branches, progress)
    res.branches = res.branches + _without_repeats(new, res.tracer, res.branches)
    return len(res.branches) - before


def _seeds(searched) -> tuple[list, int]:
    """(value, Equilibrium) for every converged isolated state of the searches (members of a
    balanced family are not continued), and the count of unconverged ones."""
    seeds, failed = [], 0
    for v, eqs in searched:
        for e in eqs:
            if e.q is not None and e.converged and e.family is None:
                seeds.append((float(v), e))
            elif e.q is not None and not e.converged:
                failed += 1
    return seeds, failed


def _trace_seeds(tracer: "_Tracer", seeds, known: list, progress) -> list:
    """A branch through each seed that is on no branch of ``known`` nor of those traced here."""
    branches: list[Branch] = []
    for v, e in seeds:
        if any(_on_branch(b, v, e.q, tracer) for b in known + branches):
            continue
        b = Branch(e.branch)
        y0 = np.concatenate([e.q, [v]])
        low = tracer.run(y0, -1, b)
        t0 = tracer.curve.tangent(y0)
        t_start = 0.0 if t0 is None else abs(float(t0[-1]))  # oriented like the high run
        b.points.append(BranchPoint(v, e.q.copy(), e.stability, e.branch, t_start))
        high = "closed: the branch returns to its start" if low.startswith("closed") else tracer.run(y0, +1, b)
        b.ends = [low, high]
        branches.append(b)
        if progress:
            progress()
    return branches


def _without_repeats(branches: list[Branch], tracer: "_Tracer", known: tuple = ()) -> list[Branch]:
    """Drop a branch whose sampled points all lie on an earlier one or on one of ``known`` (at a
    branch point the continuation goes on along one of the crossing curves, so a later seed can
    retrace it)."""
    out: list[Branch] = []
    for b in branches:
        sample = b.points[:: max(1, len(b.points) // 6)]
        if any(all(_on_branch(o, pt.value, pt.q, tracer) for pt in sample) for o in list(known) + out if o.kind == b.kind):
            continue
        out.append(b)
    return out
