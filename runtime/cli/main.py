"""The ``autobal`` command line: a thin layer over the library.

Exit status: 0 success; 2 a user error (one line on stderr, nothing on stdout, no
files); 3 a numerical failure (one line on stderr; with --json the object is still
printed, with "converged": false on what failed); 4 an environment failure (disk full,
compiler crashed, scheduler unreachable; one line); 130 interrupted (SIGINT), 143
terminated (SIGTERM), 129 hung up (SIGHUP): one line, no result on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from ..engine import errors
from ..engine.errors import BadRequest, ConfigError, EnvironmentFailure, HungUp, SettingError, Terminated
from .common import (EXIT_ENVIRONMENT, EXIT_NUMERIC, EXIT_USER, NumericalFailure, Parser, PlausibilityWarning,
                     UserError, one_line, print_json, read_config, warn_implausible, writable_dir,
                     writing, wrote)


def cmd_generate(args) -> int:
    from ...artifacts import LIBRARY
    from ...structure import Structure
    from ..engine.cache import LoadReport, ensure_binary, ensure_sources, generated_root

    if args.committed:
        if args.config:
            raise UserError("--committed regenerates the committed models; it takes no --config")
        from ...derive.write import regenerate_committed

        for path, changed in regenerate_committed(generated_root()):
            print(f"{path}: {'regenerated' if changed else 'unchanged'}")
        return 0
    cfg = read_config(args.config)
    st: Structure = cfg.structure
    report = LoadReport()
    src = ensure_sources(st, None, report)
    binary = ensure_binary(src, report.source_key, st.slug(), report)
    print(f"model {st.slug()}  source key {report.source_key[:16]}")
    print(f"sources:  {src}  ({'reused (cache hit)' if report.sources_reused else 'generated'})")
    if binary is None:
        print("library:  none (no compiler); the CasADi virtual machine runs the model")
    else:
        print(f"library:  {binary / LIBRARY}  ({'reused (cache hit)' if report.binary_reused else 'compiled'})")
    return 0


def cmd_compare_paper(args) -> int:
    from ...derive.check.compare import compare, write_report

    out = writable_dir(Path(args.out))
    comparison = compare()
    with writing(out):
        path = wrote(args, write_report(out, comparison))
    counts = {}
    for d in comparison.disagreements:
        counts[d.verdict] = counts.get(d.verdict, 0) + 1
    agree = sum(comparison.agree.values())
    by = ", ".join(f"{n} {v}" for v, n in sorted(counts.items())) or "none"
    print(f"{agree} entries agree, {len(comparison.disagreements)} disagree ({by}); report: {path}")
    return 0


# -- entry point -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="autobal", description="Bladed-disk / ball-autobalancer model (DeSmidt 2010): derive, generate, analyse.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    g = sub.add_parser("generate", help="derive, generate and compile a model, or report a cache hit")
    g.add_argument("--config", help="TOML config (default: the paper's)")
    g.add_argument("--committed", action="store_true", help="regenerate the committed sources under generated/")
    g.set_defaults(func=cmd_generate)
    c = sub.add_parser("compare-paper", help="compare the derived matrices with the appendix as printed")
    c.add_argument("--out", default="out/paper", help="output directory (default out/paper)")
    c.set_defaults(func=cmd_compare_paper)
    _add_cache_command(sub)
    _add_config_command(sub)
    p.add_argument("--version", action=_VersionAction, help="print the version and the source key of the committed models")
    from . import verbs

    verbs.add_commands(sub)
    _add_strict(sub)
    _fill_help(sub)
    return p


def _say(text: str) -> None:
    """One line on stderr.  A stderr that cannot be written (/dev/full, a closed pipe) does not
    change the exit status: the line is lost, and stderr becomes /dev/null so that Python's own
    flush at exit does not fail again (exit 120)."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        sys.stderr = open(os.devnull, "w")


