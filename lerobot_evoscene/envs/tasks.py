"""Task definitions: which bodies a scene holds, how an episode is laid out, and when it succeeds.

A task instance carries the layout of the current episode (goal positions, cue colour). Nothing here is
exposed to a policy: agent_pos is proprioception only, so every object and goal pose must be read
from the images. Only numpy is imported at module level, so the task list is cheap to import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RED = (0.85, 0.12, 0.12, 1.0)
BLUE = (0.12, 0.30, 0.90, 1.0)
GREEN = (0.10, 0.80, 0.25, 1.0)
YELLOW = (0.95, 0.80, 0.10, 1.0)
GREY = (0.45, 0.45, 0.45, 1.0)

# Scene constants duplicated from fetch_scene (which imports mujoco) to keep this module light.
TABLE_TOP_Z = 0.4
BLOCK_HALF = 0.025
GRIP_START_XY = np.array([1.342, 0.749])  # gripper x, y after the Fetch reset
TABLE_SAFE_LO = np.array([1.10, 0.45])  # table top minus a margin for the block and the fingers
TABLE_SAFE_HI = np.array([1.50, 1.05])
REST_Z = TABLE_TOP_Z + BLOCK_HALF  # block centre height when it rests on the table


@dataclass(frozen=True)
class Ranges:
    """Half-widths (m) of the uniform placement ranges, for the clean and the randomized setting."""

    clean: float
    randomized: float

    def pick(self, randomized: bool) -> float:
        return self.randomized if randomized else self.clean


def sample_xy(rng: np.random.Generator, center, half: float, avoid=(), min_dist: float = 0.0, tries: int = 200):
    """Uniform sample in a square around ``center``, inside the table, away from the ``avoid`` points."""
    center = np.asarray(center, dtype=np.float64)
    for _ in range(tries):
        xy = np.clip(center + rng.uniform(-half, half, size=2), TABLE_SAFE_LO, TABLE_SAFE_HI)
        if all(np.linalg.norm(xy - np.asarray(p)) >= min_dist for p in avoid):
            return xy
    raise RuntimeError(f"could not place an object {min_dist} m away from {list(avoid)} around {center}")


class Task:
    name: str = ""
    instruction: str = ""
    max_episode_steps: int = 80
    block_gripper: bool = False
    gripper_extra_height: float = 0.2

    def scene_spec(self):
        """The bodies this task adds to the Fetch scene (a ``fetch_scene.SceneSpec``)."""
        raise NotImplementedError

    def reset(self, scene, rng: np.random.Generator, randomized: bool) -> None:
        """Lay out a new episode in ``scene`` (a FetchScene at the robot's initial pose)."""
        raise NotImplementedError

    def on_step(self, scene, step: int) -> None:
        """Called after every control step with the number of steps taken so far."""

    def evaluate(self, scene) -> tuple[bool, bool]:
        """Return (is_success, terminated)."""
        raise NotImplementedError

    @staticmethod
    def resting_at(scene, block: str, xy, radius: float) -> bool:
        pos = scene.block_pos(block)
        return bool(np.linalg.norm(pos[:2] - np.asarray(xy)) < radius and pos[2] < REST_Z + 0.01)


class PickPlaceTask(Task):
    name = "pick_place"
    instruction = "pick up the red block and place it on the green marker"
    max_episode_steps = 60
    block_range = Ranges(0.10, 0.15)
    goal_range = Ranges(0.12, 0.18)
    goal_radius = 0.03  # how close to the marker's centre the block must come to rest

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Block, Marker, SceneSpec

        return SceneSpec(blocks=(Block("block_red", RED),), markers=(Marker("goal", GREEN),))

    def reset(self, scene, rng, randomized):
        block = sample_xy(rng, GRIP_START_XY, self.block_range.pick(randomized), [GRIP_START_XY], 0.05)
        self.goal_xy = sample_xy(rng, GRIP_START_XY, self.goal_range.pick(randomized), [block], 0.12)
        scene.set_block_pose("block_red", [*block, REST_Z], yaw=rng.uniform(-0.4, 0.4))
        scene.set_marker_xy("goal", self.goal_xy)

    def evaluate(self, scene):
        ok = self.resting_at(scene, "block_red", self.goal_xy, self.goal_radius)
        return ok, ok


class PushTask(PickPlaceTask):
    name = "push"
    instruction = "push the red block onto the green marker"
    max_episode_steps = 60
    block_gripper = True  # fingers held closed, as in FetchPush
    gripper_extra_height = 0.0
    block_range = Ranges(0.08, 0.13)
    goal_range = Ranges(0.12, 0.16)
    goal_radius = 0.04


class StackTask(Task):
    """Two stages: the place target of the red block is wherever the blue block ended up."""

    name = "stack"
    instruction = "stack the red block on top of the blue block"
    max_episode_steps = 80
    block_range = Ranges(0.12, 0.17)

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Block, SceneSpec

        return SceneSpec(blocks=(Block("block_red", RED), Block("block_blue", BLUE)))

    def reset(self, scene, rng, randomized):
        half = self.block_range.pick(randomized)
        red = sample_xy(rng, GRIP_START_XY, half, [GRIP_START_XY], 0.05)
        blue = sample_xy(rng, GRIP_START_XY, half, [red], 0.10)
        scene.set_block_pose("block_red", [*red, REST_Z], yaw=rng.uniform(-0.4, 0.4))
        scene.set_block_pose("block_blue", [*blue, REST_Z], yaw=rng.uniform(-0.4, 0.4))

    def evaluate(self, scene):
        red, blue = scene.block_pos("block_red"), scene.block_pos("block_blue")
        stacked = (
            np.linalg.norm(red[:2] - blue[:2]) < 0.02
            and 0.04 < red[2] - blue[2] < 0.06
            and blue[2] < REST_Z + 0.01
        )
        # Released: fingers well apart (a held block keeps them about 0.05 m apart in total).
        ok = bool(stacked and scene.finger_opening() > 0.07)
        return ok, ok


class CueGoalTask(Task):
    """Partially observable: the lamp shows the goal colour only during the first ``cue_steps`` steps.

    Two pads (one red, one blue, sides shuffled) are always visible; the lamp turns grey afterwards. A
    policy that only sees the current frame when it carries the block cannot tell which pad is right,
    so it is capped at 50 %. Resting the block on either pad ends the episode.
    """

    name = "cue_goal"
    instruction = "remember the colour of the lamp, then put the yellow block on the pad of that colour"
    max_episode_steps = 70
    cue_steps = 8  # 0.32 s at 25 Hz: gone before the block is lifted
    block_range = Ranges(0.04, 0.08)
    pad_jitter = Ranges(0.03, 0.07)
    lamp_pos = (1.53, 0.75, 0.43)

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Block, Lamp, Marker, SceneSpec

        return SceneSpec(
            blocks=(Block("block_yellow", YELLOW),),
            markers=(Marker("pad_red", RED, 0.045), Marker("pad_blue", BLUE, 0.045)),
            lamps=(Lamp("cue", self.lamp_pos),),
        )

    def reset(self, scene, rng, randomized):
        block = sample_xy(rng, GRIP_START_XY + [-0.06, 0.0], self.block_range.pick(randomized))
        jitter = self.pad_jitter.pick(randomized)
        sides = [np.array([1.30, 0.52]), np.array([1.30, 0.98])]
        if rng.uniform() < 0.5:
            sides.reverse()
        self.pad_xy = {
            "red": sides[0] + rng.uniform(-jitter, jitter, size=2),
            "blue": sides[1] + rng.uniform(-jitter, jitter, size=2),
        }
        self.cue = "red" if rng.uniform() < 0.5 else "blue"
        self.goal_xy = self.pad_xy[self.cue]
        scene.set_block_pose("block_yellow", [*block, REST_Z], yaw=rng.uniform(-0.4, 0.4))
        scene.set_marker_xy("pad_red", self.pad_xy["red"])
        scene.set_marker_xy("pad_blue", self.pad_xy["blue"])
        scene.set_rgba("cue", RED if self.cue == "red" else BLUE)

    def on_step(self, scene, step):
        if step == self.cue_steps:
            scene.set_rgba("cue", GREY)

    def evaluate(self, scene):
        on = {c: self.resting_at(scene, "block_yellow", xy, 0.04) for c, xy in self.pad_xy.items()}
        return on[self.cue], any(on.values())


class ReachTask(Task):
    """One stage, one marker. Clean: the marker lies about 10 cm in front of the start pose (a motion a small
    policy learns in minutes, the CPU demo's default); Rand: anywhere within 16 cm, at least 8 cm away, so only
    a policy that reads the marker's position from the images succeeds."""

    name = "reach"
    instruction = "move the gripper down onto the green marker"
    max_episode_steps = 50
    clean_offset = np.array([0.10, 0.0])
    goal_range = Ranges(0.02, 0.16)
    reach_height = TABLE_TOP_Z + 0.03  # fingers just above the marker
    radius = 0.03
    min_offset = 0.08  # no marker under the start pose: standing still or only descending never succeeds

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Marker, SceneSpec

        return SceneSpec(markers=(Marker("goal", GREEN),))

    def reset(self, scene, rng, randomized):
        center = GRIP_START_XY if randomized else GRIP_START_XY + self.clean_offset
        self.goal_xy = sample_xy(rng, center, self.goal_range.pick(randomized), [GRIP_START_XY], self.min_offset)
        scene.set_marker_xy("goal", self.goal_xy)

    def target(self) -> np.ndarray:
        return np.array([*self.goal_xy, self.reach_height])

    def evaluate(self, scene):
        ok = bool(np.linalg.norm(scene.grip_pos() - self.target()) < self.radius)
        return ok, ok


TASKS: dict[str, type[Task]] = {
    t.name: t for t in (PickPlaceTask, PushTask, StackTask, CueGoalTask, ReachTask)
}
TASK_NAMES: tuple[str, ...] = tuple(TASKS)


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"Unknown EvoScene task {name!r}; valid tasks are {list(TASK_NAMES)}.") from None
