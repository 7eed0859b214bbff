"""The EvoScene Fetch suite: views, proprio-only state, seeding, dropout, cue, camera geometry, config."""

from __future__ import annotations

import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_evoscene.keys import STATE_DIM, VIEWS  # noqa: E402
from lerobot_evoscene.envs import GYM_IDS, TASK_NAMES, EvoSceneFetchEnvConfig  # noqa: E402
from lerobot_evoscene.envs.fetch_scene import MultiViewCamera  # noqa: E402
from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv  # noqa: E402
from lerobot_evoscene.envs.tasks import GREY  # noqa: E402


@pytest.fixture(scope="module")
def envs():
    made = {t: EvoSceneFetchEnv(t) for t in TASK_NAMES}
    yield made
    for e in made.values():
        e.close()


def test_at_least_four_tasks_with_instructions(envs):
    assert set(TASK_NAMES) >= {"pick_place", "push", "stack", "cue_goal"}
    for name, env in envs.items():
        assert isinstance(env.task, str) and env.task == name
        assert isinstance(env.task_description, str) and len(env.task_description.split()) >= 4
        assert env.metadata["render_fps"] == 25
        assert 50 <= env._max_episode_steps <= 100


@pytest.mark.parametrize("task", TASK_NAMES)
def test_three_views_and_state_shapes(envs, task):
    env = envs[task]
    obs, info = env.reset(seed=0)
    assert set(obs["pixels"]) == set(VIEWS)
    for v in VIEWS:
        img = obs["pixels"][v]
        assert img.shape == (96, 96, 3) and img.dtype == np.uint8
        assert img.std() > 5, f"{task}/{v} looks blank"
    assert obs["agent_pos"].shape == (STATE_DIM,) and obs["agent_pos"].dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(info["is_success"], bool)
    frame = env.render()
    assert frame.shape == (96, 3 * 96, 3) and frame.dtype == np.uint8


def test_resolution_is_configurable():
    env = EvoSceneFetchEnv("push", resolution=64)
    obs, _ = env.reset(seed=1)
    assert all(obs["pixels"][v].shape == (64, 64, 3) for v in VIEWS)
    env.close()


def test_msaa_samples_changes_only_the_edges_and_reaches_the_env_from_the_config():
    frames = {}
    for samples in (4, 0):
        env = EvoSceneFetchEnv("push", msaa_samples=samples)
        obs, _ = env.reset(seed=3)
        frames[samples] = obs["pixels"]["external"].astype(int)
        env.close()
    diff = np.abs(frames[4] - frames[0]).max(axis=-1)
    # Same scene, same camera: anti-aliasing moves only the pixels on edges, so most are unchanged.
    assert diff.max() > 0 and (diff > 0).mean() < 0.25
    cfg = EvoSceneFetchEnvConfig(task="push", msaa_samples=0)
    vec = cfg.create_envs(n_envs=1)["push"][0]
    obs, _ = vec.reset(seed=[3])
    assert np.array_equal(obs["pixels"]["external"][0].astype(int), frames[0])
    vec.close()
    assert EvoSceneFetchEnvConfig(task="push").gym_kwargs["msaa_samples"] == 4  # recordings before the option
    for bad in (-1, 17, 2.0, True):
        with pytest.raises(ValueError, match=r"--env.msaa_samples is the number of anti-aliasing samples.*\[0, 16\]"):
            EvoSceneFetchEnvConfig(task="push", msaa_samples=bad)
        with pytest.raises(ValueError, match="msaa_samples is the number of anti-aliasing samples"):
            EvoSceneFetchEnv("push", msaa_samples=bad)


def test_agent_pos_carries_no_object_pose(envs):
    env = envs["pick_place"]
    obs, _ = env.reset(seed=3)
    before_state = obs["agent_pos"].copy()
    before_img = obs["pixels"]["external"].copy()
    pos = env.scene.block_pos("block_red")
    env.scene.set_block_pose("block_red", pos + [0.08, -0.1, 0.0])
    env.scene.set_marker_xy("goal", env.scene.marker_xy("goal") + [-0.05, 0.05])
    env.scene.forward()
    after = env._observe()
    np.testing.assert_array_equal(after["agent_pos"], before_state)
    # ... while the cameras do see the move.
    assert np.abs(after["pixels"]["external"].astype(int) - before_img).sum() > 1000


