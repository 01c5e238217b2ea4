"""The compiled model as a Functional Mock-up Unit (FMI 2.0 or 3.0 Model Exchange).

``export(cfg, rpm, out, fmi)`` writes ``out`` (a ``.fmu`` zip archive) from the verified generated C
of the configured structure (``autobal_model.c`` / ``.h`` of its source directory, read through the
manifest check of ``cache.read_artifact``) and jinja2 templates (``templates/``): the model core
(``fmu_core.c.j2``: the values of an instance and the registry functions ``rhs`` and ``outputs``),
the FMI wrapper of the version around it (``fmi2_model.c.j2`` / ``fmi3_model.c.j2``), and
``modelDescription.xml`` generated from the model's parameter table (``parameters.json``: names,
units, docs) and coordinate order (plus ``sources/buildDescription.xml`` for FMI 3.0).  No sympy:
only a cache miss of the structure's sources derives.

The FMU (variables in value-reference order; docs/fmu.md has the whole contract):

- states x = [q; qd] (2N) in the model's state order (``model.coordinates``; rates carry the
  suffix ``_d``), start values at the equilibrium of the configured rotor at ``rpm``
  (``simulate.initial_state``: the balanced one where it exists), nominals the scales of the
  runtime integrator's absolute tolerance (``simulate.state_scale``);
- their derivatives ``der(<state>)``;
- every entry of the parameter vector p as a tunable parameter with its SI unit and configured
  value, except the speed ``Omega`` (rad/s), which is an input starting at ``rpm``; the speed rate
  ``Omega_dot`` (rad/s^2) is an input starting at 0: an entry of p when the model has one, else
  stored without effect (the description says so);
- outputs ``bearing_load`` (N), ``hub_v``, ``hub_w`` (m), ``tip_<blade>`` (m) per present blade,
  ``ball_angle_<k>`` (rad, the state itself: not wrapped);
- FMI 3.0 only: the independent variable ``time`` after the outputs.

The binary is built here with gcc for Linux x86_64 (``binaries/linux64/<modelIdentifier>.so``,
FMI 3.0: ``binaries/x86_64-linux/``) with the FMI headers that the package fmpy ships
(``fmpy/c-code``), and ``sources/`` carries the C
for an importer on another platform.  The archive is written to a temporary file beside ``out``
and renamed, so ``out`` is either the whole FMU or untouched.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import jinja2

from ... import __version__
from ...files import current_umask
from ...artifacts import C_HEADER, C_SOURCE, CC, CFLAGS, HEADER
from .cache import read_artifact
from .errors import EnvironmentFailure, SettingError

#: FMI versions ``export`` writes.
FMI_VERSIONS = (2, 3)
#: Names fixed by the FMI standards ("FMU Distribution": section 2.3 of FMI 2.0, 2.5 of FMI 3.0).
MODEL_DESCRIPTION = "modelDescription.xml"
BUILD_DESCRIPTION = "buildDescription.xml"  # FMI 3.0, in sources/
PLATFORM = {2: "linux64", 3: "x86_64-linux"}


@dataclass(frozen=True)
class Flavour:
    """What differs between the FMI versions: templates, the wrapper's name in sources/, the binary's folder."""

    version: str
    c_template: str
    xml_template: str
    wrapper_source: str
    platform: str


FLAVOURS = {
    2: Flavour("2.0", "fmi2_model.c.j2", "fmi2_modelDescription.xml.j2", "autobal_fmi2.c", PLATFORM[2]),
    3: Flavour("3.0", "fmi3_model.c.j2", "fmi3_modelDescription.xml.j2", "autobal_fmi3.c", PLATFORM[3]),
}
#: The FMI 2.0 wrapper's file name inside ``sources/``.
WRAPPER_SOURCE = FLAVOURS[2].wrapper_source
#: The speed parameter (an FMI input) and its rate (an input; an entry of p once the model has it).
SPEED, RATE = "Omega", "Omega_dot"
#: gcc flags of the FMU binary beyond ``artifacts.CFLAGS``: export only the FMI functions.
FMU_FLAGS = ("-fvisibility=hidden",)
#: ``DefaultExperiment`` tolerance: the default ``rtol`` of ``autobal simulate``.
DEFAULT_TOLERANCE = 1e-6

_env = jinja2.Environment(loader=jinja2.PackageLoader("autobal.runtime.engine", "templates"),
                          undefined=jinja2.StrictUndefined, keep_trailing_newline=True, trim_blocks=True,
                          lstrip_blocks=True, autoescape=jinja2.select_autoescape(["xml.j2"], default=False))


class FmuBuildError(EnvironmentFailure):
    """The C compiler failed on the FMU's sources (exit 4: the sources are generated and verified)."""


