"""Issue 18: the design charts (the Hopf point continued over (D_b, c_b) and (R_b, c_b)) and the
report's design section (``studies.design_study``).

One run of the coarse section (paper rotor: any one blade lost over 10000-20000 and 5000-20000
rpm, every damage case over 10000-20000 rpm) serves every test; the charted cells are checked against fresh, independent computations."""

from __future__ import annotations

import json
import math

import jinja2
import numpy as np
import pytest

from autobal.runtime.engine import design as ds
from autobal.runtime.engine import equilibrium as eqm
from autobal.runtime.engine import hopf as hp
from autobal.runtime.studies import design_charts as dc
from autobal.runtime.studies import design_study as dst

pytestmark = pytest.mark.slow  # the charted design section takes about a minute to set up


@pytest.fixture(scope="module")
def section(tmp_path_factory):
    out = tmp_path_factory.mktemp("design_section")
    d, maps, prob, res = dst.run_section(out, coarse=True)
    return out, d, maps, prob, res


def _cell(em, x, c):
    i = int(np.argmin(np.abs(em.cs - c)))
    j = int(np.argmin(np.abs(em.xs - x)))
    assert math.isclose(em.cs[i], c, rel_tol=1e-9) and math.isclose(em.xs[j], x, rel_tol=1e-9)
    return i, j


def test_chart_edge_at_the_optimum_is_the_design_runs_edge(section):
    """Both charts hold the optimum as a node; its edge there is the lower edge the design run located."""
    _, d, maps, prob, res = section
    (case,) = [c for c in res["cases"] if c["case"] == c["representative"]]
    o = res["optimum"]
    assert len(maps) == 2
    for em in maps:
        i, j = _cell(em, o[em.xkey], o["damping"])
        assert em.status[i, j] == dc.EDGE
        assert abs(em.edge_rpm[i, j] - case["stability_edge_rpm"]) <= 1e-6
    for c in d["charts"]:
        assert abs(c["edge_at_optimum_rpm"] - case["stability_edge_rpm"]) <= 1e-6


def test_continued_cells_agree_with_a_fresh_located_edge(section):
    """The two cells farthest (in grid steps) from the optimum among those reached by continuation
    and stable at rpm_max, on each chart, against ``hopf.locate_edge`` on a fresh Hopf system
    (scan from rpm_max in 1% steps): 1e-3 rpm.  And the paper's design on the (D_b, c_b) chart."""
    _, d, maps, prob, res = section
    o = res["optimum"]
    cm = prob.built[0]
    checked = 0
    for em in maps:
        i0, j0 = _cell(em, o[em.xkey], o["damping"])
        cand = [(abs(i - i0) + abs(j - j0), i, j) for i in range(len(em.cs)) for j in range(len(em.xs))
                if em.source[i, j] == dc.CONTINUED and em.status[i, j] == dc.EDGE and em.stable_at_max[i, j]]
        for _, i, j in sorted(cand, reverse=True)[:2]:
            vals = {**{k: o[k] for k in ds.VARIABLES}, em.xkey: float(em.xs[j]), "damping": float(em.cs[i])}
            p = cm.p_design(ds._d_of(prob, vals))
            e = hp.locate_edge(cm.model, p, prob.rpm_max, 0.25 * prob.rpm_min, step=0.01)
            assert e.kind == "hopf" and abs(e.rpm - em.edge_rpm[i, j]) <= 1e-3, (em.xkey, vals, e, em.edge_rpm[i, j])
            checked += 1
    assert checked >= 3
    em = maps[0]
    i, j = _cell(em, ds.PAPER["ball_diameter"], ds.PAPER["damping"])
    assert em.status[i, j] == dc.EDGE
    p = cm.p_design(ds._d_of(prob, {**{k: o[k] for k in ds.VARIABLES}, **ds.PAPER}))
    e = hp.locate_edge(cm.model, p, prob.rpm_max, 0.25 * prob.rpm_min, step=0.01)
    assert abs(e.rpm - em.edge_rpm[i, j]) <= 1e-3 and abs(e.rpm - 9198.48) < 0.01


