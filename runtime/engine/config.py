"""Model configuration: TOML in SI units, validated against the schema of the interface.

Defaults are the paper's Tables 1-2, with the hub mass m_h = 0.0704 kg (Table 1 prints
0.704 kg; the paper's own results need 0.0704 kg, see docs/modelling.md §1).
A config file names only what it changes.  Unknown keys, wrong types and values out of
their physical range are ``ConfigError``s that name the key (and the nearest valid key,
or the allowed range).
"""

from __future__ import annotations

import difflib
import errno
import math
import numbers
import os
import re
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...files import read_fd
from ...structure import Structure, StructureError
from ...parameters import BLADE_PARAMETERS, GLOBAL_PARAMETERS
from .errors import BadRequest, ConfigError


# (section, key) -> (default, kind, check, range text)
POSITIVE, NONNEG, ANY, FRACTION = "positive", "nonneg", "any", "fraction"
MAX_MAGNITUDE = 1e15  # no SI value of this model comes near; beyond it the arithmetic overflows
#: The largest ``length_loss`` fraction: a stub shorter than 5 % of the blade is too stiff to
#: model.  Its bending modes scale as 1/L^2 (400 times the intact blade's at this limit, with
#: Kelvin-Voigt damping rates of 1/L^4), so the linearisation spans 1e9 in 1/s and beyond this
#: the eigenvalues are numerical noise; such a blade is as good as lost: name it in ``missing``.
MAX_LENGTH_LOSS = 0.95
SHOWN_CHARS = 60  # a key or value echoed in an error is cut to this many characters
#: The largest drive torque (N m): a motor's stall torque, [drive] stall_torque, or any torque of a
#: motor table.  This rotor's critical speed is passed with about 6 N m (docs/speed_profiles.md);
#: far beyond, the speed runs away past ``MAX_RPM`` within the first milliseconds.
MAX_DRIVE_TORQUE = 1e3


@dataclass(frozen=True)
class Key:
    default: Any
    kind: str  # "float", "int", "str" (one of choices), "text" (free), "blade_list", "length_loss"
    rule: str | None = None  # POSITIVE, NONNEG, ANY, or None for ints/str with bounds
    lo: int | None = None
    hi: int | None = None
    choices: tuple[str, ...] = ()
    doc: str = ""

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "int":
            return f"an integer in {self.lo}..{self.hi}" if self.hi is not None else f"an integer >= {self.lo}"
        return {POSITIVE: "a number > 0", NONNEG: "a number >= 0", ANY: "a finite number"}.get(self.rule, "")


