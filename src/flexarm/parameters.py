"""Parameter sets: the robot (docs/model.md section 9) and its controller, read from TOML.

Both are frozen dataclasses validated when built, so an object that exists is a valid one.
Every per-joint quantity is a pair ``(joint 1, joint 2)`` of floats. The nominal set lives in
one data file shipped with the package (``flexarm/data/nominal.toml``); a user's file of the
same schema overrides any subset of it::

    [robot]
    k_low = [3.3e5, 1.6e5]

    [controller]
    Kp = [12.0, 6.0]
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Callable, ClassVar, Self

import numpy as np

from .errors import FlexarmError, InputFileError, ParameterError, describe, shown

__all__ = ["RobotParameters", "ControllerParameters", "load_parameters", "MAX_TOML_DEPTH", "real_number", "real_values"]

Pair = tuple[float, float]

_NOMINAL_FILE = "nominal.toml"


# -- rules ------------------------------------------------------------------------------------
# A rule is (predicate on one float, text that completes "must be ...").
Rule = tuple[Callable[[float], bool], str]
POSITIVE: Rule = (lambda v: v > 0.0, "> 0")
NON_NEGATIVE: Rule = (lambda v: v >= 0.0, ">= 0")
GEAR: Rule = (lambda v: v > 1.0, "> 1 (a reduction gear)")
UNIT_INTERVAL: Rule = (lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
#: Sample periods outside this range are refused: below 10 us a run of seconds would hold
#: hundreds of thousands of samples for no accuracy gain, above 10 ms the controller cannot
#: stabilise the ~19 Hz flexible mode of the nominal robot (Nyquist at 50 Hz).
TS_RANGE = (1e-5, 1e-2)
SAMPLE_PERIOD: Rule = (
    lambda v: TS_RANGE[0] <= v <= TS_RANGE[1],
    f"in [{TS_RANGE[0]:g}, {TS_RANGE[1]:g}] s",
)


def _param(unit: str, doc: str, rule: Rule) -> Any:
    return field(metadata={"unit": unit, "doc": doc, "rule": rule})


class _ParameterSet:
    """Shared behaviour of the parameter dataclasses: validation, TOML, replace."""

    #: Name of this set's table in a TOML file.
    TOML_TABLE: ClassVar[str] = ""

    def __post_init__(self) -> None:
        where = type(self).__name__
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            per_joint = f.type in ("Pair", Pair)
            object.__setattr__(self, f.name, _coerce(where, f.name, value, per_joint))
            predicate, text = f.metadata["rule"]
            values = getattr(self, f.name) if per_joint else (getattr(self, f.name),)
            for i, v in enumerate(values):
                label = f"{where}.{f.name}" + (f"[joint {i + 1}]" if per_joint else "")
                if not math.isfinite(v):
                    raise ParameterError(f"{label} = {shown(v)}: must be finite")
                if not predicate(v):
                    raise ParameterError(f"{label} = {shown(v)}: must be {text}")
        self._check_relations()

    def _check_relations(self) -> None:
        """Rules that tie several fields together (overridden where there are any)."""

    @classmethod
    def nominal(cls) -> Self:
        """The nominal set of docs/model.md section 9, read from the TOML file shipped in the package."""
        return _nominal(cls)

    @classmethod
    def from_toml(cls, path: str | Path) -> Self:
        """Read this set's table from a user's TOML file; fields left out keep nominal values.

        Raises
        ------
        InputFileError
            The file is missing, unreadable, not valid TOML, or has unknown keys or tables.
        ParameterError
            A value violates its rule.
        """
        return load_parameters(path)[cls]

    @classmethod
    def _from_table(cls, table: dict[str, Any], base: Self | None, where: str) -> Self:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(table) - names)
        if unknown:
            raise InputFileError(
                f"{where}: unknown key(s) {', '.join(unknown)} in [{cls.TOML_TABLE}]; "
                f"accepted: {', '.join(sorted(names))}"
            )
        try:
            if base is None:
                return cls(**table)
            return dataclasses.replace(base, **table)
        except TypeError as exc:  # a missing field in a file without base
            raise InputFileError(f"{where}: {exc}") from None
        except ParameterError as exc:
            raise ParameterError(f"{where}: {exc}") from None

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated like a new set)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ParameterError(
                f"{type(self).__name__} has no field(s) {', '.join(unknown)}; "
                f"fields: {', '.join(sorted(names))}"
            )
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The set as a plain dict of floats and lists (TOML- and JSON-ready)."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in dataclasses.fields(self)
        }

    def to_toml(self) -> str:
        """The set as a TOML table, readable by :meth:`from_toml`."""
        lines = [f"[{self.TOML_TABLE}]"]
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            text = f"[{v[0]!r}, {v[1]!r}]" if isinstance(v, tuple) else repr(v)
            lines.append(f"{f.name} = {text}    # {f.metadata['doc']} [{f.metadata['unit']}]")
        return "\n".join(lines) + "\n"

    @classmethod
    def describe(cls) -> list[tuple[str, str, str]]:
        """(name, unit, description) of every field, for documentation and ``flexarm info``."""
        return [(f.name, f.metadata["unit"], f.metadata["doc"]) for f in dataclasses.fields(cls)]


def real_number(value: Any, label: str, error: type[FlexarmError] = ParameterError) -> float:
    """``value`` as a float if it is a real number (an int or float, Python's or NumPy's).

    Refused, never converted: booleans, strings (``"1.5"``), complex numbers, other objects, and
    integers too large for a float (``10**400``).

    Raises
    ------
    error
        ``"{label} = {value}: must be a number"`` (the value abbreviated).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise error(f"{label} = {shown(value)}: must be a number")
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError):
        raise error(f"{label} = {shown(value)}: must be a number within a float's range") from None


