"""Task definitions: which bodies a scene holds, how an episode is laid out, and when it succeeds.

A task instance carries the layout of the current episode (goal positions, cue colour). Nothing here is
exposed to a policy: agent_pos is proprioception only, so every object and goal pose must be read
from the images. Only numpy (and the event schedule) is imported at module level, so the task list is cheap
to import.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from lerobot_evoscene.envs.events import ANCHORS, HIDE, OCCLUDE, OCCLUDER_HALF, SHOW, Event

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
    # Success rate of guessing: the best policy that does not know the episode's hidden fact (which side,
    # colour or place) succeeds this often. 0 where placements are random and only the cameras tell them.
    chance: float = 0.0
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

    def events(self) -> tuple[Event, ...]:
        """The task's own scheduled events for the episode laid out by the last ``reset``."""
        return ()

    def privileged_scene(self, scene):
        """A context in which ``scene`` shows what the privileged teacher sees beyond the cameras (the
        simulator's hidden facts); the cameras never render inside it. Nothing here by default."""
        return nullcontext()

    timeline_point_names: tuple[str, ...] = ()  # what ``timeline_points`` returns, known before any reset

    def timeline_points(self) -> dict[str, int]:
        """Steps of the last ``reset``'s timeline that ``--env.events`` may count from (``events.ANCHORS``)."""
        return {}

    def episode_facts(self) -> dict:
        """What the episode's layout hides from the policy (the cue, the timeline), for the recorder."""
        return {}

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
    chance = 0.5  # either pad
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

    def episode_facts(self):
        return {"goal_xy": [float(x) for x in self.goal_xy]}

    def target(self) -> np.ndarray:
        return np.array([*self.goal_xy, self.reach_height])

    def evaluate(self, scene):
        ok = bool(np.linalg.norm(scene.grip_pos() - self.target()) < self.radius)
        return ok, ok


# --- memory tasks -----------------------------------------------------------------------------------------
# The policy's default re-observation period (steps executed per chunk call): cue and delay are whole periods.
REOBSERVE_STEPS = 4


@dataclass(frozen=True)
class Periods:
    """A phase's length in re-observation periods: fixed in the clean setting, drawn per episode in Rand."""

    clean: int
    randomized: tuple[int, ...]

    def pick(self, rng: np.random.Generator, randomized: bool) -> int:
        return int(rng.choice(self.randomized)) if randomized else self.clean

    @property
    def shortest(self) -> int:
        return min(self.randomized + (self.clean,))

    @property
    def longest(self) -> int:
        return max(self.randomized + (self.clean,))