def _stdout_to_devnull() -> None:
    """Standard output on /dev/null, so that Python's flush at exit fails no second time."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # (pytest's captured stdout has no descriptor)
        sys.stdout = open(os.devnull, "w")


def _closed_streams() -> list[str]:
    """Standard streams (fds 0-2) closed at start (``>&-``), each reopened on /dev/null so that no
    file of ours takes its number (a library written through "stdout"); their names."""
    closed = []
    for fd, name in ((0, "standard input"), (1, "standard output"), (2, "standard error")):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
            closed.append(name)
    if "standard error" in closed or sys.stderr is None:
        sys.stderr = open(os.devnull, "w")  # print(file=None) would write to stdout
    return closed


#: BLAS threads for the command line unless the environment says otherwise: this model's matrices
#: are small (at most a few hundred rows), and on a shared 2-core machine OpenBLAS's threads contend
#: (a 132x132 solve took 67 ms at load 4 against 0.17 ms single-threaded; a design run 148 s against 23 s)
BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1"}


def main(argv=None) -> int:
    if "numpy" not in sys.modules:  # read by OpenBLAS when numpy loads it (here, or in a worker)
        for name, value in BLAS_THREADS.items():
            os.environ.setdefault(name, value)
    closed = _closed_streams()
    if "standard output" in closed or sys.stdout is None:
        _say("autobal: environment failure: standard output is closed: nowhere to write the result")
        return EXIT_ENVIRONMENT
    parser = build_parser()
    previous = _install_interrupt_handlers()
    hook = sys.unraisablehook
    sys.unraisablehook = _quiet_unraisable(hook)
    try:
        code = _main(parser, argv)
        try:
            sys.stdout.flush()  # a result that cannot be written (/dev/full) is not a success
        except BrokenPipeError:
            _stdout_to_devnull()
        except OSError as e:
            _say(f"autobal: environment failure: cannot write the result to standard output: {e.strerror or e}")
            _stdout_to_devnull()
            return EXIT_ENVIRONMENT
        return code
    finally:
        import signal

        sys.unraisablehook = hook
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if previous:  # the flag is this run's (a caller in the same process starts clean)
            errors.interrupted.clear()
            errors.interrupt_signal.clear()


def _quiet_unraisable(hook):
    """An interrupt raised while a finalizer or a C library's callback runs cannot propagate and
    would be printed as "Exception ignored in ..." with a traceback; it is flagged (see
    ``errors.interrupted``) and the run stops with its exit status, so drop the print."""

    def quiet(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt) or errors.interrupted.is_set():
            return
        hook(unraisable)

    return quiet


def _numerical_errors() -> tuple:
    """The exceptions of a numerical failure outside the verbs' own checks.  Called only when an
    exception reaches that ``except`` clause, so ``--help`` never imports numpy."""
    try:
        from numpy.linalg import LinAlgError
    except Exception:  # numpy half-imported (an interrupt during its import): none of its errors was raised
        return (FloatingPointError, OverflowError, ZeroDivisionError)
    return (LinAlgError, FloatingPointError, OverflowError, ZeroDivisionError)


def _main(parser, argv) -> int:
    args = None
    try:
        args = parser.parse_args(argv)
        args.outputs = []  # the files this run has written (``common.wrote``): removed if it is interrupted
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                try:
                    _check_scheduler(args)
                    _plausibility(args)
                    code = args.func(args)
                except BaseException as e:
                    # a library (CasADi, IPOPT, dask) may turn an interrupt into its own error: the interrupt wins
                    if errors.interrupted.is_set() and not isinstance(e, KeyboardInterrupt):
                        errors.raise_if_interrupted()
                    raise
                errors.raise_if_interrupted()  # swallowed somewhere on the way: still no success
                return code
            finally:
                seen = set()
                refused = isinstance(sys.exc_info()[1], (UserError, ConfigError, SettingError, BadRequest))
                # an interrupted run says one line: no warning (not even the ResourceWarning of a file
                # an import was reading when the signal came)
                stopped = isinstance(sys.exc_info()[1], KeyboardInterrupt) or errors.interrupted.is_set()
                for w in caught if not stopped else ():
                    if refused and issubclass(w.category, PlausibilityWarning):
                        continue  # a refused request gets its one line only
                    text = one_line(w.message)
                    if text not in seen:  # one line per distinct warning
                        seen.add(text)
                        _say(f"autobal: warning: {text}")
    except (UserError, ConfigError, SettingError, BadRequest) as e:
        _say(f"autobal: error: {one_line(e)}")
        return EXIT_USER
    except EnvironmentFailure as e:
        _say(f"autobal: environment failure: {one_line(e)}")
        return EXIT_ENVIRONMENT
    except NumericalFailure as e:
        if e.payload is not None:
            print_json(e.payload)
        _say(f"autobal: numerical failure: {one_line(e)}")
        return EXIT_NUMERIC
    except KeyboardInterrupt as e:  # (before the clause below, which may import numpy: not while an interrupt propagates)
        _discard_outputs(args)
        word, code = ("hung up", 129) if isinstance(e, HungUp) else ("terminated", 143) if isinstance(e, Terminated) \
            else ("interrupted", 130)
        _say(f"autobal: {word}")
        return code
    except _numerical_errors() as e:
        if getattr(args, "json", False):  # with --json an exit 3 always prints an object
            print_json(_failure_payload(args, e))
        _say(f"autobal: numerical failure: {type(e).__name__}: {one_line(e)} (the parameters may be far outside "
             "the model's range)")
        return EXIT_NUMERIC
    except BrokenPipeError:  # the reader stopped early (`autobal ... | head`): not a failure of ours
        _stdout_to_devnull()
        return 0
    except OSError as e:  # the machine: disk full, I/O error, a file system that refuses
        where = f" ({one_line(e.filename)})" if getattr(e, "filename", None) else ""
        _say(f"autobal: environment failure: {one_line(e.strerror or e)}{where}")
        return EXIT_ENVIRONMENT


def _discard_outputs(args) -> None:
    """An interrupted run leaves no output file, even one written whole before the signal came
    (its result was never printed)."""
    for path in getattr(args, "outputs", None) or ():
        try:
            Path(path).unlink(missing_ok=True)
        except OSError:
            pass


def _check_scheduler(args) -> None:
    """--scheduler means a dask cluster: with another executor it would be silently ignored."""
    if getattr(args, "scheduler", None) is not None and getattr(args, "executor", None) != "dask":
        raise UserError(f"--scheduler needs --executor dask (got --executor {getattr(args, 'executor', None)}); "
                        "add --executor dask or drop --scheduler")


def _install_interrupt_handlers() -> dict:
    """SIGINT raises KeyboardInterrupt, SIGTERM ``Terminated`` and SIGHUP ``HungUp`` (so that the
    cleanup runs: the pool's workers, the private library copy), and each flags
    ``errors.interrupted`` (see there).  Returns the previous handlers, for ``main`` to restore."""
    import signal
    import threading

    errors.interrupted.clear()
    errors.interrupt_signal.clear()
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum, frame):
        errors.interrupt_signal.append(signum)
        errors.interrupted.set()
        raise errors.interrupt_for(signum)

    handler._autobal_stop = True  # recognised by errors.deferred_interrupts
    old = {}
    for sig in errors.stop_signals():
        if signal.getsignal(sig) is not signal.SIG_IGN:  # nohup and the like stay in force
            old[sig] = signal.signal(sig, handler)
    return old


def _failure_payload(args, e) -> dict:
    """The JSON object of a numerical failure caught outside the verb: what the verb was asked and why it failed."""
    payload = {"converged": False, "error": f"{type(e).__name__}: {one_line(e)}"}
    for name in ("rpm", "rpm_from", "rpm_to"):
        value = getattr(args, name, None)
        if value is not None:
            try:
                payload[name] = float(value)
            except ValueError:
                pass
    return payload


# -- cache ------------------------------------------------------------------------------------------


def _tree_size(path: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(dirpath, f)).st_size
            except OSError:
                pass
    return total


def cmd_cache(args) -> int:
    """``cache list``: every artifact directory with its size; ``cache clean``: remove them all
    (and stale staging directories), leaving the cache root itself and anything else in it."""
    from ... import files
    from ..engine.cache import cache_dir, cache_root, secure_root

    exists = secure_root(create=False) is not None  # checked; a missing cache is listed empty, not created
    root = cache_root()
    rows, removed, kept = [], 0, 0
    for sub in ("src", "bin") if exists else ():
        d = cache_dir(sub, create=False, clean_staging=False)
        if d is None:
            continue
        if args.action == "clean":
            removed += len(files.remove_stale_staging(d))  # the staging directories of killed builds
        for entry in sorted(os.scandir(d), key=lambda e: e.name):
            path = Path(entry.path)
            if args.action == "clean":
                if files.stage_pid(entry.name) is not None:
                    kept += 1  # held by a live build
                    continue
                files.remove_entry(path)
                removed += 1
            else:
                kind = "link (ignored)" if entry.is_symlink() else ("staging" if entry.name.startswith(".") else sub)
                rows.append({"path": str(path), "kind": kind, "bytes": _tree_size(path) if entry.is_dir(follow_symlinks=False) else 0})
    if args.action == "clean":
        payload = {"root": str(root), "removed": removed, "kept_in_use": kept}
        text = f"{root}: removed {removed} artifact directories" + (f" ({kept} in use by a running build kept)" if kept else "")
    else:
        payload = {"root": str(root), "entries": rows, "bytes": sum(r["bytes"] for r in rows)}
        text = "\n".join([f"cache {root}"] + [f"  {r['bytes'] / 1e6:8.2f} MB  {r['kind']:5s}  {r['path']}" for r in rows]
                         + [f"  {payload['bytes'] / 1e6:8.2f} MB in {len(rows)} entries"])
    if args.json:
        print_json(payload)
    else:
        print(text)
    return 0


def _add_cache_command(sub) -> None:
    k = sub.add_parser("cache", help="list or clean the artifact cache ($AUTOBAL_CACHE_DIR, else "
                                     "$XDG_CACHE_HOME/autobal, else ~/.cache/autobal)")
    k.add_argument("action", choices=("list", "clean"), help="list: show the artifacts and their sizes; "
                                                             "clean: remove them (they are rebuilt on demand)")
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(func=cmd_cache)


# -- plausibility ------------------------------------------------------------------------------------


def _add_strict(sub) -> None:
    for parser in sub.choices.values():
        if any("--config" in a.option_strings for a in parser._actions):
            parser.add_argument("--strict", action="store_true",
                                help="treat implausible values (lengths over 1 m, densities outside 100-30000 kg/m^3, "
                                     "speeds over 10x the blades' first bending mode) as errors, not warnings")


def _plausibility(args) -> None:
    """Warn (stderr, exit status unchanged) about implausible config values and speeds; with
    --strict they are user errors.  A config that does not load is left to the verb."""
    if not hasattr(args, "strict"):
        return
    try:
        cfg = read_config(getattr(args, "config", None))
    except ConfigError:
        return
    rpms = []
    for name in ("rpm", "rpm_from", "rpm_to"):
        try:
            rpms.append(float(getattr(args, name, None)))
        except (TypeError, ValueError):
            pass
    warn_implausible(cfg, rpms, args.strict)


# -- --version, config, option help --------------------------------------------------------------------


def version_text() -> str:
    """The version, and the source key of each committed model (read from its manifest, no derivation)."""
    from ... import __version__
    from ...artifacts import COMMITTED, MANIFEST
    from ..engine.cache import generated_root

    lines = [f"autobal {__version__}"]
    for st in COMMITTED:
        try:
            manifest = json.loads((generated_root() / st.slug() / MANIFEST).read_text())
            key = str(manifest.get("source_key", "?"))
        except (OSError, ValueError):
            key = "missing"
        lines.append(f"committed model {st.slug()}: source key {key}")
    return "\n".join(lines)


class _VersionAction(argparse.Action):
    def __init__(self, option_strings, dest, help=None):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit(0)


def cmd_config(args) -> int:
    from ..engine import config as config_mod

    print(config_mod.to_toml(read_config(args.config)), end="")
    return 0


def _add_config_command(sub) -> None:
    k = sub.add_parser("config", help="print the default config (or FILE merged onto it) as TOML, with units")
    k.add_argument("--config", help="TOML config file to merge onto the defaults (default: none, the paper's rotor)")
    k.set_defaults(func=cmd_config)


#: Help of the options that the verbs share, by destination (units and meaning).
OPTION_HELP = {
    "config": "TOML config file, SI units, naming only what it changes (default: the paper's rotor; "
              "see `autobal config`)",
    "rpm": "shaft speed, rpm",
    "rpm_from": "first speed of the range, rpm",
    "rpm_to": "last speed of the range, rpm",
    "steps": "number of speeds in the range",
    "branch": "which fixed points: balanced, merged, opposed, all, or none (no balls)",
    "json": "print one JSON object on stdout (the interface's fields) instead of a table",
    "executor": "how independent pieces run: serial, process (a local pool on every core) or dask",
    "scheduler": "dask.distributed scheduler address, e.g. tcp://host:8786 (with --executor dask; "
                 "default: a local cluster)",
    "t_end": "simulated time, s",
    "out": "output directory",
    "grid": "starts per ball angle (grid x grid runs)",
    "c_b_max": "upper end of the c_b search, kg/s",
    "fine": "publication grids (slower)",
}


def _fill_help(sub) -> None:
    """Give every option a help text with its unit, and its default where it has one."""
    for parser in sub.choices.values():
        for action in parser._actions:
            if not action.option_strings or action.help == argparse.SUPPRESS or action.dest == "help":
                continue
            text = action.help or OPTION_HELP.get(action.dest, "")
            default = action.default
            shows_default = "default" in text
            if not shows_default and default not in (None, False, argparse.SUPPRESS) and action.nargs != 0:
                text = f"{text} (default: {default})" if text else f"default: {default}"
            action.help = text.replace("%", "%%") if "%(" not in text else text


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
