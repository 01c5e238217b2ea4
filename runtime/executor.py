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

import multiprocessing as mp
import os
import sys
from concurrent.futures import ProcessPoolExecutor

EXECUTORS = ("serial", "process", "dask")


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


def run_pieces(fn, pieces: list, executor: str = "process", scheduler: str | None = None,
               workers: int | None = None, progress: str | None = None) -> list:
    pieces = list(pieces)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(pieces), desc=progress, file=sys.stderr, unit="pt")
    try:
        if executor == "serial" or len(pieces) <= 1:
            out = []
            for piece in pieces:
                out.append(fn(piece))
                if bar:
                    bar.update()
            return out
        if executor == "process":
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            with ProcessPoolExecutor(max_workers=workers or cores(), mp_context=ctx) as pool:
                futures = [pool.submit(fn, piece) for piece in pieces]
                out = []
                for f in futures:  # in order: results do not depend on completion order
                    out.append(f.result())
                    if bar:
                        bar.update()
                return out
        if executor == "dask":
            return _dask(fn, pieces, scheduler, workers, bar)
        raise ValueError(f"unknown executor {executor!r} (one of {', '.join(EXECUTORS)})")
    finally:
        if bar:
            bar.close()


def _dask(fn, pieces, scheduler, workers, bar):
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or cores(), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as e:
            raise ValueError(f"cannot reach the dask scheduler at {scheduler}: {e}") from None
    try:
        env = {k: v for k, v in os.environ.items() if k.startswith("AUTOBAL_")}
        futures = client.map(_with_env, [fn] * len(pieces), pieces, [env] * len(pieces), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out = [None] * len(pieces)
        for f in as_completed(futures):
            out[index[f.key]] = f.result()
            if bar:
                bar.update()
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _with_env(fn, piece, env):
    """Run ``fn(piece)`` with the submitter's AUTOBAL_* settings (cache directory, compiler)."""
    os.environ.update(env)
    return fn(piece)