_FLOAT64 = np.dtype(np.float64)


def real_values(value: Any) -> np.ndarray:
    """``value`` as a float64 array (any shape) if every element is a real number.

    Integers and floats of any width (Python's, NumPy's, integers beyond 64 bits that fit a
    float) are accepted; a float beyond float64's range becomes inf (for the caller's finiteness
    check). Refused, never converted: booleans, strings, complex numbers (NumPy would drop the
    imaginary part with only a warning), other objects, and what ``np.asarray`` itself fails on.

    Raises
    ------
    TypeError
        Saying what ``value`` is instead, abbreviated, for the caller's message (e.g.
        ``"strings ['1', '2']"``, ``"a number too large for a float: [1000...0, 0]"``).
    """
    try:
        a = np.asarray(value)  # no dtype: what the values are, not what they can be forced into
    except Exception as exc:  # noqa: BLE001 (a ragged list, an __array__ that raises, ...)
        raise TypeError(f"{type(value).__name__}, which is not numbers ({describe(exc)})") from None
    dtype = a.dtype
    if dtype.kind in "iuf" and dtype.itemsize <= 8:  # the common case, first (a controller's list, per sample)
        return a if dtype is _FLOAT64 else np.asarray(a, dtype=np.float64)
    if a.dtype.kind == "O" and a.size and all(isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
                                              for v in a.flat):
        try:  # Python integers beyond 64 bits, fractions: real numbers all the same
            a = a.astype(float)
        except OverflowError:
            raise TypeError(f"a number too large for a float: {shown(value)}") from None
        except Exception as exc:  # noqa: BLE001
            raise TypeError(f"{shown(value)}, which is not numbers ({describe(exc)})") from None
    if a.dtype.kind not in "iuf":
        kind = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes"}.get(a.dtype.kind)
        raise TypeError(f"{kind} {shown(value)}" if kind else f"{type(value).__name__} {shown(value)}")
    with np.errstate(over="ignore"):  # a float128 beyond float64's range: inf, refused as not finite
        return a.astype(np.float64, copy=False)


