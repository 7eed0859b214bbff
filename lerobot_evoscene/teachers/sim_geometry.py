"""Simulator-geometry teacher: targets computed exactly from rendered depth and camera parameters.

- Depth features (stand-in for the monocular depth teacher): per depth patch, the log-depth averaged over an
  S x S sub-grid of the patch (S = DEPTH_SUBGRID), so each patch carries its mean depth and its slope.
- 3D features (stand-in for the multi-view 3D foundation model): every pixel is unprojected with K and the
  camera-to-world transform into the shared world frame; its point is encoded with sin/cos features at
  POINT_FREQUENCIES octaves and averaged per token. Shared-frame points make the views agree where they see
  the same surface, and the encoding keeps position information under the per-token LayerNorm of L_rep.

Data conventions are those of ``lerobot_evoscene.keys`` (z-depth in metres, OpenCV K and T_wc).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from lerobot_evoscene.keys import teacher_column
from lerobot_evoscene.teachers.base import Teacher, register_teacher, view_name

DEPTH_SUBGRID = 2
POINT_FREQUENCIES = 6
POINT_BASE_PERIOD_M = 4.0  # the coarsest octave spans the whole scene; the finest is 12.5 cm
MIN_DEPTH_M = 1e-3


# Column names for any view name (keys validates against the suite's own views only).
def depth_key(view: str) -> str:
    return teacher_column("depth", view)


def intrinsics_key(view: str) -> str:
    return teacher_column("intrinsics", view)


def extrinsics_key(view: str) -> str:
    return teacher_column("extrinsics", view)


def patch_grid(x: torch.Tensor, grid: int, sub: int = 1) -> torch.Tensor:
    """(B, C, H, W) -> (B, grid², sub²·C): average over a (grid·sub)² partition, grouped per patch, row-major."""
    b, c = x.shape[:2]
    pooled = F.adaptive_avg_pool2d(x, (grid * sub, grid * sub))
    pooled = pooled.reshape(b, c, grid, sub, grid, sub).permute(0, 2, 4, 3, 5, 1)
    return pooled.reshape(b, grid * grid, sub * sub * c)


def log_depth_features(depth: torch.Tensor, grid: int, sub: int = DEPTH_SUBGRID) -> torch.Tensor:
    """(B, H, W) metres -> (B, grid², sub²) mean log-depth of each sub-cell of each patch."""
    return patch_grid(depth.clamp(min=MIN_DEPTH_M).log()[:, None], grid, sub)


def unproject(depth: torch.Tensor, intrinsics: torch.Tensor, cam_to_world: torch.Tensor) -> torch.Tensor:
    """(B, H, W) z-depth, (B, 3, 3) K, (B, 4, 4) T_wc -> (B, H, W, 3) world points (OpenCV pixel centres)."""
    b, h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=depth.dtype, device=depth.device),
                          torch.arange(w, dtype=depth.dtype, device=depth.device), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(1, h * w, 3)
    rays = pix @ torch.linalg.inv(intrinsics).transpose(1, 2)  # (B, HW, 3), z = 1
    cam = rays * depth.reshape(b, h * w, 1)
    world = cam @ cam_to_world[:, :3, :3].transpose(1, 2) + cam_to_world[:, None, :3, 3]
    return world.reshape(b, h, w, 3)


def point_encoding(points: torch.Tensor, frequencies: int = POINT_FREQUENCIES) -> torch.Tensor:
    """(..., 3) metres -> (..., 3·2·frequencies) [sin, cos] per coordinate and octave."""
    omega = 2 * math.pi / POINT_BASE_PERIOD_M * 2.0 ** torch.arange(frequencies, dtype=points.dtype,
                                                                     device=points.device)
    angles = points[..., :, None] * omega  # (..., 3, F)
    return torch.cat([angles.sin(), angles.cos()], dim=-1).flatten(-2)


def point_map_features(depth: torch.Tensor, intrinsics: torch.Tensor, cam_to_world: torch.Tensor,
                       grid: int) -> torch.Tensor:
    """(B, H, W), (B, 9), (B, 16) -> (B, grid², 36) world-point encodings averaged per token."""
    b = depth.shape[0]
    points = unproject(depth.double(), intrinsics.reshape(b, 3, 3).double(), cam_to_world.reshape(b, 4, 4).double())
    enc = point_encoding(points).permute(0, 3, 1, 2)  # (B, C, H, W)
    return patch_grid(enc, grid).float()


@register_teacher
class SimGeometryTeacher(Teacher):
    name = "sim_geometry"

    @classmethod
    def feature_dims(cls, model_path: str | None) -> tuple[int, int]:
        return DEPTH_SUBGRID**2, 3 * 2 * POINT_FREQUENCIES

    def required_keys(self, image_key: str) -> list[str]:
        v = view_name(image_key)
        return [depth_key(v), intrinsics_key(v), extrinsics_key(v)]

    @torch.no_grad()
    def features(self, frames: dict[str, torch.Tensor], image_keys: list[str]) -> dict[str, torch.Tensor]:
        depth, scene = [], []
        for v in map(view_name, image_keys):
            d = frames[depth_key(v)].float()
            depth.append(log_depth_features(d, self.grid.depth_grid))
            scene.append(point_map_features(d, frames[intrinsics_key(v)], frames[extrinsics_key(v)],
                                            self.grid.scene_grid))
        return {"depth": torch.stack(depth, dim=1), "scene": torch.stack(scene, dim=1)}

    def signature(self) -> dict[str, str]:
        return {"depth_subgrid": str(DEPTH_SUBGRID), "point_frequencies": str(POINT_FREQUENCIES),
                "point_base_period_m": str(POINT_BASE_PERIOD_M)}
