"""SUNDIALS called directly from C on the compiled model: the integrators "cvodes-direct" and "idas-direct".

The driver (``templates/sundials_driver.c``, model independent) is compiled once per machine into
the cache (``<cache>/bin/sundials-driver-<key>/``, keyed like a model library: the hash of its C,
the compiler, flags and linked libraries), linked statically with SUNDIALS 7.9 (CVODES, IDAS) from
the SUNDIALS team's PyPI wheel ``sundials4py``, whose headers and libraries are found in the installed
distribution at run time (``sundials_paths``).  Python passes it the addresses of the model library's CasADi C API
(``CFunction.addresses``); one call integrates a whole phase with dense output on the grid, so no
Python, ctypes or CasADi runs between steps.

- ``integrate_phase`` (CVODES): x' = f(x, p), BDF with Newton on the compiled df/dx (dense LU),
  absolute tolerance ``rtol * state_scale`` per state, as LSODA's.
- ``integrate_phase_idas`` (IDAS): the residual form F(y, y') = [q' - q_d; E(q, q_d, q_d')] = 0 on
  y = x = [q; q_d]; the Newton systems with [cj I, -I; dE/dq, dE/dq_d + cj M] are reduced to the
  N x N K = dE/dq + cj dE/dq_d + cj^2 M (compiled dE/dq, dE/dq_d and M) and solved by the Schur
  complement on the hub of K's block-arrow (options "newton": "arrow"), so a step costs O(blades),
  not O(N^3); "dense" factors K whole.
- ``cvodes(..., tangents=...)``: x(t) and the state-transition matrix applied to tangent vectors,
  S' = (df/dx) S (forward sensitivities, staggered, left out of the error test), for shooting
  (``dynamics.flow(method="direct")``).

State order: ``CompiledModel.coordinates``, x = [q; q_d].  Without sundials4py or a C compiler these
integrators raise ``SettingError`` with one line saying what is missing (once per process: a failed
build is not retried); nothing else changes.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib.metadata
import re
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

from ... import keys
from ...artifacts import DRIVER_CFLAGS, DRIVER_LIBRARY, DRIVER_LIBS, DRIVER_SOURCE, SUNDIALS_DISTRIBUTION
from . import cache
from .build import BuildError
from .errors import IntegrationError, SettingError
from .sundials import Stats
from .tolerances import phase_grid, state_scale

#: Settings of both integrators.  BDF capped at order 3 as in ``sundials.DEFAULT_OPTIONS`` (the
#: blades' lightly damped modes sit near the imaginary axis, outside BDF-4/5's stability wedges).
#: "method": "adams" (CVODES only; order up to 12 unless "max_order" is given) is Adams-Moulton with
#: fixed-point iteration, no Jacobian: on the Table 3 run it took 2x BDF-3's steps (111173 against
#: 64632) and more time (measured 2026-12-15).
#: "newton" (IDAS only): how the Newton systems are solved.  Both eliminate the velocity corrections
#: and solve with the N x N K = dE/dq + cj dE/dq_d + cj^2 M: "arrow" by the Schur complement on the
#: hub of K's block-arrow (each blade and ball couples to the hub only), "dense" by one LU of K (the
#: same code with the whole of q as the hub; for models whose K is not block-arrow, and for tests).
DEFAULT_OPTIONS = {"method": "bdf", "max_order": 3, "max_steps": 10_000_000, "max_step": 0.0, "newton": "arrow"}
NEWTON_SOLVERS = ("arrow", "dense")

_D, _P = ctypes.c_double, ctypes.POINTER(ctypes.c_double)
_LL = ctypes.POINTER(ctypes.c_longlong)
_V = ctypes.c_void_p
_MSG = 512
_PROGRESS = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double)
_INTERRUPTED = -2000
_NOT_ARROW = -1002
_LOADED: dict[str, ctypes.CDLL] = {}  # hash of the driver's C -> this process's loaded driver
_FAILED: dict[str, str] = {}  # hash of the driver's C -> why it cannot be had here (said once, not retried)


@functools.lru_cache(maxsize=1)
def _driver_source() -> tuple[bytes, str]:
    """(the driver's C, its hash), read once per process: ``driver`` runs for every phase."""
    c_bytes = resources.files("autobal.runtime.engine.templates").joinpath(DRIVER_SOURCE).read_bytes()
    return c_bytes, keys.sha256_bytes(c_bytes)


def sundials_paths() -> tuple[Path, Path, str]:
    """(include directory, library directory, version) of the installed ``sundials4py`` distribution,
    read from its metadata (never a fixed path); ``SettingError`` when it is not installed whole."""
    try:
        dist = importlib.metadata.distribution(SUNDIALS_DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise SettingError(f"the direct SUNDIALS integrators need the {SUNDIALS_DISTRIBUTION} package "
                           f"(pip install {SUNDIALS_DISTRIBUTION}; the Makefile installs it)") from None
    include, lib = (Path(dist.locate_file(d)) for d in ("include", "lib64"))
    if not (include / "idas" / "idas.h").is_file() or not (lib / "libsundials_idas.a").is_file():
        raise SettingError(f"the {SUNDIALS_DISTRIBUTION} {dist.version} installed has no SUNDIALS headers or "
                           f"static libraries under {dist.locate_file('')}; reinstall it")
    return include, lib, dist.version


def _compiler_said(text: str) -> str:
    """The first error line of the compiler's output, without the staging paths."""
    lines = text.splitlines()
    why = next((ln for ln in lines if "error" in ln or "cannot find" in ln), lines[0] if lines else "")
    return re.sub(r"\S*/", "", why).strip()[:200]


def driver() -> ctypes.CDLL:
    """The compiled driver (built on first use, then from the cache); ``SettingError`` when it cannot be
    had here (no sundials4py, no compiler, or it does not compile), said once per process."""
    c_bytes, source_key = _driver_source()
    loaded = _LOADED.get(source_key)
    if loaded is not None:
        return loaded
    if source_key in _FAILED:
        raise SettingError(_FAILED[source_key])
    try:
        lib = _build_driver(c_bytes, source_key)
    except SettingError as e:
        _FAILED[source_key] = str(e)
        raise
    lib.ab_cvodes.restype = ctypes.c_int
    lib.ab_cvodes.argtypes = [ctypes.c_int, ctypes.c_int, _P, _P, _P, ctypes.c_int, _P, _V, _V, _V, _V, _V, _V, _D,
                              ctypes.c_int, _P, _P, _D, _P,
                              ctypes.c_int, ctypes.c_int, ctypes.c_long, _D, ctypes.c_int, ctypes.c_int, _P, _P, _P, _P, _PROGRESS,
                              ctypes.c_char_p, ctypes.c_int]
    lib.ab_idas.restype = ctypes.c_int
    lib.ab_idas.argtypes = [ctypes.c_int, ctypes.c_int, _P, _P, ctypes.c_int, _P, _V, _V, _V, _V, _V, _V, _V, _V, _V,
                            _D, ctypes.c_int, _P, _P, _P, _D,
                            _P, ctypes.c_int, ctypes.c_long, _D, ctypes.c_int, _LL, _P, _P, _PROGRESS,
                            ctypes.c_char_p, ctypes.c_int]
    lib.ab_idas_newton_solve.restype = ctypes.c_int
    lib.ab_idas_newton_solve.argtypes = [ctypes.c_int, ctypes.c_int, _P, _V, _V, _V, _V, _V, _V, _P, _P, _D, ctypes.c_int, _LL, _P,
                                         _P]
    lib.ab_dense_solve.restype = ctypes.c_int
    lib.ab_dense_solve.argtypes = [ctypes.c_int, _P, _P, _P, ctypes.POINTER(ctypes.c_int)]
    lib.ab_elastic_ray.restype = ctypes.c_int
    lib.ab_elastic_ray.argtypes = [ctypes.c_int, _P, _V, _V, _V, _V, _V, _V, _P, ctypes.c_int, _LL, ctypes.c_int, _LL,
                                   ctypes.c_int, _LL, _P, _P, ctypes.c_int, _P, _P, ctypes.c_int, _P, _P]
    lib.ab_law_at.restype = ctypes.c_int
    lib.ab_law_at.argtypes = [_P, ctypes.c_int, _P, _P, _P]
    lib.ab_outputs.restype = ctypes.c_int
    lib.ab_outputs.argtypes = [ctypes.c_int, ctypes.c_int, _P, _P, _V, _V, _V, ctypes.c_int, _P, ctypes.c_long]
    _LOADED[source_key] = lib
    return lib


def _build_driver(c_bytes: bytes, source_key: str) -> ctypes.CDLL:
    """Compile (or take from the cache) and load the driver against the installed sundials4py."""
    if keys.compiler_identity(cache.CC) is None:
        raise SettingError(f"the direct SUNDIALS integrators need a C compiler ({cache.CC!r} not found)")
    include, libdir, version = sundials_paths()
    # the distribution's paths and version enter the binary key through the flags
    flags = [*DRIVER_CFLAGS, f"-I{include}", f'-DAB_SUNDIALS4PY_VERSION="{version}"']
    libs = [f"-L{libdir}", *DRIVER_LIBS]
    try:
        out, _ = cache.ensure_library("sundials-driver", c_bytes, source_key, flags, libs, DRIVER_LIBRARY,
                                      source_name=DRIVER_SOURCE)
    except BuildError as e:
        raise SettingError(f"the SUNDIALS driver did not compile against {SUNDIALS_DISTRIBUTION} {version}: "
                           f"{_compiler_said(str(e))}") from None
    try:
        return ctypes.CDLL(str(cache.private_library(out, DRIVER_LIBRARY)))
    except (OSError, cache.ArtifactCorrupt) as e:  # will not load, or changed since it was checked
        raise SettingError(f"the SUNDIALS driver will not load: {_compiler_said(str(e))}") from None


def available() -> bool:
    """Whether the driver builds and loads here."""
    try:
        driver()
        return True
    except SettingError:
        return False


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_P)


def _addresses(model, name: str):
    fn = model.functions[name]
    if not hasattr(fn, "addresses"):
        raise SettingError("the direct SUNDIALS integrators run on the compiled library; this model runs in CasADi's "
                           "virtual machine (no C compiler)")
    return fn.addresses


def _blocks(model, newton: str) -> np.ndarray:
    """The reduced solve's blocks, int64: "arrow", the coordinate counts of the hub and of each blade
    and ball; "dense", all of q as one hub."""
    if newton not in NEWTON_SOLVERS:
        raise ValueError(f"newton must be one of {list(NEWTON_SOLVERS)}, not {newton!r}")
    sizes = model.structure.component_sizes if newton == "arrow" else (model.n_dof,)
    return np.array(sizes, dtype=np.int64)


def _law(law: tuple[int, np.ndarray]) -> np.ndarray:
    """A (kind, values) law (``speed.Profile.law``, ``drive.Motor.law``) as the driver's ``law_t`` array."""
    kind, values = law
    return np.r_[kind, values]


class _Speed:
    """A speed profile as the driver takes it (``speed_t``): [i_Omega, i_Omega_dot, law] (a NULL pointer
    for a constant speed) and the law's breaks, where the integrators stop exactly."""

    def __init__(self, model, profile):
        self.indices = None
        if profile is None:
            self.law, self.stops = None, np.zeros(1)
            self.n_stops = 0
            return
        names = model.parameter_names
        self.indices = (names.index("Omega"), names.index("Omega_dot"))
        self.law = np.ascontiguousarray(np.r_[self.indices, _law(profile.law())], dtype=float)
        self.stops = np.ascontiguousarray(sorted(profile.breaks) or [0.0], dtype=float)
        self.n_stops = len(profile.breaks)

    def args(self, p: np.ndarray) -> tuple:
        """(n_p, p, law, n_stops, stops) of the driver's entry points."""
        return len(p), _ptr(p), (None if self.law is None else _ptr(self.law)), self.n_stops, _ptr(self.stops)


def _options(options) -> dict:
    options = dict(options or {})
    if options.get("method") == "adams":
        options.setdefault("max_order", 12)  # Adams' own maximum (the BDF cap of 3 does not apply)
    opts = dict(DEFAULT_OPTIONS, **options)
    unknown = set(opts) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"unknown direct-integrator options {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}")
    if opts["method"] not in ("bdf", "adams"):
        raise ValueError(f"method must be 'bdf' or 'adams', not {opts['method']!r}")
    if opts["newton"] not in NEWTON_SOLVERS:
        raise ValueError(f"newton must be one of {list(NEWTON_SOLVERS)}, not {opts['newton']!r}")
    return opts


