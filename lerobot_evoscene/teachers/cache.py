"""Precomputed teacher features of a whole dataset, looked up by global frame index during training.

One safetensors file per teacher, ``<dataset root>/teachers/<teacher>.safetensors``:

- ``index`` (N,) int64: global frame index (the dataset's ``index`` column) of each row;
- ``last_index`` (N,) int64: global index of the last frame of that row's episode, so a key frame t + k is
  clamped inside its episode without reading the dataset;
- ``depth`` (N, V, G_d², depth_dim) and ``scene`` (N, V, G_3², scene_dim) float32 teacher features;
- metadata: teacher name, camera keys (V, in order), grids, dims and the teacher's signature.

Future key-frame targets are rows of the same file: no future video frame is decoded and no teacher runs
during training.
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from lerobot_evoscene.teachers.base import TeacherError, TeacherGrid, teacher_class

FORMAT_VERSION = "1"


def default_cache_path(root: str | Path, teacher: str) -> Path:
    return Path(root) / "teachers" / f"{teacher}.safetensors"


def precompute_command(root: Any, repo_id: Any, config: Any) -> str:
    """The command that writes the features `config` asks for."""
    cmd = (f"python -m lerobot_evoscene.data.precompute_teachers --root {root} --repo-id {repo_id} "
           f"--teacher {config.teacher} --image-size {config.image_size}")
    if config.template_bank_size:
        cmd += f" --template-bank-size {config.template_bank_size}"
    if config.scene_decoder_tokens:
        cmd += f" --scene-decoder-tokens {config.scene_decoder_tokens}"
    if config.teacher_model_path:
        cmd += f" --teacher-model-path {config.teacher_model_path}"
    if config.teacher_cache:
        cmd += f" --output {config.teacher_cache}"
    return cmd


def row_of_index(index: torch.Tensor) -> torch.Tensor:
    """Global frame index -> row of a per-frame file (-1 where the file has none)."""
    rows = torch.full((int(index.max()) + 1 if len(index) else 0,), -1, dtype=torch.long)
    rows[index] = torch.arange(len(index))
    return rows


def rows_at(row_of: torch.Tensor, frame_index: torch.Tensor) -> torch.Tensor:
    """Rows of `frame_index` (global frame indices) in a file mapped by `row_of_index`; -1 where it has none."""
    idx = frame_index.reshape(-1).long().cpu()
    inside = (idx >= 0) & (idx < len(row_of))
    rows = torch.full_like(idx, -1)
    rows[inside] = row_of[idx[inside]]
    return rows


def save_tensors(tensors: dict[str, torch.Tensor], path: str | Path, metadata: dict[str, str]) -> Path:
    """A safetensors file written whole or not at all: a crashed precompute never leaves half a file behind, and
    two writing the same file at once (two training seeds on one recording) each replace it whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp), metadata=metadata)
    os.replace(tmp, path)
    return path