def test_same_seed_same_frames_different_seed_different(envs):
    env = envs["stack"]
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    for v in VIEWS:
        np.testing.assert_array_equal(a["pixels"][v], b["pixels"][v])
    assert any(not np.array_equal(a["pixels"][v], c["pixels"][v]) for v in VIEWS)
    np.testing.assert_array_equal(a["agent_pos"], b["agent_pos"])


def test_randomized_widens_placement():
    def spread(randomized):
        env = EvoSceneFetchEnv("pick_place", resolution=16, randomized=randomized)
        pts = []
        for s in range(25):
            env.reset(seed=s)
            pts.append(env.scene.block_pos("block_red")[:2] - env.scene.grip_pos()[:2])
        env.close()
        return np.abs(np.array(pts)).max()

    clean, rand = spread(False), spread(True)
    assert clean <= 0.101 and rand > clean + 0.02


def test_view_dropout_blanks_views_but_not_render():
    env = EvoSceneFetchEnv("push", view_dropout=1.0)
    obs, _ = env.reset(seed=0)
    assert all(obs["pixels"][v].max() == 0 for v in VIEWS)
    assert env.render().std() > 5
    env.close()
    env = EvoSceneFetchEnv("push", view_dropout=0.5)
    env.reset(seed=0)
    blank = []
    for _ in range(20):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
        blank += [obs["pixels"][v].max() == 0 for v in VIEWS]
    env.close()
    assert 0.25 < np.mean(blank) < 0.75
    # Dropout draws its own randomness: the layout of a seed does not depend on it.
    a, b = EvoSceneFetchEnv("push"), EvoSceneFetchEnv("push", view_dropout=0.5)
    a.reset(seed=5), b.reset(seed=5)
    np.testing.assert_array_equal(a.scene.block_pos("block_red"), b.scene.block_pos("block_red"))
    a.close(), b.close()


def _project(env, view, point):
    k = env.camera.intrinsics(view).astype(np.float64)
    t_wc = env.camera.extrinsics(env.scene.data, view).astype(np.float64)
    p_cam = np.linalg.inv(t_wc) @ np.append(point, 1.0)
    uv = k @ p_cam[:3]
    return uv[:2] / uv[2], p_cam[2]


def test_cue_visible_only_early_and_camera_geometry_consistent():
    env = EvoSceneFetchEnv("cue_goal", resolution=96)
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        if env.task_obj.cue == "red":
            break
    lamp = np.array(env.task_obj.lamp_pos)
    (u, v), z = _project(env, "external", lamp)
    assert 0 <= u < 96 and 0 <= v < 96 and z > 0
    px = obs["pixels"]["external"][int(round(v)), int(round(u))].astype(int)
    assert px[0] > px[1] + 60 and px[0] > px[2] + 60, f"lamp pixel {px} should be red while cued"
    # Depth at the projected pixel is the lamp's surface: camera-z of its centre minus about its radius.
    depth = env.teacher_frame()["external"]["depth"]
    assert abs(depth[int(round(v)), int(round(u))] - (z - 0.03)) < 0.03
    for _ in range(env.task_obj.cue_steps):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    np.testing.assert_allclose(env.scene.model.geom("cue").rgba, GREY)
    px = obs["pixels"]["external"][int(round(v)), int(round(u))].astype(int)
    assert np.ptp(px) < 30, f"lamp pixel {px} should be grey after the cue"
    env.close()


def test_teacher_frame_shapes_and_conventions(envs):
    env = envs["pick_place"]
    env.reset(seed=0)
    tf = env.teacher_frame()
    for v in VIEWS:
        d, k, t = tf[v]["depth"], tf[v]["intrinsics"], tf[v]["extrinsics"]
        assert d.shape == (96, 96) and d.dtype == np.float32 and 0 < d.min() and d.max() <= 10.0
        assert k.shape == (3, 3) and k[0, 2] == pytest.approx(47.5) and k[2, 2] == 1
        assert t.shape == (4, 4)
        r = t[:3, :3].astype(np.float64)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-5)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-5)
    # OpenCV z axis points from the camera towards the table for the external view.
    (u, v), z = _project(env, "external", env.scene.block_pos("block_red"))
    assert z > 0 and 0 <= u < 96 and 0 <= v < 96