def _coerce(where: str, name: str, value: Any, per_joint: bool) -> float | Pair:
    def number(v: Any, label: str) -> float:
        return real_number(v, label)

    if not per_joint:
        return number(value, f"{where}.{name}")
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise ParameterError(
            f"{where}.{name} = {shown(value)}: must be a pair [joint 1, joint 2] of numbers"
        )
    return (number(value[0], f"{where}.{name}[joint 1]"), number(value[1], f"{where}.{name}[joint 2]"))


@dataclass(frozen=True)
class RobotParameters(_ParameterSet):
    """Physical parameters of the robot (docs/model.md section 9); pairs are (joint 1, joint 2).

    Build the nominal set with :meth:`nominal`, a user's with :meth:`from_toml`, a variant with
    :meth:`replace`. Construction validates every field and raises :class:`ParameterError`
    naming the field, the value and the rule.
    """

    TOML_TABLE = "robot"

    g: float = _param("m/s^2", "gravitational acceleration", NON_NEGATIVE)
    m: Pair = _param("kg", "link mass", POSITIVE)
    l: Pair = _param("m", "link length", POSITIVE)  # noqa: E741 (the report's symbol)
    xi: Pair = _param("m", "centre of mass from the joint, along the link", POSITIVE)
    j: Pair = _param("kg m^2", "link inertia about its centre of mass", POSITIVE)
    jm: Pair = _param("kg m^2", "motor inertia", POSITIVE)
    eta: Pair = _param("-", "gear ratio qm/qa", GEAR)
    k_low: Pair = _param("N m/rad", "spring stiffness at zero deflection", POSITIVE)
    k_high: Pair = _param("N m/rad", "spring stiffness beyond psi", POSITIVE)
    psi: Pair = _param("rad", "deflection where the spring turns linear", POSITIVE)
    d: Pair = _param("N m s/rad", "gear damping on the deflection rate", NON_NEGATIVE)
    f_d: Pair = _param("N m s/rad", "viscous motor friction, motor side", NON_NEGATIVE)
    f_c: Pair = _param("N m", "Coulomb motor friction, motor side", NON_NEGATIVE)
    mu_k: Pair = _param("-", "kinetic/static friction ratio", UNIT_INTERVAL)
    beta: Pair = _param("s/rad", "Stribeck decay rate", NON_NEGATIVE)
    alpha: Pair = _param("s/rad", "Coulomb smoothing rate", NON_NEGATIVE)

    def _check_relations(self) -> None:
        for i in range(2):
            if self.k_low[i] > self.k_high[i]:
                raise ParameterError(
                    f"RobotParameters.k_low[joint {i + 1}] = {self.k_low[i]!r}: must be <= "
                    f"k_high[joint {i + 1}] = {self.k_high[i]!r} (0 < k_low <= k_high)"
                )


@dataclass(frozen=True)
class ControllerParameters(_ParameterSet):
    """The diagonal PID controller (docs/model.md section 8): sample period and gains, motor side."""

    TOML_TABLE = "controller"

    ts: float = _param("s", "controller sample period", SAMPLE_PERIOD)
    Kp: Pair = _param("N m/rad", "proportional gain, motor side", NON_NEGATIVE)
    Ki: Pair = _param("N m/(rad s)", "integral gain, motor side", NON_NEGATIVE)
    Kd: Pair = _param("N m s/rad", "derivative gain, motor side", NON_NEGATIVE)


_SETS: tuple[type[_ParameterSet], ...] = (RobotParameters, ControllerParameters)


#: Most characters of a user's input file (parameter, scenario or path file): flexarm's own are a
#: few kB, a scenario file with its path's points inline stays far below, and 10 MB of a CSV
#: path are some 300 000 waypoints, more than a spline fit takes in reasonable time; a larger
#: file (or a device such as /dev/zero) is refused before it fills the memory.
MAX_INPUT_FILE_CHARS = 10_000_000