class OutputError(OSError):
    """Writing the FMU file failed: ``errno`` and ``strerror`` of the failure, ``filename`` the FMU's
    path (not the temporary file's), so the caller can say which output and why."""


# -- units ---------------------------------------------------------------------------------------

#: SI base-unit exponents (FMI 2.0 ``BaseUnit`` attributes) of the symbols in the parameter tables.
_SYMBOLS = {"kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1},
            "N": {"kg": 1, "m": 1, "s": -2}}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def base_unit(unit: str) -> tuple[tuple[str, int], ...]:
    """The SI base exponents of ``unit``, written as in ``parameters.json`` ("kg m^2", "N/m", "rad/s^2").

    >>> base_unit("N m s")
    (('kg', 1), ('m', 2), ('s', -1))
    """
    num, _, den = unit.partition("/")
    exps: dict[str, int] = {}
    for sign, part in ((1, num), (-1, den)):
        for token in part.split():
            sym, _, e = token.partition("^")
            if sym not in _SYMBOLS or (e and not re.fullmatch(r"-?\d+", e)):
                raise ValueError(f"unit {unit!r}: unknown symbol {token!r}")
            for b, k in _SYMBOLS[sym].items():
                exps[b] = exps.get(b, 0) + sign * k * (int(e) if e else 1)
    return tuple((b, exps[b]) for b in _BASE_ORDER if exps.get(b))


def _per_time(unit: str, power: int = 1) -> str:
    """``unit`` divided by s^power, in the tables' notation ("m" -> "m/s", "m/s" -> "m/s^2")."""
    num, _, den = unit.partition("/")
    s = sum(int(t.partition("^")[2] or 1) for t in den.split() if t.partition("^")[0] == "s") + power
    rest = [t for t in den.split() if t.partition("^")[0] != "s"]
    den_txt = " ".join(rest + ([f"s^{s}" if s != 1 else "s"] if s else []))
    return f"{num}/{den_txt}" if den_txt else num


# -- the variable table --------------------------------------------------------------------------

@dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    causality: str
    variability: str
    initial: str | None
    unit: str
    description: str
    start: str | None = None
    nominal: str | None = None
    derivative: int | None = None  # 1-based index of the state this is the derivative of (FMI 2.0)
    derivative_vr: int | None = None  # value reference of that state (FMI 3.0)


def _num(v: float) -> str:
    """A float that reads back exactly (C and XML): Python's shortest round-trip repr."""
    text = repr(float(v))
    if text in ("nan", "inf", "-inf"):
        raise ValueError(f"non-finite start value {text}")
    return text


def _coordinate_doc(c: str) -> tuple[str, str]:
    """(unit, description) of coordinate ``c`` (derive/symbols.py's conventions)."""
    if c in ("v_h", "w_h"):
        return "m", f"hub centre {c[0]} in the rotating frame"
    if c == "phi":
        return "rad", "elastic twist of the shaft"
    if c.startswith("eta_"):
        _, blade, mode = c.split("_")
        return "m", f"modal coordinate {mode} of blade {blade}"
    if c.startswith("phi_b"):
        return "rad", f"angle of ball {c[5:]} from h2"
    raise ValueError(f"unknown coordinate {c!r}")


