"""The build stage: the emitted C compiled into a shared library (no sympy).

The library goes into its own directory, published atomically with a manifest that
holds its binary key (``keys.binary_inputs``: the source key, the hash of the exact C
compiled, the compiler, its version, the flags and the platform).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from ... import files as fileio
from ... import keys
from ...artifacts import BINARY_KIND, C_SOURCE, CC, CFLAGS, LIBRARY, MANIFEST


class BuildError(RuntimeError):
    """The C compiler failed (message holds its stderr); ``crashed`` when it died of a signal
    or could not write its output (an environment failure, not a compile error)."""

    def __init__(self, message: str, crashed: bool = False):
        super().__init__(message)
        self.crashed = crashed


def key_flags(flags, libs) -> list[str]:
    """The flags that enter a binary key: the compiler flags, and the libraries linked beyond libm (a
    model library's key, which links libm alone, is what it was before libraries were named)."""
    return [*flags, *libs] if tuple(libs) != ("-lm",) else list(flags)


def build(source_dir: Path | None, out_dir: Path, source_key: str, cc: str = CC, flags=None,
          c_source: bytes | None = None, library: str = LIBRARY, libs=("-lm",), source_name: str = C_SOURCE) -> Path:
    """Compile ``source_dir``'s C (or the bytes ``c_source``, already verified by the caller)
    into ``out_dir/<library>``, atomically, linked with ``libs``; ``source_name`` is the C file's name
    there (what the compiler's messages call it).

    The C is copied into the private staging directory and compiled from there, so the
    library is built from exactly the bytes whose hash enters its binary key.
    Returns ``out_dir``.  Raises ``BuildError`` when the compiler fails.
    """
    flags = list(CFLAGS if flags is None else flags)
    out_dir = Path(out_dir)
    c_bytes = fileio.read_regular(Path(source_dir) / C_SOURCE) if c_source is None else bytes(c_source)
    with fileio.staging_directory(out_dir) as tmp:
        lib, c_copy = tmp / library, tmp / source_name
        c_copy.write_bytes(c_bytes)
        cmd = [cc, *flags, "-shared", "-o", str(lib), str(c_copy), *libs]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        c_copy.unlink()
        if proc.returncode != 0:
            crashed = proc.returncode < 0 or "No space left on device" in proc.stderr
            raise BuildError(f"{cc} failed ({proc.returncode}): {proc.stderr.strip()[:2000]}", crashed)
        inputs = keys.binary_inputs(source_key, cc, key_flags(flags, libs), keys.sha256_bytes(c_bytes))
        manifest = {"kind": BINARY_KIND, "binary_key": keys.key_of(inputs), "inputs": inputs,
                    "files": {library: fileio.sha256_file(lib)}}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        os.chmod(tmp, 0o755)
        return fileio.publish_directory(tmp, out_dir)
