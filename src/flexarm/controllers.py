"""Controllers in the loop: the interface, what a controller sees, and the built-in PID.

A controller is any object with two methods (:class:`Controller`)::

    class Mine:
        def reset(self, ctx):        # once per run: a ControllerContext
            ...
        def step(self, k, obs):      # every sample k: an Observation
            return tau_m             # commanded motor torques [N m], shape (2,), held over the sample

It sees only what a real robot controller sees, causally: the :class:`ControllerContext` (the
sample period, the controller's model of the robot, the gains and the whole planned
reference) and, at sample ``k``, the :class:`Observation` of that sample (the measured motor
angles and the accelerometer reading, never a true signal). Run one with
``flexarm.simulate(sc, controller=Mine())`` (``controller=None`` keeps the compiled PID), or
drive the plant from your own loop with :class:`flexarm.Simulator`.

Whatever goes wrong in a controller (it raises, calls ``sys.exit``, returns the wrong type or
shape or a non-finite torque) stops the run with a :class:`~flexarm.errors.ControllerError`
naming the controller, the sample and the problem.

Built in (:data:`CONTROLLERS`): ``"pid"``, :class:`Pid`, the diagonal PID of docs/model.md
section 8 in Python, with the compiled kernel's arithmetic (a run through this interface equals
the compiled default to round-off).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from . import plugins
from .corrections import Corrections
from .errors import ControllerError, FlexarmError
from .parameters import ControllerParameters, RobotParameters, real_values

__all__ = [
    "Controller",
    "ControllerContext",
    "Observation",
    "Pid",
    "CONTROLLERS",
    "resolve",
    "check_torque",
]


class Observation(NamedTuple):
    """What the controller measures at one sample (read-only arrays).

    In a run, they are views of the run's record of measurements (nothing else; its rows after
    the current sample are not written yet, and a sample's row is written once, so a kept
    observation does not change).

    Attributes
    ----------
    qm_meas : ndarray, shape (2,)
        Measured motor angles, motor side [rad] (noise and resolver ripple included).
    acc_meas : ndarray, shape (2,)
        Accelerometer reading in its frame {s} (xs, zs) [m/s^2] (noise, drift and calibration
        error included). The arm's acceleration does not depend on the motor torque of the
        same instant, so this reading exists before the controller computes its torque.
    """

    qm_meas: np.ndarray
    acc_meas: np.ndarray


@dataclass(frozen=True)
class ControllerContext:
    """What a controller knows before a run: handed to ``reset`` once per run.

    Arrays are read-only, one row per sample; ``n`` is the number of samples.

    Attributes
    ----------
    ts : float
        Sample period [s].
    t : ndarray, shape (n,)
        Sample times [s].
    model : RobotParameters
        The controller's model of the robot: the feed-forward's parameter set (the scenario's
        model errors and complexity switches applied), not the true robot.
    gains : ControllerParameters
        The scenario's PID gains (and sample period).
    qm_ref : ndarray, shape (n, 2)
        Motor reference to track, motor side [rad]: the feed-forward's plus the run's
        corrections (``corrections``), if any.
    tau_ffw : ndarray, shape (n, 2)
        Feed-forward torque [N m]: the feed-forward's plus the run's corrections, if any.
    qa_ref, qa_ref_dot, qa_ref_ddot : ndarray, shape (n, 2)
        Arm-angle reference and its first two time derivatives [rad/s^k] (the planned path).
    P_ref : ndarray, shape (n, 2)
        Reference tcp position in {b} (x, z) [m] (the planned path).
    corrections : Corrections or None
        The run's corrections (already included in ``qm_ref`` and ``tau_ffw``).
    """

    ts: float
    t: np.ndarray
    model: RobotParameters
    gains: ControllerParameters
    qm_ref: np.ndarray
    tau_ffw: np.ndarray
    qa_ref: np.ndarray
    qa_ref_dot: np.ndarray
    qa_ref_ddot: np.ndarray
    P_ref: np.ndarray
    corrections: Corrections | None = None

    def __post_init__(self) -> None:
        for name in ("t", "qm_ref", "tau_ffw", "qa_ref", "qa_ref_dot", "qa_ref_ddot", "P_ref"):
            a = np.array(getattr(self, name), dtype=float, copy=True)
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.t.size


@runtime_checkable
class Controller(Protocol):
    """The controller interface: ``reset(ctx)`` once per run, then ``step(k, obs)`` every sample."""

    def reset(self, ctx: ControllerContext) -> None:
        """Prepare a run (called once, before sample 0)."""

    def step(self, k: int, obs: Observation) -> ArrayLike:
        """The commanded motor torques [N m], shape (2,), for sample ``k``, held over the sample."""


class Pid:
    """The built-in diagonal PID of docs/model.md section 8, as a controller.

    At each sample ``k``, per joint on the motor side::

        e_k   = qm_ref_k - qm_meas_k
        tau_m = tau_ffw_k + Kp e_k + Ki (sum_{i<=k} e_i) Ts + Kd (e_k - e_{k-1}) / Ts

    with ``e_{-1} = e_0`` (no derivative kick at the start). The arithmetic is the compiled
    kernel's, operation for operation, so a run through the controller interface equals the
    compiled default to round-off.

    Parameters
    ----------
    gains : ControllerParameters, optional
        The gains; default the run's (``ctx.gains``). The sample period of the law is always
        the run's (``ctx.ts``) once :meth:`reset` has been called.
    """

    def __init__(self, gains: ControllerParameters | None = None) -> None:
        if gains is not None and not isinstance(gains, ControllerParameters):
            raise ControllerError(f"Pid gains = {gains!r}: must be a ControllerParameters")
        self.gains = gains
        self._qm_ref: list[list[float]] = []
        self._tau_ffw: list[list[float]] = []
        if gains is not None:
            self._start(gains, gains.ts)

    def _start(self, gains: ControllerParameters, ts: float) -> None:
        self._kp, self._ki, self._kd = gains.Kp, gains.Ki, gains.Kd
        self._ts = ts
        self._e_sum = [0.0, 0.0]
        self._e_prev: tuple[float, float] | None = None

    def reset(self, ctx: ControllerContext) -> None:
        """Start a run: the gains (own or the run's), zero error sum, the references."""
        self._start(self.gains if self.gains is not None else ctx.gains, ctx.ts)
        self._qm_ref = ctx.qm_ref.tolist()  # Python floats: the per-sample law runs on scalars
        self._tau_ffw = ctx.tau_ffw.tolist()

    def step(self, k: int, obs: Observation) -> np.ndarray:
        """The commanded torques at sample ``k`` from the measured motor angles."""
        m1, m2 = obs.qm_meas.tolist()
        r1, r2 = self._qm_ref[k]
        return self._law(r1 - m1, r2 - m2, self._tau_ffw[k])

    def update(self, qm_ref: ArrayLike, qm_meas: ArrayLike, tau_ffw: ArrayLike) -> np.ndarray:
        """One sample of the law: references and measurement in, torques [N m] out (updates the state).

        For a loop of your own, without a context (gains as given to the constructor).
        """
        if not hasattr(self, "_ts"):
            raise ControllerError("Pid.update before reset: give the gains to Pid(gains) or call reset(ctx)")
        return self._law(float(qm_ref[0]) - float(qm_meas[0]), float(qm_ref[1]) - float(qm_meas[1]),
                         (float(tau_ffw[0]), float(tau_ffw[1])))

    def _law(self, e1: float, e2: float, tau_ffw: tuple[float, float] | list[float]) -> np.ndarray:
        """The law on the errors of the two joints (the kernel's arithmetic, :func:`flexarm._kernel.pid`)."""
        kp, ki, kd, ts = self._kp, self._ki, self._kd, self._ts
        e_sum = self._e_sum
        p1, p2 = (e1, e2) if self._e_prev is None else self._e_prev  # no derivative kick at sample 0
        e_sum[0] += e1
        e_sum[1] += e2
        self._e_prev = (e1, e2)
        return np.array((tau_ffw[0] + kp[0] * e1 + ki[0] * e_sum[0] * ts + kd[0] * (e1 - p1) / ts,
                         tau_ffw[1] + kp[1] * e2 + ki[1] * e_sum[1] * ts + kd[1] * (e2 - p2) / ts))


#: Built-in controllers by name: factories called with no arguments.
CONTROLLERS: dict[str, Callable[[], Controller]] = {"pid": Pid}


def _is_controller(obj: object) -> bool:
    return not isinstance(obj, type) and callable(getattr(obj, "reset", None)) and callable(getattr(obj, "step", None))


def resolve(spec: str | Controller | Callable[[], Controller]) -> tuple[str, Controller]:
    """``(name, controller)`` for a built-in name, a ``"module:factory"`` string, a factory or a controller.

    A string names a built-in (:data:`CONTROLLERS`) or a factory ``module:attr`` (modules are
    found in the current directory first, then on ``sys.path``: :func:`flexarm.plugins.load`);
    a factory (a class or a function) is called with no arguments and must return a
    controller; an object with ``reset`` and ``step`` methods is the controller itself.

    Raises
    ------
    ControllerError
        Unknown name, a module that cannot be imported, a missing attribute, a factory that
        fails or returns something without ``reset(ctx)`` and ``step(k, obs)``.
    """
    if _is_controller(spec):
        return type(spec).__name__, spec  # type: ignore[return-value]
    name, factory = plugins.load(spec, kind="controller", builtins=CONTROLLERS, error=ControllerError)
    with plugins.guard(f"controller factory {name!r}", ControllerError):
        controller = factory()
    if not _is_controller(controller):
        raise ControllerError(
            f"controller factory {name!r} returned {type(controller).__name__}, which has no "
            "reset(ctx) and step(k, obs) methods"
        )
    return name, controller


def check_torque(value: object, who: str | Callable[[], str]) -> np.ndarray:
    """A controller's output as a float array of shape (2,) with finite values.

    ``who`` names the controller and the sample for the message (a string, or a function
    returning one, called only when the output is refused). Accepted: real numbers (integers
    or floats, Python's or NumPy's); refused, never coerced: strings, booleans, complex
    numbers (whose imaginary part would be lost), objects that are not numbers.

    Raises
    ------
    ControllerError
        Not real numbers, a shape other than (2,), or a value that is not finite (or too large
        for a float).
    """
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (2,):
        tau = value
    else:
        tau = _real_pair(value, who)
    if not (math.isfinite(tau[0]) and math.isfinite(tau[1])):
        raise ControllerError(f"{_text(who)} returned a non-finite torque [{float(tau[0])!r}, {float(tau[1])!r}] N m")
    return tau


def _real_pair(value: object, who: str | Callable[[], str], expected: str = "2 motor torques [N m]", *,
               verb: str = "returned", error: type[FlexarmError] = ControllerError) -> np.ndarray:
    """``value`` as two float64 numbers (any real numeric type), or ``error``: "{who} {verb} ...; expected {expected}"."""
    try:
        a = real_values(value)
    except TypeError as exc:
        raise error(f"{_text(who)} {verb} {exc}; expected {expected} as real numbers") from None
    if a.shape != (2,):
        raise error(f"{_text(who)} {verb} shape {a.shape}; expected {expected} as real numbers, shape (2,): one per joint")
    return a


def _text(who: str | Callable[[], str]) -> str:
    return who() if callable(who) else who
