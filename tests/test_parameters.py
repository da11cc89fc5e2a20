"""Parameter sets: nominal values (docs/model.md section 9), validation rules, TOML input and output."""

from __future__ import annotations

import dataclasses
import math

import pytest

from flexarm.errors import FlexarmError, InputFileError, ParameterError
from flexarm.parameters import ControllerParameters, RobotParameters, load_parameters

# docs/model.md section 9, typed in from the table (not read from the package's data file).
TABLE_ROBOT = {
    "g": 9.81,
    "m": (70.0, 120.0),
    "l": (0.9, 1.4),
    "xi": (0.45, 0.55),
    "j": (5.0, 15.0),
    "jm": (3.5e-3, 2.0e-3),
    "eta": (220.0, 180.0),
    "k_low": (3.0e5, 1.5e5),
    "k_high": (1.0e6, 4.5e5),
    "psi": (1.5e-3, 1.5e-3),
    "d": (1200.0, 450.0),
    "f_d": (2.0e-3, 1.5e-3),
    "f_c": (0.5, 0.3),
    "mu_k": (0.7, 0.7),
    "beta": (0.5, 0.5),
    "alpha": (50.0, 50.0),
}
TABLE_CONTROLLER = {
    "ts": 1.0e-3,
    "Kp": (11.0, 5.7),
    "Ki": (55.0, 29.0),
    "Kd": (0.50, 0.26),
}


def _write(tmp_path, text: str, name: str = "params.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- nominal ----------------------------------------------------------------------------------


def test_nominal_robot_equals_spec():
    p = RobotParameters.nominal()
    assert {f.name for f in dataclasses.fields(p)} == set(TABLE_ROBOT)
    for name, value in TABLE_ROBOT.items():
        assert getattr(p, name) == value, name


def test_nominal_controller_equals_spec():
    c = ControllerParameters.nominal()
    assert {f.name for f in dataclasses.fields(c)} == set(TABLE_CONTROLLER)
    for name, value in TABLE_CONTROLLER.items():
        assert getattr(c, name) == value, name


def test_nominal_values_are_floats_and_pairs():
    p = RobotParameters.nominal()
    for name, value in TABLE_ROBOT.items():
        got = getattr(p, name)
        if isinstance(value, tuple):
            assert isinstance(got, tuple) and len(got) == 2
            assert all(type(v) is float for v in got)
        else:
            assert type(got) is float


def test_parameter_sets_are_frozen():
    p = RobotParameters.nominal()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.g = 1.0  # type: ignore[misc]


# -- TOML input -------------------------------------------------------------------------------


def test_from_toml_partial_keeps_other_nominal_values(tmp_path):
    path = _write(
        tmp_path,
        "[robot]\nk_low = [3.3e5, 1.6e5]\ng = 9\n\n[controller]\nKp = [12.0, 6.0]\n",
    )
    p = RobotParameters.from_toml(path)
    c = ControllerParameters.from_toml(str(path))
    assert p.k_low == (3.3e5, 1.6e5)
    assert p.g == 9.0 and type(p.g) is float
    for name, value in TABLE_ROBOT.items():
        if name not in ("k_low", "g"):
            assert getattr(p, name) == value, name
    assert c.Kp == (12.0, 6.0)
    for name, value in TABLE_CONTROLLER.items():
        if name != "Kp":
            assert getattr(c, name) == value, name


def test_from_toml_missing_table_keeps_nominal(tmp_path):
    path = _write(tmp_path, "[controller]\nts = 2e-3\n")
    assert RobotParameters.from_toml(path) == RobotParameters.nominal()
    assert ControllerParameters.from_toml(path).ts == 2e-3
    sets = load_parameters(path)
    assert sets[RobotParameters] == RobotParameters.nominal()
    assert sets[ControllerParameters] == ControllerParameters.nominal().replace(ts=2e-3)


def test_empty_file_is_nominal(tmp_path):
    path = _write(tmp_path, "# nothing\n")
    assert RobotParameters.from_toml(path) == RobotParameters.nominal()
    assert ControllerParameters.from_toml(path) == ControllerParameters.nominal()


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[robot\nm = [1.0, 2.0]\n", "TOML"),
        ("[robot]\nm = [1.0, \n", "TOML"),
        ("[robot]\nm = 1.0\nm = 2.0\n", "TOML"),
        ("[robot]\nmass = [1.0, 2.0]\n", "mass"),
        ("[controller]\nKq = [1.0, 2.0]\n", "Kq"),
        ("[motor]\njm = [1.0, 2.0]\n", "motor"),
        ("g = 9.81\n", "g"),
        ("robot = 3\n", "robot"),
    ],
    ids=[
        "bad-table-header",
        "unterminated-array",
        "duplicate-key",
        "unknown-robot-key",
        "unknown-controller-key",
        "unknown-table",
        "top-level-key",
        "table-not-a-table",
    ],
)
def test_malformed_files_raise_input_file_error(tmp_path, text, fragment):
    path = _write(tmp_path, text)
    for cls in (RobotParameters, ControllerParameters):
        with pytest.raises(InputFileError) as info:
            cls.from_toml(path)
        message = str(info.value)
        assert str(path) in message
        assert fragment in message