class _Watch:
    """The driver's progress callback (called from C at most every 0.1 s of wall time): moves
    ``progress`` by the time advanced, and is where a pending Ctrl-C surfaces while a phase runs in
    C.  An exception there (the interrupt handler's KeyboardInterrupt fires as the callback is
    entered, before any try of its own, so ctypes reports it as unraisable: ``running`` catches it
    through ``sys.unraisablehook``) stops the run at the next call and is re-raised after it."""

    def __init__(self, progress, t0: float):
        self.progress, self.t, self.error = progress, float(t0), None
        self.c = _PROGRESS(self)

    def __call__(self, t: float) -> int:
        if self.error is not None:
            return 1
        try:
            if self.progress is not None:
                self.progress(t - self.t)
            self.t = t
            return 0
        except BaseException as e:  # KeyboardInterrupt above all
            self.error = e
            return 1

    @contextlib.contextmanager
    def running(self):
        previous = sys.unraisablehook

        def hook(u):
            # Python 3.11-3.12 name the callback in u.object; 3.13 passes None and names it in err_msg
            ours = u.object is self or (u.object is None and repr(self) in (u.err_msg or ""))
            if ours:
                self.error = self.error or u.exc_value
            else:
                previous(u)

        sys.unraisablehook = hook
        try:
            yield
        finally:
            sys.unraisablehook = previous

    def finish(self, flag: int, t1: float) -> None:
        if self.error is not None:
            raise self.error
        if flag == 0 and self.progress is not None:
            self.progress(t1 - self.t)


