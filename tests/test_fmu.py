"""The FMU export (``autobal export-fmu``, ``runtime/engine/fmu.py``) checked by a real FMI importer, FMPy.

Every check on the exported FMU runs for FMI 2.0 and FMI 3.0 (the fixture ``exported``).

- ``fmpy.validation.validate_fmu`` finds no problem (the XML schema, names, units, model structure);
- modelDescription.xml states what the model is: states in ``model.coordinates`` order starting at
  the equilibrium, every parameter tunable with its unit and configured value, Omega an input at the
  speed, its rate an input at 0, the source key;
- FMPy's CVode integrates the FMU from a perturbed equilibrium (balls moved off their balanced
  angles) and the bearing load and ball angles agree with ``autobal simulate`` (LSODA on the same
  generated C through ctypes) at every output point, and again after c_b and c_d are changed
  through FMI (the same FMU file, not regenerated);
- FMPy rebuilds the binary from ``sources/`` (what an importer on another platform does);
- CasADi's FMU import (``casadi.DaeBuilder`` on the unzipped FMU) gives the runtime's right-hand side;
- the declared output dependencies cover the true ones;
- bad arguments get one line and exit 2, and a failed export leaves ``--out`` as it was.

Tolerances.  Both integrators run at relative tolerance 1e-12 with the same absolute-tolerance
scales (FMPy's CVode uses rtol x the FMU's state nominals, which are ``simulate.state_scale``, the
runtime's atol / rtol).  Agreement is asserted as |fmu - autobal| <= 1e-6 |autobal| + atol with
atol = 1e-8 N for the bearing load (peak about 20 N here) and 1e-9 rad for the ball angles.  Measured
on this machine: at most 5.4e-8 N (relative 5e-8) and 6e-12 rad; at rtol 1e-10 on both sides
3e-7 N and 6e-11 rad, still inside.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

import autobal  # noqa: E402
from autobal.runtime.engine import fmu, simulate as sim  # noqa: E402

AUTOBAL = str(Path(sys.executable).parent / "autobal")
RPM, T_END = 15000.0, 0.05
RTOL = 1e-12                      # both integrators
AGREE_RTOL = 1e-6
ATOL_LOAD, ATOL_ANGLE = 1e-8, 1e-9  # N, rad
#: The perturbation of the balls from their equilibrium angles, degrees.
KICK_DEG = (10.0, -5.0)
CONFIG = "[blades]\nmissing = [3]\n"  # the first phase of the paper's Table 3: blade 3 lost


def run(*args, cwd=None):
    return subprocess.run([AUTOBAL, *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def exported(request, tmp_path_factory):
    """(path of the FMU written by the command line, its --json summary, the config file), FMI 2.0 and 3.0."""
    d = tmp_path_factory.mktemp(f"fmu{request.param}")
    cfg = d / "x3.toml"
    cfg.write_text(CONFIG)
    out = d / "x3.fmu"
    r = run("export-fmu", "--config", str(cfg), "--rpm", f"{RPM:g}", "--fmi", str(request.param), "--out", str(out),
            "--json")
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout), cfg


@pytest.fixture(scope="module")
def rotor():
    return autobal.load({"blades": {"missing": [3]}})


def _variables(path):
    md = read_model_description(str(path))
    return md, {v.name: v for v in md.modelVariables}


def test_fmpy_validate_reports_no_problem(exported):
    path, summary, _ = exported
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    ident = summary["model_identifier"]
    fl = fmu.FLAVOURS[int(summary["fmi_version"][0])]
    expected = {"modelDescription.xml", f"binaries/{fl.platform}/{ident}.so", f"sources/{fl.wrapper_source}",
                "sources/autobal_model.c", "sources/autobal_model.h"}
    if fl.version == "3.0":
        expected.add("sources/buildDescription.xml")
    assert expected <= names


def test_model_description_states_the_model(exported, rotor):
    path, summary, _ = exported
    md, var = _variables(path)
    model = rotor.model
    n = model.n_dof
    assert md.fmiVersion == summary["fmi_version"] and md.modelExchange is not None and md.coSimulation is None
    # states and derivatives in the model's state order, starting at the equilibrium at RPM
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == model.coordinates + [f"{c}_d" for c in model.coordinates]
    x0, label = sim.initial_state(rotor.config, RPM)
    assert label == summary["equilibrium"] == "balanced"
    assert [float(var[s].start) for s in states] == [float(v) for v in x0]
    # every parameter tunable, with its unit and configured value; the speed and its rate as inputs
    p = rotor.parameters(RPM)
    units = {e["name"]: e["unit"] for e in model.table["parameters"]}
    for name, value in zip(model.parameter_names, p):
        v = var[name]
        if name == "Omega":
            assert (v.causality, v.variability) == ("input", "continuous")
            assert float(v.start) == RPM * 2 * math.pi / 60
        elif name == "Omega_dot":  # the speed's rate (issue 17): an input too, starting at 0
            assert (v.causality, v.variability) == ("input", "continuous")
            assert float(v.start) == 0.0 == float(value)
        else:
            assert (v.causality, v.variability) == ("parameter", "tunable"), name
            assert float(v.start) == float(value), name
        assert v.unit == units[name], name
    rate = var["Omega_dot"]
    assert (rate.causality, float(rate.start), rate.unit) == ("input", 0.0, "rad/s^2")
    if "Omega_dot" not in model.parameter_names:
        assert "no effect" in rate.description
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert any("bearing_load" in o for o in outputs)
    assert {"hub_v", "hub_w", "ball_angle_1", "ball_angle_2"} <= set(outputs)
    assert [o for o in outputs if o.startswith("tip_")] == [f"tip_{b}" for b in model.structure.present]
    # the source key of the generated C the FMU wraps
    key = model.report.source_key
    assert key in md.description and summary["source_key"] == key
    assert f'sourceKey="{key}"' in zipfile.ZipFile(path).read("modelDescription.xml").decode()


def _derivatives_and_outputs(path, unzipdir, var):
    """(derivatives, [bearing_load, tip_1]) of an FMPy instance at the start values."""
    from ctypes import c_double

    from fmpy.fmi2 import FMU2Model
    from fmpy.fmi3 import FMU3Model

    md = read_model_description(str(path))
    two = md.fmiVersion == "2.0"
    f = (FMU2Model if two else FMU3Model)(guid=md.guid, unzipDirectory=str(unzipdir),
                                          modelIdentifier=md.modelExchange.modelIdentifier, instanceName="t")
    f.instantiate()
    try:
        if two:
            f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        nx = md.numberOfContinuousStates
        dx = (c_double * nx)()
        (f.getDerivatives if two else f.getContinuousStateDerivatives)(dx, nx)
        vrs = [var["bearing_load"].valueReference, var["tip_1"].valueReference]
        y = f.getReal(vrs) if two else f.getFloat64(vrs)
        f.terminate()
        return np.array(dx), y
    finally:
        f.freeInstance()


def test_fmu_derivatives_are_the_compiled_rhs(exported, rotor, tmp_path):
    """At its start values the FMU's derivatives and outputs are the runtime's rhs and outputs of
    the same generated C (same compiler and flags up to symbol visibility)."""
    from fmpy import extract

    path, _, _ = exported
    md, var = _variables(path)
    unzipdir = extract(str(path), str(tmp_path / "x"))
    dx, y = _derivatives_and_outputs(path, unzipdir, var)
    x0, _ = sim.initial_state(rotor.config, RPM)
    p = rotor.parameters(RPM)
    np.testing.assert_allclose(dx, rotor.model.rhs(x0, p), rtol=1e-12, atol=1e-12 * np.abs(rotor.model.rhs(x0, p)).max())
    load, tips = rotor.model.outputs(x0, p)
    np.testing.assert_allclose(y, [float(np.ravel(load)[0]), float(np.ravel(tips)[0])], rtol=1e-12, atol=1e-15)


def _kicked(rotor):
    """(ball start angles in degrees, the perturbed start state): the equilibrium with the balls moved by KICK_DEG."""
    x0, _ = sim.initial_state(rotor.config, RPM)
    ib = [rotor.model.index("phi_b1"), rotor.model.index("phi_b2")]
    deg = [math.degrees(x0[i]) + k for i, k in zip(ib, KICK_DEG)]
    x = x0.copy()
    x[ib] = np.radians(deg)
    return deg, x, ib


def _fmpy_run(path, start_values):
    dt = sim.grid_step(RPM, 40)  # the output grid of autobal simulate (40 points per revolution)
    return simulate_fmu(str(path), fmi_type="ModelExchange", start_time=0.0, stop_time=T_END, solver="CVode",
                        relative_tolerance=RTOL,
                        output_interval=dt, start_values=start_values,
                        output=["bearing_load", "ball_angle_1", "ball_angle_2"])


def _assert_agree(t, load, angles, res):
    np.testing.assert_allclose(res["time"], t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["bearing_load"], load, rtol=AGREE_RTOL, atol=ATOL_LOAD)
    for k in range(2):
        np.testing.assert_allclose(np.unwrap(res[f"ball_angle_{k + 1}"]), np.unwrap(angles[:, k]),
                                   rtol=AGREE_RTOL, atol=ATOL_ANGLE)


def test_fmpy_cvode_agrees_with_autobal_simulate(exported, rotor, tmp_path):
    path, _, cfg = exported
    deg, x, ib = _kicked(rotor)
    r = run("simulate", "--config", str(cfg), "--rpm", f"{RPM:g}", "--t-end", f"{T_END:g}", "--rtol", f"{RTOL:g}",
            "--ball-angles", ",".join(repr(a) for a in deg), "--out", str(tmp_path / "sim"), "--json")
    assert r.returncode == 0, r.stderr
    ts = np.load(json.loads(r.stdout)["timeseries"])
    res = _fmpy_run(path, {"phi_b1": x[ib[0]], "phi_b2": x[ib[1]]})
    # the run is a transient, not a rest: the load rises from ~0 to tens of newtons, the balls move
    assert ts["bearing_load"].max() > 5.0 and np.ptp(ts["phi_b1"]) > 0.1
    _assert_agree(ts["t"], ts["bearing_load"], np.column_stack([ts["phi_b1"], ts["phi_b2"]]), res)


def test_agreement_after_changing_c_b_and_c_d_through_fmi(exported, rotor):
    """The same FMU file with c_b and c_d set through FMI (fmi2SetReal): no regeneration."""
    path, _, _ = exported
    changed = rotor.config.replace(autobalancer__damping=0.05, blades__drag=0.1)
    p = changed.parameters(RPM, changed.structure.present)
    names = rotor.model.parameter_names
    c_b, c_d = float(p[names.index("c_b")]), float(p[names.index("c_d")])
    assert (c_b, c_d) != tuple(float(v) for v in rotor.parameters(RPM)[[names.index("c_b"), names.index("c_d")]])
    _, x, ib = _kicked(rotor)
    res = _fmpy_run(path, {"phi_b1": x[ib[0]], "phi_b2": x[ib[1]], "c_b": c_b, "c_d": c_d})
    ph = sim.run(changed, RPM, x, T_END, [], rtol=RTOL)[0]  # the Python API from the same state
    _assert_agree(ph.t, np.ravel(ph.bearing_load), ph.ball_angles(), res)
    # and the change acted: the unchanged parameters give a run that differs by newtons (1e5 x the tolerance)
    base = _fmpy_run(path, {"phi_b1": x[ib[0]], "phi_b2": x[ib[1]]})
    assert np.max(np.abs(base["bearing_load"] - res["bearing_load"])) > 1.0


def test_fmpy_rebuilds_the_binary_from_sources(exported, rotor, tmp_path):
    """What an importer on another platform does: FMPy's own build (CMake over the SourceFiles of
    modelDescription.xml) from sources/ alone gives the same derivatives."""
    from fmpy import extract
    from fmpy.build import build_platform_binary

    if subprocess.run(["cmake", "--version"], capture_output=True).returncode != 0:
        pytest.skip("cmake is not available")
    path, _, _ = exported
    md, var = _variables(path)
    unzipdir = Path(extract(str(path), str(tmp_path / "x")))
    for so in (unzipdir / "binaries").rglob("*.so"):
        so.unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(str(unzipdir.resolve()), build_dir=str(tmp_path / "build"))
    dx, _ = _derivatives_and_outputs(path, unzipdir, var)
    x0, _ = sim.initial_state(rotor.config, RPM)
    ref = rotor.model.rhs(x0, rotor.parameters(RPM))
    np.testing.assert_allclose(dx, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_export_builds_a_structure_not_built_yet(tmp_path):
    """A structure outside the committed ones is derived and compiled first, then exported."""
    cfg = tmp_path / "small.toml"
    cfg.write_text("[blades]\ncount = 3\nmodes = 1\n")
    out = tmp_path / "small.fmu"
    r = run("export-fmu", "--config", str(cfg), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["structure"] == "b3m1-k2-exact"
    assert validate_fmu(str(out)) == []
    md = read_model_description(str(out))
    assert md.numberOfContinuousStates == 2 * (3 + 3 * 1 + 2)


@pytest.mark.parametrize("args, message", [
    (["--out", "{d}/model.zip"], "--out must name a file ending in .fmu"),
    (["--out", "{d}/missing/model.fmu"], "does not exist"),
    (["--out", "{d}/adir.fmu"], "is a directory"),
    (["--out", "{d}/m.fmu", "--fmi", "4"], "--fmi must be one of"),
    (["--out", "{d}/m.fmu", "--fmi", "1"], "--fmi 1"),
    (["--out", "{d}/m.fmu", "--fmi", "two"], "--fmi must be one of"),
    (["--out", "{d}/m.fmu", "--rpm", "-1"], "--rpm"),
])
def test_bad_arguments_one_line_exit_2_nothing_written(tmp_path, args, message):
    (tmp_path / "adir.fmu").mkdir()
    before = sorted(os.listdir(tmp_path))
    r = run("export-fmu", *[a.format(d=tmp_path) for a in args])
    assert r.returncode == 2
    assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1 and message in r.stderr, r.stderr
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.parametrize("stage", ["compile", "zip"])
def test_a_failed_export_leaves_out_as_it_was(tmp_path, monkeypatch, rotor, stage):
    out = tmp_path / "m.fmu"
    out.write_bytes(b"an older FMU")
    if stage == "compile":
        def broken(*args, **kwargs):
            raise fmu.FmuBuildError("compiler failed (test)")
        monkeypatch.setattr(fmu, "_compile", broken)
    else:
        real = zipfile.ZipFile.writestr
        calls = []

        def failing(self, *a, **k):  # the disk fills after the first entry
            calls.append(1)
            if len(calls) > 1:
                raise OSError(28, "No space left on device")
            return real(self, *a, **k)
        monkeypatch.setattr(zipfile.ZipFile, "writestr", failing)
    with pytest.raises((fmu.FmuBuildError, OSError)):
        fmu.export(rotor.config, RPM, out)
    assert out.read_bytes() == b"an older FMU"
    assert os.listdir(tmp_path) == ["m.fmu"]


@pytest.mark.parametrize("unit, base", [
    ("N/m", (("kg", 1), ("s", -2))), ("N m^2", (("kg", 1), ("m", 3), ("s", -2))),
    ("rad/s^2", (("s", -2), ("rad", 1))), ("kg/m^2", (("kg", 1), ("m", -2))), ("N m s", (("kg", 1), ("m", 2), ("s", -1))),
])
def test_base_units(unit, base):
    assert fmu.base_unit(unit) == base


def test_units_of_rates():
    assert fmu._per_time("m") == "m/s" and fmu._per_time("m/s") == "m/s^2" and fmu._per_time("rad/s") == "rad/s^2"


def test_casadi_imports_the_fmu(exported, rotor, tmp_path, rng):
    """A second importer: CasADi's DaeBuilder reads the unzipped FMU (Model Exchange) and
    calls its binary; its ODE right-hand side is the runtime's rhs, also with c_b and c_d changed."""
    import casadi as ca
    from fmpy import extract

    path, _, _ = exported
    unzipdir = extract(str(path), str(tmp_path / "x"))
    dae = ca.DaeBuilder("x3", str(unzipdir))  # FMI 2.0 and 3.0 alike
    model = rotor.model
    assert list(dae.x()) == model.coordinates + [f"{c}_d" for c in model.coordinates]
    assert list(dae.u()) == ["Omega", "Omega_dot"]
    f = dae.create("f", ["x", "u", "p"], ["ode", "y"])
    x0, _ = sim.initial_state(rotor.config, RPM)
    x = x0 + 1e-3 * rng.standard_normal(x0.size) * sim.state_scale(model.coordinates)  # off equilibrium, rates too
    names = model.parameter_names
    for changes in ({}, {"autobalancer__damping": 0.05, "blades__drag": 0.1}):
        cfg = rotor.config.replace(**changes) if changes else rotor.config
        p = cfg.parameters(RPM, cfg.structure.present)
        res = f(x=x, u=[p[names.index("Omega")], 0.0], p=[p[names.index(n)] for n in dae.p()])
        ref = model.rhs(x, p)
        np.testing.assert_allclose(res["ode"].full().ravel(), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        assert float(res["y"].full().ravel()[list(dae.y()).index("bearing_load")]) == pytest.approx(
            float(np.ravel(model.outputs(x, p)[0])[0]), rel=1e-12)


def test_declared_dependencies_cover_the_true_ones(exported, rotor):
    """Each output's declared dependencies (ModelStructure) include every state it really depends on:
    perturbing any other state leaves the output unchanged (the runtime's compiled outputs)."""
    path, _, _ = exported
    md, var = _variables(path)
    model = rotor.model
    states = model.coordinates + [f"{c}_d" for c in model.coordinates]
    x0, _ = sim.initial_state(rotor.config, RPM)
    p = rotor.parameters(RPM)
    y0 = np.concatenate([np.ravel(v) for v in model.outputs(x0, p)])
    scale = sim.state_scale(model.coordinates)
    changed = {}
    for j in range(len(x0)):
        x = x0.copy()
        x[j] += 0.1 * scale[j]
        y = np.concatenate([np.ravel(v) for v in model.outputs(x, p)])
        changed[states[j]] = np.flatnonzero(np.abs(y - y0) > 1e-12 * (1 + np.abs(y0)))
    # the runtime's outputs are (bearing_load, tips...); their FMI names
    names = ["bearing_load"] + [f"tip_{b}" for b in model.structure.present]
    declared = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    for k, name in enumerate(names):
        true = {s for s, idx in changed.items() if k in idx}
        assert true and true <= declared[name], (name, true - declared[name])
    for k in (1, 2):
        assert declared[f"ball_angle_{k}"] == {f"phi_b{k}"}
    assert declared["hub_v"] == {"v_h"} and declared["hub_w"] == {"w_h"}


@pytest.mark.slow
def test_fmi2_and_fmi3_give_the_same_run(tmp_path, rotor):
    """The two versions wrap the same core: FMPy's CVode gives the same series for both."""
    runs = []
    for v in (2, 3):
        out = tmp_path / f"m{v}.fmu"
        fmu.export(rotor.config, RPM, out, v)
        runs.append(_fmpy_run(out, {"phi_b1": 2.0}))
    for name in ("bearing_load", "ball_angle_1", "ball_angle_2"):
        np.testing.assert_array_equal(runs[0][name], runs[1][name])


@pytest.mark.parametrize("version", [2, 3])
def test_co_simulation_integrates_itself(version, rotor, tmp_path):
    """``--co-simulation``: FMPy drives the FMU's own Dormand-Prince 5(4) (at tolerance 1e-10, which FMPy
    passes to the FMU) and the bearing load and ball angles agree with ``autobal simulate``'s LSODA
    within the bounds of the Model Exchange test.  Measured: 8.3e-8 N (8 % of the bound), 8.6e-12 rad."""
    cfg = tmp_path / "x3.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "cs.fmu"
    r = run("export-fmu", "--config", str(cfg), "--fmi", str(version), "--co-simulation", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert validate_fmu(str(out)) == []
    md = read_model_description(str(out))
    assert md.coSimulation is not None and md.modelExchange is not None
    _, x, ib = _kicked(rotor)
    res = simulate_fmu(str(out), fmi_type="CoSimulation", stop_time=T_END, relative_tolerance=1e-10,
                       output_interval=sim.grid_step(RPM, 40), start_values={"phi_b1": x[ib[0]], "phi_b2": x[ib[1]]},
                       output=["bearing_load", "ball_angle_1", "ball_angle_2"])
    ph = sim.run(rotor.config, RPM, x, T_END, [], rtol=RTOL)[0]
    _assert_agree(ph.t, np.ravel(ph.bearing_load), ph.ball_angles(), res)


def test_model_exchange_only_by_default(exported):
    path, summary, _ = exported
    assert read_model_description(str(path)).coSimulation is None and summary["kind"] == "ModelExchange"