class MemoryTask(Task):
    """Cue, delay, decision (MIKASA-Robo's protocol, ``research/memory_and_vision.md`` A).

    The cue is shown for ``cue_steps`` (whole re-observation periods, so at least one chunk call sees it),
    then the task's events hide it. During ``delay_steps`` the expert sends no-op actions, so the arm holds
    the pose every episode starts from and proprioception carries nothing; the decision step comes at least
    two chunk calls after the cue is gone. Then the arm reaches ``target()``; success is geometric and
    touching a wrong candidate ends the episode, so guessing is capped at chance. A touch before the decision
    step (the candidates unseen) ends it as a failure too: a policy that reads the cue and sets off while it is
    in view would otherwise succeed with no memory (a checkpoint going left on every episode, views dropped,
    succeeded on every red cue: benchmarks/results/memory/README.md). Subclasses say what is touched (`touch`).
    """

    block_gripper = True  # fingers held closed: the gripper action is a no-op too
    # `--env.events` that keep the cue in view through the episode (the learned ceiling's and cue recall's
    # counterfactual recording): the task's own hide fires first at that step, then the cue is shown again.
    cue_visible_events = "show:cue@cue"
    cue_periods = Periods(2, (1, 2, 3))
    delay_periods = Periods(2, (2, 3, 4))
    reach_budget = 36  # steps the expert's reach needs at most, with margin
    reach_height = ReachTask.reach_height
    radius = ReachTask.radius

    def __init__(self, reobserve_steps: int | None = None):
        period = REOBSERVE_STEPS if reobserve_steps is None else reobserve_steps
        if isinstance(period, bool) or not isinstance(period, int | np.integer) or period <= 0:
            raise ValueError(f"reobserve_steps must be a positive int (steps per chunk call), got {period!r}.")
        if self.delay_periods.shortest < 2:
            raise ValueError(f"{self.name}: the delay must last at least two re-observation periods.")
        self.period = int(period)
        longest = self.cue_periods.longest + self.delay_periods.longest
        self.max_episode_steps = self.period * longest + self.reach_budget

    def draw_timeline(self, rng: np.random.Generator, randomized: bool) -> None:
        self.cue_steps = self.period * self.cue_periods.pick(rng, randomized)
        self.delay_steps = self.period * self.delay_periods.pick(rng, randomized)
        self.decision_step = self.cue_steps + self.delay_steps
        self.steps_taken = 0

    def on_step(self, scene, step: int) -> None:
        self.steps_taken = step

    def touch(self, scene) -> tuple[bool, bool]:
        """(on the answer, on any candidate) for the gripper now."""
        raise NotImplementedError

    def evaluate(self, scene):
        on_answer, on_any = self.touch(scene)
        if self.steps_taken <= self.decision_step:  # the candidates appear in the observation of this step
            return False, on_any
        return on_answer, on_any

    def target(self) -> np.ndarray:
        raise NotImplementedError

    def candidates(self) -> dict[str, np.ndarray]:
        """The points an arm may go for at the decision, by name; the answer is `answer()`."""
        return {"target": self.target()}

    def answer(self) -> str:
        return "target"

    timeline_point_names = ANCHORS

    def timeline_points(self) -> dict[str, int]:
        return {"cue": self.cue_steps, "decision": self.decision_step}

    def episode_facts(self) -> dict:
        return {"cue_steps": self.cue_steps, "delay_steps": self.delay_steps, "decision_step": self.decision_step,
                "reobserve_steps": self.period}  # fmt: skip

    def near(self, scene, point) -> bool:
        return bool(np.linalg.norm(scene.grip_pos() - np.asarray(point)) < self.radius)


class RememberSideTask(MemoryTask):
    """A lamp shows red or blue, then goes out; after the delay the two pads appear and the arm touches the
    one the colour named.

    Red names the left pad (the robot's left, +y), blue the right one. The pads are fixed and alike, the
    scene is the same in every episode but for the lamp: the task needs the colour and memory, not
    localisation. The pads appearing marks the decision step, as remember_color's candidates do: with them
    in view throughout, nothing in the observation says when the delay (random in Rand) is over, and a
    policy holding still through a delay kept holding in many episodes (benchmarks/results/memory/README.md).
    Touching either pad ends the episode. Chance: 50 %.
    """

    name = "remember_side"
    chance = 0.5
    instruction = "remember the lamp: red means the left pad, blue the right pad; then touch that pad"
    lamp_pos = CueGoalTask.lamp_pos
    # Twice cue_goal's: at 3 cm the lamp is about 4 px in a 96 px view, and the tiny preset trained on 200
    # demonstrations reads it no better than blind (benchmarks/results/memory/README.md).
    lamp_radius = 0.06
    pad_xy = {"left": GRIP_START_XY + [0.04, 0.17], "right": GRIP_START_XY + [0.04, -0.17]}
    side_of = {"red": "left", "blue": "right"}
    # The privileged teacher's post on the named pad, 15 cm above the table: a 1.5 cm puck moved the layer-normed
    # 3D target by 0.0025 per value (0.05 in the token it moves most) and was not carried (memory README,
    # variant 13); this moves it by 0.019 (0.28).
    raised_pad_half_height = 0.15

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Lamp, Marker, SceneSpec

        pads = tuple(Marker(f"pad_{side}", YELLOW, 0.045) for side in self.pad_xy)
        return SceneSpec(markers=pads, lamps=(Lamp("cue", self.lamp_pos, self.lamp_radius),))

    def reset(self, scene, rng, randomized):
        self.cue = "red" if rng.uniform() < 0.5 else "blue"
        self.draw_timeline(rng, randomized)
        for side, xy in self.pad_xy.items():
            scene.set_marker_xy(f"pad_{side}", xy)
        scene.set_rgba("cue", RED if self.cue == "red" else BLUE)

    def events(self):
        pads = [f"pad_{side}" for side in self.pad_xy]
        return (*(Event(0, HIDE, p) for p in pads), Event(self.cue_steps, HIDE, "cue"),
                *(Event(self.decision_step, SHOW, p) for p in pads))

    def episode_facts(self):
        return {**super().episode_facts(), "cue": self.cue, "side": self.side_of[self.cue]}

    def privileged_scene(self, scene):
        # The hidden fact is a colour, which depth cannot carry: the privileged teacher sees the pad the cue
        # names, from the first step on, as a post (the other pad stays as the cameras show it).
        return scene.raised(f"pad_{self.side_of[self.cue]}", self.raised_pad_half_height)

    def pad_target(self, side: str) -> np.ndarray:
        return np.array([*self.pad_xy[side], self.reach_height])

    def target(self):
        return self.pad_target(self.side_of[self.cue])

    def candidates(self):
        return {side: self.pad_target(side) for side in self.pad_xy}

    def answer(self):
        return self.side_of[self.cue]

    def touch(self, scene):
        on = {side: self.near(scene, self.pad_target(side)) for side in self.pad_xy}
        return on[self.side_of[self.cue]], any(on.values())