def test_missing_file_raises_input_file_error(tmp_path):
    path = tmp_path / "does_not_exist.toml"
    with pytest.raises(InputFileError, match="not found") as info:
        RobotParameters.from_toml(path)
    assert str(path) in str(info.value)
    with pytest.raises(InputFileError):
        load_parameters(path)


def test_directory_instead_of_file_raises_input_file_error(tmp_path):
    with pytest.raises(InputFileError):
        RobotParameters.from_toml(tmp_path)


def test_non_utf8_file_raises_input_file_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b"[robot]\n# caf\xe9\n")
    with pytest.raises(InputFileError):
        RobotParameters.from_toml(path)


def test_error_classes():
    for cls in (InputFileError, ParameterError):
        assert issubclass(cls, ValueError)
        assert issubclass(cls, FlexarmError)


def test_bad_value_in_file_raises_parameter_error_naming_file(tmp_path):
    path = _write(tmp_path, "[robot]\nm = [70.0, -3.0]\n")
    with pytest.raises(ParameterError) as info:
        RobotParameters.from_toml(path)
    message = str(info.value)
    assert str(path) in message
    assert "m[joint 2]" in message and "-3.0" in message and "> 0" in message


@pytest.mark.parametrize(
    "text",
    [
        '[robot]\nm = [70.0, "heavy"]\n',
        "[robot]\nm = [70.0, 120.0, 3.0]\n",
        "[robot]\nm = 70.0\n",
        "[robot]\ng = [9.81, 9.81]\n",
        "[robot]\ng = true\n",
        '[controller]\nts = "1 ms"\n',
    ],
    ids=["string-in-pair", "triple", "scalar-for-pair", "pair-for-scalar", "bool", "string"],
)
def test_wrong_types_in_file_are_refused(tmp_path, text):
    path = _write(tmp_path, text)
    with pytest.raises((ParameterError, InputFileError)) as info:
        load_parameters(path)
    assert str(path) in str(info.value)


def test_inline_table_for_pair_is_refused(tmp_path):
    # A TOML inline table with two keys has len 2, passes the pair check, then value[0] fails.
    path = _write(tmp_path, "[robot]\nm = {a = 70.0, b = 120.0}\n")
    with pytest.raises((ParameterError, InputFileError)) as info:
        load_parameters(path)
    assert str(path) in str(info.value)


# -- TOML output ------------------------------------------------------------------------------


def test_to_toml_round_trip_nominal(tmp_path):
    p, c = RobotParameters.nominal(), ControllerParameters.nominal()
    path = _write(tmp_path, p.to_toml() + "\n" + c.to_toml())
    assert RobotParameters.from_toml(path) == p
    assert ControllerParameters.from_toml(path) == c


def test_to_toml_round_trip_awkward_values(tmp_path):
    p = RobotParameters.nominal().replace(
        g=0.0,
        m=(0.1 + 0.2, 1.0 / 3.0),
        psi=(1e-05, 2.5e-300),
        k_low=(1e-300, 123456789.123456789),
        k_high=(1e300, 123456789.123456789),
        eta=(1.0000000000000002, 1e16),
        d=(0.0, 5e-324),
        mu_k=(0.0, 1.0),
    )
    c = ControllerParameters.nominal().replace(ts=1e-5, Kp=(0.0, 1e-17), Ki=(7, 8), Kd=(1e20, 0.0))
    path = _write(tmp_path, c.to_toml() + p.to_toml())
    assert RobotParameters.from_toml(path) == p
    assert ControllerParameters.from_toml(path) == c


def test_to_dict_matches_fields():
    p = RobotParameters.nominal()
    d = p.to_dict()
    assert set(d) == set(TABLE_ROBOT)
    assert d["m"] == [70.0, 120.0] and d["g"] == 9.81
    assert RobotParameters(**d) == p


# -- validation rules -------------------------------------------------------------------------