_STATS = ("steps", "f_evaluations", "jacobians", "linear_setups", "error_test_failures", "nonlinear_iterations",
          "nonlinear_failures", "sensitivity_f_evaluations")


def _stats(raw: np.ndarray, seconds: float) -> Stats:
    st = Stats(n_rhs=int(raw[2]), n_jac=int(raw[3]), n_steps=int(raw[1]), n_lin_setups=int(raw[4]),
               seconds_inside=seconds)
    st.raw = {k: int(v) for k, v in zip(_STATS, raw[1:])}
    return st


def _fail(which: str, flag: int, raw: np.ndarray, msg, t0: float, t1: float):
    text = msg.value.decode(errors="replace").strip() or f"flag {flag}"
    return IntegrationError(f"{which} failed near t = {raw[0]:.6g} s (phase [{t0:.6g}, {t1:.6g}] s): {text[:200]}",
                            t_reached=float(raw[0]))


def _run(which: str, call, t0: float, t1: float, progress, out: np.ndarray) -> Stats:
    """One integration in the driver: ``call(callback, raw, msg)`` returns its flag; the time inside,
    the progress and Ctrl-C callback (``_Watch``), the counters and a failure's ``IntegrationError``
    (also when ``out``, what it wrote, is not finite) are handled here for both integrators."""
    raw = np.zeros(9)
    msg = ctypes.create_string_buffer(_MSG)
    watch = _Watch(progress, t0)
    ti = time.perf_counter()
    with watch.running():
        flag = call(watch.c, _ptr(raw), msg)
    st = _stats(raw, time.perf_counter() - ti)
    watch.finish(flag, t1)
    if flag != 0 or not np.all(np.isfinite(out)):
        raise _fail(which, flag, raw, msg, t0, t1)
    return st


