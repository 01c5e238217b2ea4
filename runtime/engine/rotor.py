"""The top-level Python API: ``autobal.load(config)`` gives a ``Rotor``.

>>> import autobal
>>> rotor = autobal.load({"blades": {"missing": [3]}})     # doctest: +SKIP
>>> eq = rotor.equilibria(15000, branch="balanced")         # doctest: +SKIP
>>> eq.solutions[0].bearing_load_N < 1e-6                   # doctest: +SKIP
True
>>> sim = rotor.simulate(15000, t_end=0.2, events=[(0.05, 4)])  # doctest: +SKIP
>>> sim.to_xarray()["bearing_load"].attrs["units"]          # doctest: +SKIP
'N'

A ``Rotor`` is a validated configuration and its compiled model; every method is
stateless (arrays and numbers in, result objects out) and is what the command line
calls.  Speeds in rpm, times in s, angles in degrees, SI elsewhere.  Arguments are
checked with the command line's rules and limits (``config.check_*``: speeds in
[0, 1e6] rpm, t_end in [1e-4, 1e4] s, rtol in [1e-13, 1e-2], events within [0, t_end] ...);
one that is not usable is a ``ValueError`` naming it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import analysis
from .config import Config, check_ball_angles, check_rpm, check_rtol, check_t_end
from .results import Equilibria, Simulation, Sweep


class Rotor:
    """One configured rotor (``config``, a ``Config``) and its compiled model (``model``)."""

    def __init__(self, config: Config):
        self.config = config

    @property
    def structure(self):
        return self.config.structure

    @property
    def model(self):
        """The ``CompiledModel`` of the configured structure (loaded once per process)."""
        return analysis.model_of(self.structure)

    def parameters(self, rpm: float) -> np.ndarray:
        """The parameter vector p at ``rpm`` (order of ``model.parameter_names``)."""
        return self.config.parameters(check_rpm(rpm), self.structure.present)

    def equilibria(self, rpm: float, branch: str = "all", *, progress: bool = False) -> Equilibria:
        """The fixed points at ``rpm``: ``branch`` is balanced, merged, opposed, all, or none (no
        balls).  ``progress``: the search's bar on stderr once it runs a while."""
        return Equilibria.from_dict(analysis.equilibrium_set(self.config, check_rpm(rpm), branch, progress=progress))

    def sweep(self, rpms, branch: str = "all", *, executor: str = "process", scheduler: str | None = None,
              method: str = "continuation", progress: bool = False) -> Sweep:
        """``equilibria`` at each of ``rpms`` (``executor``: serial, process or dask, ``scheduler`` its
        address; ``method``: continuation or search, see ``sweep.sweep``; each point's
        ``found_by`` and the result's ``checked_rpm`` say which speeds were searched in full)."""
        return self.sweep_sets(rpms, branch, executor=executor, scheduler=scheduler, method=method,
                               progress=progress)[0]

    def sweep_sets(self, rpms, branch: str = "all", *, executor: str = "process", scheduler: str | None = None,
                   method: str = "continuation", progress: bool = False):
        """(``Sweep``, the traced branches or None): ``sweep`` with the branches continuation followed."""
        from .sweep import sweep_sets

        sets = sweep_sets(self.config, [check_rpm(r, "rpms") for r in rpms], branch, executor, scheduler,
                                   progress, method)
        return Sweep(tuple(Equilibria.from_dict(p) for p in sets.points)), sets.branches

    def modes(self, rpm: float) -> dict:
        """Damped frequencies (Hz) and eigenvalues about the reference equilibrium, with each mode's
        whirl and damping ratio (interface ``modes``; ``modal.modes_with_whirl``)."""
        from .modal import modes_with_whirl

        return modes_with_whirl(self.config, check_rpm(rpm))

    def min_damping(self, rpm: float, c_b_max: float = 1.0) -> analysis.MinDamping:
        """The least ball damping c_b* (kg/s) for a stable balanced state at ``rpm``, searched over
        (0, ``c_b_max``]."""
        return analysis.min_damping(self.config, check_rpm(rpm), c_b_max)

    def branches(self, param: str = "rpm", start: float = 1000.0, stop: float = 20000.0, rpm: float | None = None, *,
                 progress=None):
        """Fixed-point branches continued in ``param`` over [start, stop] (``branches.Result``), the
        speed held at ``rpm`` unless ``param`` is "rpm"; ``progress``: called once per start and branch."""
        from .branches import trace

        return trace(self.config, param, start, stop, rpm, progress=progress)

    def simulate(self, rpm: float | None, t_end: float, events=(), ball_angles=None, rtol: float = 1e-6,
                 progress: bool = False, speed_profile=None, integrator: str | None = None) -> Simulation:
        """Integrate from the configured rotor's equilibrium at ``rpm`` for ``t_end`` s.

        ``events``: (time s, blade number) pairs, each removing that blade; ``ball_angles``:
        start the balls there (deg), the rest of the state at that equilibrium.
        ``speed_profile``: a ``speed.Profile`` or a spec such as ``"coast:15000:2"``
        (docs/speed_profiles.md); the speed follows it and the run starts at its first speed
        (``rpm`` is then ignored, give None).  ``integrator``: one of ``simulate.INTEGRATORS``, or
        None for the default ("idas-direct"; "lsoda" with a speed profile).
        """
        from . import simulate as sim
        from . import speed

        profile = speed.parse(speed_profile) if isinstance(speed_profile, str) else speed_profile
        if profile is not None and not isinstance(profile, speed.Profile):
            raise ValueError(f"speed_profile must be a speed.Profile or a spec such as 'coast:15000:2', "
                             f"not {type(profile).__name__}")
        if profile is not None:
            rpm = profile.start_rpm
        rpm = check_rpm(rpm)
        t_end, rtol = check_t_end(t_end), check_rtol(rtol)
        evs = sim.check_events(events, t_end, self.config)
        balls = check_ball_angles(self.config, ball_angles)
        chosen = sim.resolve_integrator(integrator, profile)
        if profile is not None:
            top = check_rpm(profile.max_rpm(t_end), "the speed profile's largest speed")
        else:
            top = rpm
        sim.check_grid(t_end, sim.grid_step(top, 40), 2 * self.model.n_dof, top, 40)  # before the equilibrium
        x0, label = sim.initial_state(self.config, rpm, balls)
        phases = sim.run(self.config, rpm, x0, t_end, evs, progress=progress, rtol=rtol,
                         profile=profile, integrator=chosen)
        return Simulation(rpm, tuple(phases), label)


def load(config=None) -> Rotor:
    """A ``Rotor`` from ``config``: None (the paper's rotor), a TOML path, a dict of TOML sections, or a ``Config``."""
    from . import config as config_mod

    if isinstance(config, Config):
        cfg = config
    elif config is None or isinstance(config, (str, Path)):
        cfg = config_mod.from_file(config)
    elif isinstance(config, dict):
        cfg = config_mod.from_dict(config)
    else:
        raise TypeError(f"config must be None, a path, a dict or a Config, not {type(config).__name__}")
    return Rotor(cfg)
