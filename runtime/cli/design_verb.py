"""``autobal design``: argument checking and output of the design verb (``runtime.engine.design``).

Bad input (a range, a case list, a key of --vary, a bound) is refused before any work with one
line on stderr and exit status 2 (``UserError`` / ``BadRequest``)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from ..engine.errors import raise_if_interrupted
from .common import NumericalFailure, UserError, parse_rpm, print_json, read_config, writable_dir

VARY_KEYS = ("ball_diameter", "track_radius", "damping", "balls")


def _number(text: str, name: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise UserError(f"{name} must be finite, got {text}")
    return v


def _bounds(text: str | None, vary) -> dict:
    """``KEY=LO:HI,...`` in config units."""
    from ..engine.design import VARIABLES

    out = {}
    if not text:
        return out
    for item in text.split(","):
        key, sep, rng = item.partition("=")
        key = key.strip()
        if not sep or key not in VARIABLES:
            raise UserError(f"--bounds: {item!r} is not KEY=LO:HI with KEY one of {', '.join(VARIABLES)}")
        lo, sep, hi = rng.partition(":")
        if not sep:
            raise UserError(f"--bounds: {item!r} is not KEY=LO:HI")
        lo, hi = _number(lo, f"--bounds {key} low"), _number(hi, f"--bounds {key} high")
        if not 0 < lo < hi:
            raise UserError(f"--bounds {key}: need 0 < LO < HI, got {lo:g}:{hi:g}")
        if key in out:  # not the last one silently
            raise UserError(f"--bounds {key} is given twice ({out[key][0]:g}:{out[key][1]:g} and {lo:g}:{hi:g}): "
                            "give each key once")
        out[key] = (lo, hi)
    return out


def _weights(text: str | None) -> dict | None:
    from ..engine.design import VARIABLES

    if not text:
        return None
    out = {}
    for item in text.split(","):
        key, sep, w = item.partition("=")
        key = key.strip()
        if not sep or key not in ("mass", *VARIABLES):
            raise UserError(f"--weights: {item!r} is not KEY=W with KEY one of mass, {', '.join(VARIABLES)}")
        w = _number(w, f"--weights {key}")
        if w < 0:
            raise UserError(f"--weights {key} must be >= 0, got {w:g}")
        out[key] = w
    if not any(out.values()):
        raise UserError("--weights: at least one weight must be > 0")
    return out


#: the options of ``design`` that the config's [design] section may hold (same names)
CONFIG_KEYS = ("rpm_from", "rpm_to", "cases", "vary", "bounds", "weights", "gamma_max", "speed_margin")
UNSET = {"rpm_from": 0.0, "rpm_to": 0.0, "cases": "", "bounds": "", "weights": ""}  # the config's "not given"


def _config_defaults(args, cfg) -> set[str]:
    """Fill each option left out on the command line from the config's [design] section (the
    option wins); rpm_from, rpm_to and cases must come from one of them.  Returns the keys taken
    from the config."""
    taken = set()
    for key in CONFIG_KEYS:
        value = cfg.get("design", key)
        if getattr(args, key) is None and not (key in UNSET and value == UNSET[key]):
            setattr(args, key, str(value))
            taken.add(key)
    for key in ("rpm_from", "rpm_to", "cases"):
        if getattr(args, key) is None:
            raise UserError(f"design needs --{key.replace('_', '-')} (or [design] {key} in the config)")
    return taken


def cmd_design(args) -> int:
    from ..engine import design as ds

    cfg = read_config(args.config)
    taken = _config_defaults(args, cfg)
    ds.check_undamaged(cfg)  # outside the try below: the culprit is [blades], not a [design] value
    try:
        return _design(args, cfg)
    except UserError as e:  # say where a value from the config came from: the option the message names first
        text = str(e)
        at = {k: text.find(f"--{k.replace('_', '-')}") for k in taken}
        flags = sorted((i, k) for k, i in at.items() if i >= 0)
        if flags:
            raise UserError(f"{e} (the value is [design] {flags[0][1]} of the config)") from None
        raise


def _design(args, cfg) -> int:
    from ..engine import design as ds
    from ..engine.analysis import BadRequest

    a, b = parse_rpm(args.rpm_from, "--rpm-from"), parse_rpm(args.rpm_to, "--rpm-to")
    if not 0 < a < b:
        raise UserError(f"need 0 < --rpm-from < --rpm-to, got {a:g} and {b:g}")
    vary = [k.strip() for k in args.vary.split(",")] if args.vary else ["ball_diameter", "track_radius", "damping"]
    for k in vary:
        if k not in VARY_KEYS:
            raise UserError(f"--vary: unknown key {k!r} (one of {', '.join(VARY_KEYS)})")
    gamma_max = _number(args.gamma_max, "--gamma-max")
    if not 0 < gamma_max <= 1:
        raise UserError(f"--gamma-max must lie in (0, 1], got {gamma_max:g}")
    margin = _number(args.speed_margin, "--speed-margin")
    if not 0 <= margin < 0.5:
        raise UserError(f"--speed-margin must lie in [0, 0.5), got {margin:g}")
    bounds = _bounds(args.bounds, vary)
    weights = _weights(args.weights)
    n_blades = cfg.get("blades", "count")
    try:
        cases = ds.parse_cases(args.cases, n_blades)
    except BadRequest as e:
        raise UserError(str(e)) from None
    if args.plot:
        writable_dir(Path(args.plot), "--plot")
    continuous = tuple(k for k in vary if k != "balls")
    if not continuous:
        raise UserError("--vary needs at least one of ball_diameter, track_radius, damping")
    for k, (lo, hi) in bounds.items():
        if k not in continuous:
            raise UserError(f"--bounds {k}: the key is not varied (--vary)")
    try:  # every bound interval inside what the config accepts, before any work (and the optimiser)
        ds.check_bounds(cfg, continuous, bounds, "--bounds")
    except BadRequest as e:
        raise UserError(str(e)) from None
    prob = ds.Problem(cfg, a, b, cases, continuous, bounds, gamma_max, margin, weights, not args.no_symmetry)
    log = (lambda s: print(f"autobal: design: {s}", file=sys.stderr)) if not args.json or sys.stderr.isatty() else None
    balls = {}
    if "balls" in vary:  # enumerated: only two balls are designed (module docstring of runtime.engine.design)
        for n in (1, 3):
            balls[str(n)] = {"designed": False, "reason": ds.BALL_REASONS[n]}
        cfg = cfg.replace(autobalancer__balls=2)
        prob.cfg = cfg
    res = ds.design(prob, log)
    if balls:
        res["balls_enumerated"] = {**balls, "2": {"designed": True, "feasible": res["feasible"]}}
    if args.plot and res.get("optimum"):
        from ..studies.design_charts import charts

        res["plots"] = [str(p) for p in charts(prob, res, Path(args.plot), log)]
    # an interrupt swallowed on the way (by a C library's callback) must not be reported as a result
    raise_if_interrupted()
    if not res["converged"]:
        why = res.get("reason") or f"IPOPT {res.get('ipopt', {}).get('status')}, verified {res.get('feasible')}"
        if res.get("optimum") is None and res.get("reason"):
            _out(args, res)
            return 0  # an infeasible request is an answer, not a failure
        raise NumericalFailure(f"design: no verified optimum ({why})", res)
    _out(args, res)
    return 0


def _out(args, res: dict) -> None:
    if args.json:
        print_json(res)
        return
    if res.get("optimum") is None:
        print(f"no feasible design: {res.get('reason')}")
        return
    o = res["optimum"]
    lines = [f"optimum: D_b = {o['ball_diameter'] * 1e3:.4f} mm, R_b = {o['track_radius'] * 1e3:.4f} mm, "
             f"c_b = {o['damping']:.5g} kg/s, ball mass {res['ball_mass_kg'] * 1e3:.4f} g "
             f"(objective {res['objective']['value']:.6g})", "active constraints:"]
    for c in res["active_constraints"]:
        lines.append(f"  {c['constraint']}: " + ", ".join(f"{k} {v}" for k, v in c.items() if k != "constraint"))
    for c in res["cases"]:
        lines.append(f"  {c['case']:24s} edge {c['stability_edge_rpm']} rpm ({c['edge_kind']}), "
                     f"gamma_nl {c['gamma_nonlinear_max']:.4f}")
    print("\n".join(lines))


def add_design_command(sub) -> None:
    d = sub.add_parser("design", help="the lightest autobalancer balanced and stable over a speed range for a set "
                                      "of damage cases")
    d.add_argument("--config")
    d.add_argument("--rpm-from", help="rpm_min of the operating range (or [design] rpm_from)")
    d.add_argument("--rpm-to", help="rpm_max of the operating range (or [design] rpm_to)")
    d.add_argument("--cases",
                   help="(or [design] cases) damage cases separated by ';': 1..8 (each blade lost), 5, partial:0.25,0.5 (each blade "
                        "shortened by each fraction), adjacent (each neighbouring pair lost), 3+4 (that pair)")
    d.add_argument("--vary", help="design variables, comma-separated: ball_diameter, track_radius, damping, balls "
                                  "(default: the first three)")
    d.add_argument("--bounds", help="KEY=LO:HI,... in m and kg/s (defaults: ball_diameter 0.003:0.02, "
                                    "track_radius 0.0125:0.025, damping 0.002:0.2)")
    d.add_argument("--weights", help="weighted objective KEY=W,... over mass and the variables, each divided by "
                                     "the paper's value (default: the total ball mass)")
    d.add_argument("--gamma-max", help="existence margin: the balanced state must exist with the "
                                                      "ball mass scaled by this (default 0.8)")
    d.add_argument("--speed-margin", help="relative speed margin below rpm_min and above rpm_max "
                                                          "(default 0.05)")
    d.add_argument("--no-symmetry", action="store_true", help="solve every case, not one per rotation class")
    d.add_argument("--plot", help="directory for the design charts (PNG)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_design)
