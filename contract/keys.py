"""Content keys of the artifacts.  No sympy here: the runtime uses this module to decide,
without deriving anything, whether an artifact is current.

Two keys (issue: code generation):
- the *source key* of the emitted sources (``.casadi``, C, header, build file): the
  emission code whole (every module and template of ``derive/`` outside ``derive/check/``,
  and this contract's modules), the structure, the bake values, and the sympy,
  casadi and mpmath versions (no numpy or scipy result reaches the emitted code: its
  constants are computed in mpmath and rounded once, ``derive/modes.py``);
- the *binary key* of a compiled library: the source key plus the compiler, its
  version, the flags and the platform.  A committed source never changes because of a
  different gcc.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import platform
import shutil
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

from .artifacts import ARTIFACT_FORMAT

CONTRACT_DIR = Path(__file__).resolve().parent


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _emission_files() -> list[tuple[str, Path]]:
    """(name, path) of every file the emitted sources depend on: all of ``derive/`` (its
    modules and templates) except the paper checks in ``derive/check/``, and every module
    of this contract package except ``__init__.py`` (the version and the lazy entry point)."""
    derive_spec = importlib.util.find_spec("autobal.derive")  # found, not imported: no sympy
    roots = {"derive": Path(derive_spec.submodule_search_locations[0]), "contract": CONTRACT_DIR}
    files = []
    for label, root in roots.items():
        for path in sorted(root.rglob("*")):
            rel = path.relative_to(root)
            if not path.is_file() or path.suffix not in (".py", ".j2") or "__pycache__" in rel.parts:
                continue
            if (label == "derive" and rel.parts[0] == "check") or (label == "contract" and rel.name == "__init__.py"):
                continue
            files.append((f"{label}/{rel.as_posix()}", path))
    return files


@lru_cache(maxsize=None)
def derivation_digest() -> str:
    """sha256 over the emission's source files (name and bytes), sorted by name."""
    h = hashlib.sha256()
    for name, path in sorted(_emission_files()):
        h.update(name.encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:  # pragma: no cover - the project depends on both
        return "absent"


def canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def source_inputs(structure_key: dict, bake: dict | None = None) -> dict:
    """What the emitted sources depend on."""
    return {
        "format": ARTIFACT_FORMAT,
        "structure": structure_key,
        "derivation_sha256": derivation_digest(),
        "bake": None if bake is None else {k: float(v) for k, v in sorted(bake.items())},
        "sympy": _version("sympy"),
        "casadi": _version("casadi"),
        "mpmath": _version("mpmath"),  # the mode shapes' constants (derive/modes.py)
    }


def key_of(inputs: dict) -> str:
    return sha256_bytes(canonical(inputs).encode())


@lru_cache(maxsize=None)
def compiler_identity(cc: str) -> str | None:
    """The first line of ``cc --version``, or None without a working compiler."""
    exe = shutil.which(cc)
    if exe is None:
        return None
    try:
        out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.splitlines()[0].strip() if out.stdout else None


def binary_inputs(source_key: str, cc: str, flags: list[str], c_sha256: str) -> dict:
    """What a compiled library depends on: ``c_sha256`` is the hash of the exact C compiled."""
    return {
        "source_key": source_key,
        "c_sha256": c_sha256,
        "compiler": cc,
        "compiler_version": compiler_identity(cc),
        "flags": list(flags),
        "platform": [platform.system(), platform.machine()],
    }




def source_key(structure, bake: dict | None = None) -> str:
    """The source key of ``structure``'s emitted sources (a ``Structure``; ``bake``: values fixed at emission)."""
    return key_of(source_inputs(structure.key(), bake))
