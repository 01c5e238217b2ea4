"""Continuation of fixed-point branches in speed (natural-parameter continuation).

Each branch starts from its seed at the first speed (``equilibrium``) and is followed with
the previous solution as the guess.  When Newton fails, the speed step is halved (up to
``max_halvings`` times); a branch that still cannot be continued, or whose balanced
solution stops existing (gamma > 1), is reported as ending there, with the reason.
Each branch is one serial piece: branches can run in parallel (``executor``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import analysis
from . import equilibrium as eqm
from .config import Config
from .executor import run_pieces


@dataclass
class Branch:
    name: str
    rpm: list = field(default_factory=list)
    solutions: list = field(default_factory=list)  # ``analysis.solution_dict`` per speed
    ended_at: float | None = None
    reason: str = ""

    def as_dict(self) -> dict:
        return {"branch": self.name, "rpm": self.rpm, "solutions": self.solutions, "ended_at_rpm": self.ended_at,
                "reason": self.reason}


def _solve_at(model, cfg, rpm, guess, branch):
    p = cfg.parameters(rpm, cfg.structure.present)
    lay = eqm.Layout.of(model)
    if branch == "balanced":
        seed, gamma = eqm.balanced_seed(model, p, lay)
        if seed is None:
            return None, p, f"no balanced equilibrium: gamma = {gamma:.4g} > 1", gamma
    e = eqm._finish(model, p, branch, guess, lay)
    if branch == "balanced" and e.converged:
        e.gamma = eqm.balanced_seed(model, p, lay)[1]
    return e, p, "" if e.converged else e.newton.message, e.gamma


def continue_branch(cfg: Config, rpms, branch: str, start_q: np.ndarray, max_halvings: int = 6) -> Branch:
    """Follow one branch from ``start_q`` (a solution at ``rpms[0]``) across ``rpms``."""
    model = analysis.model_of(cfg.structure)
    out = Branch(branch)
    q_prev, r_prev = np.asarray(start_q, float), None
    for target in rpms:
        r_from = target if r_prev is None else r_prev
        step, reached, halvings = target - r_from, r_from, 0
        e = None
        while True:
            r_try = reached + step if r_prev is not None else target
            e, p, why, gamma = _solve_at(model, cfg, r_try, q_prev, branch)
            if e is not None and e.converged and eqm.classify(e.q, eqm.Layout.of(model)) in (branch, "none"):
                q_prev, reached = e.q, r_try
                if abs(reached - target) < 1e-9 or r_prev is None:
                    break
                continue
            if e is None or halvings >= max_halvings or r_prev is None:
                out.ended_at, out.reason = r_try, why or f"left the {branch} branch"
                return out
            step, halvings = step / 2, halvings + 1
        out.rpm.append(float(target))
        out.solutions.append(analysis.solution_dict(model, p, e))
        r_prev = target
    return out


def _piece(piece) -> dict:
    cfg, rpms, branch, q0 = piece
    return continue_branch(cfg, rpms, branch, q0).as_dict()


def branches(cfg: Config, rpms, executor: str = "serial") -> list[dict]:
    """Every branch found at the first speed, each continued across ``rpms``."""
    model = analysis.model_of(cfg.structure)
    rpms = [float(r) for r in rpms]
    p = cfg.parameters(rpms[0], cfg.structure.present)
    starts = []
    names = ["none"] if cfg.structure.n_balls == 0 else ["balanced", "merged", "opposed"]
    for name in names:
        for e in eqm.equilibria(model, p, name):
            if e.converged:
                starts.append((cfg, rpms, name, e.q))
    return run_pieces(_piece, starts, executor)
