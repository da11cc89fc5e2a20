"""The scenario file (docs/formats.md): every setting of a run in one TOML file, read back exactly."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import cli, effects, paths, scenario, scenario_from_dataset, scenario_from_toml, simulate
from flexarm.accelerometer import Mounting
from flexarm.errors import FlexarmError, InputFileError, ParameterError, PathError, ScenarioError
from flexarm.scenariofile import field_docs, scenario_data
from flexarm.scenarios import _FIELD_TYPES, _OPTIONAL, Scenario, registered

NAMES = [spec.name for spec in registered()]


def rest_to_rest_csv(tmp_path, name="w.csv"):
    u = np.linspace(0.0, 1.0, 21)
    s = paths.time_law(u, 1.0)[0]
    f = tmp_path / name
    f.write_text("t,x,z\n" + "".join(f"{0.2 + a!r},{1.25 + 0.2 * b!r},{0.7 + 0.1 * b!r}\n"
                                     for a, b in zip(u.tolist(), s.tolist())))
    return f


def test_every_field_is_in_the_file_and_documented():
    """Generic over the dataclasses: a new field of Scenario or of a settings class is written,
    and must have a description (with its unit) in its class's docstring or metadata."""
    sc = scenario("sim2", "A")
    data = tomllib.loads(sc.to_toml())
    scenario_docs = field_docs(Scenario)
    for f in dataclasses.fields(Scenario):
        assert f.name in data, f.name
        assert scenario_docs[f.name], f"Scenario.{f.name} has no entry in the Attributes of Scenario's docstring"
    for name, cls in _FIELD_TYPES.items():
        docs = field_docs(cls)
        keys = [g.name for g in dataclasses.fields(cls)]
        assert list(data[name]) == (["on"] if name in _OPTIONAL else []) + keys, name
        for key in keys:
            assert docs[key], f"{cls.__name__}.{key} has no description in its class's docstring"
            assert "[" in docs[key] or cls is flexarm.ModelComplexity, f"{cls.__name__}.{key}: no [unit]"


def test_field_docs_read_numpydoc_attributes():
    @dataclasses.dataclass
    class Doc:
        """Summary.

        Attributes
        ----------
        a, b : float
            Shared ``text`` [m],
            on two lines.
        c : int
            Own [-].

        Notes
        -----
        d : not an attribute
        """

        a: float
        b: float
        c: int
        d: int

    assert field_docs(Doc) == {"a": "Shared text [m], on two lines.", "b": "Shared text [m], on two lines.",
                               "c": "Own [-].", "d": ""}


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_of_every_registered_scenario(name, tmp_path):
    for path in ("A", "d", rest_to_rest_csv(tmp_path), paths.csv_path(rest_to_rest_csv(tmp_path), elbow="down"),
                 paths.cartesian_path([(1.3, 0.8), (1.35, 0.85)], [0.2], hold=(0.05, 0.1), name="mine"),
                 paths.joint_path([(0.1, 0.2), (0.15, 0.1)], [0.4])):
        sc = scenario(name, str(path) if isinstance(path, type(tmp_path)) else path, seed=11)
        again = scenario_from_toml(sc.to_toml())
        assert again == sc
        assert scenario_data(again) == scenario_data(sc)  # the same numbers, the same path spec
        assert again.path.spec == sc.path.spec


def test_the_file_on_disk_and_a_relative_csv_path(tmp_path, monkeypatch):
    rest_to_rest_csv(tmp_path, "mine.csv")
    f = tmp_path / "s.toml"
    f.write_text('name = "sim1"\npath = "mine.csv"\n')
    monkeypatch.chdir("/")
    sc = scenario_from_toml(f)  # the CSV file next to the scenario file, not in the current directory
    assert sc.path.spec == str(tmp_path / "mine.csv") and sc == scenario("sim1", str(tmp_path / "mine.csv"))
    assert scenario_from_toml(str(f)) == sc  # a str ending in .toml is a file name
    # a path given when loading replaces the file's and is taken as given
    assert scenario_from_toml(f, path="B").path == paths.predefined("B")


