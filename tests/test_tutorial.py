"""docs/tutorial.md cannot go stale: its ```bash and ```console blocks run here, in order, and its
```python blocks in one interpreter.

Each block runs in ``bash -euo pipefail`` (any failing command fails the test) in one
temporary working directory shared by the blocks (a later step reads the files of an
earlier one), with ``autobal`` from this environment first on PATH and a private temporary
cache directory (mode 700, as the cache requires).  In a ```console block only the lines
after a ``$`` prompt (and their backslash continuations) are commands; the rest is output.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"
FENCE = re.compile(r"^```(bash|console)[^\n]*\n(.*?)^```", re.S | re.M)


def blocks(text: str) -> list[str]:
    out = []
    for kind, body in FENCE.findall(text):
        if kind == "bash":
            out.append(body)
            continue
        cmds, cont = [], False
        for line in body.splitlines():
            if cont or line.startswith("$ "):
                cmds.append(line if cont else line[2:])
                cont = line.endswith("\\")
        out.append("\n".join(cmds) + "\n")
    return out


def test_blocks_are_found():
    b = blocks(TUTORIAL.read_text())
    assert len(b) >= 7 and all(s.strip() for s in b)
    assert any("autobal simulate" in s for s in b) and any("autobal limit-cycle" in s for s in b)
    assert blocks("```console\n$ echo a \\\n  b\na b\n```\n") == ["echo a \\\n  b\n"]


PYTHON = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)


@pytest.mark.slow
def test_python_api_blocks_run(tmp_path, monkeypatch):
    """The ```python blocks of section 2 run in order in one namespace, in a temporary directory."""
    text = TUTORIAL.read_text()
    assert re.search(r"^## 2\. The Python API$", text, re.M)
    code = PYTHON.findall(text.split("## 2. The Python API", 1)[1])
    assert len(code) >= 4
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for k, block in enumerate(code):
        exec(compile(block, f"tutorial python block {k + 1}", "exec"), namespace)
    assert (tmp_path / "sweep.nc").is_file()
    hopf = [h["value"] for b in namespace["result"].to_dict()["branches"] if b["kind"] == "balanced" for h in b["hopf"]]
    assert any(abs(h - 9198.5) < 1.0 for h in hopf), hopf


@pytest.mark.slow
def test_tutorial_runs(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, AUTOBAL_CACHE_DIR=str(cache),
               PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    for k, block in enumerate(blocks(TUTORIAL.read_text())):
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=work, env=env, capture_output=True,
                           text=True)
        assert r.returncode == 0, f"tutorial block {k + 1} failed ({r.returncode}):\n{block}\n--- stderr:\n{r.stderr[-3000:]}"
        assert r.stdout.strip() or "> " in block, f"tutorial block {k + 1} printed nothing"
    assert (work / "run" / "timeseries.npz").is_file()
