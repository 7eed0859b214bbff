"""Memory tasks: the cue is seen during the cue and gone after, the delay leaks nothing through proprioception,
the decision comes two chunk calls after the cue, and touching a wrong candidate ends the episode."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_evoscene.envs.events import OCCLUDER_RGBA  # noqa: E402
from lerobot_evoscene.envs.experts import action, run_expert_episode, toward  # noqa: E402
from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv  # noqa: E402
from lerobot_evoscene.envs.tasks import (  # noqa: E402
    BLUE, GREEN, RED, REOBSERVE_STEPS, TABLE_TOP_Z, YELLOW, MemoryTask,
)

MEMORY_TASKS = ("remember_side", "occluded_reach", "remember_color", "uncovered_reach")
ONE_CANDIDATE = ("occluded_reach", "uncovered_reach")  # a position to remember, not a cue among candidates
RES = 96


def project(env, view: str, point) -> tuple[int, int]:
    k = env.camera.intrinsics(view).astype(np.float64)
    t_wc = env.camera.extrinsics(env.scene.data, view).astype(np.float64)
    p = np.linalg.inv(t_wc) @ np.append(point, 1.0)
    uv = k @ p[:3]
    u, v = uv[:2] / uv[2]
    assert 0 <= u < env.resolution and 0 <= v < env.resolution
    return int(round(v)), int(round(u))


def pixel(obs, rc, view="external") -> np.ndarray:
    return obs["pixels"][view][rc].astype(int)


def looks_like(px, rgba, tol=70) -> bool:
    """Shading changes brightness, not hue: compare the colour's direction, loosely."""
    c = np.asarray(rgba[:3]) * 255
    return bool(np.abs(px / max(px.max(), 1) - c / c.max()).max() * 255 < tol)


def hold(env, steps):
    obs = None
    for _ in range(steps):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    return obs


def test_remember_side_lamp_shows_the_cue_then_goes_out():
    env = EvoSceneFetchEnv("remember_side", resolution=RES)
    obs, _ = env.reset(seed=0)
    task = env.task_obj
    rc = project(env, "external", task.lamp_pos)
    colour = RED if task.cue == "red" else BLUE
    pads = {side: project(env, "external", task.pad_target(side) - [0, 0, task.reach_height - TABLE_TOP_Z])
            for side in task.pad_xy}
    for t in range(task.decision_step + 1):
        lit = looks_like(pixel(obs, rc), colour) and pixel(obs, rc).max() > 60
        assert lit == (t < task.cue_steps), f"step {t}: lamp pixel {pixel(obs, rc)}, cue ends at {task.cue_steps}"
        for side, prc in pads.items():  # the pads appear at the decision step, marking it
            assert looks_like(pixel(obs, prc), YELLOW) == (t >= task.decision_step), (t, side, pixel(obs, prc))
        obs = hold(env, 1)
    env.close()


@pytest.mark.parametrize("cover_hidden", [False, True])
def test_occluded_reach_marker_in_view_then_under_the_cover(cover_hidden):
    """With hide:occluder@cue (an event at the step the task's cover drops) the cover drops unseen: the marker
    stays in view, and the cover is where it would be."""
    env = EvoSceneFetchEnv("occluded_reach", resolution=RES, events="hide:occluder@cue" if cover_hidden else "")
    obs, _ = env.reset(seed=1)
    task = env.task_obj
    rc = project(env, "head", [*task.goal_xy, TABLE_TOP_Z])
    for t in range(task.decision_step + 1):
        px = pixel(obs, rc, "head")
        if t < task.cue_steps or cover_hidden:
            assert looks_like(px, GREEN), f"step {t}: marker pixel {px}"
        else:
            assert looks_like(px, OCCLUDER_RGBA), f"step {t}: the cover should hide the marker, pixel {px}"
        if t >= task.cue_steps:
            assert env.scene.model.geom("goal").rgba[3] == 1.0  # still there
            np.testing.assert_allclose(env.scene.object_xy("occluder"), task.cover_xy, atol=1e-6)
        obs = hold(env, 1)
    env.close()


