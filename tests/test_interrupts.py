"""Issue 28 items 2, 3, 4, 15 and 32: interrupts inside the optimiser and on dask, the dask
scheduler's failures, --scheduler without dask, and SIGHUP.

An interrupted run exits 130 (SIGINT), 143 (SIGTERM) or 129 (SIGHUP) with one line on stderr,
no result on stdout, no traceback and no process of its group left running."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autobal.runtime.cli import main as cli

CLI = [sys.executable, "-m", "autobal.runtime.cli"]


class Run:
    """A command-line subprocess in its own session (as a terminal's foreground job), with its
    stderr read all along; ``wait_for`` blocks until a text has appeared on it."""

    def __init__(self, *argv, env=None):
        self.proc = subprocess.Popen(CLI + list(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     start_new_session=True, env=env)
        self.err = b""
        self._out = []
        self._lock = threading.Condition()
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        self._out_reader = threading.Thread(target=lambda: self._out.append(self.proc.stdout.read()), daemon=True)
        self._out_reader.start()

    def _drain(self):
        for line in iter(self.proc.stderr.readline, b""):
            with self._lock:
                self.err += line
                self._lock.notify_all()
        with self._lock:
            self._lock.notify_all()

    def wait_for(self, text: bytes, timeout: float = 600) -> bool:
        end = time.monotonic() + timeout
        with self._lock:
            while text not in self.err:
                if self.proc.poll() is not None or time.monotonic() > end:
                    return text in self.err
                self._lock.wait(0.2)
        return True

    def wait_handler(self, timeout: float = 60) -> None:
        """Until the command has installed its SIGINT handler (before: Python's own start-up)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.proc.poll() is None:
            try:
                status = Path(f"/proc/{self.proc.pid}/status").read_text()
            except OSError:
                return
            caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
            if caught & (1 << (signal.SIGHUP - 1)):  # installed with SIGINT's, after Python's own
                return
            time.sleep(0.01)

    def signal_group(self, sig):
        os.killpg(self.proc.pid, sig)

    def finish(self, timeout: float = 120):
        """(exit status, stdout, stderr); kills the group if it does not end in ``timeout``."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            pytest.fail(f"did not end {timeout} s after the signal: {self.err[-2000:]!r}")
        self._reader.join(30)
        self._out_reader.join(30)
        return self.proc.returncode, b"".join(self._out), self.err.decode(errors="replace")

    def group_gone(self, timeout: float = 10) -> bool:
        """No process of the command's group (workers, a compiler) is left."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                os.killpg(self.proc.pid, 0)
            except ProcessLookupError:
                return True
            time.sleep(0.1)
        return False


def _assert_interrupted(code, out, err, expected=130, word="interrupted"):
    assert code == expected, err[-2000:]
    assert b"converged" not in out and out.strip() == b"", out[-500:]  # never a result
    assert "Traceback" not in err and "Exception ignored" not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == f"autobal: {word}", err[-1000:]


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- item 2: Ctrl-C inside CasADi / IPOPT --------------------------------------------------------------------

#: a design that spends its time in IPOPT (whose callbacks solve the Hopf system) and in the
#: verification scans: one damage case, two variables.  Without --json the log is on stderr, and
#: "start grid" is printed just before the first NLP.
DESIGN = ["design", "--rpm-from", "15000", "--rpm-to", "20000", "--cases", "3", "--vary", "ball_diameter,damping"]
#: SIGINT at these fractions of the measured time from "start grid" to the end of an uninterrupted
#: run (about 4.3 s here since the Hopf system runs compiled, 2026-12-22): the first NLP, its
#: verification, the second stage's NLP (the least damping) and the final checks
DESIGN_FRACTIONS = [i / 20 for i in range(20)]
DESIGN_QUICK = (0.25,)


@pytest.fixture(scope="module")
def design_time(warm_cache):
    run = Run(*DESIGN)
    try:
        assert run.wait_for(b"start grid"), run.err[-2000:]
        t0 = time.monotonic()
        code, out, err = run.finish(900)
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    assert code == 0 and out.strip(), err[-2000:]
    return time.monotonic() - t0


@pytest.mark.parametrize("fraction", [pytest.param(f, id=f"{f:.2f}", marks=() if f in DESIGN_QUICK else pytest.mark.slow)
                                      for f in DESIGN_FRACTIONS])
def test_sigint_during_design_optimiser_is_never_a_result(fraction, design_time):
    """Twenty signal times over the design's run (one in the quick subset)."""
    run = Run(*DESIGN)
    try:
        assert run.wait_for(b"start grid"), run.err[-2000:]
        time.sleep(fraction * design_time)
        if run.proc.poll() is not None:  # finished before the signal (a faster run): a whole answer
            code, out, err = run.finish()
            assert code == 0 and out.strip() and "Traceback" not in err, err[-2000:]
            return
        run.signal_group(signal.SIGINT)
        code, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    if out.strip() and code in (130, -signal.SIGINT):  # the signal came after the answer was whole and printed
        assert out.startswith(b"optimum:") and "Traceback" not in err, err[-2000:]
        return
    _assert_interrupted(code, out, err)
    assert "WARNING" not in err, err[-2000:]  # CasADi's warning of an exception in a callback
    assert run.group_gone(), "a process of the design's group is left running"


def test_design_stops_ipopt_when_interrupted(monkeypatch):
    """In process: an interrupt flagged while IPOPT runs stops it at its next iteration, and the
    solve raises instead of returning an answer (the flag-only handler of ``deferred_interrupts``)."""
    from autobal.runtime.engine import design as ds
    from autobal.runtime.engine import errors
    from autobal.runtime.engine.config import defaults

    cfg = defaults()
    prob = ds.Problem(cfg, 15000.0, 20000.0, [ds.Case((3,))], ("ball_diameter", "damping"))
    cms = [ds.CaseModel(ds.Case((3,)), [], cfg, None, None, None, k_gamma=1e-6, k_rpm=15000.0)]
    calls = []
    real = ds._stop_callback

    def stop_after_two(nx, ng):
        cb = real(nx, ng)
        original = type(cb).eval

        def eval_(self, arg):
            calls.append(1)
            if len(calls) == 1:
                errors.interrupt_signal.append(signal.SIGINT)
                errors.interrupted.set()
            return original(self, arg)

        type(cb).eval = eval_
        return cb

    monkeypatch.setattr(ds, "_stop_callback", stop_after_two)
    try:
        with pytest.raises(KeyboardInterrupt):
            ds.solve_nlp(prob, cms, [1.2, 1.0], [])
    finally:
        errors.interrupted.clear()
        errors.interrupt_signal.clear()
    assert len(calls) == 1  # IPOPT stopped at the iteration of the interrupt


def test_interrupt_swallowed_by_a_verb_is_not_a_success(monkeypatch, capsys):
    """A verb that returns normally although an interrupt was flagged (a library swallowed the
    KeyboardInterrupt) exits 130; an error it raised because of the interrupt too."""
    from autobal.runtime.cli import design_verb
    from autobal.runtime.engine import errors

    def swallowed(args, cfg):
        errors.interrupt_signal.append(signal.SIGINT)
        errors.interrupted.set()
        raise RuntimeError("Error in Function::call for 'design' [IpoptInterface]: KeyboardInterruptException")

    monkeypatch.setattr(design_verb, "_design", swallowed)
    code = cli.main(DESIGN)
    out, err = capsys.readouterr()
    assert code == 130 and out == "" and err.strip() == "autobal: interrupted", err


def test_an_interrupted_run_prints_no_warning(monkeypatch, capsys):
    """A warning recorded before the interrupt is not printed (a SIGINT during an import left the
    ResourceWarning of the .pyc file being read, 1 run in 150 of min-damping): one line."""
    import warnings

    from autobal.runtime.cli import verbs

    def interrupted(args):
        warnings.warn("unclosed file <_io.BufferedReader name='numpy/__pycache__/x.pyc'>", ResourceWarning)
        raise KeyboardInterrupt

    monkeypatch.setattr(verbs, "cmd_min_damping", interrupted)
    code = cli.main(MIN_DAMPING)
    out, err = capsys.readouterr()
    assert code == 130 and out == "" and err == "autobal: interrupted\n", err


def test_an_interrupt_ending_a_string_exec_still_exits_130(tmp_path):
    """CPython up to 3.13 marks a KeyboardInterrupt that ends a string exec (a dataclass's generated
    code, when the signal comes while an import makes it) "unhandled" although main() handles it,
    and under ``python -m`` then kills itself with SIGINT at exit instead of exiting 130 (1 run in
    30 of min-damping): ``__main__.py`` clears the mark.  Here the verb ends in such an exec."""
    (tmp_path / "sitecustomize.py").write_text(
        "from autobal.runtime.cli import verbs\n"
        "verbs.cmd_min_damping = lambda args: exec('raise KeyboardInterrupt')\n")
    path = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p)
    p = subprocess.run(CLI + MIN_DAMPING, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": path})
    assert (p.returncode, p.stdout, p.stderr) == (130, "", "autobal: interrupted\n")


def _run_time(*argv) -> float:
    """Seconds from the installed handler to the end of one uninterrupted run of ``argv``: the
    window the signal times of a test spread over (measured, so that they cover the run on a loaded
    machine as on an idle one)."""
    run = Run(*argv)
    try:
        run.wait_handler()
        t0 = time.monotonic()
        code, out, err = run.finish(600)
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    assert code == 0 and out.strip(), err[-2000:]
    return time.monotonic() - t0


#: twenty signal times, as fractions of the measured run (0 is as the handler is installed, while
#: the modules are imported; the last ones fall while the answer is printed or the interpreter exits)
FRACTIONS = [i / 20 for i in range(20)]

MIN_DAMPING = ["min-damping", "--rpm", "15000", "--json"]


@pytest.fixture(scope="module")
def min_damping_time(warm_cache):
    return _run_time(*MIN_DAMPING)  # about 0.45 s here (2026-12-22)


@pytest.mark.parametrize("fraction", [pytest.param(f, id=f"{f:.2f}") for f in FRACTIONS])
def test_sigint_during_min_damping(fraction, min_damping_time):
    """Twenty signal times spread over the run, under a second each."""
    run = Run(*MIN_DAMPING)
    try:
        run.wait_handler()
        time.sleep(fraction * min_damping_time)
        if run.proc.poll() is not None:
            code, out, err = run.finish()
            assert code == 0 and b"c_b_min" in out  # finished before the signal: a complete answer
            return
        run.signal_group(signal.SIGINT)
        code, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    if out.strip():  # the signal arrived after the answer was complete and printed: that answer, whole
        # (130, or killed by SIGINT if it came as the interpreter exited, after main() had returned)
        assert code in (0, 130, -signal.SIGINT) and json.loads(out)["c_b_min"] > 0 and "Traceback" not in err, err
    else:  # exit 130 itself (not killed by SIGINT: see __main__.py), and one line
        _assert_interrupted(code, out, err)
        assert len(err.strip().splitlines()) == 1, err[-2000:]
    assert run.group_gone()


# -- Ctrl-C while the direct integrator runs in C ---------------------------------------------------------------

#: a run of about 4 s here: the equilibrium, 2 s of IDAS in the driver (one C call for the phase,
#: which calls back every 0.1 s of wall time), the outputs on the grid and the 17 MB time series
SIMULATE = ["simulate", "--rpm", "15000", "--t-end", "20", "--events", "0:3", "--integrator", "idas-direct", "--json"]
#: the signal's time (fraction of the run) in the quick subset: inside the integration
SIMULATE_QUICK = (0.3,)


@pytest.fixture(scope="module")
def simulate_time(warm_cache, tmp_path_factory):
    subprocess.run(CLI + SIMULATE[:3] + ["--t-end", "0.01", "--integrator", "idas-direct", "--json"],
                   capture_output=True, check=True, timeout=600)  # the driver built in the session's cache
    return _run_time(*SIMULATE, "--out", str(tmp_path_factory.mktemp("reference")))


@pytest.mark.parametrize("fraction", [pytest.param(f, id=f"{f:.2f}", marks=() if f in SIMULATE_QUICK else pytest.mark.slow)
                                      for f in FRACTIONS])
def test_sigint_during_direct_simulate(fraction, simulate_time, tmp_path):
    """Twenty signal times spread over a run with the direct integrator (one in the quick subset):
    the C driver's phase stops within a callback's period, and nothing is left: no result, no
    time series (not even a temporary one), no private copy of a library, no process."""
    out_dir, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    run = Run(*SIMULATE, "--out", str(out_dir), env={**os.environ, "TMPDIR": str(tmp)})
    try:
        run.wait_handler()
        time.sleep(fraction * simulate_time)
        reaction = None  # seconds from the signal to the exit
        if run.proc.poll() is None:
            t_signal = time.monotonic()
            run.signal_group(signal.SIGINT)
            code, out, err = run.finish()
            reaction = time.monotonic() - t_signal
        else:
            code, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    files = sorted(str(f.relative_to(out_dir)) for f in out_dir.rglob("*")) if out_dir.exists() else []
    if out.strip():  # finished (or printed its answer) before the signal: the answer and its file, whole
        assert code in (0, 130, -signal.SIGINT) and "Traceback" not in err, err[-2000:]
        payload = json.loads(out)
        assert files == ["timeseries.npz"] and Path(payload["timeseries"]) == out_dir / "timeseries.npz", files
        import numpy as np

        with np.load(out_dir / "timeseries.npz") as ts:
            assert ts["t"][-1] == pytest.approx(20.0)
    else:
        _assert_interrupted(code, out, err)
        assert len(err.strip().splitlines()) == 1, err[-2000:]
        assert files == [], files  # an interrupted run writes nothing (the writes are atomic)
        assert reaction is not None and reaction < 4.0, f"{reaction} s from the signal to the exit"
    assert not list(tmp.glob("autobal-*")), list(tmp.iterdir())  # the libraries' private copies are removed
    assert run.group_gone()


# -- item 3: Ctrl-C on a dask LocalCluster -------------------------------------------------------------------

#: about 30 s uninterrupted here (two workers, about 1.5 s of CPU a point): longer than the last signal
#: time, with a margin; each case ends at its signal (its delay plus 2 to 5 s)
DASK_SWEEP = ["sweep", "--rpm-from", "5000", "--rpm-to", "20000", "--steps", "30", "--executor", "dask",
              "--method", "search", "--json"]  # every speed a piece on the workers
#: SIGINT this long after the handler is installed: the first seconds are dask's imports and the
#: LocalCluster's start (the scheduler, the nannies, the spawned workers and their registration),
#: then the workers load the model and compute
DASK_DELAYS = [0.5, 0.8, 1.1, 1.4, 1.7, 2.0, 2.4, 2.8, 3.3, 3.8, 4.5, 5.5, 6.5, 8.0, 9.5, 11.0, 13.0, 15.0, 17.5, 20.0]
DASK_QUICK = (2.0, 9.5)  # during the cluster's start here, and with the workers busy


@pytest.mark.parametrize("delay", [d if d in DASK_QUICK else pytest.param(d, marks=pytest.mark.slow) for d in DASK_DELAYS])
def test_sigint_during_dask_sweep(delay, warm_cache):
    """Twenty signal times over the cluster's start and the sweep (two in the quick subset): a
    terminal's Ctrl-C reaches the workers too; one line, no dask warning, no process left."""
    run = Run(*DASK_SWEEP)
    try:
        run.wait_handler()
        time.sleep(delay)
        assert run.proc.poll() is None, f"the sweep ended before the signal: {run.err[-2000:]!r}"
        run.signal_group(signal.SIGINT)
        got, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    _assert_interrupted(got, out, err)
    assert "WARNING" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert len(err.strip().splitlines()) == 1, err[-3000:]
    assert run.group_gone(30), "a dask worker is left running"


def test_dask_workers_log_nothing_on_our_stderr(capfd):
    """The workers write to our stderr; what a worker logs at ERROR (one closed by an interrupt
    while its heartbeat was on the way logged "Failed to communicate with scheduler during
    heartbeat" and a traceback, 1 run in 40 of a SIGINT during the start) is not shown."""
    import logging

    from autobal.runtime.engine.executor import run_pieces

    log = logging.getLogger("distributed.worker").error  # pickled by the logger's name
    assert run_pieces(log, ["a worker's ERROR 1", "a worker's ERROR 2"], "dask", workers=1) == [None, None]
    err = capfd.readouterr().err
    assert "a worker's ERROR" not in err, err


@pytest.mark.slow
def test_terminated_dask_sweep_is_quiet(warm_cache):
    """SIGTERM to the command alone (not its group): it stops the workers itself."""
    run = Run("sweep", "--rpm-from", "5000", "--rpm-to", "20000", "--steps", "4000",
              "--executor", "dask", "--method", "search", "--json")
    try:
        time.sleep(12)  # the cluster is up and the workers are busy
        assert run.proc.poll() is None, run.err[-2000:]
        os.kill(run.proc.pid, signal.SIGTERM)
        got, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    _assert_interrupted(got, out, err, 143, "terminated")
    assert "WARNING" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert len(err.strip().splitlines()) == 1, err[-3000:]
    assert run.group_gone(30), "a dask worker is left running"


# -- item 4: a scheduler address that does not answer -----------------------------------------------------------


@pytest.fixture(scope="module")
def warm_cache():
    """The paper's model generated and compiled in the session's cache (timings exclude the build)."""
    subprocess.run(CLI + ["generate"], capture_output=True, check=True, timeout=600)


@pytest.mark.parametrize("scheme, code, needle", [("http", 2, "not a dask scheduler address"),
                                                  ("tcp", 4, "cannot reach the dask scheduler")])
def test_unreachable_scheduler_fails_at_once_with_one_line(scheme, code, needle, warm_cache):
    address = f"{scheme}://127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    p = subprocess.run(CLI + ["sweep", "--rpm-from", "15000", "--rpm-to", "15100", "--steps", "2",
                              "--executor", "dask", "--scheduler", address, "--json"],
                       capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - t0
    assert p.returncode == code and p.stdout == "", p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert elapsed < 15, f"{elapsed:.1f} s"  # no 20 s wait for a client's finalizer


def test_scheduler_check_refuses_before_any_client(monkeypatch):
    from autobal.runtime.engine import executor
    from autobal.runtime.engine.errors import EnvironmentFailure, SettingError

    t0 = time.monotonic()
    with pytest.raises(EnvironmentFailure, match="cannot reach"):
        executor._check_address(f"tcp://127.0.0.1:{_closed_port()}")
    with pytest.raises(SettingError, match="not a dask scheduler address"):
        executor._check_address("http://127.0.0.1:80")
    with pytest.raises(SettingError, match="not a dask scheduler address"):
        executor._check_address("not an address")
    assert time.monotonic() - t0 < 5


# -- item 15: --scheduler needs --executor dask ----------------------------------------------------------------------


def _verbs_with_scheduler():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(name for name, p in sub.choices.items() if any("--scheduler" in a.option_strings for a in p._actions))


def test_verbs_with_a_scheduler_option_are_known():
    assert {"sweep", "basins"} <= set(_verbs_with_scheduler())


@pytest.mark.parametrize("verb", _verbs_with_scheduler())
@pytest.mark.parametrize("executor", [None, "process", "serial"])
def test_scheduler_without_dask_is_a_usage_error(verb, executor, capsys):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    required = {a.dest: a for a in sub.choices[verb]._actions if a.required}
    argv = [verb]
    for dest, action in required.items():
        argv += [action.option_strings[0], "15000" if "rpm" in dest else "3"]
    argv += ["--scheduler", "tcp://127.0.0.1:8786"]
    if executor:
        argv += ["--executor", executor]
    code = cli.main(argv)
    out, err = capsys.readouterr()
    assert code == 2 and out == "", err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--scheduler needs --executor dask" in lines[0], err


# -- item 32: SIGHUP is handled like SIGTERM --------------------------------------------------------------------


def test_sighup_exits_129_and_removes_the_private_library_copy(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    run = Run("simulate", "--rpm", "15000", "--t-end", "1200", "--events", "0:3", "--json", env=env)
    try:
        end = time.monotonic() + 300
        while not list(tmp.glob("autobal-lib-*")) and time.monotonic() < end and run.proc.poll() is None:
            time.sleep(0.1)  # the library is loaded from its private copy
        assert list(tmp.glob("autobal-lib-*")), run.err[-2000:]
        time.sleep(1.0)  # and the integration runs
        assert run.proc.poll() is None, run.err[-2000:]
        os.kill(run.proc.pid, signal.SIGHUP)
        code, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    _assert_interrupted(code, out, err, 129, "hung up")
    assert not list(tmp.glob("autobal-lib-*"))


def test_sighup_handler_is_installed_and_restored():
    from autobal.runtime.engine import errors

    seen = {}

    def verb(args):
        seen["handler"] = signal.getsignal(signal.SIGHUP)
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(5)  # the handler raises here
        return 0

    before = signal.getsignal(signal.SIGHUP)
    parser = cli.build_parser()
    args = parser.parse_args(["config"])
    args.func = verb
    previous = cli._install_interrupt_handlers()
    try:
        code = cli._main(type("P", (), {"parse_args": lambda self, argv: args})(), [])
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
        errors.interrupted.clear()  # (cli.main clears it on entry; _main does not)
        errors.interrupt_signal.clear()
    assert code == 129
    assert getattr(seen["handler"], "_autobal_stop", False)
    assert signal.getsignal(signal.SIGHUP) is before


def test_a_reachable_scheduler_still_runs_the_pieces():
    from dask.distributed import LocalCluster

    from autobal.runtime.engine.executor import run_pieces

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0") as c:
        assert run_pieces(abs, [-1, -2, 3], "dask", scheduler=c.scheduler_address) == [1, 2, 3]
