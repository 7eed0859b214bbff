"""Each scripted expert solves its task on seeded episodes, clean and randomized."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_evoscene.envs.experts import make_expert, run_expert_episode  # noqa: E402
from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv  # noqa: E402
from lerobot_evoscene.envs.tasks import TASK_NAMES  # noqa: E402


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_on_a_rand_episode(task):
    """The fast tier's check; the slow one below runs five seeds per task, Clean and Rand."""
    env = EvoSceneFetchEnv(task, resolution=32, randomized=True)
    ok, steps = run_expert_episode(env, 100)
    env.close()
    assert ok and steps < env._max_episode_steps, f"{task} expert failed on Rand seed 100 after {steps} steps"


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_on_seeded_episodes(task):
    for randomized, seeds in ((False, (0, 1, 2)), (True, (100, 101))):
        env = EvoSceneFetchEnv(task, resolution=32, randomized=randomized)
        for s in seeds:
            ok, steps = run_expert_episode(env, s)
            assert ok, f"{task} expert failed on seed {s} (randomized={randomized}) after {steps} steps"
            assert steps < env._max_episode_steps
        env.close()


def test_episode_ends_on_success_with_terminated():
    env = EvoSceneFetchEnv("pick_place", resolution=32)
    expert = make_expert("pick_place")
    env.reset(seed=4)
    for _ in range(env._max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(expert(env))
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and reward == 1.0
    env.close()


def test_cue_goal_wrong_pad_ends_the_episode_as_failure():
    """Placing on the other pad terminates without success: no second try, so guessing is capped at 50 %."""
    env = EvoSceneFetchEnv("cue_goal", resolution=32)
    expert = make_expert("cue_goal")
    env.reset(seed=0)
    task = env.task_obj
    wrong = "blue" if task.cue == "red" else "red"
    task.goal_xy = task.pad_xy[wrong]  # the expert now carries the block to the wrong pad
    for _ in range(env._max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(expert(env))
        if terminated or truncated:
            break
    assert terminated and not info["is_success"]
    assert np.linalg.norm(env.scene.block_pos("block_yellow")[:2] - task.pad_xy[wrong]) < 0.04
    env.close()


def test_make_expert_rejects_unknown_task():
    with pytest.raises(ValueError, match="No scripted expert for task 'fly'"):
        make_expert("fly")
