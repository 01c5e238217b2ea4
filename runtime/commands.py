"""Analysis commands of the command line (equilibrium, modes, simulate, sweep, min-damping, paper)."""

from __future__ import annotations


def add_commands(sub) -> None:
    """Register the analysis sub-commands (filled in as the runtime grows)."""
