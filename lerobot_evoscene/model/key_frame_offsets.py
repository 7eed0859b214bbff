"""Scene key-frame offsets k_1 < ... < k_K: fixed (the paper), or sampled per training sample.

Offset k names the scene after k of the chunk's actions ran (frame t+k). With fixed offsets the scene tokens
and the Scene Predictor's queries tell key frames apart by their index, so a deployment whose re-observation
interval is not one of the offsets gets the nearest key frame, a misaligned prior (the paper's own limit).
With `key_frame_sampling="sampled"` every training sample draws its own K offsets from 1..chunk_size and the
offset itself is embedded, so the scene after any executed count is one the model was trained to predict.
"""

from __future__ import annotations

import torch
from torch import nn

from lerobot_evoscene.configuration_evoscene import default_key_frame_offsets

EMBED_INIT_STD = 0.02


def sampled_offsets(normals: torch.Tensor, num_key_frames: int) -> torch.Tensor:
    """(B, chunk) standard normals -> (B, K) long: a uniform K-subset of 1..chunk per row, increasing."""
    ranks = normals.argsort(dim=-1)[:, :num_key_frames] + 1
    return ranks.sort(dim=-1).values


def offsets_ending_at(executed: int, num_key_frames: int, chunk_size: int) -> list[int]:
    """K increasing offsets in 1..chunk_size that hold `executed`: evenly spaced and ending at it where it
    leaves room for K of them (the training default), else 1..K."""
    if not 1 <= executed <= chunk_size:
        raise ValueError(f"executed={executed} must lie in 1..chunk_size ({chunk_size}).")
    if executed >= num_key_frames:
        return default_key_frame_offsets(executed, num_key_frames)
    return list(range(1, num_key_frames + 1))


class OffsetEmbedding(nn.Module):
    """A learned vector per offset 0..chunk_size, added to the tokens of the key frame at that offset."""

    def __init__(self, chunk_size: int, width: int):
        super().__init__()
        self.table = nn.Parameter(torch.randn(chunk_size + 1, width) * EMBED_INIT_STD)

    def forward(self, offsets: torch.Tensor) -> torch.Tensor:
        """(B, K) long -> (B, K, width)."""
        return self.table[offsets]


def as_batch_offsets(offsets: torch.Tensor | list[int], batch_size: int, device) -> torch.Tensor:
    """A shared list or a (B, K) tensor -> (B, K) long on `device`."""
    t = torch.as_tensor(offsets, dtype=torch.long, device=device)
    return t[None].expand(batch_size, -1) if t.dim() == 1 else t
