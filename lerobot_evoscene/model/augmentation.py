"""Training augmentation of the camera views.

A suite recording holds few distinct object placements (one per episode), so a from-scratch visual path can
memorise pixels instead of learning where things are; small random shifts (DrQ, Diffusion Policy's crops)
break that. Offsets come from the per-sample training noise, so resumed and multi-process runs shift alike.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def shift_offsets(normal: torch.Tensor, pad: int) -> torch.Tensor:
    """Standard-normal draws (B, V, 2) -> integer offsets uniform on 0..2*pad (via the normal CDF)."""
    uniform = 0.5 * (1.0 + torch.erf(normal / math.sqrt(2.0)))
    return (uniform * (2 * pad + 1)).floor().clamp(0, 2 * pad).long()


def random_shift(images: list[torch.Tensor], pad: int, offsets: torch.Tensor) -> list[torch.Tensor]:
    """DrQ-style augmentation: shift each view of each sample by its own offset (edge-replicated).

    `offsets` (B, V, 2) holds integer (dx, dy) in [0, 2 * pad]; pad itself is no shift.
    """
    if pad <= 0:
        return images
    out = []
    for v, img in enumerate(images):
        h, w = img.shape[-2:]
        padded = F.pad(img, (pad, pad, pad, pad), mode="replicate")
        out.append(torch.stack([padded[i, :, y : y + h, x : x + w]
                                for i, (x, y) in enumerate(offsets[:, v].tolist())]))
    return out
