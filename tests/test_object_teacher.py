"""The sim_objects teacher: where each task object shows, from MuJoCo's segmentation render. It sees what depth
misses (the reach goal, a flat disc; the cue's colour), follows the object when it moves, loses a hidden one,
and on a recorded frame its targets put the reach goal in the token the goal projects into."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_evoscene.keys import OBJECT_CLASSES, VIEWS
from lerobot_evoscene.teachers import TeacherGrid, make_teacher

GREEN, RED, BLUE, COVER = (OBJECT_CLASSES.index(c) + 1 for c in ("green", "red", "blue", "cover"))
GOAL_Z = 0.4005  # the goal disc's top: the table top plus its half height


def project(point, intrinsics, cam_to_world) -> tuple[float, float]:
    """World point -> (u, v) pixel (OpenCV, as keys documents the teacher data)."""
    world_to_cam = np.linalg.inv(np.asarray(cam_to_world, dtype=np.float64).reshape(4, 4))
    cam = world_to_cam @ np.array([*point, 1.0])
    uvw = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3) @ cam[:3]
    return uvw[0] / uvw[2], uvw[1] / uvw[2]


def columns(frame: dict) -> dict[str, torch.Tensor]:
    """One env teacher frame as a batch of one, in the recorded columns' layout."""
    out = {}
    for v in VIEWS:
        f = frame[v]
        out[f"teacher.depth.{v}"] = torch.from_numpy(f["depth"])[None]
        out[f"teacher.objects.{v}"] = torch.from_numpy(f["objects"])[None]
        out[f"teacher.intrinsics.{v}"] = torch.from_numpy(f["intrinsics"]).reshape(1, 9)
        out[f"teacher.extrinsics.{v}"] = torch.from_numpy(f["extrinsics"]).reshape(1, 16)
    return out


def cameras() -> list[str]:
    return [f"observation.images.{v}" for v in VIEWS]


@pytest.fixture(scope="module")
def reach():
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    env = EvoSceneFetchEnv("reach", resolution=64, randomized=True)
    env.reset(seed=3)
    yield env
    env.close()


def test_the_goal_shows_where_it_projects_in_the_class_map(reach):
    frame = reach.teacher_frame(objects=True)
    goal = [*reach.task_obj.goal_xy, GOAL_Z]
    u, v = project(goal, frame["head"]["intrinsics"], frame["head"]["extrinsics"])
    classes = frame["head"]["objects"]
    assert classes.shape == (64, 64) and classes[round(v), round(u)] == GREEN
    # Only the goal is a task object in reach: everything else (table, robot, floor) is class 0.
    assert set(np.unique(classes)) == {0, GREEN}
    ys, xs = np.nonzero(classes == GREEN)
    assert abs(xs.mean() - u) < 2 and abs(ys.mean() - v) < 2


def test_moving_the_goal_moves_its_occupancy_while_depth_barely_changes(reach):
    teacher = make_teacher("sim_objects", TeacherGrid.from_sizes(112))
    geometry = make_teacher("sim_geometry", TeacherGrid.from_sizes(112))
    n_depth, n_scene = geometry.feature_dims(None)
    assert teacher.feature_dims(None) == (n_depth + len(OBJECT_CLASSES), n_scene + len(OBJECT_CLASSES))
    before = teacher.features(columns(reach.teacher_frame(objects=True)), cameras())
    xy = reach.scene.marker_xy("goal")
    try:
        reach.scene.set_marker_xy("goal", xy + [0.08, -0.06])
        reach.scene.forward()
        after = teacher.features(columns(reach.teacher_frame(objects=True)), cameras())
    finally:
        reach.scene.set_marker_xy("goal", xy)
        reach.scene.forward()
    # The geometric part is sim_geometry's, unchanged by this teacher.
    live = geometry.features(columns(reach.teacher_frame(objects=True)), cameras())
    torch.testing.assert_close(before["scene"][..., :n_scene], live["scene"])
    torch.testing.assert_close(before["depth"][..., :n_depth], live["depth"])
    green = OBJECT_CLASSES.index("green")
    for kind, n in (("depth", n_depth), ("scene", n_scene)):
        occupancy_moved = (after[kind][..., n + green] - before[kind][..., n + green]).abs().max()
        depth_moved = (after[kind][..., :n] - before[kind][..., :n]).abs().max()
        assert occupancy_moved > 0.2 and occupancy_moved > 20 * depth_moved, (kind, occupancy_moved, depth_moved)
        assert before[kind][..., n:].min() >= 0 and before[kind][..., n:].sum(-1).max() <= 1 + 1e-6


