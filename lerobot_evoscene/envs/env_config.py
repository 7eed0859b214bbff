"""LeRobot env plugin: ``--env.type=evoscene_fetch --env.task=<task>[,<task>...]``.

Scheduled scene events: ``--env.events='occlude:goal@8;drop_views@20'`` (syntax in
``lerobot_evoscene.envs.events``); the memory tasks' period: ``--env.reobserve_steps=4``.

Imported by every LeRobot command through plugin discovery, so it imports neither mujoco nor
gymnasium-robotics: the envs are built inside picklable factories (also in forkserver workers).
Feature keys match what ``lerobot_evoscene.data.record_suite`` writes, so a policy trained on the
recordings evaluates here with no rename map.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_evoscene.keys import ACTION_DIM, ACTION_KEY, STATE_DIM, STATE_KEY, VIEWS, env_pixels_key, image_key
from lerobot_evoscene.envs.events import parse_events
from lerobot_evoscene.envs.rendering import MSAA_SAMPLES, check_msaa_samples
from lerobot_evoscene.envs.registration import gym_id
from lerobot_evoscene.envs.tasks import REOBSERVE_STEPS, TASK_NAMES

ENV_TYPE = "evoscene_fetch"


def parse_tasks(task: str | None) -> list[str]:
    names = [t.strip() for t in str(task or "").split(",") if t.strip()]
    if not names:
        raise ValueError(f"--env.task is empty; choose one or more (comma-separated) of {list(TASK_NAMES)}.")
    unknown = [t for t in names if t not in TASK_NAMES]
    if unknown:
        raise ValueError(
            f"Unknown EvoScene task(s) {unknown}; valid --env.task values are {list(TASK_NAMES)} "
            "(comma-separated for several)."
        )
    return names


def make_suite_env(task: str, **kwargs):
    """Module-level factory (picklable for async vector envs)."""
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    return EvoSceneFetchEnv(task=task, **kwargs)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class EvoSceneFetchEnvConfig(EnvConfig):
    task: str | None = "pick_place"
    fps: int = 25
    resolution: int = 96
    randomized: bool = False
    # Probability, per view and control step, that a camera frame is replaced by black (sensor dropout).
    view_dropout: float = 0.0
    # None: each task's own length (60-80 steps).
    episode_length: int | None = None
    # Scheduled scene events of every episode, 'KIND[:TARGET[:DX,DY]]@STEP' joined by ';' (envs/events.py);
    # the memory tasks add their own cue events. Empty: none.
    events: str = ""
    # Memory tasks: steps the policy executes per chunk call; cue and delay last whole periods of it.
    reobserve_steps: int = REOBSERVE_STEPS
    # Anti-aliasing samples per pixel of the render; use the value the training data was recorded with
    # (the recorder's --msaa-samples). 0 renders about 2x faster on a CPU.
    msaa_samples: int = MSAA_SAMPLES
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION_KEY: ACTION_KEY,
            "agent_pos": STATE_KEY,
            **{env_pixels_key(v): image_key(v) for v in VIEWS},
        }
    )

    def __post_init__(self):
        self.tasks = parse_tasks(self.task)
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, int) or self.resolution <= 0:
            raise ValueError(f"--env.resolution must be a positive int (e.g. 96), got {self.resolution!r}.")
        if not 0.0 <= float(self.view_dropout) <= 1.0:
            raise ValueError(f"--env.view_dropout is a probability in [0, 1], got {self.view_dropout!r}.")
        if self.episode_length is not None and self.episode_length <= 0:
            raise ValueError(f"--env.episode_length must be a positive int or None, got {self.episode_length!r}.")
        if isinstance(self.events, str):
            parse_events(self.events, field="--env.events")  # object names are checked when an env is built
        else:
            raise ValueError(f"--env.events is one string of ';'-separated events, got {self.events!r}.")
        period = self.reobserve_steps
        if isinstance(period, bool) or not isinstance(period, int) or period <= 0:
            raise ValueError(f"--env.reobserve_steps must be a positive int (steps per chunk call), got {period!r}.")
        check_msaa_samples(self.msaa_samples, field="--env.msaa_samples")
        for v in VIEWS:
            self.features[env_pixels_key(v)] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.resolution, self.resolution, 3)
            )
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,))

    @property
    def package_name(self) -> str:
        return "lerobot_evoscene.envs"

    @property
    def gym_id(self) -> str:
        return gym_id(self.tasks[0])

    @property
    def gym_kwargs(self) -> dict:
        return {
            "resolution": self.resolution,
            "randomized": self.randomized,
            "view_dropout": self.view_dropout,
            "episode_length": self.episode_length,
            "events": self.events,
            "reobserve_steps": self.reobserve_steps,
            "msaa_samples": self.msaa_samples,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """One vector env per task: ``{task: {0: VectorEnv}}``."""
        from lerobot.envs.utils import _LazyAsyncVectorEnv

        if not isinstance(n_envs, int) or n_envs <= 0:
            raise ValueError(f"n_envs must be a positive int, got {n_envs!r}.")
        out: dict[str, dict[int, gym.vector.VectorEnv]] = {}
        spaces = None
        for task in self.tasks:
            fns = [partial(make_suite_env, task, **self.gym_kwargs) for _ in range(n_envs)]
            if use_async_envs and n_envs > 1:
                # Same layout for all tasks, so the spaces probed for the first task serve the rest.
                vec = _LazyAsyncVectorEnv(fns, *(spaces or (None, None, None)))
                spaces = (vec.observation_space, vec.action_space, vec.metadata)
            else:
                vec = gym.vector.SyncVectorEnv(fns)
            out[task] = {0: vec}
        return out
