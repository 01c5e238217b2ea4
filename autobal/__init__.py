"""autobal: bladed-disk / ball-autobalancer model, derived symbolically and run compiled.

Sub-packages:
- ``autobal.derive``: the sympy side (derivation, emission into CasADi and C); build time only.
- ``autobal.generated``: emitted artifacts (committed sources of the default models).
- ``autobal.runtime``: the numeric side (loader, solvers, command line).

In the repository this folder holds only this file; pyproject.toml maps the sub-packages
onto the top-level folders ``derive/``, ``generated/`` and ``runtime/``.  When Python is
started in the repository root, this folder is found first on ``sys.path`` (before an
installed copy), so the same mapping is made here: the sub-packages are looked up in the
repository root as well.  An installed copy has its sub-packages beside this file and is
left alone.
"""

import os as _os

__version__ = "0.1.0"

_here = _os.path.dirname(_os.path.abspath(__file__))
_root = _os.path.dirname(_here)
if not _os.path.isdir(_os.path.join(_here, "runtime")) and all(
        _os.path.isfile(_os.path.join(_root, d, "__init__.py")) for d in ("derive", "generated", "runtime")):
    __path__.append(_root)  # noqa: F821 - a package's __path__
