"""Teacher data stored beside a LeRobotDataset: per-frame depth and camera parameters for training-only teachers.

``<root>/teacher_data/episode_XXXXXX.safetensors`` holds, per recorded episode, one (T, ...) tensor per teacher
key (``teacher.depth.<view>`` and friends, see ``lerobot_evoscene.keys``) plus ``index``, the frames'
global dataset indices. Keeping it out of the dataset's table matters: LeRobot reads every table column of
every sample it loads, and three depth maps per frame would dominate lerobot-train's data time. Only the
teacher precompute (``lerobot_evoscene.data.precompute_teachers``) reads these files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

TEACHER_DATA_DIR = "teacher_data"


def teacher_data_dir(root: str | Path) -> Path:
    return Path(root) / TEACHER_DATA_DIR


def episode_files(root: str | Path) -> list[Path]:
    """The recording's per-episode teacher files, in episode order."""
    return sorted(teacher_data_dir(root).glob("episode_*.safetensors"))


# What the teacher's depth saw, in each episode file's metadata: "cameras" (the policy's own scene) or
# "privileged" (the simulator's full scene: occluders removed, see EvoSceneFetchEnv.teacher_frame).
TEACHER_VIEW_KEY = "teacher_view"


def write_episode(root: str | Path, episode_index: int, first_index: int, frames: list[dict[str, np.ndarray]],
                  privileged: bool = False) -> Path:
    """One episode's teacher frames, in recording order, as frames ``first_index ...`` of the dataset."""
    if not frames:
        raise ValueError(f"episode {episode_index} has no teacher frames to write")
    tensors = {k: torch.from_numpy(np.stack([f[k] for f in frames]).astype(np.float32)) for k in frames[0]}
    tensors["index"] = torch.arange(first_index, first_index + len(frames), dtype=torch.long)
    tensors["episode_index"] = torch.full((len(frames),), episode_index, dtype=torch.long)
    path = teacher_data_dir(root) / f"episode_{episode_index:06d}.safetensors"
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata={TEACHER_VIEW_KEY: "privileged" if privileged else "cameras"})
    return path


def teacher_view(root: str | Path) -> str | None:
    """"cameras" or "privileged" (see TEACHER_VIEW_KEY) for a recording's teacher data; None without any."""
    files = episode_files(root)
    if not files:
        return None
    with safe_open(str(files[0]), framework="pt") as f:
        return (f.metadata() or {}).get(TEACHER_VIEW_KEY, "cameras")


def available_keys(root: str | Path) -> set[str]:
    files = episode_files(root)
    if not files:
        return set()
    with safe_open(str(files[0]), framework="pt") as f:
        return set(f.keys())


def read_columns(root: str | Path, columns: list[str]) -> dict[str, torch.Tensor]:
    """Every episode's values of `columns` (plus index, episode_index), concatenated in global-index order."""
    files = episode_files(root)
    if not files:
        raise FileNotFoundError(f"no teacher data under {teacher_data_dir(root)}")
    wanted = list(dict.fromkeys([*columns, "index", "episode_index"]))
    parts = []
    for f in files:  # only the wanted tensors: an episode file also holds every view's other columns
        with safe_open(str(f), framework="pt") as h:
            keys = set(h.keys())
            parts.append({c: h.get_tensor(c) for c in wanted if c in keys})
    missing = sorted({c for p in parts for c in wanted if c not in p})
    if missing:
        raise KeyError(f"teacher data under {teacher_data_dir(root)} lacks {missing}")
    out = {c: torch.cat([p[c] for p in parts]) for c in wanted}
    order = torch.argsort(out["index"])
    return {c: v[order] for c, v in out.items()}
