"""Reliability issue, items 17, 18, 19 and 23: the design verb's bounds and damage, the FMU's --out.

Each refusal is one line on stderr (``autobal: error: ...``) with exit status 2, names the culprit,
and comes before any work: the design's solve (``design.design``, ``design.build_cases``) and the
FMU's export (``fmu.export``) are replaced by a stand-in that raises ``WorkStarted``, so a missing
check fails the test at once instead of running the optimiser or the compiler.
"""

from __future__ import annotations

import errno
import math
import os
import tempfile
import zipfile
from pathlib import Path

import pytest

from autobal.runtime.cli import main as cli
from autobal.runtime.engine import design as ds
from autobal.runtime.engine import fmu
from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.errors import BadRequest

RANGE = ["--rpm-from", "10000", "--rpm-to", "20000", "--cases", "3"]


class WorkStarted(Exception):
    """The stand-in of the design's solve or of the FMU export was called: the check came too late."""


def _refuse(*args, **kwargs):
    raise WorkStarted("the work started before the input was refused")


@pytest.fixture
def no_work(monkeypatch):
    monkeypatch.setattr(ds, "design", _refuse)
    monkeypatch.setattr(ds, "build_cases", _refuse)
    monkeypatch.setattr(fmu, "export", _refuse)
    monkeypatch.setattr(fmu, "fmi_headers", lambda: Path("."))  # no fmpy needed to reach --out's checks


def _one_error(capsys, argv) -> str:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert out == "" and len(lines) == 1 and lines[0].startswith("autobal: error: "), err
    assert "Traceback" not in err
    return lines[0]


def _config(tmp_path, text: str) -> str:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return str(path)


# -- item 17: a key given twice in --bounds -------------------------------------------------------------


def test_bounds_key_given_twice_is_refused_naming_it(capsys, no_work):
    line = _one_error(capsys, ["design", *RANGE, "--bounds", "damping=0.01:0.1,ball_diameter=0.004:0.02,damping=0.02:0.2"])
    assert "--bounds damping is given twice" in line, line
    assert "0.01:0.1" in line and "0.02:0.2" in line, line


def test_bounds_key_given_twice_in_the_config_names_the_config(tmp_path, capsys, no_work):
    cfg = _config(tmp_path, '[design]\nbounds = "track_radius=0.013:0.02,track_radius=0.014:0.025"\n')
    line = _one_error(capsys, ["design", "--config", cfg, *RANGE])
    assert "--bounds track_radius is given twice" in line and "(the value is [design] bounds of the config)" in line, line


# -- item 18: bounds inside what the config (and the model) accept, before the optimiser ----------------------


def test_track_radius_beyond_the_hub_is_refused_before_the_optimiser(capsys, no_work):
    """The issue's case: a 0.1-0.5 m track on a 25 mm hub ran IPOPT into NaNs and exited 0."""
    line = _one_error(capsys, ["design", *RANGE, "--bounds", "track_radius=0.1:0.5"])
    assert "--bounds track_radius" in line and "0.5" in line and "[hub] radius = 0.025" in line, line


