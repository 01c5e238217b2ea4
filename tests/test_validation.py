"""Issue 28: one set of checks for the Python API and the command line.

Bad input is a ``ValueError`` with a clear message from the API and one line, exit 2, from the
command line; the rules and limits are the same both ways (``config.check_*``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import autobal
from autobal.runtime.cli import main as cli
from autobal.runtime.cli.common import one_line
from autobal.runtime.engine import config as cfgmod
from autobal.runtime.engine.config import ConfigError, from_dict, from_text


def _cli(capsys, argv):
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_error(capsys, argv, needle: str) -> str:
    rc, out, err = _cli(capsys, argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and out == "", (rc, out, err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("autobal: error:"), err[-2000:]
    assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def rotor():
    return autobal.load()


# -- item 7: the API validates like the command line -----------------------------------------------


@pytest.mark.parametrize("rpm", [math.nan, math.inf, -1.0, 2e6, "15000", None, True])
def test_api_refuses_bad_speeds(rotor, rpm):
    for call in (lambda: rotor.equilibria(rpm), lambda: rotor.modes(rpm), lambda: rotor.min_damping(rpm),
                 lambda: rotor.sweep([15000, rpm], executor="serial")):
        with pytest.raises(ValueError, match="rpm"):
            call()


@pytest.mark.parametrize("kw, needle", [
    ({"t_end": -1}, "t_end"), ({"t_end": math.nan}, "t_end"), ({"t_end": 1e5}, "t_end"),
    ({"t_end": 0.1, "rtol": 0.5}, "rtol"), ({"t_end": 0.1, "rtol": math.nan}, "rtol"),
    ({"t_end": 0.1, "events": [(math.nan, 4)]}, "events"), ({"t_end": 0.1, "events": [(-1, 4)]}, "events"),
    ({"t_end": 0.1, "events": [(0.05, 9)]}, "blade"), ({"t_end": 0.1, "events": [(0.05, 4), (0.06, 4)]}, "twice"),
    ({"t_end": 0.1, "events": [(0.05, 2.5)]}, "blade"),
    ({"t_end": 0.1, "ball_angles": [0.0]}, "ball_angles"), ({"t_end": 0.1, "ball_angles": [0.0, math.nan]}, "ball_angles"),
])
def test_api_simulate_refuses_bad_arguments(rotor, kw, needle):
    with pytest.raises(ValueError, match=needle):
        rotor.simulate(15000, **kw)


def test_api_simulate_refuses_a_bad_speed(rotor):
    for rpm in (math.nan, -5.0, 1e7):
        with pytest.raises(ValueError, match="rpm"):
            rotor.simulate(rpm, t_end=0.01)


def test_api_min_damping_and_sweep_refuse_bad_options(rotor):
    for c in (-1.0, 0.0, math.nan, 1e7):
        with pytest.raises(ValueError, match="c_b_max"):
            rotor.min_damping(15000, c_b_max=c)
    with pytest.raises(ValueError, match="executor"):
        rotor.sweep([15000], executor="gpu")
    with pytest.raises(ValueError, match="branch"):
        rotor.equilibria(15000, branch="bogus")


def test_api_branches_refuses_non_finite_ends(rotor):
    with pytest.raises(ValueError, match="finite|rpm"):
        rotor.branches("rpm", math.nan, 20000.0)
    with pytest.raises(ValueError):
        rotor.branches("blades.drag", -1.0, 0.1, rpm=15000)


# -- item 8: events after t_end ---------------------------------------------------------------------


def test_api_event_after_t_end_is_refused(rotor):
    with pytest.raises(ValueError, match=r"outside \[0, 0.1\]"):
        rotor.simulate(15000, t_end=0.1, events=[(5.0, 4)])


# -- item 5: motor-table torques are bounded --------------------------------------------------------------


@pytest.mark.parametrize("rows", ["0 -1e9\n20000 -1e9\n", "0 5\n20000 1e5\n", "0 5\n20000 nan\n"])
def test_motor_table_torques_are_bounded(rows, tmp_path, capsys):
    f = tmp_path / "t.txt"
    f.write_text(rows)
    line = _one_error(capsys, ["simulate", "--drive", f"motor-table:{f}", "--t-end", "0.001", "--json"], "motor table")
    assert "N m" in line or "finite" in line


def test_linear_motor_and_config_stall_torque_are_bounded(tmp_path, capsys):
    _one_error(capsys, ["simulate", "--drive", "motor:1e9:20000", "--t-end", "0.001", "--json"], "TAU0")
    with pytest.raises(ConfigError, match="stall_torque"):
        from_text("[drive]\nstall_torque = 1e9\n")


# -- item 10: the output grid's size is checked before it is allocated -----------------------------------------


@pytest.mark.parametrize("rpm, t_end", [("1000000", "10000"), ("15000", "10000")])
def test_huge_output_grid_is_refused_before_allocation(rpm, t_end, capsys):
    line = _one_error(capsys, ["simulate", "--rpm", rpm, "--t-end", t_end, "--json"], "points")
    assert "t-end" in line or "t_end" in line


def test_api_huge_output_grid_is_refused(rotor):
    with pytest.raises(ValueError, match="points"):
        rotor.simulate(15000, t_end=1e4)


# -- item 9: deeply nested TOML ------------------------------------------------------------------------


def test_deeply_nested_toml_is_one_line(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text("[hub]\nmass = " + "[" * 50_000 + "\n")
    rc, out, err = _cli(capsys, ["modes", "--config", str(f), "--rpm", "15000"])
    assert rc == 2 and out == "" and len(err) < 500 and "nested" in err, err[:500]
    with pytest.raises(ConfigError, match="nested"):
        from_text("a = " + "[" * 50_000)


# -- item 11: long inputs are cut in messages ---------------------------------------------------------------


def test_one_line_cuts_long_inputs():
    text = one_line("bad value 'x" + "9" * 5000 + "' here")
    assert len(text) < 300 and "…(5003 characters)…" in text and text.endswith("here")


@pytest.mark.parametrize("argv", [
    ["simulate", "--speed-profile", "ramp:1:2:" + "9" * 5000, "--t-end", "0.01"],
    ["simulate", "--speed-profile", "bogus" + "x" * 5000, "--t-end", "0.01"],
    ["equilibrium", "--rpm", "1" * 5000],
])
def test_long_inputs_are_not_echoed_whole(argv, capsys):
    rc, out, err = _cli(capsys, argv)
    assert rc == 2 and out == "" and len(err) < 800 and "characters)" in err, err[:800]


# -- items 20-22: branches --------------------------------------------------------------------------------


@pytest.mark.parametrize("frm, to, needle", [("-1", "0.1", "drag"), ("0.01", "1e300", "drag")])
def test_branches_range_is_checked_with_the_config_limits(frm, to, needle, capsys):
    _one_error(capsys, ["branches", "--param", "blades.drag", "--from", frm, "--to", to, "--rpm", "15000"], needle)


def test_branches_hub_mass_range_is_checked(capsys):
    _one_error(capsys, ["branches", "--param", "hub.mass", "--from", "0.05", "--to", "1e300", "--rpm", "15000"],
               "hub")


@pytest.mark.parametrize("param", ["drive.inertia", "drive.stall_torque", "design.gamma_max"])
def test_branches_refuses_keys_outside_the_model(param, capsys, rotor):
    _one_error(capsys, ["branches", "--param", param, "--from", "0.1", "--to", "0.5", "--rpm", "15000"],
               "parameter")
    with pytest.raises(ValueError, match="parameter"):
        rotor.branches(param, 0.1, 0.5, rpm=15000)


def test_branches_rpm_with_param_rpm_is_an_error(capsys, rotor):
    _one_error(capsys, ["branches", "--from", "9000", "--to", "9400", "--rpm", "15000"], "--rpm")
    with pytest.raises(ValueError, match="rpm"):
        rotor.branches("rpm", 9000, 9400, rpm=15000)


# -- items 24-26: the API's config and files ---------------------------------------------------------------


def test_load_with_a_non_string_section_names_it():
    with pytest.raises((ValueError, TypeError), match="section"):
        autobal.load({1: {}})
    with pytest.raises((ValueError, TypeError), match="key"):
        autobal.load({"hub": {2: 1.0}})


def test_api_accepts_numpy_counts_tuples_and_int_keys():
    cfg = from_dict({"blades": {"count": np.int64(8), "modes": np.int32(3), "missing": (3,),
                                "length_loss": {2: 0.25, np.int64(5): np.float32(0.5)}},
                     "autobalancer": {"balls": np.int64(2), "damping": np.float32(0.02)}})
    assert cfg.get("blades", "count") == 8 and type(cfg.get("blades", "count")) is int
    assert cfg.get("blades", "missing") == (3,)
    assert cfg.get("blades", "length_loss") == {2: 0.25, 5: 0.5}
    assert type(cfg.get("autobalancer", "damping")) is float


def test_to_netcdf_does_not_create_directories(tmp_path, rotor):
    sw = rotor.sweep([15000], branch="balanced")
    target = tmp_path / "nonexistent" / "dir" / "x.nc"
    with pytest.raises(OSError, match="nonexistent"):
        sw.to_netcdf(target)
    assert not (tmp_path / "nonexistent").exists()


# -- item 27: --strict sees profile speeds and branches ranges ------------------------------------------------


def test_strict_applies_to_speed_profiles(capsys):
    _one_error(capsys, ["simulate", "--speed-profile", "coast:200000:1", "--t-end", "0.001", "--strict"],
               "strict")


def test_strict_applies_to_branches_range(capsys):
    _one_error(capsys, ["branches", "--from", "9000", "--to", "900000", "--strict"], "strict")


# -- item 29: negative ball angles -------------------------------------------------------------------------


def test_negative_ball_angles_parse_with_or_without_equals():
    parser = cli.build_parser()
    for argv in (["simulate", "--rpm", "15000", "--t-end", "0.01", "--ball-angles", "-90,90"],
                 ["simulate", "--rpm", "15000", "--t-end", "0.01", "--ball-angles=-90,90"],
                 ["simulate", "--rpm", "15000", "--t-end", "0.01", "--ball-angles", "-90.5,-1e1"]):
        assert parser.parse_args(argv).ball_angles.startswith("-")


def test_api_parameters_refuse_nan(rotor):
    with pytest.raises(ValueError, match="rpm"):
        rotor.parameters(float("nan"))


def test_cli_and_engine_share_the_speed_limit():
    from autobal.runtime.cli import common

    assert common.MAX_RPM == cfgmod.MAX_RPM


def test_cli_and_engine_share_the_choices():
    from autobal.runtime.cli import verbs
    from autobal.runtime.engine import sweep

    assert verbs.SWEEP_METHODS == sweep.SWEEP_METHODS
    assert verbs.BRANCHES == cfgmod.BRANCHES


def test_cli_sweep_out_still_creates_its_directory(tmp_path, capsys):
    out = tmp_path / "new" / "dir"
    rc, stdout, err = _cli(capsys, ["sweep", "--rpm-from", "15000", "--rpm-to", "15000", "--steps", "1",
                                    "--branch", "balanced", "--executor", "serial", "--out", str(out), "--json"])
    assert rc == 0, err
    assert (out / "sweep.nc").is_file()


# -- item 6: a full disk under --out is the machine's failure (exit 4), not the user's -----------------


@pytest.fixture
def full_dir(tmp_path):
    """A directory on a 64 KB tmpfs filled to the last byte (mounting needs root: skipped without;
    ``test_full_disk_while_writing_exits_4`` covers the same path by a failing write)."""
    import errno
    import subprocess

    where = tmp_path / "full"
    where.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        with open(where / "filler", "wb") as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
                    f.flush()
            except OSError as e:
                assert e.errno == errno.ENOSPC
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _environment_failure(capsys, argv):
    rc, out, err = _cli(capsys, argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 4, (rc, err[-2000:])
    assert lines[-1].startswith("autobal: environment failure: --out") and "No space left" in lines[-1], err
    return out


SIM = ["simulate", "--rpm", "15000", "--t-end", "0.002", "--integrator", "lsoda"]
SWEEP = ["sweep", "--rpm-from", "15000", "--rpm-to", "15000", "--steps", "1", "--branch", "balanced",
         "--executor", "serial"]


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")  # "Exception ignored" at exit
@pytest.mark.parametrize("argv", [SIM + ["--format", "npz"], SIM + ["--format", "csv"], SIM + ["--format", "netcdf"],
                                  SWEEP, ["compare-paper"]], ids=["npz", "csv", "netcdf", "sweep", "compare-paper"])
def test_full_disk_under_out_exits_4_with_nothing_half_written(full_dir, argv, capsys):
    out = full_dir / "out"
    out.mkdir()
    _environment_failure(capsys, argv + ["--out", str(out)])
    assert [p.name for p in out.iterdir()] == []  # the writers are atomic: no part file left


def test_full_disk_while_writing_exits_4(tmp_path, capsys, monkeypatch):
    import errno

    import autobal.files as files

    real = files.os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.os, "fdopen", lambda fd, *a, **k: Full(real(fd, *a, **k)))
    _environment_failure(capsys, SIM + ["--out", str(tmp_path)])
    assert list(tmp_path.iterdir()) == []


def test_output_path_errors_stay_user_errors(tmp_path, capsys):
    (tmp_path / "timeseries.npz").mkdir()  # the output's name taken by a directory: the user's to fix
    rc, out, err = _cli(capsys, SIM + ["--out", str(tmp_path)])
    last = err.strip().splitlines()[-1]  # (after simulate's progress bar)
    assert rc == 2 and out == "" and last.startswith("autobal: error: --out") and "timeseries.npz" in last, err


# -- item 31: output files follow the umask ------------------------------------------------------------


@pytest.mark.parametrize("mask, mode", [(0o077, 0o600), (0o022, 0o644), (0o002, 0o664)])
def test_output_files_follow_the_umask(tmp_path, mask, mode):
    import os

    from autobal.files import atomic_write, current_umask

    old = os.umask(mask)
    try:
        assert current_umask() == mask
        atomic_write(tmp_path / "x.txt", "data")
    finally:
        os.umask(old)
    assert (tmp_path / "x.txt").stat().st_mode & 0o777 == mode


# -- item 28: an event within an instant of a phase's start -------------------------------------------


@pytest.mark.parametrize("events", ["1e-300:4", "0:4,1e-300:3", "0.001:4,0.0010000000000000002:3"])
@pytest.mark.parametrize("integrator", ["lsoda", "idas-direct"])
def test_event_an_instant_after_the_start_is_the_same_as_at_it(events, integrator, capsys):
    import json

    rounded = ",".join(f"{round(float(e.split(':')[0]), 9):g}:{e.split(':')[1]}" for e in events.split(","))
    assert rounded != events
    runs = []
    for ev in (events, rounded):
        rc, out, err = _cli(capsys, ["simulate", "--rpm", "15000", "--t-end", "0.003", "--events", ev,
                                     "--integrator", integrator, "--json"])
        assert rc == 0, err
        runs.append(json.loads(out)["phases"][-1])
    a, b = runs
    assert a["blades_lost"] == b["blades_lost"]
    assert a["final_bearing_load_N"] == pytest.approx(b["final_bearing_load_N"], rel=1e-3)


# -- item 30: closed or full standard streams -------------------------------------------------------


def _run_with_streams(argv, stdout, stderr):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "autobal.runtime.cli", *argv], stdout=stdout, stderr=stderr,
                          timeout=600)


def test_closed_stdout_is_an_environment_failure_without_traceback(tmp_path):
    import subprocess
    import sys

    err = tmp_path / "err"
    with open(err, "wb") as f:  # stdout closed by the child before exec, as `>&-` does
        p = subprocess.run([sys.executable, "-c", "import os, sys; os.close(1); from autobal.runtime.cli.main import "
                            "main; sys.exit(main(['equilibrium', '--rpm', '15000', '--json']))"],
                           stderr=f, timeout=600)
    text = err.read_text()
    assert p.returncode == 4 and "Traceback" not in text, text
    assert text.strip().splitlines() == ["autobal: environment failure: standard output is closed: nowhere to write "
                                         "the result"]


def test_full_stderr_keeps_the_exit_status():
    import subprocess

    with open("/dev/full", "wb") as full:
        assert _run_with_streams(["equilibrium", "--rpm", "-5"], subprocess.DEVNULL, full).returncode == 2
        assert _run_with_streams(["equilibrium", "--rpm", "15000", "--json"], subprocess.DEVNULL, full).returncode == 0


def test_full_stdout_is_an_environment_failure(tmp_path):
    import subprocess

    err = tmp_path / "err"
    with open("/dev/full", "wb") as full, open(err, "wb") as f:
        p = _run_with_streams(["equilibrium", "--rpm", "15000", "--json"], full, f)
    text = err.read_text()
    assert p.returncode == 4 and "Traceback" not in text and "Exception ignored" not in text, text
    assert text.strip().splitlines()[-1].startswith("autobal: environment failure:"), text


def test_closed_stderr_sends_nothing_to_stdout():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", "import os, sys; os.close(2); from autobal.runtime.cli.main import "
                        "main; sys.exit(main(['equilibrium', '--rpm', '-5']))"], capture_output=False,
                       stdout=subprocess.PIPE, timeout=600)
    assert p.returncode == 2 and p.stdout == b""


def test_an_interrupt_after_the_write_removes_the_unreported_file(tmp_path, capsys, monkeypatch):
    """A signal after the time series is written whole but before the result is printed: the run
    is interrupted (130) and leaves no file (found by the 20-signal test of ``simulate --out``)."""
    from autobal.runtime.cli import verbs

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(verbs, "_emit", interrupted)
    rc, out, err = _cli(capsys, SIM + ["--out", str(tmp_path)])
    assert rc == 130 and out == "" and err.strip().splitlines()[-1] == "autobal: interrupted", err
    assert list(tmp_path.iterdir()) == []
