"""Reliability issue item 34: an honest first-use notice, and progress on stderr for long work.

A 256-blade model took minutes to generate while the notice said "under a minute", and
``equilibrium --branch all`` on it ran for minutes with nothing on stderr.  The notice now
estimates the time from the model's size; the every-fixed-point search, the derivation and the
compile show a tqdm bar on stderr (never on stdout) once they have run a couple of seconds, when
stderr is a terminal or the caller asks for progress."""

from __future__ import annotations

import json
import sys

import pytest

from autobal.structure import Structure
from autobal.runtime.cli import main as cli
from autobal.runtime.engine import build as bld
from autobal.runtime.engine import cache
from autobal.runtime.engine import equilibrium as eqm


def test_first_use_estimate_grows_with_the_model():
    big = Structure(256, 3, (), 2, "exact")
    assert cache.first_use_seconds(big) > 60
    assert "under a minute" not in cache.first_use_notice(big)
    assert "minutes" in cache.first_use_notice(big)
    assert "under a minute" in cache.first_use_notice(Structure(8, 3, (), 2, "exact"))
    times = [cache.first_use_seconds(Structure(n, m, (), 2, "exact")) for n in (8, 16, 32, 64, 128, 256) for m in (1, 3, 5)]
    by_blades = [cache.first_use_seconds(Structure(n, 3, (), 2, "exact")) for n in (8, 16, 32, 64, 128, 256)]
    by_modes = [cache.first_use_seconds(Structure(32, m, (), 2, "exact")) for m in range(1, 6)]
    assert all(t > 0 for t in times)
    assert by_blades == sorted(by_blades) and len(set(by_blades)) == len(by_blades)
    assert by_modes == sorted(by_modes) and len(set(by_modes)) == len(by_modes)


def test_the_first_use_notice_is_the_estimate(monkeypatch, capsys, tmp_path):
    """The notice printed on a terminal's cache miss is ``first_use_notice`` (the derivation itself is
    replaced: only the notice is under test)."""
    import autobal.derive.write as write

    monkeypatch.setattr(write, "generate", lambda structure, directory, bake, replace=False: directory)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    big = Structure(256, 3, (), 2, "exact")
    cache._emit_into(big, tmp_path / "src", None)
    err = capsys.readouterr().err
    assert cache.first_use_notice(big) in err and "under a minute" not in err


@pytest.fixture
def no_delay(monkeypatch):
    monkeypatch.setattr(eqm, "PROGRESS_DELAY", 0.0)
    monkeypatch.setattr(bld, "PROGRESS_DELAY", 0.0)


def test_equilibrium_all_reports_progress_on_stderr_and_keeps_stdout_json(no_delay, monkeypatch, capsys):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # the command line asks on a terminal
    code = cli.main(["equilibrium", "--rpm", "15000", "--branch", "all", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err[-2000:]
    payload = json.loads(out)  # stdout holds the JSON object alone
    assert payload["solutions"]
    assert "every fixed point" in err and "step" in err, err[-2000:]


def test_equilibrium_without_a_terminal_prints_no_bar(no_delay, capsys):
    code = cli.main(["equilibrium", "--rpm", "15000", "--branch", "merged", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err[-2000:]
    json.loads(out)
    assert "merged states" not in err


def test_the_search_reports_through_tqdm_when_asked(no_delay, capsys):
    from autobal.runtime.engine import analysis
    from autobal.runtime.engine.config import defaults

    res = analysis.equilibrium_set(defaults(), 15000.0, "merged", progress=True)
    out, err = capsys.readouterr()
    assert "solutions" in res and out == ""
    assert "merged states" in err and "step" in err, err[-2000:]
    analysis.equilibrium_set(defaults(), 15000.0, "merged")  # progress is the caller's choice: off by default
    assert capsys.readouterr().err == ""


def test_the_compile_shows_a_bar_when_asked(no_delay, capsys, tmp_path):
    bld.build(None, tmp_path / "lib", "0" * 64, c_source=b"double f(double x) { return 2 * x; }\n", progress=True)
    out, err = capsys.readouterr()
    assert out == "" and "compile lib" in err, err
    bld.build(None, tmp_path / "lib2", "0" * 64, c_source=b"double f(double x) { return 2 * x; }\n", progress=False)
    assert capsys.readouterr().err == ""
