"""The derived paper form against the appendix as printed (derive/check/compare.py)."""

from __future__ import annotations

import sympy as sp
import pytest

from autobal.derive.check import appendix, compare as cmp

TYPOS = {("K_aero", 1, 0), ("C_AB", 1, 2), ("C_AB", 4, 1)}
MODELLING = {("K_AB", 2, 0), ("K_AB", 2, 1)}

#: Measured: 478 agreeing entries for (4, 2, (2,)), 2983 for the default (8, 3, (3,)).
MIN_AGREE = {"small": 475, "default": 2980}


@pytest.fixture(scope="module")
def small():
    return cmp.compare(4, 2, (2,))


@pytest.fixture(scope="module")
def default():
    return cmp.compare()


def _where(c, verdict):
    return {(d.matrix, d.row, d.col) for d in c.disagreements if d.verdict == verdict}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["small", "default"])
def test_no_unexplained_and_known_verdicts(case, request):
    c = request.getfixturevalue(case)
    assert c.unexplained() == [], [(d.matrix, d.row, d.col, d.reason) for d in c.unexplained()]
    assert _where(c, "typo") == TYPOS
    assert _where(c, "modelling") == MODELLING
    assert _where(c, "ours") == set()
    assert c.n_agree >= MIN_AGREE[case]
    assert c.n_not_printed == 20  # (A12), (A13): columns phi_b1, phi_b2
    assert all(h.agrees for h in c.hub_force_checks), [h.equation for h in c.hub_force_checks if not h.agrees]
    assert [h.equation for h in c.hub_force_checks] == ["13a", "13b", "23a", "24b"]


def test_typo_entries_name_their_coordinates(default):
    by_key = {(d.matrix, d.row, d.col): d for d in default.disagreements}
    d = by_key[("K_aero", 1, 0)]
    assert (d.row_name, d.col_name) == ("w_h", "v_h")
    assert "cos(psi_1)/2" in d.printed and d.rule.startswith("K_aero")
    assert (by_key[("C_AB", 4, 1)].row_name, by_key[("C_AB", 4, 1)].col_name) == ("phi_b2", "w_h")


def test_default_runtime(default):
    assert default.seconds < 45


def _corrupted(matrix, row, col, change):
    original = appendix.printed_matrices

    def patched(blades, n_modes):
        out = original(blades, n_modes)
        M = out[matrix].copy()
        M[row, col] = change(M[row, col])
        out[matrix] = M
        return out

    return patched


def test_corrupted_entry_is_unexplained(monkeypatch, small):
    # M_blisk (v_h, phi) = -I_s agrees normally; flip its sign.
    assert ("M_blisk", 0, 2) not in {(d.matrix, d.row, d.col) for d in small.disagreements}
    monkeypatch.setattr(appendix, "printed_matrices", _corrupted("M_blisk", 0, 2, lambda x: -x))
    c = cmp.compare(4, 2, (2,))
    bad = {(d.matrix, d.row, d.col) for d in c.unexplained()}
    assert bad == {("M_blisk", 0, 2)}
    assert c.n_agree == small.n_agree - 1


def test_rule_whose_check_fails_gives_unexplained(monkeypatch):
    # C_AB (4,1) with a wrong factor: the typo rule matches the place but cannot reconcile it.
    monkeypatch.setattr(appendix, "printed_matrices", _corrupted("C_AB", 4, 1, lambda x: 3 * x))
    c = cmp.compare(4, 2, (2,))
    d = {(d.matrix, d.row, d.col): d for d in c.disagreements}[("C_AB", 4, 1)]
    assert d.verdict == "UNEXPLAINED" and "do not reconcile" in d.reason


def test_exact_zero_test():
    x, y, a = sp.symbols("psi_1 phi_b1 A", real=True)
    assert cmp.is_identically_zero(a * (sp.sin(x) ** 2 + sp.cos(x) ** 2) - a)
    assert cmp.is_identically_zero(sp.sin(2 * x) - 2 * sp.sin(x) * sp.cos(x))
    assert cmp.is_identically_zero(sp.sin(x) ** 4 - (1 - sp.cos(x) ** 2) ** 2)
    assert not cmp.is_identically_zero(sp.sin(x) - sp.cos(x))
    assert not cmp.is_identically_zero(sp.sin(x) * sp.cos(y) - sp.sin(y) * sp.cos(x))


def test_write_report(tmp_path, small):
    path = cmp.write_report(tmp_path, small)
    assert path == tmp_path / "compare-paper.md"
    text = path.read_text()
    assert text.startswith("# ")
    assert "478 entries agree, 5 disagree (3 typo, 2 modelling, 0 ours)" in text
    assert "UNEXPLAINED |" in text  # summary header
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare-paper.md"]


def test_write_report_default(tmp_path):
    path = cmp.write_report(tmp_path / "out")
    text = path.read_text()
    assert "N_b = 8 blades" in text and "missing [3]" in text
    assert "disagree (3 typo, 2 modelling, 0 ours)" in text


def test_the_random_point_does_not_depend_on_the_order_of_the_symbols():
    """The numeric differences of the report are evaluated at a seeded random point; its values
    must not follow a set's iteration order, which changes with each process's hash seed."""
    syms = sorted(sp.symbols("R_h m_b c_d Omega k_s alpha beta gamma"), key=str)
    a = cmp._random_point(syms, 7)
    b = cmp._random_point(list(reversed(syms)), 7)
    assert a == b


def test_the_term_by_term_split_is_the_derivative_at_zero():
    """eq12's ``_at_zero`` gives e and de/dx at the small coordinates = 0 exactly as diff and
    xreplace do, for linear, quadratic, mixed and transcendental terms."""
    from autobal.derive.check.eq12 import _at_zero

    x, y, z, a, b = sp.symbols("x y z a b")
    e = sp.expand(3 * a * x + b * x ** 2 + a * b * x * y + sp.sin(x) * a + sp.cos(y) * b + a ** 2 * sp.sin(z) + 5 * b
                  + x * sp.cos(a) + y ** 3 * a + sp.exp(x) * y)
    small = {x, y}
    zero = {s: 0 for s in small}
    at0, slopes = _at_zero(e, small)
    assert at0 == e.xreplace(zero)
    for s in small:
        assert sp.simplify(slopes.get(s, sp.Integer(0)) - e.diff(s).xreplace(zero)) == 0
