"""The Hopf point of the balanced branch as one augmented system, and its derivatives.

Beyond the paper (issue 18).  The lowest speed of stable balanced operation is where a
complex pair of eigenvalues of the balanced equilibrium crosses the imaginary axis.  It is
solved here as one system in y = (q, Omega, v_r, v_i, omega) (Keller's / Griewank-Reddien's
standard extended system for a Hopf point):

    r(q, p(Omega))              = 0     n_dof rows   (the static residual: a fixed point)
    A(q, p) v_r + omega v_i     = 0     2 n_dof rows (A = df/dx at (q, 0), v = v_r + i v_i
    A(q, p) v_i - omega v_r     = 0     2 n_dof rows  an eigenvector of A for i omega)
    w_r . v_r + w_i . v_i       = 1     Re(w^H v) = 1 (the normalisation: w is the eigenvector
    w_r . v_i - w_i . v_r       = 0     Im(w^H v) = 0  where the system was started)

5 n_dof + 2 equations in as many unknowns, solved by Newton.  G itself, and the blocks dr/dq
and A of its Jacobian G_y, are the model's compiled ``static_residual``, ``static_jacobian``
and ``rhs_jacobian``; the compiled library has no derivatives of A, so the blocks d(A v)/d(q,
Omega) come from CasADi's algorithmic differentiation of the serialized ``rhs_jacobian`` (its
.casadi graph, expanded to scalar form once per structure): by the symmetry of second
derivatives d(A v)/dx is the forward derivative of A along v, two forward sweeps of A's graph
(``_Pieces``).  Units: q in m and rad, Omega in rad/s, omega in rad/s (rotating frame), v
dimensionless up to w.

Derivatives with respect to any parameters d (entries of p, by name: ``m_b``, ``R_b``,
``c_b``, ...) follow from the implicit function theorem at the solution,
dy/dd = -G_y^{-1} G_d, with G_d from the same AD: the derivative of the Hopf speed is
one component of it.  No scan and no finite difference is involved (the tests compare with
central differences of the located point).

``locate_edge`` finds the edge for a configured rotor: it scans the balanced branch from the
top speed down until it is unstable (or ends), then solves the augmented system from the
critical pair at the last stable speed.  Inside ``with memo_states():`` (the design and its
charts) the balanced states and the Newton solves of the system are kept, and not solved again
when asked for again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import equilibrium as eqm

RPM = 60.0 / (2.0 * math.pi)  # rpm per rad/s
HOPF_TOL = 1e-10  # converged: scaled residual (rows scaled by the largest entry of their Jacobian row)
HOPF_MAX_IT = 30


def _casadi(model, name: str):
    """The serialized CasADi function ``name`` of ``model`` (differentiable, unlike the C library)."""
    return model.serialized_function(name)


class _Dense:
    """A CasADi Function evaluated into numpy buffers (``Function.buffer``: no DM in between), each
    output returned dense."""

    def __init__(self, fn):
        self.fn = fn
        self.buf, self.run = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        self.res, self.where = [], []
        for i in range(fn.n_out()):
            sp = fn.sparsity_out(i)
            r = np.zeros(sp.nnz())
            self.buf.set_res(i, memoryview(r))
            rows, cols = sp.get_triplet()
            self.res.append(r)
            self.where.append((sp.size1(), sp.size2(), np.array(rows, dtype=np.intp), np.array(cols, dtype=np.intp)))

    def __call__(self, *inputs) -> list[np.ndarray]:
        for a, x in zip(self.args, inputs):
            a[:] = np.ravel(x, order="F")
        self.run()
        out = []
        for r, (nr, nc, rows, cols) in zip(self.res, self.where):
            dense = np.zeros((nr, nc))
            dense[rows, cols] = r
            out.append(dense)
        return out


class _Pieces:
    """What the Hopf system of one structure needs beyond the compiled library (which gives r,
    dr/dq and A), built once per model and set of design entries (``pieces``):

    - ``second``: (D_x A[v_r], D_x A[v_i]) restricted to the q columns, (dA/dOmega) [v_r, v_i] and
      dr/dOmega, inputs (q, p, [v_r, v_i]).  D_x A[v] is the forward derivative of A = df/dx along
      v; by the symmetry of second derivatives it is d(A v)/dx, the block of G_y that costs: two
      forward sweeps of A's graph instead of the Jacobian of A v column by column;
    - ``design``: d(r, A v_r, A v_i)/d(design entries of p), inputs (q, p, [v_r, v_i]).

    Both from the serialized ``rhs_jacobian`` and ``static_residual`` expanded to scalar graphs
    (differentiable in p, unlike the library)."""

    def __init__(self, model, i_omega: int, i_design: list):
        import casadi as ca

        n, m, n_p = model.n_dof, 2 * model.n_dof, len(model.parameter_names)
        a_fun = _casadi(model, "rhs_jacobian").expand()
        r_fun = _casadi(model, "static_residual").expand()
        q, p, V = ca.SX.sym("q", n), ca.SX.sym("p", n_p), ca.SX.sym("v", m, 2)
        x = ca.SX.sym("x", m)  # A's state argument; q with zero rates once differentiated
        at_rest = ca.vertcat(q, ca.SX.zeros(n))
        A, r = a_fun(x, p), r_fun(q, p)
        e_om = ca.DM.zeros(n_p)
        e_om[i_omega] = 1.0
        dA = [ca.substitute(ca.jtimes(A, x, V[:, k])[:, :n], x, at_rest) for k in range(2)]
        dA_om = ca.substitute(ca.jtimes(A, p, e_om), x, at_rest)
        self.second = _Dense(ca.Function("hopf_second", [q, p, V], [dA[0], dA[1], ca.mtimes(dA_om, V),
                                                                     ca.jtimes(r, p, e_om)]))
        A0 = ca.substitute(A, x, at_rest)
        pd = ca.vertcat(*[p[i] for i in i_design])
        rows = ca.vertcat(r, ca.mtimes(A0, V[:, 0]), ca.mtimes(A0, V[:, 1]))
        self.design = _Dense(ca.Function("hopf_design", [q, p, V], [ca.jacobian(rows, pd)]))


_PIECES: dict = {}  # (id(model), design entries) -> (model, _Pieces); the model is held, so its id stays its own


def pieces(model, i_omega: int, i_design: list) -> _Pieces:
    """The ``_Pieces`` of ``model`` (built on first use, then shared by every system of the model)."""
    key = (id(model), i_omega, tuple(i_design))
    got = _PIECES.get(key)
    if got is None or got[0] is not model:
        got = _PIECES[key] = (model, _Pieces(model, i_omega, i_design))
    return got[1]


class HopfSystem:
    """The augmented Hopf system of one structure, parameters ``p_base`` except Omega (an
    unknown) and the entries named in ``design`` (inputs d, in p's units).

    Layout of y (length 5 n + 2, n = n_dof): q = y[:n]; Omega = y[n] (rad/s);
    v_r = y[n+1 : 3n+1]; v_i = y[3n+1 : 5n+1]; omega = y[5n+1] (rad/s).

    G, and the blocks dr/dq and A of G_y, come from the model's compiled functions
    (``static_residual``, ``static_jacobian``, ``rhs_jacobian``); the rest of G_y and G_d from
    CasADi's AD of the serialized functions (``_Pieces``, once per structure)."""

    def __init__(self, model, p_base, design=("m_b", "R_b", "c_b"), w=None):
        self.model = model
        self.names = list(model.parameter_names)
        self.design = tuple(design)
        self.p_base = np.asarray(p_base, float).copy()
        n = self.n = model.n_dof
        self.i_omega = self.names.index("Omega")
        self.i_design = [self.names.index(d) for d in self.design]
        self._pieces = pieces(model, self.i_omega, self.i_design)
        self._rest = np.zeros(n)
        self.w = None if w is None else np.asarray(w, float)

    # -- pieces of y ---------------------------------------------------------------------------
    def q(self, y) -> np.ndarray:
        return np.asarray(y[: self.n])

    def rpm(self, y) -> float:
        return float(y[self.n]) * RPM

    def omega(self, y) -> float:
        return float(y[5 * self.n + 1])

    def d_of(self, p) -> np.ndarray:
        return np.asarray(p, float)[self.i_design]

    def _parts(self, y, d):
        """(q, p, v_r, v_i, omega) of y at design d."""
        y = np.asarray(y, float)
        n, m = self.n, 2 * self.n
        p = self.p_base.copy()
        p[self.i_omega] = y[n]
        p[self.i_design] = d
        return y[:n], p, y[n + 1:n + 1 + m], y[n + 1 + m:n + 1 + 2 * m], float(y[5 * n + 1])

    def _A(self, q, p) -> np.ndarray:
        return self.model.rhs_jacobian(np.concatenate([q, self._rest]), p)

    def G(self, y, d, w=None) -> np.ndarray:
        w = self.w if w is None else np.asarray(w, float)
        q, p, vr, vi, om = self._parts(y, d)
        A, m = self._A(q, p), 2 * self.n
        wr, wi = w[:m], w[m:]
        return np.concatenate([self.model.static_residual(q, p), A @ vr + om * vi, A @ vi - om * vr,
                               [wr @ vr + wi @ vi - 1.0, wr @ vi - wi @ vr]])

    @staticmethod
    def _key(y, d, w) -> tuple:
        return tuple(np.asarray(a, float).tobytes() for a in (y, d, w))

    def Gy(self, y, d, w=None) -> np.ndarray:
        w = self.w if w is None else np.asarray(w, float)
        q, p, vr, vi, om = self._parts(y, d)
        n, m = self.n, 2 * self.n
        N = 5 * n + 2
        A = self._A(q, p)
        dA_r, dA_i, dA_om_v, dr_om = self._pieces.second(q, p, np.column_stack([vr, vi]))
        J = np.zeros((N, N))
        r1, r2, c = slice(n, n + m), slice(n + m, n + 2 * m), 5 * n  # rows of A v_r + omega v_i, A v_i - omega v_r
        cr, ci = slice(n + 1, n + 1 + m), slice(n + 1 + m, n + 1 + 2 * m)  # columns of v_r, v_i
        J[:n, :n] = self.model.static_jacobian(q, p)
        J[:n, n] = dr_om[:, 0]
        J[r1, :n], J[r2, :n] = dA_r, dA_i
        J[r1, n], J[r2, n] = dA_om_v[:, 0], dA_om_v[:, 1]
        J[r1, cr], J[r2, ci] = A, A
        k = np.arange(m)
        J[n + k, n + 1 + m + k] = om
        J[n + m + k, n + 1 + k] = -om
        J[r1, N - 1], J[r2, N - 1] = vi, -vr
        wr, wi = w[:m], w[m:]
        J[c, cr], J[c, ci] = wr, wi
        J[c + 1, cr], J[c + 1, ci] = -wi, wr
        return J

    def Gd(self, y, d, w=None) -> np.ndarray:  # w: as G's (the normalisation rows do not involve d)
        q, p, vr, vi, _ = self._parts(y, d)
        n = self.n
        (rows,) = self._pieces.design(q, p, np.column_stack([vr, vi]))
        out = np.zeros((5 * n + 2, len(self.design)))
        out[:5 * n] = rows  # the normalisation rows do not involve d
        return out

    def start(self, q, rpm: float, eigenvalue: complex, eigenvector) -> np.ndarray:
        """y from a balanced state q at ``rpm`` and an eigenpair of A there (upper member,
        Im > 0); fixes the normalisation w = v / |v|^2, so w^H v = 1 at the start."""
        v = np.asarray(eigenvector, complex)
        v = v / np.linalg.norm(v)
        self.w = np.concatenate([v.real, v.imag])
        return np.concatenate([q, [rpm / RPM], v.real, v.imag, [eigenvalue.imag]])

    def solve(self, y0, d, max_it: int = HOPF_MAX_IT, w=None):
        """Newton on G(y, d) = 0 from y0, with a backtracking line search on the scaled max
        residual; ``w``: the normalisation (default: the last ``start``'s).  Returns (y,
        converged, scaled residual, iterations).  Kept while ``memo_states`` is open."""
        w = self.w if w is None else w
        key = ("hopf", _bytes(self.p_base), tuple(self.i_design), *self._key(y0, d, w), max_it)
        y, ok, res, it = _STATES.get(self.model, key, lambda: self._solve(y0, d, max_it, w))
        return y.copy(), ok, res, it

    def _solve(self, y0, d, max_it, w):
        y = np.array(y0, float)
        g = self.G(y, d, w)
        J = self.Gy(y, d, w)
        rs = np.abs(J).max(axis=1)
        rs[rs == 0] = 1.0
        merit = lambda gg: float(np.max(np.abs(gg) / rs))
        m0 = merit(g)
        for it in range(1, max_it + 1):
            if not (np.all(np.isfinite(g)) and np.all(np.isfinite(J))):
                return y, False, math.inf, it
            step = eqm._solve_equilibrated(J, -g)
            if step is None:
                return y, False, m0, it
            alpha = 1.0
            while True:
                y_new = y + alpha * step
                g_new = self.G(y_new, d, w)
                m_new = merit(g_new)
                if m_new <= (1 - 1e-4 * alpha) * m0 or alpha < 1e-4:
                    break
                alpha *= 0.5
            y, g, m0 = y_new, g_new, m_new
            if m0 < HOPF_TOL and np.all(np.abs(alpha * step) <= 1e-9 * (1 + np.abs(y))):
                return y, True, m0, it
            J = self.Gy(y, d, w)
        return y, m0 < HOPF_TOL, m0, max_it

    def sensitivity(self, y, d, w=None) -> np.ndarray:
        """dy/dd (5n+2, len(design)) at a solution, by the implicit function theorem."""
        return -np.linalg.solve(self.Gy(y, d, w), self.Gd(y, d, w))

    def rpm_gradient(self, y, d, w=None) -> np.ndarray:
        """d(Hopf speed in rpm)/d(design parameters in p's units), shape (len(design),)."""
        return self.sensitivity(y, d, w)[self.n] * RPM


@dataclass
class Edge:
    """The lowest speed of stable balanced operation below ``rpm_top``.

    kind: "hopf" (a complex pair crosses; ``y`` solves the ``HopfSystem``), "fold" (the balanced
    branch ends: located by bisection to ``rpm`` within 0.1 rpm), "below" (stable all the way
    down to ``rpm`` = the scan's floor: no edge above it), or "unstable" (unstable at rpm_top)."""

    kind: str
    rpm: float
    y: np.ndarray | None = None
    system: HopfSystem | None = None
    frequency_hz: float | None = None
    residual: float | None = None
    note: str = ""
    w: np.ndarray | None = None  # the normalisation y was solved with


STATE_MEMO = 4096  # states kept by ``memo_states`` (the oldest dropped first)


def _bytes(a) -> bytes:
    return np.asarray(a, float).tobytes()


class _States:
    """The hub-clamped rotor and the balanced state per (model, p), and the Newton solves of the
    Hopf system per (system, start, design, normalisation), while ``memo_states`` is open: each is
    a function of those alone (``equilibrium.clamped_rotor`` and ``balanced`` start from the same
    seeds every time), and the design's scans, its verifications, the paper's checks and the
    charts' cells ask for the same ones again (rpm_max above all)."""

    def __init__(self):
        self.depth = 0
        self.table: dict = {}  # (id(model), what, *bytes) -> (model, value); the model held, so its id stays its own

    def get(self, model, key: tuple, compute):
        """``compute()``, or its value kept for (model, ``key``) while a ``memo_states`` block is open."""
        if self.depth == 0:
            return compute()
        key = (id(model), *key)
        got = self.table.get(key)
        if got is not None and got[0] is model:
            return got[1]
        value = compute()
        self.table[key] = (model, value)
        if len(self.table) > STATE_MEMO:
            del self.table[next(iter(self.table))]
        return value


_STATES = _States()


class memo_states:
    """``with memo_states():`` the balanced states, hub-clamped rotors and Hopf solves computed
    inside are kept (at most ``STATE_MEMO``) and, asked for again, not computed again; nested
    blocks share one table, dropped when the outermost ends."""

    def __enter__(self):
        _STATES.depth += 1
        return self

    def __exit__(self, *exc):
        _STATES.depth -= 1
        if _STATES.depth == 0:
            _STATES.table.clear()
        return False


def clamped_rotor(model, p, lay) -> eqm.Clamped:
    """``equilibrium.clamped_rotor``, kept while ``memo_states`` is open."""
    return _STATES.get(model, ("clamped", _bytes(p)), lambda: eqm.clamped_rotor(model, p, lay))


def balanced_state(model, p, lay, cl=None) -> eqm.Equilibrium:
    """``equilibrium.balanced`` (with ``cl``, the hub-clamped rotor of (model, p) if already
    solved, else ``clamped_rotor``'s), kept while ``memo_states`` is open."""
    return _STATES.get(model, ("balanced", _bytes(p)),
                       lambda: eqm.balanced(model, p, lay, clamped_rotor(model, p, lay) if cl is None else cl))


def balanced_at(model, p, lay, cl=None):
    """(q, Stability) of the balanced state, or (None, reason) when it does not exist/converge.
    ``cl``: its hub-clamped rotor, if solved.  The stability is the one ``equilibrium.balanced``
    computed for its state (the same call)."""
    e = balanced_state(model, p, lay, cl)
    if not e.exists or e.q is None or not e.converged:
        return None, e.note or "the balanced state did not converge"
    return e.q.copy(), e.stability if e.stability is not None else eqm.stability(model, p, e.q)


def _p_at(model, p, rpm):
    pp = np.array(p, float).copy()
    pp[model.parameter_names.index("Omega")] = rpm / RPM
    return pp


def critical_pair(model, p, q):
    """The complex eigenvalue of A at (q, 0) with the largest real part (Im > 0) and its eigenvector."""
    A = model.rhs_jacobian(np.concatenate([q, np.zeros_like(q)]), p)
    ev, V = np.linalg.eig(A)
    cx = np.where(ev.imag > 1e-9 * np.abs(ev).max())[0]
    k = cx[int(np.argmax(ev[cx].real))]
    return complex(ev[k]), V[:, k]


def locate_edge(model, p, rpm_top: float, rpm_floor: float, step: float = 0.04, system: HopfSystem | None = None,
                design=("m_b", "R_b", "c_b")) -> Edge:
    """Scan the balanced branch from ``rpm_top`` toward ``rpm_floor`` (down, or up when
    rpm_floor > rpm_top) by relative steps ``step``; at the first unstable (or absent) speed,
    solve the Hopf system from the critical pair at the last stable speed (or bisect the
    branch's end).  ``p``: the parameter vector (its Omega is replaced).  kind "below" (or
    "above" scanning up): stable all the way to rpm_floor."""
    lay = eqm.Layout.of(model)
    up = rpm_floor > rpm_top
    q, st = balanced_at(model, _p_at(model, p, rpm_top), lay)
    if q is None:
        return Edge("unstable", rpm_top, note=f"no balanced state at {rpm_top:g} rpm: {st}")
    if not st.stable:
        return Edge("unstable", rpm_top, note=f"the balanced state is unstable at {rpm_top:g} rpm "
                    f"(max Re = {st.max_real:.4g} 1/s)")
    good, q_good = rpm_top, q
    beyond = (lambda r: r >= rpm_floor) if up else (lambda r: r <= rpm_floor)
    while not beyond(good):
        nxt = min(rpm_floor, good * (1 + step)) if up else max(rpm_floor, good * (1 - step))
        q, st = balanced_at(model, _p_at(model, p, nxt), lay)
        if q is None:  # the branch ends between: a fold (the balls meet), by bisection
            a, b = good, nxt
            while abs(b - a) > 0.1:
                mid = 0.5 * (a + b)
                qm, _ = balanced_at(model, _p_at(model, p, mid), lay)
                a, b = (mid, b) if qm is not None else (a, mid)
            return Edge("fold", a, note=f"the balanced branch ends near {a:.1f} rpm")
        if not st.stable:
            return _hopf_between(model, p, lay, good, q_good, nxt, system, design)
        good, q_good = nxt, q
    return Edge("above" if up else "below", rpm_floor, note=f"stable from {rpm_top:g} to {rpm_floor:g} rpm")


def _hopf_between(model, p, lay, good, q_good, bad, system, design) -> Edge:
    """Solve the Hopf system started from the critical pair at ``good`` (stable) with a change
    of stability before ``bad``; bisect the bracket a few times if Newton lands outside it."""
    sysm = system if system is not None else HopfSystem(model, p, design)
    for attempt in range(8):
        lam, v = critical_pair(model, _p_at(model, p, good), q_good)
        y0 = sysm.start(q_good, good, lam, v)
        y, ok, res, _ = sysm.solve(y0, sysm.d_of(p))
        if ok and min(good, bad) - 1e-6 <= sysm.rpm(y) <= max(good, bad) + 1e-6:
            return Edge("hopf", sysm.rpm(y), y, sysm, abs(sysm.omega(y)) / (2 * math.pi), res, w=sysm.w.copy())
        mid = 0.5 * (good + bad)
        qm, st = balanced_at(model, _p_at(model, p, mid), lay)
        if qm is not None and st.stable:
            good, q_good = mid, qm
        else:
            bad = mid
    return Edge("hopf", math.nan, None, sysm, note=f"the Hopf system did not converge between {good:.2f} and "
                f"{bad:.2f} rpm (the crossing may be a real eigenvalue)")
