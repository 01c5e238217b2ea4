"""Design charts of ``autobal design --plot DIR`` and of the report's design section (issue 18):
contours of the stability edge (the lower Hopf speed of the balanced branch, rpm) over (ball
diameter, c_b) and over (track radius, c_b) for the worst damage case at the optimum (the case
whose edge is highest), the third variable at its optimal value, with the optimum and the
paper's design (13 mm, 25 mm, 0.02 kg/s) marked.

How a cell is computed (``edge_map``).  The Hopf point is a smooth function of the design
values, so it is *continued* over the chart, not searched for in every cell:

- the grid contains the optimum's own values (and the paper's, when inside the window), so the
  seed is the Hopf point the design run located and verified at the optimum;
- from each solved cell the Hopf system of ``runtime.engine.hopf`` is continued to its four
  neighbours (breadth first; a cell that fails from one neighbour is tried again from the
  others), in sub-steps: predictor y + (dy/dd) dd with dy/dd = -G_y^-1 G_d (the IFT derivative
  ``HopfSystem.sensitivity``), Newton corrector, the step halved when Newton fails or lands
  away from the predictor (another pair), the normalisation w renewed from every accepted point;
- the edge may lie above rpm_max (the Hopf point exists there too); the colour scale stops at
  ``RPM_CEIL`` rpm_max, and the rpm_max level is drawn.

Nothing is decided from a linear estimate, and no number is plotted that was not solved for.
A cell's value is the lower end of the stable interval of the balanced branch that contains
rpm_max (or, where the state is unstable at rpm_max, of the highest stable interval below
RPM_CEIL rpm_max), and a continued point is plotted only when ``verify_edge`` confirms that on
the nonlinear equilibrium and its eigenvalues.  Every cell the continuation leaves without a
verified edge is scanned once (``scan_cell``: down from rpm_max or from the ceiling, as
``hopf.locate_edge``); an edge found so seeds the continuation again.  Cells are classified
(``STATUS_TEXT``) and drawn differently:

- an edge: coloured by its speed, one colour per cell (nothing interpolated); the lines of the
  limit rpm_min (1 - margin) and of rpm_max are contours between solved cells;
- stable down to the scan floor (light blue), unstable at every scanned speed (grey), no
  balanced state at any scanned speed (light grey), not solved (white);
- existence with the margin fails (gamma_nl > gamma_max, the closed form of
  ``design.existence_ok``, from the nonlinear hub-clamped rotor): hatched ``//``; gamma_nl > 1
  (no balanced state at the worst speed at all): hatched ``xx``;
- an edge below rpm_max with the state unstable at rpm_max (found by a scan): dotted.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..engine import design as ds
from ..engine import equilibrium as eqm
from ..engine import hopf as hp

CHART_GRID = 9  # levels per axis (before the optimum's and the paper's values are inserted)
RPM_CEIL = 1.5  # the colour scale stops at RPM_CEIL rpm_max
VERIFY_DELTA = 0.005  # relative speed offset of the stability checks either side of a Hopf point
MAX_HALVINGS = 4  # a failing neighbour step is halved at most this often (sub-steps of 1/16)
PRED_RTOL = 0.02  # Newton may move the speed and the frequency by this (relative) from the predictor

SCAN_STEP = 0.04  # relative speed step of the per-cell scan that seeds cells the continuation did not reach
SCAN_FLOOR = 0.25  # the scans go down to SCAN_FLOOR rpm_min (as ``design.check_case``)
CONT_MAX_IT = 12  # Newton iterations per continuation sub-step (a good predictor needs 3-5)

# cell status codes of ``EdgeMap.status``
EDGE = 0  # a verified lower stability edge (the value is plotted)
BELOW = 1  # the balanced state is stable down to the scan floor: the edge lies below the chart's speeds
NO_STABLE = 2  # on the scan, the balanced state is unstable at every speed where it exists
NO_STATE = 3  # on the scan, no balanced state at any speed
UNSOLVED = 4  # a stable speed was found but the Hopf system below it did not converge
SEED, CONTINUED, SCANNED = 0, 1, 2  # ``EdgeMap.source``; -1: no Hopf point
SOURCE_TEXT = {SEED: "the optimum's", CONTINUED: "continued from a neighbour", SCANNED: "located by a scan"}
STATUS_TEXT = {EDGE: "edge", BELOW: "stable down to the scan floor", NO_STABLE: "unstable at every scanned speed",
               NO_STATE: "no balanced state at any scanned speed", UNSOLVED: "not solved"}


@dataclass
class EdgeMap:
    """One chart's data.  ``xs`` (len nx): values of ``xkey`` (config units, m); ``cs`` (len nc):
    c_b (kg/s); arrays of shape (nc, nx), row i = cs[i], column j = xs[j]:

    - ``hopf_rpm``: the continued Hopf speed (rpm), NaN where not solved;
    - ``edge_rpm``: the same where verified as the lower stability edge (``status`` EDGE), else NaN;
    - ``status``: EDGE, BELOW, NO_STABLE, NO_STATE or UNSOLVED (``STATUS_TEXT``);
    - ``gamma``: gamma_nl at the case's worst speed (closed form, every cell);
    - ``stable_at_max``: the balanced state at rpm_max is stable (eigenvalues; False where absent).
    """

    xkey: str
    xs: np.ndarray
    cs: np.ndarray
    hopf_rpm: np.ndarray
    edge_rpm: np.ndarray
    status: np.ndarray
    gamma: np.ndarray
    stable_at_max: np.ndarray
    seconds: float = 0.0
    newton_solves: int = 0
    fixed: dict = field(default_factory=dict)  # the design variable held at its optimal value
    scanned: int = 0  # cells scanned (``scan_cell``)
    source: np.ndarray | None = None  # (nc, nx): how the cell's Hopf point was found, SOURCE_TEXT


def _renorm(sysm: hp.HopfSystem, y) -> np.ndarray:
    """The normalisation w = v / |v|^2 at a solution y, so w^H v = 1 holds there exactly."""
    n = sysm.n
    v = np.concatenate([y[n + 1:3 * n + 1], y[3 * n + 1:5 * n + 1]])
    return v / float(v @ v)


def correct(sysm: hp.HopfSystem, y, d, w, max_it: int = CONT_MAX_IT):
    """Newton corrector on the Hopf system from a predictor y: plain Newton steps (equilibrated
    LU), stopping as ``HopfSystem.solve`` does (scaled residual below hp.HOPF_TOL and a step below
    1e-9 (1 + |y|)), and giving up as soon as the scaled residual does not at least halve: from a
    good predictor Newton converges quadratically, and a failing step is then halved by the
    caller instead of being searched for (why not ``HopfSystem.solve``: its line search spends
    up to 30 iterations on a target that has no nearby solution).  Returns (y, converged)."""
    y = np.array(y, float)
    prev = math.inf
    for _ in range(max_it):
        g, J = sysm.G(y, d, w), sysm.Gy(y, d, w)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(J))):
            return y, False
        rs = np.abs(J).max(axis=1)
        rs[rs == 0] = 1.0
        merit = float(np.max(np.abs(g) / rs))
        if merit > 0.5 * prev:
            return y, False
        prev = merit
        Js = J / rs[:, None]
        cscale = np.abs(Js).max(axis=0)
        cscale[cscale == 0] = 1.0
        try:
            step = np.linalg.solve(Js / cscale[None, :], -g / rs) / cscale
        except np.linalg.LinAlgError:
            return y, False
        y = y + step
        if merit < hp.HOPF_TOL and np.all(np.abs(step) <= 1e-9 * (1 + np.abs(y))):
            return y, True
    g, J = sysm.G(y, d, w), sysm.Gy(y, d, w)
    rs = np.abs(J).max(axis=1)
    rs[rs == 0] = 1.0
    return y, bool(np.all(np.isfinite(g)) and np.max(np.abs(g) / rs) < hp.HOPF_TOL)


def continue_hopf(sysm: hp.HopfSystem, y, w, d_from, d_to, counter=None):
    """Continue the Hopf point y (normalisation w) at design d_from (p's units: m_b kg, R_b m,
    c_b kg/s) to d_to.  Returns (y, w) at d_to, or None if the step could not be completed.
    Sub-steps start at the whole step and are halved (at most MAX_HALVINGS times) when Newton
    fails or moves the Hopf speed or frequency more than PRED_RTOL from the IFT predictor."""
    d_from, d_to = np.asarray(d_from, float), np.asarray(d_to, float)
    s, h, halvings = 0.0, 1.0, 0
    y, w = np.array(y, float), np.array(w, float)
    sens = None  # dy/dd at (y, d0, w): the same for a halved sub-step from the same point
    while s < 1.0:
        h = min(h, 1.0 - s)
        d0 = d_from + s * (d_to - d_from)
        d1 = d_from + (s + h) * (d_to - d_from)
        if sens is None:
            sens = sysm.sensitivity(y, d0, w)
        pred = y + sens @ (d1 - d0)
        yn, ok = correct(sysm, pred, d1, w)
        if counter is not None:
            counter[0] += 1
        n = sysm.n
        close = ok and abs(yn[n] - pred[n]) <= PRED_RTOL * abs(pred[n]) and \
            abs(yn[5 * n + 1] - pred[5 * n + 1]) <= PRED_RTOL * abs(pred[5 * n + 1])
        if not close:
            halvings += 1
            if halvings > MAX_HALVINGS:
                return None
            h *= 0.5
            continue
        y, s = yn, s + h
        w = _renorm(sysm, y)
        sens = None
        h *= 2.0  # a successful step: try a longer one next
    return y, w


def _same_state(q, qb, lay) -> bool:
    """q (from the Hopf system) is the balanced state qb: equal up to the balls' labelling, angles mod 2 pi."""
    best = math.inf
    for order in (lay.balls, lay.balls[::-1]):
        qq = qb.copy()
        qq[lay.balls] = qb[order]
        diff = q - qq
        diff[lay.balls] = (diff[lay.balls] + math.pi) % (2 * math.pi) - math.pi
        best = min(best, float(np.max(np.abs(diff))))
    return best <= 1e-6 * (1.0 + float(np.max(np.abs(qb))))