def test_gym_ids_registered_and_makeable():
    assert set(GYM_IDS) == set(TASK_NAMES)
    env = gym.make(GYM_IDS["push"], resolution=32)
    obs, _ = env.reset(seed=0)
    assert obs["pixels"]["head"].shape == (32, 32, 3)
    env.close()


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match=r"Unknown EvoScene task 'fly'.*pick_place"):
        EvoSceneFetchEnv("fly")
    for bad in (0, -96):
        with pytest.raises(ValueError, match="resolution must be a positive int"):
            EvoSceneFetchEnv("push", resolution=bad)
    with pytest.raises(ValueError, match="view_dropout"):
        EvoSceneFetchEnv("push", view_dropout=1.5)
    empty = mujoco.MjModel.from_xml_string("<mujoco><worldbody><camera name='lidar'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match=r"Camera 'head_camera_rgb' \(view 'head'\) is not in the model.*lidar"):
        MultiViewCamera(empty, 32)
    with pytest.raises(ValueError, match="Unknown view 'top'"):
        MultiViewCamera(empty, 32, views=("top",))


def test_env_config_features_tasks_and_errors():
    cfg = EvoSceneFetchEnvConfig(task="stack", resolution=64)
    assert cfg.type == "evoscene_fetch"
    assert cfg.features["pixels/head"].shape == (64, 64, 3)
    assert cfg.features["agent_pos"].shape == (STATE_DIM,)
    assert cfg.features_map == {
        "action": "action",
        "agent_pos": "observation.state",
        "pixels/head": "observation.images.head",
        "pixels/wrist": "observation.images.wrist",
        "pixels/external": "observation.images.external",
    }
    with pytest.raises(ValueError, match=r"Unknown EvoScene task\(s\) \['stak'\].*valid --env.task values"):
        EvoSceneFetchEnvConfig(task="stak")
    with pytest.raises(ValueError, match="--env.resolution must be a positive int"):
        EvoSceneFetchEnvConfig(resolution=0)
    with pytest.raises(ValueError, match="view_dropout"):
        EvoSceneFetchEnvConfig(view_dropout=-0.1)


def test_env_config_creates_vector_envs():
    from lerobot.envs.utils import preprocess_observation

    cfg = EvoSceneFetchEnvConfig(task="pick_place,cue_goal", resolution=32, episode_length=5)
    envs = cfg.create_envs(n_envs=2)
    assert set(envs) == {"pick_place", "cue_goal"}
    vec = envs["cue_goal"][0]
    obs, _ = vec.reset(seed=[0, 1])
    batch = preprocess_observation(obs)
    expected = {cfg.features_map[k] for k in cfg.features if k != "action"}
    assert expected <= set(batch)
    assert batch["observation.images.wrist"].shape == (2, 3, 32, 32)
    assert list(vec.call("_max_episode_steps")) == [5, 5]
    for _ in range(5):
        obs, r, term, trunc, info = vec.step(np.zeros((2, 4), dtype=np.float32))
    assert trunc.all()
    for e in envs.values():
        e[0].close()


def test_plugin_modules_import_without_mujoco():
    code = (
        "import sys, lerobot_evoscene.envs, lerobot_evoscene.envs.env_config; "
        "heavy = [m for m in ('mujoco', 'gymnasium_robotics') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=os.path.dirname(os.path.dirname(__file__)))


def test_env_takes_a_built_task_whose_scene_parameters_it_uses():
    from lerobot_evoscene.envs.tasks import OccludedReachTask, make_task

    task = OccludedReachTask()
    task.puck_half_height = 0.004  # on this instance only
    env = EvoSceneFetchEnv(task, resolution=32)
    assert env.task == "occluded_reach" and env.task_obj is task
    assert env.scene.model.geom("goal").size[1] == pytest.approx(0.004)
    default = EvoSceneFetchEnv("occluded_reach", resolution=32)
    assert default.scene.model.geom("goal").size[1] == pytest.approx(OccludedReachTask.puck_half_height)
    assert OccludedReachTask.puck_half_height != 0.004
    with pytest.raises(ValueError, match="reobserve_steps sets the period"):
        EvoSceneFetchEnv(make_task("remember_side"), reobserve_steps=8)
    env.close()
    default.close()
