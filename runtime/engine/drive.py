"""The drive: the torque that holds a prescribed speed, the energy balance, and a drive with
limited power (the Sommerfeld effect), issue 17.

The drive angle theta (theta_d = Omega) turns the far end of the shaft; the hub turns at
theta + phi, phi the shaft's elastic twist (``derive/components.py``).  T depends on theta_d and
phi_d only through their sum, the shaft spring and damper on phi and phi_d alone, and a virtual
rotation of theta moves every point as one of phi does (same drag lever).  Lagrange's equation of
theta is therefore the twist's less the shaft's own terms:

    E_theta = E_phi - k_t phi - c_t phi_d,

and along a motion (E_phi = 0) the torque the drive must deliver to hold its history is

    tau_drive = E_theta = -(k_t phi + c_t phi_d)      (N m),

the shaft's reaction: it needs no new generated function, only the state.  The rotor's polar
inertia enters the drive through the shaft, since the twist equation holds it.

A limited-power drive makes theta a degree of freedom with its own inertia J_m (the motor's
rotor and coupling, not the bladed rotor's, which is in the model):

    J_m Omega_dot = tau_m(Omega) - c_r Omega + k_t phi + c_t phi_d,

tau_m the motor's torque-speed characteristic (linear tau_0 (1 - Omega / Omega_0), or a table of
(rpm, N m)) and c_r Omega a resisting torque (bearing friction, windage of the drive).  Omega_dot
is explicit in the state (no mass-matrix coupling), so the augmented state is y = [x; Omega]
(2N + 1) and its right-hand side is the compiled rhs at p(Omega, Omega_dot(y)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .speed import RPM, ProfileError, read_pairs
from .config import MAX_DRIVE_TORQUE
from .simulate import Phase, check_grid, grid_step, integrate_phase, remove_blade
from .tolerances import empty_phase, state_scale

OMEGA_SCALE = 1e3  # rad/s: the characteristic magnitude of the speed state (absolute tolerance)


def drive_torque(model, x: np.ndarray, p: np.ndarray) -> float:
    """The torque (N m) the drive delivers to the shaft at state ``x`` (see the module docstring)."""
    names = model.parameter_names
    n = model.n_dof
    i = model.index("phi")
    return -(p[names.index("k_t")] * x[i] + p[names.index("c_t")] * x[n + i])


DISSIPATION = ("c_s", "c_t", "xi", "c_b")  # the parameters of the Rayleigh function D
DRAG = ("c_d",)  # of the drag's generalised forces Q


def powers(model, x: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    """(P_drive, P_diss, P_drag), W, at state ``x`` with the speed and its rate in ``p``.

    P_drive = tau_drive Omega.  P_diss = sum over every velocity (q_d and theta_d = Omega) of
    velocity x dD/d(velocity) >= 0, and P_drag = the power of the drag forces (<= 0 for a rotor
    turning into still air), both from the compiled residual: the damping and drag parameters
    appear only in D and Q, so E(p) - E(p with them zero) is dD/dq_d - Q, and the theta row is the
    phi row less c_t phi_d.  Then d(T + V)/dt = P_drive - P_diss + P_drag along a motion.
    """
    names = model.parameter_names
    n = model.n_dof
    q, qd = x[:n], x[n:]
    zero = np.zeros(n)
    no_drag = p.copy()
    no_drag[[names.index(k) for k in DRAG]] = 0.0
    none = no_drag.copy()
    none[[names.index(k) for k in DISSIPATION]] = 0.0
    e = model.dynamic_residual(q, qd, zero, p)
    e_nodrag = model.dynamic_residual(q, qd, zero, no_drag)
    e_none = model.dynamic_residual(q, qd, zero, none)
    i = model.index("phi")
    omega = p[names.index("Omega")]
    dD = e_nodrag - e_none  # dD/dq_d
    minus_Q = e - e_nodrag  # -Q_drag
    c_t_phi_d = p[names.index("c_t")] * qd[i]
    p_diss = float(qd @ dD + omega * (dD[i] - c_t_phi_d))
    p_drag = float(-(qd @ minus_Q + omega * minus_Q[i]))
    return drive_torque(model, x, p) * omega, p_diss, p_drag


# -- the motor --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motor:
    """A motor torque-speed characteristic with the drive's inertia and resisting torque.

    Linear: ``tau0`` (N m, stall torque) and ``rpm0`` (no-load speed); or ``table``: (rpm, N m)
    pairs joined by PCHIP (C^1), held constant beyond its ends.  ``J_m`` (kg m^2) the drive's
    inertia, ``c_r`` (N m s) the resisting torque per rad/s.
    """

    tau0: float = 0.0
    rpm0: float = 0.0
    J_m: float = 1e-4
    c_r: float = 0.0
    table: tuple = field(default=(), compare=False)
    source: str = ""

    def __post_init__(self):
        if self.table:
            from scipy.interpolate import PchipInterpolator

            rpm, tau = np.asarray(self.table[0], float), np.asarray(self.table[1], float)
            f = PchipInterpolator(rpm * RPM, tau, extrapolate=False)
            object.__setattr__(self, "_f", f)
            object.__setattr__(self, "_df", f.derivative())

    @property
    def top_rpm(self) -> float:
        """A speed the drive does not exceed when driving (for the output grid): the no-load speed,
        or the table's last speed."""
        return float(self.table[0][-1]) if self.table else self.rpm0

    def torque(self, omega: float) -> float:
        """tau_m(Omega), N m."""
        if self.table:
            lo, hi = self.table[0][0] * RPM, self.table[0][-1] * RPM
            w = min(max(omega, lo), hi)
            return float(self._f(w)) if lo < w < hi else float(self.table[1][0] if w <= lo else self.table[1][-1])
        return self.tau0 * (1.0 - omega / (self.rpm0 * RPM))

    def torque_slope(self, omega: float) -> float:
        """d tau_m / d Omega, N m s."""
        if self.table:
            lo, hi = self.table[0][0] * RPM, self.table[0][-1] * RPM
            return float(self._df(omega)) if lo < omega < hi else 0.0
        return -self.tau0 / (self.rpm0 * RPM)

    def law(self) -> tuple[int, np.ndarray]:
        """tau_m(Omega) in the form the direct integrators evaluate in C (``speed.Profile.law``):
        the table's PCHIP pieces, held beyond its ends, or the line tau0 - (tau0 / Omega_0) Omega."""
        from .speed import LAW_LINEAR, ppoly_law

        if self.table:
            return ppoly_law(self._f)
        return LAW_LINEAR, np.array([self.tau0, -self.tau0 / (self.rpm0 * RPM)])

    def describe(self) -> dict:
        base = {"J_m_kg_m2": self.J_m, "c_r_N_m_s": self.c_r}
        if self.table:
            return {"kind": "motor-table", "table": self.source, **base}
        return {"kind": "motor", "tau0_N_m": self.tau0, "rpm0": self.rpm0, **base}


