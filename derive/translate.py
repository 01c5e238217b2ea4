"""sympy -> CasADi SX, by walking the expression tree.

The walk is memoised on sub-expressions, so a subtree shared in the sympy graph (or
repeated verbatim) becomes one SX node: common subexpressions survive and the graph
does not blow up.  Every node type is handled explicitly; anything else is an error,
never a string evaluation.
"""

from __future__ import annotations

import casadi as ca
import sympy as sp


class TranslationError(TypeError):
    """A sympy node that has no CasADi counterpart here."""


_FUNCTIONS = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
    sp.atan2: ca.atan2,
}


class Translator:
    """Translate sympy expressions given SX values for their symbols.

    ``symbols`` maps each sympy Symbol to an SX scalar (or expression).  The same
    translator reused over several expressions shares their common subtrees.
    """

    def __init__(self, symbols: dict):
        self.symbols = dict(symbols)
        self._memo: dict = {}

    def __call__(self, expr) -> ca.SX:
        expr = sp.sympify(expr)
        stack = [(expr, False)]
        memo = self._memo
        while stack:  # iterative post-order walk: deep trees do not hit the recursion limit
            node, ready = stack.pop()
            if node in memo:
                continue
            if ready or not node.args or node.is_Number or node.is_Symbol:
                memo[node] = self._node(node)
                continue
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
        return memo[expr]

    def matrix(self, rows) -> ca.SX:
        """A list of lists (or a sympy Matrix) of expressions -> dense SX matrix."""
        rows = [list(r) for r in (rows.tolist() if isinstance(rows, sp.MatrixBase) else rows)]
        out = ca.SX.zeros(len(rows), len(rows[0]) if rows else 0)
        for i, r in enumerate(rows):
            for j, e in enumerate(r):
                if e != 0:
                    out[i, j] = self(e)
        return out

    def _node(self, node) -> ca.SX:
        memo = self._memo
        if node.is_Symbol:
            try:
                return self.symbols[node]
            except KeyError:
                raise TranslationError(f"symbol {node} has no CasADi value") from None
        if node.is_Number:
            if node.is_Integer or node.is_Rational or node.is_Float:
                return ca.SX(float(node))
            raise TranslationError(f"number {node!r} ({type(node).__name__}) is not real")
        if node is sp.pi:
            return ca.SX(float(sp.pi))
        if isinstance(node, sp.Add):
            args = [memo[a] for a in node.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
            return out
        if isinstance(node, sp.Mul):
            args = [memo[a] for a in node.args]
            out = args[0]
            for a in args[1:]:
                out = out * a
            return out
        if isinstance(node, sp.Pow):
            base, exp = memo[node.args[0]], node.args[1]
            if exp.is_Integer:
                n = int(exp)
                if n == 2:
                    return base * base
                if n == -1:
                    return 1 / base
                return ca.constpow(base, n) if n > 0 else 1 / ca.constpow(base, -n)
            if exp == sp.S.Half:
                return ca.sqrt(base)
            if exp == -sp.S.Half:
                return 1 / ca.sqrt(base)
            return base ** memo[exp]
        fn = _FUNCTIONS.get(node.func)
        if fn is not None:
            return fn(*[memo[a] for a in node.args])
        raise TranslationError(f"unsupported sympy node {node.func.__name__}: {node}")
