"""One executor interface for independent pieces of work (sweep points, map rows, basins).

``run_pieces(fn, pieces, executor=...)`` returns ``[fn(piece) for piece in pieces]`` in
order, whatever runs them:

- ``"serial"``: this process;
- ``"process"`` (default): a local process pool using every core;
- ``"dask"``: a dask.distributed cluster (``scheduler`` address, or a LocalCluster when
  None).  Workers load the model from the artifact cache by its key, so what is shipped
  is the configuration and the piece, never a pickled model.

``fn`` must be a module-level function and the pieces picklable.  A piece's result
depends only on the piece, so the numbers do not depend on the executor.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import signal
import socket
import sys
from concurrent.futures import ProcessPoolExecutor, wait

from .errors import EnvironmentFailure, SettingError, raise_if_interrupted, stop_signals

EXECUTORS = ("serial", "process", "dask")
SCHEDULER_TIMEOUT = "10s"
#: seconds to wait for a TCP connection to a --scheduler before dask is asked to connect (a
#: refused or unroutable address fails at once with one line, not after dask's retries)
CONNECT_TIMEOUT = 3.0
_STOP_SIGNALS = set(stop_signals())
#: the signals a worker leaves to its parent (the parent stops the workers itself)
_PARENT_SIGNALS = _STOP_SIGNALS - {signal.SIGTERM}
#: dask's loggers, quiet (errors only) while our cluster or client runs: an interrupted run's
#: teardown would otherwise print tens of WARNING lines ("worker ... closed", "removing ...")
_DASK_LOGGERS = ("distributed", "tornado", "asyncio", "bokeh")


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


def run_pieces(fn, pieces: list, executor: str = "process", scheduler: str | None = None,
               workers: int | None = None, progress: str | None = None) -> list:
    pieces = list(pieces)
    if progress:
        from tqdm import tqdm
    if executor == "process" and len(pieces) > 1:
        _stop_tqdm_monitor()  # before the bar below (tqdm imported: its first bar would start the thread) and the fork
    bar = None
    if progress:
        bar = tqdm(total=len(pieces), desc=progress, file=sys.stderr, unit="pt",
                   disable=not sys.stderr.isatty())  # a terminal's; a log or a pipe gets one-line messages only
    try:
        if executor == "serial" or len(pieces) <= 1:
            out = []
            for piece in pieces:
                raise_if_interrupted()
                out.append(fn(piece))
                if bar is not None:
                    bar.update()
            return out
        if executor == "process":
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            # SIGINT and SIGTERM are blocked while the workers are forked (all at the first submit):
            # a Ctrl-C then reaches a worker only once it ignores it, and the parent right after.
            held = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
            pool = None
            try:
                try:
                    pool = ProcessPoolExecutor(max_workers=workers or cores(), mp_context=ctx, initializer=_worker_init)
                    futures = [pool.submit(fn, piece) for piece in pieces]
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, held)
                out = []
                for f in futures:  # in order: results do not depend on completion order
                    while not wait([f], timeout=0.25).done:
                        raise_if_interrupted()
                    out.append(f.result())
                    if bar is not None:
                        bar.update()
            except BaseException:  # Ctrl-C, SIGTERM, a failed piece: drop the queue, stop the workers now
                if pool is not None:
                    _abandon(pool)
                raise
            pool.shutdown(wait=True)
            return out
        if executor == "dask":
            return _dask(fn, pieces, scheduler, workers, bar)
        raise ValueError(f"unknown executor {executor!r} (one of {', '.join(EXECUTORS)})")
    finally:
        if bar is not None:
            bar.close()


def _stop_tqdm_monitor() -> None:
    """Stop tqdm's monitor thread and start no other: tqdm starts it with its first bar, even a
    disabled one, and a fork while it runs may deadlock the child (Python 3.12+ warns:
    "multi-threaded, use of fork()").  It only retunes ``miniters`` of bars that update rarely."""
    if "tqdm" not in sys.modules:
        return
    from tqdm import tqdm

    tqdm.monitor_interval = 0
    monitor = tqdm.monitor
    if monitor is not None:
        monitor.exit()  # joins the thread
        tqdm.monitor = None


def _worker_init() -> None:
    """In each pool worker: Ctrl-C is the parent's to handle (it stops the pool), and the worker
    dies with its parent (Linux: PR_SET_PDEATHSIG), so a killed parent leaves no orphans."""
    for sig in _PARENT_SIGNALS:  # SIGINT (and SIGHUP): the parent's
        signal.signal(sig, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by the parent while forking
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def _abandon(pool) -> None:
    """Cancel every queued piece and terminate (and reap) the workers at once."""
    # the pool has no public handle on its workers; take them before shutdown drops its reference
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(5)
        if p.is_alive():  # pragma: no cover - SIGTERM is not ignored in the workers
            p.kill()
            p.join()


def _dask(fn, pieces, scheduler, workers, bar):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SettingError("--executor dask needs dask.distributed, an optional extra: "
                           "pip install 'autobal[dask]' (or use --executor process)") from None

    cluster = client = None
    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_dask())
        if scheduler is None:
            # the workers (spawned processes of the nannies) start with Ctrl-C blocked, as the process
            # pool's: a terminal's Ctrl-C reaches the whole group, and the parent stops the cluster itself.
            # The threads that spawn them inherit the mask; multiprocessing's resource tracker, if it
            # were started by one of them, would unblock SIGINT there, so it is started first.
            from multiprocessing import resource_tracker

            resource_tracker.ensure_running()
            held = signal.pthread_sigmask(signal.SIG_BLOCK, _PARENT_SIGNALS)
            try:
                # the workers' logs (written to our stderr) at CRITICAL: a worker that is closed while its
                # heartbeat is on the way logs an ERROR with a traceback ("Failed to communicate with
                # scheduler during heartbeat"), and a piece's failure reaches us through its future anyway
                cluster = LocalCluster(n_workers=workers or cores(), threads_per_worker=1, processes=True,
                                       dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL)
                stack.callback(_close_quietly, cluster)
                client = _client(Client, cluster)  # not the default scheduler: dask's global setting stays
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
        else:
            _check_address(scheduler)
            client = _client(Client, scheduler, timeout=SCHEDULER_TIMEOUT)
        stack.callback(_close_quietly, client)
        raise_if_interrupted()  # a Ctrl-C held while the cluster started
        env = {k: v for k, v in os.environ.items() if k.startswith("AUTOBAL_")}
        futures = client.map(_with_env, [fn] * len(pieces), pieces, [env] * len(pieces), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out = [None] * len(pieces)
        try:
            for f in as_completed(futures, loop=client.loop):  # our client, not a default one
                out[index[f.key]] = f.result()
                if bar is not None:
                    bar.update()
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel(futures)
            raise
        return out


def _client(Client, address, **kw):
    """``Client(address)``, closed at once if it cannot start: a client that fails in its
    constructor is otherwise closed by its finalizer at exit, which waits (2 x the timeout) and
    prints an "Exception ignored in Client.__del__" traceback."""
    client = Client.__new__(Client)
    try:
        client.__init__(address, set_as_default=False, **kw)
    except BaseException as e:
        _close_quietly(client)
        if isinstance(e, ValueError):  # dask's word for an address it cannot parse
            raise SettingError(f"--scheduler {address!r} is not a dask scheduler address "
                               f"({str(e).splitlines()[0][:200]}); e.g. tcp://host:8786") from None
        if isinstance(e, (OSError, TimeoutError)):
            raise EnvironmentFailure(f"cannot reach the dask scheduler at {address}: "
                                     f"{(str(e).splitlines() or [type(e).__name__])[0][:200]}") from None
        raise
    return client


def _check_address(address: str) -> None:
    """Refuse an address dask cannot use (exit 2) and a TCP scheduler that does not answer (exit 4),
    in at most CONNECT_TIMEOUT seconds, before a client is made."""
    from distributed.comm import parse_address, parse_host_port
    from distributed.comm.registry import backends

    try:
        scheme, loc = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown address scheme {scheme!r} (known schemes: {', '.join(sorted(backends))})")
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(loc)  # as dask: the port is required
    except (ValueError, TypeError) as e:
        raise SettingError(f"--scheduler {address!r} is not a dask scheduler address "
                           f"({str(e).splitlines()[0][:200]}); e.g. tcp://host:8786") from None
    if scheme not in ("tcp", "tls"):
        return
    try:
        socket.create_connection((host.strip("[]"), port), timeout=CONNECT_TIMEOUT).close()
    except OSError as e:
        raise EnvironmentFailure(f"cannot reach the dask scheduler at {address}: "
                                 f"{_one_line_error(e)}") from None


def _one_line_error(e: OSError) -> str:
    text = e.strerror or str(e) or type(e).__name__
    return text.splitlines()[0][:200]


def _close_quietly(obj) -> None:
    """Close a dask client or cluster, whatever state an interrupt left it in (nothing printed)."""
    if obj is None:
        return
    with contextlib.suppress(BaseException):
        if type(obj).__name__ == "Client":
            obj.close(timeout=5)
        else:
            obj.close(timeout=10)


@contextlib.contextmanager
def _quiet_dask():
    """dask's loggers at ERROR, and its warnings (a busy port, an unclosed probe socket) dropped, while
    our cluster or client runs (restored afterwards).  The scheduler's HTTP server takes a free
    local port ("127.0.0.1:0"): the default 8787 may be another cluster's."""
    import warnings

    loggers = [logging.getLogger(name) for name in _DASK_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.getEffectiveLevel(), logging.ERROR))
    try:
        with warnings.catch_warnings():
            for module in ("distributed", "tornado", "dask"):
                warnings.filterwarnings("ignore", module=module)
            warnings.filterwarnings("ignore", category=ResourceWarning)
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _with_env(fn, piece, env):
    """Run ``fn(piece)`` with the submitter's AUTOBAL_* settings (cache directory, compiler)."""
    os.environ.update(env)
    return fn(piece)
