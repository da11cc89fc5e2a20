"""The plant sample by sample: :class:`Simulator` for external loops, and the controller loop.

``Simulator`` holds one run of a scenario: the true robot with its effects, integrated between
samples exactly as :func:`flexarm.simulate` does, and its sensors, all compiled
(:func:`flexarm._kernel.plant`, resumed once per sample). An external loop (a controller of
your own, a reinforcement-learning agent) drives it::

    sim = flexarm.Simulator(sc)
    obs = sim.reset()                        # the Observation of sample 0
    while not sim.done:
        obs = sim.step(my_torque(obs))       # hold the torque over the sample, observe the next
    ds = sim.dataset()                       # the same Dataset as flexarm.simulate returns

:func:`run_controller` is that loop with a :mod:`flexarm.controllers` controller in it: what
``flexarm.simulate(sc, controller=...)`` runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from . import _kernel, kinematics, plugins, simulation
from .controllers import ControllerContext, Observation, check_torque, resolve
from .corrections import Corrections
from .errors import ControllerError, ScenarioError, SimulationError, shown
from .scenarios import Scenario

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["Simulator", "Truth", "run_controller", "EXTERNAL"]

#: The ``controller`` attribute of a dataset from :meth:`Simulator.dataset`.
EXTERNAL = "external (flexarm.Simulator)"


class Truth(NamedTuple):
    """The true state of the robot at one sample: for scoring and drawing, never for a controller.

    Attributes
    ----------
    qa, qa_dot : ndarray, shape (2,)
        True arm angles [rad] and rates [rad/s].
    qm : ndarray, shape (2,)
        True motor angles, motor side [rad].
    P : ndarray, shape (2,)
        True tcp position in {b} [m].
    """

    qa: np.ndarray
    qa_dot: np.ndarray
    qm: np.ndarray
    P: np.ndarray


class _Plant:
    """The true robot and its sensors, one compiled resumption per sample (:func:`flexarm._kernel.plant`).

    Created, it measures sample 0; each :meth:`hold` writes the torques, resumes the compiled
    plant (the held torques over sample k, recorded with the applied torques and the arm's
    motion; the RK4 interval to sample k + 1; that sample's measurements) and checks its status.
    The controller sees the measurement record ``meas`` only, through read-only views
    (:meth:`observation`); its rows after the current sample are not written yet.
    """

    def __init__(self, prep: simulation.Prepared) -> None:
        sc = prep.scenario
        self.prep = prep
        p = _kernel.pack_robot(prep.robot)
        e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force, sc.path.duration)
        s = _kernel.pack_sensor(sc.mounting, prep.robot.g)
        n = prep.sample.t.size
        noise = np.empty((n, 6))
        noise[:, _kernel.QM_NOISE:_kernel.QM_NOISE + 2] = prep.qm_noise
        noise[:, _kernel.ACC_OFFSET:_kernel.ACC_OFFSET + 2] = np.asarray(sc.drift) + prep.acc_drift  # the drift and its walk
        noise[:, _kernel.ACC_NOISE:_kernel.ACC_NOISE + 2] = prep.acc_noise
        self.x = prep.x0.copy()  # the state of the current sample
        self.tau_m = np.zeros(2)
        self.out = np.zeros((_kernel.N_OUT, n, 2))
        meas = np.zeros((n, 4))
        seen = meas.view()
        seen.flags.writeable = False
        self._qm_seen = seen[:, _kernel.MEAS_QM:_kernel.MEAS_QM + 2]
        self._acc_seen = seen[:, _kernel.MEAS_ACC:_kernel.MEAS_ACC + 2]
        self.diverged: SimulationError | None = None
        self._next = _kernel.plant(self.x, self.tau_m, sc.ts, prep.n_sub, p, e, s, noise, self.out, meas).__next__
        self._resume(0)

    def _resume(self, k: int) -> None:
        """Run the compiled plant up to the measurement of sample k; a diverged state is a SimulationError.

        The plant ends at a divergence: a later call raises the same error again.
        """
        if self.diverged is not None:
            raise self.diverged
        status = self._next()
        if status != _kernel.OK:
            try:
                simulation._diverged(self.prep.scenario, status, k, self.x)
            except SimulationError as exc:
                self.diverged = exc
                raise

    def observation(self, k: int) -> Observation:
        return Observation._make((self._qm_seen[k], self._acc_seen[k]))  # _make: a third of the constructor's cost

    def hold(self, k: int, tau_m: np.ndarray) -> None:
        """Hold tau_m over sample k; measure sample k + 1 (if any)."""
        self.tau_m[0], self.tau_m[1] = tau_m[0], tau_m[1]
        self._resume(k + 1)


def _context(prep: simulation.Prepared) -> ControllerContext:
    """The controller's view of a prepared run (references, model, gains; no true signal)."""
    sc, sample = prep.scenario, prep.sample
    return ControllerContext(
        ts=float(sc.ts), t=sample.t, model=prep.ffw_robot, gains=sc.controller,
        qm_ref=prep.qm_ref, tau_ffw=prep.tau_ffw,
        qa_ref=sample.qa[0], qa_ref_dot=sample.qa[1], qa_ref_ddot=sample.qa[2], P_ref=sample.P[0],
        corrections=prep.corrections,
    )


class Simulator:
    """One run of a scenario, stepped sample by sample by an external loop.

    Parameters
    ----------
    sc : Scenario
        From :func:`flexarm.scenario`.
    corrections : Corrections, optional
        Per-sample corrections of the references (:mod:`flexarm.corrections`), included in
        :attr:`context`.

    Attributes
    ----------
    context : ControllerContext
        What a controller knows before the run (ts, the controller's model, gains, references).

    Notes
    -----
    :meth:`reset` returns the :class:`~flexarm.controllers.Observation` of sample 0; each
    :meth:`step` holds the given motor torques over the current sample and returns the next
    sample's observation. There are as many steps as samples: the torque of the last sample is
    recorded (``tau_m``, ``u_m``) and the step returns ``None``, and :attr:`done` is true. Fed
    with the built-in PID's torques, the run equals ``flexarm.simulate(sc)`` to round-off.
    """

    def __init__(self, sc: Scenario, *, corrections: Corrections | None = None) -> None:
        if not isinstance(sc, Scenario):
            raise ScenarioError(f"Simulator: {shown(sc)} is not a flexarm Scenario (build one with flexarm.scenario)")
        self._prep = simulation.prepare(sc, corrections)
        self.context = _context(self._prep)
        self._n = self.context.n
        self._plant: _Plant | None = None
        self._k = 0

    @property
    def scenario(self) -> Scenario:
        return self._prep.scenario

    @property
    def n(self) -> int:
        """Number of samples (and of steps) of the run."""
        return self._n

    @property
    def k(self) -> int:
        """The current sample: the one whose torque the next :meth:`step` takes."""
        return self._k

    @property
    def done(self) -> bool:
        """Whether every sample has had its torque (the run is complete)."""
        return self._plant is not None and self._k == self._n

    def reset(self) -> Observation:
        """Start (or restart) the run at the initial state; the observation of sample 0."""
        self._plant = _Plant(self._prep)
        self._k = 0
        return self._plant.observation(0)

    def step(self, tau_m: object) -> Observation | None:
        """Hold ``tau_m`` (motor torques [N m], shape (2,)) over the current sample.

        Returns the observation of the next sample, or ``None`` after the last sample.

        Raises
        ------
        ControllerError
            Called before :meth:`reset` or after the last sample, or a torque that is not two
            finite numbers.
        SimulationError
            The run diverged.
        """
        if self._plant is None:
            raise ControllerError("Simulator.step before reset(): call reset() first")
        if self.done:
            raise ControllerError(f"Simulator.step after the last sample ({self.n} samples): the run is done")
        tau = check_torque(tau_m, lambda: f"Simulator.step at sample {self._k} (t = {self._k * self.scenario.ts:.4f} s)")
        return self._advance(tau)

    def _advance(self, tau: np.ndarray) -> Observation | None:
        k = self._k + 1
        self._plant.hold(k - 1, tau)
        self._k = k
        return None if k == self._n else self._plant.observation(k)

    def truth(self) -> Truth:
        """The true state at the current sample (the last observed one).

        What no real controller has: for a reward or a picture (:mod:`flexarm.gym` uses it),
        not for control.
        """
        if self._plant is None:
            raise ControllerError("Simulator.truth before reset(): call reset() first")
        x = self._plant.x  # the state of the current sample (of the last one when done)
        qa = x[:2].copy()
        return Truth(qa, x[4:6].copy(), self._plant.out[_kernel.QM, min(self._k, self.n - 1)].copy(),
                     kinematics.forward(qa, self._prep.robot))

    def dataset(self) -> xr.Dataset:
        """The run's signals: the same Dataset as :func:`flexarm.simulate` (attribute ``controller`` aside).

        Raises
        ------
        ControllerError
            The run is not complete.
        """
        from .dataset import to_dataset

        return to_dataset(self._record(EXTERNAL))

    def _record(self, controller: str) -> simulation.Record:
        if not self.done:
            raise ControllerError(f"Simulator.dataset: the run is not complete (sample {self._k} of {self.n})")
        return simulation._signals(self._prep, *self._plant.out, controller=controller)


def run_controller(sc: Scenario, controller: object, *, corrections: Corrections | None = None) -> simulation.Record:
    """Run a scenario with a controller in the loop: the run's :class:`~flexarm.simulation.Record`
    (what ``simulate(sc, controller=...)`` makes its dataset of).

    Parameters
    ----------
    controller : controller, factory or str
        See :func:`flexarm.controllers.resolve`.

    Raises
    ------
    ControllerError
        The controller cannot be loaded, raises (in ``reset`` or ``step``), or returns
        something that is not two finite torques; the message names it and the sample.
    SimulationError
        The run diverged.
    """
    name, ctrl = resolve(controller)
    sim = Simulator(sc, corrections=corrections)
    label = f"controller {name!r}"
    with plugins.guard(f"{label} in reset(ctx)", ControllerError):
        ctrl.reset(sim.context)
    ts, step, k = sc.ts, ctrl.step, 0

    def where() -> str:
        return f"{label} at sample {k} (t = {k * ts:.4f} s)"

    guard = plugins.guard(where, ControllerError)
    obs = sim.reset()
    for k in range(sim.n):  # noqa: B007 (k is read by where())
        with guard:
            tau = step(k, obs)
        obs = sim._advance(check_torque(tau, where))
    return sim._record(name)
