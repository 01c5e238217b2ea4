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