class OccludedReachTask(MemoryTask):
    """A marker (a low puck) lies in view during the cue; then a wide cover drops over it and the arm touches
    the cover above the marker. The marker is still there, unseen: the cover shows only that it lies somewhere under
    its 22 cm top (within 7 cm of the cover's centre).

    Touching the cover anywhere ends the episode. Chance: a policy that touches one fixed point succeeds
    when the marker lies within 3 cm of it, at most pi * 0.03**2 / 0.14**2, about 14 %.
    """

    name = "occluded_reach"
    chance = 0.14  # the bound in the docstring
    instruction = "remember where the green marker is, then touch the cover right above it"
    cover_offset = np.array([0.02, 0.0])  # cover centre from the gripper's start, clean setting
    cover_jitter = Ranges(0.0, 0.03)
    marker_range = 0.07  # the marker's offset from the cover centre, per axis, in both settings
    touch_height = TABLE_TOP_Z + 2 * OCCLUDER_HALF[2] + 0.02  # fingers just above the cover's top
    # A raised marker (a puck 3 cm tall, inside the 4 cm cover): a flat disc is invisible to depth, so the
    # privileged teacher (depth without the cover) would carry nothing of where it lies.
    puck_half_height = 0.75 * OCCLUDER_HALF[2]
    cue_visible_events = "hide:occluder@cue"  # the cover drops unseen, where it would lie: the puck stays in view

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Marker, SceneSpec

        return SceneSpec(markers=(Marker("goal", GREEN, 0.025, self.puck_half_height),)).with_occluder()

    def reset(self, scene, rng, randomized):
        self.draw_timeline(rng, randomized)
        jitter = self.cover_jitter.pick(randomized)
        self.cover_xy = GRIP_START_XY + self.cover_offset + rng.uniform(-jitter, jitter, size=2)
        self.goal_xy = self.cover_xy + rng.uniform(-self.marker_range, self.marker_range, size=2)
        scene.set_marker_xy("goal", self.goal_xy)

    def events(self):
        return (Event(self.cue_steps, OCCLUDE, "goal", tuple(float(x) for x in self.cover_xy - self.goal_xy)),)

    def episode_facts(self):
        return {**super().episode_facts(), "goal_xy": [float(x) for x in self.goal_xy]}

    def target(self):
        return np.array([*self.goal_xy, self.touch_height])

    def touch(self, scene):
        grip = scene.grip_pos()
        ok = self.near(scene, self.target())
        on_cover = bool(np.all(np.abs(grip[:2] - self.cover_xy) < OCCLUDER_HALF[0]) and grip[2] < self.touch_height)
        return ok, ok or on_cover


class UncoveredReachTask(OccludedReachTask):
    """occluded_reach's timeline without the cover: the puck stays on the table, in view, through cue, delay
    and decision, and the arm touches it. The scene never changes, so the recorded teacher targets keep the
    puck; what is lost is the cameras. With every view black from the cue's end (`--env.events=drop_views@cue`:
    the camera-failure test) only what the policy carried says where to reach; with the views kept the task
    needs no memory (its ceiling).

    Going down to the puck's height anywhere over the area it is drawn from ends the episode (a committed
    guess, as touching the cover is). Chance: about 14 %, as occluded_reach's.
    """

    name = "uncovered_reach"
    cue_visible_events = ""  # no cover: the puck is never hidden
    instruction = "remember where the green marker is, then touch it when the fingers open"
    # occluded_reach's touch rule at the puck's height: a guess is going down within its cover's footprint.
    touch_height = TABLE_TOP_Z + 2 * OccludedReachTask.puck_half_height + 0.02  # fingers just above the puck
    # The go signal: the blocked fingers open at the decision step. Nothing in view changes there, and with the
    # views black a policy holding still saw the same input on every call and held for the whole episode
    # (docs/notebook/views_lost.md, variant 1); the fingers' joints are in the state, which no camera failure
    # hides, and say when, never where.
    go_finger_opening = 0.02  # m per finger

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Marker, SceneSpec

        return SceneSpec(markers=(Marker("goal", GREEN, 0.025, self.puck_half_height),))

    def events(self):
        return ()

    def on_step(self, scene, step: int) -> None:
        super().on_step(scene, step)
        if step == self.decision_step:
            scene.hold_fingers(self.go_finger_opening)