def parse_drive(spec: str, J_m: float, c_r: float) -> Motor:
    """``motor:TAU0:RPM0`` (N m, rpm) or ``motor-table:FILE`` (two columns: rpm, N m)."""
    kind, _, rest = spec.partition(":")
    if kind == "motor":
        parts = rest.split(":") if rest else []
        if len(parts) != 2:
            raise ProfileError(f"--drive {spec!r}: a linear motor is motor:TAU0:RPM0 (stall torque N m, no-load rpm)")
        try:
            tau0, rpm0 = float(parts[0]), float(parts[1])
        except ValueError:
            raise ProfileError(f"--drive {spec!r}: TAU0 and RPM0 must be numbers") from None
        if not (math.isfinite(tau0) and 0 < tau0 <= MAX_DRIVE_TORQUE):
            raise ProfileError(f"--drive {spec!r}: TAU0 must be a torque in (0, {MAX_DRIVE_TORQUE:g}] N m "
                               f"(MAX_DRIVE_TORQUE), got {parts[0]}")
        if not (math.isfinite(rpm0) and 0 < rpm0 <= 1e6):
            raise ProfileError(f"--drive {spec!r}: RPM0 must lie in (0, 1e6] rpm, got {parts[1]}")
        return Motor(tau0, rpm0, J_m, c_r)
    if kind == "motor-table":
        if not rest:
            raise ProfileError(f"--drive {spec!r}: a motor table is motor-table:FILE (two columns: rpm, N m)")
        data = read_pairs(rest, "motor table", ("rpm", "N m"))
        if np.any(np.diff(data[:, 0]) <= 0) or data[0, 0] < 0:
            raise ProfileError(f"motor table {rest!r}: speeds must be >= 0 and increase strictly")
        from .config import MAX_RPM

        if data[-1, 0] > MAX_RPM:
            raise ProfileError(f"motor table {rest!r}: speeds must lie in 0..{MAX_RPM:g} rpm")
        bad = np.flatnonzero(np.abs(data[:, 1]) > MAX_DRIVE_TORQUE)
        if bad.size:
            raise ProfileError(f"motor table {rest!r}: torque {data[bad[0], 1]:g} N m at {data[bad[0], 0]:g} rpm is out "
                               f"of range: every torque must lie in [-{MAX_DRIVE_TORQUE:g}, {MAX_DRIVE_TORQUE:g}] N m "
                               "(MAX_DRIVE_TORQUE)")
        return Motor(J_m=J_m, c_r=c_r, table=(tuple(data[:, 0]), tuple(data[:, 1])), source=rest)
    raise ProfileError(f"--drive {spec!r}: unknown kind {kind!r}; use motor:TAU0:RPM0 or motor-table:FILE")


