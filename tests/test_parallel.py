"""The executor interface: the same pieces give the same numbers on every executor,
including a dask.distributed LocalCluster on this machine."""

from __future__ import annotations

import pytest

import numpy as np

from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.executor import run_pieces
from autobal.runtime.engine.sweep import sweep


def _square(x):
    return x * x


def test_run_pieces_keeps_order_on_every_executor():
    pieces = list(range(7))
    expected = [x * x for x in pieces]
    assert run_pieces(_square, pieces, "serial") == expected
    assert run_pieces(_square, pieces, "process") == expected


def test_sweep_on_a_dask_local_cluster_equals_serial():
    cfg = defaults().replace(blades__missing=[3])
    rpms = list(np.linspace(9000.0, 15000.0, 4))
    serial = sweep(cfg, rpms, "balanced", executor="serial")
    import dask.config

    before = dask.config.get("scheduler", None)
    pooled = sweep(cfg, rpms, "balanced", executor="dask")  # scheduler None: a LocalCluster
    assert pooled == serial
    assert [pt["rpm"] for pt in pooled] == rpms
    assert dask.config.get("scheduler", None) == before  # the user's dask setting is left as it was


@pytest.mark.parametrize("bar_before", [True, False], ids=["tqdm-used-before", "tqdm-first-imported-here"])
def test_the_process_pool_forks_with_no_other_thread(tmp_path, bar_before):
    """tqdm starts a monitor thread with its first bar, even a disabled one; the pool stops it
    before it forks (a fork with threads may deadlock the child; Python 3.12+ warns), so `autobal
    paper` and `autobal sweep` print no "multi-threaded, use of fork()" warning, also when the
    pool's own bar is tqdm's first."""
    import subprocess
    import sys

    before = ("from tqdm import tqdm\n"
              "tqdm(total=1, disable=True).close()\n"
              "assert 'tqdm_monitor' in [t.name for t in threading.enumerate()]\n") if bar_before else \
        "import sys\nassert 'tqdm' not in sys.modules\n"
    code = ("import os, threading, warnings\n" + before +
            "real = os.fork\n"
            "def fork():\n"
            "    assert threading.active_count() == 1, threading.enumerate()\n"
            "    return real()\n"
            "os.fork = fork\n"
            "warnings.simplefilter('error', DeprecationWarning)\n"
            "from autobal.runtime.engine.executor import run_pieces\n"
            "assert run_pieces(abs, [1, -2, 3], 'process', workers=2, progress='x') == [1, 2, 3]\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "multi-threaded" not in p.stderr, p.stderr


def test_the_command_line_runs_blas_on_one_thread_unless_told():
    import os
    import subprocess
    import sys

    code = ("import os, sys\n"
            "from autobal.runtime.cli import main\n"
            "try:\n"
            "    main.main(['--version'])\n"
            "except SystemExit:\n"
            "    pass\n"
            "print('BLAS', os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300).stdout
    assert "BLAS 1" in out, out
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**env, "OPENBLAS_NUM_THREADS": "2"}).stdout
    assert "BLAS 2" in out, out
