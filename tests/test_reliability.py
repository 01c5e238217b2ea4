"""Reliability: fuzzing of the config parser and the command line, a physics invariant
(the Jacobi integral), properties over random structures/parameters/states, and the
numerical honesty of the solvers (a failure is reported as one, never as a result).

The command-line contract (shared/spec/interface.md): every outcome is exit 0, 2 or 3;
exit 2 is one line "autobal: error: ..." on stderr, nothing on stdout and no files;
exit 3 is one "autobal: numerical failure: ..." line and, with --json, the object with
"converged": false; never a Python traceback.

Cost: the fuzzers keep every *valid* configuration on the committed structures
(8 blades, 3 modes, balls in {0, 2}, blades 3 then 4 lost) so nothing new is derived
beyond b8m3-k0; most random documents fail validation at once.  The property tests use a
small pool of small structures compiled once per session.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, note, settings, strategies as st

from autobal.structure import Structure
from autobal.runtime.cli import main as cli
from autobal.runtime.engine import config as cfgmod, equilibrium as eqm, simulate as sim
from autobal.runtime.engine.config import defaults
from autobal.runtime.engine.compiled import CompiledModel

from conftest import loaded

HANG_GUARD_S = 300  # per case; only against a hang, never a timing assertion

FUZZ = dict(deadline=None, database=None, derandomize=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
#: Subprocess cases cost ~2 s each: no shrinking (it would rerun a failure hundreds of times).
SUBPROCESS_FUZZ = dict(FUZZ, phases=[Phase.explicit, Phase.reuse, Phase.generate])


# -- running the command line -------------------------------------------------------------------


def _autobal_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("autobal")
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, "-c", "import sys; from autobal.runtime.cli import main; sys.exit(main())"]


@contextlib.contextmanager
def _hang_guard(seconds: int = HANG_GUARD_S):
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def boom(signum, frame):
        raise TimeoutError(f"no result within {seconds} s (hang guard)")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_inproc(argv: list[str], cwd: Path) -> tuple[object, str, str]:
    """``cli.main(argv)`` in this process: (exit status, stdout, stderr).

    An exception escaping ``main`` is what the installed script would show as a
    traceback, so it is returned as such (status "traceback")."""
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with _hang_guard(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main(argv)
            except SystemExit as e:  # argparse's --help
                rc = e.code if isinstance(e.code, int) else 2
            except Exception:  # noqa: BLE001 - this is what a user would see as a traceback
                rc = "traceback"
                err.write(traceback.format_exc())
    finally:
        os.chdir(old)
    return rc, out.getvalue(), err.getvalue()


def run_subprocess(argv: list[str], cwd: Path) -> tuple[object, str, str]:
    proc = subprocess.run(_autobal_cmd() + argv, cwd=cwd, capture_output=True, text=True,
                          timeout=HANG_GUARD_S, env=dict(os.environ))
    return proc.returncode, proc.stdout, proc.stderr


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _has_false_converged(obj) -> bool:
    if isinstance(obj, dict):
        return obj.get("converged") is False or any(_has_false_converged(v) for v in obj.values())
    if isinstance(obj, list):
        return any(_has_false_converged(v) for v in obj)
    return False


def _json_mode(argv: list[str]) -> bool:
    """--json was asked for (and no --help, which prints its text and exits 0)."""
    return "--json" in argv and not any(t == "-h" or t.startswith("--h") for t in argv)


def check_contract(rc, out: str, err: str, *, json_mode: bool, root: Path | None = None, before=None) -> None:
    ctx = f"exit {rc!r}\n--- stdout ---\n{out[:3000]}\n--- stderr ---\n{err[-6000:]}"
    assert "Traceback" not in err, ctx
    assert rc in (0, 2, 3), ctx
    lines = [l for l in err.replace("\r", "\n").split("\n") if l.strip()]  # not splitlines: \x1e is no newline
    if rc == 2:
        assert out == "", ctx
        assert len(lines) == 1 and lines[0].startswith("autobal: error:"), ctx
        if root is not None:
            assert _tree(root) == before, "files written on a user error\n" + ctx
    elif rc == 3:
        failures = [l for l in lines if l.startswith("autobal: numerical failure:")]
        assert len(failures) == 1, ctx
        if json_mode:
            obj = json.loads(out)
            assert isinstance(obj, dict) and _has_false_converged(obj), ctx
    elif rc == 0 and json_mode and out.strip():
        obj = json.loads(out)  # one JSON object and nothing else
        assert isinstance(obj, dict), ctx


# -- strategies: TOML documents -------------------------------------------------------------------


def _toml_key(k: str) -> str:
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if ("." in r or "e" in r) else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "isoformat"):
        return v.isoformat()
    raise TypeError(v)


NUMBERLIKE = ["nan", "inf", "-inf", "1e999", "-1e400", "0x10", "1_000", "0.07", "", " 3 ", "8", "1e-300",
              "-0", "+1", "0.0704 kg", "NaN"]

scalars = st.one_of(
    st.booleans(),
    st.integers(-10**6, 10**6),
    st.integers(-10**400, 10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(NUMBERLIKE),
    st.text(max_size=6),
    st.dates(),
)
junk = st.recursive(scalars, lambda ch: st.lists(ch, max_size=3)
                    | st.dictionaries(st.text(max_size=5), ch, max_size=3), max_leaves=5)

SCHEMA = cfgmod.SCHEMA
ALL_KEYS = [(s, k) for s, keys in SCHEMA.items() for k in keys]
#: Valid structures the fuzzers may reach: (balls, missing), 8 blades, 3 modes, exact form.
STRUCTURE_POOL = [(2, []), (2, [3]), (0, [])]


def _valid_value(draw, section, key, structure):
    spec = SCHEMA[section][key]
    balls, missing = structure
    if (section, key) == ("autobalancer", "balls"):
        return balls
    if (section, key) == ("blades", "missing"):
        return missing
    if spec.kind == "int":  # count, modes: the default only (no new derivation)
        return spec.default
    if spec.kind == "str":
        return "exact"
    if spec.kind == "text":  # free text the design verb parses; the config reader only bounds it
        return spec.default
    if spec.kind == "length_loss":
        blades = [b for b in range(1, 9) if b not in missing]
        return draw(st.dictionaries(st.sampled_from([str(b) for b in blades]),
                                    st.floats(0.0, 0.9) | st.sampled_from([0, 0.0]), max_size=3))
    if spec.rule == cfgmod.ANY:
        return draw(st.floats(-1e-4, 1e-4) | st.just(0.0))
    moderate = st.floats(0.3, 3.0).map(lambda f: spec.default * f)
    extreme = (st.sampled_from([1e-300, 1e300, 5e-324, 1.7e308, 1e-12, 1e12]) | st.integers(1, 10**9)
               | st.integers(10**308, 10**400))
    zero = st.just(0.0) if spec.rule == cfgmod.NONNEG else moderate
    return draw(st.one_of(moderate, moderate, moderate, zero, extreme))


def _invalid_value(draw, section, key):
    spec = SCHEMA[section][key]
    types = st.one_of(st.sampled_from(NUMBERLIKE), st.booleans(), st.lists(st.integers(0, 9), max_size=2),
                      st.dictionaries(st.text(max_size=3), st.integers(), max_size=2), st.dates())
    if spec.kind == "float":
        bad = st.floats(max_value=0.0) if spec.rule == cfgmod.POSITIVE else st.floats(max_value=-1e-300)
        if spec.rule == cfgmod.ANY:
            bad = st.sampled_from([math.nan, math.inf, -math.inf])
        return draw(st.one_of(bad, st.sampled_from([math.nan, math.inf, -math.inf]), types))
    if spec.kind == "int":  # never a valid integer (a huge count would start a huge derivation)
        bad = st.integers(-10**20, spec.lo - 1)
        if spec.hi is not None:
            bad = bad | st.integers(spec.hi + 1, 10**20)
        return draw(st.one_of(bad, st.floats(allow_nan=True), st.booleans(), st.sampled_from(NUMBERLIKE)))
    if spec.kind == "str":
        return draw(st.one_of(st.text(max_size=6).filter(lambda s: s not in spec.choices),
                              st.sampled_from(["Exact", "PAPER", " exact", "exact\n"]), st.integers(), st.booleans()))
    if spec.kind == "text":
        return draw(st.one_of(st.integers(), st.booleans(), st.floats(), st.lists(st.text(max_size=2), max_size=2),
                              st.sampled_from(["x" * 1001, "a\nb", "tab\there", "\x00"])))
    if spec.kind == "blade_list":
        return draw(st.sampled_from([[0], [9], [3, 3], ["3"], [True], 3, "3", [1, 2, 3, 4, 5, 6, 7, 8], [-1],
                                     [2.0], [[3]], {"3": 1}, [10**30]]))
    if spec.kind == "length_loss":
        return draw(st.one_of(
            st.dictionaries(st.sampled_from(["0", "9", "x", "", "-1", "2.5", "1e1", "10000000000000000000000"]),
                            st.floats(0, 0.5), min_size=1, max_size=2),
            st.dictionaries(st.sampled_from(["1", "2"]),
                            st.one_of(st.floats(min_value=1.0), st.floats(max_value=-1e-300), st.booleans(),
                                      st.sampled_from(NUMBERLIKE), st.just(math.nan)), min_size=1, max_size=2),
            st.lists(st.floats(0, 1), max_size=2), st.floats(0, 1), st.text(max_size=3)))
    raise AssertionError(spec.kind)


def _misspell(draw, name: str) -> str:
    i = draw(st.integers(0, len(name) - 1))
    op = draw(st.sampled_from(["drop", "double", "swap", "upper"]))
    if op == "drop":
        s = name[:i] + name[i + 1:]
    elif op == "double":
        s = name[:i] + name[i] + name[i:]
    elif op == "swap" and i + 1 < len(name):
        s = name[:i] + name[i + 1] + name[i] + name[i + 2:]
    else:
        s = name.upper()
    return s


@st.composite
def config_documents(draw) -> tuple[bytes, bool]:
    """(file contents, True when it was built from schema-valid values only)."""
    kind = draw(st.sampled_from(["schema"] * 8 + ["text", "bytes"]))
    if kind == "text":
        return draw(st.text(alphabet=st.sampled_from(list('[]{}="\'.,#\n ab_09-+e')) | st.characters(),
                            max_size=60)).encode("utf-8", "surrogatepass"), False
    if kind == "bytes":
        return draw(st.binary(max_size=40)), False
    structure = draw(st.sampled_from(STRUCTURE_POOL))
    chosen = draw(st.lists(st.sampled_from(ALL_KEYS), unique=True, max_size=8))
    n_bad = draw(st.sampled_from([0, 0, 1, 1, 1, 2]))
    doc: dict = {}
    for i, (section, key) in enumerate(chosen):
        value = _invalid_value(draw, section, key) if i < n_bad else _valid_value(draw, section, key, structure)
        doc.setdefault(section, {})[key] = value
    valid = n_bad == 0 or not chosen
    extras = []
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 2]))):
        valid = False
        what = draw(st.sampled_from(["unknown_key", "misspelled_key", "unknown_section", "misspelled_section",
                                     "nested", "not_a_table", "array_of_tables"]))
        section = draw(st.sampled_from(list(SCHEMA)))
        if what == "unknown_key":
            k = draw(st.text(min_size=1, max_size=10).filter(lambda s: s not in SCHEMA[section]))
            extras.append(("key", section, k, draw(junk)))
        elif what == "misspelled_key":
            k = _misspell(draw, draw(st.sampled_from(list(SCHEMA[section]))))
            assume(k not in SCHEMA[section])
            extras.append(("key", section, k, draw(junk)))
        elif what in ("unknown_section", "misspelled_section"):
            s = _misspell(draw, section) if what == "misspelled_section" else draw(st.text(min_size=1, max_size=8))
            assume(s not in SCHEMA)
            extras.append(("table", s, None, draw(st.dictionaries(st.text(min_size=1, max_size=5), junk, max_size=2))))
        elif what == "nested":
            extras.append(("table", f"{section}.{draw(st.sampled_from(['sub', 'mass', 'x']))}", None,
                           draw(st.dictionaries(st.text(min_size=1, max_size=5), junk, max_size=2))))
        elif what == "not_a_table":
            extras.append(("top", section, None, draw(scalars)))
        else:
            extras.append(("array", section, None, draw(st.dictionaries(st.sampled_from(list(SCHEMA[section])), junk,
                                                                         max_size=2))))
    style = draw(st.sampled_from(["tables", "tables", "inline", "dotted"]))
    lines = []
    tops = [e for e in extras if e[0] == "top"]
    for _, section, _, value in tops:
        doc.pop(section, None)
        lines.append(f"{_toml_key(section)} = {_toml_value(value)}")
    for section, keys in doc.items():
        for kind_, s, k, v in extras:
            if kind_ == "key" and s == section:
                keys[k] = v
        if style == "inline":
            lines.append(f"{section} = {_toml_value(keys)}")
        elif style == "dotted":
            lines += [f"{section}.{_toml_key(k)} = {_toml_value(v)}" for k, v in keys.items()]
        else:
            lines.append(f"[{section}]")
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in keys.items()]
    for kind_, s, k, v in extras:
        if kind_ == "key" and s not in doc:
            lines.append(f"[{s}]\n{_toml_key(k)} = {_toml_value(v)}")
        elif kind_ == "table":
            lines.append("[" + ".".join(_toml_key(p) for p in s.split(".")) + "]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif kind_ == "array":
            lines.append(f"[[{s}]]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass"), valid


RPM_VALUES = ["15000", "3000", "4530", "0", "1e-300", "1e300", "-1", "-0", "nan", "inf", "-inf", "1e400", "abc",
              "", "0x10", "1_000", " 3000", "3000.5", "12e3"]


def _config_case(root: Path, data: bytes, rpm: str, branch: str | None) -> tuple[list[str], Path]:
    f = root / "config.toml"
    f.write_bytes(data)
    (root / "work").mkdir(exist_ok=True)
    argv = ["equilibrium", "--config", str(f), "--rpm", rpm, "--json"]
    if branch is not None:
        argv[1:1] = ["--branch", branch]
    return argv, root / "work"


@settings(max_examples=120, **FUZZ)
@given(doc=config_documents(),
       rpm=st.sampled_from(["15000", "15000", "3000", "4530", "0", "nan", "-1", "abc"]),
       branch=st.sampled_from([None, None, "balanced", "merged", "opposed", "none", "all", "bogus"]))
@pytest.mark.slow
def test_fuzz_config_in_process(doc, rpm, branch):
    data, valid = doc
    note(data.decode("utf-8", "replace"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        argv, cwd = _config_case(root, data, rpm, branch)
        before = _tree(root)
        rc, out, err = run_inproc(argv, cwd)
        check_contract(rc, out, err, json_mode=True, root=root, before=before)
        try:
            cfgmod.from_file(root / "config.toml")
            parsed = True
        except cfgmod.ConfigError:
            parsed = False
        if branch == "bogus":
            assert rc == 2 and "--branch" in err, (rc, err)
        elif not parsed:  # an invalid document is a user error, whatever else is wrong
            assert rc == 2, (rc, err)
        elif rpm in ("nan", "-1", "abc"):
            assert rc == 2 and "--rpm" in err, (rc, err)


@settings(max_examples=5, **SUBPROCESS_FUZZ)
@given(doc=config_documents(), rpm=st.sampled_from(["15000", "3000", "nan"]))
def test_fuzz_config_subprocess(doc, rpm):
    data, _ = doc
    note(data.decode("utf-8", "replace"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        argv, cwd = _config_case(root, data, rpm, None)
        before = _tree(root)
        rc, out, err = run_subprocess(argv, cwd)
        check_contract(rc, out, err, json_mode=True, root=root, before=before)


@pytest.mark.parametrize("text", [
    "[hubb]\nmass = 1\n",
    "[hub]\nmass = 'heavy'\n",
    "[blades]\nmissing = [1, 2, 3, 4, 5, 6, 7, 8]\n",
    "[[hub]]\n",
    "[hub\n",
    "[blades]\nmodes = 9\n",
])
def test_config_errors_through_the_installed_script(text, tmp_path):
    """The subprocess path on a fixed catalogue (the fuzz above covers it at random)."""
    f = tmp_path / "c.toml"
    f.write_text(text)
    (tmp_path / "work").mkdir()
    before = _tree(tmp_path)
    rc, out, err = run_subprocess(["equilibrium", "--config", str(f), "--rpm", "15000", "--json"], tmp_path / "work")
    check_contract(rc, out, err, json_mode=True, root=tmp_path, before=before)
    assert rc == 2


@pytest.mark.parametrize("argv, written", [
    (["equilibrium", "--rpm", "15000", "--json"], None),
    (["simulate", "--config", "{root}/lengthloss.toml", "--rpm", "15000", "--t-end", "0.01", "--out", "{root}/o",
      "--format", "csv", "--json"], "o/timeseries.csv"),
], ids=["equilibrium", "simulate-csv"])
def test_valid_runs_through_the_installed_script(argv, written, tmp_path):
    (tmp_path / "lengthloss.toml").write_text('[blades]\nlength_loss = { "2" = 0.5 }\n')
    argv = [a.replace("{root}", str(tmp_path)) for a in argv]
    rc, out, err = run_subprocess(argv, tmp_path)
    check_contract(rc, out, err, json_mode=True)
    assert rc == 0, err
    obj = json.loads(out)
    assert obj.get("solutions") or obj.get("phases")
    if written:
        assert (tmp_path / written).is_file()


# -- strategies: argument lists --------------------------------------------------------------------

CONFIGS = {
    "default": "",
    "changed": "[hub]\nmass = 0.08\n[blades]\ndrag = 0.1\n",
    "balls0": "[autobalancer]\nballs = 0\n",
    "missing3": "[blades]\nmissing = [3]\n",
    "lengthloss": '[blades]\nlength_loss = { "2" = 0.5 }\n',
    "garbage": "[hub\nmass = ",
    "invalid": "[hub]\nmass = -1\n",
}
JUNK_TOKENS = ["--json", "--bogus", "-x", "", " ", "--", "-", "--rpm", "15000", "nan", "--config", "--out",
               "--help", "-h", "\x00", "équilibre", "--branch=balanced", "--rpm=3000", "--t-end=0.01", "3000"]
EVENTS_VALID = ["0.005:3", " 0.005 : 3 ", "0.01:3", "0:3"]  # blade 3: a committed structure
EVENTS_INVALID = ["0.005:9", "0.005:0", "0.02:3", "0.005:3,0.006:3", "x", "nan:3", "inf:3", ",", "0.005:3:1",
                  "0.005", ":3", "0.001:1,0.001:2,0.001:3,0.001:4,0.001:5,0.001:6,0.001:7,0.001:8", "-0.1:3",
                  "0.005:3.5", "0.005:1e400"]


@st.composite
def argument_lists(draw, root: Path):
    cfg_name = draw(st.sampled_from(list(CONFIGS) + ["nonexistent", "directory", None, None]))
    cfg_arg = {None: None, "nonexistent": str(root / "nope.toml"), "directory": str(root)}.get(
        cfg_name, str(root / f"{cfg_name}.toml"))
    cmd = draw(st.sampled_from(["equilibrium", "modes", "simulate", "simulate", "sweep", "min-damping",
                                "generate", "compare-paper", "bogus", "", "--json"]))
    pairs: list[list[str]] = []

    def maybe(name, values, p=0.85):
        if draw(st.floats(0, 1)) < p:
            pairs.append([name, draw(st.sampled_from(values))])

    if cfg_arg is not None and cmd != "compare-paper":
        pairs.append(["--config", cfg_arg])
    if cmd in ("equilibrium", "modes", "simulate", "min-damping"):
        maybe("--rpm", RPM_VALUES, 0.95)
    if cmd == "equilibrium":
        maybe("--branch", ["balanced", "merged", "opposed", "all", "none", "bogus"], 0.5)
    if cmd == "min-damping":
        maybe("--c-b-max", ["1", "0.5", "0", "-1", "nan", "inf", "abc", "1e308", "1e-300"], 0.5)
    if cmd == "simulate":
        maybe("--t-end", ["0.01", "0.02", "0", "-1", "nan", "inf", "abc", "1e-300"], 0.95)
        no_new_structures = cfg_name not in ("balls0", "missing3")
        maybe("--events", (EVENTS_VALID if no_new_structures else []) + EVENTS_INVALID, 0.5)
        maybe("--ball-angles", ["90,270", "0,0", "10,20", "1,2,3", "nan,1", "x", "", "1e400,0", "90"], 0.4)
        maybe("--out", [str(root / "simout"), str(root / "simout" / "deep"), str(root / "balls0.toml")], 0.8)
        maybe("--format", ["npz", "csv", "xyz"], 0.4)
        maybe("--rtol", ["1e-6", "1e-4", "1e-3", "0", "-1", "nan", "abc", "inf"], 0.4)
    if cmd == "sweep":
        maybe("--rpm-from", ["3000", "15000", "0", "-1", "nan", "abc"], 0.95)
        maybe("--rpm-to", ["4000", "15000", "1e400", "abc"], 0.95)
        maybe("--steps", ["1", "2", "0", "-1", "x", "1.5"], 0.95)
        maybe("--branch", ["balanced", "all", "none", "bogus"], 0.4)
        pairs.append(["--executor", draw(st.sampled_from(["serial", "serial", "bogus"]))])
    if cmd == "compare-paper":  # a real comparison is slow: only its argument errors are fuzzed
        pairs.append(draw(st.sampled_from([["--bogus"], ["--out"], ["--json"], ["--out", "a", "b"]])))
    if cmd not in ("generate", "compare-paper", "bogus", "", "--json") and draw(st.booleans()):
        pairs.append(["--json"])
    pairs = draw(st.permutations(pairs))
    argv = ([cmd] if cmd else []) + [t for pair in pairs for t in pair]
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 2]))):  # random damage
        op = draw(st.sampled_from(["insert", "drop", "duplicate"]))
        if op == "insert":
            tok = draw(st.sampled_from(JUNK_TOKENS) | st.text(max_size=6))
            argv.insert(draw(st.integers(0, len(argv))), tok)
        elif argv:
            i = draw(st.integers(0, len(argv) - 1))
            if op == "drop":
                argv.pop(i)
            else:
                argv.insert(i, argv[i])
    # Never regenerate the committed sources, and never start a process pool.
    assume(not any(t.startswith("--com") for t in argv))
    if "sweep" in argv:
        assume("--executor" in argv and argv[len(argv) - 1 - argv[::-1].index("--executor"):][1:2] != ["process"])
    return argv


def _argv_root(tmp: str) -> Path:
    root = Path(tmp)
    for name, text in CONFIGS.items():
        (root / f"{name}.toml").write_text(text)
    (root / "work").mkdir()
    return root


@pytest.mark.slow
@settings(max_examples=150, **FUZZ)
@given(data=st.data())
def test_fuzz_arguments_in_process(data):
    with tempfile.TemporaryDirectory() as tmp:
        root = _argv_root(tmp)
        argv = data.draw(argument_lists(root), label="argv")
        before = _tree(root)
        rc, out, err = run_inproc(argv, root / "work")
        check_contract(rc, out, err, json_mode=_json_mode(argv), root=root, before=before)


@settings(max_examples=5, **SUBPROCESS_FUZZ)
@given(data=st.data())
def test_fuzz_arguments_subprocess(data):
    with tempfile.TemporaryDirectory() as tmp:
        root = _argv_root(tmp)
        argv = data.draw(argument_lists(root), label="argv")
        before = _tree(root)
        rc, out, err = run_subprocess(argv, root / "work")
        check_contract(rc, out, err, json_mode=_json_mode(argv), root=root, before=before)


# -- failure modes found by fuzzing (fixed cases, through the installed script) ---------------------


@pytest.mark.parametrize("argv", [
    ["equilibrium", "--rpm", "1e300", "--json"],
    ["modes", "--rpm", "1e300", "--json"],
    ["sweep", "--rpm-from", "1e300", "--rpm-to", "1e300", "--steps", "1", "--executor", "serial", "--json"],
    ["min-damping", "--rpm", "15000", "--c-b-max", "1e308", "--json"],
    ["simulate", "--rpm", "15000", "--t-end", "1e-300", "--json"],
    ["simulate", "--rpm", "15000", "--t-end", "0.01", "--out", "{root}/afile/sub", "--json"],
    ["simulate", "--rpm", "15000", "--t-end", "0.01", "--rtol", "nan", "--json"],
    ["simulate", "--rpm", "15000", "--t-end", "0.01", "--rtol", "-1", "--json"],
], ids=["rpm-1e300", "modes-rpm-1e300", "sweep-rpm-1e300", "c-b-max-1e308", "t-end-1e-300", "out-under-a-file",
        "rtol-nan", "rtol-negative"])
def test_hostile_arguments(argv, tmp_path):
    (tmp_path / "afile").write_text("a file, not a directory\n")
    (tmp_path / "work").mkdir()
    argv = [a.replace("{root}", str(tmp_path)) for a in argv]
    before = _tree(tmp_path)
    rc, out, err = run_inproc(argv, tmp_path / "work")
    check_contract(rc, out, err, json_mode=True, root=tmp_path, before=before)
    if "--rtol" in argv:  # a tolerance that is not a positive number is the user's error
        assert rc == 2 and "--rtol" in err, (rc, err)
    if "afile/sub" in " ".join(argv):
        assert rc == 2 and "--out" in err, (rc, err)


@pytest.mark.parametrize("text, key", [
    ("[hub]\nmass = 1e300\n", "mass"),
    ("[blades]\nloss_factor = 1e300\n", "loss_factor"),
])
def test_valid_but_extreme_config_is_not_a_user_error_without_naming_the_key(text, key, tmp_path):
    """A schema-valid value that breaks the numerics is a numerical failure (3), or a user
    error that names the key; never an anonymous linear-algebra message as exit 2."""
    f = tmp_path / "c.toml"
    f.write_text(text)
    rc, out, err = run_inproc(["equilibrium", "--config", str(f), "--rpm", "15000", "--json"], tmp_path)
    check_contract(rc, out, err, json_mode=True)
    assert rc in (0, 3) or key in err, (rc, err)


def test_huge_blade_count_is_rejected_not_a_memory_error(tmp_path):
    """[blades] count = 1e11 passes validation and builds a tuple of 1e11 blade numbers."""
    f = tmp_path / "c.toml"
    f.write_text("[blades]\ncount = 100000000000\n")

    def limit():  # 2 GB of address space: a MemoryError instead of swapping the machine
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    proc = subprocess.run(_autobal_cmd() + ["equilibrium", "--config", str(f), "--rpm", "15000", "--json"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120, preexec_fn=limit)
    check_contract(proc.returncode, proc.stdout, proc.stderr, json_mode=True)
    assert proc.returncode == 2


# -- the Jacobi integral (issue 7) ----------------------------------------------------------------

UNDAMPED = dict(bearing__damping=0.0, shaft__torsional_damping=0.0, blades__loss_factor=0.0, blades__drag=0.0,
                autobalancer__damping=0.0)
JACOBI_CASES = {
    "b3m2-k2": (dict(n_blades=3, n_modes=2, n_balls=2), {}),
    "b4m2-x2-k2-lengthloss": (dict(n_blades=4, n_modes=2, missing=(2,), n_balls=2), {"3": 0.3}),
}


def _jacobi_run(kw, length_loss, damped: bool, rtol=1e-11, changes=None):
    st_ = Structure(form="exact", **kw)
    model = loaded(form="exact", **kw)
    cfg = defaults().replace(blades__count=st_.n_blades, blades__modes=st_.n_modes,
                             blades__missing=list(st_.missing), autobalancer__balls=st_.n_balls,
                             blades__length_loss=length_loss,
                             **(changes if changes is not None else {} if damped else UNDAMPED))
    p = cfg.parameters(15000.0, st_.present)
    n = model.n_dof
    rng = np.random.default_rng(7)
    x0 = np.zeros(2 * n)
    x0[0:2] = [2e-5, -1.5e-5]  # hub off centre (m)
    x0[2] = 1e-3  # twist (rad)
    x0[3:n - st_.n_balls] = rng.normal(size=n - 3 - st_.n_balls) * 1e-4  # blade modes (m)
    x0[n - st_.n_balls:n] = [0.3, 2.0]  # balls nowhere near an equilibrium (rad)
    rates = np.concatenate([[1e-2, 1e-2, 1e-1], np.full(n - 3 - st_.n_balls, 1e-1), np.ones(st_.n_balls)])
    x0[n:] = rng.normal(size=n) * rates
    atol = 1e-2 * rtol * sim.state_scale(model.coordinates)
    t, xs, _, _ = sim.integrate_phase(model, p, x0, 0.0, 0.2, 2e-4, rtol=rtol, atol=atol)
    T, V, h = (np.array([model.energy(x, p)[i] for x in xs], dtype=float).ravel() for i in range(3))
    return t, T, V, h


@pytest.mark.parametrize("case", list(JACOBI_CASES))
def test_jacobi_integral_is_conserved_without_damping(case):
    kw, length_loss = JACOBI_CASES[case]
    t, T, V, h = _jacobi_run(kw, length_loss, damped=False)
    drift = float(np.abs(h - h[0]).max())
    exchange = float(T.max() - T.min())  # how much energy the motion actually moves around
    print(f"{case}: Jacobi h0 = {h[0]:.10g} J, max |h - h0| = {drift:.3g} J, relative {drift / abs(h[0]):.3g}, "
          f"against the kinetic-energy swing {exchange:.3g} J: {drift / exchange:.3g}")
    assert exchange > 1e-3 * abs(h[0])  # a real, non-equilibrium motion
    assert drift / abs(h[0]) < 1e-8
    assert drift / exchange < 1e-8


def test_jacobi_integral_only_decays_under_relative_damping():
    """Ball/track damping and blade material damping act on relative motion only: h never
    grows, and it falls measurably (the conservation test above can see a loss).  The
    bearing damping and the drag act on absolute velocities; the drive holding Omega then
    feeds power in, so with them h may rise: they are left out of this check."""
    kw, length_loss = JACOBI_CASES["b3m2-k2"]
    relative_only = {k: v for k, v in UNDAMPED.items() if k not in ("autobalancer__damping", "blades__loss_factor")}
    t, T, V, h = _jacobi_run(kw, length_loss, damped=False, changes=relative_only)
    assert np.all(np.diff(h) <= 1e-12 * abs(h[0]))
    assert (h[0] - h[-1]) / abs(h[0]) > 1e-4


# -- properties over a small pool of structures -------------------------------------------------------

POOL = {
    "b3m2-k2": dict(n_blades=3, n_modes=2, n_balls=2),
    "b4m2-x2-k2": dict(n_blades=4, n_modes=2, missing=(2,), n_balls=2),
    "b3m1-k0": dict(n_blades=3, n_modes=1, n_balls=0),
}


@functools.lru_cache(maxsize=None)
def _vm(name):
    m = loaded(form="exact", **POOL[name])
    return CompiledModel.open(m.structure, m.source_dir, None, None)


def _case(name, rpm, losses, psi_jitter, seed):
    kw = POOL[name]
    st_ = Structure(form="exact", **kw)
    model = loaded(form="exact", **kw)
    ll = {str(b): f for b, f in zip(st_.present, losses) if f > 0}
    cfg = defaults().replace(blades__count=st_.n_blades, blades__modes=st_.n_modes, blades__missing=list(st_.missing),
                             autobalancer__balls=st_.n_balls, blades__length_loss=ll)
    p = cfg.parameters(rpm, st_.present)
    for k, b in enumerate(st_.present):  # a random blade pattern: azimuths off their nominal places
        p[model.parameter_names.index(f"psi_{b}")] += psi_jitter * np.sin(1.0 + 2.3 * k + seed)
    rng = np.random.default_rng(seed)
    n = model.n_dof
    q = np.concatenate([rng.normal(size=2) * 1e-3, rng.normal(size=1) * 0.05,
                        rng.normal(size=n - 3 - st_.n_balls) * 1e-3, rng.uniform(0, 2 * np.pi, st_.n_balls)])
    qd = rng.normal(size=n) * np.concatenate([[0.1, 0.1, 1.0], np.full(n - 3 - st_.n_balls, 0.1),
                                             np.full(st_.n_balls, 10.0)])
    return st_, model, p, q, qd


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


cases = dict(
    name=st.sampled_from(list(POOL)),
    rpm=st.floats(0.0, 20000.0),
    losses=st.lists(st.sampled_from([0.0, 0.0, 0.1, 0.5, 0.9]) | st.floats(0.0, 0.95), min_size=4, max_size=4),
    psi_jitter=st.sampled_from([0.0, 0.0, 0.05, 0.4]),
    seed=st.integers(0, 2**31 - 1),
)


@settings(max_examples=20, **FUZZ)
@given(**cases)
def test_mass_matrix_symmetric_positive_definite(name, rpm, losses, psi_jitter, seed):
    st_, model, p, q, qd = _case(name, rpm, losses, psi_jitter, seed)
    M = model.mass_matrix(q, p)
    assert M.shape == (model.n_dof, model.n_dof)
    assert np.abs(M - M.T).max() <= 1e-13 * np.abs(M).max()
    np.linalg.cholesky(M)  # raises unless positive definite
    ev = np.linalg.eigvalsh(M)
    assert ev.min() > 1e-12 * ev.max()
    # the right-hand side solves M qdd = F: the Lagrange residual vanishes on it
    x = np.concatenate([q, qd])
    qdd = model.rhs(x, p)[model.n_dof:]
    E = model.dynamic_residual(q, qd, qdd, p)
    F = -model.dynamic_residual(q, qd, np.zeros_like(q), p)
    assert np.abs(E).max() <= 1e-9 * max(np.abs(F).max(), np.abs(M @ qdd).max())


@settings(max_examples=15, **FUZZ)
@given(**cases)
def test_compiled_functions_match_the_casadi_vm(name, rpm, losses, psi_jitter, seed):
    st_, model, p, q, qd = _case(name, rpm, losses, psi_jitter, seed)
    assert model.backend == "compiled"
    vm = _vm(name)
    assert vm.backend == "casadi-vm"
    x = np.concatenate([q, qd])
    for fn, args in [("rhs", (x, p)), ("rhs_jacobian", (x, p)), ("mass_matrix", (q, p)),
                     ("static_residual", (q, p)), ("static_jacobian", (q, p)), ("energy", (x, p)),
                     ("outputs", (x, p))]:
        a, b = getattr(model, fn)(*args), getattr(vm, fn)(*args)
        a, b = (a, b) if isinstance(a, tuple) else ((a,), (b,))
        for u, v in zip(a, b):
            assert _rel(u, v) < 1e-10, fn


@settings(max_examples=15, **FUZZ)
@given(name=st.sampled_from(["b3m2-k2", "b4m2-x2-k2"]), rpm=st.floats(6000.0, 20000.0),
       losses=cases["losses"], psi_jitter=st.sampled_from([0.0, 0.05, 0.2]), seed=st.integers(0, 2**31 - 1))
def test_balanced_equilibrium_has_no_hub_force(name, rpm, losses, psi_jitter, seed):
    st_, model, p, _, _ = _case(name, rpm, losses, psi_jitter, seed)
    e = eqm.equilibria(model, p, "balanced")[0]
    note(f"gamma = {e.gamma}, exists = {e.exists}, note = {e.note}")
    if not e.exists:  # absent: said so, with the reason (gamma > 1)
        assert e.q is None and e.gamma is not None and e.gamma > 1 and e.note
        return
    assert e.converged, e.newton
    load, _ = model.outputs(np.concatenate([e.q, np.zeros_like(e.q)]), p)
    assert float(np.ravel(load)[0]) < 1e-6
    k_s = p[model.parameter_names.index("k_s")]
    assert k_s * math.hypot(e.q[0], e.q[1]) < 1e-6
    assert np.abs(model.static_residual(e.q, p)).max() < 1e-6


# -- numerical honesty ---------------------------------------------------------------------------------


def test_newton_that_cannot_converge_says_so():
    model = loaded(form="exact", **POOL["b3m2-k2"])
    st_ = model.structure
    p = defaults().replace(blades__count=3, blades__modes=2).parameters(15000.0, st_.present)
    q0 = np.zeros(model.n_dof)
    q0[:3] = [5e-3, -5e-3, 0.3]  # far from any equilibrium
    q0[-2:] = [0.1, 0.2]
    res = eqm.newton(model, p, q0, max_it=1)
    assert res.converged is False
    assert res.iterations == 1
    assert math.isfinite(res.residual) and res.residual > eqm.RESIDUAL_TOL
    assert res.residual_raw == pytest.approx(float(np.abs(model.static_residual(res.q, p)).max()), rel=1e-12)
    assert res.message
    full = eqm.newton(model, p, q0)  # the same start with the full budget does converge, or says why not
    assert full.converged or full.message


def test_newton_on_non_finite_input_says_so():
    model = loaded(form="exact", **POOL["b3m2-k2"])
    p = defaults().replace(blades__count=3, blades__modes=2).parameters(15000.0, model.structure.present)
    q0 = np.zeros(model.n_dof)
    q0[0] = np.nan
    res = eqm.newton(model, p, q0)
    assert res.converged is False and "non-finite" in res.message


def test_newton_on_a_singular_jacobian_says_so():
    """At rest the balls feel nothing: r(q) does not depend on their angles."""
    model = loaded(form="exact", **POOL["b3m2-k2"])
    p = defaults().replace(blades__count=3, blades__modes=2).parameters(0.0, model.structure.present)
    res = eqm.newton(model, p, np.zeros(model.n_dof) + 1e-4)
    assert res.converged is False and "singular" in res.message
    assert math.isfinite(res.residual_raw)


@pytest.fixture
def crippled_newton(monkeypatch):
    """A Newton that never converges: one iteration, reported as not converged (the seeds
    of the pattern grid are close enough for one real iteration to converge)."""
    real = eqm.newton

    def never(model, p, q0, max_it=1, deflation=None):
        res = real(model, p, q0, max_it=1, deflation=deflation)
        res.converged, res.message = False, "crippled for the test"
        return res

    monkeypatch.setattr(eqm, "newton", never)


def _cli(capsys, argv):
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_cli_equilibrium_not_converged_exits_3_with_the_json(crippled_newton, capsys):
    rc, out, err = _cli(capsys, ["equilibrium", "--rpm", "15000", "--branch", "balanced", "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3
    sol = json.loads(out)["solutions"][0]
    assert sol["converged"] is False and sol["branch"] == "balanced"
    assert math.isfinite(sol["residual"]) and sol["residual"] > 0
    line = [l for l in err.splitlines() if l.startswith("autobal: numerical failure:")][0]
    assert "balanced" in line and "15000" in line and "residual" in line


def test_cli_equilibrium_all_branches_not_converged_is_not_a_success(crippled_newton, capsys):
    """With every Newton run failing, "all" must not print an empty list as a success."""
    rc, out, err = _cli(capsys, ["equilibrium", "--rpm", "15000", "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3, out


def test_cli_equilibrium_at_rest_is_not_an_empty_success(capsys):
    """0 rpm (the start of Fig. 6) with balls: either solutions, an "absent" reason, or exit 3."""
    rc, out, err = _cli(capsys, ["equilibrium", "--rpm", "0", "--json"])
    check_contract(rc, out, err, json_mode=True)
    if rc == 0:
        obj = json.loads(out)
        assert obj["solutions"] or obj["absent"], out


def test_cli_modes_not_converged_exits_3(crippled_newton, capsys):
    rc, out, err = _cli(capsys, ["modes", "--rpm", "15000", "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3 and json.loads(out)["converged"] is False
    assert "residual" in err


def test_cli_min_damping_not_converged_exits_3(crippled_newton, capsys):
    rc, out, err = _cli(capsys, ["min-damping", "--rpm", "15000", "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3 and json.loads(out)["converged"] is False


def test_cli_simulate_initial_state_not_converged_exits_3(crippled_newton, capsys, tmp_path):
    rc, out, err = _cli(capsys, ["simulate", "--rpm", "15000", "--t-end", "0.01", "--out", str(tmp_path / "o"),
                                 "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3 and json.loads(out)["converged"] is False
    assert not (tmp_path / "o").exists()


def test_cli_simulate_integration_failure_exits_3(monkeypatch, capsys, tmp_path):
    import scipy.integrate

    real = scipy.integrate.odeint

    def starved(*a, **kw):  # an integrator out of steps
        kw["mxstep"] = 3
        return real(*a, **kw)

    monkeypatch.setattr(scipy.integrate, "odeint", starved)  # simulate imports it where LSODA runs
    rc, out, err = _cli(capsys, ["simulate", "--rpm", "15000", "--t-end", "0.01", "--out", str(tmp_path / "o"),
                                 "--json", "--integrator", "lsoda"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3
    obj = json.loads(out)
    assert obj["converged"] is False
    # LSODA took its three steps, so it got somewhere in (0, t_end]; odeint's "tcur"
    # beyond the failure is uninitialised memory and must not be reported
    assert np.finfo(float).tiny <= obj["t_reached"] <= 0.01, obj["t_reached"]
    assert "reached t" in err


@pytest.mark.parametrize("integrator", ["cvodes-direct", "idas-direct"])
def test_cli_simulate_direct_integration_failure_exits_3(integrator, monkeypatch, capsys, tmp_path):
    from autobal.runtime.engine import direct

    monkeypatch.setitem(direct.DEFAULT_OPTIONS, "max_steps", 3)  # out of steps inside C
    rc, out, err = _cli(capsys, ["simulate", "--rpm", "15000", "--t-end", "0.01", "--events", "0:3", "--out",
                                 str(tmp_path / "o"), "--json", "--integrator", integrator])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3
    obj = json.loads(out)
    assert obj["converged"] is False and 0.0 < obj["t_reached"] < 0.01
    assert "reached t" in err and "failed near t" in err and not (tmp_path / "o").exists()


def test_sweep_not_converged_exits_3(crippled_newton, capsys):
    rc, out, err = _cli(capsys, ["sweep", "--rpm-from", "15000", "--rpm-to", "15000", "--steps", "1",
                                 "--branch", "balanced", "--executor", "serial", "--json"])
    check_contract(rc, out, err, json_mode=True)
    assert rc == 3 and _has_false_converged(json.loads(out))


def test_min_damping_without_balls_is_a_user_error(tmp_path):
    """Found by the fuzz run: analysis.BadRequest escaped as a traceback."""
    cfg = tmp_path / "balls0.toml"
    cfg.write_text("[autobalancer]\nballs = 0\n")
    (tmp_path / "work").mkdir()
    rc, out, err = run_inproc(["min-damping", "--config", str(cfg), "--rpm", "15000", "--json"], tmp_path / "work")
    assert rc == 2 and out == "" and "two balls" in err and "Traceback" not in err
