"""``sweep --method continuation`` against the complete search at every speed (issue 30).

The continuation method searches in full only at check speeds and reads every other speed off
the continued branches; it must give the same fixed points (branch, ball angles within
0.05 deg as a set of identical balls, bearing load within 1e-6 relative) and the same stability
as the search at every speed, for two balls, three balls and a damped blade row.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from autobal.runtime.engine import sweep
from autobal.runtime.engine import continuation as cont
from autobal.runtime.engine.config import defaults

ONE = defaults().replace(blades__missing=[3])


def _same(x: dict, y: dict) -> bool:
    """One fixed point each: identical balls, so the angles compare as sorted sets."""
    ax, ay = sorted(v % 360 for v in x["ball_angles_deg"]), sorted(v % 360 for v in y["ball_angles_deg"])
    d = max((abs((u - v + 180) % 360 - 180) for u, v in zip(ax, ay)), default=0.0)
    return (x["branch"] == y["branch"] and d <= 0.05 and x["stable"] == y["stable"] and x["converged"] and
            abs(x["bearing_load_N"] - y["bearing_load_N"]) <= 1e-6 * max(1.0, abs(y["bearing_load_N"])))


def _differences(points, reference) -> list:
    out = []
    for a, b in zip(points, reference, strict=True):
        sa, sb = a["solutions"], b["solutions"]
        if not (len(sa) == len(sb) and all(any(_same(x, y) for x in sa) for y in sb)
                and [x["branch"] for x in a["absent"]] == [x["branch"] for x in b["absent"]]):
            out.append((a["rpm"], a["found_by"], [(s["branch"], s["bearing_load_N"]) for s in sa],
                        [(s["branch"], s["bearing_load_N"]) for s in sb]))
    return out


_REFERENCE: dict = {}


def _reference(cfg, rpms) -> list:
    """The complete search at every speed (kept for the tests that reuse it)."""
    key = (repr(cfg.values), tuple(rpms))
    if key not in _REFERENCE:
        _REFERENCE[key] = sweep.sweep(cfg, rpms, executor="serial", method="search")
    return _REFERENCE[key]


@pytest.mark.slow
@pytest.mark.parametrize("label, cfg, n", [
    ("2 balls, blade 3 lost", ONE, 50),
    ("3 balls", ONE.replace(autobalancer__balls=3), 20),
    ("c_d 0.2", ONE.replace(blades__drag=0.2), 20),
])
def test_continuation_gives_the_complete_search_set(label, cfg, n):
    rpms = list(np.linspace(3000.0, 20000.0, n))
    sets = sweep.sweep_sets(cfg, rpms, executor="serial")
    assert sets.branches is not None and sets.branches.branches
    read = [pt for pt in sets.points if pt["found_by"] == "continuation"]
    assert len(read) >= n // 2, f"{label}: only {len(read)} of {n} speeds were read off the branches"
    assert sets.checked_rpm[0] == rpms[0] and sets.checked_rpm[-1] == rpms[-1]
    assert not _differences(sets.points, _reference(cfg, rpms)), label


@pytest.mark.slow
def test_the_branches_carry_completeness_from_the_range_ends_alone(monkeypatch):
    """Check speeds at the two ends only (plus those next to folds and branch ends): every branch
    met inside the range is still traced, so the set is the search's at every speed."""
    monkeypatch.setattr(cont, "CHECK_SPACING", 1e9)
    rpms = list(np.linspace(3000.0, 20000.0, 20))
    sets = sweep.sweep_sets(ONE, rpms, executor="serial")
    assert len(sets.checked_rpm) < 8, sets.checked_rpm
    assert not _differences(sets.points, _reference(ONE, rpms))


def test_a_guess_that_moves_sends_its_speed_to_the_complete_search(monkeypatch):
    """A corrected guess farther than GUESS_DISTANCE from itself is not trusted: with the distance
    0 every speed is searched in full, and the answer is still the search's."""
    monkeypatch.setattr(cont, "GUESS_DISTANCE", 0.0)
    rpms = list(np.linspace(9000.0, 14000.0, 6))
    sets = sweep.sweep_sets(ONE, rpms, executor="serial")
    assert {pt["found_by"] for pt in sets.points} == {"search"}
    assert sets.checked_rpm == rpms
    assert not _differences(sets.points, _reference(ONE, rpms))


def test_few_speeds_and_other_branches_are_searched():
    few = sweep.sweep_sets(ONE, [9000.0, 12000.0], executor="serial")
    assert few.branches is None and {pt["found_by"] for pt in few.points} == {"search"}
    bal = sweep.sweep_sets(ONE, list(np.linspace(9000.0, 14000.0, 8)), "balanced", executor="serial")
    assert bal.branches is None and all(s["branch"] == "balanced" for pt in bal.points for s in pt["solutions"])
    with pytest.raises(ValueError, match="method"):
        sweep.sweep(ONE, [9000.0], method="guess")


def test_check_speeds_and_events_are_requested_speeds():
    speeds = list(np.linspace(3000.0, 20000.0, 35))
    checks = cont.check_speeds(speeds)
    assert checks[0] == speeds[0] and checks[-1] == speeds[-1] and set(checks) <= set(speeds)
    assert max(np.diff(checks)) <= cont.CHECK_SPACING + (speeds[1] - speeds[0])


def test_cli_sweep_names_its_method_and_checked_speeds(tmp_path, capsys):
    from autobal.runtime.cli.main import main

    cfg = tmp_path / "b3.toml"
    cfg.write_text("[blades]\nmissing = [3]\n")
    rc = main(["sweep", "--config", str(cfg), "--rpm-from", "9000", "--rpm-to", "14000", "--steps", "8",
               "--executor", "serial", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["method"] == "continuation"
    assert out["checked_rpm"] == sorted(pt["rpm"] for pt in out["points"] if pt["found_by"] == "search")
    assert {pt["found_by"] for pt in out["points"]} == {"search", "continuation"}
    assert all(b["ended_at_rpm"] == [] or all(9000 < v < 14000 for v in b["ended_at_rpm"]) for b in out["branches"])
    rc = main(["sweep", "--config", str(cfg), "--rpm-from", "9000", "--rpm-to", "14000", "--steps", "8",
               "--executor", "serial", "--method", "search", "--json"])
    ref = json.loads(capsys.readouterr().out)
    assert rc == 0 and ref["method"] == "search" and "branches" not in ref
    assert ref["checked_rpm"] == [pt["rpm"] for pt in ref["points"]]
    assert not _differences(out["points"], ref["points"])
