"""Prescribed speed histories Omega(t) for the integrator (issue 17).

A profile gives the drive speed Omega(t) (rad/s) and its rate Omega_dot(t) (rad/s^2) at any
time t >= 0 of the run; the integrator writes both into the parameter vector inside f(t, x),
so the speed changes continuously, not between phases.  Omega_dot enters Lagrange's equations
through the parameter ``Omega_dot`` (``derive/components.py``: the d/dt of dT/dq_d along a varying
speed).  Every profile is C^1 between its ``breaks`` (where Omega_dot may jump: the end of a
ramp), which the integrator takes as critical times.

- ``Ramp(from, to, rate)``: linear from ``from`` to ``to`` rpm at ``rate`` rpm/s (its sign
  taken from the direction), constant after ``to`` is reached.
- ``Coast(from, tau)``: exponential decay Omega(t) = Omega_0 exp(-t / tau).
- ``Table(t, rpm)``: the pairs joined by a monotone cubic (PCHIP, continuous first derivative,
  no overshoot between points, so the speed never dips below the table's smallest value),
  constant before the first and after the last time.

``parse(spec)`` reads the command line's ``ramp:FROM:TO:RATE``, ``coast:FROM:TAU``,
``table:FILE`` (errors are ``ProfileError``, exit 2, one line each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SettingError


class ProfileError(SettingError):
    """A speed profile or drive that cannot be used (exit 2, one line)."""

RPM = 2 * math.pi / 60.0  # rad/s per rpm
#: The driver's law kinds (``templates/sundials_driver.c``, ``law_t``)
LAW_PPOLY, LAW_EXP, LAW_LINEAR = 1, 2, 3
MAX_RPM = 1e6  # far beyond any rotor of this model; a guard against a unit slip or overflow
MAX_TABLE_BYTES = 1 << 20


def ppoly_law(f) -> tuple[int, np.ndarray]:
    """A scipy PPoly of cubics (``PchipInterpolator``) as the driver's held piecewise law (``Profile.law``):
    its breaks and, per piece, the coefficients in s - x_k, highest first (PPoly's ``c[:, k]``)."""
    return LAW_PPOLY, np.concatenate([[len(f.x) - 1], f.x, np.asarray(f.c).T.ravel()])


class Profile:
    """A speed history; subclasses define ``omega(t)`` and ``omega_dot(t)`` (rad/s, rad/s^2)."""

    breaks: tuple[float, ...] = ()

    def omega(self, t: float) -> float:
        raise NotImplementedError

    def omega_dot(self, t: float) -> float:
        raise NotImplementedError

    def rpm(self, t) -> np.ndarray | float:
        """The speed in rpm at ``t`` (a scalar or an array of times)."""
        if np.ndim(t):
            return np.array([self.omega(float(s)) for s in t]) / RPM
        return self.omega(float(t)) / RPM

    @property
    def start_rpm(self) -> float:
        return self.rpm(0.0)

    def max_rpm(self, t_end: float) -> float:
        """The largest speed on [0, t_end] (for the output grid)."""
        ts = np.r_[np.linspace(0.0, t_end, 201), [b for b in self.breaks if b <= t_end]]
        return float(np.max(np.abs(self.rpm(ts))))

    def law(self) -> tuple[int, np.ndarray]:
        """Omega(t) in the form the direct integrators evaluate in C (``templates/sundials_driver.c``,
        ``law_t``): (LAW_PPOLY, [m, x_0 .. x_m, then c3, c2, c1, c0 of each piece]) for a piecewise cubic
        in t - x_k held at its end values outside [x_0, x_m], or (LAW_EXP, [omega_0, tau]) for
        omega_0 e^(-t/tau); rad/s.  A profile without one runs on LSODA only."""
        raise NotImplementedError(f"{type(self).__name__} has no law the direct integrators evaluate")

    def apply(self, p: np.ndarray, i_omega: int, i_omega_dot: int):
        """``p_at(t)``: a copy of ``p`` with the speed and its rate of time t (one buffer, rewritten:
        the caller uses each vector before asking for the next)."""
        buf = np.array(p, dtype=float)

        def p_at(t: float) -> np.ndarray:
            buf[i_omega] = self.omega(t)
            buf[i_omega_dot] = self.omega_dot(t)
            return buf

        return p_at


@dataclass(frozen=True)
class Ramp(Profile):
    """Linear ramp: ``from_rpm`` to ``to_rpm`` at ``rate`` rpm/s (> 0), then constant."""

    from_rpm: float
    to_rpm: float
    rate: float

    @property
    def duration(self) -> float:
        return abs(self.to_rpm - self.from_rpm) / self.rate

    @property
    def breaks(self) -> tuple[float, ...]:
        return (self.duration,)

    @property
    def start_rpm(self) -> float:
        return self.from_rpm

    def omega(self, t: float) -> float:
        if t >= self.duration:
            return self.to_rpm * RPM
        return (self.from_rpm + math.copysign(self.rate, self.to_rpm - self.from_rpm) * max(t, 0.0)) * RPM

    def omega_dot(self, t: float) -> float:
        if t >= self.duration or self.to_rpm == self.from_rpm:
            return 0.0
        return math.copysign(self.rate, self.to_rpm - self.from_rpm) * RPM

    def law(self) -> tuple[int, np.ndarray]:
        # one piece from t = -1 s, so that t = 0 is inside it (the rate there is the ramp's, as omega_dot's)
        slope = self.omega_dot(0.0) if self.duration > 0 else 0.0
        return LAW_PPOLY, np.array([1.0, -1.0, self.duration, 0.0, 0.0, slope, self.from_rpm * RPM - slope])


@dataclass(frozen=True)
class Coast(Profile):
    """Exponential coast-down from ``from_rpm`` with time constant ``tau`` (s)."""

    from_rpm: float
    tau: float

    @property
    def start_rpm(self) -> float:
        return self.from_rpm

    def omega(self, t: float) -> float:
        return self.from_rpm * RPM * math.exp(-max(t, 0.0) / self.tau)

    def omega_dot(self, t: float) -> float:
        return -self.omega(t) / self.tau

    def law(self) -> tuple[int, np.ndarray]:
        return LAW_EXP, np.array([self.from_rpm * RPM, self.tau])


class Table(Profile):
    """(t, rpm) pairs joined by PCHIP (C^1, monotone between points); constant outside."""

    def __init__(self, t, rpm, source: str = "table"):
        from scipy.interpolate import PchipInterpolator

        self.t, self.rpm_values, self.source = np.asarray(t, float), np.asarray(rpm, float), source
        self._f = PchipInterpolator(self.t, self.rpm_values * RPM, extrapolate=False)
        self._df = self._f.derivative()
        self.breaks = (float(self.t[0]), float(self.t[-1]))

    @property
    def start_rpm(self) -> float:
        return float(self.rpm_values[0])

    def omega(self, t: float) -> float:
        if t <= self.t[0]:
            return float(self.rpm_values[0] * RPM)
        if t >= self.t[-1]:
            return float(self.rpm_values[-1] * RPM)
        return float(self._f(t))

    def omega_dot(self, t: float) -> float:
        if t <= self.t[0] or t >= self.t[-1]:
            return 0.0
        return float(self._df(t))

    def law(self) -> tuple[int, np.ndarray]:
        return ppoly_law(self._f)

    def __repr__(self) -> str:
        return f"Table({self.source!r}, {len(self.t)} points)"


# -- parsing -----------------------------------------------------------------------------------------


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ProfileError(f"--speed-profile {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ProfileError(f"--speed-profile {spec!r}: {what} must be finite, got {text!r}")
    return v


def _speed(text: str, what: str, spec: str) -> float:
    v = _number(text, what, spec)
    if not 0 <= v <= MAX_RPM:
        raise ProfileError(f"--speed-profile {spec!r}: {what} must lie in 0..{MAX_RPM:g} rpm, got {text}")
    return v


def parse(spec: str) -> Profile:
    """The profile of a command-line SPEC: ``ramp:FROM:TO:RATE`` (rpm, rpm, rpm/s), ``coast:FROM:TAU``
    (rpm, s) or ``table:FILE`` (two columns: time in s, speed in rpm)."""
    kind, _, rest = spec.partition(":")
    fields = rest.split(":") if rest else []
    if kind == "ramp":
        if len(fields) != 3:
            raise ProfileError(f"--speed-profile {spec!r}: a ramp is ramp:FROM:TO:RATE (rpm, rpm, rpm/s)")
        a, b = _speed(fields[0], "FROM", spec), _speed(fields[1], "TO", spec)
        rate = _number(fields[2], "RATE", spec)
        if not rate > 0:
            raise ProfileError(f"--speed-profile {spec!r}: RATE must be > 0 rpm/s (the direction is FROM -> TO), "
                            f"got {fields[2]}")
        return Ramp(a, b, rate)
    if kind == "coast":
        if len(fields) != 2:
            raise ProfileError(f"--speed-profile {spec!r}: a coast-down is coast:FROM:TAU (rpm, s)")
        a, tau = _speed(fields[0], "FROM", spec), _number(fields[1], "TAU", spec)
        if not tau > 0:
            raise ProfileError(f"--speed-profile {spec!r}: TAU must be > 0 s, got {fields[1]}")
        return Coast(a, tau)
    if kind == "table":
        if not rest:
            raise ProfileError(f"--speed-profile {spec!r}: a table is table:FILE (two columns: s, rpm)")
        return read_table(rest)
    raise ProfileError(f"--speed-profile {spec!r}: unknown kind {kind!r}; use ramp:FROM:TO:RATE, coast:FROM:TAU "
                    "or table:FILE")


def read_pairs(path: str, what: str, units: tuple[str, str]) -> np.ndarray:
    """(n, 2) numbers of a two-column text file (whitespace or commas, ``#`` comments): a regular
    file of at most 1 MiB with at least two rows; errors name the file and the line."""
    from ...files import read_fd
    import os
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as e:
        raise ProfileError(f"{what} {path!r}: cannot read it ({e.strerror or e})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ProfileError(f"{what} {path!r} is not a regular file")
        try:
            text = read_fd(fd, MAX_TABLE_BYTES).decode("utf-8")
        except UnicodeDecodeError:
            raise ProfileError(f"{what} {path!r} is not UTF-8 text") from None
        except OSError as e:
            raise ProfileError(f"{what} {path!r}: cannot read it ({e.strerror or e}; the limit is 1 MiB)") from None
    finally:
        os.close(fd)
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").split()
        if not line:
            continue
        if len(line) != 2:
            raise ProfileError(f"{what} {path!r} line {n}: expected two numbers ({units[0]}, {units[1]}), "
                            f"got {len(line)} fields")
        try:
            row = [float(v) for v in line]
        except ValueError:
            raise ProfileError(f"{what} {path!r} line {n}: not a number in {' '.join(line)[:60]!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise ProfileError(f"{what} {path!r} line {n}: values must be finite")
        rows.append(row)
    if len(rows) < 2:
        raise ProfileError(f"{what} {path!r}: needs at least two rows ({units[0]}, {units[1]}), found {len(rows)}")
    return np.array(rows)


def read_table(path: str) -> Table:
    data = read_pairs(path, "speed table", ("s", "rpm"))
    t, rpm = data[:, 0], data[:, 1]
    if t[0] != 0:
        raise ProfileError(f"speed table {path!r}: the first time must be 0 s (the start of the run), got {t[0]:g}")
    if np.any(np.diff(t) <= 0):
        raise ProfileError(f"speed table {path!r}: times must increase strictly")
    if np.any(rpm < 0) or np.any(rpm > MAX_RPM):
        raise ProfileError(f"speed table {path!r}: speeds must lie in 0..{MAX_RPM:g} rpm")
    return Table(t, rpm, source=str(Path(path).name))