def verify_edge(cm, d, y, sysm, rpm_max: float, scanned: bool = False) -> tuple[bool, bool, str]:
    """(is the stability edge, balanced state stable at rpm_max, why not) for the Hopf point y at
    design d, decided on the nonlinear equilibrium (``equilibrium.balanced`` and its eigenvalues):

    - the balanced state at the Hopf speed is y's q;
    - it is stable at (1 + VERIFY_DELTA) and unstable at (1 - VERIFY_DELTA) times the Hopf speed;
    - the edge is the lower end of the stable interval that contains rpm_max (when the state is
      stable there: then it must be stable at every speed of a SCAN_STEP grid from the Hopf speed
      up to rpm_max, so a small stable window lower down is not taken for the edge), else of the
      highest stable interval: then the Hopf point must lie above rpm_max, unless ``scanned``
      (it came from ``scan_cell``, which found the highest interval from the top)."""
    model, lay = cm.model, eqm.Layout.of(cm.model)
    p = cm.p_design(d)
    rpm = sysm.rpm(y)
    at = lambda r: _balanced_fast(model, hp._p_at(model, p, r), lay)
    q_max, st_max = at(rpm_max)
    stable_max = q_max is not None and st_max.stable
    q0, _ = at(rpm)
    if q0 is None or not _same_state(sysm.q(y), q0, lay):
        return False, stable_max, "the Hopf point's state is not the balanced state"
    qa, sa = at(rpm * (1 + VERIFY_DELTA))
    if qa is None or not sa.stable:
        return False, stable_max, "the balanced state is not stable just above the Hopf point"
    qb, sb = at(rpm * (1 - VERIFY_DELTA))
    if qb is not None and sb.stable:
        return False, stable_max, "no change of stability at the Hopf point"
    if stable_max:
        if rpm >= rpm_max:
            return False, stable_max, "stable at rpm_max below the Hopf point: the edge of another interval"
        r = rpm * (1 + VERIFY_DELTA)
        while r < rpm_max:
            r = min(rpm_max, r * (1 + SCAN_STEP))
            qq, ss = at(r)
            if qq is None or not ss.stable:
                return False, stable_max, f"unstable at {r:.0f} rpm between the Hopf point and rpm_max"
    elif rpm < rpm_max and not scanned:
        return False, stable_max, "unstable at rpm_max: the highest stable interval is found by a scan"
    return True, stable_max, ""