@pytest.mark.parametrize("config, extra, words", [
    # above every track radius of the bounds: no ball of that size fits its track
    ("", ["--bounds", "ball_diameter=0.01:0.03"], ("--bounds ball_diameter", "high end 0.03", "track_radius")),
    ("", ["--bounds", "ball_diameter=0.03:0.04"], ("--bounds ball_diameter", "low end 0.03", "track_radius")),
    # below every ball diameter of the (default) bounds: the given key is the one named
    ("", ["--bounds", "track_radius=0.001:0.002"], ("--bounds track_radius:", "low end 0.001", "ball_diameter")),
    # track_radius not varied: the config's own value is the limit
    ("", ["--vary", "ball_diameter,damping", "--bounds", "ball_diameter=0.01:0.03"],
     ("--bounds ball_diameter", "high end 0.03", "track_radius = 0.025")),
    ("[autobalancer]\ntrack_radius = 0.015\n", ["--vary", "ball_diameter,damping"],
     ("--bounds ball_diameter (the default 0.003:0.02)", "high end 0.02", "track_radius = 0.015")),
    # the track within the hub: a smaller hub than the default bounds' top
    ("[hub]\nradius = 0.02\n", [], ("--bounds track_radius (the default 0.0125:0.025)", "[hub] radius = 0.02")),
    # the config's range of the key, and of what it derives: the ball mass
    ("", ["--bounds", "track_radius=0.013:1e16"], ("--bounds track_radius:", "high end 1e+16", "below 1e+15")),
    ("", ["--bounds", "ball_diameter=0.01:1e16,track_radius=0.013:1e16"],
     ("--bounds ball_diameter:", "high end 1e+16", "[autobalancer] ball_diameter = 1e+16", "below 1e+15")),
    ("", ["--bounds", "ball_diameter=0.01:1e14,track_radius=0.013:1e15"],
     ("--bounds ball_diameter:", "high end 1e+14", "ball mass")),
])
def test_every_bound_interval_lies_inside_what_the_config_accepts(tmp_path, capsys, no_work, config, extra, words):
    argv = ["design", *RANGE, *extra] + (["--config", _config(tmp_path, config)] if config else [])
    line = _one_error(capsys, argv)
    for w in words:
        assert w in line, (w, line)


def test_the_default_bounds_and_bounds_at_the_limits_are_accepted():
    cfg = defaults()
    vary = ("ball_diameter", "track_radius", "damping")
    assert ds.check_bounds(cfg, vary, {}) == {v: ds.VARIABLES[v][2] for v in vary}
    # the track at the hub's radius (the paper's), balls up to just below the smallest track
    ok = {"track_radius": (0.013, 0.025), "ball_diameter": (0.003, 0.0249)}
    assert ds.check_bounds(cfg, vary, ok)["track_radius"] == (0.013, 0.025)
    assert ds.check_bounds(cfg, ("ball_diameter",), {"ball_diameter": (0.003, 0.0249)})
    with pytest.raises(BadRequest, match="ball_diameter"):  # not below the fixed track radius
        ds.check_bounds(cfg, ("ball_diameter",), {"ball_diameter": (0.003, 0.025)})


@pytest.mark.parametrize("bounds, words", [
    ({"track_radius": (0.1, 0.5)}, ("bounds track_radius", "[hub] radius = 0.025")),
    ({"damping": (0.0, 0.1)}, ("bounds damping", "0 < LO < HI")),  # the config takes c_b = 0; the NLP's grid not
    ({"damping": (0.01, math.nan)}, ("bounds damping", "finite")),
    ({"damping": (0.1, 0.01)}, ("bounds damping", "0 < LO < HI")),
    ({"colour": (1.0, 2.0)}, ("'colour' is not a design variable",)),
])
def test_the_engine_refuses_bad_bounds_before_any_work(monkeypatch, bounds, words):
    """The Python API: ``design.design`` checks the bounds before it builds the cases."""
    monkeypatch.setattr(ds, "build_cases", _refuse)
    prob = ds.Problem(defaults(), 10000.0, 20000.0, [ds.Case((3,))], bounds=bounds)
    with pytest.raises(BadRequest) as e:
        ds.design(prob)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


# -- item 19: damage in the config is blamed on the config's [blades], not on the cases --------------------------


@pytest.mark.parametrize("blades, culprit", [
    ("missing = [3, 4]", "[blades] missing = [3, 4]"),
    ('length_loss = { "2" = 0.5 }', '[blades] length_loss = {"2" = 0.5}'),
])
@pytest.mark.parametrize("cases_from", ["config", "command line"])
def test_damage_in_the_config_names_blades_not_design_cases(tmp_path, capsys, no_work, blades, culprit, cases_from):
    text = f"[blades]\n{blades}\n[design]\nrpm_from = 10000\nrpm_to = 20000\n"
    if cases_from == "config":
        text += 'cases = "1..8"\n'
    argv = ["design", "--config", _config(tmp_path, text)] + (["--cases", "1..8"] if cases_from != "config" else [])
    line = _one_error(capsys, argv)
    assert culprit in line and "remove [blades] missing and length_loss" in line, line
    assert "the value is [design]" not in line, line


