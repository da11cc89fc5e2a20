"""The Gymnasium environment flexarm/Tracking-v0: the checker, seeding, the zero action, rewards, frames."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import flexarm  # noqa: E402
import flexarm.gym as fgym  # noqa: E402
from flexarm import metrics, paths  # noqa: E402
from flexarm.controllers import Pid  # noqa: E402

#: A short path: 351 samples.
SHORT = paths.cartesian_path([(1.30, 0.80), (1.40, 0.92)], [0.25], hold=(0.05, 0.05), name="short")


def make(**kw):
    return gymnasium.make(fgym.ENV_ID, scenario=kw.pop("scenario", "sim1"), path=kw.pop("path", SHORT), **kw)


def episode(env, seed, actions=None):
    obs, info = env.reset(seed=seed)
    out = {"obs": [obs], "reward": [], "info": [info]}
    k, done = 0, False
    while not done:
        a = np.zeros(2, dtype=np.float32) if actions is None else actions[k]
        obs, r, done, truncated, info = env.step(a)
        assert not truncated
        out["obs"].append(obs)
        out["reward"].append(r)
        out["info"].append(info)
        k += 1
    return {key: np.array(v) if key != "info" else v for key, v in out.items()}


def test_checker_passes_without_warnings():
    env = make(render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_zero_action_is_the_built_in_run():
    """reset(seed=s) and zero actions: the true motion of simulate(scenario(..., seed=s)) to round-off."""
    env = make(scenario="sim2")
    ep = episode(env, seed=7)
    ds = env.unwrapped.dataset()
    ref = flexarm.simulate(flexarm.scenario("sim2", SHORT, seed=7))
    assert np.abs(ds["P"].values - ref["P"].values).max() <= 1e-12
    for name in ("qa", "qa_dot", "qa_ddot", "qm", "qm_meas", "tau_m", "u_m", "acc", "acc_meas"):
        np.testing.assert_allclose(ds[name].values, ref[name].values, rtol=1e-12, atol=1e-12, err_msg=name)
    n = ref.sizes["t"]
    assert len(ep["reward"]) == n - 1  # one step per sample but the last
    # reward: minus the true tcp error at the sample the step ends at, in mm
    np.testing.assert_allclose(ep["reward"], -1e3 * metrics.tcp_error(ref).values[1:], rtol=1e-12, atol=1e-15)
    # observation: the measurements and the references at the sample
    o = ep["obs"]
    for sl, name in ((slice(0, 2), "qm_meas"), (slice(2, 4), "acc_meas"), (slice(4, 6), "qm_ref"),
                     (slice(6, 8), "tau_ffw"), (slice(8, 10), "qa_ref"), (slice(10, 12), "P_ref")):
        np.testing.assert_allclose(o[:, sl], ref[name].values, rtol=0, atol=1e-12, err_msg=name)
    assert o.dtype == np.float64 and o.shape == (n, 12)


def test_reward_time_and_references_are_those_of_the_sample_a_step_ends_at():
    """With random actions, against the episode's own record (not a simulate() run): step k's
    reward is minus the tcp error at sample k + 1 in mm, its info's time and observed
    references those of sample k + 1 (the tcp error moves from sample to sample here, so that
    sample k's would be seen)."""
    env = make(scenario="sim1")
    actions = np.random.default_rng(5).uniform(-1, 1, (400, 2)).astype(np.float32)
    ep = episode(env, seed=3, actions=actions)
    ds = env.unwrapped.dataset()
    err = np.hypot(*(ds["P"].values - ds["P_ref"].values).T)
    np.testing.assert_allclose(ep["reward"], -1e3 * err[1:], rtol=1e-12, atol=1e-15)
    assert np.abs(np.diff(err)).max() > 0.01 * err.max()  # far above the tolerance of the rewards
    np.testing.assert_allclose([i["t"] for i in ep["info"]], ds["t"].values, rtol=0, atol=1e-12)
    assert [i["k"] for i in ep["info"]] == list(range(ds.sizes["t"]))
    np.testing.assert_array_equal(ep["obs"][:, 10:12], ds["P_ref"].values)
    np.testing.assert_array_equal(ep["obs"][:, 8:10], ds["qa_ref"].values)


def test_seeding_is_reproducible():
    env = make()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(350, 2)).astype(np.float32)
    a, b = episode(env, 3, actions), episode(env, 3, actions)
    np.testing.assert_array_equal(a["obs"], b["obs"])
    np.testing.assert_array_equal(a["reward"], b["reward"])
    other = episode(env, 4, actions)
    assert np.abs(other["obs"][:, :2] - a["obs"][:, :2]).max() > 1e-5  # new noise
    # reset() without a seed: the run's seed comes from the seeded generator, reproducibly
    env.reset(seed=11)
    s1 = env.reset()[1]["seed"]
    env.reset(seed=11)
    assert env.reset()[1]["seed"] == s1 != 11