def test_the_cue_colour_names_its_class_and_a_hidden_cue_shows_nowhere():
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv
    from lerobot_evoscene.envs.tasks import BLUE as BLUE_RGBA

    env = EvoSceneFetchEnv("remember_side", resolution=64, randomized=False)
    try:
        env.reset(seed=0)
        env.scene.set_rgba("cue", (0.85, 0.12, 0.12, 1.0))
        assert RED in env.teacher_frame(objects=True)["head"]["objects"]
        env.scene.set_rgba("cue", BLUE_RGBA)
        seen = env.teacher_frame(objects=True)["head"]["objects"]
        assert BLUE in seen and RED not in seen
        env.scene.set_visible("cue", False)
        assert BLUE not in env.teacher_frame(objects=True)["head"]["objects"]
    finally:
        env.close()


def test_under_the_cover_the_goal_shows_only_to_the_privileged_teacher():
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    env = EvoSceneFetchEnv("occluded_reach", resolution=64, randomized=False)
    try:
        env.reset(seed=0)
        assert GREEN in env.teacher_frame(objects=True)["head"]["objects"]  # the cue: the puck in view
        env.scene.set_visible("occluder", True)
        env.scene.forward()
        cameras_see = env.teacher_frame(objects=True)["head"]["objects"]
        teacher_sees = env.teacher_frame(privileged=True, objects=True)["head"]["objects"]
        assert COVER in cameras_see and GREEN not in cameras_see
        assert GREEN in teacher_sees and COVER not in teacher_sees
    finally:
        env.close()


@pytest.mark.slow
def test_on_a_recorded_reach_frame_the_targets_put_the_goal_where_it_projects(tmp_path):
    from lerobot_evoscene.data.episode_events import read_episode_record
    from lerobot_evoscene.data.precompute_teachers import precompute_teachers
    from lerobot_evoscene.data.record_suite import record_suite
    from lerobot_evoscene.data.teacher_data import read_columns
    from lerobot_evoscene.teachers import TeacherCache
    from lerobot_evoscene.teachers.base import TeacherError

    root = record_suite(tmp_path / "reach", "local/reach", "reach", episodes=1, seed=3, randomized=True,
                        resolution=64, teacher_objects=True)
    path = precompute_teachers(root, "local/reach", teacher="sim_objects", image_size=112, progress=False)
    cache = TeacherCache.load(path)
    goal = [*read_episode_record(root, 0)["facts"]["goal_xy"], GOAL_Z]
    data = read_columns(root, [f"teacher.{k}.head" for k in ("intrinsics", "extrinsics")])
    n_scene = make_teacher("sim_geometry", TeacherGrid.from_sizes(112)).feature_dims(None)[1]
    green = OBJECT_CLASSES.index("green")
    grid = TeacherGrid.from_sizes(112).scene_grid  # 4 x 4 tokens per view
    for i in (0, 5):
        u, v = project(goal, data["teacher.intrinsics.head"][i].numpy(), data["teacher.extrinsics.head"][i].numpy())
        token = int(v / 64 * grid) * grid + int(u / 64 * grid)
        scene = cache.targets(torch.tensor([i]), "scene", ["observation.images.head"])[0, 0]  # (tokens, dims)
        occupancy = scene[:, n_scene + green]
        assert occupancy[token] > 0 and int(occupancy.argmax()) == token, (i, token, occupancy)
    # A recording without the object maps is refused with the flag that records them.
    plain = record_suite(tmp_path / "plain", "local/plain", "reach", episodes=1, resolution=32)
    with pytest.raises(TeacherError, match="--teacher-objects"):
        precompute_teachers(plain, "local/plain", teacher="sim_objects", image_size=56, progress=False)
