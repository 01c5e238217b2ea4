"""The brute-force oracle (tests/bruteforce.py) finds the two merged upper-sheet states of
tests/data/merged_7500rpm_blade3.json (the case of issue 13) (blade 3 lost, 2 balls, 7500 rpm).

Those states have five blades each on a first-mode static state (|eta_k1| ~ 0.09), so the
grid must seed the blade states (``blades="first-mode"``: 3^7 blade patterns x 3 ball
seeds, about 15-35 s); the lower-sheet grid alone does not reach them (second test).
Grid: n_angle=4 with the default hub grid (the lower sheet is complete from n_angle=2),
pattern_angle=2 (the JSON states are found from pattern_angle=1; 2 for margin, since the
upper-sheet endpoints of some seeds change with rounding).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bruteforce  # noqa: E402

from autobal.runtime.engine.config import defaults  # noqa: E402
from autobal.runtime.engine.loader import load_model  # noqa: E402

CASE = Path(__file__).resolve().parent / "data" / "merged_7500rpm_blade3.json"  # copied from the issue
TOL = 1e-6  # max |q - q_json| (m, rad), after wrapping the ball angles and relabelling the balls


def _distance(q, ref, n_balls):
    k = len(q) - n_balls
    d = np.abs(np.angle(np.exp(1j * (q[k:] - ref[k:]))))
    return max(np.abs(q[:k] - ref[:k]).max(), d.max() if n_balls else 0.0)


@pytest.fixture(scope="module")
def case():
    if not CASE.is_file():
        pytest.skip(f"{CASE} not present")
    entries = json.loads(CASE.read_text())
    cfg = defaults().replace(blades__missing=[3])
    model = load_model(cfg.structure)
    p = cfg.parameters(7500.0, cfg.structure.present)
    for e in entries:
        assert e["coordinates"] == model.coordinates
    refs = [bruteforce.canonical(np.array(e["q"]), model.structure.n_balls) for e in entries]
    return model, p, refs


@pytest.mark.slow
def test_finds_the_merged_upper_sheet_states(case):
    model, p, refs = case
    found = bruteforce.fixed_points(model, p, n_angle=4, blades="first-mode", pattern_angle=2)
    nb = model.structure.n_balls
    assert len(found) > 1000  # the blade patterns carry thousands of fixed points
    for ref in refs:
        best = min(_distance(q, ref, nb) for q in found)
        assert best < TOL, f"merged state at {np.degrees(ref[-nb:])} deg not found (closest {best:.3g})"
    # every returned point is a fixed point
    worst = max(np.abs(model.static_residual(q, p)).max() for q in found[:: max(1, len(found) // 200)])
    assert worst < 1e-5  # N, N m (unscaled rows; the scaled criterion is 1e-9)


def test_rest_sheet_grid_does_not_reach_them(case):
    """The sheets are real: the hub/ball grid with elastic seeds at the linear response finds
    only the four lower-sheet states (balanced, two merged, opposed), not the JSON ones."""
    model, p, refs = case
    found = bruteforce.fixed_points(model, p, n_angle=4)
    nb = model.structure.n_balls
    assert len(found) == 4
    load = sorted(bruteforce.hub_load(model, p, q) for q in found)
    assert load[0] < 1e-6 and all(L > 1.0 for L in load[1:])  # one balanced state
    for ref in refs:
        assert min(_distance(q, ref, nb) for q in found) > 1e-2
