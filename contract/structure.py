"""The structure of a model: what needs a new derivation when it changes.

Numeric values (speed, lengths, masses, damping, a partial length loss ...) are
parameters of the generated functions and never part of the structure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

FORMS = ("exact", "paper")
#: Clamped-free modes per blade the derivation supports (``derive/modes.py`` has their roots).
MAX_MODES = 5


class StructureError(ValueError):
    """A structure that makes no sense (one line, names the offending field)."""


@dataclass(frozen=True)
class Structure:
    """Blade count, modes per blade, lost blades, ball count and form.

    Blade n (1-based) sits at psi_n = (n - 1) 2 pi / n_blades (the azimuth itself is
    a parameter, so any other pattern needs no new derivation either).
    """

    n_blades: int = 8
    n_modes: int = 3
    missing: tuple[int, ...] = ()
    n_balls: int = 2
    form: str = "exact"
    present: tuple[int, ...] = field(init=False)

    def __post_init__(self):
        for name in ("n_blades", "n_modes", "n_balls"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise StructureError(f"{name} must be an integer, got {value!r}")
        if self.n_blades < 1:
            raise StructureError(f"n_blades must be >= 1, got {self.n_blades}")
        if not 1 <= self.n_modes <= MAX_MODES:
            raise StructureError(f"n_modes must lie in 1..{MAX_MODES}, got {self.n_modes}")
        if self.n_balls < 0:
            raise StructureError(f"n_balls must be >= 0, got {self.n_balls}")
        if self.form not in FORMS:
            raise StructureError(f"form must be one of {', '.join(FORMS)}, got {self.form!r}")
        missing = tuple(self.missing)
        for b in missing:
            if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= self.n_blades:
                raise StructureError(f"missing blade {b!r} outside 1..{self.n_blades}")
        if len(set(missing)) != len(missing):
            raise StructureError(f"missing blades given twice: {list(missing)}")
        present = tuple(b for b in range(1, self.n_blades + 1) if b not in missing)
        if not present:
            raise StructureError("no blades: every blade is missing")
        object.__setattr__(self, "missing", tuple(sorted(missing)))
        object.__setattr__(self, "present", present)

    @property
    def n_dof(self) -> int:
        """3 + N_m * (present blades) + N_ball (Eq. 10b, with the lost blades removed)."""
        return 3 + self.n_modes * len(self.present) + self.n_balls

    @property
    def component_sizes(self) -> tuple[int, ...]:
        """Coordinates of the hub (3), of each present blade (n_modes) and of each ball (1), in the
        state order: the blocks of the mass matrix's arrow (each component couples to the hub only)."""
        return (3,) + (self.n_modes,) * len(self.present) + (1,) * self.n_balls

    def without(self, *blades: int) -> "Structure":
        """The structure after losing ``blades`` (each must be present)."""
        for b in blades:
            if b not in self.present:
                raise StructureError(f"blade {b} is not present (present: {list(self.present)})")
        return Structure(self.n_blades, self.n_modes, self.missing + tuple(blades), self.n_balls, self.form)

    def key(self) -> dict:
        """A JSON-able description, the structure part of an artifact's source key."""
        return {
            "n_blades": self.n_blades,
            "n_modes": self.n_modes,
            "missing": list(self.missing),
            "n_balls": self.n_balls,
            "form": self.form,
        }

    def slug(self) -> str:
        """A readable directory name, e.g. ``b8m3-x3-k2-exact``."""
        lost = "-x" + "_".join(map(str, self.missing)) if self.missing else ""
        return f"b{self.n_blades}m{self.n_modes}{lost}-k{self.n_balls}-{self.form}"
