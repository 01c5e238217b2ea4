"""Clamped-free Euler-Bernoulli eigenfunctions and their dimensionless integrals.

Modal scaling (the paper leaves it free): on the unit-length blade, xi = x / L,

    phi_j(xi) = cosh(b xi) - cos(b xi) - sigma_j (sinh(b xi) - sin(b xi)),
    sigma_j   = (cosh b + cos b) / (sinh b + sin b),  b = beta_j L,

which has unit mean square, int_0^1 phi_j^2 dxi = 1, and tip value phi_j(1) = 2 (-1)^(j+1).
The modal coordinates eta_j are therefore in metres, and w(L) = sum_j phi_j(1) eta_j.

Every number here is computed in mpmath at ``DPS`` significant digits and rounded once to a
Python float, so that the constants baked into the emitted code are the same bits on every CPU:
no numpy/scipy kernel (SIMD dispatch of exp/cos, BLAS dot products, LAPACK eigenvalues) and no
libm routine (``math.exp`` is glibc's, dispatched per CPU) takes part.  mpmath computes with
Python integers only.  Its context is private (``_MP``): the precision of ``mpmath.mp``, which
sympy uses, is never touched.

- beta_j: Newton on cos b + 1 / cosh b (the roots of 1 + cos b cosh b, well scaled);
- phi_j = A e^{b xi} + C e^{-b xi} - cos(b xi) + sigma sin(b xi), A = (1 - sigma) / 2 (formed
  without cancellation), C = (1 + sigma) / 2;
- Gauss-Legendre nodes and weights: Newton on the three-term recurrence of P_n (deterministic
  Python-float iterations from mpmath's starting values, then two steps in mpmath);
- S_hat_jl(xi) = int_0^xi phi_j' phi_l' in closed form (phi' is a sum of four exponentials
  e^{lambda t}, lambda in {b, -b, i b, -i b}; ``_strain_terms``), the limit of the nested
  Gauss rule that it replaced (80 inner points already agreed to rounding);
- the dimensionless integrals: the ``outer``-point rule summed in mpmath over the node values
  (``_integrand`` shares the products of common leading factors).
"""

from __future__ import annotations

from functools import lru_cache

import mpmath
import numpy as np

from ..structure import MAX_MODES


#: Gauss-Legendre order of the outer integral over the blade.  The integrands are entire; 120
#: points reach machine precision for products of up to six mode factors of mode 5 (checked in
#: the tests against a doubled order).
OUTER_ORDER = 120
#: Order of the nested rule once used for S_hat(xi) = int_0^xi phi'_j phi'_l; S_hat is now
#: evaluated in closed form (the rule's limit), and the ``inner`` arguments below have no effect.
INNER_ORDER = 80

#: Working precision (decimal digits) of every computation in this module.  The worst cancellation
#: (S_hat at the first Gauss node, xi ~ 1e-4: terms O(1), value O(1e-12)) leaves > 25 digits.
DPS = 40

_MP = mpmath.MPContext()
_MP.dps = DPS


def _check_mode(j: int) -> None:
    if not 1 <= j <= MAX_MODES:
        raise ValueError(f"mode number {j} outside 1..{MAX_MODES}")


@lru_cache(maxsize=None)
def _beta(j: int):
    """beta_j (mpf) by Newton on g(b) = cos b + sech b from (j - 1/2) pi."""
    _check_mode(j)
    mp = _MP
    b = (j - mp.mpf(0.5)) * mp.pi
    tol = mp.mpf(10) ** (5 - DPS)
    for _ in range(100):
        sech = 1 / mp.cosh(b)
        step = (mp.cos(b) + sech) / (-mp.sin(b) - sech * mp.tanh(b))
        b -= step
        if abs(step) < tol * b:
            break
    else:  # pragma: no cover - converges in < 10 steps for every mode
        raise ArithmeticError(f"beta({j}) did not converge")
    if not (j - 1) * mp.pi < b < j * mp.pi:  # pragma: no cover
        raise ArithmeticError(f"beta({j}) = {b} outside its interval")
    return b


@lru_cache(maxsize=None)
def beta(j: int) -> float:
    """beta_j L of clamped-free mode j (1-based): the j-th root of 1 + cos b cosh b = 0."""
    return float(_beta(j))


