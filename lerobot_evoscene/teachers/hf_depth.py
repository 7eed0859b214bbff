"""Monocular depth teacher from a local transformers depth model (e.g. Depth Anything), for datasets that
recorded no depth.

- Depth features: the model's relative inverse depth, standardized per image, averaged over the same
  S x S sub-grid of each depth patch as the simulator teacher.
- 3D features: the backbone's last hidden states at its patch tokens, pooled to the 3D-feature grid; a frozen
  stand-in for the multi-view 3D foundation model (per view, no shared frame).

The model is read from ``config.teacher_model_path`` only (never downloaded). Its input side is
G_d x patch size, so its patch grid is the depth-patch grid.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from transformers.image_utils import IMAGENET_DEFAULT_MEAN, IMAGENET_DEFAULT_STD

from lerobot_evoscene.teachers.base import Teacher, TeacherError, TeacherGrid, register_teacher
from lerobot_evoscene.teachers.sim_geometry import DEPTH_SUBGRID, patch_grid



def _local_path(model_path: str | None) -> Path:
    if not model_path or not Path(model_path).is_dir():
        raise TeacherError(
            f"`teacher_model_path`={model_path!r} is not a local folder. teacher='hf_depth' loads a transformers "
            "depth model (e.g. Depth Anything, saved with save_pretrained) from disk and never downloads; set "
            "--policy.teacher_model_path=/path/to/model."
        )
    return Path(model_path)


def _model_config(model_path: str | None):
    from transformers import AutoConfig

    return AutoConfig.from_pretrained(str(_local_path(model_path)), local_files_only=True)


def _backbone_dims(cfg) -> tuple[int, int]:
    """(hidden size, patch size) of the model's ViT backbone."""
    bb = getattr(cfg, "backbone_config", None) or cfg
    hidden = getattr(bb, "hidden_size", None)
    patch = getattr(cfg, "patch_size", None) or getattr(bb, "patch_size", None)
    if not hidden or not patch:
        raise TeacherError(
            f"The depth model's config ({type(cfg).__name__}) has no ViT backbone hidden_size/patch_size; "
            "teacher='hf_depth' supports ViT-backbone depth models such as Depth Anything or DPT."
        )
    return int(hidden), int(patch)


@register_teacher
class HFDepthTeacher(Teacher):
    name = "hf_depth"

    def __init__(self, grid: TeacherGrid, model_path: str | None = None):
        super().__init__(grid, model_path)
        from transformers import AutoModelForDepthEstimation

        path = _local_path(model_path)
        self.model = AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True).eval()
        self.model.requires_grad_(False)
        self.hidden_size, self.patch_size = _backbone_dims(self.model.config)
        self.input_size = grid.depth_grid * self.patch_size

    @classmethod
    def feature_dims(cls, model_path: str | None) -> tuple[int, int]:
        hidden, _ = _backbone_dims(_model_config(model_path))
        return DEPTH_SUBGRID**2, hidden

    def required_keys(self, image_key: str) -> list[str]:
        return [image_key]

    def to(self, device) -> "HFDepthTeacher":
        self.model.to(device)
        return self

    @torch.no_grad()
    def features(self, frames: dict[str, torch.Tensor], image_keys: list[str]) -> dict[str, torch.Tensor]:
        device = next(self.model.parameters()).device
        images = torch.stack([frames[k] for k in image_keys], dim=1)  # (B, V, 3, H, W) in [0, 1]
        b, v = images.shape[:2]
        x = F.interpolate(images.flatten(0, 1).float().to(device), size=(self.input_size, self.input_size),
                          mode="bilinear", align_corners=False)
        mean = torch.tensor(IMAGENET_DEFAULT_MEAN, device=device)[:, None, None]
        std = torch.tensor(IMAGENET_DEFAULT_STD, device=device)[:, None, None]
        out = self.model(pixel_values=(x - mean) / std, output_hidden_states=True)

        disp = out.predicted_depth.float()  # (BV, H', W') relative inverse depth
        disp = (disp - disp.mean(dim=(1, 2), keepdim=True)) / disp.std(dim=(1, 2), keepdim=True).clamp(min=1e-6)
        depth = patch_grid(disp[:, None], self.grid.depth_grid, DEPTH_SUBGRID)

        g = self.input_size // self.patch_size
        tokens = out.hidden_states[-1][:, -g * g:].float()  # patch tokens follow the CLS/register tokens
        tokens = tokens.transpose(1, 2).reshape(b * v, -1, g, g)
        scene = patch_grid(tokens, self.grid.scene_grid)
        return {"depth": depth.reshape(b, v, *depth.shape[1:]).cpu(),
                "scene": scene.reshape(b, v, *scene.shape[1:]).cpu()}

    def signature(self) -> dict[str, str]:
        return {"model_path": str(Path(self.model_path).resolve()), "input_size": str(self.input_size)}
