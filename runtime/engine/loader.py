"""Load a model: verified sources, a verified library, then the typed ``CompiledModel``.

``load_model(structure)`` is the one entry: it takes the sources from ``generated/`` or
the cache (generating them on a miss, the only path that imports sympy), the library
from the cache (building it on a miss), and opens them; an artifact that changes or
will not load after it was checked is regenerated once, and one that vanishes (a
concurrent ``autobal cache clean``) is rebuilt up to ``cache.VANISHED_RETRIES`` times.
"""

from __future__ import annotations

from .errors import SettingError
from ...structure import Structure
from .cache import VANISHED_RETRIES, ArtifactCorrupt, ArtifactVanished, LoadReport, remove_artifact, vanished, \
    warn_artifact, ensure_binary, ensure_sources, generated_root
from .compiled import CompiledModel


def load_model(structure: Structure, bake: dict | None = None, backend: str = "compiled") -> CompiledModel:
    """The compiled model of ``structure`` (a ``compiled.CompiledModel``), from the cache or built.

    ``backend``: "compiled" (the default; falls back to the VM without a compiler) or
    "casadi-vm" (the serialized functions in CasADi's virtual machine).
    """
    report = LoadReport()
    src = bin_dir = None
    corrupt = 0
    for attempt in range(VANISHED_RETRIES):
        try:
            src = ensure_sources(structure, bake, report)
            bin_dir = ensure_binary(src, report.source_key, structure.slug(), report) if backend == "compiled" else None
            report.backend = "compiled" if bin_dir is not None else "casadi-vm"
            return CompiledModel.open(structure, src, bin_dir, report)
        except ArtifactVanished:
            continue  # built, then removed at once by a concurrent clean: build again
        except (CompiledModel.Corrupt, ArtifactCorrupt) as e:  # changed since it was checked, vanished, or will not load
            cause = e.__context__
            while cause is not None:  # an unsafe cache found while opening is the setting it is, not a corrupt file
                if isinstance(cause, SettingError):
                    raise cause from None
                cause = cause.__context__
            if not vanished(str(e)):
                corrupt += 1
                if corrupt > 1:
                    raise CompiledModel.Corrupt(str(e)) from None
            warn_artifact(report, f"artifact {src} unusable ({e}); regenerating")
            if src is not None and src != generated_root() / structure.slug():
                remove_artifact(src)
            if bin_dir is not None:
                remove_artifact(bin_dir)
            src = bin_dir = None
    raise CompiledModel.Corrupt(f"the cache entries of {structure.slug()} kept vanishing while they were loaded "
                                f"({VANISHED_RETRIES} times; is an `autobal cache clean` running?); fix: run again")
