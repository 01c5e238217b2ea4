"""The committed sources are the same bytes whatever the CPU: numpy's SIMD dispatch, OpenBLAS's
kernels and thread count, and glibc's libm variants do not reach the emitted code.

Each variant re-emits the committed models (``write.regenerate_committed``, the path of
``autobal generate --committed``) in a subprocess of its own environment, into a temporary
directory; all variants must give the same bytes, and those must be the committed ``generated/``.
The variants run in parallel subprocesses (about 25 s on 2 cores)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from autobal.artifacts import COMMITTED
from autobal.runtime.engine.cache import generated_root

_EMIT = """
import json, sys
from pathlib import Path
try:
    from numpy._core._multiarray_umath import __cpu_features__
except ImportError:  # numpy < 2
    from numpy.core._multiarray_umath import __cpu_features__
from autobal.derive.write import regenerate_committed
for _ in regenerate_committed(Path(sys.argv[1])):
    pass
print(json.dumps(sorted(k for k, v in __cpu_features__.items() if v)))
"""


def _numpy_dispatch_features() -> list[str]:
    """The features of numpy's runtime dispatch that are on for this CPU (numpy 2.4+: X86_V3, X86_V4...;
    before: AVX2, FMA3, AVX512F...): exactly those NPY_DISABLE_CPU_FEATURES accepts here."""
    try:
        from numpy._core import _multiarray_umath as umath
    except ImportError:  # numpy < 2
        from numpy.core import _multiarray_umath as umath
    return [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]


def _variants() -> dict[str, dict[str, str]]:
    out = {
        "default": {},
        "openblas-haswell-1-thread": {"OPENBLAS_CORETYPE": "Haswell", "OPENBLAS_NUM_THREADS": "1"},
        "openblas-prescott-2-threads": {"OPENBLAS_CORETYPE": "Prescott", "OPENBLAS_NUM_THREADS": "2"},
        # glibc's libm (math.exp, and CasADi's folding of constants) without its FMA/AVX2 variants
        "libm-without-fma": {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX2_Usable,-FMA_Usable"},
    }
    disabled = _numpy_dispatch_features()
    if disabled:
        out["numpy-baseline-simd"] = {"NPY_DISABLE_CPU_FEATURES": " ".join(disabled)}
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {f"{st.slug()}/{p.name}": p.read_bytes() for st in COMMITTED for p in sorted((root / st.slug()).iterdir())}


@pytest.fixture(scope="module")
def emissions(tmp_path_factory) -> dict[str, dict[str, bytes]]:
    """variant -> {slug/file: bytes}, every variant emitted in parallel."""
    root = tmp_path_factory.mktemp("cpu-variants")
    variants = _variants()
    procs = {}
    for name, env in variants.items():
        full = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES")}
        full.update(env)
        procs[name] = subprocess.Popen([sys.executable, "-c", _EMIT, str(root / name)], env=full,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, f"{name}: emission failed\n{stderr[-3000:]}"
        features = set(json.loads(stdout.strip().splitlines()[-1]))
        for f in variants[name].get("NPY_DISABLE_CPU_FEATURES", "").split():
            assert f not in features, f"{name}: numpy still dispatches {f}"
        out[name] = _files(root / name)
    return out


def test_variants_emit_the_same_bytes(emissions):
    reference = emissions["default"]
    for name, files in emissions.items():
        assert files.keys() == reference.keys(), name
        differ = sorted(f for f in files if files[f] != reference[f])
        assert not differ, f"{name}: {len(differ)} files differ from the default environment's emission: {differ[:4]}"


def test_variants_emit_the_committed_sources(emissions):
    committed = _files(generated_root())
    for name, files in emissions.items():
        assert files.keys() == committed.keys(), name
        differ = sorted(f for f in files if files[f] != committed[f])
        assert not differ, f"{name}: {len(differ)} files differ from generated/ (stale? run `make generate`): {differ[:4]}"
