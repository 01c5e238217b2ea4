"""Issue 14 items 14-15: packaging and first contact (a wheel in a fresh venv, --version, help, config)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from autobal.runtime.cli import main as cli
from autobal.runtime.engine.config import defaults, from_text

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(out),
                           str(ROOT)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "is absent from the `packages` configuration" not in proc.stdout + proc.stderr
    (whl,) = out.glob("autobal-*.whl")
    return whl


def test_wheel_metadata(wheel):
    with zipfile.ZipFile(wheel) as z:
        meta = next(z.read(n).decode() for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        names = z.namelist()
    assert "Requires-Python: >=3.12" in meta  # sundials4py's wheels
    assert "Requires-Dist: sundials4py==7.9.0" in meta  # SUNDIALS from PyPI, pinned (docs/integrators.md)
    dask = [line for line in meta.splitlines() if line.startswith("Requires-Dist: dask")]
    assert dask and all('extra == "dask"' in line for line in dask)  # only with the [dask] extra
    assert any(n.startswith("autobal/runtime/studies/templates/") for n in names)
    assert "autobal/py.typed" in names  # the package ships its type information (PEP 561)
    assert "autobal/runtime/engine/templates/fmi2_model.c.j2" in names  # the FMU export's templates (issue 19)
    assert any(n.startswith("autobal/generated/b8m3-k2-exact/") for n in names)


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_a_verb_from_an_unrelated_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # the dependencies come from this environment's site-packages (a plain path entry: its .pth files,
    # among them this checkout's editable install, are not processed), the project from the wheel
    Path(site, "deps-from-test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    proc = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(os.environ, AUTOBAL_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("PYTHONPATH", None)
    run = subprocess.run([str(venv / "bin" / "autobal"), "modes", "--rpm", "15000", "--json"], cwd=elsewhere,
                         capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(json.loads(run.stdout)["frequencies_hz"]) > 3
    where = subprocess.run([str(py), "-c", "import autobal.runtime.cli as c; print(c.__file__)"], cwd=elsewhere,
                           capture_output=True, text=True, env=env, check=True).stdout
    assert str(venv) in where  # the installed copy, not this checkout
    # started in the clone root, the stub autobal/ folder is found first: its sub-packages still import
    root = subprocess.run([str(py), "-c", "import autobal.runtime.cli, autobal.generated; print('ok')"], cwd=ROOT,
                          capture_output=True, text=True, env=env)
    assert root.returncode == 0 and root.stdout.strip() == "ok", root.stderr[-2000:]


def test_version_prints_the_committed_source_keys(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    from autobal import __version__
    from autobal.artifacts import COMMITTED
    from autobal.keys import source_key as expected_source_key

    assert out.startswith(f"autobal {__version__}")
    for st in COMMITTED:
        assert f"{st.slug()}: source key {expected_source_key(st)}" in out


def test_every_option_has_help_and_shows_its_default():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    for name, p in sub.choices.items():
        for action in p._actions:
            if not action.option_strings or action.dest == "help":
                continue
            assert action.help, f"{name} {action.option_strings[0]} has no help"
            if action.default not in (None, False) and action.nargs != 0:
                assert "default" in action.help, f"{name} {action.option_strings[0]}: no default shown"
    assert "rpm" in sub.choices["modes"].format_help()


def test_config_verb_prints_the_default_config(capsys, tmp_path):
    assert cli.main(["config"]) == 0
    text = capsys.readouterr().out
    assert from_text(text).values == defaults().values
    assert "# m_h, kg" in text and "[autobalancer]" in text
    f = tmp_path / "c.toml"
    f.write_text('[blades]\nmissing = [3]\nlength_loss = { "2" = 0.5 }\n')
    assert cli.main(["config", "--config", str(f)]) == 0
    merged = from_text(capsys.readouterr().out)
    assert merged.get("blades", "missing") == (3,) and merged.get("blades", "length_loss") == {2: 0.5}