SCHEMA: dict[str, dict[str, Key]] = {
    "hub": {
        "radius": Key(0.025, "float", POSITIVE, doc="R_h, m"),
        "mass": Key(0.0704, "float", POSITIVE, doc="m_h, kg (Table 1 prints 0.704; docs/modelling.md §1)"),
        "polar_inertia": Key(2.991e-5, "float", POSITIVE, doc="J_h, kg m^2"),
        "eccentricity": Key(1e-7, "float", ANY, doc="e_cc, m, hub centre-of-mass offset along h2"),
    },
    "bearing": {
        "stiffness": Key(2.416e4, "float", POSITIVE, doc="k_s, N/m"),
        "damping": Key(2.133, "float", NONNEG, doc="c_s, kg/s (absolute hub velocity)"),
    },
    "shaft": {
        "torsional_stiffness": Key(1035.6, "float", POSITIVE, doc="k_t, N m"),
        "torsional_damping": Key(0.0205, "float", NONNEG, doc="c_t, N m s (twist rate)"),
    },
    "blades": {
        "count": Key(8, "int", lo=1, hi=256, doc="N_b"),
        "modes": Key(3, "int", lo=1, hi=5, doc="N_m"),
        "length": Key(0.080, "float", POSITIVE, doc="L, m"),
        "width": Key(0.020, "float", POSITIVE, doc="b, m"),
        "thickness": Key(0.0015, "float", POSITIVE, doc="t, m"),
        "density": Key(2800.0, "float", POSITIVE, doc="rho, kg/m^3"),
        "modulus": Key(75e9, "float", POSITIVE, doc="E, Pa"),
        "loss_factor": Key(1e-5, "float", NONNEG, doc="xi, s"),
        "drag": Key(0.05, "float", NONNEG, doc="c_d, kg/m^2"),
        "missing": Key((), "blade_list", doc="blade numbers lost entirely"),
        "length_loss": Key({}, "length_loss", doc="blade number -> fraction of length lost, in [0, 0.95] (MAX_LENGTH_LOSS)"),
    },
    "autobalancer": {
        "balls": Key(2, "int", lo=0, hi=16, doc="N_ball, 0 = no autobalancer"),
        "track_radius": Key(0.025, "float", POSITIVE, doc="R_b, m"),
        "ball_diameter": Key(0.013, "float", POSITIVE, doc="D_b, m"),
        "ball_density": Key(7870.0, "float", POSITIVE, doc="rho_b, kg/m^3"),
        "damping": Key(0.02, "float", NONNEG, doc="c_b, kg/s"),
    },
    "model": {
        "form": Key("exact", "str", choices=("exact", "paper"), doc="exact or paper (Eq. 12 order)"),
    },
    # The limited-power drive of `simulate` (docs/speed_profiles.md): not part of the paper's model.
    "drive": {
        "stall_torque": Key(0.0, "float", NONNEG, doc="tau_0, N m, linear motor tau_0 (1 - Omega/Omega_0); "
                                                        "0 = no motor (the speed is prescribed)"),
        "no_load_rpm": Key(20000.0, "float", POSITIVE, doc="Omega_0, rpm, the motor's no-load speed"),
        "inertia": Key(1e-4, "float", POSITIVE, doc="J_m, kg m^2, the drive's own inertia (the rotor's is in the model)"),
        "resisting": Key(0.0, "float", NONNEG, doc="c_r, N m s, resisting torque c_r Omega on the drive"),
    },
    # The defaults of `autobal design` (docs/design.md): each option given on the command line wins.
    "design": {
        "rpm_from": Key(0.0, "float", NONNEG, doc="rpm_min of the operating range (0: give --rpm-from)"),
        "rpm_to": Key(0.0, "float", NONNEG, doc="rpm_max of the operating range (0: give --rpm-to)"),
        "cases": Key("", "text", doc="damage cases as --cases, e.g. \"1..8;adjacent\" (empty: give --cases)"),
        "vary": Key("ball_diameter,track_radius,damping", "text", doc="design variables as --vary"),
        "bounds": Key("", "text", doc="KEY=LO:HI,... as --bounds (empty: the defaults)"),
        "weights": Key("", "text", doc="KEY=W,... as --weights (empty: the total ball mass)"),
        "gamma_max": Key(0.8, "float", POSITIVE, doc="existence margin, as --gamma-max"),
        "speed_margin": Key(0.05, "float", NONNEG, doc="relative speed margin, as --speed-margin"),
    },
}

TEXT_CHARS = 1000  # longest free-text value (a case list); the verb that reads it parses it


def shown(value, limit: int = SHOWN_CHARS) -> str:
    """``value`` as text for an error message, cut to ``limit`` characters."""
    t = str(value)
    return t if len(t) <= limit else f"{t[:limit]}... ({len(t)} characters)"


def _shown(text) -> str:
    """``repr`` of a key or value for an error message, cut to ``SHOWN_CHARS``."""
    return shown(repr(text))


def _suggest(name: str, options) -> str:
    if len(name) > 100:
        return ""
    near = difflib.get_close_matches(name, list(options), n=1, cutoff=0.5)
    return f" (did you mean {near[0]!r}?)" if near else ""


