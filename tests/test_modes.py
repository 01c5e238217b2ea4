"""Blade mode shapes and their integrals against closed forms."""

import numpy as np
import pytest

from autobal.derive import modes


@pytest.mark.parametrize("j", range(1, 6))
def test_beta_is_a_root(j):
    b = modes.beta(j)
    assert abs(1 + np.cos(b) * np.cosh(b)) < 1e-9 * np.cosh(b)
    assert (j - 1) * np.pi < b < j * np.pi


def test_known_betas():
    assert modes.beta(1) == pytest.approx(1.8751040687, abs=1e-9)
    assert modes.beta(2) == pytest.approx(4.6940911330, abs=1e-9)
    assert modes.beta(3) == pytest.approx(7.8547574382, abs=1e-9)


@pytest.mark.parametrize("j", range(1, 6))
@pytest.mark.parametrize("l", range(1, 6))
def test_orthonormal_and_stiffness(j, l):
    """int phi_j phi_l = delta_jl, int phi_j'' phi_l'' = beta_j^4 delta_jl (closed forms)."""
    A = modes.dimensionless(0, (j, l))
    B = modes.dimensionless(0, (j, l), curvature=True)
    assert A == pytest.approx(float(j == l), abs=1e-13)
    assert B == pytest.approx(modes.beta(j) ** 4 * (j == l), abs=1e-12 * modes.beta(5) ** 4)


@pytest.mark.parametrize("j", range(1, 6))
def test_mean_and_tip(j):
    """int phi_j = 2 sigma_j / beta_j and phi_j(1) = 2 (-1)^(j+1)."""
    assert modes.dimensionless(0, (j,)) == pytest.approx(2 * modes.sigma(j) / modes.beta(j), rel=1e-13)
    assert modes.shape(j, 1.0) == pytest.approx(2.0 * (-1) ** (j + 1), rel=1e-12)


def test_boundary_conditions():
    for j in range(1, 6):
        assert abs(modes.shape(j, 0.0)) < 1e-14
        assert abs(modes.shape(j, 0.0, 1)) < 1e-12
        # free end: zero moment phi''(1) = 0 (scaled by beta^2)
        assert abs(modes.shape(j, 1.0, 2)) < 1e-10 * modes.beta(j) ** 2


def test_strain_integral_closed_form():
    """S_jj(1) = int phi_j'^2; by parts int phi'^2 = phi phi'|_1 - int phi phi''."""
    x, w = np.polynomial.legendre.leggauss(200)
    x, w = (x + 1) / 2, w / 2
    for j in (1, 3, 5):
        direct = np.dot(w, modes.shape(j, x, 1) ** 2)
        by_parts = modes.shape(j, 1.0) * modes.shape(j, 1.0, 1) - np.dot(w, modes.shape(j, x) * modes.shape(j, x, 2))
        assert direct == pytest.approx(by_parts, rel=1e-12)
        # C-type integral with r^0: int_0^1 S_jj(xi) dxi = int_0^1 (1 - xi) phi_j'^2 dxi
        assert modes.dimensionless(0, (), ((j, j),)) == pytest.approx(np.dot(w, (1 - x) * modes.shape(j, x, 1) ** 2), rel=1e-12)


@pytest.mark.parametrize("key", [(0, (5, 5, 4), ((5, 5),)), (2, (), ((5, 4), (5, 5), (3, 5))), (1, (1, 2, 3), ())])
def test_quadrature_converged(key):
    """Doubling both Gauss orders changes the hardest integrals only at rounding level."""
    m, f, s = key
    a = modes.dimensionless(m, f, s)
    b = modes.dimensionless(m, f, s, outer=2 * modes.OUTER_ORDER, inner=2 * modes.INNER_ORDER)
    assert a == pytest.approx(b, rel=1e-11, abs=1e-13)


def test_mode_number_checked():
    with pytest.raises(ValueError):
        modes.beta(6)


# -- CPU-independent constants: mpmath, rounded once, against the numpy/scipy path they replaced ------

def _numpy_reference():
    """The former numpy/scipy computation of the mode shapes (brentq on np.cos/np.cosh, leggauss,
    the nested 80-point rule for S_hat, np.dot), kept here as the reference."""
    from scipy.optimize import brentq

    def beta(j):
        g = lambda b: np.cos(b) + 1.0 / np.cosh(b)  # noqa: E731
        return brentq(g, (j - 1) * np.pi + 0.5, j * np.pi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)

    def shape(j, xi, d=0):
        b = beta(j)
        den = np.sinh(b) + np.sin(b)
        s = (np.cosh(b) + np.cos(b)) / den
        a, c = 0.5 * (-np.exp(-b) + np.sin(b) - np.cos(b)) / den, 0.5 * (1.0 + s)
        ae, ep, em = a * np.exp(b), np.exp(b * (xi - 1.0)), np.exp(-b * xi)
        cs, sn = np.cos(b * xi), np.sin(b * xi)
        return [ae * ep + c * em - cs + s * sn, b * (ae * ep - c * em + sn + s * cs),
                b * b * (ae * ep + c * em + cs - s * sn)][d]

    def rule(n):
        x, w = np.polynomial.legendre.leggauss(n)
        return 0.5 * (x + 1.0), 0.5 * w

    def strain(j, l, xo):
        xi, wi = rule(modes.INNER_ORDER)
        pts = xo[:, None] * xi[None, :]
        return (shape(j, pts, 1) * shape(l, pts, 1) * wi[None, :]).sum(axis=1) * xo

    def integrand(m, f, s):
        x, _ = rule(modes.OUTER_ORDER)
        out = x**m
        for j in f:
            out = out * shape(j, x)
        for j, l in s:
            out = out * strain(j, l, x)
        return out

    return beta, shape, rule, strain, integrand