def test_the_action_adds_a_bounded_torque():
    env = make(max_torque=0.5)
    n = 351
    actions = np.tile(np.array([1.0, -3.0], dtype=np.float32), (n - 1, 1))  # -3 is clipped to -1
    episode(env, 2, actions)
    ds = env.unwrapped.dataset()
    pid = Pid(ds.attrs and flexarm.ControllerParameters.nominal())
    tau_pid = np.array([pid.update(r, m, f) for r, m, f in
                        zip(ds["qm_ref"].values, ds["qm_meas"].values, ds["tau_ffw"].values)])
    np.testing.assert_allclose(ds["tau_m"].values[:-1] - tau_pid[:-1], np.tile([0.5, -0.5], (n - 1, 1)), atol=1e-12)
    np.testing.assert_allclose(ds["tau_m"].values[-1], tau_pid[-1], atol=1e-12)  # the last sample: the PID's
    base = flexarm.simulate(flexarm.scenario("sim1", SHORT, seed=2))
    assert np.abs(ds["P"].values - base["P"].values).max() > 1e-5


def test_divergence_ends_the_episode():
    env = make(max_torque=1e4)
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        obs, r, done, _, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
        steps += 1
    assert r == fgym.DIVERGED_REWARD and "diverged" in info and steps < 350
    assert obs in env.observation_space


def test_a_step_after_the_end_needs_a_reset():
    """Gymnasium's Env.step: once terminated, reset() must be called; a step is refused (ResetNeeded), both
    after the last sample and after a divergence, and reset() starts a new episode."""
    env = make()
    with pytest.raises(gymnasium.error.ResetNeeded):  # before reset: Gymnasium's OrderEnforcing, and ours
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(fgym.ResetNeeded, match=r"^Cannot call TrackingEnv.step\(\) before calling reset\(\)$"):
        env.unwrapped.step(np.zeros(2, dtype=np.float32))
    episode(env, 0)
    with pytest.raises(fgym.ResetNeeded, match=r"after the episode ended \(its last sample, 350, was reached\): call reset"):
        env.step(np.zeros(2, dtype=np.float32))
    big = make(max_torque=1e4)
    big.reset(seed=0)
    done = False
    while not done:
        _, _, done, _, info = big.step(np.array([1.0, -1.0], dtype=np.float32))
    with pytest.raises(fgym.ResetNeeded, match=r"after the episode ended \((the robot diverged|the observation left its bounds) at sample"):
        big.step(np.zeros(2, dtype=np.float32))
    assert isinstance(fgym.ResetNeeded("x"), flexarm.errors.ControllerError)  # one line from the command line too
    big.reset(seed=0)
    assert big.step(np.zeros(2, dtype=np.float32))[2] is False  # a new episode


@pytest.mark.parametrize("action, words", [
    ([np.nan, 0.0], "the action [nan, 0.0], which is not finite"),
    (np.array([0.0, np.inf], dtype=np.float32), "which is not finite"),
    (None, "the action NoneType None; expected 2 numbers in [-1, 1] (action_space) as real numbers"),
    (["1", "1"], "the action strings ['1', '1']"),
    ([True, False], "the action booleans [True, False]"),
    ([1j, 0.0], "the action complex numbers"),
    ([0.0, 0.0, 0.0], "the action shape (3,)"),
    (np.zeros((1, 2)), "the action shape (1, 2)"),
    (0.5, "the action shape ()"),
    ([[0.0], 0.0], "the action list, which is not numbers"),
])
@pytest.mark.filterwarnings("error")
def test_a_bad_action_is_refused_and_the_episode_goes_on(action, words):
    """Not an element of action_space's kind (two finite reals; values beyond [-1, 1] are clipped): InvalidAction,
    one line, and the episode is where it was (not a divergence)."""
    env = make()
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(fgym.InvalidAction) as info:
        env.step(action)
    text = str(info.value)
    assert text.startswith("TrackingEnv.step at sample 1 was given ") and words in text and "\n" not in text, text
    assert isinstance(info.value, gymnasium.error.InvalidAction) and isinstance(info.value, flexarm.errors.ControllerError)
    obs, reward, terminated, truncated, step_info = env.step(np.zeros(2, dtype=np.float32))
    assert step_info["k"] == 2 and not terminated and "diverged" not in step_info


def test_frames_show_the_arm_moving():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(150):
        env.step(np.zeros(2, dtype=np.float32))
    later = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape == later.shape
    assert (np.abs(first.astype(int) - later.astype(int)).sum(axis=2) > 60).sum() > 100  # the arm moved
    assert make().unwrapped.render() is None  # no render mode: no frames


def test_bad_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        fgym.TrackingEnv(render_mode="human")
    with pytest.raises(ValueError, match="max_torque"):
        fgym.TrackingEnv(max_torque=0.0)
    for bad in (10**400, "1", True, [1.0] * 1_000_000):  # one line each, a ParameterError (also a ValueError)
        with pytest.raises(flexarm.errors.ParameterError, match="^max_torque = ") as info:
            fgym.TrackingEnv(max_torque=bad)
        assert len(str(info.value)) < 200
    with pytest.raises(flexarm.errors.ScenarioError):
        fgym.TrackingEnv(scenario="sim9")


def test_core_does_not_import_gymnasium():
    code = "import sys, flexarm; print('gymnasium' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"
