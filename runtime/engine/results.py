"""Result objects users keep: equilibria, sweeps and simulations.

Each is a small frozen dataclass with ``to_dict()`` (the command line's JSON, the
interface's field names) and ``to_json()``; sweeps and simulations also give an
``xarray.Dataset`` (``to_xarray()``, units in each variable's ``units`` attribute) and
write it as NetCDF (``to_netcdf(path)``, atomically).  xarray is imported only there.

Units: loads N, hub deflections m, twist rad, angles deg in the dicts and rad in the
time series (unwrapped), tips m, eigenvalues 1/s, speeds rpm, times s.  numpy and xarray
are imported where an array is built, so the command line's JSON helpers can use ``finite``
without them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path


def finite(obj):
    """``obj`` with non-finite floats as None (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


class Serializable:
    """``to_json()`` from ``to_dict()``."""

    def to_dict(self) -> dict:  # pragma: no cover - every result defines it
        raise NotImplementedError

    def to_json(self, indent: int | None = 1) -> str:
        """``to_dict()`` as JSON (non-finite numbers as null)."""
        return json.dumps(finite(self.to_dict()), indent=indent, allow_nan=False)


def _write_netcdf(ds, path) -> Path:
    """Write ``ds`` to ``path`` atomically, into a directory that must exist (none is created)."""
    import errno
    import os

    from ...files import atomic_write

    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        missing = parent
        while not missing.parent.is_dir() and missing.parent != missing:
            missing = missing.parent
        raise FileNotFoundError(errno.ENOENT, f"cannot write {path}: the directory {missing} does not exist "
                                "(create it first)", str(missing))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"cannot write {path}: the directory {parent} is not writable", str(parent))
    view = ds.to_netcdf()  # scipy's NetCDF3 writer, no extra dependency: a view of its BytesIO
    data = bytes(view)
    if isinstance(view, memoryview):
        view.release()  # else a failed write's traceback keeps it, and the BytesIO complains at exit
    atomic_write(path, data)
    return path


@dataclass(frozen=True)
class Solution(Serializable):
    """One fixed point of the rotating frame (interface ``equilibrium``), fields as in the JSON.

    ``extra`` holds what only some solutions carry (gamma, family, note, message ...).
    """

    branch: str
    bearing_load_N: float
    hub_v_m: float
    hub_w_m: float
    twist_rad: float
    ball_angles_deg: tuple[float, ...]
    blade_tip_m: tuple[float, ...]
    blades: tuple[int, ...]
    stable: bool
    max_real_eig: float | None
    residual: float
    converged: bool
    extra: dict = field(default_factory=dict, compare=False)

    _FIELDS = ("branch", "bearing_load_N", "hub_v_m", "hub_w_m", "twist_rad", "ball_angles_deg", "blade_tip_m",
               "blades", "stable", "max_real_eig", "residual", "converged")

    @classmethod
    def from_dict(cls, d: dict) -> "Solution":
        kw = {k: d[k] for k in cls._FIELDS}
        for k in ("ball_angles_deg", "blade_tip_m", "blades"):
            kw[k] = tuple(kw[k])
        return cls(**kw, extra={k: v for k, v in d.items() if k not in cls._FIELDS})

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self._FIELDS}
        for k in ("ball_angles_deg", "blade_tip_m", "blades"):
            out[k] = list(out[k])
        out.update(self.extra)
        return out


@dataclass(frozen=True)
class Equilibria(Serializable):
    """The fixed points at one speed: ``solutions``, and ``absent`` (branches shown not to exist, with why)."""

    rpm: float
    solutions: tuple[Solution, ...]
    absent: tuple[dict, ...] = ()
    found_by: str | None = None  # in a sweep: "search" (complete at this speed) or "continuation"

    @classmethod
    def from_dict(cls, d: dict) -> "Equilibria":
        return cls(float(d["rpm"]), tuple(Solution.from_dict(s) for s in d["solutions"]),
                   tuple(d.get("absent", ())), d.get("found_by"))

    def to_dict(self) -> dict:
        out = {"rpm": self.rpm, "solutions": [s.to_dict() for s in self.solutions], "absent": list(self.absent)}
        if self.found_by is not None:
            out["found_by"] = self.found_by
        return out

    @property
    def converged(self) -> bool:
        return all(s.converged for s in self.solutions)

    def of_branch(self, branch: str) -> tuple[Solution, ...]:
        return tuple(s for s in self.solutions if s.branch == branch)


