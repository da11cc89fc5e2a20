"""A Gymnasium environment: learn a torque that helps the built-in PID track a path.

``import flexarm.gym`` registers ``flexarm/Tracking-v0`` (Gymnasium is an optional extra:
``pip install "flexarm[gym]"``)::

    import gymnasium
    import flexarm.gym  # noqa: F401  (registers the environment)

    env = gymnasium.make("flexarm/Tracking-v0", scenario="sim1", path="A")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

One episode is one run of the path (``n`` samples, ``n - 1`` steps). At step ``k`` the agent sees
the measurements of sample ``k`` and the references there, and its action adds a bounded
torque to what the built-in PID (:class:`flexarm.controllers.Pid`) and the feed-forward command
for that sample; the robot moves to sample ``k + 1``:

observation, float64, shape (12,)
    ``qm_meas`` (2, rad, motor side), ``acc_meas`` (2, m/s^2, in {s}), then the references at the
    sample: ``qm_ref`` (2, rad), ``tau_ffw`` (2, N m), ``qa_ref`` (2, rad), ``P_ref`` (2, m). Only
    what a real controller has (:mod:`flexarm.controllers`); float64 because a motor angle of
    hundreds of radians carries noise of 5e-5 rad.
action, float32, shape (2,), in [-1, 1]
    The added motor torques in units of ``max_torque`` [N m] (default 1 N m, about 5 % of the
    peak torques on paths A-D); values outside [-1, 1] are clipped.
reward
    Minus the true tcp error at the sample the step ends at, in millimetres:
    ``-1000 |P_{k+1} - P_ref_{k+1}|``. The true tcp is what the simulator knows, not the agent.
termination
    When the last sample is reached (the last sample's torque is then the PID's, so the run is
    complete), or if the robot diverges or leaves the observation bounds (reward
    :data:`DIVERGED_REWARD`, ``info["diverged"]`` says why). As Gymnasium's ``Env.step``
    documents, an ended episode needs ``reset()``: a further step raises :class:`ResetNeeded`;
    an action that is not two finite real numbers raises :class:`InvalidAction`.

A zero action gives the built-in PID's run: the true motion equals that of
``flexarm.simulate(flexarm.scenario(scenario, path, seed=s))`` to round-off after
``reset(seed=s)``. ``reset()`` without a seed draws the run's seed from the environment's
generator, so a seeded sequence of episodes is reproducible. ``render_mode="rgb_array"`` gives
frames of the arm (:class:`flexarm.plotting.ArmCanvas`); ``env.unwrapped.dataset()`` the
finished episode's signals.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:  # pragma: no cover (the extra is installed in the test environment)
    raise ImportError('flexarm.gym needs Gymnasium: pip install "flexarm[gym]"') from None

from . import kinematics
from .controllers import Pid, _real_pair
from .parameters import real_number
from .errors import ControllerError, ParameterError, SimulationError, shown
from .scenarios import scenario as make_scenario
from .stepping import Simulator

__all__ = ["TrackingEnv", "ENV_ID", "DIVERGED_REWARD", "InvalidAction", "ResetNeeded"]


class InvalidAction(gymnasium.error.InvalidAction, ControllerError):
    """An action that is not two finite real numbers (Gymnasium's error, and flexarm's ControllerError)."""


class ResetNeeded(gymnasium.error.ResetNeeded, ControllerError):
    """``step`` before ``reset`` or after the episode ended (Gymnasium's error, and flexarm's ControllerError)."""

#: The registered id.
ENV_ID = "flexarm/Tracking-v0"
#: The reward of a step at which the robot diverged: a 1 m tcp error, in mm.
DIVERGED_REWARD = -1000.0
#: Observation bounds: a few turns of the arm, 1000 g, far beyond any torque or position of a
#: run that has not diverged. A run that reaches them is ended as diverged.
_TURNS, _ACC, _TORQUE = 4.0, 1e4, 1e4


class TrackingEnv(gymnasium.Env):
    """Track a path: the built-in PID plus the agent's bounded torque (module docstring).

    Parameters
    ----------
    scenario : str
        A registered scenario (``"sim1"``, ..., see :func:`flexarm.scenario`).
    path : str or Path
        ``"A"``-``"D"``, a CSV file or a :class:`flexarm.Path`.
    max_torque : float
        Torque of an action of 1 [N m, motor side].
    render_mode : {None, "rgb_array"}
    **overrides
        Scenario options (``ts=``, ``noise=None``, ...), as for :func:`flexarm.scenario`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1000}  # one frame per 1 ms sample: real time

    def __init__(self, scenario: str = "sim1", path: Any = "A", *, max_torque: float = 1.0,
                 render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(f"render_mode = {shown(render_mode)}: accepted: None, 'rgb_array'")
        if not (math.isfinite(real_number(max_torque, "max_torque")) and max_torque > 0):
            raise ParameterError(f"max_torque = {shown(max_torque)}: must be a finite number > 0 (N m)")
        self._make = lambda seed: make_scenario(scenario, path, seed=seed, **overrides)
        self.render_mode = render_mode
        self.max_torque = float(max_torque)
        self._sim = Simulator(self._make(0))  # validates the scenario now; replaced by reset
        robot = self._sim.scenario.robot
        eta, reach = np.asarray(robot.eta), sum(robot.l)
        angle = 2 * np.pi * _TURNS
        high = np.concatenate((angle * eta, [_ACC, _ACC], angle * eta, [_TORQUE, _TORQUE], [angle, angle],
                               [reach, reach]))
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._pid = Pid()
        self._obs = None
        self._ended: str | None = None  # why the episode ended (a step needs a reset then)
        self._canvas = None
        self._trace: list[np.ndarray] = []

    # -- the episode ------------------------------------------------------------------------

    def _observation(self, obs, k: int) -> np.ndarray:  # noqa: ANN001 (controllers.Observation)
        c = self._sim.context
        return np.concatenate((obs.qm_meas, obs.acc_meas, c.qm_ref[k], c.tau_ffw[k], c.qa_ref[k], c.P_ref[k]))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # noqa: ANN201
        """Start an episode: the run of ``seed`` (drawn from the env's generator if None)."""
        super().reset(seed=seed)
        run_seed = seed if seed is not None else int(self.np_random.integers(2**63 - 1))
        self._sim = Simulator(self._make(run_seed))
        self._obs = self._sim.reset()
        self._ended = None
        self._pid.reset(self._sim.context)
        self._trace = [self._sim.truth().P]
        return self._observation(self._obs, 0), {"seed": run_seed, "k": 0, "t": 0.0}

    def step(self, action):  # noqa: ANN001, ANN201
        """Hold PID + feed-forward + ``max_torque * action`` over the current sample; observe the next.

        As Gymnasium's ``Env.step`` documents, an episode that has ended (``terminated``) needs
        :meth:`reset` before the next step.

        Raises
        ------
        ResetNeeded
            Called before :meth:`reset`, or after the episode ended (its last sample, or a divergence).
        InvalidAction
            An action that is not two finite real numbers (NaN, None, strings, booleans, complex
            numbers, another shape); finite values outside [-1, 1] are clipped.
        """
        if self._obs is None:
            raise ResetNeeded("Cannot call TrackingEnv.step() before calling reset()")
        sim = self._sim
        if self._ended is not None:
            raise ResetNeeded(f"Cannot call TrackingEnv.step() after the episode ended ({self._ended}): "
                              "call reset() to start a new one")
        k = sim.k
        a1, a2 = _real_pair(action, lambda: f"TrackingEnv.step at sample {k}", "2 numbers in [-1, 1] (action_space)",
                            verb="was given the action", error=InvalidAction).tolist()
        if not (math.isfinite(a1) and math.isfinite(a2)):
            raise InvalidAction(f"TrackingEnv.step at sample {k} was given the action {shown(action)}, which is not "
                                "finite; expected 2 numbers in [-1, 1] (action_space)")
        m = self.max_torque  # clipped to [-1, 1] on scalars: np.clip costs more than the rest of the check
        extra = np.array((m * min(max(a1, -1.0), 1.0), m * min(max(a2, -1.0), 1.0)))
        try:
            obs = sim._advance(self._pid.step(k, self._obs) + extra)
            if k + 2 == sim.n:  # the last sample's torque: the PID's, so the run is complete
                sim._advance(self._pid.step(k + 1, obs))
        except SimulationError as exc:
            self._ended = f"the robot diverged at sample {k}"
            return self._observation_failed(), DIVERGED_REWARD, True, False, {"k": k, "diverged": str(exc)}
        self._obs = obs
        truth = sim.truth()
        self._trace.append(truth.P)
        ob = self._observation(obs, k + 1)
        info: dict[str, Any] = {"k": k + 1, "t": (k + 1) * sim.scenario.ts}
        if sim.done:
            self._ended = f"its last sample, {k + 1}, was reached"
        if not self.observation_space.contains(ob):
            self._ended = info["diverged"] = f"the observation left its bounds at sample {k + 1}"
            return np.clip(ob, self.observation_space.low, self.observation_space.high), DIVERGED_REWARD, True, False, info
        reward = -1e3 * float(np.hypot(*(truth.P - sim.context.P_ref[k + 1])))
        return ob, reward, sim.done, False, info

    def _observation_failed(self) -> np.ndarray:
        return np.zeros(self.observation_space.shape)

    def dataset(self):  # noqa: ANN201
        """The finished episode's signals (as :func:`flexarm.simulate` returns them)."""
        return self._sim.dataset()

    # -- rendering --------------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """An RGB frame (height, width, 3) of the arm at the current sample (render_mode "rgb_array")."""
        if self.render_mode != "rgb_array":
            return None
        from .plotting import ArmCanvas, arm_elbow

        sim = self._sim
        robot = sim.scenario.robot
        if self._canvas is None:
            c = sim.context
            self._canvas = ArmCanvas(c.P_ref, arm_elbow(c.qa_ref, robot),
                                     title=f"flexarm/Tracking-v0: scenario {sim.scenario.name}, path {sim.scenario.path.name}")
        truth = sim.truth()
        q_motor = truth.qm / np.asarray(robot.eta)
        trace = np.array(self._trace) if self._trace else truth.P[None]
        self._canvas.draw(arm_elbow(truth.qa, robot), truth.P, arm_elbow(q_motor, robot),
                          kinematics.forward(q_motor, robot), trace, min(sim.k, sim.n - 1) * sim.scenario.ts)
        return self._canvas.rgb()

    def close(self) -> None:
        self._canvas = None


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="flexarm.gym:TrackingEnv")