class DrivenModel:
    """The rotor with its drive speed as one more state: y = [x; Omega] (2N + 1).

    ``rhs(y, p)`` and ``rhs_jacobian(y, p)`` have the calling convention of ``CompiledModel`` (for
    ``simulate.integrate_phase``); ``p`` is the rotor's parameter vector (its Omega and Omega_dot are
    overwritten from y).  The Jacobian is exact in x (the compiled one) and takes d/dOmega and
    d/dOmega_dot of the compiled rhs by differences (rhs is linear in Omega_dot, so that one is exact).
    """

    def __init__(self, model, motor: Motor):
        self.model, self.motor = model, motor
        names = model.parameter_names
        self.i_om, self.i_od = names.index("Omega"), names.index("Omega_dot")
        self.i_kt, self.i_ct = names.index("k_t"), names.index("c_t")
        self.n = model.n_dof
        self.i_phi = model.index("phi")
        self.coordinates = model.coordinates
        self._p = None

    def omega_dot(self, y: np.ndarray, p: np.ndarray) -> float:
        n, i = self.n, self.i_phi
        om = y[-1]
        shaft = p[self.i_kt] * y[i] + p[self.i_ct] * y[n + i]  # k_t phi + c_t phi_d: the shaft's pull on the drive
        return (self.motor.torque(om) - self.motor.c_r * om + shaft) / self.motor.J_m

    def parameters(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        pp = np.array(p, dtype=float)
        pp[self.i_om] = y[-1]
        pp[self.i_od] = self.omega_dot(y, p)
        return pp

    def rhs(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        pp = self.parameters(y, p)
        return np.r_[self.model.rhs(y[:-1], pp), pp[self.i_od]]

    def rhs_jacobian(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        n2 = 2 * self.n
        x = y[:-1]
        pp = self.parameters(y, p)
        A = self.model.rhs_jacobian(x, pp)
        f0 = self.model.rhs(x, pp)
        p1 = pp.copy()
        p1[self.i_od] += 1.0
        df_dod = self.model.rhs(x, p1) - f0  # exact: rhs is affine in Omega_dot
        h = 1e-6 * max(abs(pp[self.i_om]), 1.0)
        pa, pb = pp.copy(), pp.copy()
        pa[self.i_om] += h
        pb[self.i_om] -= h
        df_dom = (self.model.rhs(x, pa) - self.model.rhs(x, pb)) / (2 * h)
        dod_dx = np.zeros(n2)
        dod_dx[self.i_phi] = p[self.i_kt] / self.motor.J_m
        dod_dx[self.n + self.i_phi] = p[self.i_ct] / self.motor.J_m
        dod_dom = (self.motor.torque_slope(y[-1]) - self.motor.c_r) / self.motor.J_m
        J = np.empty((n2 + 1, n2 + 1))
        J[:n2, :n2] = A + np.outer(df_dod, dod_dx)
        J[:n2, n2] = df_dom + df_dod * dod_dom
        J[n2, :n2] = dod_dx
        J[n2, n2] = dod_dom
        return J


def simulate_driven(load_model, structure, p_of, x0, omega0: float, t_end: float, events, motor: Motor,
                    points_per_rev: int = 40, rtol: float = 1e-6, progress=None, integrator: str | None = None) -> list[Phase]:
    """Run the phases with the speed a state driven by ``motor`` (``simulate.simulate``'s arguments;
    ``omega0`` the starting speed, rad/s).  Each phase's ``rpm`` is the speed along it.  ``integrator``:
    "cvodes-direct" (the default: ``DrivenModel``'s equations in C, ``direct.integrate_driven_phase``)
    or "lsoda" (``DrivenModel`` called from Python)."""
    from .simulate import resolve_integrator

    integrator = resolve_integrator(integrator, driven=True)
    if integrator != "lsoda":
        from . import direct

        direct.driver()  # SettingError now, before any phase
    events = sorted(events, key=lambda e: e.time)
    top = max(motor.top_rpm, omega0 / RPM)
    dt = grid_step(top, points_per_rev)
    check_grid(t_end, dt, len(np.asarray(x0)) + 1, top, points_per_rev)
    phases: list[Phase] = []
    st, x, om, t0, lost = structure, np.asarray(x0, float), float(omega0), 0.0, []
    for k, t1 in enumerate([e.time for e in events] + [t_end]):
        model = load_model(st)
        p = p_of(model)
        driven = DrivenModel(model, motor)
        y = np.r_[x, om]
        if not empty_phase(t0, t1, dt):
            atol = rtol * np.r_[state_scale(model.coordinates), OMEGA_SCALE]
            if integrator == "lsoda":
                t, ys, n_rhs, n_jac = integrate_phase(driven, p, y, t0, t1, dt, rtol, atol, progress=progress)
            else:
                t, ys, n_rhs, n_jac, _ = direct.integrate_driven_phase(model, p, y, t0, t1, dt, rtol, atol, motor,
                                                                        progress=progress)
        else:
            t, ys, n_rhs, n_jac = np.array([t0]), y[None, :], 0, 0
        xs, oms = np.ascontiguousarray(ys[:, :-1]), ys[:, -1]
        if integrator == "lsoda" or len(xs) < 2:
            out = [model.outputs(xi, driven.parameters(yi, p)) for xi, yi in zip(xs, ys)]
            load = np.array([o[0] for o in out], dtype=float).reshape(-1)
            tips = np.array([np.atleast_1d(o[1]) for o in out], dtype=float)
        else:  # the outputs (bearing load, tips) do not depend on the speed: one call of the driver
            load, tips = direct.outputs_on_grid(model, p, xs)
            load = load.reshape(-1)
        phases.append(Phase(t0, t1, list(lost), list(model.coordinates), t, xs, load, tips, list(st.present),
                            n_rhs, n_jac, rpm=oms / RPM))
        if k < len(events):
            blade = events[k].blade
            x = remove_blade(model.coordinates, xs[-1], blade)
            om = float(oms[-1])
            lost.append(blade)
            st = st.without(blade)
            t0 = t1
    return phases


def rest_state(model) -> np.ndarray:
    """The rotor at rest: every coordinate and rate zero, the balls evenly spaced from h2 (their
    net force zero)."""
    x = np.zeros(2 * model.n_dof)
    balls = [i for i, c in enumerate(model.coordinates) if c.startswith("phi_b")]
    for k, i in enumerate(balls):
        x[i] = 2 * math.pi * k / len(balls)
    return x


# -- configuration-level entry points ---------------------------------------------------------------


def motor_of(cfg, spec: str | None = None, J_m: float | None = None, c_r: float | None = None) -> Motor | None:
    """The motor of ``cfg``'s [drive] section, with a command-line ``spec`` (``parse_drive``) and
    ``J_m``, ``c_r`` overriding it; None when neither names a motor (the speed is prescribed)."""
    d = cfg["drive"]
    J_m = d["inertia"] if J_m is None else J_m
    c_r = d["resisting"] if c_r is None else c_r
    if not (math.isfinite(J_m) and J_m > 0):
        raise ProfileError(f"--drive-inertia must be a finite J_m > 0 kg m^2, got {J_m!r}")
    if not (math.isfinite(c_r) and c_r >= 0):
        raise ProfileError(f"--drive-resisting must be a finite c_r >= 0 N m s, got {c_r!r}")
    if spec is not None:
        return parse_drive(spec, J_m, c_r)
    if d["stall_torque"] > 0:
        return Motor(d["stall_torque"], d["no_load_rpm"], J_m, c_r)
    return None


def run_driven(cfg, x0, rpm0: float, t_end: float, events, motor: Motor, progress: bool = False,
               rtol: float = 1e-6, points_per_rev: int = 40, integrator: str | None = None) -> list[Phase]:
    """The phases of a run of ``cfg`` driven by ``motor`` from state ``x0`` at ``rpm0`` (the arguments
    checked as ``simulate.run``'s)."""
    import sys

    from .analysis import model_of
    from .config import check_rpm, check_rtol, check_t_end
    from .simulate import check_events

    rpm0, t_end, rtol = check_rpm(rpm0, "rpm"), check_t_end(t_end), check_rtol(rtol)
    events = check_events(events, t_end, cfg)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=t_end, unit="s", desc="simulate (driven)", file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s [{elapsed}<{remaining}]")
    try:
        step = (lambda dt: bar.update(max(0.0, min(dt, bar.total - bar.n)))) if bar else None
        return simulate_driven(model_of, cfg.structure, lambda m: cfg.parameters(rpm0, m.structure.present), x0,
                               rpm0 * RPM, t_end, events, motor, points_per_rev, rtol, step, integrator)
    finally:
        if bar:
            bar.close()
