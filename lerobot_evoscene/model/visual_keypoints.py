"""From-scratch visual keypoints: where things are, for a random-init backbone.

A random-init ViT pools its patches into an unordered bag (attention is near uniform at init), so neither
the obs slots nor the expert can tell where an object sits. Diffusion Policy's answer works from scratch:
a small conv stem with GroupNorm followed by a spatial softmax, which turns each learned feature map into an
explicit expected (x, y). Here one such stem (shared by all views, coordinate channels added as in
CoordConv) reads each camera at its native resolution and gives K keypoints per view.

The keypoints reach the policy by up to two routes (`scratch.keypoint_route`):
- "prefix": each view's keypoints become K tokens appended to that view's image tokens, so they obey every
  image-token mask rule (only that view's obs slots read them; g_depth masks them with the view);
- "state": every view's coordinates join the robot state in the expert's state token r_t, a direct path
  from "where the object is" to the actions.

A keypoint's (x, y) says where its feature is, not whether it is there: a feature that fires on a red lamp
and not on a blue one moves the expected point only as far as the background allows. With `presence`, each
keypoint also carries how strongly its feature fired anywhere (a soft maximum of its logit map), so "what
is in view" (a lamp's colour, a cube appearing) reaches the policy as directly as "where".
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from lerobot.policies.diffusion.modeling_diffusion import SpatialSoftmax
from torch import nn

# Initial gain on the keypoint logits (LeRobot's SpatialSoftmax has no temperature): a sharper softmax at
# init. Regressing reach's marker position from the head and external views with a 16-channel stem, a gain of 4
# reached a held-out MSE of 0.07 at 400 steps against 0.62 with gain 1 (benchmarks/results/keypoint_stem_probe.txt).
KEYPOINT_LOGIT_GAIN = 4.0


class KeypointStem(nn.Module):
    """(B, 3, H, W) views in [0, 1] -> (B, K, F) keypoints per view (one shared stem): F = 2, (x, y) in
    [-1, 1], or F = 3 with `presence`, (x, y, soft maximum of the keypoint's logits)."""

    def __init__(self, image_shape: tuple[int, int, int], num_keypoints: int, channels: int,
                 presence: bool = False):
        super().__init__()
        self.presence = presence
        self.features = 3 if presence else 2
        _, h, w = image_shape
        groups = max(1, channels // 8)
        # Stride 2 once: a 5 px object in a 96 px view still covers a few cells of the 48x48 map.
        self.stem = nn.Sequential(
            nn.Conv2d(5, channels, 3, stride=2, padding=1), nn.GroupNorm(groups, channels), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1), nn.GroupNorm(groups, channels), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1), nn.GroupNorm(groups, channels), nn.ReLU(),
        )
        fh, fw = (h + 1) // 2, (w + 1) // 2
        self.spatial_softmax = SpatialSoftmax((channels, fh, fw), num_kp=num_keypoints)
        with torch.no_grad():
            self.spatial_softmax.nets.weight.mul_(KEYPOINT_LOGIT_GAIN)
        self.image_hw = (h, w)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if tuple(image.shape[-2:]) != self.image_hw:
            image = F.interpolate(image, size=self.image_hw, mode="bilinear", align_corners=False)
        b, _, h, w = image.shape
        ys = torch.linspace(-1.0, 1.0, h, device=image.device, dtype=image.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=image.device, dtype=image.dtype)
        coords = torch.stack(torch.meshgrid(xs, ys, indexing="xy"))[None].expand(b, -1, -1, -1)
        fmap = self.stem(torch.cat([image * 2.0 - 1.0, coords], dim=1))
        xy = self.spatial_softmax(fmap)
        if not self.presence:
            return xy
        # logsumexp - log(HW): the logits' mean for a flat map, their maximum for a peaked one. The 1x1
        # projection runs a second time (SpatialSoftmax keeps its logits to itself); it is a small part of the stem.
        logits = self.spatial_softmax.nets(fmap).flatten(2)
        peak = torch.logsumexp(logits, dim=-1) - math.log(logits.shape[-1])
        return torch.cat([xy, peak[..., None]], dim=-1)


class VisualKeypoints(nn.Module):
    """Keypoints of every view, as prefix tokens and/or as extra state-token inputs."""

    def __init__(self, num_views: int, image_shape: tuple[int, int, int], num_keypoints: int, channels: int,
                 route: str, width: int, embedding_std: float, presence: bool = False):
        super().__init__()
        self.num_views, self.num_keypoints, self.route = num_views, num_keypoints, route
        self.stem = KeypointStem(image_shape, num_keypoints, channels, presence)
        if self.to_prefix:
            self.token_proj = nn.Linear(self.stem.features, width)
            # Which view and keypoint a token is: the coordinate alone says nothing about identity.
            self.token_embed = nn.Parameter(torch.randn(num_views, num_keypoints, width) * embedding_std)

    @property
    def to_prefix(self) -> bool:
        return self.route in ("prefix", "both")

    @property
    def to_state(self) -> bool:
        return self.route in ("state", "both")

    @property
    def tokens_per_view(self) -> int:
        return self.num_keypoints if self.to_prefix else 0

    @property
    def state_features(self) -> int:
        return self.num_views * self.num_keypoints * self.stem.features if self.to_state else 0

    def forward(self, images: list[torch.Tensor]) -> torch.Tensor:
        """Per-view (B, 3, H, W) -> (B, V, K, F) keypoints."""
        b = images[0].shape[0]
        kp = self.stem(torch.cat(images, dim=0).float())  # view-major, one stem pass for all views
        return kp.view(len(images), b, self.num_keypoints, self.stem.features).transpose(0, 1)

    def tokens(self, keypoints: torch.Tensor) -> list[torch.Tensor]:
        """(B, V, K, F) -> per-view (B, K, D) prefix tokens."""
        tok = self.token_proj(keypoints) + self.token_embed
        return list(tok.unbind(1))