def test_floats_keep_every_digit():
    sc = scenario("sim1", "A", seed=2**40 + 3, drift=(0.1 + 0.2, 1 / 3),
                  tcp_force=effects.TcpForce(A_F=math.pi * 1e-7, angle_F=-math.e, t_on=1e-17, t_off=1.0 + 2**-52),
                  model_error=effects.ModelError(k_low=(1e-300, -0.5 - 2**-40), m=2.0 / 3.0),
                  mounting=Mounting(r=(5e-324, -1e22), dphi=-0.0))
    again = scenario_from_toml(sc.to_toml())
    assert again == sc
    assert again.drift == (0.30000000000000004, 0.3333333333333333)
    assert again.model_error.k_low == (1e-300, -0.5 - 2**-40) and again.mounting.r == (5e-324, -1e22)
    assert math.copysign(1.0, again.mounting.dphi) == -1.0


def finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def scenarios(draw):
    """Scenarios with every kind of setting varied: effects on and off, pairs and numbers."""
    opt = lambda s: draw(st.one_of(st.none(), s))  # noqa: E731
    pair = lambda lo, hi: (draw(finite(lo, hi)), draw(finite(lo, hi)))  # noqa: E731
    t_on = draw(finite(0.0, 2.0))
    return scenario(
        draw(st.sampled_from(NAMES)), draw(st.sampled_from(paths.PREDEFINED)), seed=draw(st.integers(0, 2**63 - 1)),
        complexity=flexarm.ModelComplexity(*(draw(st.booleans()) for _ in range(3))),
        torque_ripple=opt(st.builds(effects.TorqueRipple, A_c=finite(-1, 1), A_t=st.tuples(*[finite(-1, 1)] * 3))),
        resolver_ripple=opt(st.builds(effects.ResolverRipple, A_r1=finite(0, 1e-3), phi_r2=finite(-4, 4))),
        noise=opt(st.builds(effects.MeasurementNoise, sigma_qm=finite(0, 1e-3), sigma_acc=finite(0, 1))),
        motor_chirp=opt(st.builds(effects.MotorChirp, A_md=st.tuples(finite(-2, 2), finite(-2, 2)), f1=finite(0, 100))),
        tcp_force=opt(st.just(effects.TcpForce(A_F=draw(finite(0, 500)), t_on=t_on, t_off=t_on + draw(finite(0, 1))))),
        model_error=opt(st.just(effects.ModelError(
            k_low=draw(st.one_of(finite(-0.9, 0.9), st.tuples(finite(-0.9, 0.9), finite(-0.9, 0.9)))),
            m=pair(-0.5, 0.5), f_c=draw(finite(-0.9, 5.0))))),
        mounting=opt(st.builds(Mounting, r=st.tuples(finite(-0.1, 0.1), finite(-0.1, 0.1)), dphi=finite(-1, 1))),
        drift=pair(-1.0, 1.0),
        limits=paths.PathLimits(max_speed=draw(finite(0.1, 10)), waypoint_tolerance=draw(finite(1e-6, 1.0))),
        robot=flexarm.RobotParameters.nominal().replace(k_low=pair(1e4, 3e5), d=pair(0.0, 2e3)),
        controller=flexarm.ControllerParameters.nominal().replace(ts=draw(finite(1e-4, 5e-3)), Kp=pair(0, 20)),
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=scenarios())
def test_round_trip_of_any_scenario(sc):
    text = sc.to_toml()
    assert scenario_from_toml(text) == sc
    assert scenario_from_toml(text).to_toml() == text