@lru_cache(maxsize=None)
def _coefficients(j: int):
    """(b, sigma, A, C) in mpmath: phi_j = A e^{b xi} + C e^{-b xi} - cos(b xi) + sigma sin(b xi)."""
    mp = _MP
    b = _beta(j)
    s, c = mp.sin(b), mp.cos(b)
    den = mp.sinh(b) + s
    sigma_ = (mp.cosh(b) + c) / den
    one_minus_sigma = (-mp.exp(-b) + s - c) / den  # sinh - cosh = -e^{-b}: no cancellation
    return b, sigma_, one_minus_sigma / 2, (1 + sigma_) / 2


def sigma(j: int) -> float:
    return float(_coefficients(j)[1])


def _exponentials(j: int, x):
    """(e^{b x}, e^{-b x}, cos b x, sin b x) of mode j at the mpf point x."""
    bx = _coefficients(j)[0] * x
    e = _MP.exp(bx)
    c, s = _MP.cos_sin(bx)
    return e, 1 / e, c, s


def _phi(j: int, parts, derivative: int):
    """phi_j^(derivative) from ``_exponentials(j, x)`` (mpf)."""
    b, s, A, C = _coefficients(j)
    e, f, cs, sn = parts
    if derivative == 0:
        return A * e + C * f - cs + s * sn
    if derivative == 1:
        return b * (A * e - C * f + sn + s * cs)
    if derivative == 2:
        return b * b * (A * e + C * f + cs - s * sn)
    raise ValueError("derivative must be 0, 1 or 2")


@lru_cache(maxsize=65536)
def _shape_float(j: int, x: float, derivative: int) -> float:
    return float(_phi(j, _exponentials(j, _MP.mpf(x)), derivative))


def shape(j: int, xi, derivative: int = 0):
    """phi_j^(derivative)(xi) on the unit blade, derivative in 0..2 (``xi`` a float or an array)."""
    if derivative not in (0, 1, 2):
        raise ValueError("derivative must be 0, 1 or 2")
    _check_mode(j)
    xi = np.asarray(xi, dtype=float)
    out = np.array([_shape_float(j, float(x), derivative) for x in xi.flat], dtype=float).reshape(xi.shape)
    return out if out.ndim else out[()]


def tip_values(n_modes: int) -> np.ndarray:
    """phi_j(1), j = 1..n_modes: tip deflection per unit modal coordinate."""
    return np.array([shape(j, 1.0) for j in range(1, n_modes + 1)])


# -- Gauss-Legendre ---------------------------------------------------------------------------------

def _legendre_float(n: int, x: float) -> tuple[float, float]:
    """(P_n(x), P_n'(x)) by the recurrence, in Python floats (IEEE operations: deterministic)."""
    p0, p1 = 1.0, x
    for k in range(2, n + 1):
        p0, p1 = p1, ((2 * k - 1) * x * p1 - (k - 1) * p0) / k
    return p1, n * (x * p1 - p0) / (x * x - 1.0)


@lru_cache(maxsize=None)
def _recurrence(n: int):
    """The recurrence's coefficients ((2k - 1) / k, (k - 1) / k), k = 2..n, in mpmath."""
    return tuple((_MP.mpf(2 * k - 1) / k, _MP.mpf(k - 1) / k) for k in range(2, n + 1))


def _legendre_mp(n: int, x):
    p0, p1 = _MP.one, x
    for a, c in _recurrence(n):
        p0, p1 = p1, a * (x * p1) - c * p0
    return p1, n * (x * p1 - p0) / (x * x - 1)


