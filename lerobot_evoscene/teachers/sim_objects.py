"""Simulator-objects teacher: the geometry teacher's targets plus where each task object shows.

Depth cannot see a flat goal disc, nor tell a red cue from a blue one, so a scene state trained only toward
depth has nothing to carry of them. This teacher appends, to each depth patch and to each 3D-feature token,
the fraction of its pixels that show each task-object class (``keys.OBJECT_CLASSES``, from the recorder's
segmentation render, ``--teacher-objects``): the Geometric Anchor decodes it per view as it decodes depth,
and L_rep, L_pred and the co-denoised scene tokens carry it.

A real robot's equivalent is a segmentation model loaded from a path, as ``hf_depth`` loads a depth model:
its per-pixel masks of the task's objects take the place of the rendered classes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lerobot_evoscene.keys import OBJECT_CLASSES, teacher_column
from lerobot_evoscene.teachers.base import register_teacher, view_name
from lerobot_evoscene.teachers.sim_geometry import SimGeometryTeacher, patch_grid


def objects_key(view: str) -> str:
    return teacher_column("objects", view)


def occupancy(classes: torch.Tensor, grid: int) -> torch.Tensor:
    """(B, H, W) class map (0: none, i: OBJECT_CLASSES[i - 1]) -> (B, grid², K) fraction of each cell's pixels
    showing each class."""
    one_hot = F.one_hot(classes.round().long().clamp(0, len(OBJECT_CLASSES)), len(OBJECT_CLASSES) + 1)
    return patch_grid(one_hot[..., 1:].permute(0, 3, 1, 2).float(), grid)


@register_teacher
class SimObjectsTeacher(SimGeometryTeacher):
    name = "sim_objects"

    @classmethod
    def feature_dims(cls, model_path: str | None) -> tuple[int, int]:
        depth, scene = super().feature_dims(model_path)
        return depth + len(OBJECT_CLASSES), scene + len(OBJECT_CLASSES)

    @classmethod
    def how_to_record(cls) -> str:
        return ("Record the sim suite with its object maps: python -m lerobot_evoscene.data.record_suite ... "
                "--teacher-objects (or train with --policy.teacher=sim_geometry, depth and camera geometry only).")

    def required_keys(self, image_key: str) -> list[str]:
        return [*super().required_keys(image_key), objects_key(view_name(image_key))]

    @torch.no_grad()
    def features(self, frames: dict[str, torch.Tensor], image_keys: list[str]) -> dict[str, torch.Tensor]:
        geometry = super().features(frames, image_keys)
        maps = [frames[objects_key(view_name(k))] for k in image_keys]
        depth = torch.stack([occupancy(m, self.grid.depth_grid) for m in maps], dim=1)
        scene = torch.stack([occupancy(m, self.grid.scene_grid) for m in maps], dim=1)
        return {"depth": torch.cat([geometry["depth"], depth], dim=-1),
                "scene": torch.cat([geometry["scene"], scene], dim=-1)}

    def signature(self) -> dict[str, str]:
        return {**super().signature(), "object_classes": ",".join(OBJECT_CLASSES)}
