"""Small LeRobotDatasets with teacher columns, and synthetic teacher caches, for the supervision tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from lerobot_evoscene.teachers import TeacherCache

VIEWS = ("head", "wrist", "external")
RES = 24


def camera(view_index: int) -> tuple[np.ndarray, np.ndarray]:
    """(K 3x3, T_wc 4x4): distinct focal lengths and poses per view, a rotated camera frame."""
    f = 20.0 + 4 * view_index
    k = np.array([[f, 0, (RES - 1) / 2], [0, f * 1.1, (RES - 1) / 2 + 0.5], [0, 0, 1]], np.float32)
    a = 0.3 + 0.4 * view_index
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], np.float32)
    t = np.eye(4, dtype=np.float32)
    t[:3, :3], t[:3, 3] = rot, [0.5 * view_index, -0.2, 1.0]
    return k, t


def write_dataset(root: Path, episodes=(5, 4), teacher: bool = True, seed: int = 0) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {}
    for v in VIEWS:
        feats[f"observation.images.{v}"] = {"dtype": "image", "shape": (RES, RES, 3),
                                            "names": ["height", "width", "channels"]}
        if teacher:
            feats[f"teacher.depth.{v}"] = {"dtype": "float32", "shape": (RES, RES), "names": ["height", "width"]}
            feats[f"teacher.intrinsics.{v}"] = {"dtype": "float32", "shape": (9,), "names": None}
            feats[f"teacher.extrinsics.{v}"] = {"dtype": "float32", "shape": (16,), "names": None}
    feats["observation.state"] = {"dtype": "float32", "shape": (10,), "names": None}
    feats["action"] = {"dtype": "float32", "shape": (4,), "names": None}
    ds = LeRobotDataset.create(repo_id="local/teachers", fps=10, features=feats, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    for n in episodes:
        for _ in range(n):
            frame = {"task": "pick the cube", "observation.state": rng.normal(size=10).astype(np.float32),
                     "action": rng.normal(size=4).astype(np.float32)}
            for i, v in enumerate(VIEWS):
                frame[f"observation.images.{v}"] = rng.integers(0, 255, (RES, RES, 3), dtype=np.uint8)
                if teacher:
                    k, t = camera(i)
                    frame[f"teacher.depth.{v}"] = rng.uniform(0.3, 4.0, (RES, RES)).astype(np.float32)
                    frame[f"teacher.intrinsics.{v}"] = k.reshape(9)
                    frame[f"teacher.extrinsics.{v}"] = t.reshape(16)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def synthetic_cache(cfg, frames: int = 40, episode_length: int = 20, seed: int = 0) -> TeacherCache:
    """Random teacher features shaped for `cfg`, for frames 0..frames-1 in episodes of `episode_length`."""
    return TeacherCache.random(cfg, frames, episode_length, seed)
