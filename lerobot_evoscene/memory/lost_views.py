"""Views lost in training (beyond the paper): cameras that fail while the policy acts.

A carried scene is worth its cost when the present observation is missing something, yet training on recorded
demonstrations shows every view at every call. Two options take views away, on the policy's inputs only:

- `memory.train_view_dropout`: each view of each training call is blanked with this probability;
- `memory.train_views_lost`: with this probability a sample's call sees no view at all, but only a call whose
  prior was carried from a call that saw them: the later calls of a `bptt` unroll, or a `warm` / `stored`
  call whose prior was written from frame t-P (never the first call of an episode, which starts cold).

A blanked view is a black frame, as the env's dropout and its `drop_view(s)` events produce. The recording, the
teacher targets (read from the teacher cache by frame) and the co-denoising target z_0 are untouched: z_0 of a
blanked call comes from a pass over the frames as recorded, so the expert learns to co-denoise the true scene
from a prefix that lost it.
"""

from __future__ import annotations

import torch
from torch import Tensor


def lost_view_mask(uniforms: Tensor, view_dropout: float, views_lost: Tensor | None) -> Tensor:
    """(B, V) True where a view is blanked: per view with probability `view_dropout` (one uniform per view),
    and every view of the rows in `views_lost` ((B,) bool or None)."""
    lost = uniforms < view_dropout
    if views_lost is not None:
        lost = lost | views_lost[:, None].to(lost.device)
    return lost


def blank_views(images: list[Tensor], lost: Tensor) -> list[Tensor]:
    """Each view (B, 3, H, W) black in the rows where `lost[:, v]`; the input tensors are not modified."""
    return [img * (~lost[:, v]).to(img.dtype)[:, None, None, None] for v, img in enumerate(images)]


def normal_to_uniform(x: Tensor) -> Tensor:
    """Standard normals (the keyed training noise) to uniforms in (0, 1)."""
    return torch.special.ndtr(x)