def chart_levels(lo: float, hi: float, n: int, include=()) -> np.ndarray:
    """n geometric (c_b) or linear levels in [lo, hi] with the values ``include`` inserted (sorted,
    duplicates within 1e-9 relative dropped)."""
    base = list(np.geomspace(lo, hi, n)) if lo > 0 and hi / lo > 5 else list(np.linspace(lo, hi, n))
    vals = sorted(base + [float(v) for v in include if lo <= v <= hi])
    out = [vals[0]]
    for v in vals[1:]:
        if abs(v - out[-1]) > 1e-9 * abs(v):
            out.append(v)
    return np.array(out)


def _balanced_fast(model, p, lay):
    """(q, Stability) of the balanced state, or (None, reason): the closed form gamma_nl > 1 of the
    hub-clamped rotor (nonlinear) rules it out before ``equilibrium.balanced`` would continue in
    the ball mass to the fold (slow, and the same verdict)."""
    cl = hp.clamped_rotor(model, p, lay)
    if cl.newton.converged and cl.gamma > 1.0:
        return None, f"gamma_nl = {cl.gamma:.4g} > 1"
    return hp.balanced_at(model, p, lay, cl)


def scan_cell(prob, cm, d):
    """Seed a cell the continuation did not reach: scan the balanced state down from rpm_max if
    it is stable there, else from RPM_CEIL rpm_max, by relative steps SCAN_STEP (eigenvalues of
    the nonlinear equilibrium at each speed); from the first stable speed, ``hopf.locate_edge``
    finds the lower end of that stable interval.  Returns (status, hopf.Edge or None)."""
    model, lay = cm.model, eqm.Layout.of(cm.model)
    p = cm.p_design(d)
    floor, rpm = SCAN_FLOOR * prob.rpm_min, RPM_CEIL * prob.rpm_max
    q, st = _balanced_fast(model, hp._p_at(model, p, prob.rpm_max), lay)
    if q is not None and st.stable:  # the interval that contains rpm_max (the definition of ``verify_edge``)
        rpm = prob.rpm_max
    seen_state = False
    while rpm >= floor:
        q, st = _balanced_fast(model, hp._p_at(model, p, rpm), lay)
        if q is not None:
            seen_state = True
            if st.stable:
                e = hp.locate_edge(model, p, rpm, floor, step=SCAN_STEP, system=cm.system)
                if e.kind == "below":
                    return BELOW, e
                if e.kind == "hopf" and e.y is not None:
                    return EDGE, e
                return UNSOLVED, e  # a fold, or the Hopf system did not converge
        rpm *= 1.0 - SCAN_STEP
    return (NO_STABLE if seen_state else NO_STATE), None


