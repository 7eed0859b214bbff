"""The corrected scene read into the expert's state token (`memory.scene_to_state`, beyond the paper).

The paper's action expert reads the scene state only as keys and values among the VLM prefix's: the prior
slots' s_p sits beside hundreds of image and language tokens. At the tiny preset that route was never learned
for a colour even with the cue in view: the learned ceiling of remember_side reads its lamp only once keypoint
presence enters the state token r_t (benchmarks/results/memory/README.md, variants 3, 6 and 8). This gives the
carried scene the same direct route: r_t's embedding gains P · flatten(s_p), with P a linear map that starts
at zero, so a checkpoint trained without it loads and behaves as before until the route is trained.

`memory.scene_to_keypoints` is the same map aimed one step earlier, at the V·K·F keypoint features inside r_t, before the
state projection. A checkpoint that reads a lit cue from its keypoints' presence (the ceiling above) already
acts on those inputs, so a carried cue written there needs no new reading downstream; written into the token,
the cue was a small part of a large route output the expert did not act on (the cue probe's cue gap and share,
benchmarks/results/memory/README.md, variant 22).
"""

from __future__ import annotations

import torch
from torch import nn


class SceneToState(nn.Module):
    def __init__(self, n_prior_slots: int, dim: int, width: int):
        super().__init__()
        self.proj = nn.Linear(n_prior_slots * dim, width)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, s_p: torch.Tensor) -> torch.Tensor:
        """(B, N_prior, D) corrected scene -> (B, W), added to the state token's embedding (or its keypoints)."""
        return self.proj(s_p.float().flatten(1))