def describe(model, p, x0, rpm: float, label: str, source_key: str, fmi: int = 2) -> dict:
    """The template context: every FMI variable of ``model`` (a ``CompiledModel``) with its value
    reference, the output map and the model structure.  ``p`` (P,) the configured parameter vector
    at ``rpm``; ``x0`` (2N,) the start state in ``model.coordinates`` order.  FMI 3.0 adds the
    independent variable ``time`` after the outputs."""
    from .simulate import state_scale

    coords = list(model.coordinates)
    n, names = len(coords), list(model.parameter_names)
    nx, np_ = 2 * n, len(names)
    table = {e["name"]: e for e in model.table["parameters"]}
    if SPEED not in names:
        raise ValueError(f"the parameter vector has no {SPEED}")
    nominal = state_scale(coords)
    vars_: list[Variable] = []
    for i in range(nx):
        c = coords[i % n]
        unit, doc = _coordinate_doc(c)
        name = c if i < n else f"{c}_d"
        vars_.append(Variable(name, i, "local", "continuous", "exact", unit if i < n else _per_time(unit),
                              doc if i < n else f"rate of {c}: {doc}", _num(x0[i]), _num(nominal[i])))
    for i in range(nx):
        s = vars_[i]
        vars_.append(Variable(f"der({s.name})", nx + i, "local", "continuous", "calculated", _per_time(s.unit),
                              f"time derivative of {s.name}", derivative=i + 1, derivative_vr=i))
    vr_p = 2 * nx
    for j, name in enumerate(names):
        e = table[name]
        if name == SPEED:
            vars_.append(Variable(name, vr_p + j, "input", "continuous", None, e["unit"],
                                  f"{e['doc']} (input; starts at {rpm:g} rpm)", _num(p[j])))
        elif name == RATE:
            vars_.append(Variable(name, vr_p + j, "input", "continuous", None, e["unit"], e["doc"] + " (input)", "0.0"))
        else:
            vars_.append(Variable(name, vr_p + j, "parameter", "tunable", None, e["unit"], e["doc"], _num(p[j])))
    rate_in_p = RATE in names
    vr_rate = vr_p + np_
    if not rate_in_p:
        vars_.append(Variable(RATE, vr_rate, "input", "continuous", None, "rad/s^2",
                              "shaft angular acceleration: no effect, the generated model has no parameter "
                              f"{RATE} (constant speed); set {SPEED} instead", "0.0"))
    vr_y = vr_rate + (0 if rate_in_p else 1)
    iv, iw = coords.index("v_h"), coords.index("w_h")
    blades = list(model.structure.present)
    balls = [i for i, c in enumerate(coords) if c.startswith("phi_b")]
    # (name, unit, doc, kind, index, the states it depends on): kind and index as Y_KIND / Y_INDEX of the C
    outputs = [("bearing_load", "N", "bearing load ||F_b|| = k_s sqrt(v_h^2 + w_h^2) (Eq. 39)", 0, 0, [iv, iw]),
               ("hub_v", "m", "hub deflection v_h (rotating frame)", 2, iv, [iv]),
               ("hub_w", "m", "hub deflection w_h (rotating frame)", 2, iw, [iw])]
    outputs += [(f"tip_{b}", "m", f"tip deflection w(L) = sum_j phi_j(1) eta_{b}_j of blade {b}", 1, k,
                 [i for i, c in enumerate(coords) if c.startswith(f"eta_{b}_")]) for k, b in enumerate(blades)]
    outputs += [(f"ball_angle_{k + 1}", "rad", f"angle of ball {k + 1} from h2 (the state {coords[i]}, not wrapped)",
                 2, i, [i]) for k, i in enumerate(balls)]
    for k, (name, unit, doc, *_) in enumerate(outputs):
        vars_.append(Variable(name, vr_y + k, "output", "continuous", "calculated", unit, doc))
    assert [v.vr for v in vars_] == list(range(len(vars_)))  # so the FMI 2.0 index of a variable is its vr + 1
    # Dependencies (value references of states and inputs): der(q_i) = qd_i; der(qd) depends on every
    # state and on the speed (and its rate once the model has it); the outputs on the states above.
    speed_vrs = [vr_p + names.index(SPEED)] + ([vr_p + names.index(RATE)] if rate_in_p else [])
    ders = [{"vr": nx + i, "dependency_vrs": [n + i] if i < n else list(range(nx)) + speed_vrs} for i in range(nx)]
    outs = [{"vr": vr_y + k, "dependency_vrs": o[5]} for k, o in enumerate(outputs)]
    for d in ders + outs:
        d["index"], d["dependencies"] = d["vr"] + 1, [r + 1 for r in d["dependency_vrs"]]
    units = sorted({v.unit for v in vars_ if v.unit})
    extra = {"vr_time": vr_y + len(outputs)} if fmi == 3 else {}
    # At initialization the parameters are knowns too (FMI 3.0 lists them; a superset is allowed, and
    # CasADi's importer needs the attribute): every parameter, on top of the run-time dependencies.
    param_vrs = [vr_p + j for j, name in enumerate(names) if name not in (SPEED, RATE)]
    initial = sorted(({"vr": d["vr"], "dependency_vrs": sorted(d["dependency_vrs"] + param_vrs)} for d in outs + ders),
                     key=lambda d: d["vr"])
    return {**extra, "output_vrs": [d["vr"] for d in outs], "initial_unknown_vrs": initial,
        "variables": vars_, "units": [{"name": u, "base": base_unit(u)} for u in units],
        "outputs": outs, "derivatives": ders, "initial_unknowns": [d["vr"] + 1 for d in initial],
        "output_names": [o[0] for o in outputs], "y_kind": [o[3] for o in outputs], "y_index": [o[4] for o in outputs],
        "n_tips": len(blades), "nx": nx, "np": np_, "ny": len(outputs), "vr_der": nx, "vr_p": vr_p,
        "vr_rate": vr_rate if not rate_in_p else vr_p + names.index(RATE), "vr_y": vr_y, "vr_end": vr_y + len(outputs),
        "rate_in_p": rate_in_p, "x_start": [_num(v) for v in x0], "p_start": [_num(v) for v in p],
        "nominal": [_num(v) for v in nominal], "rpm": f"{rpm:g}", "equilibrium": label, "source_key": source_key,
    }