def test_uncovered_reach_keeps_the_puck_in_view_until_the_cameras_fail():
    """The camera-failure test: the scene never changes, so every view shows the puck from reset to decision;
    with drop_views@cue every view is black from the cue's end, and the teacher frame still shows the puck."""
    for events, seen_after_cue in (("", True), ("drop_views@cue", False)):
        env = EvoSceneFetchEnv("uncovered_reach", resolution=RES, events=events)
        obs, _ = env.reset(seed=1)
        task = env.task_obj
        assert "occluder" not in env.scene.spec.object_names()
        rc = project(env, "head", [*task.goal_xy, TABLE_TOP_Z + 2 * task.puck_half_height])
        for t in range(task.decision_step + 1):
            px = pixel(obs, rc, "head")
            if t < task.cue_steps or seen_after_cue:
                assert looks_like(px, GREEN), f"step {t}: puck pixel {px}"
            else:
                assert all(obs["pixels"][v].max() == 0 for v in obs["pixels"]), f"step {t}: a view still shows"
                assert env.teacher_frame()["head"]["depth"][rc] < env.teacher_frame()["head"]["depth"].max()
            obs = hold(env, 1)
        env.close()


def test_uncovered_reach_go_signal_is_the_fingers_opening_at_the_decision_step():
    """The fingers (state dims 3-4) are closed through cue and delay, whatever the gripper action, open from the
    decision step's observation on, and closed again after a reset; the views play no part."""
    env = EvoSceneFetchEnv("uncovered_reach", resolution=16, events="drop_views@cue")
    for seed in (1, 2):
        obs, _ = env.reset(seed=seed)
        task = env.task_obj
        open_ = task.go_finger_opening
        for t in range(task.decision_step + 3):
            fingers = obs["agent_pos"][3:5]
            expected = open_ if t >= task.decision_step else 0.0
            np.testing.assert_allclose(fingers, expected, atol=1e-4, err_msg=f"seed {seed} step {t}")
            # A closing (then opening) gripper action does not move the held fingers.
            obs, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0 if t % 2 else 1.0], dtype=np.float32))
    env.close()
    env = EvoSceneFetchEnv("remember_side", resolution=16)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="blocked gripper"):
        EvoSceneFetchEnv("reach", resolution=16).scene.hold_fingers(0.02)
    env.close()


def test_privileged_teacher_depth_sees_under_the_cover_and_the_cameras_do_not():
    """The privileged teacher frame is rendered without the cover, the policy's views and the normal teacher
    frame keep it; the cover is back for the next observation."""
    env = EvoSceneFetchEnv("occluded_reach", resolution=RES)
    env.reset(seed=1)
    task = env.task_obj
    obs = hold(env, task.cue_steps)  # the cover has dropped
    rc = project(env, "head", [*task.goal_xy, TABLE_TOP_Z + 2 * task.puck_half_height])  # the puck's top

    def depths():
        return env.teacher_frame()["head"]["depth"][rc], env.teacher_frame(privileged=True)["head"]["depth"][rc]

    seen, full = depths()
    assert full > seen + 0.005  # the puck's top lies under the cover's top
    env.scene.set_marker_xy("goal", task.goal_xy + 0.5)  # the puck taken away: bare table where it stood
    env.scene.forward()
    seen_without, full_without = depths()
    assert full_without > full + 0.02  # the privileged depth shows the puck (3 cm above the table) ...
    assert seen_without == seen  # ... the cameras' depth does not
    env.scene.set_marker_xy("goal", task.goal_xy)
    env.scene.forward()
    assert looks_like(pixel(obs, rc, "head"), OCCLUDER_RGBA)
    assert looks_like(pixel(hold(env, 1), rc, "head"), OCCLUDER_RGBA)
    env.reset(seed=1)  # before the cover drops there is nothing to remove: both depths agree
    np.testing.assert_array_equal(env.teacher_frame()["head"]["depth"],
                                  env.teacher_frame(privileged=True)["head"]["depth"])
    env.close()


