"""The report's design section (issue 18): the optimal autobalancer for the paper's rotor against
the paper's design, and the two design charts.

``report_section(out_dir, coarse)`` runs ``design.design`` for the paper's rotor (Tables 1-2,
exact form, the defaults of ``config.defaults``) and the damage set "any one blade lost"
(``1..8``: one rotation class, solved once on blade 3) over 10000-20000 and 5000-20000 rpm, and
every damage case of issue 18 over 10000-20000 rpm (``RUNS``),
judges the paper's design (13 mm, 25 mm, 0.02 kg/s) by the same constraints
(``design.check_case``), draws the charts of ``design_charts`` for the first feasible envelope
and returns a plain dict (JSON types only) for ``templates/design_section.md.j2``, which the
report includes with ``{% include "design_section.md.j2" %}`` and the dict as ``design``.

Units in the dict: lengths in m (``*_mm`` entries in mm), damping in kg/s, masses in kg
(``*_g`` in g), speeds in rpm, times in s.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..engine import design as ds
from ..engine import hopf as hp
from ..engine.config import defaults
from . import design_charts as dc

CASES = "1..8"  # any one blade lost
FULL_SET = "1..8;partial:0.25,0.5,0.75;adjacent"  # docs/design.md §5: every damage case of issue 18
#: (rpm_min, rpm_max, cases) of the design runs, in the order of the section
RUNS = ((10000.0, 20000.0, CASES), (5000.0, 20000.0, CASES), (10000.0, 20000.0, FULL_SET))
CASE_TEXT = {CASES: "any one blade lost",
             FULL_SET: "every damage case (any blade lost, any blade 25/50/75% short, any two adjacent blades lost)"}
CHART_GRID = {True: 5, False: 9}  # levels per chart axis: coarse, fine


def _f(v):
    """A JSON-safe float (None for None/NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _active_text(c: dict, prob) -> str:
    """One line for an active constraint of ``design.design``'s ``active_constraints``."""
    kind = c["constraint"]
    if kind == "existence":
        return f"existence with the margin, {c['case']}: {c['limit']} at {c['speed_rpm']:.0f} rpm"
    if kind.startswith("stability"):
        return f"{kind}, {c['case']}: {c['limit']}"
    if kind.endswith("bound"):
        lo, hi = prob.bound(c["variable"])
        return f"{kind} of {c['variable']} ({(lo if kind.startswith('lower') else hi):g})"
    return kind


def _verdict_dict(v) -> dict:
    """A ``design.Verdict`` as a plain dict (edges in rpm, None where not located)."""
    lower = v.lower
    return {"case": v.cm.case.label, "members": len(v.cm.members), "ok": bool(v.ok), "why": v.why,
            "gamma_nonlinear": _f(v.gamma), "gamma_rpm": _f(v.cm.k_rpm),
            "edge_rpm": None if lower is None or lower.kind == "unstable" else _f(lower.rpm),
            "edge_kind": None if lower is None else lower.kind,
            "upper_edge_rpm": None if v.upper is None or v.upper.kind != "hopf" else _f(v.upper.rpm),
            "upper_edge_text": _upper_text(None if v.upper is None else v.upper.kind, None if v.upper is None else v.upper.rpm)}


def _upper_text(kind, rpm) -> str:
    """The upper edge for the table: a Hopf speed, or that the scan up found none."""
    if kind is None:
        return "-"
    if kind == "above":
        return f"none up to {rpm:.0f}"
    return f"{rpm:.0f}" + ("" if kind == "hopf" else f" ({kind})")


def run_envelope(cfg, rpm_min: float, rpm_max: float, cases: str = CASES, log=None) -> tuple[dict, object, dict]:
    """One design run and the paper's design judged in the same problem.  Returns (the section's
    entry, the ``design.Problem``, the raw result of ``design.design``)."""
    prob = ds.Problem(cfg, rpm_min, rpm_max, ds.parse_cases(cases, cfg.get("blades", "count")))
    t0 = time.perf_counter()
    res = ds.design(prob, log)
    t_design = time.perf_counter() - t0
    t1 = time.perf_counter()
    paper_vals = {v: ds.PAPER[v] for v in ds.VARIABLES}
    paper = [ds.check_case(prob, cm, paper_vals, step=0.01) for cm in prob.built]
    r_top = prob.bound("track_radius")[1]
    least = [{"case": cm.case.label, "k_gamma": cm.k_gamma,
              "least_diameter_mm": 1e3 * ds.least_diameter(prob, [cm], r_top)} for cm in prob.built]
    for v in paper:
        if v.lower is None:  # check_case stopped at the existence margin: locate the edges all the same
            p = v.cm.p_design(ds._d_of(prob, paper_vals))
            v.lower = hp.locate_edge(v.cm.model, p, prob.rpm_max, 0.25 * prob.rpm_min, step=0.01, system=v.cm.system)
            if v.lower.kind != "unstable":
                v.upper = hp.locate_edge(v.cm.model, p, prob.rpm_max, 1.5 * prob.rpm_max, step=0.01, system=v.cm.system)
    t_paper = time.perf_counter() - t1
    entry = {"rpm_min": rpm_min, "rpm_max": rpm_max, "cases": cases, "cases_text": CASE_TEXT.get(cases, cases),
             "rpm_limit": prob.rpm_limit,
             "rpm_limit_high": prob.rpm_limit_high, "gamma_max": prob.gamma_max, "speed_margin": prob.speed_margin,
             "classes": [c["representative"] for c in res["classes"]],
             "n_cases": len(prob.cases), "feasible": bool(res["feasible"]), "converged": bool(res["converged"]),
             "reason": res.get("reason"), "grid_points": res["grid"]["points"], "grid_scans": res["grid"]["edge_scans"],
             "optimum": None, "paper": {"ok": all(v.ok for v in paper), "cases": [_verdict_dict(v) for v in paper],
                                        "ball_diameter_mm": 1e3 * ds.PAPER["ball_diameter"],
                                        "track_radius_mm": 1e3 * ds.PAPER["track_radius"],
                                        "damping": ds.PAPER["damping"],
                                        "ball_mass_g": 1e3 * float(ds._d_of(prob, paper_vals)[0])},
             "least_diameter": {"track_radius_mm": 1e3 * r_top, "cases": least},
             "seconds": {"design": t_design, "paper_check": t_paper}}
    if res.get("optimum") is not None and res["feasible"]:
        o = res["optimum"]
        entry["optimum"] = {
            "ball_diameter_mm": 1e3 * o["ball_diameter"], "track_radius_mm": 1e3 * o["track_radius"],
            "damping": o["damping"], "ball_mass_g": 1e3 * res["ball_mass_kg"], "balls": o["balls"],
            "objective": res["objective"]["kind"], "objective_value": _f(res["objective"]["value"]),
            "active": [_active_text(c, prob) for c in res["active_constraints"]],
            "cases": [{"case": c["case"], "edge_rpm": _f(c["stability_edge_rpm"]), "edge_kind": c["edge_kind"],
                       "hopf_frequency_hz": _f(c["hopf_frequency_hz"]), "upper_edge_rpm": _f(c["upper_edge_rpm"]),
                       "upper_edge_text": _upper_text(c["upper_edge_kind"], c["upper_edge_rpm"]),
                       "gamma_nonlinear": _f(c["gamma_nonlinear_max"]), "gamma_linear": _f(c["gamma_linear_max"]),
                       "gamma_rpm": _f(c["gamma_max_rpm"])}
                      for c in res["cases"] if c["case"] == c["representative"]],
            "ipopt_status": res["ipopt"]["status"], "ipopt_rounds": len(res["ipopt"]["rounds"])}
    # per class: the paper's design and the optimum side by side, matched by the case's label
    opt_cases = {c["case"]: c for c in (entry["optimum"] or {}).get("cases", [])}
    entry["comparison"] = [{"case": pc["case"], "paper": pc, "optimum": opt_cases.get(pc["case"])}
                           for pc in entry["paper"]["cases"]]
    if log:
        log(f"design {rpm_min:g}-{rpm_max:g} rpm: feasible {entry['feasible']} ({t_design:.1f} s)")
    return entry, prob, res


def _chart_entry(em: dc.EdgeMap, name: str, opt: dict, gamma_max: float) -> dict:
    """The section's entry of one chart: its files, cell counts, the edge at the optimum, the
    lowest edges (anywhere; where the state exists with the margin and is stable at rpm_max), cost."""
    i = int(np.argmin(np.abs(em.cs - opt["damping"])))
    j = int(np.argmin(np.abs(em.xs - opt[em.xkey])))
    counts = {dc.STATUS_TEXT[k]: int((em.status == k).sum()) for k in dc.STATUS_TEXT}

    def lowest_where(mask):
        z = np.where(mask, em.edge_rpm, np.nan)
        if not np.isfinite(z).any():
            return None
        a, b = np.unravel_index(int(np.nanargmin(z)), z.shape)
        return {"edge_rpm": float(z[a, b]), "damping": float(em.cs[a]), "x_mm": 1e3 * float(em.xs[b])}

    lowest = lowest_where(np.ones_like(em.status, bool))
    # the cells that could be designs: existence with the margin, and stable at rpm_max above the edge
    lowest_ok = lowest_where((em.gamma <= gamma_max) & em.stable_at_max)
    return {"file": name, "vector": Path(name).with_suffix(".pdf").name, "variable": em.xkey,
            "cells": int(em.status.size), "shape": list(em.status.shape), "counts": counts,
            "edge_at_optimum_rpm": _f(em.edge_rpm[i, j]), "continuation_solves": em.newton_solves,
            "cell_scans": em.scanned, "seconds": em.seconds, "lowest": lowest, "lowest_with_margin": lowest_ok,
            "x_range_mm": [1e3 * float(em.xs[0]), 1e3 * float(em.xs[-1])],
            "c_range": [float(em.cs[0]), float(em.cs[-1])]}


def report_section(out_dir, coarse: bool = True, cfg=None, runs=RUNS, log=None) -> dict:
    """Run the design section: one design per entry of ``runs``, the paper's design judged in
    each, and the two charts (PNG + PDF) of the first feasible run written into ``out_dir``.
    ``coarse``: charts on CHART_GRID[True] levels per axis (plus the optimum's and the paper's
    values), else CHART_GRID[False].  Returns the dict the template receives as ``design``."""
    return run_section(out_dir, coarse, cfg, runs, log)[0]


def run_section(out_dir, coarse: bool = True, cfg=None, runs=RUNS, log=None):
    """``report_section`` and what it was computed from: (the dict, the charts' EdgeMaps, the
    charted ``design.Problem``, its raw ``design.design`` result); maps [] and None, None when no
    envelope is feasible.  The balanced states solved are kept for the section (``hopf.memo_states``:
    the runs, the paper's checks and the charts ask for the same ones again)."""
    with hp.memo_states():
        return _run_section(out_dir, coarse, cfg, runs, log)


def _run_section(out_dir, coarse, cfg, runs, log):
    t0 = time.perf_counter()
    cfg = defaults() if cfg is None else cfg
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    entries, charted = [], None
    for a, b, cases in runs:
        entry, prob, res = run_envelope(cfg, a, b, cases, log)
        entries.append(entry)
        if charted is None and entry["optimum"] is not None:
            charted = (entry, prob, res)
    charts, maps = [], []
    t_charts = 0.0
    chart_env = None
    if charted is not None:
        entry, prob, res = charted
        chart_env = {"rpm_min": entry["rpm_min"], "rpm_max": entry["rpm_max"], "cases": entry["cases"]}
        t1 = time.perf_counter()
        maps, worst = dc.chart_maps(prob, res, CHART_GRID[bool(coarse)], log)
        opt = {k: res["optimum"][k] for k in ds.VARIABLES}
        for em in maps:
            name = f"design_edge_{em.xkey}_damping.png"
            dc.draw_chart(em, prob, opt, worst.cm.case.label, out_dir / name)
            charts.append(_chart_entry(em, name, opt, prob.gamma_max))
        chart_env["case"] = worst.cm.case.label if worst is not None else None
        t_charts = time.perf_counter() - t1
    section = {"coarse": bool(coarse), "rotor": "paper rotor (Tables 1-2), exact form", "runs": entries,
               "charts": charts, "chart_envelope": chart_env, "chart_grid": CHART_GRID[bool(coarse)],
               "rpm_ceiling": dc.RPM_CEIL,
               "seconds": {"designs": sum(r["seconds"]["design"] for r in entries),
                           "paper_checks": sum(r["seconds"]["paper_check"] for r in entries),
                           "charts": t_charts, "total": time.perf_counter() - t0}}
    return section, maps, *(charted[1:] if charted is not None else (None, None))


def render_section(design: dict) -> str:
    """The Markdown of ``templates/design_section.md.j2`` for ``design`` (the report's jinja2
    environment: StrictUndefined, filters ``fmt`` and ``pct``)."""
    from .report import _env

    return _env.get_template("design_section.md.j2").render(design=design)
