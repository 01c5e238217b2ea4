"""The build stage: the emitted C compiled into a shared library (no sympy).

The library goes into its own directory, published atomically with a manifest that
holds its binary key (``keys.binary_inputs``: the source key, the hash of the exact C
compiled, the compiler, its version, the flags and the platform).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ... import files as fileio
from ... import keys
from ...artifacts import BINARY_KIND, C_SOURCE, CC, CFLAGS, LIBRARY, MANIFEST
from .errors import stop_signals


class BuildError(RuntimeError):
    """The C compiler failed (message holds its stderr); ``crashed`` when it died of a signal
    or could not write its output (an environment failure, not a compile error)."""

    def __init__(self, message: str, crashed: bool = False):
        super().__init__(message)
        self.crashed = crashed


#: Options of the compiler's process, not of its output (so outside the binary key): ``-pipe`` passes the
#: assembly from cc1 to as through a pipe, so no ``ccXXXX.s`` is ever written to a temporary directory.
PROCESS_FLAGS = ("-pipe",)
KILL_GRACE = 2.0  # seconds between the SIGTERM and the SIGKILL of an interrupted compiler's process group


PROGRESS_DELAY = 2.0  # s: a step's progress bar appears only once the step has run this long


class timed_progress:
    """``with timed_progress(desc, estimate_s):`` around one long step that reports no progress of
    its own (the derivation, the compiler): a tqdm bar on stderr that follows the elapsed time
    against ``estimate_s``, shown once the step has run ``PROGRESS_DELAY`` seconds, when ``enabled``
    (default: when stderr is a terminal).  It never claims the end before the step ends; a step that
    outruns its estimate pushes the total out."""

    def __init__(self, desc: str, estimate_s: float, enabled: bool | None = None):
        self.desc, self.estimate = desc, max(1.0, float(estimate_s))
        self.enabled = sys.stderr.isatty() if enabled is None else bool(enabled)
        self.bar = self._thread = None
        self._stop = threading.Event()

    def __enter__(self):
        if not self.enabled:
            return self
        from tqdm import tqdm

        self.bar = tqdm(total=round(self.estimate), desc=self.desc, unit="s", file=sys.stderr, delay=PROGRESS_DELAY,
                        leave=False, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed} of about {total:.0f} s")
        self._thread = threading.Thread(target=self._tick, name="autobal-progress", daemon=True)
        self._thread.start()
        return self

    def _tick(self):
        start = time.monotonic()
        while not self._stop.wait(0.5):
            elapsed = time.monotonic() - start
            if elapsed > 0.95 * self.bar.total:
                self.bar.total = round(elapsed / 0.95 + 1)
            self.bar.update(elapsed - self.bar.n)  # tqdm shows nothing before ``delay`` has passed

    def __exit__(self, *exc):
        if self.bar is not None:
            self._stop.set()
            self._thread.join()
            self.bar.close()
        return False


#: Seconds to compile a model's C per megabyte, the estimate of the compile's bar: gcc 12 -O2 took 13.0,
#: 13.5 and 13.2 CPU s per MB for 1.0, 2.2 and 20.1 MB (32, 64 and 256 blades; ``cache.first_use_seconds``).
COMPILE_S_PER_MB = 14.0


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - a member we may not signal: it exists
        return True
    return True


def _kill_group(proc: subprocess.Popen, grace: float | None = None) -> None:
    """End the compiler's process group (the driver, cc1, as, ld): SIGTERM, then SIGKILL after
    ``grace`` seconds (``KILL_GRACE``), and wait until the driver is reaped and no member is left."""
    grace = KILL_GRACE if grace is None else grace
    pgid = proc.pid  # its own session: the group's id is the driver's pid
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 10.0)):
        if proc.returncode is not None and not _group_alive(pgid):
            return
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            pass
        end = time.monotonic() + wait
        while time.monotonic() < end:
            proc.poll()  # reaps the driver: its pid stays the group's id while any member lives
            if proc.returncode is not None and not _group_alive(pgid):
                return
            time.sleep(0.02)
    proc.wait()


def run_compiler(cmd: list[str], tmpdir: Path, desc: str = "compile", estimate_s: float = 10.0,
                 progress: bool | None = None) -> subprocess.CompletedProcess:
    """Run the compiler command ``cmd`` (an argument list, no shell) with its temporary files in
    ``tmpdir`` (the private staging directory, removed anyway) and its output captured; with
    ``progress`` (default: stderr is a terminal) a ``timed_progress`` bar against ``estimate_s``.

    The compiler runs in its own session, so a terminal's Ctrl-C or hang-up no longer reaches it; in
    exchange, any exception while it runs (KeyboardInterrupt, ``errors.Terminated``, ``HungUp``) kills
    its whole process group and waits for it before propagating: no cc1 runs on, no temporary file
    is left behind (killing the driver alone, as ``subprocess.run`` does, orphans cc1)."""
    env = {**os.environ, "TMPDIR": str(tmpdir)}
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    try:
        with timed_progress(desc, estimate_s, progress):
            out, err = proc.communicate()
    except BaseException:
        main = threading.current_thread() is threading.main_thread() and hasattr(signal, "pthread_sigmask")
        held = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals()) if main else None
        try:  # a second Ctrl-C does not cut the cleanup short: it is delivered after it
            _kill_group(proc)
            for stream in (proc.stdout, proc.stderr):
                stream.close()
        finally:
            if held is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def key_flags(flags, libs) -> list[str]:
    """The flags that enter a binary key: the compiler flags, and the libraries linked beyond libm (a
    model library's key, which links libm alone, is what it was before libraries were named)."""
    return [*flags, *libs] if tuple(libs) != ("-lm",) else list(flags)


def build(source_dir: Path | None, out_dir: Path, source_key: str, cc: str = CC, flags=None,
          c_source: bytes | None = None, library: str = LIBRARY, libs=("-lm",), source_name: str = C_SOURCE,
          progress: bool | None = None) -> Path:
    """Compile ``source_dir``'s C (or the bytes ``c_source``, already verified by the caller)
    into ``out_dir/<library>``, atomically, linked with ``libs``; ``source_name`` is the C file's name
    there (what the compiler's messages call it).  ``progress``: a bar on stderr while a long compile
    runs (default: when stderr is a terminal; see ``timed_progress``).

    The C is copied into the private staging directory and compiled from there, so the
    library is built from exactly the bytes whose hash enters its binary key.
    Returns ``out_dir``.  Raises ``BuildError`` when the compiler fails.
    """
    flags = list(CFLAGS if flags is None else flags)
    out_dir = Path(out_dir)
    c_bytes = fileio.read_regular(Path(source_dir) / C_SOURCE) if c_source is None else bytes(c_source)
    with fileio.staging_directory(out_dir) as tmp:
        lib, c_copy = tmp / library, tmp / source_name
        c_copy.write_bytes(c_bytes)
        cmd = [cc, *PROCESS_FLAGS, *flags, "-shared", "-o", str(lib), str(c_copy), *libs]
        proc = run_compiler(cmd, tmp, f"compile {out_dir.name[:48]}", COMPILE_S_PER_MB * len(c_bytes) / 1e6, progress)
        c_copy.unlink()
        if proc.returncode != 0:
            crashed = proc.returncode < 0 or "No space left on device" in proc.stderr
            raise BuildError(f"{cc} failed ({proc.returncode}): {proc.stderr.strip()[:2000]}", crashed)
        inputs = keys.binary_inputs(source_key, cc, key_flags(flags, libs), keys.sha256_bytes(c_bytes))
        manifest = {"kind": BINARY_KIND, "binary_key": keys.key_of(inputs), "inputs": inputs,
                    "files": {library: fileio.sha256_file(lib)}}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        os.chmod(tmp, 0o755)
        return fileio.publish_directory(tmp, out_dir)
