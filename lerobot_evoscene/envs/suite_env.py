"""The gymnasium env of the suite: a task on the Fetch scene, observed through three cameras.

Observation (a Dict, as LeRobot's ``preprocess_observation`` reads it):
  - ``pixels``: {"head", "wrist", "external"} -> uint8 (R, R, 3) RGB
  - ``agent_pos``: float32 (10,) proprioception only, see ``lerobot_evoscene.keys.STATE_NAMES``
Action: float32 (4,) in [-1, 1]: end-effector displacement (x, y, z, scaled by 0.05 m per step) and the
gripper command (> 0 opens, < 0 closes), gymnasium-robotics' Fetch action.

Scheduled events (``events``, see ``lerobot_evoscene.envs.events``) hide, show or move objects, drop an
occluder or drop views at given steps; the episode's schedule (the env's plus the task's own) is
``env.episode_events``. With none, nothing differs from an env without the mechanism.

Teacher data (depth, intrinsics, extrinsics per view, and on request task-object classes) comes from
:meth:`EvoSceneFetchEnv.teacher_frame`, rendered only when asked for. Privileged task state (object poses) is
reachable through ``env.scene`` and ``env.task_obj`` for the scripted experts; it is never part of the
observation.
"""

from __future__ import annotations

import os
from contextlib import nullcontext

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from lerobot_evoscene.keys import STATE_DIM, VIEWS  # noqa: E402
from lerobot_evoscene.envs.events import (  # noqa: E402
    OCCLUDER,
    EpisodeEvents,
    Event,
    check_targets,
    needs_occluder,
    parse_events,
    resolve_anchors,
)
from lerobot_evoscene.envs.fetch_scene import FetchScene, MultiViewCamera  # noqa: E402
from lerobot_evoscene.envs.object_classes import geom_classes, object_class_map  # noqa: E402
from lerobot_evoscene.envs.rendering import MSAA_SAMPLES  # noqa: E402
from lerobot_evoscene.envs.tasks import Task, make_task  # noqa: E402

DEFAULT_RESOLUTION = 96
FPS = 25


class EvoSceneFetchEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str | Task = "pick_place",
        resolution: int = DEFAULT_RESOLUTION,
        randomized: bool = False,
        view_dropout: float = 0.0,
        episode_length: int | None = None,
        render_mode: str = "rgb_array",
        events: str | tuple[Event, ...] = "",
        reobserve_steps: int | None = None,
        msaa_samples: int = MSAA_SAMPLES,
    ):
        super().__init__()
        if not isinstance(resolution, int | np.integer) or isinstance(resolution, bool) or resolution <= 0:
            raise ValueError(f"resolution must be a positive int (pixels per side, e.g. 96), got {resolution!r}.")
        if not 0.0 <= float(view_dropout) <= 1.0:
            raise ValueError(f"view_dropout is a probability per view and step; got {view_dropout!r}, need [0, 1].")
        if episode_length is not None and episode_length <= 0:
            raise ValueError(f"episode_length must be a positive number of steps or None, got {episode_length!r}.")
        if render_mode != "rgb_array":
            raise ValueError(f"Only render_mode='rgb_array' is supported, got {render_mode!r}.")
        self.events = parse_events(events, field="events (--env.events)")
        if isinstance(task, Task):  # a task built by the caller, e.g. with a scene parameter changed
            if reobserve_steps is not None:
                raise ValueError("reobserve_steps sets the period of a task built from its name; a Task instance "
                                 "already has its period (build it with make_task(name, reobserve_steps)).")
            self.task_obj, self.task = task, task.name
        else:
            self.task_obj, self.task = make_task(task, reobserve_steps=reobserve_steps), task
        self.task_description = self.task_obj.instruction
        self.resolution = int(resolution)
        self.randomized = bool(randomized)
        self.view_dropout = float(view_dropout)
        self.render_mode = render_mode
        self._max_episode_steps = int(episode_length or self.task_obj.max_episode_steps)
        spec = self.task_obj.scene_spec()
        if needs_occluder(self.events):
            spec = spec.with_occluder()
        check_targets(self.events, spec.object_names(), task, field="events (--env.events)")
        # Steps counted from a timeline point are refused now, not at the first reset, on a task without one.
        resolve_anchors(self.events, dict.fromkeys(self.task_obj.timeline_point_names, 0), task,
                        field="events (--env.events)")
        self.scene = FetchScene(
            spec,
            block_gripper=self.task_obj.block_gripper,
            gripper_extra_height=self.task_obj.gripper_extra_height,
        )
        self.msaa_samples = int(msaa_samples)
        self.camera = MultiViewCamera(self.scene.model, self.resolution, VIEWS, msaa_samples)
        r = self.resolution
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({v: spaces.Box(0, 255, (r, r, 3), dtype=np.uint8) for v in VIEWS}),
                "agent_pos": spaces.Box(-np.inf, np.inf, (STATE_DIM,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self._steps = 0
        self._frames: dict[str, np.ndarray] = {}
        self._dropout_rng = np.random.default_rng(0)
        self.episode_events = EpisodeEvents()

    # --- gym API ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.scene.reset()
        self.scene.restore_model()
        self.task_obj.reset(self.scene, self.np_random, self.randomized)
        configured = resolve_anchors(self.events, self.task_obj.timeline_points(), task=self.task)
        self.episode_events = EpisodeEvents((*configured, *self.task_obj.events()))
        self.episode_events.fire(self.scene, 0)
        self.scene.forward()
        # Own stream for dropout, so enabling it never changes the episode layout drawn above.
        self._dropout_rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        self._steps = 0
        return self._observe(), {"is_success": False, "task": self.task}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        self.scene.step(action)
        self._steps += 1
        self.task_obj.on_step(self.scene, self._steps)
        self.episode_events.fire(self.scene, self._steps)
        self.scene.forward()
        success, terminated = self.task_obj.evaluate(self.scene)
        truncated = self._steps >= self._max_episode_steps
        info = {"is_success": bool(success), "task": self.task, "steps": self._steps}
        return self._observe(), float(success), bool(terminated), bool(truncated and not terminated), info

    def render(self) -> np.ndarray:
        """The three views side by side (what the cameras see, before any dropout), for eval videos."""
        if not self._frames:
            self._frames = {v: self.camera.rgb(self.scene.data, v) for v in VIEWS}
        return np.concatenate([self._frames[v] for v in VIEWS], axis=1)

    def close(self):
        self.camera.close()
        self.scene.close()

    # --- observations ----------------------------------------------------------------------------------
    def _observe(self) -> dict:
        self._frames = {v: self.camera.rgb(self.scene.data, v) for v in VIEWS}
        pixels = dict(self._frames)
        for v in self.episode_events.dropped_views:
            pixels[v] = np.zeros_like(pixels[v])
        if self.view_dropout > 0.0:
            for v in VIEWS:
                if self._dropout_rng.uniform() < self.view_dropout:
                    pixels[v] = np.zeros_like(pixels[v])
        return {"pixels": pixels, "agent_pos": self.scene.proprio()}

    def teacher_frame(self, privileged: bool = False, objects: bool = False) -> dict[str, dict[str, np.ndarray]]:
        """Per view: ``depth`` (R, R) float32 m, ``intrinsics`` (3, 3) and ``extrinsics`` (4, 4) float32, and with
        ``objects`` the task-object class map ``objects`` (R, R) float32 (``envs.object_classes``).

        Conventions are documented in ``lerobot_evoscene.keys``. ``privileged``: the depth is rendered from
        the simulator's full scene, without the occluder an ``occlude`` event dropped, so what lies under it
        (still there, unseen by the policy's cameras) shows in the teacher's depth, and with what the task's
        ``privileged_scene`` adds (remember_side: the pad the cue names, raised, from the first step).
        """
        data = self.scene.data
        occluded = privileged and OCCLUDER in self.scene.spec.object_names()
        with self.scene.without(OCCLUDER) if occluded else nullcontext(), \
                self.task_obj.privileged_scene(self.scene) if privileged else nullcontext():
            frame = {
                v: {
                    "depth": self.camera.depth(data, v),
                    "intrinsics": self.camera.intrinsics(v),
                    "extrinsics": self.camera.extrinsics(data, v),
                }
                for v in VIEWS
            }
            if objects:
                classes = geom_classes(self.scene)  # one colour lookup per frame, for every view
                for v in VIEWS:
                    frame[v]["objects"] = object_class_map(classes, self.camera.segmentation(data, v))
        return frame
