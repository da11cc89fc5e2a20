"""Iterative learning control (ILC): learn reference corrections over repeated runs of a path.

:func:`ilc` runs a scenario's path again and again, each time with a new noise seed; after each
run it estimates the tcp path from what the controller knows (a named estimator of
:mod:`flexarm.estimators`), and updates :class:`~flexarm.corrections.Corrections` of the motor
reference and the feed-forward torque for the next run::

    res = flexarm.ilc(flexarm.scenario("sim1", "D"), iterations=10, estimator="ekf")
    print(res.table())

The learning law (:class:`LearningLaw`) is a plant-inversion ILC with a zero-phase Q filter,
in the form of Bristow, Tharayil and Alleyne, "A survey of iterative learning control", IEEE
Control Systems Magazine 26(3), 2006: ``u_{j+1} = Q [u_j + L e_j]``. Here the learnt signal
``u_j = a_j`` is a correction of the arm-angle reference and the plant inverse is the
feed-forward of docs/model.md section 7:

1. tcp error of run j, from the estimate: ``e_j = P_ref - P_hat_j`` (per sample, {b});
2. mapped to the arm angles through the inverse Jacobian at the reference (the controller's
   model): ``eps_j = J(qa_ref)^{-1} e_j``;
3. ``a_{j+1} = Q[a_j + gain * eps_j]``, ``Q`` a Butterworth low-pass of order ``order`` and
   cutoff ``cutoff`` run forward and backward (zero phase, magnitude squared:
   :func:`scipy.signal.filtfilt`);
4. the corrections are the feed-forward of the arm path ``qa_ref + a_{j+1}`` (its derivatives
   up to order 4 by central differences) minus that of ``qa_ref``: the change of the motor
   reference (through the gear and the predicted spring deflection) and of the feed-forward
   torque that the controller's model says the corrected arm motion needs.

``LearningLaw(inverse="gear")`` is the simple baseline instead of step 4: a P-type ILC of the
motor reference alone, ``qm_ref + eta a_{j+1}``, left to the PID to follow (no torque
correction). Its loop (the PID's bandwidth, a few hertz) is slow, so it must learn below about
10 Hz, where the feed-forward inverse learns up to 20 Hz (benchmarks/RESULTS.md).

Without model error ``eps -> 0`` in about ``1/gain`` runs, down to what the estimator cannot
see; with a wrong model (sim2) the inverse is wrong too, and the Q filter's cutoff keeps the
learning stable where the model is poor. ``estimator="truth"`` learns from the true tcp
position instead: a comparison of what perfect knowledge would give, not something a real
controller can do, and labelled so in every output.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from . import estimators, kinematics, simulation
from .corrections import Corrections
from .errors import FlexarmError, ParameterError, shown
from .feedforward import FeedForward, feedforward
from .parameters import RobotParameters, real_number
from .paths import PathSample
from .scenarios import Scenario

__all__ = ["ilc", "LearningLaw", "Q_DC_TOLERANCE", "IlcResult", "corrections_for", "iteration_seed", "TRUTH", "TRUTH_LABEL",
           "COLUMNS", "MAX_ITERATIONS"]

#: The estimator name that learns from the simulated true tcp position (a comparison only).
TRUTH = "truth"
#: How the truth option is labelled in tables, files and figures.
TRUTH_LABEL = "truth (the simulated true tcp: a comparison, not available to a real controller)"
#: Columns of :meth:`IlcResult.rows` and of the CSV written by ``flexarm ilc --out``.
COLUMNS = ("iteration", "seed", "estimator", "est_rms_mm", "est_max_mm", "true_rms_mm", "true_max_mm")
#: Most learning updates of one :func:`ilc` (``iterations``): the learning converges in about
#: ``1 / gain`` runs (the predefined paths reach their floor within 10 at the default gain 0.5),
#: so 1000 is enough for a gain of 0.001; on a predefined path that is 1001 runs of about 0.2 s
#: each (3-4 minutes) and 2 x 1001 x 3300 recorded errors (53 MB).
MAX_ITERATIONS = 1000
#: Derivatives of the arm-reference correction the feed-forward needs (docs/model.md section 7).
_ORDER = 4


#: How far the Q filter's gain at 0 Hz may be from 1: a Butterworth filter in transfer-function
#: form loses its digits as its cutoff falls towards 0 Hz (below about 7.6e-5 of the Nyquist
#: frequency at order 2, 0.0093 at order 4, 0.071 at order 8; measured 2026-12-24), and at
#: 1e-300 Hz scipy's filtfilt failed with a LinAlgError. The default law (order 2, 20 Hz at 1 ms)
#: is off by 3e-16.
Q_DC_TOLERANCE = 1e-9


@dataclass(frozen=True)
class LearningLaw:
    """The ILC update ``a_{j+1} = Q[a_j + gain * J^{-1} (P_ref - P_hat_j)]`` (module docstring).

    Attributes
    ----------
    gain : float
        Learning gain ``gamma`` in (0, 1]: the fraction of the seen error corrected per run.
        Smaller learns slower and averages more noise (the estimator's error of each run).
    cutoff : float
        Cutoff frequency of the Q filter [Hz]: corrections above it are not learnt. It must
        stay below where the controller's model is wrong in phase (the flexible modes are at
        about 10 and 19 Hz) and below the Nyquist frequency of the run.
    order : int
        Order of the Butterworth Q filter (run twice: zero phase, the magnitude squared).
    inverse : {"feedforward", "gear"}
        How the arm-angle correction becomes corrections of the references: through the
        feed-forward (the model inverse, both references) or through the gear alone (the
        motor reference only: the P-type baseline).
    """

    gain: float = 0.5
    cutoff: float = 20.0
    order: int = 2
    inverse: Literal["feedforward", "gear"] = "feedforward"

    def __post_init__(self) -> None:
        for name in ("gain", "cutoff"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(real_number(v, f"LearningLaw.{name}")):
                raise ParameterError(f"LearningLaw.{name} = {shown(v)}: must be a finite number")
            object.__setattr__(self, name, float(v))
        if not 0.0 < self.gain <= 1.0:
            raise ParameterError(f"LearningLaw.gain = {shown(self.gain)}: must be in (0, 1]")
        if not self.cutoff > 0.0:
            raise ParameterError(f"LearningLaw.cutoff = {shown(self.cutoff)} Hz: must be > 0")
        if isinstance(self.order, bool) or not isinstance(self.order, int) or not 1 <= self.order <= 8:
            raise ParameterError(f"LearningLaw.order = {shown(self.order)}: must be an integer in 1..8")
        if self.inverse not in ("feedforward", "gear"):
            raise ParameterError(f"LearningLaw.inverse = {shown(self.inverse)}: must be 'feedforward' or 'gear'")

    def q_filter(self, x: np.ndarray, ts: float) -> np.ndarray:
        """The zero-phase Q filter along time (axis 0) of samples ``ts`` apart [s].

        The cutoff must lie below the Nyquist frequency ``1 / (2 ts)`` and high enough that the
        filter's gain at 0 Hz, ``sum(b) / sum(a)``, is 1 within :data:`Q_DC_TOLERANCE`.

        Raises
        ------
        ParameterError
            The cutoff is outside that range.
        """
        nyquist = 0.5 / ts
        if not self.cutoff < nyquist:
            raise ParameterError(f"LearningLaw.cutoff = {self.cutoff:g} Hz: must be below the Nyquist frequency {nyquist:g} Hz")
        from scipy import signal  # imported here: scipy.signal takes longer to import than flexarm

        b, a = signal.butter(self.order, self.cutoff, fs=1.0 / ts)
        with np.errstate(all="ignore"):  # a cutoff of 1e-300 Hz: b is zero, the gain 0 or nan
            dc = float(np.sum(b) / np.sum(a))
        if not abs(dc - 1.0) <= Q_DC_TOLERANCE:
            raise ParameterError(
                f"LearningLaw.cutoff = {self.cutoff:g} Hz: too low for a Q filter of order {self.order} at Ts = {ts:g} s "
                f"(its gain at 0 Hz is {dc:.6g}, not 1 within {Q_DC_TOLERANCE:g}: the filter's coefficients lose their "
                "digits); raise the cutoff or lower the order"
            )
        return signal.filtfilt(b, a, x, axis=0)

    def update(self, a: np.ndarray, P_ref: np.ndarray, P_hat: np.ndarray, J: np.ndarray, ts: float) -> np.ndarray:
        """The next arm-angle correction [rad], shape (n, 2).

        Parameters
        ----------
        a : ndarray, shape (n, 2)
            This run's arm-angle correction [rad].
        P_ref, P_hat : ndarray, shape (n, 2)
            Reference and estimated tcp position in {b} [m].
        J : ndarray, shape (n, 2, 2)
            Jacobian at the reference arm angles (the controller's model) [m/rad].
        ts : float
            Sample period [s].
        """
        eps = np.linalg.solve(J, (P_ref - P_hat)[..., None])[..., 0]
        return self.q_filter(a + self.gain * eps, ts)


def corrections_for(a: np.ndarray, sample: PathSample, planned: FeedForward, model: RobotParameters,
                    ts: float, inverse: Literal["feedforward", "gear"] = "feedforward") -> Corrections:
    """The corrections that move the arm reference by ``a``, by the controller's model.

    ``inverse="feedforward"``: the feed-forward (docs/model.md section 7) of ``qa_ref + a``
    minus that of ``qa_ref``, the derivatives of ``a`` (up to order 4) by second-order central
    differences. ``inverse="gear"``: the motor reference moved by ``eta a``, nothing else.

    Parameters
    ----------
    a : ndarray, shape (n, 2)
        Arm-angle correction [rad] (smooth: the output of the Q filter).
    sample : PathSample
        The planned path.
    planned : FeedForward
        The feed-forward of the planned path (``feedforward(sample, model, ts)``).
    model : RobotParameters
        The controller's model (the feed-forward's parameter set).
    ts : float
        Sample period [s].
    inverse : {"feedforward", "gear"}
        See :class:`LearningLaw`.
    """
    if inverse == "gear":
        return Corrections(qm_ref=np.asarray(model.eta) * a)
    d = [a]
    for _ in range(_ORDER):
        d.append(np.gradient(d[-1], ts, axis=0, edge_order=2))
    moved = feedforward(PathSample(sample.t, sample.qa + np.stack(d), sample.P), model, ts)
    return Corrections(qm_ref=moved.qm_ref - planned.qm_ref, tau_ffw=moved.tau_ffw - planned.tau_ffw)


def iteration_seed(seed: int, iteration: int) -> int:
    """The noise seed of ILC iteration ``iteration`` of a scenario with seed ``seed``.

    Iteration 0 is the scenario's own run; later ones get seeds spawned from it
    (``numpy.random.SeedSequence(seed, spawn_key=(iteration,))``), so every run has new noise
    and the whole sequence is reproducible.
    """
    if iteration == 0:
        return seed
    ss = np.random.SeedSequence(seed, spawn_key=(iteration,))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class IlcResult:
    """The runs of :func:`ilc`: errors per iteration and the learnt corrections.

    Attributes
    ----------
    scenario : str
    path : str
    estimator : str
        Name of the estimator learnt from (``"truth"``: the true tcp, a comparison only).
    law : LearningLaw
    seeds : tuple of int
        Noise seed of each run (iteration 0 is the scenario's own).
    t : ndarray, shape (n,)
        Sample times [s].
    true_error, est_error : ndarray, shape (iterations + 1, n)
        Distance of the true and of the estimated tcp from the reference at every sample of
        every run [m].
    corrections : Corrections
        The corrections learnt from the last run (those the next run would use).
    """

    scenario: str
    path: str
    estimator: str
    law: LearningLaw
    seeds: tuple[int, ...]
    t: np.ndarray
    true_error: np.ndarray
    est_error: np.ndarray
    corrections: Corrections = field(repr=False)

    @property
    def is_truth(self) -> bool:
        """Whether the learning used the true tcp (not available to a real controller)."""
        return self.estimator == TRUTH

    @property
    def label(self) -> str:
        """The estimator as labelled in outputs (the truth option says what it is)."""
        return TRUTH_LABEL if self.is_truth else self.estimator

    @property
    def iterations(self) -> int:
        """Learning updates done: the runs less one (fewer than asked if the learning was stopped)."""
        return len(self.seeds) - 1

    def row(self, j: int) -> dict[str, object]:
        """The row of run ``j``, keys :data:`COLUMNS`: RMS and maximum tcp errors [mm], estimated and true."""
        rms = lambda e: float(np.sqrt(np.mean(e**2)) * 1e3)  # noqa: E731
        est, true = self.est_error[j], self.true_error[j]
        return {"iteration": j, "seed": self.seeds[j], "estimator": self.estimator,
                "est_rms_mm": rms(est), "est_max_mm": float(est.max() * 1e3),
                "true_rms_mm": rms(true), "true_max_mm": float(true.max() * 1e3)}

    def rows(self) -> list[dict[str, object]]:
        """One row per run (:meth:`row`)."""
        return [self.row(j) for j in range(len(self.seeds))]

    def reduction(self) -> float:
        """True tcp RMS error of the first run over that of the last."""
        rows = self.rows()
        return rows[0]["true_rms_mm"] / rows[-1]["true_rms_mm"]

    def table(self) -> str:
        """The rows as an aligned text table: :meth:`table_head`, a :meth:`table_line` per run,
        :meth:`table_foot` (the parts, for printing each run as it finishes)."""
        return "\n".join([*self.table_head(), *map(self.table_line, self.rows()), self.table_foot()])

    def table_head(self) -> list[str]:
        """The lines of :meth:`table` before the runs: what was learnt, the law, the column names."""
        return [f"ILC on scenario {self.scenario}, path {self.path}; learnt from: {self.label}",
                f"law: gain {self.law.gain:g}, Q filter cutoff {self.law.cutoff:g} Hz (order {self.law.order}, "
                f"zero phase), inverse through the {self.law.inverse}",
                f"{'iteration':>9} {'seed':>20} {'estimated rms / max [mm]':>26} {'true rms / max [mm]':>22}"]

    @staticmethod
    def table_line(r: dict[str, object]) -> str:
        """The line of :meth:`table` of a :meth:`row`."""
        est = f"{r['est_rms_mm']:.4f} / {r['est_max_mm']:.4f}"
        true = f"{r['true_rms_mm']:.4f} / {r['true_max_mm']:.4f}"
        return f"{r['iteration']:>9} {r['seed']:>20} {est:>26} {true:>22}"

    def table_foot(self) -> str:
        """The last line of :meth:`table`: the reduction of the true error."""
        return f"true rms error reduced {self.reduction():.2f}x over {self.iterations} iteration(s)"

    def write_csv(self, out: str | os.PathLike) -> Path:
        """Write :meth:`rows` as CSV with the columns :data:`COLUMNS` (atomically)."""
        from .io import atomic_path

        out = Path(out)
        with atomic_path(out) as tmp:
            with open(tmp, "w", encoding="utf-8", newline="") as fh:
                if self.is_truth:
                    fh.write(f"# estimator = {TRUTH_LABEL}\n")
                w = csv.writer(fh)
                w.writerow(COLUMNS)
                for r in self.rows():
                    w.writerow([r[c] if not isinstance(r[c], float) else repr(r[c]) for c in COLUMNS])
        return out


def ilc(
    sc: Scenario,
    *,
    iterations: int = 10,
    estimator: str = "ekf",
    law: LearningLaw = LearningLaw(),
    controller: object = None,
    on_iteration: Callable[[IlcResult], object] | None = None,
) -> IlcResult:
    """Learn corrections of the references over repeated runs of a scenario's path.

    Parameters
    ----------
    sc : Scenario
        The scenario; its seed is iteration 0's, later iterations get spawned seeds
        (:func:`iteration_seed`).
    iterations : int
        Learning updates; ``iterations + 1`` runs (iteration 0 without corrections).
    estimator : str or callable
        The estimator whose tcp estimate is learnt from (a name or ``module:callable`` of
        :func:`flexarm.estimators.resolve`), or ``"truth"`` for the true tcp (a comparison).
    law : LearningLaw
        Gain and Q filter.
    controller : optional
        The controller of every run (``None``: the built-in PID; see :func:`flexarm.simulate`).
    on_iteration : callable, optional
        Called after every run with the result so far (runs 0..j, the corrections learnt from
        run j): so that a caller keeps what is done if a later run fails or is interrupted
        (``flexarm ilc`` prints each run and rewrites its ``--out`` table).

    Returns
    -------
    IlcResult

    Raises
    ------
    ParameterError
        ``iterations`` not an integer in 0..:data:`MAX_ITERATIONS`, or a bad law for this
        sample period.
    EstimatorError, ControllerError
        The estimator or the controller cannot be loaded, or fails (the message names the
        iteration).
    SimulationError
        A run diverged (the message names the iteration).
    """
    if (isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer))
            or not 0 <= iterations <= MAX_ITERATIONS):
        raise ParameterError(f"iterations = {shown(iterations)}: must be an integer in 0..{MAX_ITERATIONS} "
                             "(the learning converges in about 1 / gain runs)")
    if not isinstance(law, LearningLaw):
        raise ParameterError(f"law = {shown(law)}: must be a flexarm.learning.LearningLaw")
    name, f = (TRUTH, None) if estimator == TRUTH else estimators.resolve(estimator)
    prep = simulation.prepare(sc)
    law.q_filter(np.zeros((prep.sample.t.size, 2)), sc.ts)  # refuse a bad cutoff before any run
    model, sample, ts = prep.ffw_robot, prep.sample, sc.ts
    J = kinematics.jacobian(sample.qa[0], model)
    P_ref = sample.P[0]
    a = np.zeros_like(P_ref)
    corrections = None
    t = sample.t.copy()
    seeds: list[int] = []
    true_err, est_err = np.empty((2, iterations + 1, t.size))
    result = None
    for j in range(iterations + 1):
        sc_j = sc.replace(seed=iteration_seed(sc.seed, j))
        try:
            ds = simulation.simulate(sc_j, controller=controller, corrections=corrections)
            P = ds["P"].transpose("t", "axis").values
            if f is None:
                P_hat = P
            else:
                P_hat = estimators.run_estimator(f, estimators.estimator_input(ds, sc_j), name).P
        except FlexarmError as exc:
            raise type(exc)(f"ILC iteration {j}: {exc}") from exc
        seeds.append(sc_j.seed)
        true_err[j] = np.hypot(*(P - P_ref).T)
        est_err[j] = np.hypot(*(P_hat - P_ref).T)
        a = law.update(a, P_ref, P_hat, J, ts)
        corrections = corrections_for(a, sample, prep.ff, model, ts, law.inverse)
        # runs 0..j: views of rows that later runs do not write
        result = IlcResult(sc.name, sc.path.name, name, law, tuple(seeds), t, true_err[: j + 1], est_err[: j + 1],
                           corrections)
        if on_iteration is not None:
            on_iteration(result)
    return result

