"""Clamped-free Euler-Bernoulli eigenfunctions and their dimensionless integrals.

Modal scaling (the paper leaves it free): on the unit-length blade, xi = x / L,

    phi_j(xi) = cosh(b xi) - cos(b xi) - sigma_j (sinh(b xi) - sin(b xi)),
    sigma_j   = (cosh b + cos b) / (sinh b + sin b),  b = beta_j L,

which has unit mean square, int_0^1 phi_j^2 dxi = 1, and tip value phi_j(1) = 2 (-1)^(j+1).
The modal coordinates eta_j are therefore in metres, and w(L) = sum_j phi_j(1) eta_j.

phi_j is evaluated in a form that stays accurate for the higher modes (cosh - sigma sinh
cancels badly there): cosh(bx) - sigma sinh(bx) = (1-sigma)/2 e^{bx} + (1+sigma)/2 e^{-bx},
with 1 - sigma computed without cancellation.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.optimize import brentq

from ..structure import MAX_MODES


#: Gauss-Legendre order of the outer integral over the blade, and of the inner
#: integral S(xi) = int_0^xi phi'_j phi'_l.  The integrands are entire; 120 and 80 points
#: reach machine precision for products of up to six mode factors of mode 5
#: (checked in the tests against a doubled order).
OUTER_ORDER = 120
INNER_ORDER = 80


@lru_cache(maxsize=None)
def beta(j: int) -> float:
    """beta_j L of clamped-free mode j (1-based): the j-th root of 1 + cos b cosh b = 0."""
    if not 1 <= j <= MAX_MODES:
        raise ValueError(f"mode number {j} outside 1..{MAX_MODES}")
    g = lambda b: np.cos(b) + 1.0 / np.cosh(b)  # same roots, well scaled
    lo, hi = (j - 1) * np.pi + 0.5, j * np.pi
    return float(brentq(g, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200))


@lru_cache(maxsize=None)
def _coefficients(j: int) -> tuple[float, float, float, float]:
    b = beta(j)
    den = np.sinh(b) + np.sin(b)
    sigma = (np.cosh(b) + np.cos(b)) / den
    one_minus_sigma = (-np.exp(-b) + np.sin(b) - np.cos(b)) / den
    return b, sigma, 0.5 * one_minus_sigma, 0.5 * (1.0 + sigma)


def sigma(j: int) -> float:
    return _coefficients(j)[1]


def shape(j: int, xi, derivative: int = 0):
    """phi_j^(derivative)(xi) on the unit blade, derivative in 0..2."""
    b, s, a, c = _coefficients(j)
    xi = np.asarray(xi, dtype=float)
    # a e^{b xi} written as (a e^b) e^{b (xi - 1)}: both factors stay O(1) for xi <= 1
    ae, ep, em = a * np.exp(b), np.exp(b * (xi - 1.0)), np.exp(-b * xi)
    cs, sn = np.cos(b * xi), np.sin(b * xi)
    if derivative == 0:
        return ae * ep + c * em - cs + s * sn
    if derivative == 1:
        return b * (ae * ep - c * em + sn + s * cs)
    if derivative == 2:
        return b * b * (ae * ep + c * em + cs - s * sn)
    raise ValueError("derivative must be 0, 1 or 2")


def tip_values(n_modes: int) -> np.ndarray:
    """phi_j(1), j = 1..n_modes: tip deflection per unit modal coordinate."""
    return np.array([shape(j, 1.0) for j in range(1, n_modes + 1)])


@lru_cache(maxsize=None)
def _nodes(order: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w


def gauss_legendre(order: int) -> tuple[np.ndarray, np.ndarray]:
    """(nodes, weights) of the ``order``-point Gauss-Legendre rule on [0, 1]."""
    return _nodes(int(order))


def strain_at_nodes(j: int, l: int, order: int, inner: int = INNER_ORDER) -> np.ndarray:
    """S_hat_jl = int_0^xi phi_j' phi_l' at the nodes of ``gauss_legendre(order)``."""
    return _strain_at_nodes(int(j), int(l), int(order), int(inner))


@lru_cache(maxsize=None)
def _strain_at_nodes(j: int, l: int, outer: int, inner: int) -> np.ndarray:
    """S_hat_jl at the outer nodes: int_0^xi phi_j' phi_l' by nested Gauss-Legendre."""
    xo, _ = _nodes(outer)
    xi_in, w_in = _nodes(inner)
    pts = xo[:, None] * xi_in[None, :]
    vals = shape(j, pts, 1) * shape(l, pts, 1)
    return (vals * w_in[None, :]).sum(axis=1) * xo


def dimensionless(m: int, modes=(), strains=(), curvature: bool = False,
                  outer: int = OUTER_ORDER, inner: int = INNER_ORDER) -> float:
    """I_hat(m; f; s) = int_0^1 xi^m prod phi_f prod S_hat_s dxi (or B_hat for curvature)."""
    return _dimensionless(int(m), tuple(modes), tuple(tuple(s) for s in strains), bool(curvature),
                          outer, inner)


@lru_cache(maxsize=None)
def _dimensionless(m, modes, strains, curvature, outer, inner) -> float:
    x, w = _nodes(outer)
    if curvature:
        j, l = modes
        return float(np.dot(w, shape(j, x, 2) * shape(l, x, 2)))
    integrand = x**m
    for j in modes:
        integrand = integrand * shape(j, x)
    for j, l in strains:
        integrand = integrand * _strain_at_nodes(j, l, outer, inner)
    return float(np.dot(w, integrand))
