"""Lost-view recall (beyond the paper): where the cameras fail, the carried scene restores the keypoints the policy
last saw.

The scene-to-keypoints route (memory/scene_to_state.py) adds a map P of s_p to the keypoint features in the
expert's state token. On a call that sees no view its own keypoints are masked to zero, so what the expert reads
there is P s_p alone. Cue recall (memory/cue_recall.py) trains P toward keypoints precomputed by another
checkpoint's stem, and the stem moves on while the policy trains: 400 unrolled steps from the ceiling moved it so
far that the file's targets sat at a mean squared distance of 0.17 from the policy's own keypoints, against a
variance of 0.22 (docs/notebook/views_lost.md, variant 5). The route was then trained to write back coordinates
the expert no longer reads. Here the target is the policy's own perception, with no file and nothing privileged:

    L = mean over the V·K·F features of (sg(kp_t) + P s_p - target)²,
    target = sg(kp_seen) on a call that saw no view, sg(kp_t) on one that saw,

with kp_seen the keypoints of the unroll's last call that saw (the call whose write-back a held prior is). A
seeing call trains P to add nothing; a blind one, to say what the cameras last showed.
"""

from __future__ import annotations

import torch
from torch import Tensor


def lost_view_recall_loss(model, prefix, seen_keypoints: Tensor | None) -> Tensor:
    """(B,) the recall of one call of an unroll; `seen_keypoints` (B, V·K·F): the last seeing call's keypoints
    (None on the unroll's first call, which has no earlier one: its own are the target)."""
    # Training only, and cue recall's module reads the teacher cache: deployment imports neither.
    from lerobot_evoscene.memory.cue_recall import cue_recall_loss

    return cue_recall_loss(model, prefix, last_seen(prefix, seen_keypoints))  # the same gap, to its own keypoints


def last_seen(prefix, seen_keypoints: Tensor | None) -> Tensor:
    """The keypoints the next call's recall targets: this call's where it saw, else the ones it was handed."""
    kp = prefix.keypoints.float().flatten(1).detach()
    if seen_keypoints is None:
        return kp
    return torch.where(prefix.blind.to(kp.device)[:, None], seen_keypoints.detach().to(kp), kp)
