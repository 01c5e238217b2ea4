"""Shared fixtures: derived models are cached per session (derivation is pure).

The artifact cache of the whole session (and of the command-line subprocesses it
starts) is a fresh temporary directory, so the tests never see a user's cache.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import signal
import tempfile

_CACHE = tempfile.mkdtemp(prefix="autobal-test-cache-")
os.environ["AUTOBAL_CACHE_DIR"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)

# A suite started in the background (nohup, `cmd &` in a shell without job control) inherits SIGINT,
# SIGQUIT and SIGHUP ignored, and so would every command line it starts, which then rightly keeps them
# ignored: the interrupt tests signal those commands, so the suite starts them with the defaults.
for _sig in (signal.SIGINT, signal.SIGQUIT, signal.SIGHUP):
    if signal.getsignal(_sig) == signal.SIG_IGN:
        signal.signal(_sig, signal.default_int_handler if _sig == signal.SIGINT else signal.SIG_DFL)

import numpy as np
import pytest

from autobal.derive.lagrange import derive
from autobal.structure import Structure
from autobal.runtime.engine.config import defaults


@functools.lru_cache(maxsize=None)
def model_of(**kw):
    return derive(Structure(**kw))


def params(structure: Structure, rpm: float = 15000.0, **changes) -> np.ndarray:
    cfg = defaults().replace(**changes) if changes else defaults()
    return cfg.parameters(rpm, structure.present)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20101)


@functools.lru_cache(maxsize=None)
def loaded(**kw):
    """The runtime model of Structure(**kw), compiled into the session cache."""
    from autobal.runtime.engine.loader import load_model

    return load_model(Structure(**kw))