def test_cells_without_an_edge_are_what_they_say(section):
    """Independent checks of the other classes, on the nonlinear equilibrium: a cell 'unstable at
    every scanned speed' is unstable (or absent) at rpm_limit, rpm_min and rpm_max; the hatches
    are the closed-form gamma_nl, which agrees with ``balanced`` at 0.8 of the ball mass."""
    _, d, maps, prob, res = section
    cm = prob.built[0]
    o = res["optimum"]
    lay = eqm.Layout.of(cm.model)
    i_mb = cm.model.parameter_names.index("m_b")
    seen, verdicts = 0, set()
    for em in maps:
        for i, j in zip(*np.nonzero(em.status == dc.NO_STABLE)):
            vals = {**{k: o[k] for k in ds.VARIABLES}, em.xkey: float(em.xs[j]), "damping": float(em.cs[i])}
            p = cm.p_design(ds._d_of(prob, vals))
            for rpm in (prob.rpm_limit, prob.rpm_min, prob.rpm_max):
                q, st = hp.balanced_at(cm.model, hp._p_at(cm.model, p, rpm), lay)
                assert q is None or not st.stable, (em.xkey, vals, rpm)
            seen += 1
            if seen >= 4:
                break
        # existence with the margin at the case's worst speed, on the nonlinear residual, for two cells
        for mask, exists in ((em.gamma > prob.gamma_max * 1.01, False), (em.gamma < prob.gamma_max * 0.99, True)):
            if not mask.any():  # (R_b, c_b) at the optimal D_b: R_b <= its bound, gamma_nl >= 0.8 everywhere
                continue
            verdicts.add(exists)
            i, j = [ij for ij in zip(*np.nonzero(mask))][0]
            vals = {**{k: o[k] for k in ds.VARIABLES}, em.xkey: float(em.xs[j]), "damping": float(em.cs[i])}
            p = hp._p_at(cm.model, cm.p_design(ds._d_of(prob, vals)), cm.k_rpm)
            p[i_mb] *= prob.gamma_max
            assert eqm.balanced(cm.model, p, lay).exists is exists
    assert seen >= 1 and verdicts == {True, False}


def test_section_dict_renders_and_names_its_files(section):
    """The dict is plain JSON; the partial renders with StrictUndefined (the report's environment)
    and as an include; the chart files it names exist (PNG and PDF); the 5000-20000 rpm run and
    the paper's design carry their verdicts."""
    out, d, maps, prob, res = section
    json.dumps(d)
    md = dst.render_section(d)
    for c in d["charts"]:
        assert (out / c["file"]).stat().st_size > 0 and (out / c["vector"]).stat().st_size > 0
        assert f"]({c['file']})" in md
    assert [(r["rpm_min"], r["rpm_max"], r["cases"]) for r in d["runs"]] == list(dst.RUNS)
    assert len(d["runs"][2]["classes"]) == 5
    first = d["runs"][0]
    assert first["feasible"] and first["optimum"]["active"]
    assert not first["paper"]["ok"] and "gamma_nl" in first["paper"]["cases"][0]["why"]
    assert md.count("**No feasible design**") == sum(x["optimum"] is None for x in d["runs"])
    env = jinja2.Environment(loader=jinja2.PackageLoader("autobal.runtime.studies", "templates"),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    from autobal.runtime.studies.report import fmt, pct

    env.filters.update(fmt=fmt, pct=pct)
    outer = env.from_string('# Report\n{% include "design_section.md.j2" %}\n')
    assert outer.render(design=d).startswith("# Report\n## Designing the autobalancer")
    broken = {**d, "runs": [{k: v for k, v in d["runs"][0].items() if k != "optimum"}]}
    with pytest.raises(jinja2.UndefinedError):
        dst.render_section(broken)
