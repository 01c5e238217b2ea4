"""Every figure is written as a PNG of at least 200 dpi and as a PDF beside it (runtime/studies/figures.py).

Each figure function of ``figures`` that ``autobal paper`` calls is driven here on small grids (a
few speeds, a short simulation), so the files it writes are the files ``make run`` writes, at a
fraction of the cost; ``test_every_figure_function_is_driven`` fails for a new figure function until
it is driven here.
"""

from __future__ import annotations

import inspect
import struct
import zlib

import numpy as np
import pytest

from autobal.runtime.engine import analysis, modal
from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.sweep import sweep
from autobal.runtime.studies import experiments as studies, figures


def png_dpi(path) -> tuple[float, float]:
    """(x, y) resolution in dots per inch from the PNG's pHYs chunk (unit: metre)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    k = 8
    while k < len(data):
        n, kind = struct.unpack(">I4s", data[k:k + 8])
        body = data[k + 8:k + 8 + n]
        assert zlib.crc32(kind + body) == struct.unpack(">I", data[k + 8 + n:k + 12 + n])[0]
        if kind == b"pHYs":
            x, y, unit = struct.unpack(">IIB", body)
            assert unit == 1, "pHYs unit is not the metre"
            return x * 0.0254, y * 0.0254
        k += 12 + n
    raise AssertionError(f"{path}: no pHYs chunk, so no resolution")


def check_pair(png):
    """The PNG exists at >= 200 dpi (pHYs stores whole pixels per metre: 200 dpi is 7874 px/m,
    199.9996 dpi, hence the rounding) and its PDF twin exists and is a PDF."""
    assert png.is_file() and png.suffix == ".png"
    dx, dy = png_dpi(png)
    assert round(dx) >= 200 and round(dy) >= 200, (png, dx, dy)
    pdf = png.with_suffix(".pdf")
    assert pdf.is_file(), pdf
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 1000
    return png


# the figure functions the tests below drive (blade_tips through transient)
DRIVEN = {"campbell_whirl", "response_no_ab", "response_with_ab", "ball_angles", "comparison", "tipmax_vs_drag",
          "orbit_branch", "angles_vs_drag", "cb_map", "growth_study", "transient", "blade_tips", "basin_map",
          "bifurcation_diagram", "ramp_loads", "ramp_peaks", "coast_down", "drive_capture"}


def _drive(name, *args, **kw):
    assert name in DRIVEN
    return getattr(figures, name)(*args, **kw)


@pytest.fixture(scope="module")
def data():
    one = defaults().replace(blades__missing=[3])
    rpms = np.array([3000.0, 9000.0, 15000.0])
    pts_no = sweep(analysis.no_ab(one), rpms, "all", "serial")
    pts_ab = sweep(one, rpms, "all", "serial")
    events = [(0.05, 3)]
    sim_no = studies.blade_loss_run(analysis.no_ab(defaults()), 15000.0, 0.15, events)
    sim_ab = studies.blade_loss_run(defaults(), 15000.0, 0.15, events)
    return dict(one=one, rpms=rpms, tab_no=studies.branch_table(pts_no), tab_ab=studies.branch_table(pts_ab),
                best=studies.stable_fixed_point(pts_ab), events=events, sim_no=sim_no, sim_ab=sim_ab)


def test_campbell_whirl(tmp_path):
    g = np.arange(0.0, 6001.0, 1000.0)
    d = modal.campbell(defaults(), g)
    check_pair(_drive("campbell_whirl", [("a) undamaged", d)], tmp_path / "fig06.png"))


def test_steady_figures(tmp_path, data):
    t_no, t_ab, best = data["tab_no"], data["tab_ab"], data["best"]
    check_pair(_drive("response_no_ab", t_no, [(3000.0, 4000.0)], tmp_path / "f7.png", (4300.0, 1500.0)))
    check_pair(_drive("response_with_ab", t_ab, [(3000.0, 9000.0)], tmp_path / "f8.png"))
    check_pair(_drive("ball_angles", t_ab, [], tmp_path / "f9.png"))
    no_best = {k: t_no["none"][k] for k in ("rpm", "load", "tipmax")}
    check_pair(_drive("comparison", no_best, best, tmp_path / "f10.png"))
    check_pair(_drive("tipmax_vs_drag", {0.05: (no_best, best)}, tmp_path / "f12.png"))
    check_pair(_drive("orbit_branch", t_ab, [{"rpm": 9200.0, "stable": True, "peak_bearing_load_N": 3.0,
                                              "ball_amplitude_deg": [5.0, 5.0]}], 9198.0,
                      [{"rpm": 7500.0, "motion": "chaotic", "mean_bearing_load_N": 100.0, "mean_bearing_load_ci_N": 5.0,
                        "peak_bearing_load_N": 300.0, "ball_rate_rev_s": [-9.0, -19.0]}], tmp_path / "r2.png"))


def test_drag_and_map_figures(tmp_path, data):
    one = data["one"]
    angles = studies.balanced_angles_vs_drag(one, (15000.0,), np.array([0.0, 0.05]))
    check_pair(_drive("angles_vs_drag", angles, tmp_path / "f11.png"))
    m = studies.cb_map([one.replace(blades__drag=v) for v in (0.0, 0.05)], [9000.0, 15000.0], 1.0, "serial")
    check_pair(_drive("cb_map", m, [0.0, 0.05], "c_d", "c_b* map", tmp_path / "f13.png"))
    g = np.array([8000.0, 9000.0, 10000.0])
    check_pair(_drive("growth_study", g, {"derived, exact form": np.array([-1.0, -0.5, -0.2])}, tmp_path / "gr.png"))


def test_transient_figures(tmp_path, data):
    paths = _drive("transient", data["sim_no"], data["sim_ab"], data["events"], tmp_path / "load.png",
                   tmp_path / "tips.png", tmp_path / "balls.png", ("a ", "b ", "c"))
    assert [p.name for p in paths] == ["load.png", "tips.png", "balls.png"]
    for p in paths:
        check_pair(p)


def test_region2_and_branch_figures(tmp_path):
    labels = [["balanced", "merged"], ["merged", "balanced"]]
    check_pair(_drive("basin_map", {"rpm": 7500.0, "grid": 2, "labels": labels,
                                    "shares": {"balanced": 0.5, "merged": 0.5}}, tmp_path / "basins.png"))
    pt = {"value": 1.0, "bearing_load_N": 1.0, "stable": True}
    payload = {"parameter": "rpm", "rpm": None, "branches": [
        {"kind": "balanced", "points": [pt, dict(pt, value=2.0, stable=False)], "folds": [], "hopf": [pt],
         "branch_points": []}]}
    check_pair(_drive("bifurcation_diagram", payload, tmp_path / "bif.png"))


def test_speed_figures(tmp_path):
    """The speed section's four figures, from short real runs in the layout of
    ``transients.speed_study`` (shorter ramps, a short coast-down, 0.3 s drives)."""
    from autobal.runtime.studies import passage, transients

    one = defaults().replace(blades__missing=[3])
    nb = transients.no_balls(one)
    ramps = {"no_balls": [transients.ramp_passage(nb, r, 3800.0, 4800.0, keep_series=True) for r in (1000.0, 2000.0)],
             "with_balls": [transients.ramp_passage(one, 2000.0, 3800.0, 4800.0, keep_series=True)]}
    steady = transients.steady_peak(nb, 3800.0, 4800.0)
    rotor = passage.equivalent_jeffcott(nb, steady["rpm"])
    grid = np.linspace(3800.0, 4800.0, 5)
    coast = {cfg_name: transients.coast_down(cfg, rpm0=6000.0, tau=0.5, rpm_end=3000.0, t_loss=0.02, keep_series=True)
             for cfg_name, cfg in (("with_balls", defaults()), ("no_balls", transients.no_balls(defaults())))}
    drives = [transients.drive_passes(nb, tau, t_end=0.3, keep_series=True) for tau in (3.0, 9.0)]
    study = {"steady_peak": steady, "ramps": ramps,
             "steady_curve": {"rpm": grid.tolist(), "bearing_load_N": [transients.steady_load(nb, r) for r in grid]},
             "jeffcott": {"closed_form": [passage.slow_passage(rotor.sigma, rotor.omega, r["rate_rpm_s"])
                                          for r in ramps["no_balls"]]},
             "coast": {"blade": 3, "rpm0": 6000.0, "tau_s": 0.5, "region2_rpm": 9200.0,
                       "critical_band_rpm": [3000.0, 4800.0], **coast},
             "drive": {"passed_rpm": 4500.0, "no_balls": {"found": True, "captured": drives[0], "passed": drives[1]},
                       "with_balls": {"found": False}}}
    for name, file in (("ramp_loads", "ramps.png"), ("ramp_peaks", "peaks.png"), ("coast_down", "coast.png"),
                       ("drive_capture", "drive.png")):
        check_pair(_drive(name, study, tmp_path / file))


def test_vector_only_path(tmp_path):
    """A path ending in .svg or .pdf gets that vector file only (``autobal branches --plot x.svg``)."""
    for suffix in (".svg", ".pdf"):
        fig, ax = figures.plt.subplots()
        ax.plot([0, 1], [0, 1])
        out = figures._save(fig, tmp_path / f"only{suffix}")
        assert out.is_file() and not out.with_suffix(".png").exists()
        assert out.read_bytes()[:5] in (b"%PDF-", b"<?xml")


def test_every_figure_function_is_driven():
    """Every function of ``figures`` that writes a figure through ``_save`` is driven above (so
    its PNG and PDF are checked)."""
    writers = {name for name, f in inspect.getmembers(figures, inspect.isfunction)
               if f.__module__ == figures.__name__ and not name.startswith("_") and "_save(" in inspect.getsource(f)}
    assert writers == DRIVEN
