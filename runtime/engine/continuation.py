"""Every fixed point over a range of speeds by continuation (``sweep --method continuation``).

The complete search at one speed (``equilibrium.all_equilibria``: the balanced state, the
pattern grid and the deflated multistart; about 0.7 s for two balls) repeats at every speed
what continuation carries from one speed to the next.  So it runs only at the **check
speeds**:

- the ends of the range and requested speeds about ``CHECK_SPACING`` apart;
- the requested speeds either side of every fold, branch point and branch end inside the
  range, where a branch can be born or end (found after each round of tracing, until a
  round finds nothing new).

Every isolated state those searches find seeds a branch (``branches.trace``:
pseudo-arclength continuation through folds, existence on the nonlinear residual); a state
on no branch so far has its branch traced too.  At every other speed, each place a branch
crosses it gives a guess, corrected by Newton at that speed (stability from the compiled
Jacobian there), and the balanced state, or why there is none (its family with 3+ balls), is
solved directly, as in the search (``equilibrium.with_balanced``).  A guess that does not
converge, or converges more than ``GUESS_DISTANCE`` (scaled) from itself, sends its speed to
the complete search.  Each point says how it was found (``found_by``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from . import analysis
from . import equilibrium as eqm
from .branches import Result, extend, scaled_difference, trace
from .config import Config
from .errors import raise_if_interrupted

CHECK_SPACING = 4000.0  # rpm between the speeds searched in full across the range
MIN_SPEEDS = 6  # fewer requested speeds are each searched in full: a trace would cost more than it saves
MAX_ROUNDS = 4  # rounds of searches next to new folds and ends
GUESS_DISTANCE = 0.5  # scaled units: a guess corrected farther than this jumped to another state


@dataclass
class RangeSets:
    """The fixed points at each requested speed (``points``: ``equilibrium`` sets in request
    order, each with ``found_by`` "search" or "continuation"), the speeds searched in full
    (``checked_rpm``, ascending) and the traced branches (``branches``; None when every speed was
    searched)."""

    points: list
    checked_rpm: list
    branches: Result | None


def _search(piece) -> list:
    cfg, rpm = piece
    st = cfg.structure
    return eqm.equilibria(analysis.model_of(st), cfg.parameters(rpm, st.present), "all")


def check_speeds(speeds: list[float]) -> list[float]:
    """The requested speeds nearest to points ``CHECK_SPACING`` apart over the range, both ends
    included (``speeds`` ascending)."""
    n = max(2, math.ceil((speeds[-1] - speeds[0]) / CHECK_SPACING) + 1)
    arr = np.asarray(speeds)
    return sorted({speeds[int(np.argmin(np.abs(arr - t)))] for t in np.linspace(speeds[0], speeds[-1], n)})


def event_speeds(res: Result, speeds: list[float]) -> set[float]:
    """The requested speeds either side of each fold, branch point and branch end strictly inside
    the range (``speeds`` ascending)."""
    lo, hi = speeds[0], speeds[-1]
    tol = 1e-9 * max(1.0, hi)
    values = []
    for b in res.branches:
        values += [s["value"] for s in b.folds + b.branch_points]
        values += [v for v in _end_values(b) if lo + tol < v < hi - tol]
    arr = np.asarray(speeds)
    out = set()
    for v in values:
        k = int(np.searchsorted(arr, v))
        out.update(speeds[j] for j in (k - 1, k) if 0 <= j < len(speeds))
    return out


def _crossings(points, rpm: float) -> list:
    """States of the branch interpolated where its speed passes ``rpm``."""
    out, last = [], None
    for k, a in enumerate(points):
        if a.value == rpm and last != k - 1:  # a point on the speed (once, where two points repeat it)
            out.append(a.q)
            last = k
        elif a.value == rpm:
            last = k
        elif k + 1 < len(points) and (a.value - rpm) * (points[k + 1].value - rpm) < 0:
            b = points[k + 1]
            w = (rpm - a.value) / (b.value - a.value)
            out.append(a.q + w * (b.q - a.q))
    return out


def read_off(res: Result, cfg: Config, rpm: float) -> list | None:
    """The fixed points at ``rpm`` from the branches of ``res`` (in ``all_equilibria``'s form), or
    None where a guess fails (the speed then needs the complete search)."""
    model, lay = res.model, eqm.Layout.of(res.model)
    p = cfg.parameters(rpm, cfg.structure.present)
    scale = res.tracer.scale[:-1]
    others = []
    for b in res.branches:
        for guess in _crossings(b.points, rpm):
            e = eqm._finish(model, p, b.kind, guess, lay)
            if not e.converged or float(np.abs(scaled_difference(e.q, guess, scale, lay)).max()) > GUESS_DISTANCE:
                return None
            e.branch = eqm.classify(e.q, lay)
            others.append(e)
    return eqm.with_balanced(model, p, lay, others)


def applies(cfg: Config, rpms) -> bool:
    """Continuation pays: balls, no speed of 0, at least ``MIN_SPEEDS`` distinct speeds."""
    speeds = {float(r) for r in rpms}
    return cfg.structure.n_balls > 0 and len(speeds) >= MIN_SPEEDS and min(speeds) > 0


def equilibrium_sets(cfg: Config, rpms, executor: str = "serial", scheduler: str | None = None,
                     progress: bool = False) -> RangeSets:
    """Every fixed point at each of ``rpms`` (speeds in rpm, validated, any order), by the method of
    the module docstring; the complete searches run on ``executor``.  Only where it ``applies``."""
    from .executor import run_pieces

    model = analysis.model_of(cfg.structure)
    speeds = sorted({float(r) for r in rpms})
    searched: dict[float, list] = {}

    def search(rs) -> list[float]:
        rs = sorted(set(rs) - searched.keys())
        if rs:
            found = run_pieces(_search, [(cfg, r) for r in rs], executor, scheduler,
                               progress="sweep (complete search)" if progress else None)
            searched.update(zip(rs, found))
        return rs

    if not applies(cfg, rpms):
        raise ValueError("equilibrium_sets: fewer than MIN_SPEEDS speeds, a speed of 0 or no balls "
                         "(search every speed: sweep.sweep(method='search'))")
    search(check_speeds(speeds))
    res = trace(cfg, "rpm", speeds[0], speeds[-1], searched=sorted(searched.items()))
    for _ in range(MAX_ROUNDS):
        new = search(event_speeds(res, speeds)) if res.branches else []
        if not new:
            break
        extend(res, [(r, searched[r]) for r in new])
    sets = {}
    todo = [r for r in speeds if r not in searched] if res.branches else []
    with eqm.Progress(progress and bool(todo) and sys.stderr.isatty(), "sweep (from the branches)") as bar:
        bar.add(len(todo))
        for r in todo:
            raise_if_interrupted()
            eqs = read_off(res, cfg, r)
            if eqs is not None:
                sets[r] = (eqs, "continuation")
            bar.step()
    search([r for r in speeds if r not in sets])
    sets.update({r: (eqs, "search") for r, eqs in searched.items()})
    points = []
    for r in map(float, rpms):
        eqs, how = sets[r]
        points.append(dict(analysis.set_dict(model, cfg.parameters(r, cfg.structure.present), r, eqs), found_by=how))
    return RangeSets(points, sorted(searched), res)


def _end_values(b) -> list[float]:
    """The parameter values at a branch's two ends (its first and last points along the arclength)."""
    return [b.points[0].value, b.points[-1].value] if b.points else []


def branch_ends(res: Result | None) -> list[dict]:
    """Each traced branch's kind, where its ends lie inside the range (``ended_at_rpm``: [] when
    both reach the range's ends) and why each end is an end."""
    if res is None:
        return []
    lo, hi = res.value_from, res.value_to
    tol = 1e-9 * max(1.0, hi)
    return [{"branch": b.kind, "ended_at_rpm": [float(v) for v in _end_values(b) if lo + tol < v < hi - tol],
             "reason": "; ".join(b.ends)} for b in res.branches]
