"""Every fixed point at a list of speeds (interface ``sweep``): the complete search at each speed,
or continuation across them (``continuation``), the default for every fixed point over a range."""

from __future__ import annotations

from . import analysis
from .config import BRANCHES, EXECUTORS, Config, check_choice, check_rpm
from .continuation import RangeSets, applies, equilibrium_sets
from .errors import BadRequest
from .executor import run_pieces


def _sweep_point(piece) -> dict:
    cfg, rpm, branch = piece
    return analysis.equilibrium_set(cfg, float(rpm), branch)


SWEEP_METHODS = ("continuation", "search")


def sweep(cfg: Config, rpms, branch: str = "all", executor: str = "process", scheduler: str | None = None,
          progress: bool = False, method: str = "continuation") -> list[dict]:
    """``equilibrium`` solution sets at each of ``rpms`` (interface ``sweep``), each with
    ``found_by``: "search" or "continuation".

    ``method`` "search": the complete search at every speed, one independent piece per speed
    through ``executor.run_pieces`` (the numbers are the same serially, on a process pool or on
    dask).  "continuation" (every fixed point, ``branch`` "all", with balls): the complete search
    only at check speeds and the rest read off the continued branches (``continuation``: the same
    set, about 5x faster on 50 speeds); other branches are searched at every speed."""
    return sweep_sets(cfg, rpms, branch, executor, scheduler, progress, method).points


def sweep_sets(cfg: Config, rpms, branch: str = "all", executor: str = "process", scheduler: str | None = None,
               progress: bool = False, method: str = "continuation") -> RangeSets:
    """``sweep``'s ``continuation.RangeSets``: the points, the speeds searched in full and the branches."""
    check_choice(branch, "branch", BRANCHES)
    check_choice(executor, "executor", EXECUTORS)
    check_choice(method, "method", SWEEP_METHODS)
    rpms = [check_rpm(r, "rpms") for r in rpms]
    if not 1 <= len(rpms) <= 100_000:
        raise BadRequest(f"rpms must hold 1 to 100000 speeds, got {len(rpms)}")
    if cfg.structure.n_balls == 0 and branch not in ("all", "none"):
        raise BadRequest(f"branch {branch!r} needs balls; this configuration has none")
    analysis.model_of(cfg.structure)  # generate / compile once, before the workers start
    if method == "continuation" and branch == "all" and applies(cfg, rpms):
        return equilibrium_sets(cfg, rpms, executor, scheduler, progress)
    pieces = [(cfg, float(r), branch) for r in rpms]
    points = run_pieces(_sweep_point, pieces, executor, scheduler, progress="sweep" if progress else None)
    return RangeSets([dict(pt, found_by="search") for pt in points], sorted(set(map(float, rpms))), None)
