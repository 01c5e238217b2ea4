"""Issue 14: special files, bad input, exit codes, signals, progress and first contact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from autobal.runtime import cli
from autobal.runtime import config as cfgmod
from autobal.runtime.config import ConfigError, load, loads


def _main(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("autobal: error:"), err
    return lines[0]


# -- item 4: config files are regular files of at most 1 MiB ----------------------------------------------


def test_config_from_dev_zero_is_refused_at_once(capsys):
    code, out, err = _main(capsys, "modes", "--config", "/dev/zero", "--rpm", "15000")
    assert code == 2 and out == ""
    assert "not a regular file" in _one_error_line(err)


def test_config_on_a_fifo_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("code", cli.main(["modes", "--config", str(fifo),
                                                                            "--rpm", "15000"])), daemon=True)
    t.start()
    t.join(120)
    if t.is_alive():  # unblock the reader so the test process can end, then fail
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        pytest.fail("reading a FIFO config blocked")
    assert result["code"] == 2
    assert "not a regular file" in _one_error_line(capsys.readouterr().err)


def test_config_directory_and_oversized_file_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="not a regular file"):
        load(tmp_path)
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * (cfgmod.MAX_CONFIG_BYTES // 10 + 10))
    with pytest.raises(ConfigError, match="limit") as info:
        load(big)
    assert "\n" not in str(info.value)
    ok = tmp_path / "ok.toml"
    ok.write_text("# padding\n" * 1000 + "[hub]\nmass = 0.08\n")
    assert load(ok).get("hub", "mass") == 0.08


# -- item 8: the stub limit, blade-number keys, long keys ------------------------------------------------------


@pytest.mark.parametrize("loss", ["0.96", "0.99", "0.999"])
def test_stub_too_short_to_model_is_refused_with_a_hint_to_use_missing(loss, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(f'[blades]\nlength_loss = {{ "2" = {loss} }}\n')
    code, out, err = _main(capsys, "modes", "--config", str(f), "--rpm", "15000", "--json")
    assert code == 2 and out == ""
    line = _one_error_line(err)
    assert "missing = [2]" in line and str(cfgmod.MAX_LENGTH_LOSS) in line


@pytest.mark.parametrize("key", [" 2 ", "\u0662", "1_0", "+2", "02", "2.0", "0x2"])
def test_length_loss_keys_must_be_plain_blade_numbers(key):
    with pytest.raises(ConfigError, match="not a blade number"):
        loads(f'[blades]\nlength_loss = {{ {json.dumps(key)} = 0.5 }}\n')


def test_a_huge_unknown_key_is_not_echoed_whole():
    name = "k" * 200_000
    for text in (f"[hub]\n{name} = 1\n", f"[{name}]\nx = 1\n", f'[blades]\nlength_loss = {{ "{name}" = 0.5 }}\n',
                 f'[model]\nform = "{name}"\n'):
        with pytest.raises(ConfigError) as info:
            loads(text)
        assert len(str(info.value)) < 400 and "200" in str(info.value)


# -- item 9: plausibility warnings and --strict -------------------------------------------------------------


@pytest.mark.parametrize("text, needle", [
    ("[hub]\nradius = 25\n[autobalancer]\ntrack_radius = 25.5\n", "[hub] radius = 25 m"),
    ("[autobalancer]\nball_density = 7.87\n", "ball_density = 7.87 kg/m^3"),
    ("[blades]\nlength = 80\n", "[blades] length = 80 m"),
    ("[blades]\nmodulus = 75\n", "modulus = 75 Pa"),
])
def test_unit_slips_warn_and_strict_refuses(text, needle, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(text)
    assert any(needle in w for w in cfgmod.implausible(load(f)))
    code, out, err = _main(capsys, "generate", "--config", str(f), "--strict")  # refused before any work
    assert code == 2 and needle in _one_error_line(err) and "--strict" in err


def test_plausibility_warning_goes_to_stderr_with_exit_0(tmp_path, capsys, monkeypatch):
    f = tmp_path / "c.toml"
    f.write_text("[autobalancer]\nball_density = 7.87\n")
    monkeypatch.setattr(cli, "cmd_generate", lambda args: print("ran") or 0)
    code, out, err = _main(capsys, "generate", "--config", str(f))
    assert code == 0 and "ran" in out
    assert "autobal: warning:" in err and "ball_density = 7.87" in err


def test_implausible_speed_warns_and_strict_refuses(capsys):
    limit = cfgmod.SPEED_FACTOR * cfgmod.first_bending_rpm(cfgmod.defaults())
    assert 1e5 < limit < 9e5  # ~118,000 rpm for the paper's blades
    assert cfgmod.implausible(cfgmod.defaults(), [15000.0]) == []
    assert "first bending" in cfgmod.implausible(cfgmod.defaults(), [900000.0])[0]
    code, out, err = _main(capsys, "modes", "--rpm", "900000", "--strict", "--json")
    assert code == 2 and out == "" and "first bending" in _one_error_line(err)
