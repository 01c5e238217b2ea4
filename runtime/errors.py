"""Exceptions the library raises for the command line to map onto its exit status.

- ``SettingError``: the user's input or setting cannot be used (exit 2): one line naming
  what is wrong and the fix;
- ``EnvironmentFailure``: the machine failed (disk full, compiler crashed, scheduler
  unreachable, an artifact that changed under us): exit 4.
"""

from __future__ import annotations


class SettingError(ValueError):
    """A user's setting (a cache directory, a scheduler address...) that cannot be used: exit 2."""


class EnvironmentFailure(RuntimeError):
    """A failure of the environment rather than of the input: exit 4."""