def edge_map(prob, cm, opt: dict, xkey: str, xs, cs, seed_y, seed_w, log=None) -> EdgeMap:
    """The edge over xs (values of ``xkey``, config units) x cs (c_b, kg/s), the other variable at
    ``opt``.  ``seed_y``/``seed_w``: the Hopf point (and its normalisation) at the design ``opt``,
    which must be a node of the grid (``chart_levels(..., include=...)``).

    Breadth-first continuation from the seed (module docstring); every cell it leaves without a
    verified edge is scanned once (``scan_cell``), and an edge found so seeds the continuation
    again.  ``EdgeMap.scanned`` counts those scans."""
    t0 = time.perf_counter()
    xs, cs = np.asarray(xs, float), np.asarray(cs, float)
    nc, nx = len(cs), len(xs)
    vals = lambda i, j: {**opt, xkey: float(xs[j]), "damping": float(cs[i])}
    dof = lambda i, j: ds._d_of(prob, vals(i, j))
    gamma = np.array([[ds.existence_ok(prob, cm, vals(i, j)) for j in range(nx)] for i in range(nc)])
    hopf_rpm = np.full((nc, nx), np.nan)
    edge_rpm = np.full((nc, nx), np.nan)
    status = np.full((nc, nx), UNSOLVED)
    stable_max = np.zeros((nc, nx), bool)
    source = np.full((nc, nx), -1)
    i0 = int(np.argmin(np.abs(cs - opt["damping"])))
    j0 = int(np.argmin(np.abs(xs - opt[xkey])))
    if not (math.isclose(cs[i0], opt["damping"], rel_tol=1e-9) and math.isclose(xs[j0], opt[xkey], rel_tol=1e-9)):
        raise ValueError("edge_map: the seed design must be a node of the grid")
    sysm = cm.system
    sol: dict = {}  # cell -> (y, w) of a solved Hopf point (an edge or not)
    tried, scanned = set(), set()
    counter = [0]
    queue = deque()

    def settle(i, j, y, w, how):
        """Record the Hopf point y at cell (i, j) if it is the cell's first or a verified edge."""
        ok, smax, _ = verify_edge(cm, dof(i, j), y, sysm, prob.rpm_max, how == SCANNED)
        if (i, j) in sol and not ok:
            return
        sol[(i, j)] = (y, w)
        source[i, j] = how
        hopf_rpm[i, j] = sysm.rpm(y)
        stable_max[i, j] = smax
        if ok:
            status[i, j], edge_rpm[i, j] = EDGE, sysm.rpm(y)
        for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            if 0 <= a < nc and 0 <= b < nx and status[a, b] != EDGE and ((a, b), (i, j)) not in tried:
                queue.append(((a, b), (i, j)))

    def drain():
        while queue:
            (a, b), (i, j) = queue.popleft()
            if status[a, b] == EDGE or ((a, b), (i, j)) in tried:
                continue
            tried.add(((a, b), (i, j)))
            y, w = sol[(i, j)]
            got = continue_hopf(sysm, y, w, dof(i, j), dof(a, b), counter)
            if got is not None:  # else: tried again from another solved neighbour, if one comes
                settle(a, b, *got, CONTINUED)

    settle(i0, j0, np.array(seed_y, float), np.array(seed_w, float), SEED)
    drain()
    while True:
        todo = [(i, j) for i in range(nc) for j in range(nx) if status[i, j] != EDGE and (i, j) not in scanned]
        if not todo:
            break
        i, j = todo[0]
        scanned.add((i, j))
        st, e = scan_cell(prob, cm, dof(i, j))
        if st == EDGE:
            settle(i, j, e.y, e.w, SCANNED)
            if status[i, j] != EDGE:  # the scan's Hopf point failed the verification
                status[i, j] = UNSOLVED
            drain()
        else:
            status[i, j] = st
            if e is not None and e.kind == "below":
                stable_max[i, j] = True  # stable from RPM_CEIL rpm_max down: at rpm_max too
    em = EdgeMap(xkey, xs, cs, hopf_rpm, edge_rpm, status, gamma, stable_max, time.perf_counter() - t0, counter[0],
                 {k: v for k, v in opt.items() if k not in (xkey, "damping")}, len(scanned), source)
    if log:
        counts = ", ".join(f"{int((status == k).sum())} {t}" for k, t in STATUS_TEXT.items())
        log(f"chart over ({xkey}, damping): {nc}x{nx} cells: {counts}; {counter[0]} continuation solves, "
            f"{len(scanned)} cell scans, {em.seconds:.1f} s")
    return em