def model_identifier(slug: str) -> str:
    """The FMI model identifier (a C identifier: the binary's name and the fmi2 function prefix) of a structure."""
    return "autobal_" + re.sub(r"[^0-9A-Za-z_]", "_", slug)


def render(model, p, x0, rpm: float, label: str, source_key: str, fmi: int = 2,
           co_simulation: bool = False) -> tuple[str, str, dict]:
    """(wrapper C, modelDescription.xml, context) of ``model`` for FMI version ``fmi``; see ``describe``.
    For FMI 3.0 the context also holds ``build_description`` (sources/buildDescription.xml)."""
    flavour = FLAVOURS[fmi]
    ctx = describe(model, p, x0, rpm, label, source_key, fmi)
    ctx["co_simulation"] = bool(co_simulation)
    slug = model.structure.slug()
    ident = model_identifier(slug)
    # The GUID identifies this modelDescription: a hash of everything it states (the sources by their key).
    digest = hashlib.sha256(json.dumps({"fmi": fmi, **{k: v for k, v in ctx.items() if k != "variables"}},
                                       sort_keys=True, default=str)
                            .encode() + json.dumps([v.__dict__ for v in ctx["variables"]]).encode()).digest()
    guid = "{" + str(uuid.UUID(bytes=digest[:16])) + "}"
    header = HEADER.format(key=source_key)
    ctx.update(header=header, slug=slug, model_identifier=ident, model_name=f"autobal {slug}", guid=guid,
               version=__version__, c_source=C_SOURCE, c_header=C_HEADER, wrapper_source=flavour.wrapper_source,
               tolerance=_num(DEFAULT_TOLERANCE),
               description=(f"autobal model {slug}: bladed disk with ball autobalancer (DeSmidt, AIAA J. 2010), "
                            f"source key {source_key}; start values: {label} at {rpm:g} rpm"))
    if fmi == 3:
        ctx["build_description"] = _env.get_template("fmi3_buildDescription.xml.j2").render(ctx)
    return _env.get_template(flavour.c_template).render(ctx), _env.get_template(flavour.xml_template).render(ctx), ctx


# -- build and pack ------------------------------------------------------------------------------

