"""The prior-content test's evaluation options: a donor prior is another row's (another episode at the same step),
a donor view is another row's frame of that camera; nothing else changes, and a batch of one is refused."""

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.prior_donor import DonorBatchError

B = 3


def policy(**kw):
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(**kw))
    p.eval()
    return p


def test_a_donor_prior_is_the_next_rows_carried_prior():
    own, donor = policy(), policy(prior_source="donor")
    first, second = make_batch(own.config, b=B, seed=1, with_actions=False), make_batch(own.config, b=B, seed=2,
                                                                                          with_actions=False)
    noise = fixed_noise(own, B)
    for p in (own, donor):
        p.predict_action_chunk(first, noise=noise)
    # The first chunk starts cold in both; the carried priors agree, row by row.
    torch.testing.assert_close(donor.scene_prior, own.scene_prior)
    carried = own.scene_prior
    got = donor.predict_action_chunk(second, noise=noise)
    with torch.no_grad():
        want, _ = own._sample(own._inputs(second, training=False), carried.roll(1, dims=0), noise)
        mine, _ = own._sample(own._inputs(second, training=False), carried, noise)
    torch.testing.assert_close(got, want)
    assert not torch.allclose(got, mine)


def test_a_donor_view_is_the_next_rows_frame_of_that_camera_only():
    own, donor = policy(), policy(donor_view="wrist")
    batch = make_batch(own.config, b=B, seed=1, with_actions=False)
    noise = fixed_noise(own, B)
    swapped = dict(batch)
    key = next(k for k in own.image_keys if k.endswith(".wrist"))
    swapped[key] = batch[key].roll(1, dims=0)
    torch.testing.assert_close(donor.predict_action_chunk(batch, noise=noise),
                               own.predict_action_chunk(swapped, noise=noise))


def test_a_batch_of_one_and_bad_settings_are_refused():
    p = policy(donor_view="wrist")
    with pytest.raises(DonorBatchError, match="--eval.batch_size"):
        p.predict_action_chunk(make_batch(p.config, b=1, with_actions=False))
    with pytest.raises(EvoSceneConfigError, match="prior_mode"):
        tiny_config(prior_source="donor", prior_mode="cold")
    with pytest.raises(EvoSceneConfigError, match="donor_view"):
        EvoScenePolicy(tiny_config(donor_view="top"))
    with pytest.raises(EvoSceneConfigError, match="prior_source"):
        tiny_config(prior_source="stranger")
