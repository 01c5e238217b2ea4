"""The structures whose emitted sources are committed under ``generated/``.

The paper's default model (8 blades, 3 modes, two balls, exact form) and the blade sets
of its Table 3 scenario (blade 3 lost, then blade 4).  Everything else is generated on
first use into the cache.
"""

from __future__ import annotations

from ..derive.structure import Structure

COMMITTED = (Structure(), Structure(missing=(3,)), Structure(missing=(3, 4)))


def regenerate_committed():
    """Re-emit every committed structure into ``generated/<slug>``; yields (path, changed)."""


    from ..derive import codegen
    from ..derive.model import derive
    from .loader import generated_root

    root = generated_root()
    for st in COMMITTED:
        emission = codegen.emit(derive(st))
        target = root / st.slug()
        old = {p.name: p.read_bytes() for p in target.iterdir()} if target.exists() else {}
        codegen.write(emission, target, replace=True)
        new = {p.name: p.read_bytes() for p in target.iterdir()}
        yield target, old != new
