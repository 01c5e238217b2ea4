"""``make bench``: the benchmarks of the project, written to BENCHMARKS.md.

Every comparison is a ratio of medians measured side by side in the same run (A and B
alternated, several repeats; min/median/max reported).  Cold timings run in fresh
subprocesses with a fresh artifact cache, so nothing is reused by accident.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from importlib import metadata
from pathlib import Path

import numpy as np


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from ..engine.executor import cores

    versions = {d: metadata.version(d) for d in ("casadi", "sympy", "numpy", "scipy")}
    from ...keys import compiler_identity

    import os

    return {"cpu": cpu, "cores": cores(), "python": platform.python_version(), "platform": platform.platform(),
            "compiler": compiler_identity("gcc"), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
            **versions}


def stats(samples) -> dict:
    s = sorted(samples)
    return {"min": s[0], "median": statistics.median(s), "max": s[-1], "n": len(s)}


def alternate(fns: dict, repeats: int = 7, inner: int = 1) -> dict:
    """Time each callable ``inner`` times per sample, alternating A, B, ... for ``repeats`` rounds."""
    out = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            for _ in range(inner):
                f()
            out[k].append((time.perf_counter() - t) / inner)
    return {k: stats(v) for k, v in out.items()}


def _subprocess(code: str, env=None, timeout=3600) -> dict:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                         env=env, timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- derivation ----------------------------------------------------------------------------------


def derivation_times(blades=(8, 16, 32, 64), modes=(3, 5), forms=("exact", "paper"), repeats=3) -> list[dict]:
    """Derivation from nothing (fresh process): component templates, then the composed
    sympy residual of the whole system (every instance's expressions)."""
    rows = []
    for m in modes:
        for n in blades:
            for form in forms:
                code = f"""
                    import json, time
                    t = time.perf_counter()
                    from autobal.derive.lagrange import derive
                    from autobal.structure import Structure
                    st = Structure(n_blades={n}, n_modes={m}, missing=(), n_balls=2, form="{form}")
                    model = derive(st)
                    for piece in model.pieces:
                        piece.template
                    t_templates = time.perf_counter() - t
                    model.residual
                    print(json.dumps({{"templates": t_templates, "total": time.perf_counter() - t}}))
                """
                samples = [_subprocess(code) for _ in range(repeats if n <= 16 else 1)]
                rows.append({"blades": n, "modes": m, "form": form,
                             "templates": stats([s["templates"] for s in samples]),
                             "total": stats([s["total"] for s in samples])})
                print(f"  derive {n} blades x {m} modes {form}: {rows[-1]['total']['median']:.1f} s", file=sys.stderr)
    return rows


# -- generation ------------------------------------------------------------------------------------


GEN_CODE = """
    import json, time, os
    t = time.perf_counter()
    from autobal.structure import Structure
    from autobal.runtime.engine.loader import load_model as load
    m = load(Structure(n_blades={n}, n_modes={m}, missing={missing}, n_balls=2, form="{form}"))
    print(json.dumps({{"seconds": time.perf_counter() - t, "reused": [m.report.sources_reused, m.report.binary_reused],
                      "backend": m.backend}}))
"""


def generation_times(repeats: int = 3) -> dict:
    """Cold derive + generate + compile, cache hit, and a new blade set after the first."""
    cold, hit, new = [], [], []
    for k in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, AUTOBAL_CACHE_DIR=cache)
            # a structure that is not committed, so the cold run really generates
            cold.append(_subprocess(GEN_CODE.format(n=8, m=3, missing=(5,), form="exact"), env))
            hit.append(_subprocess(GEN_CODE.format(n=8, m=3, missing=(5,), form="exact"), env))
            new.append(_subprocess(GEN_CODE.format(n=8, m=3, missing=(5, 6), form="exact"), env))
    assert all(not c["reused"][0] for c in cold) and all(h["reused"] == [True, True] for h in hit)
    return {"cold": stats([c["seconds"] for c in cold]), "hit": stats([h["seconds"] for h in hit]),
            "new_blade_set": stats([n["seconds"] for n in new])}


# -- evaluation cost ----------------------------------------------------------------------------------


def eval_costs(blades=(8, 32, 64), repeats=7, lambdify_max_blades: int = 32) -> list[dict]:
    """One evaluation of f and of df/dx: compiled C (ctypes), CasADi VM, sympy lambdify + numpy.

    Lambdifying the composed exact model takes minutes beyond 32 blades; above
    ``lambdify_max_blades`` that column is left out (and says so)."""
    from ...derive.lagrange import derive
    from ...derive.check.lambdified import Lambdified
    from ...structure import Structure
    from ..engine.config import defaults
    from ..engine.loader import load_model as load
    from ..engine.compiled import CompiledModel

    rows = []
    for n in blades:
        st = Structure(n_blades=n, n_modes=3, missing=(1,), n_balls=2, form="exact")
        cfg = defaults().replace(blades__count=n, blades__missing=[1])
        compiled = load(st)
        vm = CompiledModel.open(st, compiled.source_dir, None, None)
        p = cfg.parameters(15000.0, st.present)
        rng = np.random.default_rng(1)
        x = rng.normal(size=compiled.n_state) * 1e-4
        fns = {"compiled": lambda: compiled.rhs(x, p), "vm": lambda: vm.rhs(x, p)}
        if n == blades[0]:  # the bake mode: numeric values folded into the code as constants
            baked = load(st, bake=dict(zip(compiled.parameter_names, map(float, p))))
            fns["baked"] = lambda: baked.rhs(x, p)
        t_lambdify = None
        if n <= lambdify_max_blades:
            t = time.perf_counter()
            lam = Lambdified(derive(st))
            t_lambdify = time.perf_counter() - t
            fns["lambdify"] = lambda: lam.rhs(x, p)
        f = alternate(fns, repeats, inner=20)
        j = alternate({"compiled": lambda: compiled.rhs_jacobian(x, p), "vm": lambda: vm.rhs_jacobian(x, p)}, repeats, inner=5)
        rows.append({"blades": n, "dof": compiled.n_dof, "f": f, "jac": j, "lambdify_build_s": t_lambdify})
        print(f"  eval {n} blades: C {f['compiled']['median'] * 1e6:.1f} us, VM {f['vm']['median'] * 1e6:.1f} us", file=sys.stderr)
    return rows


def symbolic_drag_model(st, directory: Path):
    """The model of ``st`` emitted the way it was before ``derive/drag.py`` (the exact drag expanded
    from the sympy derivation), compiled into ``directory``: the baseline of ``exact_cost``."""
    from ...derive import emit as emit_sx, write
    from ...derive.lagrange import derive
    from ..engine.build import build
    from ..engine.compiled import CompiledModel

    model = derive(st)
    emission = write.render(model, functions=emit_sx.functions(model, symbolic_drag=True))
    src = write.write(emission, directory / "src")
    b = build(src, directory / "bin", emission.source_key)
    return CompiledModel.open(st, src, b, None)


def exact_cost(n_blades: int = 8, repeats: int = 9) -> dict:
    """One f and one df/dx at ``n_blades`` x 3 modes, one blade lost: the exact form as emitted
    today (numeric drag: Gauss rule or table, derive/drag.py), as emitted before (expanded symbolic drag) and the paper form,
    alternated in one process; through the Python call (``model.rhs(x, p)``) and bare C (``bind``)."""
    from ...structure import Structure
    from ..engine.config import defaults
    from ..engine.loader import load_model as load

    cfg = defaults().replace(blades__count=n_blades, blades__missing=[1])
    st = {f: Structure(n_blades=n_blades, n_modes=3, missing=(1,), n_balls=2, form=f) for f in ("exact", "paper")}
    with tempfile.TemporaryDirectory() as tmp:
        models = {"exact": load(st["exact"]), "exact_symbolic_drag": symbolic_drag_model(st["exact"], Path(tmp)),
                  "paper": load(st["paper"])}
        p = cfg.parameters(15000.0, st["exact"].present)
        x = np.random.default_rng(1).normal(size=models["exact"].n_state) * 1e-3
        ref = models["exact_symbolic_drag"]
        agree = max(float(np.max(np.abs(models["exact"].rhs(x, p) - ref.rhs(x, p))) / np.max(np.abs(ref.rhs(x, p)))),
                    float(np.max(np.abs(models["exact"].rhs_jacobian(x, p) - ref.rhs_jacobian(x, p)))
                          / np.max(np.abs(ref.rhs_jacobian(x, p)))))
        out = {"blades": n_blades, "max_rel_difference": agree}
        out["f_python"] = alternate({k: (lambda m=m: m.rhs(x, p)) for k, m in models.items()}, repeats, 2000)
        out["f_c"] = alternate({k: m.functions["rhs"].bind(x, p) for k, m in models.items()}, repeats, 2000)
        out["jac_python"] = alternate({k: (lambda m=m: m.rhs_jacobian(x, p)) for k, m in models.items()}, repeats, 200)
        out["jac_c"] = alternate({k: m.functions["rhs_jacobian"].bind(x, p) for k, m in models.items()}, repeats, 200)
    for key in ("f_python", "f_c", "jac_python", "jac_c"):
        r = out[key]
        print(f"  {key}: " + ", ".join(f"{k} {v['median'] * 1e6:.2f} us" for k, v in r.items()), file=sys.stderr)
    return out