def read_text_file(path: str | Path, what: str, *, newline: str | None = None) -> str:
    """The text of a user's input file (UTF-8, a byte-order mark allowed), at most
    :data:`MAX_INPUT_FILE_CHARS` characters; ``newline`` as :func:`open`'s (``""`` for CSV).

    Raises
    ------
    InputFileError
        Naming the file and ``what`` it is (``"parameter file"``): missing, unreadable or too large.
    """
    path = Path(path)
    try:
        with path.open(encoding="utf-8-sig", newline=newline) as fh:
            text = fh.read(MAX_INPUT_FILE_CHARS + 1)  # no more: a huge file or /dev/zero would fill the memory
    except FileNotFoundError:
        raise InputFileError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read {what}: {exc}") from None
    except ValueError:  # a null character, which no file system takes in a name
        raise InputFileError(f"{str(path)!r}: {what} name cannot contain a null character") from None
    if len(text) > MAX_INPUT_FILE_CHARS:
        raise InputFileError(f"{path}: {what} has more than {MAX_INPUT_FILE_CHARS} characters, the most an input file has")
    return text


#: Deepest nesting of tables and arrays accepted in a TOML input file, the document counted.
#: flexarm's files nest 4 deep at most (a scenario file's [path] table, its list of points, each
#: a pair); Python's TOML parser recurses per level, and a file nested thousands deep made it
#: fail with a RecursionError.
MAX_TOML_DEPTH = 16


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """TOML text as a dict, or an :class:`InputFileError` starting with ``where`` (with line and column).

    Nested more than :data:`MAX_TOML_DEPTH` deep (tables and arrays) is refused too.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:  # thousands deep: the parser's own recursion
        data = None
    return check_nesting(data, where)


def check_nesting(data: Any, where: str) -> Any:
    """``data`` (parsed TOML or JSON: dicts and lists) if nested at most :data:`MAX_TOML_DEPTH` deep.

    ``data = None`` stands for a parser that ran out of recursion (nested thousands deep).

    Raises
    ------
    InputFileError
        Nested deeper, naming ``where``.
    """
    too_deep, level, depth = data is None, [data], 1
    while level and not too_deep:  # breadth first, without recursion; data itself is depth 1
        level = [v for c in level for v in (c.values() if isinstance(c, dict) else c) if isinstance(v, (dict, list))]
        depth += 1
        too_deep = bool(level) and depth > MAX_TOML_DEPTH
    if too_deep:
        raise InputFileError(f"{where}: tables or arrays nested more than MAX_TOML_DEPTH = {MAX_TOML_DEPTH} "
                             "deep; a flexarm file nests 4 deep at most")
    return data


def _read_toml(text: str, where: str) -> dict[str, Any]:
    data = parse_toml(text, where)
    tables = {cls.TOML_TABLE for cls in _SETS}
    unknown = sorted(set(data) - tables)
    if unknown:
        raise InputFileError(
            f"{where}: unknown table(s) or key(s) {', '.join(unknown)}; "
            f"accepted tables: {', '.join(f'[{t}]' for t in sorted(tables))}"
        )
    for name, table in data.items():
        if not isinstance(table, dict):
            raise InputFileError(f"{where}: '{name}' must be a table [{name}]")
    return data


@cache
def _nominal_sets() -> dict[type, _ParameterSet]:
    text = resources.files("flexarm").joinpath("data").joinpath(_NOMINAL_FILE).read_text("utf-8")
    data = _read_toml(text, _NOMINAL_FILE)
    return {cls: cls._from_table(data[cls.TOML_TABLE], None, _NOMINAL_FILE) for cls in _SETS}


def _nominal(cls: type) -> Any:
    return _nominal_sets()[cls]


def load_parameters(path: str | Path) -> dict[type, Any]:
    """Read a user's TOML parameter file into ``{RobotParameters: ..., ControllerParameters: ...}``.

    Either table may be absent; fields left out keep their nominal values.

    Raises
    ------
    InputFileError
        Missing or unreadable file, invalid TOML, unknown tables or keys.
    ParameterError
        A value that violates its rule (the message names file, field, value and rule).
    """
    data = _read_toml(read_text_file(path, "parameter file"), str(path))
    nominal = _nominal_sets()
    return {
        cls: cls._from_table(data.get(cls.TOML_TABLE, {}), nominal[cls], str(path)) for cls in _SETS
    }