class TeacherCache:
    def __init__(self, index: torch.Tensor, last_index: torch.Tensor, depth: torch.Tensor, scene: torch.Tensor,
                 metadata: dict[str, str]):
        self.index = index.long()
        self.last_index = last_index.long()
        self.depth = depth.float()
        self.scene = scene.float()
        self.metadata = dict(metadata)
        self.camera_keys: list[str] = json.loads(self.metadata["camera_keys"])  # parsed once: targets() runs per step
        self._row_of = row_of_index(self.index)

    # --- files -------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        return save_tensors({"index": self.index, "last_index": self.last_index, "depth": self.depth,
                             "scene": self.scene}, path, self.metadata)

    @classmethod
    def load(cls, path: str | Path) -> "TeacherCache":
        path = Path(path)
        return _load_cached(str(path.resolve()), path.stat().st_mtime_ns)

    @classmethod
    def random(cls, config: Any, frames: int, episode_length: int, seed: int = 0) -> "TeacherCache":
        """Random features shaped for `config`, frames 0..frames-1 in episodes of `episode_length`: for tests and
        benchmarks that exercise the heads' shapes and cost, not what a teacher sees."""
        g = torch.Generator().manual_seed(seed)
        grid = TeacherGrid.from_config(config)
        depth_dim, scene_dim = teacher_class(config.teacher).feature_dims(config.teacher_model_path)
        views = len(config.image_keys)
        index = torch.arange(frames)
        last = ((index // episode_length + 1) * episode_length - 1).clamp(max=frames - 1)
        meta = {"teacher": config.teacher, "camera_keys": json.dumps(config.image_keys),
                "depth_grid": str(grid.depth_grid), "scene_grid": str(grid.scene_grid),
                "depth_dim": str(depth_dim), "scene_dim": str(scene_dim)}
        return cls(index, last, torch.randn(frames, views, grid.depth_tokens, depth_dim, generator=g),
                   torch.randn(frames, views, grid.scene_tokens, scene_dim, generator=g), meta)

    # --- checks ------------------------------------------------------------------------------------
    def check(self, config: Any, image_keys: list[str], path: Path, fix: str, total_frames: int | None) -> None:
        """Raise a TeacherError naming what differs between this file and what `config` trains with."""
        grid = TeacherGrid.from_config(config)
        depth_dim, scene_dim = teacher_class(config.teacher).feature_dims(config.teacher_model_path)
        m = self.metadata
        want = {"teacher": config.teacher, "depth_grid": str(grid.depth_grid), "scene_grid": str(grid.scene_grid),
                "depth_dim": str(depth_dim), "scene_dim": str(scene_dim)}
        wrong = {k: (m.get(k), v) for k, v in want.items() if m.get(k) != v}
        missing_views = [k for k in image_keys if k not in self.camera_keys]
        problems = [f"{k} is {have} in the file, the config needs {need}" for k, (have, need) in wrong.items()]
        if missing_views:
            problems.append(f"cameras {missing_views} are missing (the file has {self.camera_keys})")
        if total_frames is not None and len(self.index) != total_frames:
            problems.append(f"it covers {len(self.index)} frames, the dataset has {total_frames}")
        if problems:
            raise TeacherError(f"Teacher features {path} do not fit this training run: {'; '.join(problems)}. "
                               f"Recompute them with:\n  {fix}")

    # --- lookup ------------------------------------------------------------------------------------
    def rows(self, frame_index: torch.Tensor) -> torch.Tensor:
        rows = rows_at(self._row_of, frame_index)
        if (rows < 0).any():
            bad = frame_index.reshape(-1).long().cpu()[rows < 0][:5].tolist()
            raise TeacherError(f"Frames {bad} have no precomputed teacher features; recompute them for this "
                               "dataset with lerobot_evoscene.data.precompute_teachers.")
        return rows

    def targets(self, frame_index: torch.Tensor, kind: str, image_keys: list[str],
                offsets: list[int] | torch.Tensor | None = None,
                device: torch.device | str | None = None) -> torch.Tensor:
        """Features of frames t + k (clamped to each episode's last frame) for `image_keys`, in that order.

        kind "depth" or "scene"; returns (B, V, T, C), or (B, K, V, T, C) when offsets are given: K shared
        offsets, or a (B, K) tensor of each row's own (sampled key frames).
        """
        table = self.depth if kind == "depth" else self.scene
        cols = torch.tensor([self.camera_keys.index(k) for k in image_keys])
        rows = self.rows(frame_index)
        if offsets is None:
            out = table[rows][:, cols]
        else:
            k = torch.as_tensor(offsets, dtype=torch.long).cpu()
            t = self.index[rows][:, None] + (k[None] if k.dim() == 1 else k)
            t = torch.minimum(t, self.last_index[rows][:, None])
            out = table[self.rows(t.flatten())][:, cols].reshape(len(rows), t.shape[1], len(cols), *table.shape[2:])
        return out.to(device) if device is not None else out


@lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int) -> TeacherCache:
    # The anchors and the Scene Predictor share one copy of the file.
    with safe_open(path, framework="pt") as f:
        metadata = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in ("index", "last_index", "depth", "scene")}
    return TeacherCache(metadata=metadata, **tensors)


def bind_teacher_cache(config: Any, dataset_meta: Any, image_keys: list[str]) -> TeacherCache:
    """Load and check the teacher features `config` asks for, for the dataset `dataset_meta` describes."""
    root, repo_id = getattr(dataset_meta, "root", None), getattr(dataset_meta, "repo_id", "<repo-id>")
    path = Path(config.teacher_cache) if config.teacher_cache else default_cache_path(root, config.teacher)
    fix = precompute_command(root, repo_id, config)
    if not path.is_file():
        raise TeacherError(
            f"The loss hooks {list(config.loss_hooks)} need precomputed '{config.teacher}' teacher features, but "
            f"{path} does not exist. Make them once with:\n  {fix}"
        )
    try:
        cache = TeacherCache.load(path)
    except (SafetensorError, OSError) as e:  # truncated or overwritten mid-write
        raise TeacherError(
            f"The teacher features {path} cannot be read ({e}); the file is damaged, e.g. cut short by a full disk "
            f"or a killed run. Delete it and make it again with:\n  {fix}"
        ) from e
    cache.check(config, image_keys, path, fix, getattr(dataset_meta, "total_frames", None))
    return cache
