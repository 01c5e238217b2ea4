"""Equilibria and stability over a speed range, one independent piece per speed.

Each speed is solved from the branch seeds of ``equilibrium`` (analytic, so a point
does not depend on its neighbours) and the pieces go through ``executor.run_pieces``:
the numbers are the same serially, on a process pool or on dask.
"""

from __future__ import annotations

from . import analysis
from .config import Config
from .executor import run_pieces


def _point(piece) -> dict:
    cfg, rpm, branch = piece
    return analysis.equilibrium_set(cfg, float(rpm), branch)


def sweep(cfg: Config, rpms, branch: str = "all", executor: str = "process", scheduler: str | None = None,
          progress: bool = False) -> list[dict]:
    """``equilibrium`` solution sets at each of ``rpms`` (interface ``sweep``)."""
    if cfg.structure.n_balls == 0 and branch not in ("all", "none"):
        raise analysis.BadRequest(f"branch {branch!r} needs balls; this configuration has none")
    analysis.model_of(cfg.structure)  # generate / compile once, before the workers start
    pieces = [(cfg, float(r), branch) for r in rpms]
    return run_pieces(_point, pieces, executor, scheduler, progress="sweep" if progress else None)
