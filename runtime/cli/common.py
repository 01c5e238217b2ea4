"""What the verbs of the command line share: errors, the parser class, config, JSON, paths.

Imports nothing heavy (no numpy): ``autobal --help`` builds every parser from here.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import re
import sys
from pathlib import Path

from ..engine.results import finite

EXIT_USER, EXIT_NUMERIC, EXIT_ENVIRONMENT = 2, 3, 4


class UserError(Exception):
    """A bad argument: reported in one line, exit status 2."""


class NumericalFailure(Exception):
    """A solve or integration that did not converge; carries the JSON to print."""

    def __init__(self, message: str, payload: dict | None = None):
        super().__init__(message)
        self.payload = payload


#: What argparse takes for a negative number rather than an option: also lists such as
#: ``--ball-angles -90,90`` and exponents (``-1e-3``); no option of ours starts with a digit.
NEGATIVE_VALUE = re.compile(r"^-\.?[0-9][0-9.,:eE+-]*$")


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUE  # argparse's hook (private, stable since 3.2)

    def error(self, message):  # one line, exit 2, no usage dump on stdout
        raise UserError(message)


def read_config(path):
    """The validated ``Config`` of the TOML file ``path`` (None: the paper's rotor); ``ConfigError`` otherwise."""
    from ..engine import config

    return config.from_file(path)


def print_json(obj) -> None:
    sys.stdout.write(json.dumps(finite(obj), indent=1, allow_nan=False) + "\n")


SHOWN_WORD = 240  # an echoed input (a word of a message) longer than this is cut (``shorten``); paths fit
SHOWN_LINE = 2000  # and the whole line


def shorten(word: str, limit: int = SHOWN_WORD) -> str:
    """``word`` cut to ``limit`` characters, its head and tail kept around an ellipsis that says how
    long it was (a 5000-character path or number echoed in an error)."""
    if len(word) <= limit:
        return word
    note = f"…({len(word)} characters)…"
    head = max(1, (limit - len(note)) * 3 // 4)
    tail = max(1, limit - len(note) - head)
    return word[:head] + note + word[-tail:]


def one_line(text) -> str:
    """One printable line: control characters escaped, newlines folded, long inputs cut (``shorten``).

    Every message of the command line goes through here, so an input echoed whole by whichever
    layer refused it (a cache path, a ramp, a case list) is cut once, in one place."""
    words = [shorten("".join(c if c.isprintable() else repr(c)[1:-1] for c in w)) for w in str(text).split()]
    return shorten(" ".join(words), SHOWN_LINE)


MAX_RPM = 1e6  # far beyond any rotor (config.MAX_RPM, the engine's, checked equal in the tests)


class PlausibilityWarning(UserWarning):
    """A value far outside this field's usual ranges (a unit slip?); an error with --strict."""


def warn_implausible(cfg, rpms, strict: bool) -> None:
    """Warn (stderr, exit status unchanged) about ``cfg``'s implausible values and speeds ``rpms``
    (``config.implausible``); with ``strict`` the first is a ``UserError``.  Speeds outside
    [0, MAX_RPM] are left to the verb, whose error they are."""
    import warnings

    from ..engine.config import implausible

    problems = implausible(cfg, [r for r in rpms if 0 <= r <= MAX_RPM])
    if problems and strict:
        raise UserError(f"{problems[0]} (refused under --strict)")
    for text in problems:
        warnings.warn(f"{text}; --strict makes this an error", PlausibilityWarning)


def parse_rpm(value: str, name: str = "--rpm") -> float:
    """A speed option: a number in [0, MAX_RPM] rpm by the engine's rule (``config.check_rpm``)."""
    from ..engine.config import check_rpm, shown

    try:
        v = float(value)
    except ValueError:
        raise UserError(f"{name} must be a number, got {shorten(repr(value))}") from None
    try:
        return check_rpm(v, name)
    except ValueError as e:
        raise UserError(str(e).replace(f"got {shown(v)}", f"got {value}")) from None


#: Errors of writing an output that the user's choice of path causes (exit 2); any other (ENOSPC,
#: EDQUOT, EIO, EFBIG ...) is the machine's (exit 4), as a cache write's is.
PATH_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EEXIST,
                         errno.ENAMETOOLONG, errno.ELOOP, errno.EROFS})


@contextlib.contextmanager
def writing(path, name: str = "--out"):
    """``with writing(out_dir):`` around an output's write: an ``OSError`` becomes one line naming
    ``name`` and ``path``, a ``UserError`` when the path is the cause (``PATH_ERRNOS``), else an
    ``EnvironmentFailure`` (a full disk).  The writers are atomic: nothing is left half-written."""
    from ..engine.errors import EnvironmentFailure

    try:
        yield
    except OSError as e:
        named = e.filename2 or e.filename  # the file refused, unless it is a writer's hidden temporary
        what = f" ({named})" if named and not os.path.basename(str(named)).startswith(".") else ""
        text = f"{name} {path}: {e.strerror or e}{what}"
        if e.errno in PATH_ERRNOS:
            raise UserError(text) from None
        raise EnvironmentFailure(text) from None


def wrote(args, path):
    """``path``, noted as written by this run (``args.outputs``): an interrupt before the run ends
    removes it (``main._discard_outputs``)."""
    outputs = getattr(args, "outputs", None)
    if isinstance(outputs, list):
        outputs.append(path)
    return path


def writable_dir(path: Path, name: str = "--out") -> Path:
    """Check, without creating anything, that ``path`` can become an output directory."""
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if path.exists() and not path.is_dir():
        raise UserError(f"{name} {path} exists and is not a directory")
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise UserError(f"{name} {path}: cannot create a directory under {probe}")
    return path