def fmi_headers() -> Path:
    """The directory of the FMI headers shipped by the package fmpy (found without importing it)."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.submodule_search_locations:
        raise SettingError("export-fmu needs the FMI headers of the package fmpy; fix: pip install fmpy "
                           "(or 'autobal[fmu]')")
    d = Path(list(spec.submodule_search_locations)[0]) / "c-code"
    for header in ("fmi2Functions.h", "fmi3Functions.h"):
        if not (d / header).is_file():
            raise SettingError(f"the fmpy installation has no {d / header}; fix: reinstall fmpy")
    return d


def _compile(src: Path, binary: Path, cc: str = CC, wrapper: str = WRAPPER_SOURCE) -> None:
    cmd = [cc, *CFLAGS, *FMU_FLAGS, "-shared", "-I", str(src), "-I", str(fmi_headers()), "-o", str(binary),
           str(src / wrapper), "-lm"]
    from .build import run_compiler  # its own process group, killed whole on an interrupt

    try:
        proc = run_compiler(cmd, src, desc="FMU compile", progress=False)
    except OSError as e:
        raise FmuBuildError(f"cannot run the C compiler {cc!r}: {e.strerror or e}") from None
    if proc.returncode != 0:
        raise FmuBuildError(f"{cc} failed ({proc.returncode}) on the FMU wrapper: {proc.stderr.strip()[:2000]}")


def _part(out: Path) -> tuple[int, str]:
    """The temporary file beside ``out`` that the archive is written to (descriptor, path)."""
    return tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)


def check_writable(out) -> None:
    """Create and remove the temporary file beside ``out`` that ``export`` writes the archive to:
    the directory really takes a new file (``os.access`` says yes for root where none can be made,
    e.g. in /proc).  ``OutputError`` otherwise."""
    out = Path(out)
    try:
        fd, tmp = _part(out)
    except OSError as e:
        raise OutputError(e.errno, e.strerror or str(e), str(out)) from None
    os.close(fd)
    Path(tmp).unlink(missing_ok=True)


def _zip(entries: dict[str, bytes], out: Path) -> None:
    """Write the archive to a temporary file beside ``out`` and rename it onto ``out``.  Entries
    carry a fixed date, so the same model gives the same bytes.  ``OutputError`` (naming ``out``)
    if the file system refuses."""
    try:
        _write_zip(entries, out)
    except OSError as e:
        raise OutputError(e.errno, e.strerror or str(e), str(out)) from None


def _write_zip(entries: dict[str, bytes], out: Path) -> None:
    fd, tmp = _part(out)
    try:
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
                info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, entries[name])
        os.chmod(tmp, 0o666 & ~current_umask())  # as open() would make it (mkstemp's is 0600)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def export(cfg, rpm: float, out: Path, fmi: int = 2, co_simulation: bool = False) -> dict:
    """Write the FMU of the configured rotor to ``out``; start values at the equilibrium at ``rpm``.

    ``co_simulation``: the FMU also offers Co-Simulation, integrating itself with the embedded
    Dormand-Prince 5(4) method of ``templates/fmu_core.c.j2`` at the importer's relative tolerance
    (default ``DEFAULT_TOLERANCE``) with absolute tolerances tolerance x nominal.

    Returns a summary: path, FMI version, model identifier, GUID, source key, numbers of states,
    parameters, inputs and outputs, and the equilibrium used.
    """
    from .analysis import model_of
    from .simulate import initial_state

    if fmi not in FMI_VERSIONS:
        raise ValueError(f"FMI version {fmi} is not written (one of {', '.join(map(str, FMI_VERSIONS))})")
    out = Path(out)
    fmi_headers()  # before any work
    check_writable(out)
    model = model_of(cfg.structure)
    p = cfg.parameters(rpm, cfg.structure.present)
    x0, label = initial_state(cfg, rpm)
    key = model.report.source_key
    files = read_artifact(Path(model.source_dir), [C_SOURCE, C_HEADER])  # checked against the manifest
    c_text, xml, ctx = render(model, p, x0, rpm, label, key, fmi, co_simulation)
    flavour = FLAVOURS[fmi]
    ident = model_identifier(model.structure.slug())
    with tempfile.TemporaryDirectory(prefix="autobal-fmu-") as tmp:
        src = Path(tmp)
        (src / C_SOURCE).write_bytes(files[C_SOURCE])
        (src / C_HEADER).write_bytes(files[C_HEADER])
        (src / flavour.wrapper_source).write_text(c_text)
        binary = src / f"{ident}.so"
        _compile(src, binary, wrapper=flavour.wrapper_source)
        entries = {MODEL_DESCRIPTION: xml.encode(), f"binaries/{flavour.platform}/{ident}.so": binary.read_bytes(),
                   f"sources/{flavour.wrapper_source}": c_text.encode(), f"sources/{C_SOURCE}": files[C_SOURCE],
                   f"sources/{C_HEADER}": files[C_HEADER]}
        if fmi == 3:
            entries[f"sources/{BUILD_DESCRIPTION}"] = ctx["build_description"].encode()
        _zip(entries, out)
    by = lambda c: [v.name for v in ctx["variables"] if v.causality == c]  # noqa: E731
    return {"path": str(out), "fmi_version": flavour.version, "kind": "ModelExchange" + (", CoSimulation" if co_simulation else ""), "model_identifier": ident,
            "guid": ctx["guid"], "source_key": key, "structure": model.structure.slug(), "rpm": rpm,
            "equilibrium": label, "states": ctx["nx"], "parameters": len(by("parameter")), "inputs": by("input"),
            "outputs": by("output"), "rate_has_effect": ctx["rate_in_p"], "platforms": [flavour.platform]}