def test_the_engine_refuses_a_damaged_config_before_any_work(monkeypatch):
    """The Python API: the cases replace [blades] missing, so a damaged config is refused, not ignored."""
    monkeypatch.setattr(ds, "build_cases", _refuse)
    prob = ds.Problem(defaults().replace(blades__missing=[5]), 10000.0, 20000.0, [ds.Case((3,))])
    with pytest.raises(BadRequest, match=r"^\[blades\] missing = \[5\] in the config"):
        ds.design(prob)


# -- item 23: export-fmu --out is tried before any work, and a late failure names --out ----------------------------


def _creatable(directory: str) -> bool:
    try:
        fd, tmp = tempfile.mkstemp(dir=directory)
    except OSError:
        return False
    os.close(fd)
    os.unlink(tmp)
    return True


@pytest.mark.skipif(not os.path.isdir("/proc") or _creatable("/proc"), reason="needs a /proc that takes no files")
def test_out_in_a_directory_that_takes_no_file_is_refused_before_the_export(capsys, no_work):
    """/proc passes ``os.access(W_OK)`` for root, but no file can be created there: the export used to
    run to its end and exit 4."""
    line = _one_error(capsys, ["export-fmu", "--out", "/proc/x.fmu"])
    assert line == "autobal: error: --out /proc/x.fmu: cannot create a file in /proc: No such file or directory", line


def test_the_out_check_leaves_nothing_behind(tmp_path):
    from autobal.runtime.cli.fmu_verb import check_out

    assert check_out(str(tmp_path / "m.fmu")) == tmp_path / "m.fmu"
    assert os.listdir(tmp_path) == []


def _late_failure(monkeypatch, break_it):
    """``fmu.export`` as a stand-in that writes a small archive through the real ``_zip`` after ``break_it``."""
    monkeypatch.setattr(fmu, "fmi_headers", lambda: Path("."))

    def export(cfg, rpm, out, fmi=2, co_simulation=False):
        break_it(out)
        fmu._zip({"modelDescription.xml": b"<x/>", "sources/a.c": b"int a;"}, out)
        raise AssertionError("the archive was written")

    monkeypatch.setattr(fmu, "export", export)


def test_out_directory_gone_during_the_export_is_one_line_naming_out(tmp_path, capsys, monkeypatch):
    """The directory removed while the model was built: one line naming --out (with its spaces), exit 2."""
    d = tmp_path / "sub"
    d.mkdir()
    _late_failure(monkeypatch, lambda out: Path(out).parent.rmdir())
    line = _one_error(capsys, ["export-fmu", "--out", str(d / "m.fmu")])
    assert line == f"autobal: error: --out {d / 'm.fmu'}: cannot write the FMU: No such file or directory", line


def test_disk_full_during_the_export_is_exit_4_naming_out(tmp_path, capsys, monkeypatch):
    out = tmp_path / "m.fmu"
    out.write_bytes(b"an older FMU")
    real = zipfile.ZipFile.writestr

    def fill_disk(_):
        calls = []

        def failing(self, *a, **k):  # the disk fills after the first entry
            calls.append(1)
            if len(calls) > 1:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(self, *a, **k)

        monkeypatch.setattr(zipfile.ZipFile, "writestr", failing)

    _late_failure(monkeypatch, fill_disk)
    code = cli.main(["export-fmu", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 4
    assert err.strip() == f"autobal: environment failure: --out {out}: cannot write the FMU: No space left on device", err
    assert out.read_bytes() == b"an older FMU" and os.listdir(tmp_path) == ["m.fmu"]
