"""Compute a teacher's features for every frame of a LeRobotDataset once, for training-only supervision.

    python -m lerobot_evoscene.data.precompute_teachers --root DIR --repo-id ID [--teacher sim_geometry] \
        [--image-size 112] [--template-bank-size 0] [--scene-decoder-tokens 0] [--teacher-model-path DIR]

Writes ``<root>/teachers/<teacher>.safetensors`` (see `lerobot_evoscene.teachers.cache`). The grids follow
the policy config fields of the same names, so pass the values the policy trains with.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_evoscene.data.teacher_data import available_keys, read_columns
from lerobot_evoscene.data.video import video_backend
from lerobot_evoscene.teachers import TeacherCache, TeacherError, TeacherGrid, default_cache_path, make_teacher
from lerobot_evoscene.teachers.cache import FORMAT_VERSION

logger = logging.getLogger(__name__)
VISUAL_DTYPES = ("image", "video")


def _batches_from_table(dataset, columns: list[str], batch_size: int):
    """Non-visual columns straight from the parquet table: no video is decoded."""
    table = dataset.hf_dataset.with_format("numpy", columns=columns)
    for start in range(0, len(table), batch_size):
        rows = table[start : start + batch_size]
        yield {c: torch.from_numpy(np.asarray(rows[c])) for c in columns}


def _batches_from_sidecar(root, columns: list[str], batch_size: int):
    """Teacher data written beside the dataset by the suite's recorder (lerobot_evoscene.data.teacher_data)."""
    data = read_columns(root, columns)
    for start in range(0, len(data["index"]), batch_size):
        yield {c: data[c][start : start + batch_size] for c in columns}


def _batches_from_items(dataset, columns: list[str], batch_size: int, num_workers: int):
    """Decoded frames (images/videos) through the dataset's own reader."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    for batch in loader:
        yield {c: batch[c] for c in columns}


def precompute_teachers(
    root: str | Path,
    repo_id: str,
    teacher: str = "sim_geometry",
    image_size: int = 112,
    template_bank_size: int = 0,
    scene_decoder_tokens: int = 0,
    teacher_model_path: str | None = None,
    cameras: list[str] | None = None,
    output: str | Path | None = None,
    batch_size: int = 64,
    device: str = "cpu",
    num_workers: int = 0,
    progress: bool = True,
) -> Path:
    """Write the teacher features of every frame of the dataset at `root`; returns the file written."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    features = dataset.meta.features
    cameras = list(cameras) if cameras else list(dataset.meta.camera_keys)
    unknown = [c for c in cameras if c not in features]
    if unknown:
        raise TeacherError(f"Cameras {unknown} are not in the dataset at {root}; it has {dataset.meta.camera_keys}.")
    grid = TeacherGrid.from_sizes(image_size, template_bank_size, scene_decoder_tokens)
    model = make_teacher(teacher, grid, teacher_model_path).to(device)
    columns = [c for cam in cameras for c in model.required_keys(cam)]
    in_table = all(c in features for c in columns)
    beside = available_keys(dataset.root)
    missing = [c for c in columns if c not in features and c not in beside]
    if missing:
        raise TeacherError(
            f"The dataset at {root} has no columns {missing}, which teacher '{teacher}' computes its targets from. "
            + model.how_to_record()
        )

    columns += ["index", "episode_index"]
    if not in_table:
        batches = _batches_from_sidecar(dataset.root, columns, batch_size)
    elif any(features[c]["dtype"] in VISUAL_DTYPES for c in columns if c in features):
        batches = _batches_from_items(dataset, columns, batch_size, num_workers)
    else:
        batches = _batches_from_table(dataset, columns, batch_size)
    index, episode, depth, scene = [], [], [], []
    with tqdm(total=len(dataset), desc=f"teacher {teacher}", unit="frame", disable=not progress) as bar:
        for batch in batches:
            out = model.features(batch, cameras)
            index.append(batch["index"].reshape(-1).long())
            episode.append(batch["episode_index"].reshape(-1).long())
            depth.append(out["depth"].float().cpu())
            scene.append(out["scene"].float().cpu())
            bar.update(len(index[-1]))

    index, episode = torch.cat(index), torch.cat(episode)
    last = torch.zeros(int(episode.max()) + 1, dtype=torch.long).scatter_reduce(0, episode, index, "amax")
    depth_dim, scene_dim = type(model).feature_dims(teacher_model_path)
    metadata = {
        "format_version": FORMAT_VERSION, "teacher": teacher, "camera_keys": json.dumps(cameras),
        "depth_grid": str(grid.depth_grid), "scene_grid": str(grid.scene_grid), "depth_dim": str(depth_dim),
        "scene_dim": str(scene_dim), "repo_id": repo_id, "signature": json.dumps(model.signature()),
    }  # fmt: skip
    cache = TeacherCache(index, last[episode], torch.cat(depth), torch.cat(scene), metadata)
    path = cache.save(output or default_cache_path(dataset.root, teacher))
    logger.info("Wrote %s teacher features of %d frames to %s", teacher, len(index), path)
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="dataset directory")
    p.add_argument("--repo-id", required=True, help="dataset name, e.g. local/pick_place")
    p.add_argument("--teacher", default="sim_geometry",
                   help="sim_geometry (rendered depth), sim_objects (depth and task-object maps, recorded with "
                        "--teacher-objects) or hf_depth")
    p.add_argument("--image-size", type=int, default=112, help="the policy's image_size")
    p.add_argument("--template-bank-size", type=int, default=0, help="the policy's template_bank_size")
    p.add_argument("--scene-decoder-tokens", type=int, default=0, help="the policy's scene_decoder_tokens")
    p.add_argument("--teacher-model-path", default=None, help="local depth model folder (hf_depth)")
    p.add_argument("--cameras", default=None, help="comma-separated camera keys; default: all of the dataset's")
    p.add_argument("--output", default=None, help="file to write; default <root>/teachers/<teacher>.safetensors")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-workers", type=int, default=0)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        path = precompute_teachers(
            a.root, a.repo_id, a.teacher, a.image_size, a.template_bank_size, a.scene_decoder_tokens,
            a.teacher_model_path, a.cameras.split(",") if a.cameras else None, a.output, a.batch_size, a.device,
            a.num_workers,
        )  # fmt: skip
    except TeacherError as e:
        p.error(str(e))
    print(path)


if __name__ == "__main__":
    main()
