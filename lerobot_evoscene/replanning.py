"""Early re-planning when the observation disagrees with the carried scene (`inference.replan_mismatch` > 0).

The paper's proposed next step, beyond it: a chunk predicts the scene at its key frames, so after j executed
actions (j a key-frame offset inside the executed horizon) the policy can look again, correct that predicted
scene with the new observation, and measure how far the observation moved it (`prior_mismatch`, the same
figure `last_chunk_info` reports). Above the threshold the rest of the queue is dropped and a new chunk is planned
from this observation, starting from the scene at j. Below it the queue runs on, so an unsurprised policy keeps
its chunk. The check costs one VLM prefix pass per key frame inside the executed horizon, and a re-planned
chunk reuses it (it starts from the very scene the check corrected); a batch re-plans together when any row
crosses the threshold (the action queue is shared by the rows).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_evoscene.model.scene_prefix import standardize


def prior_mismatch(s_p: Tensor, prior: Tensor) -> Tensor:
    """(B,) how far an observation moved the scene from the prior it started from: the mean squared
    difference between the standardized s_p and the (standardized) written-back prior. 0: the observation
    agreed with what the previous chunk predicted; about 2: unrelated scenes."""
    return ((standardize(s_p.float()) - prior.float()) ** 2).mean(dim=(1, 2))


class MismatchReplanner:
    def __init__(self, threshold: float, key_frame_offsets: list[int], n_action_steps: int):
        self.threshold = float(threshold)
        # Only where the chunk predicted a scene, and before the queue would run dry anyway.
        self.check_at = {k for k in key_frame_offsets if k < n_action_steps}
        self.executed = 0  # actions popped since the last chunk was planned
        self.last_mismatch: Tensor | None = None
        self.replans = 0
        self.checks = 0

    @property
    def enabled(self) -> bool:
        return self.threshold > 0

    def reset(self) -> None:
        self.executed = 0
        self.last_mismatch = None

    def planned(self) -> None:
        self.executed = 0

    def popped(self) -> None:
        self.executed += 1

    def due(self) -> bool:
        return self.enabled and self.executed in self.check_at

    @torch.no_grad()
    def should_replan(self, s_p_with_prediction: Tensor, predicted: Tensor) -> bool:
        """s_p of the new observation corrected from the chunk's predicted scene, and that scene: re-plan?"""
        self.checks += 1
        self.last_mismatch = prior_mismatch(s_p_with_prediction, predicted)
        crossed = bool((self.last_mismatch > self.threshold).any())
        self.replans += int(crossed)
        return crossed
