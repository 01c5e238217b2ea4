"""autobal: bladed-disk / ball-autobalancer model, derived symbolically and run compiled.

Sub-packages:
- ``autobal.derive``: the sympy side (derivation, emission into CasADi and C); build time only.
- ``autobal.generated``: emitted artifacts (committed sources of the default models).
- ``autobal.runtime``: the numeric side (loader, solvers, command line).
"""

__version__ = "0.1.0"
