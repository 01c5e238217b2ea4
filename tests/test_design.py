"""Issue 18: the Hopf point as an augmented system, its AD/IFT derivatives, and the design NLP.

Paper rotor (Tables 1-2), exact form.  The design tests use one damage case (blade 3 lost) over
10000-20000 rpm, so they stay small; docs/design.md gives the full case set."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autobal.runtime.engine import design as ds
from autobal.runtime.engine import equilibrium as eqm
from autobal.runtime.engine import hopf as hp
from autobal.runtime.engine.analysis import min_damping, model_of
from autobal.runtime.engine.config import defaults

RHO_B = 7870.0


def _edge(missing=(3,), rpm_top=20000.0, **changes):
    cfg = defaults().replace(blades__missing=list(missing), **changes)
    model = model_of(cfg.structure)
    p = cfg.parameters(rpm_top)
    return cfg, model, p, hp.locate_edge(model, p, rpm_top, 5000.0)


@pytest.fixture(scope="module")
def paper_edge():
    return _edge()


def test_hopf_system_agrees_with_the_located_hopf(paper_edge):
    """The augmented system's Hopf speed is the crossing that ``limit-cycle`` locates by bisecting
    the largest real part (region2.hopf, brentq to 1e-6 rpm), and its eigenvalue is on the axis."""
    from autobal.runtime.studies.region2 import hopf as bisected

    cfg, model, p, e = paper_edge
    assert e.kind == "hopf" and abs(e.rpm - 9198.48) < 0.01
    ref = bisected(cfg, 9100.0, 9300.0)
    assert abs(e.rpm - ref.rpm) < 1e-3
    assert abs(abs(ref.eigenvalue.imag) / (2 * math.pi) - e.frequency_hz) < 1e-3 * e.frequency_hz
    # at the solution, A has the eigenvalue i omega with the solved eigenvector
    sysm, y = e.system, e.y
    q = sysm.q(y)
    A = model.rhs_jacobian(np.concatenate([q, 0 * q]), hp._p_at(model, p, e.rpm))
    v = y[sysm.n + 1:3 * sysm.n + 1] + 1j * y[3 * sysm.n + 1:5 * sysm.n + 1]
    assert np.linalg.norm(A @ v - 1j * sysm.omega(y) * v) < 1e-8 * np.linalg.norm(A, 2) * np.linalg.norm(v)


def test_hopf_derivatives_agree_with_central_differences(paper_edge):
    """d(edge)/d(c_b) and d(edge)/d(D_b) from AD + the implicit function theorem against central
    differences of the located Hopf point (Newton re-solved at the perturbed design), 1e-5 relative."""
    cfg, model, p, e = paper_edge
    sysm = e.system
    d0 = sysm.d_of(p)
    grad = sysm.rpm_gradient(e.y, d0, e.w)
    D = cfg.get("autobalancer", "ball_diameter")

    def edge_at(d):
        y, ok, _, _ = sysm.solve(e.y, d, w=e.w)
        assert ok
        return sysm.rpm(y)

    h = 1e-4 * d0[2]  # c_b
    fd_c = (edge_at(d0 + [0, 0, h]) - edge_at(d0 - [0, 0, h])) / (2 * h)
    assert abs(grad[2] - fd_c) <= 1e-5 * abs(fd_c)
    hD = 1e-4 * D  # ball diameter: m_b = rho pi D^3 / 6
    mb = lambda dd: RHO_B * math.pi * dd ** 3 / 6
    dplus, dminus = d0.copy(), d0.copy()
    dplus[0], dminus[0] = mb(D + hD), mb(D - hD)
    fd_D = (edge_at(dplus) - edge_at(dminus)) / (2 * hD)
    ad_D = grad[0] * RHO_B * math.pi * D ** 2 / 2
    assert abs(ad_D - fd_D) <= 1e-5 * abs(fd_D)


def test_gamma_factorises_and_existence_with_the_margin():
    """gamma_nl m_b R_b does not depend on (m_b, R_b, c_b) (the existence constraint's closed form),
    and the balanced state exists on the nonlinear residual with the ball mass scaled by 0.8 exactly
    when gamma_nl <= 0.8."""
    cfg = defaults().replace(blades__missing=[3])
    model = model_of(cfg.structure)
    base = ds.gamma_factor(model, cfg.parameters(20000.0), 20000.0)[0]
    other = cfg.replace(autobalancer__ball_diameter=0.011, autobalancer__track_radius=0.015, autobalancer__damping=0.3)
    assert abs(ds.gamma_factor(model, other.parameters(20000.0), 20000.0)[0] - base) <= 1e-10 * base
    lay = eqm.Layout.of(model)
    i_mb = model.parameter_names.index("m_b")
    for D, exists in ((0.01380, False), (0.01390, True)):  # least D with gamma_nl <= 0.8 at 25 mm: 13.847 mm
        p = defaults().replace(blades__missing=[3], autobalancer__ball_diameter=D).parameters(20000.0)
        p[i_mb] *= 0.8
        assert eqm.balanced(model, p, lay).exists is exists


@pytest.mark.slow
def test_rotated_damage_cases_are_equivalent():
    """Blade 1 lost is blade 3 lost rotated: with e_cc = 0 the edges agree to 1e-9 relative; with
    e_cc = 1e-7 m (fixed to the hub along h2) to 3e-5 relative (measured 1.5e-5, 0.14 rpm: docs/design.md)."""
    assert ds.canonical(ds.Case((7,)), 8) == ds.Case((3,))
    assert ds.canonical(ds.Case((8, 1)), 8) == ds.Case((3, 4))
    assert ds.canonical(ds.Case((), ((6, 0.5),)), 8) == ds.Case((), ((3, 0.5),))
    cases = ds.parse_cases("1..8;partial:0.25,0.5;adjacent;3+4", 8)
    assert len(cases) == 8 + 16 + 8
    assert len({ds.canonical(c, 8) for c in cases}) == 4
    for ecc, tol in ((0.0, 1e-9), (1e-7, 3e-5)):
        e3 = _edge((3,), hub__eccentricity=ecc)[3].rpm
        e1 = _edge((1,), hub__eccentricity=ecc)[3].rpm
        assert abs(e1 - e3) <= tol * e3, (ecc, e1, e3)


@pytest.fixture(scope="module")
def optimum():
    prob = ds.Problem(defaults(), 10000.0, 20000.0, ds.parse_cases("3", 8))
    return prob, ds.design(prob)


def test_the_optimum_is_verified_and_its_constraints_are_active(optimum):
    prob, res = optimum
    assert res["converged"] and res["feasible"]
    kinds = {c["constraint"] for c in res["active_constraints"]}
    assert "existence" in kinds and "stability (lower edge)" in kinds
    (case,) = res["cases"]
    assert case["stability_edge_rpm"] <= prob.rpm_limit * (1 + 1e-7)
    assert case["gamma_nonlinear_max"] <= prob.gamma_max * (1 + 1e-7)


def test_min_damping_and_branches_confirm_the_optimum(optimum):
    """Independently of the design code: min-damping's c_b* is below the optimal c_b at every
    speed of a grid over the range, and the balanced branch continued in rpm over
    [rpm_limit, rpm_max] is stable with no Hopf point or fold inside."""
    from autobal.runtime.engine.branches import trace

    prob, res = optimum
    o = res["optimum"]
    cfg = defaults().replace(blades__missing=[3], autobalancer__ball_diameter=o["ball_diameter"],
                             autobalancer__track_radius=o["track_radius"], autobalancer__damping=o["damping"])
    for rpm in (10000.0, 15000.0, 20000.0):
        md = min_damping(cfg, rpm)
        assert md.possible and md.c_b_min <= o["damping"], (rpm, md)
    tr = trace(cfg, "rpm", prob.rpm_limit + 1.0, prob.rpm_max)
    bal = [b for b in tr.branches if b.kind == "balanced"]
    assert bal and not any(b.hopf or b.folds for b in bal)
    assert all(pt.stability.stable for b in bal for pt in b.points)


def test_a_lighter_or_less_damped_design_violates(optimum):
    """5% less ball mass: the balanced state at 0.8 of that mass is absent at the worst speed (the
    nonlinear residual); 5% less damping: the branch is unstable somewhere in the range."""
    prob, res = optimum
    o = res["optimum"]
    cm = prob.built[0]
    model, lay = cm.model, eqm.Layout.of(cm.model)
    i_mb = model.parameter_names.index("m_b")
    light = {**{k: o[k] for k in ds.VARIABLES}, "ball_diameter": o["ball_diameter"] * 0.95 ** (1 / 3)}
    p = cm.p_design(ds._d_of(prob, light))
    p = hp._p_at(model, p, cm.k_rpm)
    p[i_mb] *= prob.gamma_max
    assert not eqm.balanced(model, p, lay).exists
    less = {**{k: o[k] for k in ds.VARIABLES}, "damping": o["damping"] * 0.95}
    assert not ds.check_case(prob, cm, less, step=0.01).ok


def test_brute_force_grid_finds_nothing_lighter(optimum):
    """A coarse grid over (D_b, R_b, c_b), each point judged on its own: existence at 0.8 of the
    ball mass by ``balanced`` and stability by the eigenvalues, at 11 speeds over [rpm_limit,
    rpm_max].  No feasible point is lighter than the optimum by more than one grid step."""
    prob, res = optimum
    o = res["optimum"]
    cfg0 = defaults().replace(blades__missing=[3])
    model = model_of(cfg0.structure)
    lay = eqm.Layout.of(model)
    i_mb = model.parameter_names.index("m_b")
    Ds = np.linspace(0.012, 0.016, 5)  # 1 mm steps
    rpms = np.linspace(prob.rpm_limit, prob.rpm_max, 11)

    def ok(D, R, c):
        cfg = cfg0.replace(autobalancer__ball_diameter=float(D), autobalancer__track_radius=float(R),
                           autobalancer__damping=float(c))
        for r in rpms:
            p = cfg.parameters(float(r))
            ps = p.copy()
            ps[i_mb] *= prob.gamma_max
            if not eqm.balanced(model, ps, lay).exists:
                return False
            e = eqm.balanced(model, p, lay)
            if not (e.exists and e.converged and eqm.stability(model, p, e.q).stable):
                return False
        return True

    lightest = None
    for D in Ds:
        if any(ok(D, R, c) for R in (0.02, 0.025) for c in (0.05, 0.12, 0.2)):
            lightest = D
            break
    assert lightest is not None
    assert lightest >= o["ball_diameter"] - (Ds[1] - Ds[0])


def test_design_verb_bad_input_is_one_line_and_exit_2(tmp_path):
    ok_range = ["--rpm-from", "10000", "--rpm-to", "20000"]
    for extra in (ok_range + ["--cases", "9"], ok_range + ["--cases", "partial:1.5"],
                  ok_range + ["--cases", "3", "--vary", "colour"], ["--rpm-from", "30000", "--rpm-to", "20000", "--cases", "3"],
                  ok_range + ["--cases", "3", "--bounds", "damping=0.2:0.1"], ok_range + ["--cases", "3;;4"]):
        r = subprocess.run([str(Path(sys.executable).parent / "autobal"), "design", *extra, "--json"],
                           capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 2, (extra, r.stderr)
        assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, (extra, r.stderr)
        assert "Traceback" not in r.stderr


def test_design_options_from_the_config_section(tmp_path):
    """[design] in the config holds the verb's options: each one left out on the command line is
    taken from it (the command line wins); bad values there get one line and exit 2 as on the
    command line, and the range and the cases must come from one of the two."""
    from argparse import Namespace

    from autobal.runtime.cli.design_verb import CONFIG_KEYS, _config_defaults
    from autobal.runtime.engine.config import from_text

    cfg = from_text('[design]\nrpm_from = 10000\nrpm_to = 20000\ncases = "3;adjacent"\nspeed_margin = 0.0\n')
    args = Namespace(**{k: None for k in CONFIG_KEYS})
    args.cases = "5"
    _config_defaults(args, cfg)
    assert (args.rpm_from, args.rpm_to, args.cases, args.speed_margin, args.bounds) == ("10000.0", "20000.0", "5", "0.0", None)
    assert args.vary == "ball_diameter,track_radius,damping" and args.gamma_max == "0.8"
    exe = str(Path(sys.executable).parent / "autobal")
    for text, extra, words in (('[design]\ncases = "9"\n', ["--rpm-from", "10000", "--rpm-to", "20000"], "blade"),
                               ("[design]\nrpm_from = 10000\nrpm_to = 20000\n", [], "--cases"),
                               (f'[design]\ncases = "{"1" * 1001}"\n', [], "at most 1000"),
                               ("[design]\ngamma_max = 1.5\nrpm_from = 1\nrpm_to = 2\ncases = \"3\"\n", [],
                                "[design] gamma_max of the config"),
                               ('[design]\ncases = "3\\\\4"\n', [], "without quotes")):
        path = tmp_path / "c.toml"
        path.write_text(text)
        r = subprocess.run([exe, "design", "--config", str(path), *extra, "--json"], capture_output=True, text=True,
                           cwd=tmp_path)
        assert r.returncode == 2, (text, r.stderr)
        assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, (text, r.stderr)
