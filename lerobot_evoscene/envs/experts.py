"""Scripted experts: state machines over privileged simulator state (object poses, the cue).

An expert reads ``env.scene`` / ``env.task_obj`` of an :class:`EvoSceneFetchEnv` (unwrapped) and returns
the same 4-D action a policy would. Experts are for making demonstrations only.
"""

from __future__ import annotations

import numpy as np

from lerobot_evoscene.envs.tasks import REST_Z

OPEN, CLOSE = 1.0, -1.0
HOVER = 0.08  # height above a block centre for approach and carry


def toward(grip: np.ndarray, target: np.ndarray, gain: float = 12.0, max_speed: float = 1.0) -> np.ndarray:
    """P-control of the end effector: actions are displacements in units of 0.05 m per step."""
    return np.clip(gain * (np.asarray(target) - grip), -max_speed, max_speed)


def action(move: np.ndarray, gripper: float) -> np.ndarray:
    return np.concatenate([move, [gripper]]).astype(np.float32)


class PickPlaceExpert:
    """Hover over the block, descend, grasp, carry at hover height, lower onto the goal, release."""

    block = "block_red"

    def reset(self) -> None:
        self.phase = "approach"
        self.timer = 0

    def place_target(self, env) -> np.ndarray:
        return np.array([*env.task_obj.goal_xy, REST_Z + 0.003])

    def __call__(self, env) -> np.ndarray:
        scene = env.scene
        grip = scene.grip_pos()
        block = scene.block_pos(self.block)
        place = self.place_target(env)
        if self.phase == "approach":
            target = block + [0, 0, HOVER]
            if np.linalg.norm((target - grip)[:2]) < 0.008 and abs(target[2] - grip[2]) < 0.03:
                self.phase = "descend"
            return action(toward(grip, target), OPEN)
        if self.phase == "descend":
            target = block + [0, 0, 0.005]
            if np.linalg.norm(target - grip) < 0.008:
                self.phase, self.timer = "grasp", 0
            return action(toward(grip, target), OPEN)
        if self.phase == "grasp":
            self.timer += 1
            if self.timer >= 3:
                self.phase = "lift"
            return action(np.zeros(3), CLOSE)
        if self.phase == "lift":
            target = np.array([block[0], block[1], place[2] + HOVER])
            if grip[2] > target[2] - 0.03:
                self.phase = "carry"
            return action(toward(grip, target), CLOSE)
        if self.phase == "carry":
            # Steer the block (not the gripper) over the place point: the grasp may be off-centre.
            target = grip + (place + [0, 0, HOVER] - block)
            if np.linalg.norm((place - block)[:2]) < 0.006:
                self.phase = "lower"
            return action(toward(grip, target), CLOSE)
        if self.phase == "lower":
            target = grip + (place - block)
            if block[2] - place[2] < 0.006:
                self.phase, self.timer = "release", 0
            return action(toward(grip, target, max_speed=0.6), CLOSE)
        if self.phase == "release":
            self.timer += 1
            if self.timer >= 2:
                self.phase = "retreat"
            return action(np.zeros(3), OPEN)
        return action(toward(grip, grip + [0, 0, 0.05]), OPEN)  # retreat


class StackExpert(PickPlaceExpert):
    """Pick-and-place whose place point is the top of the blue block, wherever it is now."""

    def place_target(self, env) -> np.ndarray:
        blue = env.scene.block_pos("block_blue")
        return blue + [0, 0, 2 * 0.025 + 0.003]


class CueGoalExpert(PickPlaceExpert):
    """Pick-and-place onto the pad the cue named (the expert knows it; a policy must remember it)."""

    block = "block_yellow"