# -- Table 3 scenario --------------------------------------------------------------------------------


def table3(repeats: int = 3, rtol: float = 1e-6, lambdify_repeats: int = 1) -> dict:
    """3.5 s at 15000 rpm with AB: compiled (LSODA + compiled f and Jacobian) against
    lambdified numpy f with the same integrator and tolerances (its Jacobian by finite
    differences inside LSODA, as a user without a symbolic Jacobian would run it)."""
    from scipy.integrate import odeint

    from ...derive.lagrange import derive
    from ...derive.check.lambdified import Lambdified
    from ..engine import simulate as sim
    from ..engine.analysis import model_of
    from ..engine.config import defaults

    cfg = defaults()
    x0, _ = sim.initial_state(cfg, 15000.0)
    events = [sim.Event(0.5, 3), sim.Event(2.0, 4)]
    for st in (cfg.structure, cfg.structure.without(3), cfg.structure.without(3, 4)):
        model_of(st)
    lams = {}

    def compiled_run():
        t = time.perf_counter()
        phases = sim.run(cfg, 15000.0, x0, 3.5, events, rtol=rtol)
        return time.perf_counter() - t, phases

    def inside_compiled(phases) -> float:
        """Seconds spent in compiled code: call counts x the median cost of one bare C call."""
        from ...structure import Structure

        total = 0.0
        for ph in phases:
            m = model_of(Structure(missing=tuple(ph.blades_lost)))
            p = cfg.parameters(15000.0, m.structure.present)
            x = ph.x[len(ph.x) // 2]
            c_f = alternate({"f": m.functions["rhs"].bind(x, p)}, 5, 200)["f"]["median"]
            c_j = alternate({"j": m.functions["rhs_jacobian"].bind(x, p)}, 5, 20)["j"]["median"]
            c_o = alternate({"o": m.functions["outputs"].bind(x, p)}, 5, 200)["o"]["median"]
            total += ph.n_rhs * c_f + ph.n_jac * c_j + len(ph.t) * c_o
        return total

    def lambdify_run():
        t = time.perf_counter()
        st, x, t0 = cfg.structure, x0.copy(), 0.0
        n_rhs = 0
        for t1, ev in zip([0.5, 2.0, 3.5], events + [None]):
            if st not in lams:
                lams[st] = Lambdified(derive(st))
            lam = lams[st]
            p = cfg.parameters(15000.0, st.present)
            grid = np.linspace(t0, t1, int(round((t1 - t0) / sim.grid_step(15000.0, 40))) + 1)
            counter = [0]

            def f(xx, tt):
                counter[0] += 1
                return lam.rhs(xx, p)

            xs = odeint(f, x, grid, rtol=rtol, atol=rtol * sim.state_scale(model_of(st).coordinates), mxstep=5_000_000)
            n_rhs += counter[0]
            if ev is not None:
                x = sim.remove_blade(model_of(st).coordinates, xs[-1], ev.blade)
                st = st.without(ev.blade)
                t0 = t1
        return time.perf_counter() - t, n_rhs

    # build the lambdified models once, outside the timing (their cost is reported apart)
    t = time.perf_counter()
    for st in (cfg.structure, cfg.structure.without(3), cfg.structure.without(3, 4)):
        lams[st] = Lambdified(derive(st))
    build = time.perf_counter() - t
    # The baseline takes about half an hour, so it runs once, between compiled runs
    # (compiled, baseline, compiled, ...): the ratio is of medians taken side by side.
    comp, lam_t, lam_counts, phases_last = [], [], [], None
    for k in range(repeats):
        s, phases_last = compiled_run()
        comp.append(s)
        if k < lambdify_repeats:
            s2, n2 = lambdify_run()
            lam_t.append(s2)
            lam_counts.append(n2)
    inside = inside_compiled(phases_last)
    return {"compiled": stats(comp), "lambdify": stats(lam_t), "lambdify_build_s": build,
            "n_rhs": sum(p.n_rhs for p in phases_last), "n_jac": sum(p.n_jac for p in phases_last),
            "lambdify_n_rhs": lam_counts[-1], "share_compiled": inside / statistics.median(comp),
            "phases": [p.summary() for p in phases_last]}


def _phase_loads(phases) -> list[list[float]]:
    return [[round(ph.summary()["peak_bearing_load_N"], 4), round(ph.summary()["final_bearing_load_N"], 4)] for ph in phases]


#: Table 3's runs by integrator: (key, integrator, options)
TABLE3_RUNS = (("lsoda", "lsoda", None), ("cvodes", "cvodes", None), ("cvodes-direct", "cvodes-direct", None),
               ("idas-direct", "idas-direct", None), ("idas-direct-dense", "idas-direct", {"newton": "dense"}))


def table3_integrators(repeats: int = 2, members: int = 5, rtol: float = 1e-6, reference_rtol: float = 1e-9) -> dict:
    """Table 3 (3.5 s at 15000 rpm, blades 3 and 4 lost at 0.5 s and 2.0 s, with AB), in-process, by
    integrator (``TABLE3_RUNS``; LSODA on the compiled f and Jacobian is what a user ran before the direct
    integrators became the default), and once CVODES
    on the CasADi-VM functions.

    The run is sensitive to its start: 1e-13 relative on x0 decides whether the balls have settled by
    2.0 s (a phase 2 final load near 2 N, ~37000 IDAS steps) or not (near 50 N, ~50000 steps), and the
    phase 3 transient with it.  Every integrator therefore runs the same ``members`` starts, x0 (1 + k
    1e-12) for k = 0 .. members - 1, ``repeats`` times, integrators alternated; walls and counts are
    medians over members and repeats, loads are per member.  Reference: LSODA at ``reference_rtol``
    from x0."""
    from ..engine import simulate as sim
    from ..engine.analysis import model_of
    from ..engine.compiled import CompiledModel
    from ..engine.config import defaults

    cfg = defaults()
    x0, _ = sim.initial_state(cfg, 15000.0)
    x0 = np.asarray(x0, dtype=float)
    events = [sim.Event(0.5, 3), sim.Event(2.0, 4)]
    sts = (cfg.structure, cfg.structure.without(3), cfg.structure.without(3, 4))
    vm = {st: CompiledModel.open(st, model_of(st).source_dir, None, None) for st in sts}
    p_of = lambda m: cfg.parameters(15000.0, m.structure.present)
    starts = [x0 * (1.0 + k * 1e-12) for k in range(members)]

    def run(load_model, integrator, x, options=None, rt=rtol):
        t = time.perf_counter()
        phases = sim.simulate(load_model, cfg.structure, p_of, x, 3.5, events, 15000.0, 40, rt, None, integrator,
                              options=options)
        return time.perf_counter() - t, phases

    walls = {k: [] for k, _, _ in TABLE3_RUNS}
    counts = {k: [] for k in walls}
    loads = {k: [None] * members for k in walls}
    inside = {k: [] for k in walls}
    last = {}
    for _ in range(repeats):
        for i, x in enumerate(starts):
            for k, integrator, options in TABLE3_RUNS:
                w, ph = run(model_of, integrator, x, options)
                walls[k].append(w)
                counts[k].append({"n_rhs": sum(p.n_rhs for p in ph), "n_jac": sum(p.n_jac for p in ph),
                                  "n_steps": sum(p.n_steps for p in ph)})
                loads[k][i] = _phase_loads(ph)
                inside[k].append(sum(p.seconds_inside for p in ph) / w)
                last[k] = ph
    w_vm, ph_vm = run(vm.__getitem__, "cvodes", x0)
    _, ref = run(model_of, "lsoda", x0, rt=reference_rtol)

    def lsoda_inside(phases) -> float:  # counts x the median cost of one bare C call, as ``table3``
        total = 0.0
        for ph in phases:
            m = model_of(next(st for st in sts if list(st.present) == ph.blades))
            p, x = p_of(m), ph.x[len(ph.x) // 2]
            c_f = alternate({"f": m.functions["rhs"].bind(x, p)}, 5, 200)["f"]["median"]
            c_j = alternate({"j": m.functions["rhs_jacobian"].bind(x, p)}, 5, 20)["j"]["median"]
            c_o = alternate({"o": m.functions["outputs"].bind(x, p)}, 5, 200)["o"]["median"]
            total += ph.n_rhs * c_f + ph.n_jac * c_j + len(ph.t) * c_o
        return total

    med = lambda v: float(statistics.median(v))
    out = {"rtol": rtol, "reference_rtol": reference_rtol, "members": members, "repeats": repeats,
           "wall": {k: stats(v) for k, v in walls.items()}, "wall_cvodes_vm": w_vm,
           "loads": loads, "loads_cvodes_vm": _phase_loads(ph_vm), "reference_loads": _phase_loads(ref),
           "counts": {k: {c: med([r[c] for r in v]) for c in ("n_rhs", "n_jac", "n_steps")} for k, v in counts.items()},
           "steps_range": {k: [min(r["n_steps"] for r in v), max(r["n_steps"] for r in v)] for k, v in counts.items()}}
    lsoda_share = lsoda_inside(last["lsoda"]) / walls["lsoda"][-1]
    out["share_compiled"] = {"lsoda": lsoda_share, **{k: med(v) for k, v in inside.items() if k != "lsoda"}}
    print("  table3: " + ", ".join(f"{k} {v['median']:.2f} s" for k, v in out["wall"].items())
          + f", cvodes+VM {w_vm:.2f} s", file=sys.stderr)
    return out


def _cli_simulate(exe: str, integrator: str, env: dict) -> dict:
    """One ``autobal simulate`` of the 0.2 s transient in a fresh process: its wall time and JSON."""
    t = time.perf_counter()
    out = subprocess.run([exe, "simulate", "--rpm", "15000", "--t-end", "0.2", "--events", "0:3", "--json",
                          "--integrator", integrator], capture_output=True, text=True, env=env, timeout=3600)
    wall = time.perf_counter() - t
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    r = json.loads(out.stdout)
    return {"wall": wall, "inside": r["wall_time_s"], "n_rhs": r["n_rhs"], "n_jac": r["n_jacobian"],
            "peak": r["phases"][-1]["peak_bearing_load_N"], "final": r["phases"][-1]["final_bearing_load_N"]}


def transient_whole_process(repeats: int = 5) -> dict:
    """The 0.2 s blade-loss transient (15000 rpm, blade 3 lost at t = 0, with balls), whole process
    (``autobal simulate`` in a fresh process, committed model, warm cache): LSODA, CVODES on the
    compiled functions, and CVODES on the CasADi-VM functions (no compiler: AUTOBAL_CC unset to a
    missing one), alternated."""
    exe = str(Path(sys.executable).with_name("autobal"))
    base = dict(os.environ)
    envs = {"lsoda": (base, "lsoda"), "cvodes": (base, "cvodes"),
            "cvodes_vm": (dict(base, AUTOBAL_CC="/nonexistent/cc"), "cvodes"),
            "cvodes-direct": (base, "cvodes-direct"), "idas-direct": (base, "idas-direct")}
    for env, integ in envs.values():  # warm the cache (compile or VM fallback once, outside the timing)
        _cli_simulate(exe, integ, env)
    samples = {k: [] for k in envs}
    for _ in range(repeats):
        for k, (env, integ) in envs.items():
            samples[k].append(_cli_simulate(exe, integ, env))
    out = {k: {"wall": stats([s["wall"] for s in v]), "inside": stats([s["inside"] for s in v]),
               **{c: v[-1][c] for c in ("n_rhs", "n_jac", "peak", "final")}} for k, v in samples.items()}
    print("  transient: " + ", ".join(f"{k} {v['wall']['median']:.2f} s" for k, v in out.items()), file=sys.stderr)
    return out


# -- sweeps -------------------------------------------------------------------------------------------


def sweep_throughput(n_points: int = 200, repeats: int = 3) -> dict:
    """One branch (balanced: Newton + eigenvalues) serially, and every fixed point (--branch
    all) by the complete search at every speed against continuation (``--method``), each serial
    and on the process pool, side by side; and whether the two methods give the same set."""
    from ..engine.config import defaults
    from ..engine.sweep import sweep, sweep_sets

    cfg = defaults().replace(blades__missing=[3])
    rpms = np.linspace(5000, 20000, n_points)
    sweep(cfg, rpms[:2], "balanced", executor="serial")
    one = alternate({"serial": lambda: sweep(cfg, rpms, "balanced", executor="serial")}, repeats)["serial"]
    runs = {f"{m} {e}": (lambda m=m, e=e: sweep(cfg, rpms, "all", executor=e, method=m))
            for m in ("search", "continuation") for e in ("serial", "process")}
    res = alternate(runs, repeats)
    sets = sweep_sets(cfg, rpms, executor="serial")
    ref = sweep(cfg, rpms, executor="serial", method="search")
    counts = [(len(a["solutions"]), len(b["solutions"])) for a, b in zip(sets.points, ref)]
    loads = [abs(x["bearing_load_N"] - y["bearing_load_N"]) for a, b in zip(sets.points, ref)
             for x, y in zip(sorted(a["solutions"], key=lambda s: s["bearing_load_N"]),
                             sorted(b["solutions"], key=lambda s: s["bearing_load_N"]))]
    out = {"points": n_points, "balanced_serial": one, "checked": len(sets.checked_rpm),
           "same_counts": all(a == b for a, b in counts), "fixed_points": sum(b for _, b in counts),
           "max_load_difference": max(loads, default=0.0)}
    for k, v in res.items():
        out[k] = v
        out[f"per_second {k}"] = n_points / v["median"]
    return out


# -- every fixed point, and branches ---------------------------------------------------------------------


def fixed_point_costs(repeats: int = 3) -> dict:
    """``--branch all`` per speed (blade 3 lost; 1, 2 and 3 balls) and one ``branches`` run
    over 1000-20000 rpm, in one process with the model compiled."""
    from ..engine import analysis
    from ..engine.branches import trace
    from ..engine.config import defaults

    out = {"all": []}
    for balls, rpm in ((2, 4000.0), (2, 7500.0), (2, 15000.0), (2, 20000.0), (1, 15000.0), (3, 15000.0)):
        cfg = defaults().replace(blades__missing=[3], autobalancer__balls=balls)
        analysis.model_of(cfg.structure)
        t = alternate({"all": lambda: analysis.equilibrium_set(cfg, rpm, "all")}, repeats)["all"]
        n = len(analysis.equilibrium_set(cfg, rpm, "all")["solutions"])
        out["all"].append({"balls": balls, "rpm": rpm, "time": t, "solutions": n})
    cfg = defaults().replace(blades__missing=[3])
    res = {}
    t = alternate({"branches": lambda: res.update(r=trace(cfg, "rpm", 1000.0, 20000.0))}, max(1, repeats - 1))
    b = res["r"]
    out["branches"] = {"time": t["branches"], "branches": len(b.branches), "points": sum(len(x.points) for x in b.branches),
                       "folds": sum(len(x.folds) for x in b.branches), "hopf": sum(len(x.hopf) for x in b.branches)}
    return out


# -- scale ---------------------------------------------------------------------------------------------


def scale_64x5() -> dict:
    """64 blades x 5 modes (325 DOF): derive + generate + compile from nothing, f cost, 0.1 s simulated."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, AUTOBAL_CACHE_DIR=cache)
        code = """
            import json, time
            import numpy as np
            t = time.perf_counter()
            from autobal.structure import Structure
            from autobal.runtime.engine.loader import load_model as load
            from autobal.runtime.engine.config import defaults
            st = Structure(n_blades=64, n_modes=5, missing=(1,), n_balls=2, form="exact")
            m = load(st)
            t_build = time.perf_counter() - t
            cfg = defaults().replace(blades__count=64, blades__modes=5, blades__missing=[1])
            p = cfg.parameters(15000.0, st.present)
            x = np.zeros(m.n_state); x[m.n_dof - 2:m.n_dof] = [1.0, 2.5]
            import timeit
            f = min(timeit.repeat(lambda: m.rhs(x, p), number=50, repeat=5)) / 50
            jac = min(timeit.repeat(lambda: m.rhs_jacobian(x, p), number=3, repeat=3)) / 3
            from autobal.runtime.engine.simulate import integrate_phase, grid_step
            t = time.perf_counter()
            _, xs, n_rhs, n_jac = integrate_phase(m, p, x, 0.0, 0.1, grid_step(15000.0, 40), rtol=1e-6)
            t_sim = time.perf_counter() - t
            print(json.dumps({"dof": m.n_dof, "build_s": t_build, "f_s": f, "jac_s": jac, "sim_s": t_sim,
                              "n_rhs": n_rhs, "n_jac": n_jac, "source_mb": sum(p.stat().st_size for p in m.source_dir.iterdir()) / 1e6}))
        """
        return _subprocess(code, env)


def step_costs(blades=(8, 16, 32, 64), n_modes: int = 5, t_end: float = 0.01, long_t_end: float = 0.1,
               repeats: int = 3) -> dict:
    """Cost of one integrator step against the blade count (one lost, 2 balls, 15000 rpm, balls
    kicked from zero): LSODA (compiled f and Jacobian from Python, dense Newton matrices), CVODES
    (compiled, dense LU) and IDAS on the residual form (compiled sparse residual Jacobians, sparse
    LU), each over ``t_end``; the exponent of a power-law fit of seconds per step; and the largest
    rotor over ``long_t_end`` (the issue's 0.1 s) with LSODA and the fastest of the others.
    Each integrator runs ``repeats`` times, alternated; seconds per step are medians."""
    from scipy.integrate import odeint

    from ...structure import Structure
    from ..engine import simulate as sim
    from ..engine.config import defaults
    from ..engine.loader import load_model as load

    rows = []
    methods = sim.INTEGRATORS  # LSODA first
    for nb in blades:
        st = Structure(n_blades=nb, n_modes=n_modes, missing=(1,), n_balls=2, form="exact")
        m = load(st)
        p = defaults().replace(blades__count=nb, blades__modes=n_modes, blades__missing=[1]).parameters(15000.0, st.present)
        x = np.zeros(m.n_state)
        x[m.n_dof - 2:m.n_dof] = [1.0, 2.5]
        dt = sim.grid_step(15000.0, 40)
        t = np.linspace(0.0, t_end, int(round(t_end / dt)) + 1)
        row = {"blades": nb, "dof": m.n_dof}
        samples = {"lsoda": [], "cvodes": [], "idas": [], "cvodes-direct": [], "idas-direct": []}
        for _ in range(repeats):
            tt = time.perf_counter()
            _, info = odeint(lambda y, _t: m.rhs(y, p), x, t, Dfun=lambda y, _t: m.rhs_jacobian(y, p), rtol=1e-6,
                             atol=1e-6 * sim.state_scale(m.coordinates), full_output=True, mxstep=5_000_000)
            w = time.perf_counter() - tt
            row["lsoda"] = {"wall": w, "steps": int(info["nst"][-1]), "n_rhs": int(info["nfe"][-1]), "n_jac": int(info["nje"][-1])}
            samples["lsoda"].append(w / max(1, row["lsoda"]["steps"]))
            for name in methods[1:]:
                tt = time.perf_counter()
                _, _, nr, nj, stt = sim.sundials_phase(name)(m, p, x, 0.0, t_end, dt, 1e-6)
                w = time.perf_counter() - tt
                row[name] = {"wall": w, "steps": stt.n_steps, "n_rhs": nr, "n_jac": nj, "build": stt.seconds_build}
                samples[name].append(stt.seconds_inside / max(1, stt.n_steps))  # integrator construction excluded
        for k, v in samples.items():
            row[k]["per_step"] = float(np.median(v))
            row[k]["per_step_samples"] = v
        rows.append(row)
        print(f"  steps {nb} blades: " + ", ".join(f"{k} {row[k]['per_step'] * 1e3:.2f} ms/step" for k in methods),
              file=sys.stderr)
    fits = {}
    for k in methods:
        nbs = np.log([r["blades"] for r in rows])
        fits[k] = float(np.polyfit(nbs, np.log([r[k]["per_step"] for r in rows]), 1)[0])
    out = {"n_modes": n_modes, "t_end": t_end, "rows": rows, "exponent": fits}
    # the largest rotor over the long run: today's path and the new path that was fastest per run above
    big = rows[-1]
    best = min(methods[1:], key=lambda k: big[k]["wall"])
    st = Structure(n_blades=big["blades"], n_modes=n_modes, missing=(1,), n_balls=2, form="exact")
    m = load(st)
    p = defaults().replace(blades__count=big["blades"], blades__modes=n_modes, blades__missing=[1]).parameters(15000.0, st.present)
    x = np.zeros(m.n_state)
    x[m.n_dof - 2:m.n_dof] = [1.0, 2.5]
    long = {}
    for k, fn in (("lsoda", sim.integrate_phase), (best, sim.sundials_phase(best))):
        tt = time.perf_counter()
        r = fn(m, p, x, 0.0, long_t_end, sim.grid_step(15000.0, 40), 1e-6)
        long[k] = {"wall": time.perf_counter() - tt, "n_rhs": r[2], "n_jac": r[3]}
    out["long"] = {"t_end": long_t_end, "blades": big["blades"], **long}
    return out


# -- region II ----------------------------------------------------------------------------------------


def region2_timings(repeats: int = 3, basin_points: int = 8) -> dict:
    """Periodic orbits and basins on the paper's case (blade 3 lost, c_b = 0.02).

    - the stable orbit just below the Hopf point, from the Hopf eigenvector (speed unknown);
    - the unstable orbit at 7500 rpm by fixed-speed multiple shooting, its guess from the
      Hopf branch (no orbit attracts there, so no simulation settles onto one);
    - basin points (3 s settle + 1 s window each), serial against the process pool.
    """
    from ..engine import dynamics as dyn
    from . import region2 as r2
    from .reproduction import paper_config

    one = paper_config().replace(blades__missing=[3])
    h = r2.hopf(one, 9000.0, 9500.0)
    stable = alternate({"hopf": lambda: r2.hopf_branch_start(one, h, 3.0)}, repeats)["hopf"]
    near = r2.hopf_branch_start(one, h, 3.0)
    orb = near.orbit
    br = r2.continue_from_hopf(one, h, 7500.0, max_points=40)
    guess = min(br.points, key=lambda s: abs(s.rpm - 7500.0))
    r75 = r2.Rotor.of(one, 7500.0)
    segs = r2.segments_for(guess.orbit)

    def orbit_7500():
        return dyn.shoot(r75.field, guess.orbit.x0, guess.period, segments=segs, tol=r2.ORBIT_TOL, rtol=r2.ORBIT_RTOL)

    def orbit_7500_direct():
        return dyn.shoot(r75.field, guess.orbit.x0, guess.period, segments=segs, tol=r2.ORBIT_TOL, rtol=r2.ORBIT_RTOL,
                         method="direct")

    both = alternate({"7500": orbit_7500, "7500_direct": orbit_7500_direct}, repeats)
    t75 = both["7500"]
    o75 = orbit_7500()
    o75d = orbit_7500_direct()
    grid = 24
    angles = [(i * 360.0 / grid, j * 360.0 / grid) for i in range(grid) for j in range(grid)]
    rng = np.random.default_rng(0)
    pick = [angles[k] for k in rng.choice(len(angles), basin_points, replace=False)]
    attractors = r2.stable_fixed_points(r2.Rotor.of(one, 7500.0))
    pieces = [(one, 7500.0, a, 3.0, 1.0, attractors) for a in pick]
    from ..engine.executor import run_pieces

    b = alternate({"serial": lambda: run_pieces(r2._basin_piece, pieces, "serial"),
                   "process": lambda: run_pieces(r2._basin_piece, pieces, "process")}, max(1, repeats - 1))
    return {"hopf_rpm": h.rpm, "stable_rpm": float(near.mu), "stable_orbit": stable, "stable_period": orb.period,
            "stable_trivial": orb.trivial_error, "orbit_7500": t75, "orbit_7500_period": o75.period,
            "orbit_7500_segments": segs, "orbit_7500_max_multiplier": float(np.max(np.abs(o75.nontrivial))),
            "orbit_7500_trivial": o75.trivial_error, "branch_points": len(br.points),
            "orbit_7500_direct": both["7500_direct"], "orbit_7500_direct_period": o75d.period,
            "orbit_7500_direct_max_multiplier": float(np.max(np.abs(o75d.nontrivial))),
            "orbit_7500_direct_trivial": o75d.trivial_error,
            "basin_points": basin_points, "basin_serial": b["serial"], "basin_process": b["process"],
            "basin_per_second_serial": basin_points / b["serial"]["median"],
            "basin_per_second_process": basin_points / b["process"]["median"]}


# -- report --------------------------------------------------------------------------------------------


def startup_times(repeats: int = 11) -> dict:
    """Whole-process wall times, alternated in one run: ``python -c pass``, ``autobal --help`` and a
    cached ``autobal equilibrium --rpm 15000 --branch balanced --json`` (the cache warmed first)."""
    exe = Path(sys.executable).with_name("autobal")
    env = dict(os.environ, AUTOBAL_CACHE_DIR=tempfile.mkdtemp(prefix="autobal-bench-start-"))
    eq = [str(exe), "equilibrium", "--rpm", "15000", "--branch", "balanced", "--json"]
    subprocess.run(eq, env=env, capture_output=True, check=True)  # compile into the fresh cache once

    def run(cmd):
        return lambda: subprocess.run(cmd, env=env, capture_output=True, check=True)

    res = alternate({"python": run([sys.executable, "-c", "pass"]), "help": run([str(exe), "--help"]),
                     "equilibrium": run(eq)}, repeats=repeats)
    return res


def paper_stages() -> dict:
    """``autobal paper`` as a newcomer runs it (``make run``): a fresh process, an empty cache (the
    committed models compiled, the SUNDIALS driver built), one BLAS thread; its whole wall time and
    the stages' seconds (``timings.json``), and the same again with the cache it left (warm)."""
    import tempfile

    exe = str(Path(sys.executable).with_name("autobal"))
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, AUTOBAL_CACHE_DIR=str(Path(tmp) / "cache"), OPENBLAS_NUM_THREADS="1")
        for label in ("cold", "warm"):
            d = Path(tmp) / label
            t = time.perf_counter()
            run = subprocess.run([exe, "paper", "--out", str(d)], capture_output=True, text=True, env=env, timeout=3600)
            wall = time.perf_counter() - t
            if run.returncode != 0:
                raise RuntimeError(run.stderr[-3000:])
            out[label] = {"wall": wall, **json.loads((d / "timings.json").read_text())}
            print(f"  paper ({label} cache): {wall:.0f} s", file=sys.stderr)
    return out


def render_paper(g: dict) -> list[str]:
    rows = ["## `autobal paper` (what `make run` runs after the install)", "",
            "A fresh process each, one BLAS thread; cold: an empty cache (the three committed models and three "
            "more compiled, the SUNDIALS driver built), warm: the cache the cold run left. The studies run as "
            "independent tasks on the process pool (one worker per core), each serial inside; a task's seconds are "
            "its own wall time in its worker.", "",
            "| stage | cold (s) | warm (s) |", "|---|---|---|"]
    cold, warm = g["cold"]["seconds"], g["warm"]["seconds"]
    rows += [f"| {k} | {cold[k]:.1f} | {warm.get(k, float('nan')):.1f} |" for k in cold]
    rows += [f"| whole process | {g['cold']['wall']:.1f} | {g['warm']['wall']:.1f} |", "",
             f"The tasks add up to {sum(v for k, v in cold.items() if k not in ('models', 'studies (wall)', 'report', 'total')):.0f} s "
             f"of work; on the pool they took {cold['studies (wall)']:.0f} s of wall time (cold).", ""]
    return rows


def _timing_table(what: str, unit: str, rows) -> list[str]:
    """A two-column Markdown table of (label, stats) rows, timings as min / median / max seconds."""
    return [f"| {what} | {unit} |", "|---|---|"] + [f"| {label} | {_s(st)} |" for label, st in rows]


def _ms(s):
    return f"{s['min'] * 1e3:.2f} / {s['median'] * 1e3:.2f} / {s['max'] * 1e3:.2f}"


def _us(s):
    return f"{s['min'] * 1e6:.1f} / {s['median'] * 1e6:.1f} / {s['max'] * 1e6:.1f}"


def _s(s):
    return f"{s['min']:.2f} / {s['median']:.2f} / {s['max']:.2f}"


# -- design (issue 18): one design run and the pieces it repeats ------------------------------------


def design_timings(repeats: int = 3) -> dict:
    from ..engine import design as ds
    from ..engine import hopf as hp
    from ..engine.analysis import model_of
    from ..engine.config import defaults

    cfg = defaults().replace(blades__missing=[3])
    model = model_of(cfg.structure)
    p = cfg.parameters(20000.0)
    sysm = hp.HopfSystem(model, p)
    e = hp.locate_edge(model, p, 20000.0, 5000.0, system=sysm)
    d = sysm.d_of(p)
    d2 = d * (1 + 1e-3)
    pieces = alternate({
        "build": lambda: (hp._PIECES.clear(), hp.HopfSystem(model, p)),  # the set-up, not its per-structure cache
        "scan": lambda: hp.locate_edge(model, p, 20000.0, 5000.0, system=sysm),
        "solve": lambda: sysm.solve(e.y, d2, w=e.w),
        "gradient": lambda: sysm.rpm_gradient(e.y, d, e.w),
    }, repeats)
    out = {"edge_rpm": e.rpm, "pieces": pieces}
    runs = {}
    for name, spec in (("one case", "3"), ("five classes", "1..8;partial:0.25,0.5,0.75;adjacent")):
        res = {}

        def run(spec=spec, res=res):
            prob = ds.Problem(defaults(), 10000.0, 20000.0, ds.parse_cases(spec, 8))
            res.update(ds.design(prob))

        runs[name] = alternate({"run": run}, 1 if name == "five classes" else repeats)["run"]
        runs[name + " result"] = {"optimum": res.get("optimum"), "timing_s": res.get("timing_s"),
                                   "ipopt_rounds": len(res.get("ipopt", {}).get("rounds", []))}
    out["runs"] = runs
    return out


def render_design(g: dict, fmt) -> list[str]:
    pc = g["pieces"]
    lines = ["## Design (issue 18): paper rotor, 10000-20000 rpm", "",
             f"- Hopf system of one structure, built (CasADi graphs, Jacobians by AD, expanded): {fmt(pc['build'])} s",
             f"- edge scan from 20000 rpm down (4% steps, balanced state + eigenvalues per step) and the Hopf solve "
             f"(edge {g['edge_rpm']:.2f} rpm): {fmt(pc['scan'])} s",
             f"- one Hopf Newton solve after a 1e-3 change of the design: {fmt(pc['solve'])} s; one IFT gradient: "
             f"{fmt(pc['gradient'])} s"]
    for name in ("one case", "five classes"):
        r = g["runs"][name]
        res = g["runs"][name + " result"]
        o = res["optimum"] or {}
        found = (f"optimum D_b = {o['ball_diameter'] * 1e3:.3f} mm, c_b = {o['damping']:.4f} kg/s"
                 if o.get("ball_diameter") is not None and o["ball_diameter"] == o["ball_diameter"]
                 else "no feasible design within the bounds, found on the coarse grid")
        lines.append(f"- one design run, {name}: **{fmt(r)} s** ({found}; {res['ipopt_rounds']} IPOPT rounds)")
    return lines + [""]


def render(r: dict) -> str:
    m = r["machine"]
    out = ["# Benchmarks", "",
           f"Written by `make bench` on {time.strftime('%Y-%m-%d')}. Machine: {m['cpu']}, {m['cores']} cores; "
           f"Python {m['python']}, casadi {m['casadi']}, sympy {m['sympy']}, numpy {m['numpy']}, scipy {m['scipy']}; "
           f"{m['compiler']}; OPENBLAS_NUM_THREADS {m.get('OPENBLAS_NUM_THREADS', 'default')} (for the sections of the latest run). Timings are min / median / max of repeats; every ratio is of medians measured "
           "side by side in this run (A and B alternated).", ""]
    if r.get("rerun"):
        out += [f"Sections run again on their own with `--only` after the full run (same machine; each ratio still "
                f"comes from one run): {', '.join(r['rerun'])}; dates: "
                + ", ".join(f"{k} {v}" for k, v in sorted(r.get('dates', {}).items())) + ".", ""]
    if "derive" in r:
        both = [d for d in r["derive"] if d["blades"] == 8 and d["modes"] == 3]
        if both:
            out += [f"The paper's model (8 blades, 3 modes, 2 balls) derives from nothing, both forms, in "
                    f"{sum(d['total']['median'] for d in both):.1f} s (medians, one fresh process per form).", ""]
        out += ["## Derivation from nothing (fresh process), 2 balls", "",
                "| blades | modes | form | component templates (s) | + whole composed residual (s) |", "|---|---|---|---|---|"]
        out += [f"| {d['blades']} | {d['modes']} | {d['form']} | {_s(d['templates'])} | {_s(d['total'])} |" for d in r["derive"]]
        out += [""]
    if "startup" in r:
        st = r["startup"]
        py, hp, eq = (st[k]["median"] for k in ("python", "help", "equilibrium"))
        out += ["## Start-up (whole process, cached model)", ""]
        out += _timing_table("command", "wall (s)", [("`python -c pass`", st["python"]), ("`autobal --help`", st["help"]),
                             ("`autobal equilibrium --rpm 15000 --branch balanced --json`", st["equilibrium"])])
        out += ["",
                f"`--help` is **{hp - py:.3f} s** over bare Python; the cached equilibrium takes **{eq:.2f} s** "
                "whole-process. Neither imports sympy or matplotlib, and `--help` not scipy either "
                "(`tests/test_layout.py`).", ""]
    if "generate" in r:
        g = r["generate"]
        out += ["## Generation (8 blades x 3 modes, exact, one blade lost; fresh cache)", ""]
        out += _timing_table("step", "seconds", [("cold derive + generate + compile", g["cold"]),
                             ("cache hit (load)", g["hit"]), ("a new blade set after the first", g["new_blade_set"])]) + [""]
    if "eval" in r:
        out += ["## One evaluation of f and df/dx (exact form, 3 modes, one blade lost; microseconds)", "",
                "| blades | DOF | f: compiled C | f: CasADi VM | f: lambdify + numpy | VM / C | lambdify / C | df/dx: C | df/dx: VM | VM / C |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for e in r["eval"]:
            f, j = e["f"], e["jac"]
            lam = f.get("lambdify")
            out.append(f"| {e['blades']} | {e['dof']} | {_us(f['compiled'])} | {_us(f['vm'])} | {_us(lam) if lam else 'not built'} | "
                       f"{f['vm']['median'] / f['compiled']['median']:.1f} | {lam['median'] / f['compiled']['median'] if lam else float('nan'):.0f} | "
                       f"{_us(j['compiled'])} | {_us(j['vm'])} | {j['vm']['median'] / j['compiled']['median']:.1f} |")
        for e in r["eval"]:
            if "baked" in e["f"]:
                b, c = e["f"]["baked"], e["f"]["compiled"]
                out += ["", f"Bake mode ({e['blades']} blades): f with the parameters folded in as constants takes "
                        f"{_us(b)} us against {_us(c)} us: ratio {c['median'] / b['median']:.2f} (> 1 means baking is faster)."]
        out += ["", "The lambdify baseline solves M qdd = F with numpy's dense solver (what a user would write); "
                "building the lambdified functions costs " + ", ".join(f"{e['lambdify_build_s']:.0f} s ({e['blades']} blades)" for e in r["eval"] if e["lambdify_build_s"]) + "; beyond 32 blades it is not built.", ""]
    if "exactf" in r:
        e = r["exactf"]
        names = {"exact": "exact form (numeric drag, derive/drag.py: forces by a Gauss rule from 3 modes)",
                 "exact_symbolic_drag": "exact form, drag expanded symbolically (before)", "paper": "paper form"}
        out += [f"## Exact form against paper form: one f and one df/dx ({e['blades']} blades x 3 modes, one lost; microseconds)", "",
                "| model | f: Python call | f: bare C | df/dx: Python call | df/dx: bare C |", "|---|---|---|---|---|"]
        for k, label in names.items():
            out.append(f"| {label} | {_us(e['f_python'][k])} | {_us(e['f_c'][k])} | {_us(e['jac_python'][k])} | {_us(e['jac_c'][k])} |")
        med = lambda sec, k: e[sec][k]["median"]
        out += ["", "Ratios of medians (Python call / bare C): exact / paper f **"
                f"{med('f_python', 'exact') / med('f_python', 'paper'):.2f}** / {med('f_c', 'exact') / med('f_c', 'paper'):.2f} "
                f"(before: {med('f_python', 'exact_symbolic_drag') / med('f_python', 'paper'):.2f} / "
                f"{med('f_c', 'exact_symbolic_drag') / med('f_c', 'paper'):.2f}); before / now f **"
                f"{med('f_python', 'exact_symbolic_drag') / med('f_python', 'exact'):.2f}x** / "
                f"{med('f_c', 'exact_symbolic_drag') / med('f_c', 'exact'):.2f}x, df/dx "
                f"{med('jac_python', 'exact_symbolic_drag') / med('jac_python', 'exact'):.2f}x / "
                f"{med('jac_c', 'exact_symbolic_drag') / med('jac_c', 'exact'):.2f}x. The two exact emissions agree to "
                f"{e['max_rel_difference']:.1e} (relative, f and df/dx at one random state; tests/test_drag.py checks 1e-12). "
                "The Python call includes ctypes and numpy conversion, about 5 us, the same for every model.", ""]
    if "table3" in r:
        t = r["table3"]
        out += ["## Table 3 scenario with AB (3.5 s at 15000 rpm; 29, 26, 23 DOF)", "",
                "| run | wall (s) | rhs evaluations | Jacobian evaluations |", "|---|---|---|---|",
                f"| compiled (LSODA, compiled f and Jacobian) | {_s(t['compiled'])} | {t['n_rhs']} | {t['n_jac']} |",
                f"| lambdify + numpy (LSODA, FD Jacobian) | {_s(t['lambdify'])} | {t['lambdify_n_rhs']} | (inside LSODA) |", "",
                f"Ratio lambdify / compiled: **{t['lambdify']['median'] / t['compiled']['median']:.0f}x**. "
                f"Share of the compiled run's wall time inside compiled model code: **{100 * t['share_compiled']:.0f}%** "
                f"(counts x the median cost of one call). Building the lambdified models (not timed above): {t['lambdify_build_s']:.0f} s.", ""]
    if "table3_integrators" in r:
        t = r["table3_integrators"]
        med = {k: v["median"] for k, v in t["wall"].items()}
        labels = {"lsoda": "LSODA, compiled f and Jacobian (the default until 2026-12-22)", "cvodes": "CVODES via CasADi, compiled f and Jacobian",
                  "cvodes-direct": "CVODES from C (direct.py), dense LU of the N x N reduction",
                  "idas-direct": "IDAS from C (direct.py), residual form, block-arrow Newton solves (the default)",
                  "idas-direct-dense": "IDAS from C, residual form, one dense LU of the N x N K"}
        labels = {k: v for k, v in labels.items() if k in t["counts"]}

        def span(L, phase, i):  # min-max over the members
            v = [m[phase][i] for m in L]
            return f"{min(v):.2f}" if max(v) - min(v) < 0.005 else f"{min(v):.2f}-{max(v):.2f}"

        out += [f"## Table 3 run by integrator (3.5 s at 15000 rpm, two losses, with AB; rtol {t['rtol']:g}, in-process)", "",
                f"Each integrator ran the same {t['members']} starts x0 (1 + k 1e-12), k = 0..{t['members'] - 1}, "
                f"{t['repeats']} times, integrators alternated: walls, f, Jacobians and steps are medians over the "
                f"{t['members'] * t['repeats']} runs, loads the range over the starts.", "",
                "| integrator | wall (s) | f | Jacobian | steps (range) | phase 2 peak / final (N) | phase 3 peak / final (N) |",
                "|---|---|---|---|---|---|---|"]
        for k, label in labels.items():
            c, L, sr = t["counts"][k], t["loads"][k], t["steps_range"][k]
            steps = f"{c['n_steps']:.0f} ({sr[0]}-{sr[1]})" if c["n_steps"] else "n/a"
            out.append(f"| {label} | {_s(t['wall'][k])} | {c['n_rhs']:.0f} | {c['n_jac']:.0f} | {steps} | "
                       f"{span(L, 1, 0)} / {span(L, 1, 1)} | {span(L, 2, 0)} / {span(L, 2, 1)} |")
        V, R = t["loads_cvodes_vm"], t["reference_loads"]
        out += [f"| CVODES via CasADi, CasADi-VM f and Jacobian (x0 only, once) | {t['wall_cvodes_vm']:.2f} | | | | "
                f"{V[1][0]:.2f} / {V[1][1]:.2f} | {V[2][0]:.2f} / {V[2][1]:.2f} |",
                f"| reference: LSODA at rtol {t['reference_rtol']:g} (x0) | | | | | {R[1][0]:.2f} / {R[1][1]:.2f} | {R[2][0]:.2f} / {R[2][1]:.2f} |", "",
                "Ratios of medians, LSODA / each: " + ", ".join(f"{k} **{med['lsoda'] / med[k]:.2f}x**" for k in med if k != "lsoda")
                + f"; CVODES-VM / CVODES (compiled): {t['wall_cvodes_vm'] / med['cvodes']:.1f}x. Share of wall time inside "
                f"compiled code: LSODA {100 * t['share_compiled']['lsoda']:.0f}% (counts x the median cost of one bare call), "
                + ", ".join(f"{k} {100 * v:.0f}%" for k, v in t["share_compiled"].items() if k != "lsoda")
                + " (time inside the integrator calls and the outputs on the grid, median over the runs). "
                "The phase 2 peak and the phase 3 steady load are the same from every start and integrator. The phase 2 "
                "final load (mean of 1.9-2.0 s) is not: whether the balls have settled by 2.0 s (near 2 N) or not (near "
                "50 N) turns on differences far below the tolerance (1e-13 of x0 flipped it under IDAS and LSODA), and "
                "the phase 3 peak and the steps of both phases follow; each CVODES run here happened to stay on one "
                "outcome, at its own level. That is why the integrators are compared over the same starts.", ""]
    if "transient" in r:
        t = r["transient"]
        labels = {"lsoda": "LSODA, compiled", "cvodes": "CVODES via CasADi, compiled", "cvodes_vm": "CVODES via CasADi, CasADi VM",
                  "cvodes-direct": "CVODES from C (direct.py)", "idas-direct": "IDAS from C (direct.py), block-arrow"}
        labels = {k: v for k, v in labels.items() if k in t}
        out += ["## The 0.2 s blade-loss transient, whole process (15000 rpm, blade 3 lost at t = 0, with AB; `autobal simulate`)", "",
                "| integrator | whole process (s) | in-process integration (s) | f | Jacobian | peak (N) | final (N) |",
                "|---|---|---|---|---|---|---|"]
        for k, label in labels.items():
            v = t[k]
            out.append(f"| {label} | {_s(v['wall'])} | {_s(v['inside'])} | {v['n_rhs']} | {v['n_jac']} | {v['peak']:.2f} | {v['final']:.2f} |")
        vm = t["cvodes_vm"]["wall"]["median"]
        out += ["", "Ratios of medians, whole process, CVODES-VM / each: " + ", ".join(
                f"{k} **{vm / t[k]['wall']['median']:.1f}x**" for k in labels if k != "cvodes_vm")
                + f"; LSODA / CVODES: {t['lsoda']['wall']['median'] / t['cvodes']['wall']['median']:.2f}x. The direct "
                "integrators skip importing scipy.integrate (0.3 s); what remains of the whole process is Python's and "
                "numpy's start-up, the config and the model's load and equilibrium."
                + (f" 60x the CVODES-VM baseline (issue 16) would be {1e3 * vm / 60:.0f} ms whole-process, below this "
                   f"machine's `autobal --help` ({1e3 * r['startup']['help']['median']:.0f} ms, start-up section) and "
                   f"below the fastest integration alone ({1e3 * min(t[k]['inside']['median'] for k in labels):.0f} ms "
                   "in-process)." if "startup" in r else ""), ""]
    if "sweep" in r:
        s = r["sweep"]
        sr, cs = s["search serial"]["median"], s["continuation serial"]["median"]
        out += [f"## Sweep throughput ({s['points']} speeds, 5000-20000 rpm, one blade lost, with AB)", "",
                f"One branch (balanced: Newton + eigenvalues), serial: {_s(s['balanced_serial'])} s for {s['points']} speeds.", "",
                "Every fixed point (`--branch all`), two methods side by side: `--method search`, the complete search "
                "at every speed (the balanced state from the nonlinear clamped rotor, the pattern grids and the deflated "
                "multistart of docs/fixed_points.md, eigenvalues of each), and `--method continuation` (the default), the "
                f"complete search at {s['checked']} check speeds and every other speed read off the continued branches "
                "(docs/fixed_points.md, Section 7):", "",
                "| method | executor | wall (s) | points per second |", "|---|---|---|---|"]
        out += [f"| {k.split()[0]} | {'process pool (' + str(m['cores']) + ' workers)' if k.endswith('process') else 'serial'} "
                f"| {_s(s[k])} | {s['per_second ' + k]:.1f} |"
                for k in ("search serial", "search process", "continuation serial", "continuation process")]
        out += ["", f"Continuation / search, serial: **{sr / cs:.1f}x** faster; the pool's gain: search "
                f"{sr / s['search process']['median']:.2f}x, continuation {cs / s['continuation process']['median']:.2f}x "
                "(only the check speeds' searches run on the pool; the tracing is serial). "
                f"The same set: {'the same count at every speed' if s['same_counts'] else 'COUNTS DIFFER'} "
                f"({s['fixed_points']} fixed points), bearing loads within {s['max_load_difference']:.1e} N.", ""]
    if "fixed" in r:
        f = r["fixed"]
        out += ["## Every fixed point and branches (blade 3 lost, exact form)", "",
                "`--branch all` per speed (balanced state or family from the nonlinear clamped rotor, the pattern grids, "
                "the deflated multistart; eigenvalues of each):", "",
                "| balls | rpm | fixed points | wall (s) |", "|---|---|---|---|"]
        out += [f"| {a['balls']} | {a['rpm']:.0f} | {a['solutions']} | {_s(a['time'])} |" for a in f["all"]]
        b = f["branches"]
        out += ["", f"`branches --from 1000 --to 20000` (every fixed point at 5 speeds, then pseudo-arclength continuation "
                f"with stability at every point): **{_s(b['time'])} s**; {b['branches']} branches, {b['points']} points, "
                f"{b['folds']} folds, {b['hopf']} Hopf points.", ""]
    if "scale" in r:
        s = r["scale"]
        out += ["## Scale: 64 blades x 5 modes, exact form (one lost, 2 balls)", "",
                f"- degrees of freedom: {s['dof']}",
                f"- derive + generate + compile from nothing: **{s['build_s']:.1f} s** (generated sources {s['source_mb']:.1f} MB)",
                f"- one evaluation of f: **{s['f_s'] * 1e3:.3f} ms**; of df/dx: {s['jac_s'] * 1e3:.1f} ms",
                f"- 0.1 s simulated at 15000 rpm: {s['sim_s']:.1f} s wall ({s['n_rhs']} f, {s['n_jac']} df/dx)", "",
                "The generated C holds one copy of each component function (hub, blade, ball) whatever the blade "
                "count; the system is composed of calls at the CasADi MX level, so compile time does not grow with "
                "the number of blades.", ""]
    if "steps" in r:
        g = r["steps"]
        out += [f"## Cost of one integrator step against the blade count ({g['n_modes']} modes, one blade lost, 2 balls; "
                f"{g['t_end']:g} s at 15000 rpm from the balls kicked, rtol 1e-6)", "",
                "Steps and milliseconds per step of each integrator:", ""]
        names = {"lsoda": "LSODA", "cvodes": "CVODES via CasADi (dense LU)", "idas": "IDAS via CasADi (CSparse)",
                 "cvodes-direct": "CVODES from C (N x N dense LU)", "idas-direct": "IDAS from C (block-arrow)"}
        names = {k: v for k, v in names.items() if k in g["exponent"]}
        out += ["| blades | DOF | " + " | ".join(names.values()) + " |", "|---|---|" + "---|" * len(names)]
        for row in g["rows"]:
            cell = lambda k: f"{row[k]['steps']}, {row[k]['per_step'] * 1e3:.2f}"
            out.append(f"| {row['blades']} | {row['dof']} | " + " | ".join(cell(k) for k in names) + " |")
        e = g["exponent"]
        L = g["long"]
        other = [k for k in L if k not in ("lsoda", "t_end", "blades")][0]
        out += ["", "Seconds per step: LSODA wall / steps; CVODES and IDAS the time inside the integrator call / steps "
                "(building the CasADi integrator, about 0.1-0.7 s per phase, excluded). "
                "Fitted exponent of seconds per step against the blade count: " + ", ".join(
                    f"{names[k]} **{e[k]:.2f}**" for k in names) + f" (medians of {len(g['rows'][0]['lsoda'].get('per_step_samples', [0]))} alternated runs per point; the long run once). {L['blades']} blades, {L['t_end']:g} s simulated: "
                f"LSODA {L['lsoda']['wall']:.1f} s ({L['lsoda']['n_rhs']} f, {L['lsoda']['n_jac']} df/dx), {names.get(other, other)} "
                f"{L[other]['wall']:.1f} s ({L[other]['n_rhs']} f, {L[other]['n_jac']} Jacobians): ratio "
                f"{L['lsoda']['wall'] / L[other]['wall']:.2f}x.", ""]
    if "region2" in r:
        g = r["region2"]
        full = 24 * 24
        out += ["## Region II: periodic orbits and basins (blade 3 lost, c_b = 0.02)", "",
                f"- the stable orbit at {g['stable_rpm']:.1f} rpm (Hopf point {g['hopf_rpm']:.1f} rpm), from the Hopf "
                f"eigenvector with the speed unknown (ball 1 swing 3 deg, single shooting): **{_s(g['stable_orbit'])} s**; "
                f"T = {g['stable_period'] * 1e3:.3f} ms, trivial multiplier within {g['stable_trivial']:.1e} of 1. "
                "(Fixed-speed shooting from a settled run stalls here: the amplitude multiplier is 0.998, so the run "
                "settles over tens of seconds and the Newton matrix is nearly singular.)",
                f"- the unstable orbit at 7500 rpm ({g['orbit_7500_segments']} shooting segments, guess from the Hopf "
                f"branch): **{_s(g['orbit_7500'])} s**; T = {g['orbit_7500_period'] * 1e3:.3f} ms, largest multiplier "
                f"{g['orbit_7500_max_multiplier']:.1f}, trivial within {g['orbit_7500_trivial']:.1e}. At 7500 rpm no orbit "
                "attracts (the settled motion is chaotic), so no simulation settles onto it.",
                *([f"- the same orbit shot with CVODES's forward sensitivities in C (`shoot(method=\"direct\")`): "
                   f"**{_s(g['orbit_7500_direct'])} s** ({g['orbit_7500']['median'] / g['orbit_7500_direct']['median']:.2f}x "
                   f"against LSODA's augmented system); T = {g['orbit_7500_direct_period'] * 1e3:.3f} ms, largest multiplier "
                   f"{g['orbit_7500_direct_max_multiplier']:.1f}, trivial within {g['orbit_7500_direct_trivial']:.1e}. "
                   "The time includes a last run with the tangents in the error test, for the multipliers: without it "
                   "CVODES gave orbits next to the Hopf point a spurious multiplier pair of 130. Shooting keeps LSODA "
                   "by default (dynamics.SHOOTING_METHOD): CVODES's trivial multiplier is the less accurate "
                   "(docs/integrators.md)."]
                  if "orbit_7500_direct" in g else []),
                f"- basins at 7500 rpm, {g['basin_points']} of the 24 x 24 starts (3 s settle + 1 s window each): "
                f"serial {_s(g['basin_serial'])} s = **{g['basin_per_second_serial']:.2f} points/s**; process pool "
                f"{_s(g['basin_process'])} s = **{g['basin_per_second_process']:.2f} points/s** "
                f"({g['basin_serial']['median'] / g['basin_process']['median']:.2f}x); the full 24 x 24 map takes about "
                f"{full / g['basin_per_second_process'] / 60:.0f} min with the pool.", ""]
    if "design" in r:

        out += render_design(r["design"], _s)
    if "paper" in r:
        out += render_paper(r["paper"])
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="autobal-bench")
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    ap.add_argument("--only", nargs="*", help="sections: startup derive generate eval exactf table3 table3_integrators "
                    "transient sweep fixed scale steps region2 design paper; the "
                    "others are kept from the existing BENCHMARKS.json")
    ap.add_argument("--render-only", action="store_true", help="rewrite the .md from the existing .json")
    args = ap.parse_args(argv)
    if args.render_only:
        r = json.loads(Path(args.out).with_suffix(".json").read_text())
        from ...files import atomic_write

        atomic_write(Path(args.out), render(r) + "\n")
        return 0
    sections = args.only or ["startup", "derive", "generate", "eval", "exactf", "table3", "table3_integrators", "transient",
                             "sweep", "fixed", "scale", "steps", "region2", "design", "paper"]
    rep = 2 if args.quick else 3
    r = {"machine": machine()}
    previous = Path(args.out).with_suffix(".json")
    if args.only and previous.exists():  # a partial run updates its sections, keeps the rest
        kept = json.loads(previous.read_text())
        r.update({k: v for k, v in kept.items() if k not in args.only and k != "machine"})
        r["dates"] = kept.get("dates", {})
        r["rerun"] = sorted(set(kept.get("rerun", [])) | set(args.only))
    r.setdefault("dates", {})
    steps = {
        "startup": lambda: startup_times(),
        "derive": lambda: derivation_times(blades=(8, 16) if args.quick else (8, 16, 32, 64), repeats=1 if args.quick else 2),
        "generate": lambda: generation_times(rep),
        "eval": lambda: eval_costs(blades=(8,) if args.quick else (8, 32, 64)),
        "exactf": lambda: exact_cost(repeats=5 if args.quick else 9),
        "table3": lambda: table3(repeats=2 if args.quick else 5),
        "table3_integrators": lambda: table3_integrators(repeats=1 if args.quick else 2, members=2 if args.quick else 5),
        "transient": lambda: transient_whole_process(3 if args.quick else 5),
        "sweep": lambda: sweep_throughput(),
        "fixed": lambda: fixed_point_costs(rep),
        "scale": scale_64x5,
        "steps": lambda: step_costs(repeats=2 if args.quick else 3),
        "region2": lambda: region2_timings(2 if args.quick else 3),
        "design": lambda: design_timings(2 if args.quick else 3),
        "paper": paper_stages,
    }
    from ...files import atomic_write

    for name in sections:
        print(f"bench: {name} ...", file=sys.stderr)
        t = time.perf_counter()
        r[name] = steps[name]()
        r["dates"][name] = time.strftime("%Y-%m-%d")
        print(f"bench: {name} done in {time.perf_counter() - t:.0f} s", file=sys.stderr)
        # after every section, so that a failing section keeps the ones before it
        atomic_write(Path(args.out).with_suffix(".json"), json.dumps(r, indent=1, default=float) + "\n")
    text = render(r)
    atomic_write(Path(args.out), text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