@dataclass(frozen=True)
class Sweep(Serializable):
    """Equilibria over a list of speeds (interface ``sweep``)."""

    points: tuple[Equilibria, ...]

    @property
    def checked_rpm(self) -> list[float]:
        """The speeds whose set is the complete search's (ascending, without repeats)."""
        return sorted({p.rpm for p in self.points if p.found_by in (None, "search")})

    def to_dict(self) -> dict:
        return {"points": [p.to_dict() for p in self.points], "checked_rpm": self.checked_rpm}

    def to_xarray(self):
        """Dataset on dims (rpm, solution, ball, blade): solution k at each speed, NaN / "" where
        a speed has fewer; ``branch`` (str), ``bearing_load`` (N), ``hub_v``, ``hub_w`` (m),
        ``twist`` (rad), ``ball_angle`` (deg), ``blade_tip`` (m), ``stable``, ``max_real_eig`` (1/s)."""
        import numpy as np
        import xarray as xr

        n_sol = max((len(p.solutions) for p in self.points), default=0)
        first = next((s for p in self.points for s in p.solutions), None)
        n_ball = len(first.ball_angles_deg) if first else 0
        blades = list(first.blades) if first else []
        n = len(self.points)
        num = {k: np.full((n, n_sol), np.nan) for k in ("bearing_load", "hub_v", "hub_w", "twist", "max_real_eig")}
        branch = np.full((n, n_sol), "", dtype=object)
        stable = np.zeros((n, n_sol), dtype=bool)
        balls = np.full((n, n_sol, n_ball), np.nan)
        tips = np.full((n, n_sol, len(blades)), np.nan)
        for i, pt in enumerate(self.points):
            for j, s in enumerate(pt.solutions):
                for k, a in (("bearing_load", "bearing_load_N"), ("hub_v", "hub_v_m"), ("hub_w", "hub_w_m"),
                             ("twist", "twist_rad"), ("max_real_eig", "max_real_eig")):
                    v = getattr(s, a)
                    num[k][i, j] = np.nan if v is None else v
                branch[i, j], stable[i, j] = s.branch, s.stable
                balls[i, j, :len(s.ball_angles_deg)] = s.ball_angles_deg
                tips[i, j, :len(s.blade_tip_m)] = s.blade_tip_m
        units = {"bearing_load": "N", "hub_v": "m", "hub_w": "m", "twist": "rad", "max_real_eig": "1/s"}
        data = {k: (("rpm", "solution"), v, {"units": units[k]}) for k, v in num.items()}
        data["branch"] = (("rpm", "solution"), branch.astype(str), {})
        data["stable"] = (("rpm", "solution"), stable, {})
        data["ball_angle"] = (("rpm", "solution", "ball"), balls, {"units": "deg"})
        data["blade_tip"] = (("rpm", "solution", "blade"), tips, {"units": "m"})
        coords = {"rpm": ("rpm", [p.rpm for p in self.points], {"units": "rpm"}),
                  "ball": np.arange(1, n_ball + 1), "blade": blades}
        return xr.Dataset(data, coords=coords, attrs={"title": "autobal sweep: fixed points against speed"})

    def to_netcdf(self, path) -> Path:
        return _write_netcdf(self.to_xarray(), path)