def cvodes(model, p, x0, grid, t0: float, rtol: float, atol=None, options=None, tangents=None,
           tangents_in_error_test: bool = False, progress=None, profile=None, drive=None):
    """One call of the driver's CVODES: (x on ``grid`` (len(grid), 2N), S at grid[-1] (2N, k) or
    None, Stats).  ``tangents`` (2N, k): initial tangent vectors, each in the state's magnitudes,
    integrated as forward sensitivities S' = (df/dx) S.

    By default the tangents stay out of the error test, so x is that of the run without them (bit
    for bit unless the sensitivities' corrector fails and shortens a step).  Shooting compares
    residuals of both kinds of run in its line search: an error test on the tangents changes the
    steps, and so x, by about the tolerance, which at 1e-10 and a multiplier of 19 stalled Newton at
    a scaled residual of 4e-7.  ``options``: ``DEFAULT_OPTIONS``
    ("method": "bdf" with Newton on the compiled Jacobian, or "adams" with fixed-point iteration).
    ``progress(dt)`` is called with the simulated time advanced, during the run.  ``profile`` (a
    ``speed.Profile``): Omega and Omega_dot of ``p`` follow it (evaluated in C), and the integration
    stops exactly at its breaks.  ``drive``: the driver's ``drive_t`` array (``integrate_driven_phase``),
    the state then y = [x; Omega] (2N + 1)."""
    lib = driver()
    opts = _options(options)
    n = model.n_state
    x0 = np.ascontiguousarray(x0, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    grid = np.ascontiguousarray(grid, dtype=float)
    atol = np.ascontiguousarray(rtol * state_scale(model.coordinates) if atol is None else atol, dtype=float)
    k = 0 if tangents is None else int(np.asarray(tangents).reshape(n, -1).shape[1])
    s0 = np.ascontiguousarray(np.asarray(tangents, dtype=float).reshape(n, -1).T) if k else np.zeros(1)
    s_out = np.empty((k, n)) if k else np.zeros(1)
    speed = _Speed(model, profile)
    n_p, p_, law, n_stops, stops = speed.args(p)
    drive_ = None if drive is None else _ptr(drive)
    ny = n + (drive is not None)
    if x0.shape != (ny,) or atol.shape != (ny,):
        raise ValueError(f"x0 and atol must have {ny} values")
    xs = np.empty((len(grid), ny))
    st = _run("CVODES", lambda cb, raw, msg: lib.ab_cvodes(
        n, n_p, p_, law, drive_, n_stops, stops, *_addresses(model, "rhs"), *_addresses(model, "rhs_jacobian"), float(t0), len(grid), _ptr(grid),
        _ptr(x0), float(rtol), _ptr(atol), int(opts["method"] == "adams"), int(opts["max_order"]),
        int(opts["max_steps"]), float(opts["max_step"]), k, int(tangents_in_error_test), _ptr(s0), _ptr(xs),
        _ptr(s_out), raw, cb, msg, _MSG), t0, float(grid[-1]), progress, xs)
    return xs, (s_out.T.copy() if k else None), st


def integrate_phase(model, p, x0, t0, t1, dt, rtol=1e-8, options=None, progress=None, profile=None):
    """As ``simulate.integrate_phase`` (the grid t0, t0 + dt, ..., t1; LSODA's tolerances; the speed
    following ``profile``, a ``speed.Profile``, where given), on CVODES in C; returns (t, x (len(t), 2N),
    n_rhs, n_jac, Stats)."""
    t = phase_grid(t0, t1, dt)
    xs, _, st = cvodes(model, p, x0, t[1:], t0, rtol, options=options, progress=progress, profile=profile)
    return t, np.vstack([np.asarray(x0, dtype=float)[None, :], xs]), st.n_rhs, st.n_jac, st


def integrate_driven_phase(model, p, y0, t0, t1, dt, rtol, atol, motor, progress=None):
    """A phase of the rotor driven by ``motor`` (a ``drive.Motor``; ``drive.DrivenModel``'s equations
    in C): CVODES on y = [x; Omega] (2N + 1) with the dense Jacobian of ``DrivenModel.rhs_jacobian``
    (d/dOmega by central differences), on the grid t0, t0 + dt, ..., t1; ``atol`` (2N + 1).  Returns
    (t, y (len(t), 2N + 1), n_rhs, n_jac, Stats)."""
    names = model.parameter_names
    drive = np.ascontiguousarray(np.r_[motor.J_m, motor.c_r, names.index("k_t"), names.index("c_t"), model.index("phi"),
                                       names.index("Omega"), names.index("Omega_dot"), _law(motor.law())], dtype=float)
    t = phase_grid(t0, t1, dt)
    ys, _, st = cvodes(model, p, y0, t[1:], t0, rtol, atol, progress=progress, drive=drive)
    return t, np.vstack([np.asarray(y0, dtype=float)[None, :], ys]), st.n_rhs, st.n_jac, st


def integrate_phase_idas(model, p, x0, t0, t1, dt, rtol=1e-8, options=None, progress=None, profile=None):
    """As ``integrate_phase``, on IDAS in C on the residual form; Newton solves by ``options["newton"]``."""
    lib = driver()
    opts = _options(options)
    t = phase_grid(t0, t1, dt)
    nq, n = model.n_dof, model.n_state
    x0 = np.ascontiguousarray(x0, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    speed = _Speed(model, profile)
    p0 = p if profile is None else profile.apply(p, *speed.indices)(t0)
    yp0 = np.ascontiguousarray(model.rhs(x0, p0), dtype=float)  # [q_d; M^-1 F]: consistent q_d' at t0
    atol = np.ascontiguousarray(rtol * state_scale(model.coordinates), dtype=float)
    grid = np.ascontiguousarray(t[1:])
    ys = np.empty((len(grid), n))
    blocks = _blocks(model, opts["newton"])
    st = _run("IDAS", lambda cb, raw, msg: lib.ab_idas(
        nq, *speed.args(p), *_addresses(model, "dynamic_residual"), *_addresses(model, "residual_jacobian"),
        *_addresses(model, "mass_matrix"), float(t0), len(grid), _ptr(grid), _ptr(x0), _ptr(yp0), float(rtol),
        _ptr(atol), int(opts["max_order"]), int(opts["max_steps"]), float(opts["max_step"]),
        len(blocks), blocks.ctypes.data_as(_LL), _ptr(ys), raw, cb, msg, _MSG),
        t0, t1, progress, ys)
    return t, np.vstack([x0[None, :], ys]), st.n_rhs, st.n_jac, st


def idas_newton_solve(model, p, x, xd, cj: float, b, newton: str) -> np.ndarray:
    """(2N,) the solution of the Newton system at (y, y') = (x, xd) and cj for the right side b, by the
    solver ``newton`` (one of NEWTON_SOLVERS) as ``integrate_phase_idas`` runs it: for tests."""
    lib = driver()
    args = [np.ascontiguousarray(a, dtype=float) for a in (p, x, xd, b)]
    blocks = _blocks(model, newton)
    out = np.empty(model.n_state)
    flag = lib.ab_idas_newton_solve(model.n_dof, len(args[0]), _ptr(args[0]), *_addresses(model, "residual_jacobian"),
                                    *_addresses(model, "mass_matrix"), _ptr(args[1]), _ptr(args[2]), float(cj),
                                    len(blocks), blocks.ctypes.data_as(_LL), _ptr(args[3]),
                                    _ptr(out))
    if flag == _NOT_ARROW:
        raise IntegrationError("the Newton matrix is not block-arrow over the model's components", t_reached=0.0)
    if flag:
        raise IntegrationError(f"the {newton} Newton solve failed (flag {flag})", t_reached=0.0)
    return out


def elastic_ray(model, p, q_base, rows, hub, balls, ball_angles, e, amps, z0, max_it: int):
    """``equilibrium.pattern_states``' ray in C (the driver's ``ab_elastic_ray``): for each hub position
    amps[j] e in order, the balls at ``ball_angles`` (rad) and the rest at ``q_base``, ``_elastic_at``'s
    Newton on the coordinates ``rows`` warm-started along the ray.  Returns (Z (n, len(rows)), F (n,
    len(hub)): the hub rows of the static residual there) for the n points before the first that did
    not converge."""
    lib = driver()
    idx = [np.ascontiguousarray(a, dtype=np.int64) for a in (rows, hub, balls)]
    p, q_base, ball_angles, e, amps, z0 = (np.ascontiguousarray(a, dtype=float) for a in (p, q_base, ball_angles, e, amps, z0))
    Z, F = np.empty((len(amps), len(idx[0]))), np.empty((len(amps), len(idx[1])))
    ll = lambda a: a.ctypes.data_as(_LL)
    n = lib.ab_elastic_ray(model.n_dof, _ptr(p), *_addresses(model, "static_residual"), *_addresses(model, "static_jacobian"),
                           _ptr(q_base), len(idx[0]), ll(idx[0]), len(idx[1]), ll(idx[1]), len(idx[2]), ll(idx[2]),
                           _ptr(ball_angles), _ptr(e), len(amps), _ptr(amps), _ptr(z0), int(max_it), _ptr(Z), _ptr(F))
    if n < 0:
        raise ValueError(f"the driver refused the ray's arguments ({n})")
    return Z[:n], F[:n]


def law_at(law: tuple[int, np.ndarray], s) -> tuple[np.ndarray, np.ndarray]:
    """(values, derivatives) of a (kind, values) law (``speed.Profile.law``, ``drive.Motor.law``) at the
    points ``s`` as the driver evaluates it (its ``law_t``).  For tests."""
    lib = driver()
    a = np.ascontiguousarray(_law(law), dtype=float)
    s = np.ascontiguousarray(np.atleast_1d(s), dtype=float)
    v, dv = np.empty(len(s)), np.empty(len(s))
    if lib.ab_law_at(_ptr(a), len(s), _ptr(s), _ptr(v), _ptr(dv)):
        raise ValueError(f"the driver refused the law {law!r}")
    return v, dv


def cvodes_dense_solve(A, b) -> tuple[np.ndarray, bool]:
    """(x, reduced): CVODES's Newton solve A x = b as the driver makes it (A (n, n)), and whether it
    took the N x N path of the first-order form [I, c I; D, E].  For tests."""
    lib = driver()
    A = np.asarray(A, dtype=float)
    a, b = np.ascontiguousarray(A.T), np.ascontiguousarray(b, dtype=float)  # column-major
    x, reduced = np.empty(len(b)), ctypes.c_int(0)
    flag = lib.ab_dense_solve(len(b), _ptr(a), _ptr(b), _ptr(x), ctypes.byref(reduced))
    if flag:
        raise IntegrationError(f"the dense solve failed (flag {flag})", t_reached=0.0)
    return x, bool(reduced.value)


def outputs_on_grid(model, p, xs) -> tuple[np.ndarray, np.ndarray]:
    """(bearing load (len(xs), 1), blade tips (len(xs), present blades)): the compiled ``outputs`` at
    each state, in one call of the driver (the shapes of ``simulate.Phase``)."""
    lib = driver()
    xs = np.ascontiguousarray(xs, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    n_tips = len(model.structure.present)
    out = np.empty(len(xs) * (1 + n_tips))
    if lib.ab_outputs(model.n_state, len(xs), _ptr(xs), _ptr(p), *_addresses(model, "outputs"), 2, _ptr(out), out.size):
        raise IntegrationError("the compiled outputs failed on the grid", t_reached=0.0)
    return out[:len(xs)].reshape(-1, 1).copy(), out[len(xs):].reshape(len(xs), n_tips)
