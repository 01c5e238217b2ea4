"""Sympy symbols of the model, named after the paper's symbols.

Conventions (used by every stage, and by the generated code's parameter table):

- Coordinates, in the order of Eq. (10b): ``v_h, w_h`` (hub centre in the rotating
  frame h, m), ``phi`` (elastic twist phi-hat, rad), the blade modal coordinates
  ``eta_<blade>_<mode>`` (m, blade-number order, then mode order) and the ball angles
  ``phi_b<k>`` (rad, measured from h2).
- Rates carry the suffix ``_d``, accelerations ``_dd``.
- Parameters are SI.  Per-blade parameters carry the blade number: ``psi_3`` (azimuth,
  rad), ``L_3`` (length, m), ``m_3`` (mass per length, kg/m), ``EI_3`` (N m^2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

#: Global (not per-blade) parameters, in parameter-vector order, with units.
GLOBAL_PARAMETERS: tuple[tuple[str, str, str], ...] = (
    ("Omega", "rad/s", "shaft speed"),
    ("R_h", "m", "hub radius"),
    ("m_h", "kg", "hub mass"),
    ("J_h", "kg m^2", "hub polar inertia about its centre of mass"),
    ("e_cc", "m", "hub centre-of-mass offset along h2"),
    ("k_s", "N/m", "bearing support stiffness"),
    ("c_s", "kg/s", "bearing support damping (absolute hub velocity)"),
    ("k_t", "N m", "shaft torsional stiffness"),
    ("c_t", "N m s", "shaft torsional damping (twist rate)"),
    ("xi", "s", "blade material loss factor"),
    ("c_d", "kg/m^2", "blade drag coefficient per unit length"),
    ("R_b", "m", "ball track radius"),
    ("m_b", "kg", "mass of one ball"),
    ("c_b", "kg/s", "ball/track viscous damping"),
)

#: Per-blade parameters, repeated for every present blade in blade-number order.
BLADE_PARAMETERS: tuple[tuple[str, str, str], ...] = (
    ("psi", "rad", "blade azimuth"),
    ("L", "m", "blade length"),
    ("m", "kg/m", "blade mass per unit length"),
    ("EI", "N m^2", "blade bending stiffness"),
)


def _real(name: str) -> sp.Symbol:
    return sp.Symbol(name, real=True)


@lru_cache(maxsize=None)
def global_symbol(name: str) -> sp.Symbol:
    """The symbol of a global parameter, e.g. ``global_symbol("Omega")``."""
    if name not in {n for n, _, _ in GLOBAL_PARAMETERS}:
        raise KeyError(f"unknown global parameter {name!r}")
    return _real(name)


@dataclass(frozen=True)
class Coordinate:
    """One generalised coordinate with its rate and acceleration symbols."""

    q: sp.Symbol
    qd: sp.Symbol
    qdd: sp.Symbol

    @classmethod
    def named(cls, name: str) -> "Coordinate":
        return cls(_real(name), _real(name + "_d"), _real(name + "_dd"))


@lru_cache(maxsize=None)
def hub_coordinates() -> tuple[Coordinate, Coordinate, Coordinate]:
    """(v_h, w_h, phi): hub translation in h2, h3 (m) and elastic twist (rad)."""
    return (Coordinate.named("v_h"), Coordinate.named("w_h"), Coordinate.named("phi"))


@lru_cache(maxsize=None)
def blade_coordinates(blade: int | str, n_modes: int) -> tuple[Coordinate, ...]:
    """Modal coordinates eta_<blade>_<j>, j = 1..n_modes (m)."""
    return tuple(Coordinate.named(f"eta_{blade}_{j}") for j in range(1, n_modes + 1))


@lru_cache(maxsize=None)
def ball_coordinate(ball: int | str) -> Coordinate:
    """Ball angle phi_b<k> from h2 (rad)."""
    return Coordinate.named(f"phi_b{ball}")


@lru_cache(maxsize=None)
def blade_symbols(blade: int | str) -> dict[str, sp.Symbol]:
    """Per-blade parameters of blade ``blade``: psi, L, m, EI."""
    return {name: _real(f"{name}_{blade}") for name, _, _ in BLADE_PARAMETERS}


def blade_parameter_names(blades) -> list[str]:
    return [f"{name}_{b}" for b in blades for name, _, _ in BLADE_PARAMETERS]


def parameter_names(blades) -> list[str]:
    """Names of the parameter vector p, in order: globals, then each blade's."""
    return [n for n, _, _ in GLOBAL_PARAMETERS] + blade_parameter_names(blades)


def parameter_units(blades) -> list[str]:
    units = [u for _, u, _ in GLOBAL_PARAMETERS]
    for _ in blades:
        units += [u for _, u, _ in BLADE_PARAMETERS]
    return units
