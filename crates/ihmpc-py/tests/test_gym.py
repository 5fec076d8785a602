"""The gymnasium environment `ihmpc/Hopper-v0`."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ihmpc
from ihmpc.gym import STANDING, HopperEnv


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_the_registered_environment_passes_gymnasiums_checker(render_mode):
    env = gym.make(ihmpc.HOPPER_ENV_ID, render_mode=render_mode)
    assert env.spec.max_episode_steps == 1000
    with warnings.catch_warnings():
        # The checker's advice on unbounded observations and unnormalised actions: the state
        # and the torques are the paper's.
        warnings.filterwarnings("ignore", message=".*(infinity|symmetric and normalized).*")
        check_env(env.unwrapped)
    env.close()


def test_spaces_reward_and_seeded_starts():
    env = gym.make(ihmpc.HOPPER_ENV_ID).unwrapped
    assert env.observation_space.shape == (10,) and env.observation_space.dtype == np.float64
    np.testing.assert_array_equal(env.action_space.high, [200.0, 200.0])
    a, _ = env.reset(seed=7)
    b, _ = env.reset(seed=7)
    c, _ = env.reset(seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.abs(a - STANDING).max() < 1.0 and env.plant.clearance(a) >= -1e-12
    x = env.state
    obs, reward, terminated, truncated, info = env.step([300.0, -10.0])
    u = np.array([200.0, -10.0])
    assert reward == -env.plant.task_cost(x, u)
    np.testing.assert_array_equal(obs, env.plant.step(x, u))
    assert not terminated and not truncated and info["time"] == pytest.approx(0.02)
    obs, _ = env.reset(options={"state": STANDING})
    np.testing.assert_array_equal(obs, STANDING)
    with pytest.raises(ValueError, match="^x: a capsule is"):
        env.reset(options={"state": [0, -0.5, 0, 0, 0, 0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"seed": 1})


def test_the_environment_takes_plant_settings_and_renders_the_projects_frame():
    env = HopperEnv(render_mode="rgb_array", top_length=0.8, torque_limit=100.0, width=200, height=150)
    assert env.plant.describe()["segments"][2]["length_m"] == 0.8
    np.testing.assert_array_equal(env.action_space.low, [-100.0, -100.0])
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (150, 200, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, env.plant.render(env.state, width=200, height=150, label="t = 0.00 s"))
    with pytest.raises(ValueError, match="^foo: unknown setting of Hopper"):
        HopperEnv(foo=1)
    with pytest.raises(ValueError, match="^render_mode"):
        HopperEnv(render_mode="human")


def test_a_state_the_plant_refuses_terminates_the_episode():
    # Without the ground the hopper falls through it: more than 2 cm below is refused.
    env = gym.make(ihmpc.HOPPER_ENV_ID, contact=False)
    env.reset(seed=0, options={"state": STANDING})
    for t in range(50):
        obs, _, terminated, truncated, _ = env.step(np.zeros(2))
        if terminated:
            break
    assert terminated and not truncated and t < 10
    assert env.unwrapped.plant.clearance(obs) >= -0.02


def test_starts_around_the_cycle_and_its_calibrated_cost(offline_stage, tmp_path):
    path = tmp_path / "offline.json"
    offline_stage.save(path)
    env = HopperEnv(offline=str(path), noise=0.0)
    assert env.target_speed == offline_stage.target_speed
    x, _ = env.reset(seed=3)
    assert any(np.array_equal(x, s) for s in offline_stage.states)
    with pytest.raises(ValueError, match="needs the environment made with offline"):
        HopperEnv().reset(options={"start": "cycle"})
    # IHMPC drives the environment: it keeps hopping.
    planner = ihmpc.Planner(offline_stage)
    total = 0.0
    for _ in range(100):
        planner.plan(x)
        x, reward, terminated, _, _ = env.step(planner.action(x))
        total += reward
        assert not terminated
    assert offline_stage.model().com(x)[1][0] > 0.2
    assert -total / 100 < 3 * offline_stage.average_cost