def _check_value(section: str, key: str, spec: Key, value):
    where = f"[{section}] {key}"
    if spec.kind == "float":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ConfigError(f"{where} must be a number ({spec.range_text()}), got {_shown(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(f"{where} is too large: must be {spec.range_text()} and below {MAX_MAGNITUDE:g}") from None
        if not math.isfinite(value) or abs(value) > MAX_MAGNITUDE:
            raise ConfigError(f"{where} = {value!r} is out of range: must be {spec.range_text()} and below {MAX_MAGNITUDE:g}")
        if spec.rule == POSITIVE and not value > 0:
            raise ConfigError(f"{where} = {value!r} is out of range: must be {spec.range_text()}")
        if spec.rule == NONNEG and not value >= 0:
            raise ConfigError(f"{where} = {value!r} is out of range: must be {spec.range_text()}")
        return value
    if spec.kind == "int":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ConfigError(f"{where} must be an integer, got {_shown(value)}")
        value = int(value)  # numpy integers too
        if value < spec.lo or (spec.hi is not None and value > spec.hi):
            raise ConfigError(f"{where} = {value!r} is out of range: must be {spec.range_text()}")
        return value
    if spec.kind == "text":  # free text, parsed by the verb that uses it (as its command-line option)
        if (not isinstance(value, str) or len(value) > TEXT_CHARS or not value.isprintable()
                or any(c in value for c in '"\\')):  # none of the option syntaxes uses them; to_toml writes "..."
            raise ConfigError(f"{where} must be a line of text of at most {TEXT_CHARS} characters without quotes "
                              f"or backslashes, got {_shown(value)}")
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or value not in spec.choices:
            raise ConfigError(f"{where} = {_shown(value)} is not allowed: must be {spec.range_text()}")
        return value
    if spec.kind == "blade_list":
        if not isinstance(value, (list, tuple)) or any(isinstance(b, (bool, np.bool_)) or not isinstance(b, numbers.Integral)
                                                       for b in value):
            raise ConfigError(f"{where} must be a list of blade numbers, got {_shown(value)}")
        return tuple(int(b) for b in value)
    if spec.kind == "length_loss":
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table of blade number -> fraction, got {_shown(value)}")
        out = {}
        for k, v in value.items():
            if isinstance(k, numbers.Integral) and not isinstance(k, (bool, np.bool_)) and abs(int(k)) < 10 ** 6:
                k = str(int(k))  # the Python API's int keys: as the digits a TOML file has
            if not (isinstance(k, str) and re.fullmatch(r"-?(0|[1-9][0-9]*)", k, flags=re.ASCII) and len(k) <= 6):
                raise ConfigError(f"{where} has a key {_shown(k)} that is not a blade number (write it as digits, "
                                  'e.g. "2")')
            blade = int(k)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or not 0 <= v < 1:
                raise ConfigError(f"{where} [{k}] = {_shown(v)} is out of range: must be a fraction in [0, 1)")
            if v > MAX_LENGTH_LOSS:
                raise ConfigError(f"{where} [{k}] = {v!r} leaves a stub shorter than {1 - MAX_LENGTH_LOSS:.0%} of the "
                                  f"blade, too stiff to model (length_loss must be <= {MAX_LENGTH_LOSS}); "
                                  f"for a blade lost to the root, list it in [blades] missing = [{k}]")
            if blade in out:
                raise ConfigError(f"{where} names blade {blade} twice")
            out[blade] = float(v)
        return out
    raise AssertionError(spec.kind)


@dataclass(frozen=True)
class Config:
    """A validated configuration: {section: {key: value}} with every key present."""

    values: dict = field(default_factory=dict)

    def __getitem__(self, section: str) -> dict:
        return self.values[section]

    def get(self, section: str, key: str):
        return self.values[section][key]

    @property
    def structure(self) -> Structure:
        b = self.values["blades"]
        return Structure(b["count"], b["modes"], tuple(b["missing"]), self.values["autobalancer"]["balls"],
                         self.values["model"]["form"])

    @property
    def ball_mass(self) -> float:
        """m_b = rho_b pi D_b^3 / 6 (Eq. 38b), kg."""
        ab = self.values["autobalancer"]
        return ab["ball_density"] * math.pi * ab["ball_diameter"] ** 3 / 6.0

    def blade_mass_per_length(self) -> float:
        b = self.values["blades"]
        return b["density"] * b["width"] * b["thickness"]

    def blade_bending_stiffness(self) -> float:
        b = self.values["blades"]
        return b["modulus"] * b["width"] * b["thickness"] ** 3 / 12.0

    def parameters(self, rpm: float, present=None, omega_dot: float = 0.0) -> np.ndarray:
        """Parameter vector p (order of ``autobal.parameters.parameter_names``) at ``rpm``.

        ``present``: the blades of the structure (default: the configured ones);
        ``omega_dot``: the shaft's angular acceleration, rad/s^2 (0: constant speed).
        """
        v = self.values
        present = self.structure.present if present is None else present
        glob = {
            "Omega": rpm * 2 * math.pi / 60.0,
            "R_h": v["hub"]["radius"], "m_h": v["hub"]["mass"], "J_h": v["hub"]["polar_inertia"],
            "e_cc": v["hub"]["eccentricity"],
            "k_s": v["bearing"]["stiffness"], "c_s": v["bearing"]["damping"],
            "k_t": v["shaft"]["torsional_stiffness"], "c_t": v["shaft"]["torsional_damping"],
            "xi": v["blades"]["loss_factor"], "c_d": v["blades"]["drag"],
            "R_b": v["autobalancer"]["track_radius"], "m_b": self.ball_mass, "c_b": v["autobalancer"]["damping"],
            "Omega_dot": float(omega_dot),
        }
        n_b = v["blades"]["count"]
        m, EI, L = self.blade_mass_per_length(), self.blade_bending_stiffness(), v["blades"]["length"]
        loss = v["blades"]["length_loss"]
        p = [glob[name] for name, _, _ in GLOBAL_PARAMETERS]
        for b in present:
            per = {"psi": (b - 1) * 2 * math.pi / n_b, "L": L * (1.0 - loss.get(b, 0.0)), "m": m, "EI": EI}
            p += [per[name] for name, _, _ in BLADE_PARAMETERS]
        return np.array(p, dtype=float)

    def replace(self, **changes) -> "Config":
        """A copy with ``section__key=value`` changes, validated like a file."""
        doc: dict = {}
        for name, value in changes.items():
            section, key = name.split("__", 1)
            doc.setdefault(section, {})[key] = list(value) if isinstance(value, tuple) else value
        return merge(self, doc)

    def as_toml_dict(self) -> dict:
        out = {}
        for s, keys in self.values.items():
            out[s] = {k: (list(v) if isinstance(v, tuple) else ({str(a): b for a, b in v.items()} if isinstance(v, dict) else v))
                      for k, v in keys.items()}
        return out


def defaults() -> Config:
    return Config({s: {k: spec.default for k, spec in keys.items()} for s, keys in SCHEMA.items()})


def merge(base: Config, doc: dict) -> Config:
    """``base`` with the sections and keys of ``doc`` (a parsed TOML document) applied."""
    if not isinstance(doc, dict):
        raise ConfigError("a config must be a TOML table of sections")
    values = {s: dict(keys) for s, keys in base.values.items()}
    for section, keys in doc.items():
        if not isinstance(section, str):
            raise ConfigError(f"section names must be strings (one of {', '.join(SCHEMA)}), got {_shown(section)}")
        if section not in SCHEMA:
            raise ConfigError(f"unknown section [{shown(section)}]{_suggest(section, SCHEMA)}")
        if not isinstance(keys, dict):
            raise ConfigError(f"[{section}] must be a table, got {_shown(keys)}")
        for key, value in keys.items():
            if not isinstance(key, str):
                raise ConfigError(f"[{section}] key names must be strings, got {_shown(key)}")
            if key not in SCHEMA[section]:
                raise ConfigError(f"unknown key [{section}] {shown(key)}{_suggest(key, SCHEMA[section])}")
            values[section][key] = _check_value(section, key, SCHEMA[section][key], value)
    cfg = Config(values)
    _cross_checks(cfg)
    return cfg


def _cross_checks(cfg: Config) -> None:
    ab = cfg["autobalancer"]
    if not ab["ball_diameter"] < ab["track_radius"]:
        raise ConfigError(f"[autobalancer] ball_diameter = {ab['ball_diameter']!r} is out of range: "
                          f"must be below track_radius = {ab['track_radius']!r}")
    if cfg["drive"]["stall_torque"] > MAX_DRIVE_TORQUE:
        raise ConfigError(f"[drive] stall_torque = {cfg['drive']['stall_torque']!r} is out of range: must be at most "
                          f"{MAX_DRIVE_TORQUE:g} N m (MAX_DRIVE_TORQUE)")
    n_b = cfg["blades"]["count"]
    for b in cfg["blades"]["length_loss"]:
        if not 1 <= b <= n_b:
            raise ConfigError(f"[blades] length_loss names blade {b}, outside 1..{n_b}")
        if b in cfg["blades"]["missing"]:
            raise ConfigError(f"[blades] length_loss names blade {b}, which is missing")
    try:
        cfg.structure
    except StructureError as e:
        raise ConfigError(f"[blades] {e}") from None
    derived = {"[blades] mass per length (density x width x thickness)": cfg.blade_mass_per_length(),
               "[blades] bending stiffness E b t^3 / 12": cfg.blade_bending_stiffness(),
               "[autobalancer] ball mass (ball_density x pi D_b^3 / 6)": cfg.ball_mass}
    for name, value in derived.items():
        if not (math.isfinite(value) and 0 < value < MAX_MAGNITUDE):
            raise ConfigError(f"{name} = {value!r} is out of range: must lie in (0, {MAX_MAGNITUDE:g})")


MAX_CONFIG_BYTES = 1 << 20  # 1 MiB: a config names a few dozen keys


def read_config_text(path: Path) -> str:
    """The text of a config file: a regular file (not a FIFO, device or directory, which are
    refused without blocking on them) of at most ``MAX_CONFIG_BYTES``, in UTF-8."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} not found") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {str(path)!r}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"config file {str(path)!r} is not a regular file; give a TOML file")
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"config file {str(path)!r} is {st.st_size} bytes; the limit is {MAX_CONFIG_BYTES} (1 MiB)")
        try:
            data = read_fd(fd, MAX_CONFIG_BYTES)
        except OSError as e:
            if e.errno != errno.EFBIG:
                raise
            raise ConfigError(f"config file {str(path)!r} is larger than the limit of {MAX_CONFIG_BYTES} bytes (1 MiB)") from None
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"cannot read config file {str(path)!r}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {str(path)!r}: {e.strerror or e}") from None
    finally:
        os.close(fd)


#: Lengths (m) of this field are millimetres to decimetres; densities of metals and composites
#: lie in 1000-22000 kg/m^3; moduli of structural materials in 1e9-1e12 Pa.  Values far outside
#: are most likely a unit slip (mm for m, g/cm^3 for kg/m^3, GPa for Pa).
LENGTH_KEYS = (("hub", "radius"), ("blades", "length"), ("blades", "width"), ("blades", "thickness"),
               ("autobalancer", "track_radius"), ("autobalancer", "ball_diameter"))
DENSITY_KEYS = (("blades", "density"), ("autobalancer", "ball_density"))
MAX_LENGTH_M, DENSITY_RANGE, MODULUS_RANGE = 1.0, (100.0, 30000.0), (1e8, 1e13)
SPEED_FACTOR = 10.0  # speeds beyond this many times the blades' first bending frequency


def first_bending_rpm(cfg: Config) -> float:
    """The intact clamped-free blade's first bending frequency (non-rotating), in rpm:
    (1.8751)^2 sqrt(EI / (m L^4)) rad/s."""
    L = cfg.get("blades", "length")
    omega = 1.8751 ** 2 * math.sqrt(cfg.blade_bending_stiffness() / (cfg.blade_mass_per_length() * L ** 4))
    return omega * 60.0 / (2 * math.pi)


def implausible(cfg: Config, rpms=()) -> list[str]:
    """Warnings for values far outside this field's usual ranges (each one line)."""
    out = []
    for section, key in LENGTH_KEYS:
        v = cfg.get(section, key)
        if v > MAX_LENGTH_M:
            out.append(f"[{section}] {key} = {v:g} m is over {MAX_LENGTH_M:g} m, far outside this field's usual range "
                       "(a length in mm instead of m?)")
    for section, key in DENSITY_KEYS:
        v = cfg.get(section, key)
        if not DENSITY_RANGE[0] <= v <= DENSITY_RANGE[1]:
            out.append(f"[{section}] {key} = {v:g} kg/m^3 is outside {DENSITY_RANGE[0]:g}-{DENSITY_RANGE[1]:g} kg/m^3 "
                       "(a density in g/cm^3 instead of kg/m^3?)")
    v = cfg.get("blades", "modulus")
    if not MODULUS_RANGE[0] <= v <= MODULUS_RANGE[1]:
        out.append(f"[blades] modulus = {v:g} Pa is outside {MODULUS_RANGE[0]:g}-{MODULUS_RANGE[1]:g} Pa "
                   "(a modulus in GPa instead of Pa?)")
    limit = SPEED_FACTOR * first_bending_rpm(cfg)
    for rpm in rpms:
        if rpm > limit:
            out.append(f"{rpm:g} rpm is over {SPEED_FACTOR:g} times the blades' first bending frequency "
                       f"({limit / SPEED_FACTOR:.0f} rpm), far outside this model's usual range")
    return out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f'"{k}" = {_toml_value(x)}' for k, x in sorted(v.items())) + " }" if v else "{}"
    return repr(v)