class RememberColorTask(MemoryTask):
    """A cue cube shows red, green or blue, then vanishes; after the delay three cubes of those colours
    appear at shuffled places and the arm touches the one of the cue's colour. Touching any cube ends the
    episode. Chance: 1/3, about 33 %.
    """

    name = "remember_color"
    chance = 1 / 3
    instruction = "remember the colour of the cube, then touch the cube of that colour"
    colors = {"red": RED, "green": GREEN, "blue": BLUE}
    cue_xy = (1.50, 0.75)
    slots = tuple(GRIP_START_XY + [0.06, dy] for dy in (-0.15, 0.0, 0.15))
    slot_jitter = Ranges(0.0, 0.02)
    cube_half = 0.025
    touch_height = TABLE_TOP_Z + 2 * cube_half + 0.02  # fingers just above a cube's top

    def scene_spec(self):
        from lerobot_evoscene.envs.fetch_scene import Prop, SceneSpec

        h, z = (self.cube_half,) * 3, TABLE_TOP_Z + self.cube_half
        cue = Prop("cue", GREY, h, (*self.cue_xy, z))
        cubes = tuple(Prop(f"cube_{c}", rgba, h, (*self.slots[i], z), hidden=True)
                      for i, (c, rgba) in enumerate(self.colors.items()))  # fmt: skip
        return SceneSpec(props=(cue, *cubes))

    def reset(self, scene, rng, randomized):
        names = list(self.colors)
        self.cue = names[int(rng.integers(len(names)))]
        self.draw_timeline(rng, randomized)
        jitter = self.slot_jitter.pick(randomized)
        order = rng.permutation(len(names))
        self.cube_xy = {names[j]: self.slots[i] + rng.uniform(-jitter, jitter, size=2) for i, j in enumerate(order)}
        for c, xy in self.cube_xy.items():
            scene.place_object(f"cube_{c}", xy)
        scene.set_rgba("cue", self.colors[self.cue])

    def events(self):
        shown = tuple(Event(self.decision_step, SHOW, f"cube_{c}") for c in self.colors)
        return (Event(self.cue_steps, HIDE, "cue"), *shown)

    def episode_facts(self):
        return {**super().episode_facts(), "cue": self.cue,
                "cube_xy": {c: [float(x) for x in xy] for c, xy in self.cube_xy.items()}}  # fmt: skip

    def cube_target(self, color: str) -> np.ndarray:
        return np.array([*self.cube_xy[color], self.touch_height])

    def target(self):
        return self.cube_target(self.cue)

    def candidates(self):
        return {c: self.cube_target(c) for c in self.colors}

    def answer(self):
        return self.cue

    def touch(self, scene):
        on = {c: self.near(scene, self.cube_target(c)) for c in self.colors}
        return on[self.cue], any(on.values())


TASKS: dict[str, type[Task]] = {
    t.name: t
    for t in (
        PickPlaceTask, PushTask, StackTask, CueGoalTask, ReachTask, RememberSideTask, OccludedReachTask,
        RememberColorTask, UncoveredReachTask,
    )
}  # fmt: skip
TASK_NAMES: tuple[str, ...] = tuple(TASKS)


def make_task(name: str, reobserve_steps: int | None = None) -> Task:
    """A task by name; ``reobserve_steps`` sets the memory tasks' period (other tasks have no timeline)."""
    try:
        cls = TASKS[name]
    except KeyError:
        raise ValueError(f"Unknown EvoScene task {name!r}; valid tasks are {list(TASK_NAMES)}.") from None
    return cls(reobserve_steps) if issubclass(cls, MemoryTask) else cls()