_ROBOT_RULES = [
    # (field, bad value, fragment of the rule text)
    ("m", 0.0, "> 0"),
    ("m", -70.0, "> 0"),
    ("l", 0.0, "> 0"),
    ("l", -0.9, "> 0"),
    ("xi", 0.0, "> 0"),
    ("xi", -0.1, "> 0"),
    ("j", 0.0, "> 0"),
    ("j", -5.0, "> 0"),
    ("jm", 0.0, "> 0"),
    ("jm", -1e-3, "> 0"),
    ("eta", 1.0, "> 1"),
    ("eta", 0.5, "> 1"),
    ("eta", -220.0, "> 1"),
    ("k_low", 0.0, "> 0"),
    ("k_low", -1.0, "> 0"),
    ("k_high", 0.0, "> 0"),
    ("k_high", -1.0, "> 0"),
    ("psi", 0.0, "> 0"),
    ("psi", -1e-3, "> 0"),
    ("d", -1.0, ">= 0"),
    ("f_d", -1e-9, ">= 0"),
    ("f_c", -0.5, ">= 0"),
    ("beta", -0.5, ">= 0"),
    ("alpha", -50.0, ">= 0"),
    ("mu_k", -0.1, "in [0, 1]"),
    ("mu_k", 1.1, "in [0, 1]"),
    ("g", -9.81, ">= 0"),
]
_NON_FINITE = [math.inf, -math.inf, math.nan]
_ROBOT_PAIR_FIELDS = [n for n, v in TABLE_ROBOT.items() if isinstance(v, tuple)]


def _with_bad(nominal_value, bad, joint):
    if isinstance(nominal_value, tuple):
        pair = list(nominal_value)
        pair[joint - 1] = bad
        return tuple(pair)
    return bad


def _check_message(message: str, field: str, joint: int | None, bad: float, rule: str, cls: str):
    label = f"{cls}.{field}" + (f"[joint {joint}]" if joint else "")
    assert label in message, message
    assert repr(float(bad)) in message, message
    assert rule in message, message


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("field, bad, rule", _ROBOT_RULES, ids=[f"{f}={b}" for f, b, _ in _ROBOT_RULES])
def test_robot_rule_violations(field, bad, rule, joint):
    nominal = RobotParameters.nominal()
    value = _with_bad(getattr(nominal, field), bad, joint)
    with pytest.raises(ParameterError) as info:
        nominal.replace(**{field: value})
    per_joint = isinstance(getattr(nominal, field), tuple)
    _check_message(str(info.value), field, joint if per_joint else None, bad, rule, "RobotParameters")
    # the same through the constructor
    kwargs = nominal.to_dict() | {field: value}
    with pytest.raises(ParameterError):
        RobotParameters(**kwargs)


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("bad", _NON_FINITE, ids=["inf", "-inf", "nan"])
@pytest.mark.parametrize("field", ["g", *_ROBOT_PAIR_FIELDS])
def test_robot_non_finite_rejected(field, bad, joint):
    nominal = RobotParameters.nominal()
    value = _with_bad(getattr(nominal, field), bad, joint)
    with pytest.raises(ParameterError) as info:
        nominal.replace(**{field: value})
    per_joint = field != "g"
    _check_message(str(info.value), field, joint if per_joint else None, bad, "finite", "RobotParameters")


@pytest.mark.parametrize(
    "field, value",
    [
        ("d", (0.0, 0.0)),
        ("f_d", (0.0, 0.0)),
        ("f_c", (0.0, 0.0)),
        ("beta", (0.0, 0.0)),
        ("alpha", (0.0, 0.0)),
        ("mu_k", (0.0, 1.0)),
        ("g", 0.0),
        ("eta", (1.0 + 1e-12, 2.0)),
        ("psi", (1e-12, 1.0)),
    ],
)
def test_robot_boundary_values_accepted(field, value):
    p = RobotParameters.nominal().replace(**{field: value})
    assert getattr(p, field) == value


@pytest.mark.parametrize("joint", [1, 2])
def test_k_low_above_k_high_rejected(joint):
    nominal = RobotParameters.nominal()
    bad = nominal.k_high[joint - 1] * 1.5
    with pytest.raises(ParameterError) as info:
        nominal.replace(k_low=_with_bad(nominal.k_low, bad, joint))
    message = str(info.value)
    _check_message(message, "k_low", joint, bad, "k_high", "RobotParameters")
    assert "0 < k_low <= k_high" in message
    # lowering k_high below k_low is the same violation
    with pytest.raises(ParameterError, match="k_high"):
        nominal.replace(k_high=_with_bad(nominal.k_high, nominal.k_low[joint - 1] / 2, joint))


def test_k_low_equal_k_high_accepted():
    nominal = RobotParameters.nominal()
    p = nominal.replace(k_low=nominal.k_high)
    assert p.k_low == p.k_high


