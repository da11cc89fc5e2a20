"""Scenarios (docs/model.md section 10): the registry, overrides, validation and the dataset they produce."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

import flexarm
from flexarm import effects, paths, scenarios, simulate
from flexarm.accelerometer import Mounting
from flexarm.errors import ScenarioError
from flexarm.parameters import ControllerParameters, RobotParameters
from flexarm.scenarios import Scenario, registered, scenario

NAMES = [spec.name for spec in registered()]

#: docs/model.md section 10: the recorded signals and their second dimension.
SIGNALS = {
    "P_ref": "axis", "P": "axis",
    "qa_ref": "joint", "qa": "joint", "qa_dot": "joint", "qa_ddot": "joint",
    "qm_ref": "joint", "qm": "joint", "qm_meas": "joint",
    "tau_ffw": "joint", "tau_m": "joint", "u_m": "joint",
    "acc": "sensor_axis", "acc_meas": "sensor_axis",
    # ground truth of the disturbances
    "F_tcp": "axis", "qm_noise": "joint", "qm_resolver": "joint", "tau_ripple": "joint", "tau_chirp": "joint",
    "acc_mount": "sensor_axis", "acc_offset": "sensor_axis", "acc_noise": "sensor_axis",
}
LABELS = {"axis": ["x", "z"], "joint": ["1", "2"], "sensor_axis": ["xs", "zs"]}


@pytest.fixture(scope="module")
def runs() -> dict[str, xr.Dataset]:
    return {name: simulate(scenario(name, "A", seed=3)) for name in NAMES}


def test_registry_contents():
    assert NAMES == ["sim1", "sim2", "sim3", "sim4", "sim5", "ideal"]
    for spec in registered():
        assert spec.version >= 1 and spec.id == f"{spec.name}-v{spec.version}"
        assert spec.description
        assert scenarios.REGISTRY[spec.id] is spec


def test_registry_settings():
    """The table of docs/model.md section 10."""
    sc = {name: scenario(name, "A") for name in NAMES}
    for name in ("sim1", "sim2", "sim3", "sim4"):
        s = sc[name]
        assert s.torque_ripple == effects.TorqueRipple()
        assert s.resolver_ripple == effects.ResolverRipple()
        assert s.noise == effects.MeasurementNoise()
        assert s.motor_chirp is None and s.tcp_force is None
        assert s.complexity == flexarm.ModelComplexity()
        assert s.robot == RobotParameters.nominal()
        assert s.controller == ControllerParameters.nominal()
    assert sc["sim1"].mounting is None and sc["sim1"].drift == (0.0, 0.0)
    assert sc["sim1"].model_error is None
    calib = Mounting(r=(0.004, -0.005), dphi=math.radians(2.0))
    for name, drift in (("sim2", 0.1), ("sim3", 0.1), ("sim4", 0.2)):
        assert sc[name].mounting == calib
        assert sc[name].drift == (drift, drift)
    assert sc["sim2"].model_error == effects.ModelError(k_low=0.2, k_high=0.2, f_d=0.5, f_c=0.5)
    assert sc["sim3"].model_error is None and sc["sim4"].model_error is None
    ffw = sc["sim2"].ffw_robot
    nominal = RobotParameters.nominal()
    for field, factor in (("k_low", 1.2), ("k_high", 1.2), ("f_d", 1.5), ("f_c", 1.5), ("d", 1.0), ("m", 1.0)):
        np.testing.assert_allclose(getattr(ffw, field), np.multiply(getattr(nominal, field), factor))
    assert sc["sim2"].robot == nominal  # the robot keeps the nominal values
    ideal = sc["ideal"]
    for field in ("torque_ripple", "resolver_ripple", "noise", "motor_chirp", "tcp_force",
                  "model_error", "mounting"):
        assert getattr(ideal, field) is None, field
    assert ideal.drift == (0.0, 0.0)
    assert ideal.complexity == flexarm.ModelComplexity(gravity=True, friction=True, nonlinear_spring=True)


@pytest.mark.parametrize("name", NAMES)
def test_dataset_interface(name, runs):
    ds = runs[name]
    assert set(ds.data_vars) == set(SIGNALS)
    assert set(ds.dims) == {"t", "axis", "joint", "sensor_axis"}
    n = ds.sizes["t"]
    assert n == 3301
    np.testing.assert_allclose(ds["t"].values, np.arange(n) * 1e-3, rtol=0, atol=1e-12)
    assert ds["t"].values[0] == 0.0
    for dim, labels in LABELS.items():
        assert list(ds[dim].values) == labels
        assert all(isinstance(v, str) for v in ds[dim].values)
    for var, dim in SIGNALS.items():
        assert ds[var].dims == ("t", dim), var
        assert ds[var].dtype == np.float64
        assert np.all(np.isfinite(ds[var].values)), var
        assert ds[var].attrs.get("units"), var
    assert ds.attrs["scenario"] == name
    assert ds.attrs["path"] == "A"
    assert ds.attrs["seed"] == 3
    assert ds.attrs["ts"] == 1e-3
    assert ds.attrs["flexarm_version"] == flexarm.__version__
    # the run follows its path (within a couple of mm even with model errors)
    assert float(np.abs(ds["P"] - ds["P_ref"]).max()) < 3e-3


def test_scenario_on_path_object():
    p = paths.cartesian_path([(1.3, 0.8), (1.35, 0.85)], [0.2], hold=(0.05, 0.05), name="mine")
    sc = scenario("sim1", p)
    assert sc.path is p and sc.name == "sim1"
    ds = simulate(sc)
    assert ds.attrs["path"] == "mine" and ds.sizes["t"] == 301


def test_unknown_scenario():
    with pytest.raises(ScenarioError, match="unknown scenario 'sim9'.*sim1, sim2, sim3, sim4, sim5, ideal"):
        scenario("sim9", "A")
    with pytest.raises(ScenarioError):
        scenario("sim1-v99", "A")
    with pytest.raises(ScenarioError):
        scenario(None, "A")  # type: ignore[arg-type]


def test_unknown_override():
    with pytest.raises(ScenarioError, match="unknown scenario option.*noize"):
        scenario("sim1", "A", noize=None)
    # name, path and version come from the registry
    with pytest.raises(ScenarioError, match="version"):
        scenario("sim1", "A", version=2)


@pytest.mark.parametrize("seed", [-1, True, False, 1.0, 2.5, "3", None])
def test_bad_seed(seed):
    with pytest.raises(ScenarioError, match="seed"):
        scenario("sim1", "A", seed=seed)


def test_seed_accepts_numpy_integers():
    assert scenario("sim1", "A", seed=np.int64(4)).seed == 4
    assert type(scenario("sim1", "A", seed=np.int64(4)).seed) is int


@pytest.mark.parametrize(
    "overrides",
    [
        dict(noise="loud"),
        dict(robot=ControllerParameters.nominal()),
        dict(tcp_force=200.0),
        dict(drift=(0.1,)),
        dict(drift=(0.1, float("nan"))),
        dict(drift="ab"),
        dict(limits=None),
        dict(mounting=(0.1, 0.2)),
    ],
)
def test_bad_override_types(overrides):
    with pytest.raises(ScenarioError):
        scenario("sim1", "A", **overrides)


def test_override_ts(runs):
    sc = scenario("sim1", "A", ts=2e-3)
    assert sc.ts == 2e-3 and sc.controller.Kp == ControllerParameters.nominal().Kp
    ds = simulate(sc)
    assert ds.sizes["t"] == 1651 and ds.attrs["ts"] == 2e-3
    np.testing.assert_allclose(ds["t"].values[-1], 3.3)
    # still tracks
    assert float(np.abs(ds["P"] - ds["P_ref"]).max()) < 1e-3
    # ts together with a controller: the controller's gains, the given ts
    gains = ControllerParameters.nominal().replace(Kp=(12.0, 6.0))
    sc2 = scenario("sim1", "A", controller=gains, ts=5e-4)
    assert sc2.controller == gains.replace(ts=5e-4)


def test_override_noise_none():
    ds = simulate(scenario("sim1", "A", noise=None))
    qm = ds["qm"].values
    np.testing.assert_allclose(ds["qm_meas"].values - qm, effects.ResolverRipple().error(qm), rtol=0, atol=1e-13)
    np.testing.assert_array_equal(ds["acc_meas"].values, ds["acc"].values)
    # and without resolver ripple the measurement is the true angle
    ds = simulate(scenario("sim1", "A", noise=None, resolver_ripple=None))
    np.testing.assert_array_equal(ds["qm_meas"].values, ds["qm"].values)


def test_override_tcp_force(runs):
    ds = simulate(scenario("sim1", "A", seed=3, tcp_force=effects.TcpForce()))
    base = runs["sim1"]
    assert not np.array_equal(ds["P"].values, base["P"].values)
    before = ds["t"].values < 1.0
    np.testing.assert_array_equal(ds["P"].values[before], base["P"].values[before])


def test_override_robot_and_complexity():
    stiff = RobotParameters.nominal().replace(k_low=(6e5, 3e5), k_high=(2e6, 9e5))
    sc = scenario("ideal", "A", robot=stiff)
    assert sc.robot == stiff and sc.ffw_robot == stiff
    ds = simulate(sc)
    base = simulate(scenario("ideal", "A"))
    assert not np.array_equal(ds["qm_ref"].values, base["qm_ref"].values)
    # a linear spring changes both robot and feed-forward
    lin = simulate(scenario("ideal", "A", complexity=flexarm.ModelComplexity(nonlinear_spring=False)))
    assert not np.array_equal(lin["qm_ref"].values, base["qm_ref"].values)
    assert float(np.abs(lin["P"] - lin["P_ref"]).max()) < 2e-4


def test_replace():
    sc = scenario("sim1", "A")
    sc2 = sc.replace(seed=5, noise=None)
    assert sc2.seed == 5 and sc2.noise is None and sc.seed == 0 and sc.noise is not None
    assert sc2.name == "sim1" and sc2.path is sc.path
    with pytest.raises(ScenarioError):
        sc.replace(bogus=1)


def test_pinned_version(runs):
    pinned = scenario("sim1-v1", "A", seed=3)
    assert pinned.name == "sim1" and pinned.version == 1
    ds = simulate(pinned)
    assert ds.identical(runs["sim1"])
    assert ds.attrs["scenario_version"] == 1


def test_summary_is_plain_data():
    import json

    s = scenario("sim2", "B", seed=7).summary()
    text = json.dumps(s)
    assert json.loads(text)["seed"] == 7
    assert s["path"] == "B" and s["name"] == "sim2"
    assert s["model_error"]["k_low"] == 0.2


def test_settings_json_is_kept_per_scenario():
    """The settings attribute is computed once per scenario, and a changed copy has its own."""
    import dataclasses
    import json
    import pickle

    sc = scenario("sim2", "B", seed=7)
    assert json.loads(sc.settings_json) == sc.summary()
    assert sc.settings_json is sc.settings_json
    for other in (sc.replace(seed=8, drift=(0.3, 0.1)), dataclasses.replace(sc, seed=8, drift=(0.3, 0.1))):
        settings = json.loads(other.settings_json)
        assert settings["seed"] == 8 and settings["drift"] == [0.3, 0.1] and settings == other.summary()
    assert json.loads(sc.settings_json)["seed"] == 7
    copy = pickle.loads(pickle.dumps(sc))
    assert copy == sc and copy.settings_json == sc.settings_json
    on_a = dataclasses.replace(sc, path=paths.predefined("A"))
    assert simulate(on_a).attrs["settings"] == json.dumps(on_a.summary(), sort_keys=True)
    assert json.loads(simulate(on_a).attrs["settings"])["path"] == "A"


def test_scenario_requires_path_object():
    with pytest.raises(ScenarioError, match="path"):
        Scenario("custom", "A")  # type: ignore[arg-type]


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("make, error, match", [
    (lambda: effects.TorqueRipple(A_t=("1", 0.0, 0.0)), flexarm.errors.ParameterError, r"TorqueRipple.A_t = '1': must be a number"),
    (lambda: effects.TcpForce(A_F=True), flexarm.errors.ParameterError, "TcpForce.A_F = True: must be a number"),
    (lambda: effects.MotorChirp(f0=1j), flexarm.errors.ParameterError, "MotorChirp.f0 = 1j: must be a number"),
    (lambda: Mounting(r=("0.1", 0.0)), flexarm.errors.ParameterError, r"Mounting.r\[x\] = '0.1': must be a number"),
    (lambda: Mounting(dphi=None), flexarm.errors.ParameterError, "Mounting.dphi = None: must be a number"),
    (lambda: RobotParameters.nominal().replace(m=(10**400, 1.0)), flexarm.errors.ParameterError,
     r"RobotParameters.m\[joint 1\] = 1000.*: must be a number within a float's range"),
    (lambda: paths.PathLimits(max_speed=True), flexarm.errors.PathError, "PathLimits.max_speed = True"),
    (lambda: paths.PathLimits(max_speed=10**400), flexarm.errors.PathError, "PathLimits.max_speed = 1000"),
    (lambda: paths.cartesian_path([(1.3, 0.8), ("1.4", 0.9)], [0.5]), flexarm.errors.PathError, "pair of numbers"),
    (lambda: paths.cartesian_path([(1.3, 0.8), (1.4, 0.9)], ["0.5"]), flexarm.errors.PathError, "durations must be a list of numbers"),
    (lambda: paths.cartesian_path([(1.3, 0.8), (1.4, 0.9)], [0.5], hold=(True, 0.1)), flexarm.errors.PathError, "hold must be a pair"),
    (lambda: scenarios.scenario("sim1", "A", drift=("0.1", 0.0)), ScenarioError, "drift = \\('0.1', 0.0\\): must be a pair of finite numbers"),
])
def test_numbers_are_real_numbers_not_strings_or_booleans(make, error, match):
    """Every numeric setting takes real numbers only: a string, a boolean or a complex number is refused in one
    line, never converted (float("0.5") and float(True) did it); integers too large for a float too."""
    with pytest.raises(error, match=match) as info:
        make()
    assert "\n" not in str(info.value)
