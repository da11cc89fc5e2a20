"""Scenarios: named, documented, versioned configurations of a run (docs/model.md section 10).

A :class:`Scenario` is everything a run depends on: the robot and controller parameters, the
model complexity, each effect (or ``None`` for off), the path and the seed. The registry holds
the report's four suggested configurations ``sim1``-``sim4``, ``sim5`` (sim4 with a drift that
drifts) and the machinery check ``ideal``; :func:`scenario` builds one, with keyword overrides of any field::

    sc = flexarm.scenario("sim1", "A", seed=3, tcp_force=flexarm.effects.TcpForce())

Registry entries are versioned (``sim1`` is the latest, ``sim1-v1`` pins the version): an
entry's settings never change under the same version.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from .accelerometer import Mounting
from .dynamics import FULL, ModelComplexity
from .effects import DriftWalk, MeasurementNoise, ModelError, MotorChirp, ResolverRipple, TcpForce, TorqueRipple
from .errors import ScenarioError, shown
from .parameters import ControllerParameters, RobotParameters, real_number
from .paths import Path, PathLimits, get_path

__all__ = [
    "Scenario", "ScenarioSpec", "scenario", "registered", "REGISTRY", "MAX_SEED", "TCP_ACCURACY", "MIN_TCP_ACCURACY",
]


#: Largest seed: seeds are recorded as 64-bit signed integers in every output format (NetCDF,
#: MATLAB, CSV, JSON records).
MAX_SEED = 2**63 - 1

#: Default integration accuracy of the tcp position [m]: docs/model.md section 8 asks for 1 um
#: against a tight-tolerance solution. It is also the loosest budget: the RK4 step is then at
#: the friction's stability limit (flexarm.simulation.substeps), a looser budget would not save steps.
TCP_ACCURACY = 1e-6

#: The tightest budget accepted [m]: 1 nm, about where a converged reference run itself stops
#: being reproducible (the friction's negative slope amplifies round-off to ~0.1 nm).
MIN_TCP_ACCURACY = 1e-9


def _nominal_robot() -> RobotParameters:
    return RobotParameters.nominal()


def _nominal_controller() -> ControllerParameters:
    return ControllerParameters.nominal()


@dataclass(frozen=True)
class Scenario:
    """One fully specified run. Build it with :func:`scenario`; run it with :func:`flexarm.simulate`.

    Attributes
    ----------
    name : str
        The registered scenario it starts from (``"custom"``: this class's defaults).
    path : Path
        The reference path.
    seed : int
        Seed of the run's random streams (one per effect, spawned from it).
    robot : RobotParameters
        The true robot.
    controller : ControllerParameters
        Sample period and PID gains.
    complexity : ModelComplexity
        Model-complexity switches (robot and feed-forward alike).
    torque_ripple, resolver_ripple, noise, motor_chirp, tcp_force : effect or None
        Actuation and measurement effects of docs/model.md section 5; ``None`` is off.
    model_error : ModelError or None
        Relative errors of the feed-forward's model (the robot keeps its values).
    mounting : Mounting or None
        The accelerometer's true mounting (calibration error); ``None`` is nominal.
    drift : (float, float)
        Accelerometer offset ``delta_s`` in {s} [m/s^2].
    drift_walk : DriftWalk or None
        A slowly varying offset added to ``drift`` (a random walk and a ramp); ``None`` is off.
    limits : PathLimits
        Tcp speed and acceleration limits the path must respect.
    tcp_accuracy : float
        Integration accuracy of the true tcp position [m], from :data:`MIN_TCP_ACCURACY` to
        :data:`TCP_ACCURACY` (the default, 1 um): the RK4 sub-steps per sample are the fewest
        that meet it (:func:`flexarm.simulation.substeps`).
    version : int
        Version of the registry entry.
    """

    name: str
    path: Path
    seed: int = 0
    robot: RobotParameters = field(default_factory=_nominal_robot)
    controller: ControllerParameters = field(default_factory=_nominal_controller)
    complexity: ModelComplexity = FULL
    torque_ripple: TorqueRipple | None = None
    resolver_ripple: ResolverRipple | None = None
    noise: MeasurementNoise | None = None
    motor_chirp: MotorChirp | None = None
    tcp_force: TcpForce | None = None
    model_error: ModelError | None = None
    mounting: Mounting | None = None
    drift: tuple[float, float] = (0.0, 0.0)
    drift_walk: DriftWalk | None = None
    limits: PathLimits = PathLimits()
    tcp_accuracy: float = TCP_ACCURACY
    version: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) \
                or not 0 <= self.seed <= MAX_SEED:
            raise ScenarioError(f"seed = {shown(self.seed)}: must be an integer in [0, 2**63 - 1]")
        object.__setattr__(self, "seed", int(self.seed))
        if not isinstance(self.path, Path):
            raise ScenarioError(f"path = {shown(self.path)}: must be a flexarm Path")
        for name, kind in _FIELD_TYPES.items():
            value = getattr(self, name)
            if not (isinstance(value, kind) or (name in _OPTIONAL and value is None)):
                accepted = kind.__name__ + (" or None" if name in _OPTIONAL else "")
                raise ScenarioError(f"{name} = {shown(value)}: must be a {accepted}")
        try:  # real numbers only: real_number's ScenarioError is a ValueError
            if len(self.drift) != 2:
                raise ValueError
            drift = (real_number(self.drift[0], "drift", ScenarioError), real_number(self.drift[1], "drift", ScenarioError))
            if not all(math.isfinite(v) for v in drift):
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise ScenarioError(f"drift = {shown(self.drift)}: must be a pair of finite numbers in m/s^2") from None
        object.__setattr__(self, "drift", drift)
        a = self.tcp_accuracy
        if isinstance(a, bool) or not isinstance(a, numbers.Real) or not MIN_TCP_ACCURACY <= a <= TCP_ACCURACY:
            raise ScenarioError(
                f"tcp_accuracy = {shown(a)}: must be a number from {MIN_TCP_ACCURACY:g} to {TCP_ACCURACY:g} m "
                f"({TCP_ACCURACY:g}, the default, is the loosest: the integrator's step is then at its stability limit)"
            )
        object.__setattr__(self, "tcp_accuracy", float(a))

    @property
    def ts(self) -> float:
        """Controller sample period [s]."""
        return self.controller.ts

    @property
    def ffw_robot(self) -> RobotParameters:
        """The feed-forward's model: the robot with the model errors applied."""
        return self.model_error.apply(self.robot) if self.model_error is not None else self.robot

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields changed (``ts=`` changes the controller's sample period)."""
        return _apply_overrides(self, changes)

    def summary(self) -> dict[str, Any]:
        """Settings as plain data (JSON-ready), recorded in every output: the content of the
        scenario file (:meth:`to_toml`), which :func:`flexarm.scenario_from_toml` reads back."""
        from .scenariofile import scenario_data

        return scenario_data(self)

    @functools.cached_property
    def settings_json(self) -> str:
        """:meth:`summary` as JSON, keys sorted: the ``settings`` attribute of every run's output.

        Computed on first use and kept (the scenario is immutable; a changed copy from
        :meth:`replace` or :func:`dataclasses.replace` computes its own).
        """
        return json.dumps(self.summary(), sort_keys=True)

    def to_toml(self) -> str:
        """The scenario as a complete, commented scenario file (TOML; docs/formats.md).

        :func:`flexarm.scenario_from_toml` reads it back into an equal scenario, with the
        same numbers (floats are written with all their digits).
        """
        from .scenariofile import to_toml

        return to_toml(self)


def _table_fields() -> tuple[dict[str, type], frozenset[str]]:
    """The dataclass-valued fields of Scenario (from its type hints), and those that may be None."""
    hints = typing.get_type_hints(Scenario)
    kinds: dict[str, type] = {}
    optional = set()
    for f in dataclasses.fields(Scenario):
        hint = hints[f.name]
        union = typing.get_origin(hint) in (typing.Union, types.UnionType)
        options = typing.get_args(hint) if union else (hint,)
        classes = [c for c in options if dataclasses.is_dataclass(c) and c is not Path]
        if classes:
            kinds[f.name] = classes[0]
            if type(None) in options:
                optional.add(f.name)
    return kinds, frozenset(optional)


#: Fields holding a settings object (a table of the scenario file), and those of them that may
#: be None (an effect that is off); both follow from the annotations of :class:`Scenario`.
_FIELD_TYPES, _OPTIONAL = _table_fields()
#: Fields a caller may override (name, path and version come from the registry).
OVERRIDABLE = tuple(
    f.name for f in dataclasses.fields(Scenario) if f.name not in ("name", "path", "version")
) + ("ts",)


def _apply_overrides(base: Scenario, overrides: dict[str, Any]) -> Scenario:
    unknown = sorted(set(overrides) - set(OVERRIDABLE))
    if unknown:
        raise ScenarioError(
            f"unknown scenario option(s) {', '.join(unknown)}; accepted: {', '.join(OVERRIDABLE)}"
        )
    overrides = dict(overrides)
    if "ts" in overrides:
        controller = overrides.get("controller", base.controller)
        if not isinstance(controller, ControllerParameters):
            raise ScenarioError(f"controller = {shown(controller)}: must be a ControllerParameters")
        overrides["controller"] = controller.replace(ts=overrides.pop("ts"))
    return dataclasses.replace(base, **overrides)


# -- the registry --------------------------------------------------------------------------------

#: The accelerometer calibration error of sim2-sim4: r = (4 mm, -5 mm) in {s}, 2 degrees.
CALIBRATION_ERROR = Mounting(r=(0.004, -0.005), dphi=math.radians(2.0))
#: The model errors of sim2: +20 % stiffness, +50 % friction.
SIM2_MODEL_ERROR = ModelError(k_low=0.2, k_high=0.2, f_d=0.5, f_c=0.5)


@dataclass(frozen=True)
class ScenarioSpec:
    """A registry entry: name, version, description and the settings it fixes."""

    name: str
    version: int
    description: str
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.name}-v{self.version}"


_REALISTIC = dict(torque_ripple=TorqueRipple(), resolver_ripple=ResolverRipple(), noise=MeasurementNoise())

REGISTRY: dict[str, ScenarioSpec] = {
    spec.id: spec
    for spec in (
        ScenarioSpec(
            "sim1", 1,
            "No calibration error, no drift, no model errors; ripple and noise on.",
            dict(_REALISTIC),
        ),
        ScenarioSpec(
            "sim2", 1,
            "Calibration error (4 mm, -5 mm, 2 deg), drift 0.1 m/s^2, model errors "
            "(+20 % stiffness, +50 % friction) in the feed-forward; ripple and noise on.",
            dict(_REALISTIC, mounting=CALIBRATION_ERROR, drift=(0.1, 0.1), model_error=SIM2_MODEL_ERROR),
        ),
        ScenarioSpec(
            "sim3", 1,
            "Calibration error (4 mm, -5 mm, 2 deg), drift 0.1 m/s^2, no model errors; ripple and noise on.",
            dict(_REALISTIC, mounting=CALIBRATION_ERROR, drift=(0.1, 0.1)),
        ),
        ScenarioSpec(
            "sim4", 1,
            "Calibration error (4 mm, -5 mm, 2 deg), drift 0.2 m/s^2, no model errors; ripple and noise on.",
            dict(_REALISTIC, mounting=CALIBRATION_ERROR, drift=(0.2, 0.2)),
        ),
        ScenarioSpec(
            "sim5", 1,
            "sim4 with a drift that drifts: the offset 0.2 m/s^2 plus a random walk of "
            "0.05 m/s^2/sqrt(s) per axis (DriftWalk); ripple and noise on.",
            dict(_REALISTIC, mounting=CALIBRATION_ERROR, drift=(0.2, 0.2), drift_walk=DriftWalk()),
        ),
        ScenarioSpec(
            "ideal", 1,
            "Full model complexity, but no ripple, noise, disturbance, model error or "
            "accelerometer error: a check of the machinery (u_m equals tau_m).",
            {},
        ),
    )
}


def registered() -> list[ScenarioSpec]:
    """The latest version of every registered scenario, in registry order."""
    latest: dict[str, ScenarioSpec] = {}
    for spec in REGISTRY.values():
        if spec.name not in latest or spec.version > latest[spec.name].version:
            latest[spec.name] = spec
    return list(latest.values())


def _lookup(name: str) -> ScenarioSpec:
    if isinstance(name, str):
        if name in REGISTRY:
            return REGISTRY[name]
        for spec in registered():
            if spec.name == name:
                return spec
    names = ", ".join(s.name for s in registered())
    raise ScenarioError(f"unknown scenario {shown(name)}; accepted: {names} (or NAME-vN)")


def scenario(name: str, path: str | Path, *, seed: int = 0, **overrides: Any) -> Scenario:
    """Build a registered scenario on a path, with optional overrides of its fields.

    Parameters
    ----------
    name : str
        ``"sim1"``, ``"sim2"``, ``"sim3"``, ``"sim4"``, ``"sim5"``, ``"ideal"``, or a pinned ``"NAME-vN"``.
    path : str or Path
        ``"A"``-``"D"``, a CSV file ``t,x,z``, or a :class:`~flexarm.paths.Path`.
    seed : int
        Seed of the run's random streams.
    **overrides
        Any field of :class:`Scenario` (``robot=``, ``noise=None``, ``tcp_force=TcpForce()``,
        ...), and ``ts=`` for the sample period.

    Raises
    ------
    ScenarioError
        Unknown name or option, or an option of the wrong type.
    """
    spec = _lookup(name)
    base = Scenario(spec.name, get_path(path), seed=seed, version=spec.version, **spec.settings)
    return _apply_overrides(base, overrides) if overrides else base
