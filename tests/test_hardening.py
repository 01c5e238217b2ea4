"""Issue 14: special files, bad input, exit codes, signals, progress and first contact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from autobal.runtime.cli import main as cli
from autobal.runtime.engine import config as cfgmod
from autobal.runtime.engine.config import ConfigError, from_file, from_text


def _main(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("autobal: error:"), err
    return lines[0]


# -- item 4: config files are regular files of at most 1 MiB ----------------------------------------------


def test_config_from_dev_zero_is_refused_at_once(capsys):
    code, out, err = _main(capsys, "modes", "--config", "/dev/zero", "--rpm", "15000")
    assert code == 2 and out == ""
    assert "not a regular file" in _one_error_line(err)


def test_config_on_a_fifo_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("code", cli.main(["modes", "--config", str(fifo),
                                                                            "--rpm", "15000"])), daemon=True)
    t.start()
    t.join(120)
    if t.is_alive():  # unblock the reader so the test process can end, then fail
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        pytest.fail("reading a FIFO config blocked")
    assert result["code"] == 2
    assert "not a regular file" in _one_error_line(capsys.readouterr().err)


def test_config_directory_and_oversized_file_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="not a regular file"):
        from_file(tmp_path)
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * (cfgmod.MAX_CONFIG_BYTES // 10 + 10))
    with pytest.raises(ConfigError, match="limit") as info:
        from_file(big)
    assert "\n" not in str(info.value)
    ok = tmp_path / "ok.toml"
    ok.write_text("# padding\n" * 1000 + "[hub]\nmass = 0.08\n")
    assert from_file(ok).get("hub", "mass") == 0.08


# -- item 8: the stub limit, blade-number keys, long keys ------------------------------------------------------


@pytest.mark.parametrize("loss", ["0.96", "0.99", "0.999"])
def test_stub_too_short_to_model_is_refused_with_a_hint_to_use_missing(loss, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(f'[blades]\nlength_loss = {{ "2" = {loss} }}\n')
    code, out, err = _main(capsys, "modes", "--config", str(f), "--rpm", "15000", "--json")
    assert code == 2 and out == ""
    line = _one_error_line(err)
    assert "missing = [2]" in line and str(cfgmod.MAX_LENGTH_LOSS) in line


@pytest.mark.parametrize("key", [" 2 ", "\u0662", "1_0", "+2", "02", "2.0", "0x2"])
def test_length_loss_keys_must_be_plain_blade_numbers(key):
    with pytest.raises(ConfigError, match="not a blade number"):
        from_text(f'[blades]\nlength_loss = {{ {json.dumps(key)} = 0.5 }}\n')


def test_a_huge_unknown_key_is_not_echoed_whole():
    name = "k" * 200_000
    for text in (f"[hub]\n{name} = 1\n", f"[{name}]\nx = 1\n", f'[blades]\nlength_loss = {{ "{name}" = 0.5 }}\n',
                 f'[model]\nform = "{name}"\n'):
        with pytest.raises(ConfigError) as info:
            from_text(text)
        assert len(str(info.value)) < 400 and "200" in str(info.value)


# -- item 9: plausibility warnings and --strict -------------------------------------------------------------


@pytest.mark.parametrize("text, needle", [
    ("[hub]\nradius = 25\n[autobalancer]\ntrack_radius = 25.5\n", "[hub] radius = 25 m"),
    ("[autobalancer]\nball_density = 7.87\n", "ball_density = 7.87 kg/m^3"),
    ("[blades]\nlength = 80\n", "[blades] length = 80 m"),
    ("[blades]\nmodulus = 75\n", "modulus = 75 Pa"),
])
def test_unit_slips_warn_and_strict_refuses(text, needle, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(text)
    assert any(needle in w for w in cfgmod.implausible(from_file(f)))
    code, out, err = _main(capsys, "generate", "--config", str(f), "--strict")  # refused before any work
    assert code == 2 and needle in _one_error_line(err) and "--strict" in err


def test_plausibility_warning_goes_to_stderr_with_exit_0(tmp_path, capsys, monkeypatch):
    f = tmp_path / "c.toml"
    f.write_text("[autobalancer]\nball_density = 7.87\n")
    monkeypatch.setattr(cli, "cmd_generate", lambda args: print("ran") or 0)
    code, out, err = _main(capsys, "generate", "--config", str(f))
    assert code == 0 and "ran" in out
    assert "autobal: warning:" in err and "ball_density = 7.87" in err


def test_implausible_speed_warns_and_strict_refuses(capsys):
    limit = cfgmod.SPEED_FACTOR * cfgmod.first_bending_rpm(cfgmod.defaults())
    assert 1e5 < limit < 9e5  # ~118,000 rpm for the paper's blades
    assert cfgmod.implausible(cfgmod.defaults(), [15000.0]) == []
    assert "first bending" in cfgmod.implausible(cfgmod.defaults(), [900000.0])[0]
    code, out, err = _main(capsys, "modes", "--rpm", "900000", "--strict", "--json")
    assert code == 2 and out == "" and "first bending" in _one_error_line(err)


# -- item 6: the dask scheduler ------------------------------------------------------------------------------


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address, code, needle", [
    ("foo://bar", 2, "not a dask scheduler address"),
    ("not an address", 2, "not a dask scheduler address"),
    (None, 4, "cannot reach the dask scheduler"),
])
def test_bad_scheduler_is_one_line(address, code, needle, capsys, monkeypatch):
    from autobal.runtime.engine import executor

    monkeypatch.setattr(executor, "SCHEDULER_TIMEOUT", "2s")
    address = address or f"tcp://127.0.0.1:{_closed_port()}"
    got, out, err = _main(capsys, "sweep", "--rpm-from", "15000", "--rpm-to", "15100", "--steps", "2",
                          "--executor", "dask", "--scheduler", address, "--json")
    assert got == code and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err


def test_dask_absent_is_a_clear_message(monkeypatch):
    import builtins

    from autobal.runtime.engine import executor
    from autobal.runtime.engine.errors import SettingError

    real = builtins.__import__

    def no_dask(name, *a, **k):
        if name.startswith("dask"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(SettingError, match=r"autobal\[dask\]"):
        executor.run_pieces(abs, [1, 2], executor="dask")


# -- item 7: a numerical failure on the generic path still prints the object with --json ---------------------


def test_generic_numerical_failure_prints_json(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text("[blades]\ndensity = 1e-300\n")
    code, out, err = _main(capsys, "modes", "--config", str(f), "--rpm", "15000", "--json")
    assert code == 3
    payload = json.loads(out)
    assert payload["converged"] is False and payload["rpm"] == 15000.0 and payload["error"]
    assert "numerical failure" in err


# -- item 10: Ctrl-C and SIGTERM cancel queued work at once, with no orphan workers -----------------------------


@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_interrupt_cancels_the_pool_and_leaves_no_workers(signame, code):
    import pty
    import signal
    import time

    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()  # stderr on a terminal (80 columns): the progress bar is shown
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "autobal.runtime.cli", "sweep", "--rpm-from", "5000",
                             "--rpm-to", "20000", "--steps", "2000", "--method", "search", "--json"],
                            stdout=subprocess.PIPE, stderr=slave, start_new_session=True)
    os.close(slave)
    chunks, bar_up = [], threading.Event()

    def drain():  # the terminal must be read all along, or the command blocks writing to it
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: the command's side is closed
                chunk = b""
            if not chunk:
                bar_up.set()
                return
            chunks.append(chunk)
            if b"/2000" in b"".join(chunks[-3:]):
                bar_up.set()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        assert bar_up.wait(600), b"".join(chunks)[-300:]  # the progress bar is up
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        while proc.poll() is None and not children.read_text().split():  # and the pool's workers run
            time.sleep(0.05)
        assert proc.poll() is None, b"".join(chunks)[-300:]
        sig = getattr(signal, signame)
        if signame == "SIGINT":
            os.killpg(proc.pid, sig)  # as a terminal's Ctrl-C: the whole foreground group
        else:
            os.kill(proc.pid, sig)
        out, _ = proc.communicate(timeout=600)  # a hang guard only: 2000 points would take minutes
        reader.join(60)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    seen = b"".join(chunks)
    assert proc.returncode == code, seen[-1000:].decode(errors="replace")
    assert out == b""  # no result printed as if complete
    assert b"2000/2000" not in seen
    with pytest.raises(ProcessLookupError):  # every worker was stopped and reaped
        os.killpg(proc.pid, 0)


def _touch_piece(piece):
    import time

    index, folder = piece
    if index == 0:
        raise KeyboardInterrupt  # as Ctrl-C reaching the pool
    Path(folder, f"{index}").touch()
    time.sleep(0.05)
    return index


def test_interrupted_pool_runs_no_queued_piece(tmp_path):
    from autobal.runtime.engine.executor import run_pieces

    n = 200
    with pytest.raises(KeyboardInterrupt):
        run_pieces(_touch_piece, [(i, str(tmp_path)) for i in range(n)], executor="process", workers=2)
    ran = len(list(tmp_path.iterdir()))
    assert ran < n // 4, f"{ran} of {n - 1} queued pieces ran after the interrupt"


# -- item 11: a progress bar without a total ---------------------------------------------------------------------


def test_limit_cycle_branch_progress_bar_without_total(monkeypatch, capsys):
    from types import SimpleNamespace

    import numpy as np

    from autobal.runtime.studies import region2

    hopf = SimpleNamespace(rpm=9100.0, eigenvalue=complex(0.0, 300.0), period=0.02)
    monkeypatch.setattr(region2, "find_hopf", lambda cfg, rpms: hopf)

    def branch(cfg, h, lo, hi, progress=None):
        for _ in range(3):
            progress(None)  # the command's bar has no total
        return SimpleNamespace(points=[], amplitudes_deg=[], stability_changes=[], speed_folds=[], end="test end")

    monkeypatch.setattr(region2, "continue_from_hopf", branch)
    code, out, err = _main(capsys, "limit-cycle", "--rpm-from", "9000", "--rpm-to", "9300", "--steps", "4")
    assert code == 0, err
    assert "orbit branch" in err and "3" in err and "test end" in out
    assert np.isfinite(hopf.rpm)


# -- item 13: an interrupted paper run leaves no old report; every output is 0644 -----------------------------


def test_interrupted_paper_run_leaves_no_old_report(tmp_path, monkeypatch):
    from autobal.runtime.studies import reproduction as paper

    for name in paper.REPORT_FILES:
        (tmp_path / name).write_text("a previous run's report\n")

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(paper, "paper_config", interrupted)  # the first step after the output folder
    with pytest.raises(KeyboardInterrupt):
        paper.run_paper(tmp_path, progress=False)
    assert not [n for n in paper.REPORT_FILES if (tmp_path / n).exists()]
    # issue 28 item 33: what an interrupted run leaves is marked unfinished
    assert "has not finished" in (tmp_path / paper.INCOMPLETE).read_text()


def test_compare_paper_report_is_written_0644(tmp_path, monkeypatch):
    import stat as st

    from autobal.derive.check import compare

    monkeypatch.setattr(compare, "render_markdown", lambda c: "# comparison\n")
    old = os.umask(0o022)
    try:
        path = compare.write_report(tmp_path, comparison=object())
    finally:
        os.umask(old)
    assert st.S_IMODE(path.stat().st_mode) == 0o644 and path.read_text() == "# comparison\n"
    assert [p.name for p in tmp_path.iterdir()] == ["compare-paper.md"]


def test_a_reader_that_stops_early_is_not_an_error(monkeypatch, capsys):
    """`autobal config | head -1`: a closed pipe ends the command quietly with exit 0, not an
    "environment failure" (a real pipe whose reader is gone before anything is written)."""
    r, w = os.pipe()
    os.close(r)
    with capsys.disabled():
        out = os.fdopen(w, "w", buffering=1)
        monkeypatch.setattr(sys, "stdout", out)
        rc = cli.main(["config"])
        monkeypatch.undo()
    assert rc == 0


def test_a_refused_request_prints_one_line_even_with_a_plausibility_warning(tmp_path, capsys):
    """A request the configuration cannot answer (a ball branch without balls) is a user error: its one
    line only, with the implausible hub radius's warning left out (found by the config fuzzer)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[autobalancer]\nballs = 0\n[hub]\nradius = 1e12\n")
    rc = cli.main(["equilibrium", "--config", str(cfg), "--rpm", "15000", "--branch", "balanced", "--json"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert err.splitlines() == ["autobal: error: branch 'balanced' needs balls; this configuration has none"]