def other_than(value):
    """A valid value unlike ``value`` in every part: a flag flipped, an integer + 1, a number
    scaled by 0.9 (0 becomes 0.01), every element of a tuple and every field of a dataclass so."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return 0.9 * value if value else 0.01
    if isinstance(value, tuple):
        return tuple(other_than(v) for v in value)
    if dataclasses.is_dataclass(value):
        return dataclasses.replace(value, **{f.name: other_than(getattr(value, f.name))
                                             for f in dataclasses.fields(value)})
    raise TypeError(f"no other value known for {value!r}: teach other_than its type")


def scenario_defaults() -> dict[str, object]:
    """Each Scenario field with a default: that default (an effect that is off: its class's defaults)."""
    out = {}
    for f in dataclasses.fields(Scenario):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
        if out.get(f.name, 0) is None:
            out[f.name] = _FIELD_TYPES[f.name]()
    return out


def test_round_trip_of_a_scenario_unlike_the_defaults_in_every_field():
    """Every field of Scenario, and of each of its settings classes, away from its default by
    construction (a new field is covered without a change here): the file must carry each."""
    defaults = scenario_defaults()
    assert set(defaults) == {f.name for f in dataclasses.fields(Scenario)} - {"name", "path"}
    assert {"tcp_accuracy", "drift_walk"} <= set(defaults)
    sc = Scenario("custom", paths.predefined("C"), **{name: other_than(v) for name, v in defaults.items()})
    for name, default in defaults.items():
        value = getattr(sc, name)
        if dataclasses.is_dataclass(default):
            for f in dataclasses.fields(default):
                assert getattr(value, f.name) != getattr(default, f.name), (name, f.name)
        else:
            assert value != default, name
    again = scenario_from_toml(sc.to_toml())
    for f in dataclasses.fields(Scenario):
        assert getattr(again, f.name) == getattr(sc, f.name), f.name
    assert again == sc


def test_a_run_from_the_file_is_the_run_of_the_python_scenario(tmp_path):
    sc = scenario("sim2", "C", seed=9, tcp_force=effects.TcpForce(A_F=120.0, t_on=0.8, t_off=1.1),
                  motor_chirp=effects.MotorChirp(A_md=(0.3, 0.2)), model_error=effects.ModelError(k_low=(0.2, 0.1), m=(0.05, -0.1)),
                  complexity=flexarm.ModelComplexity(nonlinear_spring=False), ts=5e-4)
    f = tmp_path / "run.toml"
    f.write_text(sc.to_toml())
    expected = simulate(sc)
    assert simulate(scenario_from_toml(f)).identical(expected)
    # the dataset records the same settings, which rebuild the scenario
    assert scenario_from_dataset(expected) == sc


def test_a_partial_file_starts_from_its_named_scenario():
    sc = scenario_from_toml('name = "sim1"\npath = "B"\nseed = 4\n[tcp_force]\nA_F = 100\n[noise]\non = false\n'
                            '[model_error]\nm = [0.1, -0.2]\n[robot]\nk_low = [2.5e5, 1.5e5]\n')
    assert sc == scenario("sim1", "B", seed=4, tcp_force=effects.TcpForce(A_F=100.0), noise=None,
                          model_error=effects.ModelError(m=(0.1, -0.2)),
                          robot=flexarm.RobotParameters.nominal().replace(k_low=(2.5e5, 1.5e5)))
    # a table of an effect that is on keeps the scenario's other values of it
    sc = scenario_from_toml('name = "sim2"\npath = "A"\n[model_error]\nk_low = 0.1\n')
    assert sc.model_error == effects.ModelError(k_low=0.1, k_high=0.2, f_d=0.5, f_c=0.5)
    assert scenario_from_toml('name = "sim2-v1"\npath = "A"\n') == scenario("sim2", "A")
    assert scenario_from_toml('name = "sim4"\nversion = 1\npath = "A"\n') == scenario("sim4", "A")
    custom = scenario_from_toml('name = "custom"\npath = "A"\n')
    assert custom == Scenario("custom", paths.predefined("A"))
    # options given when loading override the file
    assert scenario_from_toml('name = "sim1"\npath = "A"\nseed = 1\n', seed=5, ts=2e-3) == scenario("sim1", "A", seed=5, ts=2e-3)


@pytest.mark.parametrize(
    "text, error, words",
    [
        ('name = "sim1"\npath = "A"\nsede = 3\n', InputFileError, ["unknown key(s) or table(s) sede", "accepted: name, path, seed"]),
        ('name = "sim1"\npath = "A"\n[tcp_force]\nAF = 1.0\n', InputFileError, ["unknown key(s) AF in [tcp_force]", "accepted: on, A_F"]),
        ('name = "sim1"\npath = "A"\n[robot]\nk_lo = [1.0, 2.0]\n', InputFileError, ["unknown key(s) k_lo in [robot]"]),
        ('name = "sim1"\npath = "A"\n[tcp_force]\nA_F = "big"\n', InputFileError, ["[tcp_force] A_F = 'big': must be a number"]),
        ('name = "sim1"\npath = "A"\n[tcp_force]\non = 1\n', InputFileError, ["[tcp_force] on = 1: must be true or false"]),
        ('name = "sim1"\npath = "A"\n[complexity]\ngravity = "no"\n', InputFileError, ["[complexity] gravity = 'no': must be true or false"]),
        ('name = "sim1"\npath = "A"\n[noise]\nsigma_qm = true\n', InputFileError, ["[noise] sigma_qm = True: must be a number"]),
        ('name = "sim1"\npath = "A"\nseed = 1.5\n', InputFileError, ["seed = 1.5: must be an integer"]),
        ('name = "sim1"\npath = "A"\ndrift = [0.1]\n', InputFileError, ["drift = [0.1]: must be a pair [a, b] of numbers"]),
        ('name = "sim1"\npath = "A"\n[robot]\nm = 70.0\n', InputFileError, ["[robot] m = 70.0: must be a pair [a, b] of numbers"]),
        ('name = "sim1"\npath = "A"\n[torque_ripple]\nA_t = [1.0, 2.0]\n', InputFileError, ["A_t = [1.0, 2.0]: must be a list of 3 numbers"]),
        ('name = "sim1"\npath = "A"\n[model_error]\nk_low = [0.1, 0.2, 0.3]\n', InputFileError, ["k_low = [0.1, 0.2, 0.3]: must be a number or a pair"]),
        ('name = "sim1"\npath = "A"\nnoise = 0.1\n', InputFileError, ["noise must be a table [noise]"]),
        ('name = "sim1"\npath = "A"\n[noise]\nsigma_qm = -1.0\n', ParameterError, ["[noise]", "MeasurementNoise.sigma_qm = -1.0", ">= 0"]),
        ('name = "sim1"\npath = "A"\n[tcp_force]\nt_on = 2.0\nt_off = 1.0\n', ParameterError, ["[tcp_force]", "t_off", "t_on"]),
        ('name = "sim1"\npath = "A"\n[robot]\nk_low = [2e6, 1e5]\n', ParameterError, ["[robot]", "k_low[joint 1]", "<= k_high"]),
        ('name = "sim1"\npath = "A"\n[model_error]\nm = [0.1, -1.5]\n', ParameterError, ["[model_error]", "ModelError.m", "> -1"]),
        ('name = "sim1"\npath = "A"\n[limits]\nwaypoint_tolerance = 0.0\n', PathError, ["[limits]", "waypoint_tolerance", "> 0"]),
        ('name = "sim1"\npath = "A"\n[controller]\nts = 1.0\n', ParameterError, ["[controller]", "ControllerParameters.ts"]),
        ('name = "sim9"\npath = "A"\n', ScenarioError, ["unknown scenario 'sim9'"]),
        ('name = "sim1"\nversion = 7\npath = "A"\n', ScenarioError, ["unknown scenario 'sim1-v7'"]),
        ('path = "A"\n', InputFileError, ["key 'name' missing"]),
        ('name = "sim1"\n', InputFileError, ["no path", "--path"]),
        ('name = "sim1"\npath = "Q"\n', PathError, ["unknown path 'Q'"]),
        ('name = "sim1"\npath = 3\n', InputFileError, ["path = 3"]),
        ('name = "sim1"\n[path]\nkind = "cartesian"\npoints = [[1.3, 0.8]]\ndurations = []\n', PathError, ["at least two points"]),
        ('name = "sim1"\npath = "A"\n[noise\n', InputFileError, ["not valid TOML", "line 3"]),
        ('name = "sim1"\n[path]\nkind = "cartesian"\npoints = [[1.3, 0.8], [1.4, 0.9]]\ndurations = [1e-300]\n', PathError,
         ["duration of segment 1 is 1e-300 s; must be finite and at least MIN_DURATION = 1e-05 s"]),
        ('name = "sim1"\npath = "A"\n[robot]\nm = ' + "[" * 4000 + "]" * 4000 + "\n", InputFileError,
         ["nested more than MAX_TOML_DEPTH = 16 deep"]),  # the parser's RecursionError
        ('name = "sim1"\npath = "A"\n[robot]\nm = ' + "[" * 17 + "]" * 17 + "\n", InputFileError,
         ["nested more than MAX_TOML_DEPTH = 16 deep"]),  # parsed, still refused
        ('name = "sim1"\npath = "A"\n[robot]\nm = [' + "70.0, " * 100_000 + "1.0]\n", InputFileError,
         ["[robot] m = [70.0, 70.0, 70.0, 70.0, ...]: must be a pair"]),  # not 600 kB echoed
    ],
)
def test_errors_name_file_table_and_key(tmp_path, text, error, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(error) as exc:
        scenario_from_toml(f)
    msg = str(exc.value)
    assert isinstance(exc.value, FlexarmError) and "\n" not in msg and len(msg) < 400
    assert msg.startswith(f"{f}: "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_missing_or_unreadable_file(tmp_path):
    with pytest.raises(InputFileError, match="scenario file not found"):
        scenario_from_toml(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputFileError, match="cannot read"):
        scenario_from_toml(tmp_path / "bin.toml")


def test_a_path_built_by_hand_has_no_file_form():
    seg_path = paths.Path("bare", "tcp", paths.predefined("A").segments)
    sc = scenario("sim1", seg_path)
    text = sc.to_toml()
    assert "path =" not in text and "'bare' was built from segments" in text
    with pytest.raises(InputFileError, match="no path"):
        scenario_from_toml(text)
    assert scenario_from_toml(text, path=seg_path) == sc


def test_dataset_without_settings():
    ds = simulate(scenario("ideal", "A"))
    ds.attrs.pop("settings")
    with pytest.raises(InputFileError, match="no 'settings' attribute"):
        scenario_from_dataset(ds)


def test_dataset_settings_nested_too_deep():
    """A run file's settings JSON nested thousands deep (json's RecursionError) or just too deep: one line."""
    ds = simulate(scenario("ideal", "A"))
    for depth in (100_000, 20):
        ds.attrs["settings"] = '{"name": "ideal", "robot": ' + "[" * depth + "]" * depth + "}"
        with pytest.raises(InputFileError, match=r"^run of scenario ideal, path A, settings: tables or arrays nested "
                                                 r"more than MAX_TOML_DEPTH = 16 deep"):
            scenario_from_dataset(ds)


# -- the command line -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sim1", "sim2", "ideal"])
def test_info_toml_prints_a_file_that_loads_unchanged(name, capsys):
    assert cli.main(["info", "--toml", "--scenario", name, "--path", "B", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert scenario_from_toml(out) == scenario(name, "B", seed=3)
    assert out.startswith("# flexarm scenario file")


def test_info_without_toml_is_not_toml_lookalike(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    assert not any(line.strip().startswith("[") for line in out.splitlines())
    with pytest.raises(tomllib.TOMLDecodeError):
        tomllib.loads(out)
    assert "flexarm info --toml" in out


def test_run_from_a_scenario_file_with_overrides(tmp_path, capsys):
    sc = scenario("sim3", "D", seed=2, tcp_force=effects.TcpForce(A_F=150.0))
    f = tmp_path / "s.toml"
    f.write_text(sc.to_toml())
    out = tmp_path / "r.nc"
    assert cli.main(["run", "--config", str(f), "--out", str(out)]) == 0, capsys.readouterr().err
    assert flexarm.io.read_dataset(out)["P"].equals(simulate(sc)["P"])
    assert cli.main(["run", "--config", str(f), "--path", "B", "--seed", "5", "--ts", "0.002", "--out", str(out)]) == 0
    ds = flexarm.io.read_dataset(out)
    assert scenario_from_dataset(ds) == dataclasses.replace(sc.replace(seed=5, ts=0.002), path=paths.predefined("B"))
    capsys.readouterr()
    assert cli.main(["run", "--config", str(f), "--scenario", "sim1", "--out", str(out)]) == 2
    assert "not both" in capsys.readouterr().err
    assert cli.main(["run", "--scenario", "sim1", "--out", str(out)]) == 2
    assert "--path needed" in capsys.readouterr().err
    f.write_text('name = "sim1"\npath = "A"\n[noise]\nsigma_qm = "x"\n')
    assert cli.main(["run", "--config", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and "[noise] sigma_qm" in err[0]
