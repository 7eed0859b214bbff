"""write_back_steps: the prior a deployed chunk hands on can be the one-step scene estimate that
bptt_write_back="one_step" trains, so the deployed chain is the trained one; the actions do not change."""

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.truncated_bptt import write_back

UNROLLED = dict(train_prior_mode="bptt", bptt_chunks=3, bptt_write_back="one_step", n_action_steps=2, chunk_size=4,
                num_key_frames=2, scene_noise_scale=0.0)


def deployed(steps, prior_carry="replace"):
    """(actions, handed-on prior, policy, batch) of one first chunk with write_back_steps=`steps`."""
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(**UNROLLED, prior_carry=prior_carry, write_back_steps=steps)).eval()
    batch = make_batch(p.config, with_actions=False)
    a_noise, z_noise = fixed_noise(p, 2)
    p.reset()
    with torch.no_grad():
        actions = p.predict_action_chunk(batch, noise=(a_noise, torch.zeros_like(z_noise)))  # scale 0's draw
    return actions, p.scene_prior, p, batch


@torch.no_grad()
@pytest.mark.parametrize("prior_carry", ["replace", "gated"])
def test_one_write_back_step_hands_on_what_the_one_step_unroll_trains(prior_carry):
    _, handed, p, batch = deployed(1, prior_carry)
    inp = p._inputs(batch, training=False)
    prior = p.model.first_chunk_prior(inp.batch_size)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)
    torch.testing.assert_close(handed, write_back(p, prefix, inp, batch, prior))


def test_the_write_back_steps_change_the_prior_and_not_the_actions():
    joint_actions, joint_prior, p, _ = deployed(None)
    one_actions, one_prior, _, _ = deployed(1)
    # As many steps as the joint pass: the scene alone integrates to the joint pass's own scene.
    same_actions, same_prior, _, _ = deployed(p.config.num_inference_steps)
    torch.testing.assert_close(one_actions, joint_actions)
    torch.testing.assert_close(same_actions, joint_actions)
    torch.testing.assert_close(same_prior, joint_prior)
    assert not torch.allclose(one_prior, joint_prior)


def test_a_write_back_of_no_steps_is_refused():
    with pytest.raises(EvoSceneConfigError, match="write_back_steps"):
        tiny_config(write_back_steps=0)
