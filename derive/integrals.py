"""Blade spatial integrals, by name.

Every blade integral the derivation needs has the form

    I(k; f; s) = int_0^L r^k * prod_{j in f} Phi_j(x) * prod_{(j,l) in s} S_jl(x) dx

with r = R_h + x, Phi_j the clamped-free mode shapes and
S_jl(x) = int_0^x Phi_j'(chi) Phi_l'(chi) dchi (foreshortening: s = eta^T S eta / 2).
The stiffness integral B_jl = int_0^L Phi_j'' Phi_l'' dx is the one exception.

The paper's Eq. (A5) names seven of them:

    A = I(0; jl)   B = curvature   C = I(1; ; jl)   D = I(0; j)
    F = I(1; j)    G = I(2; j)     H = I(1; jl)

The exact form adds others (higher products of Phi and S).  Integrals with no mode
factor have a closed form in R_h and L and are never symbols.

Length dependence: with Phi_j(x) = phi_j(x / L) (phi_j the unit-length
eigenfunction), S(x) = S_hat(x / L) / L, so

    I(k; f; s) = sum_m binom(k, m) R_h^(k-m) L^(m + 1 - |s|) * I_hat(m; f; s)
    B          = B_hat / L^3

where the dimensionless I_hat are numbers (``modes.dimensionless``).  A shorter blade
(a partial loss) therefore needs no new derivation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from math import comb

import sympy as sp

from .symbols import blade_symbols, global_symbol


@dataclass(frozen=True, order=True)
class BladeIntegral:
    """Key of one blade integral: r-power, mode factors, strain factors (all sorted)."""

    rpow: int
    modes: tuple[int, ...] = ()
    strains: tuple[tuple[int, int], ...] = ()
    curvature: bool = False  # True only for B_jl (then ``modes`` = (j, l))

    @classmethod
    def make(cls, rpow, modes=(), strains=(), curvature=False) -> "BladeIntegral":
        strains = tuple(sorted(tuple(sorted(s)) for s in strains))
        return cls(int(rpow), tuple(sorted(modes)), strains, bool(curvature))

    @property
    def has_closed_form(self) -> bool:
        return not self.modes and not self.strains and not self.curvature

    @property
    def paper_name(self) -> str | None:
        """The paper's name (A, B, C, D, F, G, H) where it has one."""
        k, f, s = self.rpow, self.modes, self.strains
        if self.curvature:
            return "B"
        if not s:
            if len(f) == 2:
                return {0: "A", 1: "H"}.get(k)
            if len(f) == 1:
                return {0: "D", 1: "F", 2: "G"}.get(k)
        if not f and len(s) == 1 and k == 1:
            return "C"
        return None

    def label(self) -> str:
        """A short identifier, unique per key, used in symbol names."""
        if self.paper_name:
            idx = self.modes if not self.strains else self.strains[0]
            return self.paper_name + "_" + "_".join(map(str, idx))
        parts = [f"r{self.rpow}"]
        if self.modes:
            parts.append("f" + "".join(map(str, self.modes)))
        if self.strains:
            parts.append("s" + "".join(f"{j}{l}" for j, l in self.strains))
        return "I" + "_".join(parts)

    @classmethod
    def from_label(cls, label: str) -> "BladeIntegral":
        """Inverse of ``label``."""
        head, _, rest = label.partition("_")
        if head in PAPER_KEYS:
            idx = tuple(int(i) for i in rest.split("_"))
            return PAPER_KEYS[head](idx)
        if not head.startswith("Ir"):
            raise ValueError(f"not an integral label: {label!r}")
        rpow, modes, strains = int(head[2:]), (), ()
        for part in rest.split("_") if rest else ():
            if part[0] == "f":
                modes = tuple(int(c) for c in part[1:])
            elif part[0] == "s":
                digits = [int(c) for c in part[1:]]
                strains = tuple(zip(digits[::2], digits[1::2]))
        return cls.make(rpow, modes, strains)

    def symbol(self, blade: int | str) -> sp.Expr:
        """The integral of blade ``blade``: a symbol, or the closed form."""
        if self.has_closed_form:
            R_h = global_symbol("R_h")
            L = blade_symbols(blade)["L"]
            k = self.rpow
            return ((R_h + L) ** (k + 1) - R_h ** (k + 1)) / (k + 1)
        return _integral_symbol(self.label(), str(blade))

    def scaled(self, R_h, L, hat, power=None):
        """Value in terms of R_h, L and the dimensionless table ``hat``.

        ``hat(m, modes, strains, curvature)`` returns the number I_hat.  Works with
        sympy or CasADi operands; ``power(base, k)`` (default ``base ** k``) lets a caller
        share the powers of R_h and L between integrals.
        """
        power = power or (lambda base, k: base**k)
        if self.curvature:
            return hat(0, self.modes, (), True) * power(L, -3)
        n_s = len(self.strains)
        total = 0
        for m in range(self.rpow + 1):
            c = comb(self.rpow, m) * hat(m, self.modes, self.strains, False)
            if c != 0:
                total = total + c * power(R_h, self.rpow - m) * power(L, m + 1 - n_s)
        return total


PAPER_KEYS = {
    "A": lambda i: BladeIntegral.make(0, i),
    "B": lambda i: BladeIntegral.make(0, i, curvature=True),
    "C": lambda i: BladeIntegral.make(1, (), (i,)),
    "D": lambda i: BladeIntegral.make(0, i),
    "F": lambda i: BladeIntegral.make(1, i),
    "G": lambda i: BladeIntegral.make(2, i),
    "H": lambda i: BladeIntegral.make(1, i),
}


@lru_cache(maxsize=None)
def _integral_symbol(label: str, blade: str) -> sp.Symbol:
    return sp.Symbol(f"{label}__{blade}", real=True)


def parse_integral_symbol(sym: sp.Symbol) -> tuple[str, str] | None:
    """(label, blade) for an integral symbol, else None."""
    name = sym.name
    if "__" not in name:
        return None
    label, blade = name.rsplit("__", 1)
    return label, blade


def paper_integrals(blade: int | str, n_modes: int) -> dict[str, sp.Matrix]:
    """Eq. (A5) integrals of one blade as matrices.

    A, B, C, H are n_modes x n_modes (symmetric); D, F, G are 1 x n_modes rows
    (Phi is the 1 x N_m row of shape functions, Eq. A8).
    """
    n = range(1, n_modes + 1)
    out = {k: sp.Matrix([[PAPER_KEYS[k]((j, l)).symbol(blade) for l in n] for j in n]) for k in "ABCH"}
    out.update({k: sp.Matrix([[PAPER_KEYS[k]((j,)).symbol(blade) for j in n]]) for k in "DFG"})
    return out
