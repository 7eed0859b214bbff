"""The teacher interface: frozen models that turn a dataset frame into per-patch supervision targets.

A teacher yields two feature maps per camera view, on grids fixed by the policy config:

- ``depth``  (B, V, G_d², depth_dim): per-patch depth features, the target of the local depth anchor (L_geo);
  one patch per template query of g_depth.
- ``scene``  (B, V, G_3², scene_dim): per-token 3D features, the target of the global anchor (L_rep) and of the
  Scene Predictor (L_pred); one token per view-conditioned query of g_3D.

Grids are row-major over the (square, resized) policy image. Teachers run once per dataset through
``python -m lerobot_evoscene.data.precompute_teachers``; training reads the cached features.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

PATCH_PX = 14  # the VLM's patch size: one depth patch per vision patch
MERGED_PX = 28  # 2x2-merged vision tokens: one 3D-feature token per VLM image token


class TeacherError(ValueError):
    """A teacher cannot run with this config or dataset; the message names the field or file and the fix."""


def _square_side(n: int, field: str) -> int:
    side = math.isqrt(n)
    if side * side != n:
        raise TeacherError(f"`{field}` must be a perfect square (a square patch grid), got {n}.")
    return side


@dataclass(frozen=True)
class TeacherGrid:
    """Patch grids of the targets: G_d depth patches and G_3 3D-feature tokens per image side."""

    depth_grid: int
    scene_grid: int

    @classmethod
    def from_config(cls, config: Any) -> "TeacherGrid":
        return cls.from_sizes(config.image_size, config.template_bank_size, config.scene_decoder_tokens)

    @classmethod
    def from_sizes(cls, image_size: int, template_bank_size: int = 0, scene_decoder_tokens: int = 0) -> "TeacherGrid":
        """0 means the policy's own grids: 14 px vision patches for depth, 28 px VLM image tokens for 3D."""
        depth = _square_side(template_bank_size, "template_bank_size") if template_bank_size else image_size // PATCH_PX
        scene = (_square_side(scene_decoder_tokens, "scene_decoder_tokens") if scene_decoder_tokens
                 else image_size // MERGED_PX)
        return cls(depth_grid=depth, scene_grid=scene)

    @property
    def depth_tokens(self) -> int:
        return self.depth_grid**2

    @property
    def scene_tokens(self) -> int:
        return self.scene_grid**2


def view_name(image_key: str) -> str:
    """observation.images.head -> head; observation.image -> image (the suffix names the teacher columns)."""
    for prefix in ("observation.images.", "observation."):
        if image_key.startswith(prefix):
            return image_key[len(prefix):]
    return image_key


class Teacher(ABC):
    """A frozen feature extractor. Subclasses set `name` and register with `register_teacher`."""

    name: ClassVar[str]

    def __init__(self, grid: TeacherGrid, model_path: str | None = None):
        self.grid = grid
        self.model_path = model_path

    @classmethod
    @abstractmethod
    def feature_dims(cls, model_path: str | None) -> tuple[int, int]:
        """(depth_dim, scene_dim), known without loading weights: the training heads are sized from it."""

    @abstractmethod
    def required_keys(self, image_key: str) -> list[str]:
        """Dataset columns the targets of one camera (e.g. observation.images.head) are computed from."""

    @abstractmethod
    def features(self, frames: dict[str, torch.Tensor], image_keys: list[str]) -> dict[str, torch.Tensor]:
        """Batched dataset columns -> {"depth": (B, V, G_d², depth_dim), "scene": (B, V, G_3², scene_dim)}."""

    @classmethod
    def how_to_record(cls) -> str:
        """What to do when a dataset lacks the columns of `required_keys`."""
        return ("Record the sim suite with its teacher data (python -m lerobot_evoscene.data.record_suite, without "
                "--no-teacher), or use --teacher hf_depth --teacher-model-path DIR for a dataset without depth.")

    def signature(self) -> dict[str, str]:
        """What, beyond name and grids, makes two runs of this teacher produce the same features."""
        return {}

    def to(self, device: str | torch.device) -> "Teacher":
        return self


_TEACHERS: dict[str, type[Teacher]] = {}


def register_teacher(cls: type[Teacher]) -> type[Teacher]:
    _TEACHERS[cls.name] = cls
    return cls


def teacher_class(name: str) -> type[Teacher]:
    if name not in _TEACHERS:
        raise TeacherError(
            f"`teacher`={name!r} is not a known teacher; choose one of {sorted(_TEACHERS)} or register your own "
            "with lerobot_evoscene.teachers.register_teacher."
        )
    return _TEACHERS[name]


def registered_teachers() -> list[str]:
    return sorted(_TEACHERS)


def make_teacher(name: str, grid: TeacherGrid, model_path: str | None = None) -> Teacher:
    return teacher_class(name)(grid, model_path)

