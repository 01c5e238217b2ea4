"""The Python API is what the command line calls (issue 29): each analysis verb has its ``Rotor``
method, and the verb's JSON is that method's ``to_dict()``."""

from __future__ import annotations

import argparse
import json

import pytest

import autobal
from autobal.runtime.cli.main import build_parser, main
from autobal.runtime.engine.results import finite
from autobal.runtime.engine.rotor import Rotor

#: verb -> the Rotor method it calls
ROTOR_METHODS = {"equilibrium": "equilibria", "sweep": "sweep", "modes": "modes", "min-damping": "min_damping",
                 "branches": "branches", "simulate": "simulate"}
#: verbs about the tool, not about a rotor
TOOL_VERBS = {"generate", "compare-paper", "paper", "cache", "config"}
#: analysis verbs that have no Rotor method yet (issue 29 is open for them)
NOT_YET = {"limit-cycle", "basins", "design", "export-fmu"}


def _verbs() -> set[str]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_every_verb_is_mapped():
    verbs = _verbs()
    assert verbs == set(ROTOR_METHODS) | TOOL_VERBS | NOT_YET, verbs ^ (set(ROTOR_METHODS) | TOOL_VERBS | NOT_YET)
    for verb, method in ROTOR_METHODS.items():
        assert callable(getattr(Rotor, method, None)), (verb, method)


CASES = [
    (["equilibrium", "--rpm", "15000"], lambda r: r.equilibria(15000.0).to_dict()),
    (["modes", "--rpm", "12000"], lambda r: r.modes(12000.0)),
    (["min-damping", "--rpm", "15000"], lambda r: r.min_damping(15000.0).to_dict()),
    (["branches", "--from", "9000", "--to", "9400"], lambda r: r.branches("rpm", 9000.0, 9400.0).to_dict()),
    (["sweep", "--rpm-from", "9000", "--rpm-to", "14000", "--steps", "7", "--executor", "serial"],
     lambda r: r.sweep([9000.0 + 5000.0 * k / 6 for k in range(7)], executor="serial").to_dict()),
]


@pytest.mark.parametrize("argv, call", CASES, ids=[c[0][0] for c in CASES])
def test_the_verb_prints_its_rotor_methods_result(argv, call, tmp_path, capsys):
    cfg = tmp_path / "b3.toml"
    cfg.write_text("[blades]\nmissing = [3]\n")
    assert main(argv + ["--config", str(cfg), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = json.loads(json.dumps(finite(call(autobal.load(str(cfg)))), allow_nan=False))
    if argv[0] == "sweep":  # the verb adds how the set was found and the traced branches' ends
        assert printed.pop("method") == "continuation" and printed.pop("branches")
    if argv[0] == "branches":  # and that every point converged
        assert printed.pop("converged") is True
    assert printed == expected
