"""tools.diagnostics.action_gap: the same chunk from the carried and the cold prior with one shared noise; zero
when the carried prior is the cold one, positive when it differs, and repeatable for a seed."""

import torch
from helpers import make_batch, tiny_config

from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.tools.diagnostics import action_gap


def test_the_action_gap_is_zero_from_the_cold_prior_and_positive_from_another():
    torch.manual_seed(0)
    policy = EvoScenePolicy(tiny_config()).eval()
    batch = make_batch(policy.config, b=1, with_actions=False)
    cold = policy.model.first_chunk_prior(1)
    assert action_gap(policy, batch, cold, seed=3) == 0.0
    other = cold + 3.0 * torch.randn_like(cold)
    gap = action_gap(policy, batch, other, seed=3)
    assert gap > 0.0 and gap == action_gap(policy, batch, other, seed=3)