@lru_cache(maxsize=None)
def _rule(order: int):
    """(nodes, weights) of the ``order``-point Gauss-Legendre rule on [0, 1], ascending, in mpmath."""
    n = int(order)
    if n < 1:
        raise ValueError(f"Gauss-Legendre order must be positive, not {order}")
    mp = _MP
    tol = mp.mpf(10) ** (15 - DPS)
    roots = []  # (x, P_n'(x)) for the roots x > 0 of P_n, largest first
    for i in range(1, n // 2 + 1):
        x = float(mp.cos(mp.pi * (4 * i - 1) / (4 * n + 2)))  # Tricomi's first approximation
        for _ in range(100):
            p, dp = _legendre_float(n, x)
            step = p / dp
            x -= step
            if abs(step) <= 1e-15:
                break
        x = mp.mpf(x)
        for _ in range(10):
            p, dp = _legendre_mp(n, x)
            step = p / dp
            x -= step
            if abs(step) < tol:  # the error of x is now ~ step^2: dp (at the previous x) is exact enough
                break
        else:  # pragma: no cover
            raise ArithmeticError(f"Gauss-Legendre node {i} of {n} did not converge")
        roots.append((x, dp))
    if n % 2:
        roots.append((mp.zero, _legendre_mp(n, mp.zero)[1]))
    if any(a[0] <= b[0] for a, b in zip(roots, roots[1:])):  # pragma: no cover
        raise ArithmeticError(f"Gauss-Legendre nodes of order {n} not distinct")
    half = [(x, 1 / ((1 - x * x) * dp * dp)) for x, dp in roots]  # weight / 2 on [0, 1]
    nodes = [(1 - x) / 2 for x, _ in half] + [(1 + x) / 2 for x, _ in reversed(half) if x]
    weights = [w for _, w in half] + [w for x, w in reversed(half) if x]
    return tuple(nodes), tuple(weights)


@lru_cache(maxsize=None)
def _nodes(order: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = _rule(order)
    return np.array([float(v) for v in x]), np.array([float(v) for v in w])


def gauss_legendre(order: int) -> tuple[np.ndarray, np.ndarray]:
    """(nodes, weights) of the ``order``-point Gauss-Legendre rule on [0, 1]."""
    return _nodes(int(order))


# -- node values ------------------------------------------------------------------------------------

@lru_cache(maxsize=None)
def _node_exponentials(j: int, order: int):
    return tuple(_exponentials(j, x) for x in _rule(order)[0])


@lru_cache(maxsize=None)
def _shape_nodes(j: int, order: int, derivative: int):
    """phi_j^(derivative) at the nodes of ``_rule(order)`` (mpf)."""
    _check_mode(j)
    return tuple(_phi(j, parts, derivative) for parts in _node_exponentials(j, order))


def shape_at_nodes(j: int, order: int, derivative: int = 0) -> np.ndarray:
    """phi_j^(derivative) at the nodes of ``gauss_legendre(order)`` (evaluated at the exact nodes, rounded once)."""
    return np.array([float(v) for v in _shape_nodes(int(j), int(order), int(derivative))])


@lru_cache(maxsize=None)
def _strain_terms(j: int, l: int):
    """The closed form of S_hat_jl(xi) = int_0^xi phi_j' phi_l':

        S_hat_jl(xi) / (b_j b_l) = sum_k Re[K_k u_k(xi)] - K_0 + K_xi xi,

    over the products u_k = e^{mu_k xi} of one exponential of each mode (``_node_exponentials``).
    phi_j' / b_j = A e^{b t} - C e^{-b t} + Re[(sigma - i) e^{i b t}], and Re[x] Re[y] = Re[x y + x y*] / 2.
    Returns ([(K_k, factor of mode j, factor of mode l)], K_0, K_xi); factors index
    ``(e, f, cos + i sin)``, 'z*' the conjugate."""
    mp = _MP
    one = []
    for m in (j, l):
        b, s, A, C = _coefficients(m)
        one.append([(A, b, "e"), (-C, -b, "f"), (mp.mpc(s, -1), mp.mpc(0, b), "z")])
    terms, k0, kxi = [], mp.zero, mp.zero
    pairs = [(p, q, 1) for p in one[0][:2] for q in one[1][:2]]  # real x real
    pairs += [(p, one[1][2], 1) for p in one[0][:2]] + [(one[0][2], q, 1) for q in one[1][:2]]  # real x Re[.]
    zj, zl = one[0][2], one[1][2]
    half = mp.mpf(0.5)
    pairs += [(zj, zl, half), (zj, (mp.conj(zl[0]), mp.conj(zl[1]), "z*"), half)]  # Re[.] x Re[.]
    for (cp, lp, fp), (cq, lq, fq), mult in pairs:
        coef, mu = mult * cp * cq, lp + lq
        if abs(mu) < mp.mpf(10) ** (-DPS // 2):  # only for j == l: e^{bt} e^{-bt}, e^{ibt} e^{-ibt}
            kxi += mp.re(coef)
            continue
        k = coef / mu
        k0 += mp.re(k)
        terms.append((k, fp, fq))
    return tuple(terms), k0, kxi


def _factor(parts, which: str):
    e, f, c, s = parts
    if which == "e":
        return e
    if which == "f":
        return f
    return _MP.mpc(c, s) if which == "z" else _MP.mpc(c, -s)


@lru_cache(maxsize=None)
def _strain_nodes(j: int, l: int, order: int):
    """S_hat_jl at the nodes of ``_rule(order)`` (mpf), symmetric in j, l."""
    if j > l:
        return _strain_nodes(l, j, order)
    _check_mode(j)
    _check_mode(l)
    terms, k0, kxi = _strain_terms(j, l)
    scale = _coefficients(j)[0] * _coefficients(l)[0]
    out = []
    for x, pj, pl in zip(_rule(order)[0], _node_exponentials(j, order), _node_exponentials(l, order)):
        fj = {w: _factor(pj, w) for w in ("e", "f", "z")}
        fl = {w: _factor(pl, w) for w in ("e", "f", "z", "z*")}
        acc = kxi * x - k0
        for k, a, b in terms:
            acc += _MP.re(k * (fj[a] * fl[b]))
        out.append(scale * acc)
    return tuple(out)


def strain_at_nodes(j: int, l: int, order: int, inner: int = INNER_ORDER) -> np.ndarray:
    """S_hat_jl = int_0^xi phi_j' phi_l' at the nodes of ``gauss_legendre(order)`` (``inner``: no effect)."""
    return _strain_at_nodes(int(j), int(l), int(order), int(inner))


@lru_cache(maxsize=None)
def _strain_at_nodes(j: int, l: int, outer: int, inner: int) -> np.ndarray:
    """S_hat_jl at the outer nodes, in closed form (``_strain_terms``) and rounded once."""
    return np.array([float(v) for v in _strain_nodes(j, l, outer)])


# -- the dimensionless integrals --------------------------------------------------------------------

def _column(order: int, factor: tuple):
    kind = factor[0]
    if kind == "x":
        return _rule(order)[0]
    if kind == "phi":
        return _shape_nodes(factor[1], order, 0)
    return _strain_nodes(factor[1], factor[2], order)


@lru_cache(maxsize=None)
def _integrand(order: int, factors: tuple):
    """The product of ``factors`` (("x",), ("phi", j), ("S", j, l)) at the nodes (mpf); products
    of common leading factors are computed once."""
    if len(factors) == 1:
        return _column(order, factors[0])
    head = _integrand(order, factors[:-1])
    return tuple(a * b for a, b in zip(head, _column(order, factors[-1])))


def dimensionless(m: int, modes=(), strains=(), curvature: bool = False,
                  outer: int = OUTER_ORDER, inner: int = INNER_ORDER) -> float:
    """I_hat(m; f; s) = int_0^1 xi^m prod phi_f prod S_hat_s dxi (or B_hat for curvature), by the
    ``outer``-point Gauss-Legendre rule (``inner``: no effect, S_hat is exact)."""
    return _dimensionless(int(m), tuple(modes), tuple(tuple(s) for s in strains), bool(curvature),
                          int(outer), int(inner))


@lru_cache(maxsize=None)
def _dimensionless(m, modes, strains, curvature, outer, inner) -> float:
    _, w = _rule(outer)
    if curvature:
        j, l = modes
        return float(_MP.fdot(w, [a * b for a, b in zip(_shape_nodes(j, outer, 2), _shape_nodes(l, outer, 2))]))
    factors = (("x",),) * m + tuple(("phi", j) for j in sorted(modes)) + tuple(sorted(("S", *sorted(s)) for s in strains))
    if not factors:
        return float(_MP.fsum(w))
    return float(_MP.fdot(w, _integrand(outer, factors)))
