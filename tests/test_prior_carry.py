"""prior_carry: "replace" hands on the written-back scene alone; "gated" mixes in the prior the chunk started
from, is taught by the unroll's loss, survives save/reload, and can be added to a "replace" checkpoint."""

import logging

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config, unroll_window

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.memory.prior_carry import PRIOR_CARRY_INIT_KEEP, GatedPriorCarry
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

GATED = dict(prior_carry="gated", train_prior_mode="bptt", bptt_chunks=3, n_action_steps=2, chunk_size=4,
             num_key_frames=2)


def build(**kw):
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**GATED, **kw}))


def test_the_gate_starts_at_the_mean_of_prior_and_scene_and_broadcasts_over_key_frames():
    carry = GatedPriorCarry(8)
    prior, scene = torch.randn(2, 4, 8), torch.randn(2, 3, 4, 8)
    torch.testing.assert_close(carry(prior, scene), (prior[:, None] + scene) / 2)
    torch.testing.assert_close(carry(prior, scene[:, 1]), (prior + scene[:, 1]) / 2)
    keep = GatedPriorCarry(8, init_keep=0.9)
    torch.testing.assert_close(keep(prior, scene), 0.9 * prior[:, None] + 0.1 * scene)
    assert PRIOR_CARRY_INIT_KEEP == 0.5  # what the policy builds: the only keep that passed (docs/notebook/)


def test_replace_hands_on_the_scene_and_gated_mixes_in_the_prior_it_started_from():
    gated = build().eval()
    replace = EvoScenePolicy(tiny_config(**{**GATED, "prior_carry": "replace"})).eval()
    replace.load_state_dict(gated.state_dict(), strict=False)  # the same network but the gate
    assert replace.model.prior_carry is None
    batch = make_batch(gated.config, with_actions=False)
    noise = fixed_noise(gated, 2)
    for p in (gated, replace):
        p.reset()
        p.predict_action_chunk(batch, noise=noise)
    cold = gated.model.first_chunk_prior(2)
    scene = replace.scene_prior  # ẑ at the handed-on key frame
    torch.testing.assert_close(gated.scene_prior, (cold + scene) / 2)
    assert not torch.allclose(gated.scene_prior, scene)
    # The second chunk starts from the carried prior, so what it hands on differs too.
    for p in (gated, replace):
        p.predict_action_chunk(batch, noise=noise)
    assert not torch.allclose(gated.scene_prior, replace.scene_prior)


def test_the_unroll_teaches_the_gate():
    p = build().train()
    batch = unroll_window(p.config, [10, 20], [0, 0])
    loss, _ = p.forward(batch)
    loss.backward()
    assert p.model.prior_carry.gate.weight.grad.abs().sum() > 0


def test_a_gate_that_is_never_differentiated_is_refused():
    for kw in ({"train_prior_mode": "cold"}, {"train_prior_mode": "stored"}):
        with pytest.raises(EvoSceneConfigError, match="gate would stay"):
            tiny_config(**{**GATED, **kw})
    tiny_config(**{**GATED, "train_prior_mode": "warm"})
    with pytest.raises(EvoSceneConfigError, match="prior_carry"):
        tiny_config(prior_carry="gru")


def test_a_gated_checkpoint_reloads_equal(tmp_path):
    p = build()
    with torch.no_grad():
        p.model.prior_carry.gate.weight.normal_(0, 0.1)
    p.save_pretrained(tmp_path / "ckpt")
    loaded = EvoScenePolicy.from_pretrained(tmp_path / "ckpt")
    for k, v in p.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    batch = make_batch(p.config, with_actions=False)
    noise = fixed_noise(p, 2)
    for q in (p, loaded):
        q.eval().reset()
        q.predict_action_chunk(batch, noise=noise)
        q.predict_action_chunk(batch, noise=noise)
    torch.testing.assert_close(loaded.scene_prior, p.scene_prior)


def test_a_replace_checkpoint_loads_with_the_gate_at_its_fixed_start(tmp_path, caplog):
    torch.manual_seed(0)
    replace = EvoScenePolicy(tiny_config(**{**GATED, "prior_carry": "replace"}))
    replace.save_pretrained(tmp_path / "ckpt")
    torch.manual_seed(1)  # a different seed: the gate's start must not depend on it
    with caplog.at_level(logging.WARNING):
        gated = EvoScenePolicy.from_pretrained(tmp_path / "ckpt", config=tiny_config(**GATED))
    assert "gated prior carry is not in the checkpoint" in caplog.text and "g = 0.5" in caplog.text
    gate = gated.model.prior_carry.gate
    assert gate.weight.abs().sum() == 0
    torch.testing.assert_close(torch.sigmoid(gate.bias), torch.full_like(gate.bias, 0.5))
    for k, v in replace.state_dict().items():
        torch.testing.assert_close(gated.state_dict()[k], v)