def chart_window(prob, cm, opt: dict, xkey: str) -> tuple[float, float]:
    """The chart's range of ``xkey`` (m), within the variable's bounds: from 0.95 times the value
    where gamma_nl = 1 (below it no balanced state exists at the case's worst speed: closed form,
    gamma_nl is proportional to 1 / (m_b R_b)) up to the bound, and at most 1.4 times the
    optimum's diameter (heavier balls only lose stability at the top of the range)."""
    lo, hi = prob.bound(xkey)
    g = ds.existence_ok(prob, cm, opt)  # gamma_nl at the optimum
    if xkey == "ball_diameter":
        at_one = opt[xkey] * g ** (1.0 / 3.0)  # m_b ~ D^3
        hi = min(hi, 1.4 * opt[xkey])
    else:
        at_one = opt[xkey] * g
    return max(lo, 0.95 * at_one), hi


def draw_chart(em: EdgeMap, prob, opt: dict, case_label: str, path: Path) -> Path:
    """Write the chart of ``em`` as PNG at ``path`` and PDF beside it (``figures._save``, atomic)."""
    from matplotlib.patches import Patch

    import matplotlib

    from .figures import _save, plt

    scale = 1e3
    X, C = np.meshgrid(em.xs * scale, em.cs)
    ceil = RPM_CEIL * prob.rpm_max
    fig, ax = plt.subplots(figsize=(6.6, 4.9))
    z = np.ma.masked_invalid(em.edge_rpm)
    handles = []
    if z.count():
        lo = float(np.nanmin(em.edge_rpm))
        top = float(np.nanmax(em.edge_rpm))
        norm = matplotlib.colors.Normalize(vmin=math.floor(min(lo, prob.rpm_limit) / 500) * 500,
                                           vmax=min(ceil, math.ceil(max(top, prob.rpm_limit + 1) / 500) * 500))
        # one colour per solved cell (nearest shading): nothing between the nodes is invented
        pm = ax.pcolormesh(X, C, z, cmap="viridis", norm=norm, shading="nearest")
        fig.colorbar(pm, ax=ax, label="stability edge (lower Hopf speed), rpm", extend="max" if top > ceil else "neither")
        for level, color, style, label in ((prob.rpm_limit, "r", "-", f"edge = {prob.rpm_limit:g} rpm (the limit)"),
                                           (prob.rpm_max, "k", "--", f"edge = rpm_max = {prob.rpm_max:g} rpm")):
            if z.count() >= 4 and np.nanmin(em.edge_rpm) < level < np.nanmax(em.edge_rpm):
                cl = ax.contour(X, C, z, levels=[level], colors=color, linewidths=1.4, linestyles=style)
                if cl.allsegs and any(len(seg) for seg in cl.allsegs[0]):  # a line between solved cells
                    ax.clabel(cl, fmt=lambda v: f"{v:.0f} rpm", fontsize=7)
                    handles.append(plt.Line2D([], [], color=color, lw=1.4, ls=style, label=label))
    for code, color in ((NO_STABLE, "0.55"), (NO_STATE, "0.85"), (BELOW, "#9ecae1")):
        mask = em.status == code
        if mask.any():
            ax.pcolormesh(X, C, np.ma.masked_where(~mask, np.ones_like(X)), cmap=matplotlib.colors.ListedColormap([color]),
                          shading="nearest", alpha=0.85)
            handles.append(Patch(color=color, label={NO_STABLE: "unstable at every scanned speed",
                                                     NO_STATE: "no balanced state at any scanned speed",
                                                     BELOW: f"stable down to {SCAN_FLOOR * prob.rpm_min:g} rpm"}[code]))
    for mask, hatch, label in ((em.gamma > 1.0, "xx", "no balanced state at the worst speed (gamma_nl > 1)"),
                               ((em.gamma > prob.gamma_max) & (em.gamma <= 1.0), "//",
                                f"no balanced state with the margin (gamma_nl > {prob.gamma_max:g})"),
                               ((em.status == EDGE) & ~em.stable_at_max & (em.edge_rpm < prob.rpm_max), "..",
                                f"unstable at {prob.rpm_max:g} rpm above the edge")):
        if mask.any():
            ax.contourf(X, C, mask.astype(float), levels=[0.5, 1.5], colors="none", hatches=[hatch])
            handles.append(Patch(facecolor="none", edgecolor="k", hatch=hatch, label=label))
    if (em.status == UNSOLVED).any():
        handles.append(Patch(facecolor="w", edgecolor="0.5", label="not solved (Hopf system did not converge)"))
    ax.plot(X.ravel(), C.ravel(), ".", color="0.3", ms=2)
    ax.plot(opt[em.xkey] * scale, opt["damping"], "r*", ms=14, mec="k", label="optimum")
    paper = (ds.PAPER[em.xkey] * scale, ds.PAPER["damping"])
    ax.plot(*paper, "ws", mec="k", ms=8, label="paper (13 mm, 25 mm, 0.02 kg/s)"
            if em.xkey == "ball_diameter" else "paper's R_b, c_b (25 mm, 0.02 kg/s)")
    ax.set_yscale("log")
    ax.set_xlabel({"ball_diameter": "ball diameter D_b (mm)", "track_radius": "track radius R_b (mm)"}[em.xkey])
    ax.set_ylabel("ball damping c_b (kg/s)")
    held = ", ".join(f"{'D_b' if k == 'ball_diameter' else 'R_b'} = {v * 1e3:.3f} mm" for k, v in em.fixed.items()
                     if k in ("ball_diameter", "track_radius"))
    ax.set_title(f"{case_label}, {prob.rpm_min:g}-{prob.rpm_max:g} rpm, {held}", fontsize=9)
    h0, _ = ax.get_legend_handles_labels()
    ax.legend(handles=h0 + handles, fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.subplots_adjust(bottom=0.32)
    return _save(fig, path, tight=False)


def worst_verdict(prob, res: dict):
    """The verdict (``design.check_case``, 4% scan) of the case whose lower edge at the optimum is
    the highest Hopf point, or None."""
    opt = {k: res["optimum"][k] for k in ds.VARIABLES}
    cms = prob.built if prob.built else ds.build_cases(prob)
    verdicts = [ds.check_case(prob, cm, opt) for cm in cms]
    return max((v for v in verdicts if v.lower is not None and v.lower.kind == "hopf" and v.lower.y is not None),
               key=lambda v: v.lower.rpm, default=None)


def chart_maps(prob, res: dict, grid: int = CHART_GRID, log=None) -> tuple[list, object]:
    """The two EdgeMaps (over (D_b, c_b) and over (R_b, c_b)) for the worst case at the optimum
    ``res["optimum"]``, each grid x grid levels plus the optimum's (and the paper's) values;
    ([], None) when no case has a Hopf edge at the optimum."""
    with hp.memo_states():  # the cells ask for the same balanced states again (rpm_max above all)
        return _chart_maps(prob, res, grid, log)


def _chart_maps(prob, res: dict, grid: int, log) -> tuple[list, object]:
    worst = worst_verdict(prob, res)
    if worst is None:
        return [], None
    opt = {k: res["optimum"][k] for k in ds.VARIABLES}
    cm = worst.cm
    cs = chart_levels(*prob.bound("damping"), grid, include=(opt["damping"], ds.PAPER["damping"]))
    maps = []
    for xkey in ("ball_diameter", "track_radius"):
        xs = chart_levels(*chart_window(prob, cm, opt, xkey), grid, include=(opt[xkey], ds.PAPER[xkey]))
        if log:
            log(f"chart: edge over ({xkey}, damping), {len(cs)}x{len(xs)}, case {cm.case.label}")
        maps.append(edge_map(prob, cm, opt, xkey, xs, cs, worst.lower.y, worst.lower.w, log))
    return maps, worst


def charts(prob, res: dict, out_dir: Path, log=None, grid: int = CHART_GRID) -> list[Path]:
    """Draw the two design charts into ``out_dir`` (PNG + PDF); returns the PNG paths."""
    maps, worst = chart_maps(prob, res, grid, log)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    opt = {k: res["optimum"][k] for k in ds.VARIABLES}
    return [draw_chart(em, prob, opt, worst.cm.case.label, out_dir / f"design_edge_{em.xkey}_damping.png")
            for em in maps]