def to_toml(cfg: Config) -> str:
    """``cfg`` as a config file that ``loads`` reads back, each key with its unit and meaning."""
    lines = ["# autobal model configuration (TOML, SI units); a file names only what it changes."]
    for section, keys in SCHEMA.items():
        lines += ["", f"[{section}]"]
        for key, spec in keys.items():
            value = cfg.get(section, key)
            lines.append(f"{key} = {_toml_value(value)}".ljust(32) + f"# {spec.doc}")
    return "\n".join(lines) + "\n"


def from_file(path: str | Path | None) -> Config:
    """The configuration of ``path`` (None: the defaults)."""
    if path is None:
        return defaults()
    path = Path(path)
    return from_text(read_config_text(path), where=f"{path}: ")


def from_text(text: str, where: str = "") -> Config:
    """The configuration of the TOML text ``text`` (``where`` prefixes an error, e.g. the file name)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{where}not a usable config: values are nested too deeply (arrays or tables inside each "
                          "other thousands of levels deep)") from None
    return merge(defaults(), doc)


def from_dict(doc: dict) -> Config:
    """The configuration of ``doc``, a dict of TOML sections (checked like a file)."""
    if not isinstance(doc, dict):
        raise ConfigError(f"a configuration is a table of sections, not {type(doc).__name__}")
    try:
        return merge(defaults(), doc)
    except RecursionError:
        raise ConfigError("not a usable config: values are nested too deeply") from None


# -- request limits: the one set of checks the Python API and the command line share -------------------
#
# Each raises ``BadRequest`` (a ``ValueError``; exit 2 from the command line) naming the argument
# ``name`` (the API's keyword, or the command line's option) and the allowed range.

MAX_RPM = 1e6  # far beyond any rotor; keeps Omega^2 and Omega^4 terms finite
T_END_RANGE = (1e-4, 1e4)  # s
RTOL_RANGE = (1e-13, 1e-2)
C_B_MAX_RANGE = (0.0, 1e6)  # kg/s, the upper end included, the lower one not
EXECUTORS = ("serial", "process", "dask")
BRANCHES = ("balanced", "merged", "opposed", "all", "none")


def real(value, name: str) -> float:
    """``value`` as a float: a real number (Python's or numpy's, not a bool or a string)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise BadRequest(f"{name} must be a number, got {shown(repr(value))}")
    try:
        return float(value)
    except OverflowError:
        raise BadRequest(f"{name} must be a finite number, got {shown(value)}") from None