_CONTROLLER_RULES = [
    ("ts", 0.0, "in [1e-05, 0.01] s"),
    ("ts", 9.9e-6, "in [1e-05, 0.01] s"),
    ("ts", 0.0101, "in [1e-05, 0.01] s"),
    ("ts", -1e-3, "in [1e-05, 0.01] s"),
    ("ts", math.inf, "finite"),
    ("ts", math.nan, "finite"),
    ("Kp", -1.0, ">= 0"),
    ("Ki", -1e-12, ">= 0"),
    ("Kd", -0.5, ">= 0"),
    ("Kp", math.inf, "finite"),
    ("Ki", math.nan, "finite"),
    ("Kd", -math.inf, "finite"),
]


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize(
    "field, bad, rule", _CONTROLLER_RULES, ids=[f"{f}={b}" for f, b, _ in _CONTROLLER_RULES]
)
def test_controller_rule_violations(field, bad, rule, joint):
    nominal = ControllerParameters.nominal()
    value = _with_bad(getattr(nominal, field), bad, joint)
    with pytest.raises(ParameterError) as info:
        nominal.replace(**{field: value})
    per_joint = field != "ts"
    _check_message(str(info.value), field, joint if per_joint else None, bad, rule, "ControllerParameters")


@pytest.mark.parametrize(
    "field, value",
    [("ts", 1e-5), ("ts", 1e-2), ("Kp", (0.0, 0.0)), ("Ki", (0.0, 0.0)), ("Kd", (0.0, 0.0))],
)
def test_controller_boundary_values_accepted(field, value):
    c = ControllerParameters.nominal().replace(**{field: value})
    assert getattr(c, field) == value


@pytest.mark.parametrize(
    "field, value",
    [
        ("m", "heavy"),
        ("m", (70.0, "heavy")),
        ("m", (70.0,)),
        ("m", (70.0, 120.0, 1.0)),
        ("m", 70.0),
        ("g", (9.81, 9.81)),
        ("g", True),
        ("m", (True, 120.0)),
        ("g", None),
    ],
)
def test_wrong_types_rejected(field, value):
    with pytest.raises(ParameterError, match=field):
        RobotParameters.nominal().replace(**{field: value})


def test_a_refused_value_is_echoed_abbreviated():
    """A million masses: a message of a few dozen characters, not 5 MB (errors.shown)."""
    with pytest.raises(ParameterError) as info:
        RobotParameters.nominal().replace(m=[70.0] * 1_000_000)
    assert str(info.value) == "RobotParameters.m = [70.0, 70.0, 70.0, 70.0, ...]: must be a pair [joint 1, joint 2] of numbers"
    with pytest.raises(ParameterError, match=r"^RobotParameters.m\[joint 1\] = 'xxxxx.*\.\.\..*x': must be a number$") as info:
        RobotParameters.nominal().replace(m=("x" * 100_000, 1.0))
    assert len(str(info.value)) < 250


def test_toml_nested_too_deep_is_one_line(tmp_path):
    """Thousands deep: the parser's RecursionError becomes one line; a bit deeper than any flexarm file: refused too."""
    from flexarm.parameters import MAX_TOML_DEPTH

    for depth in (5000, MAX_TOML_DEPTH):  # the array's levels, under the document and [robot]
        path = _write(tmp_path, "[robot]\nm = " + "[" * depth + "]" * depth + "\n")
        with pytest.raises(InputFileError, match=f"^{path}: tables or arrays nested more than MAX_TOML_DEPTH = 16 deep"):
            load_parameters(path)
    path = _write(tmp_path, "[robot]\nm = " + "[" * (MAX_TOML_DEPTH - 2) + "]" * (MAX_TOML_DEPTH - 2) + "\n")
    with pytest.raises(ParameterError, match="must be a pair"):  # as deep as accepted: read, then refused as a value
        load_parameters(path)


def test_replace_unknown_field_rejected():
    with pytest.raises(ParameterError, match="mass"):
        RobotParameters.nominal().replace(mass=(1.0, 2.0))
    with pytest.raises(ParameterError, match="Kx"):
        ControllerParameters.nominal().replace(Kx=(1.0, 2.0))


def test_replace_coerces_to_floats_and_keeps_rest():
    import numpy as np

    p = RobotParameters.nominal().replace(m=np.array([71, 121]), g=np.float32(9.5))
    assert p.m == (71.0, 121.0) and all(type(v) is float for v in p.m)
    assert p.g == 9.5 and type(p.g) is float
    assert p.l == TABLE_ROBOT["l"]
