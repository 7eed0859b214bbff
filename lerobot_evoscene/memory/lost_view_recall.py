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
    target[v] = sg(kp_seen[v]) for a view v the call did not see, sg(kp_t[v]) for one it saw,

with kp_seen[v] the keypoints of view v at the unroll's last call that saw it. A seen view trains P to add
nothing; a lost one, to say what that camera last showed. On a call that saw no view, kp_seen is the last
seeing call's (the call whose write-back a held prior is); on one that lost some views, the others are its own.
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
    """The keypoints the next call's recall targets, per view: this call's where it saw the view, else the ones
    it was handed."""
    kp = prefix.keypoints.float().detach()  # (B, V, K, F)
    if seen_keypoints is None:
        return kp.flatten(1)
    lost = ~prefix.present.to(kp.device)[:, :, None, None]
    return torch.where(lost, seen_keypoints.detach().to(kp).view_as(kp), kp).flatten(1)
