"""Reliability issue item 16: a stop signal during a compile ends the whole compiler.

Killing only the gcc driver (what ``subprocess.run`` does when the wait is interrupted) orphans
cc1, which runs on and leaves ``$TMPDIR/ccXXXX.s`` behind.  The compiler now runs in its own
process group, which is killed (SIGTERM, then SIGKILL) and waited for on any interrupt, and it
writes no temporary file outside the private staging directory (``-pipe``, ``TMPDIR``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autobal.artifacts import CC
from autobal.runtime.engine import build as bld
from autobal.runtime.engine.errors import Terminated

CLI = [sys.executable, "-m", "autobal.runtime.cli"]
COMPILER_NAMES = ("cc1", "cc1plus", "as", "collect2", "ld", "gcc", "cc")


def _stat(pid: int):
    """(comm, state, ppid, pgrp, starttime) of ``pid``, or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    comm = text[text.index("(") + 1:text.rindex(")")]
    rest = text[text.rindex(")") + 2:].split()
    return comm, rest[0], int(rest[1]), int(rest[2]), int(rest[19])


def _all():
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            s = _stat(int(d))
            if s is not None:
                out[int(d)] = s
    return out


def _descendants(root: int) -> dict:
    """pid -> stat of every live process whose parent chain leads to ``root``."""
    procs = _all()
    children: dict[int, list[int]] = {}
    for pid, s in procs.items():
        children.setdefault(s[2], []).append(pid)
    out, todo = {}, [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = procs[c]
            todo.append(c)
    return out


def _alive(pid: int, start: int) -> bool:
    """Whether the process ``pid`` that started at ``start`` still runs (a zombie does not)."""
    s = _stat(pid)
    return s is not None and s[4] == start and s[1] != "Z"


def _is_gcc() -> bool:
    try:
        out = subprocess.run([CC, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return False
    return "Free Software Foundation" in out


needs_proc = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="scans /proc")


@needs_proc
@pytest.mark.skipif(not _is_gcc(), reason="watches gcc's cc1")
def test_sigterm_during_a_compile_leaves_no_compiler_and_no_temporary_file(tmp_path):
    tmp, cache = tmp_path / "tmp", tmp_path / "cache"
    tmp.mkdir()
    cfg = tmp_path / "small.toml"  # a structure committed nowhere: derived, then compiled
    cfg.write_text("[blades]\ncount = 6\nmodes = 2\n\n[autobalancer]\nballs = 1\n")
    env = {**os.environ, "TMPDIR": str(tmp), "AUTOBAL_CACHE_DIR": str(cache)}
    proc = subprocess.Popen(CLI + ["generate", "--config", str(cfg)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)
    seen: dict = {}
    try:
        end = time.monotonic() + 600
        while time.monotonic() < end and proc.poll() is None:
            seen = _descendants(proc.pid)
            if any(s[0] == "cc1" for s in seen.values()):
                break
            time.sleep(0.01)
        assert any(s[0] == "cc1" for s in seen.values()), f"no cc1 seen; stderr: {proc.stderr.read()[-2000:]!r}"
        groups = {s[3] for s in seen.values()} | {proc.pid}  # the run's group and the compiler's
        os.kill(proc.pid, signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail("the run did not end 120 s after SIGTERM")
        err = err.decode(errors="replace")
        assert proc.returncode == 143, err[-2000:]
        assert "terminated" in err and "Traceback" not in err, err[-2000:]
        left = [f"{pid} {s[0]}" for pid, s in seen.items() if _alive(pid, s[4])]
        left += [f"{pid} {s[0]} (group {s[3]})" for pid, s in _all().items()
                 if s[3] in groups and s[1] != "Z" and s[0] in COMPILER_NAMES]
        assert not left, f"compiler processes left running after the run ended: {left}"
        assert not [p.name for p in tmp.iterdir() if p.name.startswith("cc")], sorted(p.name for p in tmp.iterdir())
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid, s in seen.items():  # an orphaned cc1 of the failing case: ours to end
            if _alive(pid, s[4]):
                os.kill(pid, signal.SIGKILL)


FAKE_CC = '''#!{python}
"""A compiler driver that starts a "cc1" which ignores SIGTERM, makes a temporary file and hangs."""
import os, subprocess, sys, tempfile, time
child = subprocess.Popen([sys.executable, "-c", """
import os, signal, sys, tempfile, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
fd, path = tempfile.mkstemp(prefix="cc", suffix=".s")
open(sys.argv[1], "w").write(f"{{os.getpid()}} {{path}}")
time.sleep(600)
""", sys.argv[-2] + ".pid"])
time.sleep(600)
'''


@needs_proc
def test_an_interrupt_while_compiling_kills_the_compiler_group(tmp_path, monkeypatch):
    """In process: ``Terminated`` raised while the compiler runs ends its child too (one that ignores
    SIGTERM: SIGKILL after ``KILL_GRACE``), and the temporary file that child made is gone."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(bld, "KILL_GRACE", 0.3, raising=False)
    fake = tmp_path / "fakecc"
    fake.write_text(FAKE_CC.format(python=sys.executable))
    fake.chmod(0o755)
    out_dir = tmp_path / "lib" / "model"
    started: list = []  # [pid, temporary file] of the fake compiler's child

    def interrupt_when_started():
        end = time.monotonic() + 120
        while time.monotonic() < end and not started:
            for f in out_dir.parent.glob("*/*.c.pid"):
                text = f.read_text()
                if text:
                    pid, path = text.split(" ", 1)
                    started[:] = [int(pid), _stat(int(pid))[4], Path(path)]
            time.sleep(0.02)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)

    def raise_terminated(signum, frame):
        raise Terminated()

    old = signal.signal(signal.SIGUSR1, raise_terminated)
    watcher = threading.Thread(target=interrupt_when_started, daemon=True)
    try:
        watcher.start()
        with pytest.raises(Terminated):
            bld.build(None, out_dir, "0" * 64, cc=str(fake), c_source=b"int x;\n")
    finally:
        watcher.join(30)
        signal.signal(signal.SIGUSR1, old)
    assert started, "the fake compiler never started its child"
    pid, start, path = started
    try:
        assert not _alive(pid, start), "the compiler's child runs on after the interrupt"
    finally:
        if _alive(pid, start):  # the failing case's orphan: ours to end
            os.kill(pid, signal.SIGKILL)
    assert not path.exists(), f"the compiler's temporary file {path} was left behind"
    assert not list(tmp.iterdir()), sorted(p.name for p in tmp.iterdir())
    assert not list(out_dir.parent.iterdir()), sorted(p.name for p in out_dir.parent.iterdir())
