"""Token layout and attention mask of the Scene Predictor: [r_t, s_p, a_t..a_{t+H}, q_1..q_K].

Offset k names the scene after k executed actions (frame t + k), so query group q_i may read the actions
a_t..a_{t+k_i-1}, and never a later one: its prediction is conditioned only on what has run by then. With
sampled key frames each sample has its own offsets, so its own mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class PredictorLayout:
    n_prior: int  # N_prior: tokens of s_p and of each query group
    chunk: int  # H + 1 action tokens
    offsets: tuple[int, ...]  # k_1 < ... < k_K in 1..chunk

    @property
    def scene(self) -> slice:
        return slice(1, 1 + self.n_prior)

    @property
    def actions(self) -> slice:
        return slice(1 + self.n_prior, 1 + self.n_prior + self.chunk)

    def query(self, i: int) -> slice:
        start = 1 + self.n_prior + self.chunk + i * self.n_prior
        return slice(start, start + self.n_prior)

    @property
    def length(self) -> int:
        return 1 + self.n_prior + self.chunk + len(self.offsets) * self.n_prior


def scene_predictor_mask(layout: PredictorLayout) -> torch.Tensor:
    """(L, L) bool, True where the row token may attend to the column token.

    r_t sees itself; s_p sees r_t and s_p; action j sees r_t, s_p and actions 0..j; query group i sees r_t,
    s_p, actions 0..k_i - 1, and query groups 1..i.
    """
    n, a0 = layout.length, layout.actions.start
    allow = torch.zeros(n, n, dtype=torch.bool)
    allow[0, 0] = True
    allow[layout.scene, : layout.scene.stop] = True
    for j in range(layout.chunk):
        allow[a0 + j, : a0 + j + 1] = True
    for i, k in enumerate(layout.offsets):
        rows = layout.query(i)
        allow[rows, : a0 + k] = True
        allow[rows, layout.query(0).start : rows.stop] = True
    return allow


def sampled_predictor_mask(layout: PredictorLayout, offsets: torch.Tensor) -> torch.Tensor:
    """(B, L, L) bool: `scene_predictor_mask` with query group i of row b reading actions 0..offsets[b, i] - 1."""
    allow = scene_predictor_mask(layout).to(offsets.device)[None].repeat(offsets.shape[0], 1, 1)
    a = layout.actions
    sees = torch.arange(layout.chunk, device=offsets.device)[None, None] < offsets[:, :, None]  # (B, K, chunk)
    for i in range(len(layout.offsets)):
        allow[:, layout.query(i), a] = sees[:, i, None, :]
    return allow