@dataclass(frozen=True)
class Simulation(Serializable):
    """A time integration with blade-loss events: one ``simulate.Phase`` per interval between events."""

    rpm: float
    phases: tuple
    initial_state: str = ""

    def to_dict(self) -> dict:
        return {"rpm": self.rpm, "initial_state": self.initial_state,
                "phases": [ph.summary() for ph in self.phases]}

    def columns(self) -> dict:
        """The whole run on one time axis (``timeseries_columns``)."""
        return timeseries_columns(self.phases)

    def to_xarray(self):
        """Dataset on dim ``t`` (s): the ``columns()`` with their units."""
        import xarray as xr

        cols = self.columns()
        units = {"bearing_load": "N", "v_h": "m", "w_h": "m", "twist": "rad", "rpm": "rpm"}
        data = {}
        for name, values in cols.items():
            if name == "t":
                continue
            unit = units.get(name, "m" if name.startswith("tip_") else "rad")
            data[name] = ("t", values, {"units": unit})
        return xr.Dataset(data, coords={"t": ("t", cols["t"], {"units": "s"})},
                          attrs={"title": "autobal simulation", "rpm": self.rpm, "initial_state": self.initial_state})

    def to_netcdf(self, path) -> Path:
        return _write_netcdf(self.to_xarray(), path)

    def write(self, out_dir, fmt: str = "npz") -> Path:
        """The time series (``columns``) as ``timeseries.npz``, ``.csv`` or ``.nc`` (NetCDF with
        units) in ``out_dir``, atomically; returns the file written."""
        import io

        import numpy as np

        from ...files import atomic_write

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        if fmt == "netcdf":
            return self.to_netcdf(out_dir / "timeseries.nc")
        data = self.columns()
        if fmt == "npz":
            buf = io.BytesIO()
            np.savez_compressed(buf, **data)
            path, payload = out_dir / "timeseries.npz", buf.getvalue()
        else:
            names = list(data)
            text = io.StringIO()
            np.savetxt(text, np.column_stack([data[n] for n in names]), delimiter=",", header=",".join(names),
                       comments="", fmt="%.10g")
            path, payload = out_dir / "timeseries.csv", text.getvalue()
        atomic_write(path, payload)
        return path


def timeseries_columns(phases) -> dict:
    """The whole run on one time axis: ``t`` (s), ``bearing_load`` (N), ``v_h``, ``w_h`` (m),
    ``twist`` (rad), ``tip_<n>`` per blade of the first phase (m; NaN once lost),
    ``phi_b<k>`` (rad, unwrapped), and ``rpm`` (the speed) where it varies.  An event instant
    belongs to the phase before it."""
    import numpy as np

    blades = phases[0].blades
    n_balls = phases[0].ball_angles().shape[1]
    cols: dict[str, list] = {"t": [], "bearing_load": [], "v_h": [], "w_h": [], "twist": []}
    cols.update({f"tip_{b}": [] for b in blades})
    cols.update({f"phi_b{k + 1}": [] for k in range(n_balls)})
    if phases[0].rpm is not None:
        cols["rpm"] = []
    for k, ph in enumerate(phases):
        sl = slice(1 if k else 0, None)
        cols["t"].append(ph.t[sl])
        if "rpm" in cols:
            cols["rpm"].append(ph.rpm[sl])
        cols["bearing_load"].append(ph.bearing_load[sl])
        for i, name in enumerate(("v_h", "w_h", "twist")):
            cols[name].append(ph.x[sl, i])
        for b in blades:
            cols[f"tip_{b}"].append(ph.tips[sl, ph.blades.index(b)] if b in ph.blades else np.full(len(ph.t[sl]), np.nan))
        balls = ph.ball_angles()
        for j in range(n_balls):
            cols[f"phi_b{j + 1}"].append(balls[sl, j])
    data = {k: np.concatenate(v).reshape(-1) for k, v in cols.items()}  # every column is one value per time
    for j in range(n_balls):
        data[f"phi_b{j + 1}"] = np.unwrap(data[f"phi_b{j + 1}"])
    return data
