"""Gymnasium ids of the suite, e.g. ``gym.make("EvoScene/FetchStack-v0", resolution=96)``."""

from __future__ import annotations

import gymnasium as gym

from lerobot_evoscene.envs.tasks import TASK_NAMES

NAMESPACE = "EvoScene"
ENTRY_POINT = "lerobot_evoscene.envs.suite_env:EvoSceneFetchEnv"


def gym_id(task: str) -> str:
    return f"{NAMESPACE}/Fetch{''.join(p.capitalize() for p in task.split('_'))}-v0"


GYM_IDS: dict[str, str] = {task: gym_id(task) for task in TASK_NAMES}


def register_envs() -> None:
    for task, env_id in GYM_IDS.items():
        if env_id not in gym.registry:
            # The task's own episode length is enforced by the env (it truncates itself).
            gym.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"task": task}, disable_env_checker=True)
