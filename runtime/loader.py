"""Find, check and load a model's artifacts; regenerate or rebuild them when they are
missing, stale or corrupt.

Where artifacts come from, in order:
1. ``generated/<slug>/`` (committed sources of the default models), if its manifest's
   source key is the expected one and every file's checksum matches;
2. ``<cache>/src/<slug>-<key>/``, the same check;
3. otherwise the model is derived and emitted (this is the only path that imports
   sympy) and written to the cache.

The compiled library lives in ``<cache>/bin/<slug>-<binary key>/`` and is checked the
same way.  Without a C compiler the serialized CasADi functions run in CasADi's virtual
machine instead, with one warning.  Nothing is loaded except through a manifest from
one of these directories; ``.casadi`` files are CasADi's own text serialization (no
pickle).  The cache root is ``$AUTOBAL_CACHE_DIR``, else ``~/.cache/autobal``.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from ..derive import keys
from ..derive.structure import Structure

C_SOURCE, C_HEADER, LIBRARY, MANIFEST = "autobal_model.c", "autobal_model.h", "libautobal_model.so", "manifest.json"
PARAMETERS = "parameters.json"
CC = os.environ.get("AUTOBAL_CC", "gcc")
CFLAGS = ["-O2", "-fPIC"]


class ArtifactWarning(UserWarning):
    """An artifact was stale, corrupt or could not be compiled (the run goes on)."""


def cache_root() -> Path:
    env = os.environ.get("AUTOBAL_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "autobal"


def generated_root() -> Path:
    from .. import generated

    return Path(generated.__file__).resolve().parent


@dataclass
class LoadReport:
    """Where the artifacts came from and what had to be done."""

    source_dir: Path | None = None
    binary_dir: Path | None = None
    source_key: str = ""
    binary_key: str | None = None
    sources_reused: bool = False
    binary_reused: bool = False
    backend: str = "compiled"  # or "casadi-vm"
    notes: list[str] = field(default_factory=list)


def check_manifest(directory: Path, kind: str, key_field: str, expected_key: str) -> str | None:
    """None if ``directory`` holds a valid artifact of ``expected_key``, else the reason."""
    mpath = directory / MANIFEST
    if not mpath.is_file():
        return "no manifest"
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, ValueError) as e:
        return f"unreadable manifest ({e})"
    if not isinstance(manifest, dict) or manifest.get("kind") != kind:
        return "foreign manifest"
    if manifest.get(key_field) != expected_key:
        return f"stale ({key_field} {str(manifest.get(key_field))[:12]} != {expected_key[:12]})"
    files = manifest.get("files")
    if not isinstance(files, dict) or not files:
        return "manifest lists no files"
    for name, digest in files.items():
        path = directory / name
        if Path(name).name != name or not path.is_file():
            return f"missing file {name}"
        if keys.sha256_file(path) != digest:
            return f"checksum mismatch in {name}"
    return None


def expected_source_key(structure: Structure, bake: dict | None = None) -> str:
    return keys.key_of(keys.source_inputs(structure.key(), bake))


def _emit_into(structure: Structure, directory: Path, bake: dict | None, replace: bool = False) -> Path:
    from ..derive import codegen  # sympy enters here, on a cache miss only
    from ..derive.model import derive

    return codegen.write(codegen.emit(derive(structure), bake), directory, replace=replace)


def ensure_sources(structure: Structure, bake: dict | None = None, report: LoadReport | None = None) -> Path:
    """The directory of valid emitted sources for ``structure`` (generating if needed)."""
    report = report or LoadReport()
    key = expected_source_key(structure, bake)
    report.source_key = key
    candidates = []
    if bake is None:
        candidates.append(generated_root() / structure.slug())
    cached = cache_root() / "src" / f"{structure.slug()}-{key[:16]}"
    candidates.append(cached)
    for d in candidates:
        if not d.exists():
            continue
        why = check_manifest(d, "autobal-sources", "source_key", key)
        if why is None:
            report.source_dir, report.sources_reused = d, True
            return d
        if d == cached or "stale" not in why:
            _warn(report, f"artifact {d} rejected: {why}; regenerating")
        if d == cached:
            shutil.rmtree(d, ignore_errors=True)
    report.source_dir = _emit_into(structure, cached, bake)
    report.sources_reused = False
    return report.source_dir


def ensure_binary(source_dir: Path, source_key: str, slug: str, report: LoadReport | None = None) -> Path | None:
    """The directory of a valid compiled library for these sources, or None without a compiler."""
    report = report or LoadReport()
    if keys.compiler_identity(CC) is None:
        _warn(report, f"no C compiler ({CC!r}): running the model in CasADi's virtual machine (slower)")
        return None
    inputs = keys.binary_inputs(source_key, CC, CFLAGS)
    bkey = keys.key_of(inputs)
    report.binary_key = bkey
    out = cache_root() / "bin" / f"{slug}-{bkey[:16]}"
    if out.exists():
        why = check_manifest(out, "autobal-binary", "binary_key", bkey)
        if why is None:
            report.binary_dir, report.binary_reused = out, True
            return out
        _warn(report, f"compiled library {out} rejected: {why}; rebuilding")
        shutil.rmtree(out, ignore_errors=True)
    from ..derive import codegen

    try:
        report.binary_dir = codegen.build(source_dir, out, source_key, CC, CFLAGS)
    except codegen.BuildError as e:
        _warn(report, f"compilation failed, using CasADi's virtual machine: {str(e).splitlines()[0]}")
        return None
    report.binary_reused = False
    return report.binary_dir


def _warn(report: LoadReport, text: str) -> None:
    report.notes.append(text)
    warnings.warn(text, ArtifactWarning, stacklevel=3)


def load(structure: Structure, bake: dict | None = None, backend: str = "compiled"):
    """The runtime model of ``structure``: ``runtime.model.RuntimeModel``.

    ``backend``: "compiled" (the default; falls back to the VM without a compiler) or
    "casadi-vm" (the serialized functions in CasADi's virtual machine).
    """
    from .model import RuntimeModel

    report = LoadReport()
    src = ensure_sources(structure, bake, report)
    bin_dir = ensure_binary(src, report.source_key, structure.slug(), report) if backend == "compiled" else None
    report.backend = "compiled" if bin_dir is not None else "casadi-vm"
    for attempt in range(2):
        try:
            return RuntimeModel.open(structure, src, bin_dir, report)
        except RuntimeModel.Corrupt as e:  # a .casadi file that passed the checksum but will not load
            if attempt:
                raise
            _warn(report, f"artifact {src} unusable ({e}); regenerating")
            shutil.rmtree(src, ignore_errors=True)
            src = ensure_sources(structure, bake, report)
