"""Shared fixtures: derived models are cached per session (derivation is pure)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from autobal.derive.model import derive
from autobal.derive.structure import Structure
from autobal.runtime.config import defaults


@functools.lru_cache(maxsize=None)
def model_of(**kw):
    return derive(Structure(**kw))


def params(structure: Structure, rpm: float = 15000.0, **changes) -> np.ndarray:
    cfg = defaults().replace(**changes) if changes else defaults()
    return cfg.parameters(rpm, structure.present)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20101)
