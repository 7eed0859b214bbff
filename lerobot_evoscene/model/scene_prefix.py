"""Scene slots of the VLM prefix: per-view observation slots and the recurrent prior slots.

Prior slots live in the standardized (parameter-free LayerNorm) space the action expert denoises in, so a
written-back scene state and the first-chunk embeddings are interchangeable; one learned scale maps that
space onto the VLM's input-embedding scale.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def standardize(x: torch.Tensor) -> torch.Tensor:
    """Parameter-free per-token LayerNorm over the feature dimension."""
    return F.layer_norm(x, x.shape[-1:])


class ScenePrefix(nn.Module):
    def __init__(self, num_views: int, n_obs_slots: int, n_prior_slots: int, width: int, embedding_std: float):
        super().__init__()
        self.obs_slots = nn.Parameter(torch.randn(num_views, n_obs_slots, width) * embedding_std)
        self.first_prior = nn.Parameter(torch.randn(n_prior_slots, width))  # standardized space
        self.prior_scale = nn.Parameter(torch.tensor(float(embedding_std)))

    @property
    def n_prior_slots(self) -> int:
        return self.first_prior.shape[0]

    def first_chunk_prior(self, batch_size: int) -> torch.Tensor:
        return standardize(self.first_prior)[None].expand(batch_size, -1, -1)

    def slot_embeddings(self, prior: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """prior (B, N_prior, D) standardized -> (obs slot embeds (B, V*N_obs, D), prior embeds (B, N_prior, D))."""
        b = prior.shape[0]
        obs = self.obs_slots.reshape(1, -1, self.obs_slots.shape[-1]).expand(b, -1, -1)
        return obs, prior * self.prior_scale
