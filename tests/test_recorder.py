"""Recorder round trips through real LeRobotDatasets (video + parquet), read back as training reads them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_evoscene.keys import (  # noqa: E402
    VIEWS,
    depth_key,
    extrinsics_key,
    image_key,
    intrinsics_key,
    teacher_keys,
)
from lerobot_evoscene.data.record_suite import record_suite, record_suite_report  # noqa: E402
from lerobot_evoscene.data.video import video_backend  # noqa: E402
from lerobot_evoscene.envs import EvoSceneFetchEnvConfig  # noqa: E402

RES = 64


@pytest.fixture(scope="module")
def suite_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "pick_place"
    report = record_suite_report(root, "local/test_pick_place", "pick_place", episodes=2, seed=7, resolution=RES)
    return root, report


@pytest.mark.slow
def test_report_and_layout(suite_ds):
    root, report = suite_ds
    assert report.episodes == 2 and report.frames > 40 and report.seeds[:1] == [7]
    assert (root / "meta" / "info.json").exists()
    for v in VIEWS:
        assert list((root / "videos" / image_key(v)).rglob("*.mp4"))


@pytest.mark.slow
def test_round_trip_with_future_frames_and_padding(suite_ds):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, report = suite_ds
    fps = 25
    deltas = {
        image_key("head"): [0.0, 4 / fps],
        "observation.state": [0.0, 1 / fps],
        "action": [i / fps for i in range(8)],
    }
    ds = LeRobotDataset("local/test_pick_place", root=root, delta_timestamps=deltas, video_backend=video_backend())
    assert ds.num_episodes == 2 and len(ds) == report.frames and ds.fps == fps
    first = ds[0]
    assert first[image_key("head")].shape == (2, 3, RES, RES)
    assert first[image_key("wrist")].shape == (3, RES, RES)
    assert first["observation.state"].shape == (2, 10)
    assert first["action"].shape == (8, 4)
    assert not first["action_is_pad"].any()
    assert first["task"] == "pick up the red block and place it on the green marker"
    # The last frame of episode 0: every future step is padding.
    last0 = int(ds.meta.episodes[0]["dataset_to_index"]) - 1
    last = ds[last0]
    assert last["episode_index"].item() == 0 and ds[last0 + 1]["episode_index"].item() == 1
    assert last["action_is_pad"].tolist() == [False] + [True] * 7
    assert last[f"{image_key('head')}_is_pad"].tolist() == [False, True]
    # Frames decode to real images (not black) in [0, 1].
    img = first[image_key("external")]
    assert 0.0 <= img.min() and img.max() <= 1.0 and img.std() > 0.02
    # Future frame differs from the present one: the arm moves.
    assert (first[image_key("head")][1] - first[image_key("head")][0]).abs().mean() > 1e-3


@pytest.mark.slow
def test_teacher_keys_round_trip_and_match_env(suite_ds):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.data.teacher_data import read_columns, teacher_view
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    root, report = suite_ds
    ds = LeRobotDataset("local/test_pick_place", root=root, video_backend=video_backend())
    assert not any(k.startswith("observation.") for k in teacher_keys())
    assert teacher_view(root) == "cameras"  # the default teacher sees what the policy sees
    assert not set(teacher_keys()) & set(ds.features)  # beside the table: lerobot-train never loads them
    data = read_columns(root, teacher_keys())
    assert data["index"].tolist() == list(range(report.frames))
    ep0 = ds.meta.episodes[0]
    assert (data["episode_index"][: ep0["length"]] == 0).all() and (data["episode_index"][ep0["length"]:] == 1).all()
    env = EvoSceneFetchEnv("pick_place", resolution=RES)
    env.reset(seed=7)  # the first recorded episode's seed
    tf = env.teacher_frame()
    for v in VIEWS:
        d = data[depth_key(v)][0].numpy()
        assert d.shape == (RES, RES) and d.dtype == np.float32 and 0 < d.min() and d.max() <= 10.0
        np.testing.assert_allclose(d, tf[v]["depth"], atol=1e-5)
        np.testing.assert_allclose(data[intrinsics_key(v)][0].numpy(), tf[v]["intrinsics"].reshape(9), atol=1e-5)
        np.testing.assert_allclose(data[extrinsics_key(v)][0].numpy(), tf[v]["extrinsics"].reshape(16), atol=1e-5)
    env.close()


@pytest.mark.slow
def test_dataset_keys_match_env_config(suite_ds):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.utils.feature_utils import dataset_to_policy_features

    root, _ = suite_ds
    meta = LeRobotDatasetMetadata("local/test_pick_place", root=root)
    from_ds = dataset_to_policy_features(meta.features)
    from_env = env_to_policy_features(EvoSceneFetchEnvConfig(task="pick_place", resolution=RES))
    assert {k: (f.type, f.shape) for k, f in from_ds.items()} == {k: (f.type, f.shape) for k, f in from_env.items()}


@pytest.mark.slow
def test_refuses_to_overwrite_unless_asked(suite_ds, tmp_path):
    root, _ = suite_ds
    with pytest.raises(FileExistsError, match="already exists. Pass --overwrite"):
        record_suite(root, "local/x", "pick_place", episodes=1)
    target = tmp_path / "again"
    target.mkdir()
    (target / "stale.txt").write_text("old")
    out = record_suite(target, "local/x", "push", episodes=1, resolution=32, overwrite=True, teacher=False)
    assert out == target and not (target / "stale.txt").exists() and (target / "meta" / "info.json").exists()


@pytest.mark.slow
def test_failed_expert_episodes_are_not_written(tmp_path):
    # Three steps are too few for any expert: every attempt fails, nothing is saved, the error says so.
    with pytest.raises(RuntimeError, match=r"succeeded on only 0 of 12 attempts"):
        record_suite(tmp_path / "fail", "local/f", "stack", episodes=1, resolution=16, episode_length=3, teacher=False)
    assert not list((tmp_path / "fail").rglob("*.mp4"))
    assert not list((tmp_path / "fail").glob("data/**/*.parquet"))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="Unknown EvoScene task 'jump'"):
        record_suite(tmp_path / "a", "local/a", "jump", episodes=1)
    with pytest.raises(ValueError, match="--resolution must be a positive int"):
        record_suite(tmp_path / "b", "local/b", "push", episodes=1, resolution=0)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.slow
def test_cli_rejects_existing_root_and_unknown_task(suite_ds):
    root, _ = suite_ds
    cmd = [sys.executable, "-m", "lerobot_evoscene.data.record_suite", "--repo-id", "local/x", "--episodes", "1"]
    cwd = Path(__file__).resolve().parents[1]
    r = subprocess.run([*cmd, "--root", str(root), "--task", "push"], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 2 and "--overwrite" in r.stderr
    r = subprocess.run([*cmd, "--root", str(root) + "_n", "--task", "lift"], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 2 and "invalid choice: 'lift'" in r.stderr and "pick_place" in r.stderr


@pytest.mark.slow
def test_event_schedule_round_trips_per_episode(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.data.episode_events import EVENTS_DIR, read_episode_events, read_episode_record
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    root = tmp_path / "rs"
    extra = "drop_view:wrist@30;move:pad_left:0.0,0.01@2"
    report = record_suite_report(root, "local/rs", "remember_side", episodes=2, seed=3, randomized=True,
                                 resolution=32, teacher=False, events=extra)  # fmt: skip
    env = EvoSceneFetchEnv("remember_side", resolution=32, randomized=True, events=extra)
    for i, seed in enumerate(report.seeds):
        env.reset(seed=seed)  # replays the recorded episode's layout
        record = read_episode_record(root, i)
        assert record["events"] == env.episode_events.events == read_episode_events(root, i)
        assert {str(e) for e in record["events"]} >= set(extra.split(";")) | {f"hide:cue@{env.task_obj.cue_steps}"}
        assert record["facts"] == env.task_obj.episode_facts() and record["facts"]["cue"] in ("red", "blue")
    env.close()
    assert LeRobotDataset("local/rs", root=root, video_backend=video_backend()).num_episodes == 2
    assert sorted(p.name for p in (root / EVENTS_DIR).iterdir()) == ["episode_000000.json", "episode_000001.json"]


@pytest.mark.slow
def test_privileged_teacher_is_recorded_as_such(tmp_path):
    from lerobot_evoscene.data.teacher_data import teacher_view

    root = tmp_path / "occ"
    record_suite_report(root, "local/occ", "occluded_reach", episodes=1, seed=0, resolution=32,
                        privileged_teacher=True)
    assert teacher_view(root) == "privileged"
    with pytest.raises(ValueError, match="--no-teacher"):
        record_suite_report(tmp_path / "x", "local/x", "occluded_reach", episodes=1, teacher=False,
                            privileged_teacher=True)


@pytest.mark.slow
def test_no_events_no_schedule_files(suite_ds):
    from lerobot_evoscene.data.episode_events import EVENTS_DIR, read_episode_record

    root, _ = suite_ds
    assert not (root / EVENTS_DIR).exists()  # a task without events records exactly what it did before
    assert read_episode_record(root, 0) == {"episode_index": 0, "events": (), "facts": {}}


def test_bad_event_schedule_is_refused_before_recording(tmp_path):
    with pytest.raises(ValueError, match=r"--events: cannot read 'hide:goal'.*KIND\[:TARGET"):
        record_suite(tmp_path / "e", "local/e", "reach", episodes=1, events="hide:goal")
    assert not (tmp_path / "e").exists()


def test_metaworld_features_match_lerobot_metaworld_env():
    from lerobot.envs.configs import MetaworldEnv as MetaworldEnvConfig
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_evoscene.data.record_metaworld import metaworld_features

    from_env = env_to_policy_features(MetaworldEnvConfig(task="door-open-v3"))
    from_ds = dataset_to_policy_features(metaworld_features())
    assert {k: (f.type, f.shape) for k, f in from_ds.items()} == {k: (f.type, f.shape) for k, f in from_env.items()}


def test_metaworld_unknown_task(tmp_path):
    from lerobot_evoscene.data.record_metaworld import record_metaworld

    with pytest.raises(ValueError, match=r"Unknown Meta-World task\(s\) \['door-open'\].*door-open-v3"):
        record_metaworld(tmp_path / "mw", "local/mw", "door-open", episodes=1)


@pytest.mark.slow
def test_metaworld_round_trip(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.data.record_metaworld import record_metaworld_report

    report = record_metaworld_report(tmp_path / "mw", "local/mw", "reach-v3", episodes=1, seed=0)
    assert report.episodes == 1 and 0 < report.frames < 500
    deltas = {"action": [0, 1 / 80]}
    ds = LeRobotDataset("local/mw", root=tmp_path / "mw", video_backend=video_backend(), delta_timestamps=deltas)
    item = ds[0]
    assert item["observation.image"].shape == (3, 480, 480)
    assert item["observation.state"].shape == (4,) and item["action"].shape == (2, 4)
    assert item["task"]


@pytest.mark.slow
def test_recording_prints_its_own_progress_only_unless_verbose(tmp_path):
    """libav's per-file lines (LeRobot hands libav back its terminal logger after each encode) and datasets'
    "Map:" bar are silenced; --verbose shows them."""
    outputs = {}
    for verbose in (False, True):
        root = tmp_path / f"ds_{verbose}"
        cmd = [sys.executable, "-m", "lerobot_evoscene.data.record_suite", "--root", str(root), "--repo-id",
               "local/quiet", "--task", "reach", "--episodes", "2", "--resolution", "32", "--no-teacher"]
        run = subprocess.run(cmd + (["--verbose"] if verbose else []), capture_output=True, text=True,
                             timeout=300, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        assert run.returncode == 0, run.stderr[-2000:]
        outputs[verbose] = run.stdout + run.stderr
    noise = ("moving the moov atom", "Map:")
    assert not any(n in outputs[False] for n in noise), outputs[False][-2000:]
    assert "record reach" in outputs[False] and "wrote 2 episodes" in outputs[False]
    assert any(n in outputs[True] for n in noise)
