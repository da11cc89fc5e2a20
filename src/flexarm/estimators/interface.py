"""The estimator interface: what an estimator gets (:class:`EstimatorInput`), what it returns
(:class:`Estimate`) and the check of its return value (:func:`check_estimate`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..accelerometer import Mounting
from ..effects import MeasurementNoise
from ..errors import EstimatorError, shown
from ..parameters import ControllerParameters, RobotParameters, real_values

__all__ = ["EstimatorInput", "Estimate", "Estimator", "estimator_input", "check_estimate"]


def _frozen(a: object, shape: tuple[int, ...] | None = None) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    if shape is not None and out.shape != shape:
        raise EstimatorError(f"estimator input array has shape {out.shape}, expected {shape}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class EstimatorInput:
    """What the controller knows about a run: the only input an estimator gets.

    Arrays are read-only copies; ``n`` is the number of samples.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    ts : float
        Sample period [s].
    qm_meas : ndarray, shape (n, 2)
        Measured motor angles, motor side [rad] (noise and resolver ripple included).
    acc_meas : ndarray, shape (n, 2)
        Accelerometer measurement in its frame {s} (xs, zs) [m/s^2].
    tau_m : ndarray, shape (n, 2)
        Commanded motor torques (feed-forward + PID) [N m], held over each sample. The
        applied torque differs by the (unknown) torque ripple.
    qm_ref : ndarray, shape (n, 2)
        Motor angle reference, motor side [rad].
    tau_ffw : ndarray, shape (n, 2)
        Feed-forward torque [N m].
    qa_ref, qa_ref_dot, qa_ref_ddot : ndarray, shape (n, 2)
        Arm-angle reference and its first two time derivatives [rad/s^k].
    P_ref : ndarray, shape (n, 2)
        Reference tcp position in {b} (x, z) [m].
    model : RobotParameters
        The controller's model of the robot: the feed-forward's parameter set (the scenario's
        model errors and complexity switches applied), not the true robot.
    controller : ControllerParameters
        Sample period and PID gains.
    noise : MeasurementNoise
        The nominal measurement-noise levels (docs/model.md section 9), whatever the scenario really has.
    mounting : Mounting
        The nominal accelerometer mounting (at the tcp, aligned with link 2).
    drift : (float, float)
        The nominal accelerometer offset, (0, 0).
    """

    t: np.ndarray
    ts: float
    qm_meas: np.ndarray
    acc_meas: np.ndarray
    tau_m: np.ndarray
    qm_ref: np.ndarray
    tau_ffw: np.ndarray
    qa_ref: np.ndarray
    qa_ref_dot: np.ndarray
    qa_ref_ddot: np.ndarray
    P_ref: np.ndarray
    model: RobotParameters
    controller: ControllerParameters
    noise: MeasurementNoise
    mounting: Mounting
    drift: tuple[float, float]

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.t.size


@dataclass(frozen=True)
class Estimate:
    """An estimator's output.

    Attributes
    ----------
    P : array_like, shape (n, 2)
        Estimated tcp position in {b} (x, z) [m] at every sample.
    qa : array_like, shape (n, 2), optional
        Estimated arm angles [rad].
    P_cov : array_like, shape (n, 2, 2), optional
        Covariance of the tcp estimate at every sample [m^2]: symmetric, positive definite. Where
        given, scoring reports the normalised estimation error squared (NEES) and the fraction
        of samples within the 95 % ellipse, so that an estimator that claims more certainty than
        it has shows.
    """

    P: np.ndarray
    qa: np.ndarray | None = None
    P_cov: np.ndarray | None = None


#: The type of an estimator.
Estimator = Callable[[EstimatorInput], Estimate]


def estimator_input(ds, sc) -> EstimatorInput:  # noqa: ANN001 (xarray.Dataset, Scenario)
    """The controller's view of a run: a dataset from :func:`flexarm.simulate` and its scenario.

    Raises
    ------
    EstimatorError
        The dataset was not produced by this scenario (name, path, seed or length differ).
    """
    for key, want in (("scenario", sc.name), ("path", sc.path.name), ("seed", sc.seed)):
        got = ds.attrs.get(key)
        if got != want:
            raise EstimatorError(f"dataset has {key} = {shown(got)} but the scenario has {shown(want)}")
    model = sc.complexity.apply(sc.ffw_robot)  # the controller's model, as simulate builds it
    sample = sc.path.sample(model, sc.ts, limits=sc.limits)
    n = sample.t.size
    if ds.sizes.get("t") != n:
        raise EstimatorError(f"dataset has {ds.sizes.get('t')} samples, the scenario {n}")

    def signal(name: str) -> np.ndarray:
        values = ds[name].transpose("t", ...).values
        bad = ~np.isfinite(values).reshape(values.shape[0], -1).all(axis=1)
        if bad.any():  # a damaged or edited run: no estimator can say what it would have seen
            k = int(np.argmax(bad))
            raise EstimatorError(f"dataset's {name} is not finite at sample {k} (t = {k * sc.ts:.4f} s)")
        return _frozen(values, (n, 2))

    return EstimatorInput(
        t=_frozen(ds["t"].values, (n,)),
        ts=float(sc.ts),
        qm_meas=signal("qm_meas"),
        acc_meas=signal("acc_meas"),
        tau_m=signal("tau_m"),
        qm_ref=signal("qm_ref"),
        tau_ffw=signal("tau_ffw"),
        qa_ref=_frozen(sample.qa[0], (n, 2)),
        qa_ref_dot=_frozen(sample.qa[1], (n, 2)),
        qa_ref_ddot=_frozen(sample.qa[2], (n, 2)),
        P_ref=signal("P_ref"),
        model=model,
        controller=sc.controller,
        noise=MeasurementNoise(),
        mounting=Mounting(),
        drift=(0.0, 0.0),
    )


def check_estimate(est: object, n: int, name: str = "estimator") -> Estimate:
    """Validate an estimator's return value: an :class:`Estimate` with finite real arrays.

    ``P`` and ``qa`` must have shape (n, 2), ``P_cov`` (n, 2, 2), symmetric and positive
    definite at every sample.

    Raises
    ------
    EstimatorError
        Naming the estimator, the field and what is wrong (and the first bad sample).
    """
    if not isinstance(est, Estimate):
        raise EstimatorError(
            f"estimator {name!r} returned {type(est).__name__}, expected a flexarm.estimators.Estimate"
        )
    out = {}
    for field_name, shape in (("P", (n, 2)), ("qa", (n, 2)), ("P_cov", (n, 2, 2))):
        value = getattr(est, field_name)
        if value is None:
            if field_name == "P":
                raise EstimatorError(f"estimator {name!r} returned no P")
            out[field_name] = None
            continue
        out[field_name] = arr = _real_array(value, f"estimator {name!r}: Estimate.{field_name}")
        if arr.shape != shape:
            raise EstimatorError(
                f"estimator {name!r}: Estimate.{field_name} has shape {arr.shape}, expected {shape}"
            )
        bad = ~np.isfinite(arr).reshape(n, -1).all(axis=1)
        if bad.any():
            raise EstimatorError(
                f"estimator {name!r}: Estimate.{field_name} is not finite at sample {int(np.argmax(bad))}"
            )
    if out["P_cov"] is not None:
        _check_covariance(out["P_cov"], f"estimator {name!r}: Estimate.P_cov")
    return Estimate(**out)


def _real_array(value: object, what: str) -> np.ndarray:
    """``value`` as a float array; anything but real numbers (complex, booleans, strings) is an :class:`EstimatorError`."""
    try:
        return real_values(value)
    except TypeError as exc:
        raise EstimatorError(f"{what} is not real numbers: {exc}") from None


def _check_covariance(cov: np.ndarray, what: str) -> None:
    """Every (2, 2) block symmetric and positive definite, or an :class:`EstimatorError` naming the sample."""
    a, b, c, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1]
    scale = np.maximum(np.abs(a) + np.abs(d), np.finfo(float).tiny)
    asym = np.abs(b - c) > 1e-9 * scale
    if asym.any():
        raise EstimatorError(f"{what} is not symmetric at sample {int(np.argmax(asym))}")
    indefinite = ~((a > 0.0) & (a * d - b * c > 0.0))
    if indefinite.any():
        raise EstimatorError(f"{what} is not positive definite at sample {int(np.argmax(indefinite))}")
