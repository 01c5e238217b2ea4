"""Passage through the critical speed at constant acceleration: the closed-form slow-passage
asymptotics of a Jeffcott rotor, and the Jeffcott rotor equivalent to the model's lateral mode
(issue 17).  Derivation and accuracy: docs/speed_profiles.md §6.

The Jeffcott rotor (mass m, stiffness k, damping c, imbalance U = m e) in the fixed frame,
z = v + i w (m), driven at the angle theta(t) with Omega = theta', alpha = Omega' constant:

    m z'' + c z' + k z = U (Omega^2 - i alpha) e^{i theta}.

With z = A(t) e^{i theta}, near the critical speed omega = sqrt(k/m) and for a slow passage the
envelope obeys, to leading order (A'' and the alpha terms dropped, Omega = omega + alpha tau),

    A' = -(sigma + i alpha tau) A - i U omega / (2 m),      sigma = c / (2 m),

whose solution from the steady state long before the passage is

    A(tau) = -i (U omega / 2m) e^{i pi/4} sqrt(pi / (2 alpha)) w(-i u),
    u = e^{-i pi/4} sqrt(alpha/2) (tau - i sigma/alpha),

with w the Faddeeva function (``scipy.special.wofz``).  The steady peak of |A| is U omega / (2 m sigma),
so |A| / A_steady depends on kappa = sigma / sqrt(alpha) only.  The first-order correction keeps the
forcing's growth, -i (U omega / 2m)(1 + alpha tau / omega): the equation is linear, and its solution
is A0 (1 + alpha tau / omega) + (alpha / omega) dA0/dsigma (the second term is the memory of the
passage: B = dA0/dsigma solves B' + (sigma + i alpha tau) B = -A0).

>>> r = slow_passage(sigma=12.55, omega=449.9, rate_rpm_s=1000.0)
>>> round(r["peak_ratio"], 3), round(r["speed_shift_rpm"], 1)
(0.945, 115.4)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

RPM = math.pi / 30.0  # rad/s per rpm


def envelope(tau, sigma: float, alpha: float):
    """A(tau) / A_steady of the leading-order envelope (complex, dimensionless; A_steady =
    U omega / 2m sigma), tau (s) from the instant the speed passes omega; sigma (1/s) the decay
    rate, alpha (rad/s^2) the acceleration."""
    from scipy.special import wofz

    u = np.exp(-0.25j * np.pi) * math.sqrt(alpha / 2.0) * (np.asarray(tau, float) - 1j * sigma / alpha)
    return -1j * np.exp(0.25j * np.pi) * sigma * math.sqrt(math.pi / (2.0 * alpha)) * wofz(-1j * u)


def envelope_ratio(tau, sigma: float, alpha: float):
    """|A(tau)| / A_steady of the leading-order envelope (``envelope``)."""
    return np.abs(envelope(tau, sigma, alpha))


def corrected_envelope(tau, sigma: float, alpha: float, omega: float):
    """|A(tau)| / A_steady with the first-order forcing term: A0 (1 + alpha tau / omega) +
    (alpha / omega) dA0/dsigma, A0 = ``envelope`` times A_steady (the derivative by a central
    difference of the closed form, relative step 1e-6)."""
    h = 1e-6 * sigma
    a0 = envelope(tau, sigma, alpha) / sigma  # A0 / (U omega / 2m)
    da0 = (envelope(tau, sigma + h, alpha) / (sigma + h) - envelope(tau, sigma - h, alpha) / (sigma - h)) / (2.0 * h)
    return np.abs(a0 * (1.0 + alpha * np.asarray(tau, float) / omega) + (alpha / omega) * da0) * sigma


def slow_passage(sigma: float, omega: float, rate_rpm_s: float) -> dict:
    """The closed-form peak of a Jeffcott rotor (decay rate ``sigma`` 1/s, critical speed ``omega``
    rad/s) on a linear ramp of ``rate_rpm_s`` rpm/s through omega, to first order in the forcing's
    growth (``corrected_envelope``):

    - ``peak_ratio``: the transient peak over the steady peak of the same approximation;
    - ``speed_shift_rpm``: the speed at the transient peak less the speed of the steady peak;
    - ``leading_peak_ratio``, ``leading_speed_shift_rpm``: the same at leading order;
    - ``kappa`` = sigma / sqrt(alpha) and ``accuracy`` = max(sqrt(alpha), sigma) / omega, the
      passage's width in speed over omega, the order of the terms left out (docs/speed_profiles.md
      §6): each result's relative error is of that order.
    """
    from scipy.optimize import minimize_scalar

    if not (sigma > 0 and omega > 0 and rate_rpm_s > 0):
        raise ValueError("slow_passage needs sigma, omega and the rate > 0")
    alpha = rate_rpm_s * RPM
    width = max(sigma, math.sqrt(alpha)) / alpha  # s: the passage's time scale
    out = {}
    for key, corrected in (("leading", False), ("corrected", True)):
        def g(t, corrected=corrected):
            return corrected_envelope(t, sigma, alpha, omega) if corrected else envelope_ratio(t, sigma, alpha)

        ts = np.linspace(-3.0 * width, 12.0 * width, 3001)
        k = min(max(int(np.argmax(g(ts))), 1), len(ts) - 2)  # the peak lies inside this window
        res = minimize_scalar(lambda t: -float(g(t)), bracket=(ts[k - 1], ts[k], ts[k + 1]), tol=1e-12)
        # the steady curve of the same approximation: (1 + d/omega) sigma / |sigma + i d|, peak at d = sigma^2/omega
        d = sigma**2 / omega if corrected else 0.0
        steady = (1.0 + d / omega) * sigma / abs(sigma + 1j * d) if corrected else 1.0
        out[key] = (float(-res.fun / steady), float((alpha * res.x - d) / RPM))
    return {"rate_rpm_s": float(rate_rpm_s), "kappa": float(sigma / math.sqrt(alpha)),
            "peak_ratio": out["corrected"][0], "speed_shift_rpm": out["corrected"][1],
            "leading_peak_ratio": out["leading"][0], "leading_speed_shift_rpm": out["leading"][1],
            "accuracy": float(max(math.sqrt(alpha), sigma) / omega)}


@dataclass(frozen=True)
class Jeffcott:
    """A Jeffcott rotor: mass (kg), stiffness (N/m), damping (kg/s, on the absolute velocity) and
    imbalance (kg m)."""

    mass: float
    stiffness: float
    damping: float
    imbalance: float

    @property
    def omega(self) -> float:
        """Critical speed (rad/s)."""
        return math.sqrt(self.stiffness / self.mass)

    @property
    def sigma(self) -> float:
        """Decay rate c / 2m (1/s)."""
        return self.damping / (2.0 * self.mass)

    def steady_peak_load(self) -> float:
        """The largest steady bearing load k |z| over speed (N): k U / (2 m zeta sqrt(1 - zeta^2))."""
        zeta = self.sigma / self.omega
        return self.stiffness * self.imbalance / (2.0 * self.mass * zeta * math.sqrt(1.0 - zeta**2))

    def to_dict(self) -> dict:
        return dict(asdict(self), omega_rad_s=self.omega, critical_rpm=self.omega / RPM, sigma_1_s=self.sigma,
                    damping_ratio=self.sigma / self.omega, steady_peak_load_N=self.steady_peak_load())

    def ramp(self, rate_rpm_s: float, lo_rpm: float, hi_rpm: float, rtol: float = 1e-10) -> dict:
        """The equation of motion m z'' + c z' + k z = U (Omega^2 - i alpha) e^(i theta) integrated
        directly on a ramp lo -> hi from the steady state at lo: the peak bearing load k|z| (N), the
        speed there (rpm), the steady peak and its speed on the same grid.  The check of the closed
        form on the rotor it describes.

        Integrated for w = z e^(-i theta), the whirl seen from the rotor (|w| = |z|): m w'' +
        (2 i m Omega + c) w' + (k - m Omega^2 + i (m alpha + c Omega)) w = U (Omega^2 - i alpha), by
        LSODA (Fortran; the Python right-hand side is the only per-step cost).  Measured on the
        report's five ramps: the peaks of DOP853 on z itself (scipy's solve_ivp) to 4e-11, 28x faster."""
        from scipy.integrate import odeint

        m, k, c, U = self.mass, self.stiffness, self.damping, self.imbalance
        alpha, w0 = rate_rpm_s * RPM, lo_rpm * RPM
        t_end = (hi_rpm - lo_rpm) * RPM / alpha

        def f(y, t):
            w, wd = complex(y[0], y[1]), complex(y[2], y[3])
            om = w0 + alpha * t
            wdd = (U * complex(om * om, -alpha) - complex(c, 2 * m * om) * wd
                   - complex(k - m * om * om, m * alpha + c * om) * w) / m
            return [wd.real, wd.imag, wdd.real, wdd.imag]

        z0 = U * w0**2 / (k - m * w0**2 + 1j * c * w0)  # steady: w = z0 at theta = 0, w' = 0
        n = int(t_end * 40 * hi_rpm / 60.0) + 2  # 40 points per revolution, as the model's runs
        ts = np.linspace(0.0, t_end, n)
        ys = odeint(f, [z0.real, z0.imag, 0.0, 0.0], ts, rtol=rtol, atol=1e-12 * abs(z0), mxstep=100_000)
        load = k * np.hypot(ys[:, 0], ys[:, 1])
        rpm = (w0 + alpha * ts) / RPM
        i = int(np.argmax(load))
        om = rpm * RPM
        steady = k * U * om**2 / np.abs(k - m * om**2 + 1j * c * om)
        j = int(np.argmax(steady))
        return {"rate_rpm_s": float(rate_rpm_s), "peak_bearing_load_N": float(load[i]), "rpm_at_peak": float(rpm[i]),
                "steady_peak_load_N": float(steady[j]), "steady_peak_rpm": float(rpm[j])}


def lateral_mode(cfg, rpm: float) -> tuple[float, float]:
    """(fixed-frame frequency omega_n rad/s, decay rate sigma 1/s) of the forward lateral (hub)
    mode of the no-AB rotor ``cfg`` at ``rpm``: the eigenpair of the linearisation about its
    equilibrium with the largest hub share whose hub motion is mostly forward.  In the rotating
    frame its eigenvalue is -sigma + i (omega_n - Omega)."""
    from ..engine import analysis

    model, p, e, _ = analysis.reference_equilibrium(cfg, rpm)
    if not e.converged:
        raise analysis.eqm_failure(e, rpm)
    A = model.rhs_jacobian(np.concatenate([e.q, np.zeros_like(e.q)]), p)
    ev, vec = np.linalg.eig(A)
    a, b = vec[model.coordinates.index("v_h")], vec[model.coordinates.index("w_h")]
    share = np.hypot(np.abs(a), np.abs(b)) / np.linalg.norm(vec[: model.n_dof], axis=0)
    fwd = np.abs(a + 1j * b) / (np.abs(a + 1j * b) + np.abs(a - 1j * b))
    # a forward-whirling mode: e^{lam t} in the rotating frame, the hub's a + i b component dominant
    k = int(np.argmax(np.where(fwd > 0.9, share, -1.0)))
    if fwd[k] <= 0.9:
        raise RuntimeError(f"no forward lateral mode at {rpm} rpm")
    omega = rpm * RPM
    return float(omega + ev[k].imag), float(-ev[k].real)


def imbalance(model, p) -> float:
    """|first moment of the rotor's mass about the axis| (kg m): the present blades, each
    m_i L_i (R_h + L_i / 2) at its azimuth psi_i, and the hub's offset m_h e_cc.  With a blade lost
    this is that blade's moment; the blades taken as straight."""
    v = dict(zip(model.parameter_names, map(float, p)))
    total = v["m_h"] * v["e_cc"] * 1j  # e_cc lies along h2
    for name in model.parameter_names:
        if name.startswith("psi_"):
            b = name[4:]
            L, mu = v[f"L_{b}"], v[f"m_{b}"]
            total += mu * L * (v["R_h"] + 0.5 * L) * np.exp(1j * v[name])
    return float(abs(total))