def test_remember_side_privileged_teacher_sees_the_named_pad_raised_and_the_cameras_do_not():
    """Through the delay (pads hidden) the privileged depth shows the cued pad as a post, not the other one;
    the normal teacher frame and the policy's pixels are those of a scene never rendered privileged."""
    seed = 3
    plain = EvoSceneFetchEnv("remember_side", resolution=RES)
    plain_obs, _ = plain.reset(seed=seed)
    env = EvoSceneFetchEnv("remember_side", resolution=RES)
    obs, _ = env.reset(seed=seed)
    task = env.task_obj
    named, other = task.answer(), next(s for s in task.pad_xy if s != task.answer())
    top = TABLE_TOP_Z + task.raised_pad_half_height
    for t in range(task.decision_step + 2):
        seen, full = env.teacher_frame()["head"]["depth"], env.teacher_frame(privileged=True)["head"]["depth"]
        rc_named = project(env, "head", [*task.pad_xy[named], top])
        rc_other = project(env, "head", [*task.pad_xy[other], top])
        assert full[rc_named] < seen[rc_named] - 0.01, f"step {t}: the named pad should stand out in depth"
        assert full[rc_other] == seen[rc_other], f"step {t}: the other pad stays as the cameras see it"
        np.testing.assert_array_equal(seen, plain.teacher_frame()["head"]["depth"])
        for v in obs["pixels"]:
            np.testing.assert_array_equal(obs["pixels"][v], plain_obs["pixels"][v])
        obs, plain_obs = hold(env, 1), hold(plain, 1)
    env.close()
    plain.close()


def test_remember_color_cue_vanishes_and_candidates_appear_at_the_decision():
    env = EvoSceneFetchEnv("remember_color", resolution=RES)
    obs, _ = env.reset(seed=2)
    task = env.task_obj
    z = TABLE_TOP_Z + 2 * task.cube_half  # top faces
    cue_rc = project(env, "external", [*task.cue_xy, z])
    cubes = {c: project(env, "external", [*xy, z]) for c, xy in task.cube_xy.items()}
    for t in range(task.decision_step + 1):
        assert looks_like(pixel(obs, cue_rc), task.colors[task.cue]) == (t < task.cue_steps), t
        for c, rc in cubes.items():
            assert looks_like(pixel(obs, rc), task.colors[c]) == (t >= task.decision_step), (t, c)
        obs = hold(env, 1)
    env.close()


@pytest.mark.parametrize("task", MEMORY_TASKS)
def test_no_state_leak_until_the_decision(task):
    """The expert's state and actions are the same for two different cues, step by step, up to the decision."""
    env = EvoSceneFetchEnv(task, resolution=16)
    runs = {}
    for seed in range(20):
        states, actions = [], []
        ok, _ = run_expert_episode(env, seed, lambda obs, a, info: (states.append(obs["agent_pos"]), actions.append(a)))
        facts = env.task_obj.episode_facts()
        key = str(facts.get("cue", facts.get("goal_xy")))
        assert ok
        runs.setdefault(key, (np.array(states), np.array(actions), facts["decision_step"]))
        if len(runs) == 2:
            break
    env.close()
    (s1, a1, d1), (s2, a2, d2) = runs.values()
    assert d1 == d2  # clean setting: one timeline
    np.testing.assert_array_equal(s1[: d1 + 1], s2[: d1 + 1])
    assert not a1[:d1].any() and not a2[:d1].any()  # no-op actions through cue and delay
    assert not np.array_equal(a1[d1], a2[d1])  # the decision differs


@pytest.mark.parametrize("task", MEMORY_TASKS)
def test_timeline_in_whole_periods_and_decision_two_calls_after_the_cue(task):
    for randomized in (False, True):
        env = EvoSceneFetchEnv(task, resolution=16, randomized=randomized)
        timelines = set()
        for seed in range(12):
            env.reset(seed=seed)
            t = env.task_obj
            assert t.cue_steps % REOBSERVE_STEPS == 0 and t.cue_steps >= REOBSERVE_STEPS
            assert t.delay_steps % REOBSERVE_STEPS == 0 and t.delay_steps >= 2 * REOBSERVE_STEPS
            assert t.decision_step + t.reach_budget <= env._max_episode_steps
            timelines.add((t.cue_steps, t.delay_steps))
        assert (len(timelines) > 2) == randomized, timelines  # Rand draws cue length and delay per episode
        env.close()