def _g(x: float) -> str:
    """1e-13, 1e-4, 1e4, 1e6 rather than 0.0001, 10000, 1e+06."""
    t = f"{x:g}"
    if x and not -2 < math.log10(abs(x)) < 3 and math.log10(abs(x)).is_integer():
        t = f"{'-' if x < 0 else ''}1e{int(math.log10(abs(x)))}"
    return t


def check_in(value, name: str, lo: float, hi: float, unit: str = "", open_low: bool = False) -> float:
    """``value`` as a float in [lo, hi] ((lo, hi] with ``open_low``), finite."""
    v = real(value, name)
    if not (math.isfinite(v) and (lo < v if open_low else lo <= v) and v <= hi):
        u = f" {unit}" if unit else ""
        raise BadRequest(f"{name} must lie in {'(' if open_low else '['}{_g(lo)}, {_g(hi)}]{u}, got {shown(value)}")
    return v


def check_rpm(value, name: str = "rpm") -> float:
    return check_in(value, name, 0.0, MAX_RPM, "rpm")


def check_t_end(value, name: str = "t_end") -> float:
    return check_in(value, name, *T_END_RANGE, "s")


def check_rtol(value, name: str = "rtol") -> float:
    return check_in(value, name, *RTOL_RANGE)


def check_c_b_max(value, name: str = "c_b_max") -> float:
    return check_in(value, name, *C_B_MAX_RANGE, "kg/s", open_low=True)