def equivalent_jeffcott(cfg, critical_rpm: float, offset: float = 0.05) -> Jeffcott:
    """The Jeffcott rotor of the no-AB rotor ``cfg``'s first lateral mode.

    omega_n and sigma are those of the forward lateral mode (``lateral_mode``), the mean of their
    values at (1 -+ offset) ``critical_rpm``: at the crossing itself the rotating-frame pair is
    (nearly) real and the mode is not told from its partner.  The stiffness is the bearing's k_s,
    the mass k_s / omega_n^2 (the modal mass seen at the hub; the blades' bending modes lie far
    above, so the blades move with it), the damping 2 m sigma, and the imbalance ``imbalance``."""
    from ..engine import analysis

    (w_lo, s_lo) = lateral_mode(cfg, (1.0 - offset) * critical_rpm)
    (w_hi, s_hi) = lateral_mode(cfg, (1.0 + offset) * critical_rpm)
    omega_n, sigma = 0.5 * (w_lo + w_hi), 0.5 * (s_lo + s_hi)
    model = analysis.model_of(cfg.structure)
    p = cfg.parameters(critical_rpm, cfg.structure.present)
    k_s = float(p[model.parameter_names.index("k_s")])
    mass = k_s / omega_n**2
    return Jeffcott(mass, k_s, 2.0 * mass * sigma, imbalance(model, p))
