"""Analyses on a configuration: the library layer under the command line and the paper.

Every function takes a validated ``Config`` and plain numbers and returns plain data
(dicts of the interface's JSON fields, or small dataclasses).  Models are loaded (and
generated on a cache miss) through ``loader.load_model``, once per structure and process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import equilibrium as eqm
from .config import BRANCHES, Config, check_c_b_max, check_choice, check_rpm
from .errors import BadRequest
from .results import Serializable
from .loader import load_model as load


@lru_cache(maxsize=None)
def model_of(structure):
    return load(structure)


def no_ab(cfg: Config) -> Config:
    return cfg.replace(autobalancer__balls=0)


def solution_dict(model, p, eq: eqm.Equilibrium) -> dict:
    """An ``equilibrium`` solution in the interface's fields (SI; angles in degrees)."""
    lay = eqm.Layout.of(model)
    q = eq.q
    tips = model.outputs(np.concatenate([q, np.zeros_like(q)]), p)[1]
    k_s = float(p[model.parameter_names.index("k_s")])
    st = eq.stability
    out = {
        "branch": eq.branch,
        "bearing_load_N": k_s * math.hypot(q[0], q[1]),
        "hub_v_m": float(q[0]),
        "hub_w_m": float(q[1]),
        "twist_rad": float(q[2]),
        "ball_angles_deg": [float(v) for v in eqm.wrap_degrees(np.degrees(q[lay.balls]))],
        "blade_tip_m": [float(v) for v in np.atleast_1d(tips)],
        "blades": list(model.structure.present),
        "stable": bool(st.stable) if st else False,
        "max_real_eig": float(st.max_real) if st else None,
        "stability_tolerance": float(st.tolerance) if st else None,
        "residual": float(eq.newton.residual_raw),
        "residual_scaled": float(eq.newton.residual),
        "converged": bool(eq.converged),
        "iterations": int(eq.newton.iterations),
    }
    ratio = eqm.tip_ratio(model, p, q)
    out["max_tip_ratio"] = ratio
    out["in_model_range"] = ratio <= eqm.TIP_RANGE
    if eq.gamma is not None:
        out["gamma"] = float(eq.gamma)
    if eq.gamma_nonlinear is not None:
        out["gamma_nonlinear"] = float(eq.gamma_nonlinear)
    if eq.family is not None:
        out.update(eq.family.to_dict())
    if eq.note:
        out["note"] = eq.note
    if not eq.converged:
        out["message"] = eq.newton.message
    return out


def equilibrium_set(cfg: Config, rpm: float, branch: str = "all", progress: bool = False) -> dict:
    """{"rpm", "solutions": [...], "absent": [...]} for one speed (interface ``equilibrium``).

    ``progress``: the search's tqdm bar on stderr once it runs a while (``equilibrium.equilibria``)."""
    rpm = check_rpm(rpm)
    check_choice(branch, "branch", BRANCHES)
    st = cfg.structure
    model = model_of(st)
    p = cfg.parameters(rpm, st.present)
    if st.n_balls == 0:
        if branch not in ("all", "none"):
            raise BadRequest(f"branch {branch!r} needs balls; this configuration has none")
        branch = "none"
    elif branch == "none":
        raise BadRequest("branch 'none' is for a rotor without balls ([autobalancer] balls = 0)")
    elif rpm == 0:
        raise BadRequest("at 0 rpm the balls have no centrifugal force, so every ball angle is an equilibrium; "
                         "use a speed > 0 or [autobalancer] balls = 0")
    return set_dict(model, p, rpm, eqm.equilibria(model, p, branch, progress=progress))


def set_dict(model, p, rpm: float, eqs: list[eqm.Equilibrium]) -> dict:
    """The ``equilibrium`` JSON of the fixed points ``eqs`` at ``rpm``: {"rpm", "solutions", "absent"}."""
    sols, absent = [], []
    for e in eqs:
        if not e.exists or e.q is None:
            absent.append({"branch": e.branch, "gamma": e.gamma, "gamma_nonlinear": e.gamma_nonlinear,
                           "reason": e.note})
        else:
            sols.append(solution_dict(model, p, e))
    return {"rpm": rpm, "solutions": sols, "absent": absent}


# -- modes ----------------------------------------------------------------------------------


def reference_equilibrium(cfg: Config, rpm: float):
    """(model, p, equilibrium, label): no-AB without balls, else balanced (opposed if none)."""
    rpm = check_rpm(rpm)
    st = cfg.structure
    model = model_of(st)
    p = cfg.parameters(rpm, st.present)
    if st.n_balls == 0:
        return model, p, eqm.equilibria(model, p, "none")[0], "none"
    if rpm == 0:
        raise BadRequest("at 0 rpm the balls have no equilibrium position; use a speed > 0 or [autobalancer] balls = 0")
    e = eqm.equilibria(model, p, "balanced")[0]
    if e.q is not None:
        return model, p, e, "balanced"
    o = eqm.equilibria(model, p, "opposed")[0] if st.n_balls == 2 else None
    if o is None or o.q is None:
        raise BadRequest(f"no balanced equilibrium at {rpm} rpm ({e.note})")
    return model, p, o, f"opposed ({e.note})"