KNOWN_BETAS = [1.8751040687119611, 4.6940911329741745, 7.8547574382376127, 10.995540734875467, 14.137168391046471]


@pytest.mark.parametrize("j", range(1, 6))
def test_beta_correctly_rounded(j):
    """beta_j is the float nearest to the root (50 digits, mpmath in a context of the test's own), and
    agrees with the published values and with scipy's brentq to an ulp or two."""
    import mpmath

    ctx = mpmath.MPContext()
    ctx.dps = 50
    root = ctx.findroot(lambda b: ctx.cos(b) + 1 / ctx.cosh(b), (j - 0.5) * ctx.pi + 0.3 * (j == 1))
    assert modes.beta(j) == float(root)
    assert modes.beta(j) == pytest.approx(KNOWN_BETAS[j - 1], rel=1e-15)
    assert modes.beta(j) == pytest.approx(_numpy_reference()[0](j), rel=1e-15)


@pytest.mark.parametrize("n", [5, 24, 36, 120])
def test_gauss_legendre_against_numpy(n):
    """The nodes equal numpy's leggauss to 1e-14; the weights to 1e-14 absolute (numpy's own are off by
    up to 1e-11 relative at 120 points, at the ends), and the rule integrates x^k, k < 2n, exactly."""
    import math

    x, w = modes.gauss_legendre(n)
    xo, wo = _numpy_reference()[2](n)
    assert np.max(np.abs(x - xo)) < 1e-14 and np.max(np.abs(w - wo)) < 1e-14
    assert np.all(np.diff(x) > 0) and np.all(w > 0)
    for k in (0, 1, n, 2 * n - 1):
        assert math.fsum(wi * xi**k for xi, wi in zip(x, w)) == pytest.approx(1.0 / (k + 1), rel=1e-14)


def test_node_values_against_numpy():
    """phi_j, phi_j'' and S_hat_jl (now in closed form) at the nodes against the numpy path (1e-13 of their size)."""
    _, shape, rule, strain, _ = _numpy_reference()
    for order in (24, modes.OUTER_ORDER):
        x, _ = rule(order)
        for j in range(1, 6):
            for d in (0, 2):
                ref = shape(j, x, d)
                assert np.max(np.abs(modes.shape_at_nodes(j, order, d) - ref)) < 1e-13 * np.max(np.abs(ref))
            for l in range(j, 6):
                ref = strain(j, l, x)
                assert np.max(np.abs(modes.strain_at_nodes(j, l, order) - ref)) < 1e-13 * np.max(np.abs(ref))
                assert np.array_equal(modes.strain_at_nodes(j, l, order), modes.strain_at_nodes(l, j, order))


@pytest.mark.parametrize("key", [(0, (1, 2), ()), (1, (3,), ()), (2, (2,), ()), (1, (), ((1, 3),)), (0, (2, 3), ((1, 1),)),
                                 (1, (1, 2, 3), ()), (0, (3, 3), ((2, 3), (3, 3))), (2, (), ((1, 2), (2, 3), (3, 3))),
                                 (0, (5, 5, 4), ((5, 5),)), (0, (), ((2, 5), (3, 3), (4, 5)))])
def test_integrals_against_numpy(key):
    """The dimensionless integrals agree with the numpy path to 1e-12 of int |integrand| (the scale of its
    rounding; numpy's leggauss weights alone move the last, strongly cancelling key by 4e-11 relative)."""
    m, f, s = key
    _, _, rule, _, integrand = _numpy_reference()
    g = integrand(m, f, s)
    _, w = rule(modes.OUTER_ORDER)
    assert abs(modes.dimensionless(m, f, s) - float(np.dot(w, g))) <= 1e-12 * float(np.dot(w, np.abs(g)))


def test_curvature_against_numpy():
    _, shape, rule, _, _ = _numpy_reference()
    x, w = rule(modes.OUTER_ORDER)
    for j, l in [(1, 1), (2, 3), (5, 5)]:
        ref = float(np.dot(w, shape(j, x, 2) * shape(l, x, 2)))
        assert modes.dimensionless(0, (j, l), curvature=True) == pytest.approx(ref, rel=1e-12, abs=1e-12 * modes.beta(5) ** 4)


def test_private_precision():
    """The module computes in a context of its own: mpmath's global precision (sympy's) is untouched."""
    import mpmath

    before = mpmath.mp.prec
    modes._rule(13)
    assert mpmath.mp.prec == before and modes._MP.dps == modes.DPS
