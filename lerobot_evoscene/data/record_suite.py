"""Record scripted-expert demonstrations of an EvoScene Fetch task into a local LeRobotDataset v3.

    python -m lerobot_evoscene.data.record_suite --root DIR --repo-id local/pick_place \
        --task pick_place --episodes 50 --seed 0 [--randomized] [--overwrite] [--resolution 96] \
        [--events 'occlude:goal@8'] [--reobserve-steps 4] [--msaa-samples 4] [--teacher-objects]

Keys (see ``lerobot_evoscene.keys``): ``observation.images.{head,wrist,external}`` (video),
``observation.state`` float32 (10,), ``action`` float32 (4,). Teacher data
``teacher.{depth,intrinsics,extrinsics}.<view>`` (and ``teacher.objects.<view>`` with ``--teacher-objects``)
goes to ``<root>/teacher_data/`` beside the dataset (see ``lerobot_evoscene.data.teacher_data``). Read videos
back with LeRobot's default decoder (``lerobot_evoscene.data.video.video_backend()``: torchcodec where FFmpeg
loads, else pyav).
Each episode's event schedule (``--events`` plus the task's own) and hidden facts go to
``<root>/meta/evoscene_events/`` (see ``lerobot_evoscene.data.episode_events``).
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from lerobot_evoscene.keys import (  # noqa: E402
    ACTION_DIM,
    ACTION_KEY,
    ACTION_NAMES,
    STATE_DIM,
    STATE_KEY,
    STATE_NAMES,
    VIEWS,
    depth_key,
    extrinsics_key,
    image_key,
    intrinsics_key,
    objects_key,
)
from lerobot_evoscene.data.episode_events import write_episode_events  # noqa: E402
from lerobot_evoscene.data.recording import RecordReport, create_dataset, prepare_root, record_episodes  # noqa: E402
from lerobot_evoscene.data.teacher_data import write_episode  # noqa: E402
from lerobot_evoscene.envs.events import parse_events  # noqa: E402
from lerobot_evoscene.envs.rendering import MSAA_SAMPLES  # noqa: E402
from lerobot_evoscene.envs.tasks import TASK_NAMES, make_task  # noqa: E402

FPS = 25  # EvoSceneFetchEnv.metadata["render_fps"]
ROBOT_TYPE = "fetch"
logger = logging.getLogger(__name__)


def suite_features(resolution: int) -> dict:
    """Policy-facing features; teacher data is written beside the dataset (see data.teacher_data)."""
    r = resolution
    feats = {
        image_key(v): {"dtype": "video", "shape": (r, r, 3), "names": ["height", "width", "channels"]}
        for v in VIEWS
    }
    feats[STATE_KEY] = {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)}
    return feats


def suite_frame(obs: dict, action: np.ndarray) -> dict:
    frame = {image_key(v): obs["pixels"][v] for v in VIEWS}
    frame[STATE_KEY] = np.asarray(obs["agent_pos"], dtype=np.float32)
    frame[ACTION_KEY] = np.asarray(action, dtype=np.float32)
    return frame


def teacher_frame(teacher: dict) -> dict[str, np.ndarray]:
    out = {}
    for v in VIEWS:
        out[depth_key(v)] = teacher[v]["depth"]
        out[intrinsics_key(v)] = teacher[v]["intrinsics"].reshape(9)
        out[extrinsics_key(v)] = teacher[v]["extrinsics"].reshape(16)
        if "objects" in teacher[v]:
            out[objects_key(v)] = teacher[v]["objects"]
    return out


def record_suite_report(
    root: str | Path,
    repo_id: str,
    task: str,
    episodes: int,
    seed: int = 0,
    randomized: bool = False,
    resolution: int = 96,
    overwrite: bool = False,
    teacher: bool = True,
    episode_length: int | None = None,
    events: str = "",
    reobserve_steps: int | None = None,
    msaa_samples: int = MSAA_SAMPLES,
    privileged_teacher: bool = False,
    teacher_objects: bool = False,
    verbose: bool = False,
) -> RecordReport:
    from lerobot_evoscene.envs.experts import run_expert_episode
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    make_task(task)  # validates the name before anything touches the disk
    if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution <= 0:
        raise ValueError(f"--resolution must be a positive int (pixels per side, e.g. 96), got {resolution!r}.")
    parse_events(events, field="--events")
    if privileged_teacher and not teacher:
        raise ValueError("--privileged-teacher changes the teacher data, which --no-teacher skips; drop one of them.")
    if teacher_objects and not teacher:
        raise ValueError("--teacher-objects adds to the teacher data, which --no-teacher skips; drop one of them.")
    root = prepare_root(root, overwrite)
    env = EvoSceneFetchEnv(
        task, resolution=resolution, randomized=randomized, episode_length=episode_length, events=events,
        reobserve_steps=reobserve_steps, msaa_samples=msaa_samples,
    )  # fmt: skip
    try:
        dataset = create_dataset(root, repo_id, FPS, suite_features(resolution), ROBOT_TYPE, verbose=verbose)
        pending: list[dict] = []

        def run(s: int, add) -> bool:
            pending.clear()

            def on_step(obs, act, info):
                add(suite_frame(obs, act))
                if teacher:
                    pending.append(teacher_frame(env.teacher_frame(privileged=privileged_teacher,
                                                                      objects=teacher_objects)))

            ok, _ = run_expert_episode(env, s, on_step)
            return ok

        def on_saved(episode_index: int, first_index: int, n: int) -> None:
            write_episode_events(root, episode_index, env.episode_events.events, env.task_obj.episode_facts())
            if teacher:
                write_episode(root, episode_index, first_index, pending, privileged=privileged_teacher)

        try:
            return record_episodes(
                dataset, run, episodes=episodes, seed=seed, task=env.task_description, desc=f"record {task}",
                on_saved=on_saved,
            )
        finally:
            dataset.finalize()
    finally:
        env.close()


def record_suite(
    root: str | Path,
    repo_id: str,
    task: str,
    episodes: int,
    seed: int = 0,
    randomized: bool = False,
    resolution: int = 96,
    overwrite: bool = False,
    teacher: bool = True,
    episode_length: int | None = None,
    events: str = "",
    reobserve_steps: int | None = None,
    msaa_samples: int = MSAA_SAMPLES,
    privileged_teacher: bool = False,
    teacher_objects: bool = False,
) -> Path:
    """Record ``episodes`` successful expert episodes of ``task``; returns the dataset root."""
    report = record_suite_report(
        root, repo_id, task, episodes, seed, randomized, resolution, overwrite, teacher, episode_length, events,
        reobserve_steps, msaa_samples, privileged_teacher, teacher_objects,
    )
    logger.info(report.summary())
    return report.root


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="dataset directory to create")
    p.add_argument("--repo-id", required=True, help="dataset name, e.g. local/pick_place")
    p.add_argument("--task", required=True, choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode; later ones use seed+1, ...")
    p.add_argument("--randomized", action="store_true", help="wider placement ranges (Rand setting)")
    p.add_argument("--overwrite", action="store_true", help="delete an existing dataset at --root first")
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--no-teacher", action="store_true", help="skip depth and camera geometry")
    p.add_argument("--episode-length", type=int, default=None)
    p.add_argument("--events", default="", help="scheduled scene events, e.g. 'occlude:goal@8;drop_views@20'")
    p.add_argument("--reobserve-steps", type=int, default=None, help="memory tasks: steps per policy call (4)")
    p.add_argument("--msaa-samples", type=int, default=MSAA_SAMPLES,
                   help="anti-aliasing samples per pixel (0: about 2x faster; evaluate with the same --env.msaa_samples)")
    p.add_argument("--privileged-teacher", action="store_true",
                   help="teacher depth from the simulator's full scene (occluders removed; remember_side: the pad the cue "
                        "names raised from the first step), so the Geometric Anchor's and Scene Predictor's targets "
                        "hold what the cameras lose; this goes beyond the paper, whose teachers see the images")
    p.add_argument("--teacher-objects", action="store_true",
                   help="also record each view's task-object classes from the segmentation render (a flat goal, a "
                        "cue's colour: what depth misses), the data of --policy.teacher=sim_objects")
    p.add_argument("--verbose", action="store_true", help="show the encoders' and datasets' own output per episode")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        report = record_suite_report(
            a.root, a.repo_id, a.task, a.episodes, a.seed, a.randomized, a.resolution, a.overwrite,
            not a.no_teacher, a.episode_length, a.events, a.reobserve_steps, a.msaa_samples, a.privileged_teacher,
            a.teacher_objects, verbose=a.verbose,
        )  # fmt: skip
    except (FileExistsError, ValueError) as e:
        p.error(str(e))
    print(report.summary())


if __name__ == "__main__":
    main()