def pair_frequencies(ev: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Damped frequencies |Im lambda| / 2 pi (Hz), one per complex-conjugate pair, ascending."""
    scale = max(1.0, float(np.abs(ev).max()))
    upper = ev[ev.imag > tol * scale]
    return np.sort(upper.imag / (2 * np.pi))


def modes(cfg: Config, rpm: float) -> dict:
    model, p, e, label = reference_equilibrium(cfg, rpm)
    if not e.converged:
        raise eqm_failure(e, rpm)
    ev = e.stability.eigenvalues
    order = np.lexsort((ev.real, np.abs(ev.imag)))
    return {"rpm": rpm, "equilibrium": label, "frequencies_hz": [float(f) for f in pair_frequencies(ev)],
            "eigenvalues": [[float(z.real), float(z.imag)] for z in ev[order]],
            "stable": bool(e.stability.stable), "max_real_eig": float(e.stability.max_real),
            "stability_tolerance": float(e.stability.tolerance)}


class EquilibriumFailure(RuntimeError):
    pass


def eqm_failure(e: eqm.Equilibrium, rpm: float) -> EquilibriumFailure:
    return EquilibriumFailure(f"Newton did not converge on branch {e.branch} at {rpm:g} rpm "
                              f"({e.newton.message}; residual {e.newton.residual_raw:.3g})")


# -- minimum ball damping --------------------------------------------------------------------


@dataclass
class MinDamping(Serializable):
    """The least ball damping c_b* (kg/s) at one speed (``to_dict()``: the ``min-damping`` JSON)."""

    rpm: float
    c_b_min: float | None
    possible: bool
    reason: str | None
    gamma: float | None
    gamma_nonlinear: float | None = None
    detail: str = ""  # why the balanced state is absent, from the nonlinear residual
    family: bool = False
    all_members_stable: bool | None = None  # at c_b_min (families only)
    c_b_all_members: float | None = None  # least c_b for which every member sampled is stable

    def to_dict(self) -> dict:
        out = {"rpm": self.rpm, "c_b_min": self.c_b_min, "possible": self.possible, "reason": self.reason,
               "gamma": self.gamma, "gamma_nonlinear": self.gamma_nonlinear}
        if self.detail:
            out["detail"] = self.detail
        if self.family:
            out.update({"family": True, "all_members_stable": self.all_members_stable,
                        "c_b_all_members": self.c_b_all_members})
        return out


def _least(flag, c_b_max: float, rel_tol: float, n_scan: int) -> float | None:
    """The least c_b in (0, c_b_max] with flag(c_b) true: a log-spaced scan brackets the
    boundary, then bisection (relative tolerance ``rel_tol``); None when none is."""
    grid = np.geomspace(c_b_max * 1e-4, c_b_max, n_scan)
    flags = [flag(c) for c in grid]
    if not any(flags):
        return None
    k = flags.index(True)
    lo, hi = (0.0, grid[0]) if k == 0 else (grid[k - 1], grid[k])
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if flag(mid) else (mid, hi)
    return float(hi)


def min_damping(cfg: Config, rpm: float, c_b_max: float = 1.0, rel_tol: float = 1e-3, n_scan: int = 12) -> MinDamping:
    """c_b* of Eq. (40): the least c_b in (0, c_b_max] for which the balanced equilibrium is stable.

    The balanced state does not depend on c_b (it damps only relative ball motion), so it
    is solved once, on the nonlinear residual; c_b enters the compiled Jacobian through p.
    With 3+ balls the balanced states form a family: c_b* is the least c_b for which some
    member is transversally stable, and ``c_b_all_members`` the least for which all are.
    """
    rpm, c_b_max = check_rpm(rpm), check_c_b_max(c_b_max)
    st = cfg.structure
    model = model_of(st)
    p = cfg.parameters(rpm, st.present)
    if st.n_balls < 2 or rpm == 0:
        raise BadRequest("min-damping needs at least two balls and a speed > 0")
    e = eqm.equilibria(model, p, "balanced")[0]
    if e.q is None:
        reason = eqm.OUT_OF_RANGE if e.note.startswith(eqm.OUT_OF_RANGE) else "no balanced equilibrium"
        return MinDamping(rpm, None, False, reason, e.gamma, e.gamma_nonlinear, e.note)
    if not e.converged:
        raise eqm_failure(e, rpm)
    i_cb = model.parameter_names.index("c_b")
    states = e.family.states if e.family is not None else [e.q]
    # neutral directions along a family: N - 2, or one for the opposed-pair continuum of an imbalance-free rotor
    n_neutral = st.n_balls - 2 if e.family is not None else (1 if e.note.startswith("continuum") else 0)

    def flags(c_b):
        pp = p.copy()
        pp[i_cb] = c_b
        return [eqm.transverse_stability(model, pp, q, n_neutral).stable for q in states]

    c_min = _least(lambda c: any(flags(c)), c_b_max, rel_tol, n_scan)
    if c_min is None:
        return MinDamping(rpm, None, False, "unstable for every c_b", e.gamma, e.gamma_nonlinear,
                          family=e.family is not None)
    if e.family is None:
        return MinDamping(rpm, c_min, True, None, e.gamma, e.gamma_nonlinear)
    c_all = _least(lambda c: all(flags(c)), c_b_max, rel_tol, n_scan)
    return MinDamping(rpm, c_min, True, None, e.gamma, e.gamma_nonlinear, family=True,
                      all_members_stable=all(flags(c_min)), c_b_all_members=c_all)