def check_choice(value, name: str, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise BadRequest(f"{name} must be one of {', '.join(choices)}, got {shown(repr(value))}")
    return value


def check_ball_angles(cfg: Config, angles, name: str = "ball_angles") -> list[float] | None:
    """None, or ``cfg``'s number of balls of finite angles (deg) as floats."""
    if angles is None:
        return None
    n = cfg.structure.n_balls
    try:
        values = [real(a, name) for a in angles]
    except TypeError:
        raise BadRequest(f"{name} must be a list of {n} angles in degrees, got {shown(repr(angles))}") from None
    if len(values) != n or not all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE for v in values):
        raise BadRequest(f"{name} needs {n} finite angles in degrees, got {shown(repr(angles))}")
    return values


#: Sections whose keys do not enter the model's parameter vector (``Config.parameters``).
NON_MODEL_SECTIONS = {"drive": "the drive of simulate", "design": "the defaults of the design verb"}


def check_value(cfg: Config, section: str, key: str, value, name: str | None = None) -> float:
    """``value`` for [section] key, checked with the config's own rules (its range and the cross-checks)."""
    name = name or f"{section}.{key}"
    v = real(value, name)
    try:
        cfg.replace(**{f"{section}__{key}": v})
    except ConfigError as e:
        raise BadRequest(f"{name} = {shown(value)}: {e}") from None
    return v
