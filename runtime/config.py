"""Model configuration: TOML in SI units, validated against the schema of the interface.

Defaults are the paper's Tables 1-2, with the hub mass m_h = 0.0704 kg (Table 1 prints
0.704 kg; the paper's own results need 0.0704 kg, see shared/paper/NOTES.md fact 1).
A config file names only what it changes.  Unknown keys, wrong types and values out of
their physical range are ``ConfigError``s that name the key (and the nearest valid key,
or the allowed range).
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..derive.structure import Structure, StructureError
from ..derive.symbols import BLADE_PARAMETERS, GLOBAL_PARAMETERS


class ConfigError(ValueError):
    """A user error in a configuration (one line)."""


# (section, key) -> (default, kind, check, range text)
POSITIVE, NONNEG, ANY, FRACTION = "positive", "nonneg", "any", "fraction"
MAX_MAGNITUDE = 1e15  # no SI value of this model comes near; beyond it the arithmetic overflows


@dataclass(frozen=True)
class Key:
    default: Any
    kind: str  # "float", "int", "str", "blade_list", "length_loss"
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
        "mass": Key(0.0704, "float", POSITIVE, doc="m_h, kg (Table 1 prints 0.704; NOTES.md fact 1)"),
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
        "length_loss": Key({}, "length_loss", doc="blade number -> fraction of length lost, in [0, 1)"),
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
}


def _suggest(name: str, options) -> str:
    near = difflib.get_close_matches(name, list(options), n=1, cutoff=0.5)
    return f" (did you mean {near[0]!r}?)" if near else ""


def _check_value(section: str, key: str, spec: Key, value):
    where = f"[{section}] {key}"
    if spec.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number ({spec.range_text()}), got {value!r}")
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
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        if value < spec.lo or (spec.hi is not None and value > spec.hi):
            raise ConfigError(f"{where} = {value!r} is out of range: must be {spec.range_text()}")
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or value not in spec.choices:
            raise ConfigError(f"{where} = {value!r} is not allowed: must be {spec.range_text()}")
        return value
    if spec.kind == "blade_list":
        if not isinstance(value, list) or any(isinstance(b, bool) or not isinstance(b, int) for b in value):
            raise ConfigError(f"{where} must be a list of blade numbers, got {value!r}")
        return tuple(value)
    if spec.kind == "length_loss":
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table of blade number -> fraction, got {value!r}")
        out = {}
        for k, v in value.items():
            try:
                blade = int(k)
            except (TypeError, ValueError):
                raise ConfigError(f"{where} has a key {k!r} that is not a blade number") from None
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
                raise ConfigError(f"{where} [{k}] = {v!r} is out of range: must be a fraction in [0, 1)")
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

    def parameters(self, rpm: float, present=None) -> np.ndarray:
        """Parameter vector p (order of ``symbols.parameter_names``) at ``rpm``.

        ``present``: the blades of the structure (default: the configured ones).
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
        if section not in SCHEMA:
            raise ConfigError(f"unknown section [{section}]{_suggest(section, SCHEMA)}")
        if not isinstance(keys, dict):
            raise ConfigError(f"[{section}] must be a table, got {keys!r}")
        for key, value in keys.items():
            if key not in SCHEMA[section]:
                raise ConfigError(f"unknown key [{section}] {key}{_suggest(key, SCHEMA[section])}")
            values[section][key] = _check_value(section, key, SCHEMA[section][key], value)
    cfg = Config(values)
    _cross_checks(cfg)
    return cfg


def _cross_checks(cfg: Config) -> None:
    ab = cfg["autobalancer"]
    if not ab["ball_diameter"] < ab["track_radius"]:
        raise ConfigError(f"[autobalancer] ball_diameter = {ab['ball_diameter']!r} is out of range: "
                          f"must be below track_radius = {ab['track_radius']!r}")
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


def load(path: str | Path | None) -> Config:
    """The configuration of ``path`` (None: the defaults)."""
    if path is None:
        return defaults()
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read config file {str(path)!r}: {e}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return merge(defaults(), doc)


def loads(text: str) -> Config:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}") from None
    return merge(defaults(), doc)