class PushExpert:
    """Get behind the block on the goal line, then push it along that line; re-approach if it drifts."""

    block = "block_red"
    back = 0.055  # gripper centre behind the block centre while pushing

    def reset(self) -> None:
        self.phase = "hover"

    def __call__(self, env) -> np.ndarray:
        scene = env.scene
        grip = scene.grip_pos()
        block = scene.block_pos(self.block)
        goal = np.asarray(env.task_obj.goal_xy)
        to_goal = goal - block[:2]
        dist = np.linalg.norm(to_goal)
        d = to_goal / max(dist, 1e-6)
        behind = block[:2] - d * self.back
        push_z = REST_Z + 0.002
        lateral = abs(np.cross(d, grip[:2] - block[:2]))
        along = float(np.dot(grip[:2] - block[:2], d))
        if self.phase == "push" and (lateral > 0.02 or along > -0.03):
            self.phase = "hover"  # lost the block: go round again
        if self.phase == "hover":
            target = np.array([*behind, push_z + 0.07])
            if grip[2] < push_z + 0.05:
                target[:2] = grip[:2]  # rise first: the gripper starts at block height, beside it
            elif np.linalg.norm((target - grip)[:2]) < 0.01:
                self.phase = "down"
            return action(toward(grip, target), CLOSE)
        if self.phase == "down":
            target = np.array([*behind, push_z])
            if abs(grip[2] - push_z) < 0.01:
                self.phase = "push"
            return action(toward(grip, target), CLOSE)
        # Push: aim the gripper at where it should be when the block sits on the goal, correcting sideways.
        target_xy = goal - d * self.back
        correction = (behind - grip[:2]) - np.dot(behind - grip[:2], d) * d
        move_xy = toward(grip[:2], target_xy, gain=8.0, max_speed=0.5) + 8.0 * correction
        move = np.array([*np.clip(move_xy, -0.5, 0.5), np.clip(12.0 * (push_z - grip[2]), -1, 1)])
        return action(move, CLOSE)


class ReachExpert:
    """Straight to a point just above the marker, slowing down on the way (about a dozen steps)."""

    def reset(self) -> None:
        pass

    def __call__(self, env) -> np.ndarray:
        return action(toward(env.scene.grip_pos(), env.task_obj.target(), gain=3.0, max_speed=0.5), CLOSE)


class HoldThenReachExpert:
    """Memory tasks: no-op actions until the decision step (the pose every episode shares), then straight to
    the target the hidden fact names (the expert knows it; a policy must remember it)."""

    def reset(self) -> None:
        pass

    def __call__(self, env) -> np.ndarray:
        task = env.task_obj
        if env._steps < task.decision_step:
            return np.zeros(4, dtype=np.float32)
        return action(toward(env.scene.grip_pos(), task.target(), gain=3.0, max_speed=0.5), 0.0)


EXPERTS = {
    "pick_place": PickPlaceExpert,
    "push": PushExpert,
    "stack": StackExpert,
    "cue_goal": CueGoalExpert,
    "reach": ReachExpert,
    "remember_side": HoldThenReachExpert,
    "occluded_reach": HoldThenReachExpert,
    "remember_color": HoldThenReachExpert,
    "uncovered_reach": HoldThenReachExpert,
}


def make_expert(task: str):
    try:
        expert = EXPERTS[task]()
    except KeyError:
        raise ValueError(f"No scripted expert for task {task!r}; experts exist for {list(EXPERTS)}.") from None
    expert.reset()
    return expert


def run_expert_episode(env, seed: int, on_step=None) -> tuple[bool, int]:
    """Roll out the task's expert for one episode; ``on_step(obs, action, info)`` sees each transition.

    Returns (is_success, steps). ``env`` is an unwrapped EvoSceneFetchEnv.
    """
    expert = make_expert(env.task)
    obs, info = env.reset(seed=seed)
    for t in range(env._max_episode_steps):
        act = expert(env)
        if on_step is not None:
            on_step(obs, act, info)
        obs, _, terminated, truncated, info = env.step(act)
        if terminated or truncated:
            return bool(info["is_success"]), t + 1
    return False, env._max_episode_steps
