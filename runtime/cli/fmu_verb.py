"""``autobal export-fmu``: argument checking and output of the FMU export (``runtime.engine.fmu``).

Every argument is checked before any work (a bad ``--out``, an unknown ``--fmi``, a bad ``--rpm``:
one line on stderr, exit 2); a structure that is not built yet is derived and compiled first, as
for every verb.  The archive is renamed onto ``--out`` only when complete, so a failure leaves
nothing half-written."""

from __future__ import annotations

import os
from pathlib import Path

from ..engine.errors import EnvironmentFailure
from .common import PATH_ERRNOS, NumericalFailure, UserError, parse_rpm, print_json, read_config

#: The paper's operating speed (Table 3 runs at 15000 rpm): the default of --rpm.
DEFAULT_RPM = "15000"
#: --fmi values an FMI standard has (the export writes those of ``fmu.FMI_VERSIONS``).
KNOWN_FMI = ("1", "2", "3")


def _output_failure(out, e: OSError, doing: str) -> Exception:
    """One line naming --out and why: a ``UserError`` when the path is the cause (``PATH_ERRNOS``:
    no such directory, no permission, a read-only file system ...), else an ``EnvironmentFailure``
    (a full disk)."""
    text = f"--out {out}: {doing}: {e.strerror or e}"
    return UserError(text) if e.errno in PATH_ERRNOS else EnvironmentFailure(text)


def check_out(text: str) -> Path:
    """``--out``: a file name ending in .fmu in an existing writable directory, not a directory itself.
    Writable is tried, not assumed: the temporary file the archive is written to is created and
    removed there (``fmu.check_writable``), before any work."""
    from ..engine import fmu

    if not text or text.endswith(("/", os.sep)):
        raise UserError(f"--out must name a file ending in .fmu, got {text!r}")
    out = Path(text)
    if out.suffix != ".fmu" or out.stem in ("", "."):
        raise UserError(f"--out must name a file ending in .fmu, got {text!r}")
    if out.is_dir():
        raise UserError(f"--out {text} is a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"--out {text}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"--out {text}: the directory {parent} is not writable")
    if out.exists() and not out.is_file():
        raise UserError(f"--out {text} exists and is not a regular file")
    try:
        fmu.check_writable(out)
    except OSError as e:
        raise _output_failure(text, e, f"cannot create a file in {parent}") from None
    return out


def check_fmi(text: str) -> int:
    from ..engine.fmu import FMI_VERSIONS

    if text not in KNOWN_FMI:
        raise UserError(f"--fmi must be one of {', '.join(map(str, FMI_VERSIONS))}, got {text!r}")
    if int(text) not in FMI_VERSIONS:
        raise UserError(f"--fmi {text}: this version writes FMI {', '.join(map(str, FMI_VERSIONS))} only")
    return int(text)


def cmd_export_fmu(args) -> int:
    from ..engine import analysis
    from ..engine import fmu

    out = check_out(args.out)
    version = check_fmi(args.fmi)
    rpm = parse_rpm(args.rpm)
    cfg = read_config(args.config)
    fmu.fmi_headers()  # fmpy missing: one line, before the model is loaded
    try:
        summary = fmu.export(cfg, rpm, out, version, args.co_simulation)
    except analysis.EquilibriumFailure as e:
        raise NumericalFailure(f"export-fmu: no start values: {e}", {"converged": False}) from None
    except fmu.OutputError as e:  # the file system refused the archive after the check (full, or changed)
        raise _output_failure(out, e, "cannot write the FMU") from None
    if args.json:
        print_json(summary)
    else:
        print(f"{summary['path']}: FMI {summary['fmi_version']} {summary['kind']}, {summary['states']} states, "
              f"{summary['parameters']} parameters, inputs {', '.join(summary['inputs'])}, "
              f"{len(summary['outputs'])} outputs; start: {summary['equilibrium']} at {rpm:g} rpm")
    return 0


def add_export_fmu_command(sub) -> None:
    f = sub.add_parser("export-fmu", help="the configured model as an FMI 2.0 or 3.0 Model Exchange FMU (Linux "
                                          "x86_64 binary and C sources)")
    f.add_argument("--config")
    f.add_argument("--rpm", default=DEFAULT_RPM, help="speed of the start values (the equilibrium there) and start "
                                                      f"of the speed input, rpm (default {DEFAULT_RPM})")
    f.add_argument("--fmi", default="2", help="FMI version, 2 or 3 (default 2)")
    f.add_argument("--co-simulation", action="store_true",
                   help="also offer Co-Simulation: the FMU integrates itself (embedded Dormand-Prince 5(4) at the "
                        "importer's tolerance); without it the FMU is Model Exchange only")
    f.add_argument("--out", required=True, help="the FMU file to write (FILE.fmu)")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=cmd_export_fmu)