def test_reobserve_steps_scales_the_timeline():
    env = EvoSceneFetchEnv("remember_side", resolution=16, reobserve_steps=8)
    env.reset(seed=0)
    t = env.task_obj
    assert (t.cue_steps, t.delay_steps) == (16, 16) and env._max_episode_steps == 8 * 7 + t.reach_budget
    env.close()
    with pytest.raises(ValueError, match="reobserve_steps must be a positive int"):
        EvoSceneFetchEnv("remember_side", reobserve_steps=0)
    assert issubclass(type(t), MemoryTask)


def wrong_target(t) -> np.ndarray:
    if t.name == "remember_side":
        return t.pad_target("left" if t.side_of[t.cue] == "right" else "right")
    if t.name == "remember_color":
        return t.cube_target(next(c for c in t.colors if c != t.cue))
    # occluded_reach: a point on the cover at least 9 cm from the marker along each axis (uncovered_reach: on
    # the table there, inside the area the puck is drawn from)
    away = t.cover_xy + 0.09 * np.where(t.goal_xy > t.cover_xy, -1.0, 1.0)
    return np.array([*away, t.touch_height])


@pytest.mark.parametrize("task", MEMORY_TASKS)
def test_touching_a_wrong_candidate_ends_the_episode_as_failure(task):
    env = EvoSceneFetchEnv(task, resolution=16)
    env.reset(seed=0)
    wrong = wrong_target(env.task_obj)
    for t in range(env._max_episode_steps):
        # The expert's own motion, aimed at a wrong candidate.
        move = toward(env.scene.grip_pos(), wrong, gain=3.0, max_speed=0.5) if t >= env.task_obj.decision_step else 0
        obs, reward, terminated, truncated, info = env.step(action(np.zeros(3) + move, 0.0))
        if terminated or truncated:
            break
    assert terminated and not info["is_success"]
    assert np.linalg.norm(env.scene.grip_pos() - wrong) < 0.03
    env.close()


@pytest.mark.parametrize("task", MEMORY_TASKS)
def test_the_answer_is_the_candidate_the_expert_reaches(task):
    env = EvoSceneFetchEnv(task, resolution=16, randomized=True)
    answers = set()
    for seed in range(6):
        env.reset(seed=seed)
        t = env.task_obj
        points = t.candidates()
        np.testing.assert_allclose(points[t.answer()], t.target())
        answers.add(t.answer())
        if len(points) > 1:  # the others are the wrong candidates, apart from the answer
            assert min(np.linalg.norm(p - t.target()) for k, p in points.items() if k != t.answer()) > 0.05
    # The answer follows the episode's cue (occluded_reach and uncovered_reach have one candidate, the marker).
    assert len(answers) == 1 if task in ONE_CANDIDATE else len(answers) >= 2
    env.close()


@pytest.mark.parametrize("task", MEMORY_TASKS)
def test_reaching_the_answer_before_the_decision_ends_the_episode_as_failure(task):
    """Setting off while the cue is in view needs no memory: an early touch of the right candidate fails."""
    env = EvoSceneFetchEnv(task, resolution=16, randomized=True)
    seed = 0
    while env.reset(seed=seed) and env.task_obj.decision_step < 24:  # a timeline long enough to arrive early
        seed += 1
    t = env.task_obj
    for _ in range(env._max_episode_steps):
        move = toward(env.scene.grip_pos(), t.target(), gain=3.0, max_speed=0.5)
        obs, reward, terminated, truncated, info = env.step(action(move, 0.0))
        if terminated or truncated:
            break
    assert terminated and not info["is_success"] and reward == 0.0
    assert info["steps"] <= t.decision_step and t.near(env.scene, t.target())
    env.close()
