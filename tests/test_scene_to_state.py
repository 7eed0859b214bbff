"""scene_to_state: the corrected scene s_p enters the expert's state token through a route that starts at zero,
so it changes nothing until trained, then makes the actions depend on the carried prior; checkpoints without it
load with it at zero."""

import logging

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config, unroll_window

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

ROUTED = dict(scene_to_state=True, n_action_steps=2, chunk_size=4, num_key_frames=2)


def build(**kw):
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**ROUTED, **kw}))


def first_actions(p, batch, noise, prior=None):
    p.eval().reset()
    inp = p._inputs(batch, training=False)
    prior = p.model.first_chunk_prior(inp.batch_size) if prior is None else prior
    with torch.no_grad():
        return p._sample(inp, prior, noise)[0]


def test_the_route_starts_at_zero_and_changes_no_action():
    routed = build()
    plain = EvoScenePolicy(tiny_config(**{**ROUTED, "scene_to_state": False}))
    plain.load_state_dict(routed.state_dict(), strict=False)  # the same network but the route
    assert plain.model.scene_to_state is None
    batch, noise = make_batch(routed.config, with_actions=False), fixed_noise(routed, 2)
    torch.testing.assert_close(first_actions(routed, batch, noise), first_actions(plain, batch, noise))


def test_once_trained_the_route_makes_the_actions_read_the_prior():
    p = build()
    with torch.no_grad():
        p.model.scene_to_state.proj.weight.normal_(0, 0.5)
    batch, noise = make_batch(p.config, with_actions=False), fixed_noise(p, 2)
    prior = p.model.first_chunk_prior(2)
    other = prior + torch.randn_like(prior)
    routed_gap = (first_actions(p, batch, noise, prior) - first_actions(p, batch, noise, other)).abs().mean()
    with torch.no_grad():
        p.model.scene_to_state.proj.weight.zero_()
    plain_gap = (first_actions(p, batch, noise, prior) - first_actions(p, batch, noise, other)).abs().mean()
    assert routed_gap > 2 * plain_gap


def test_the_unrolled_action_loss_trains_the_route():
    p = build(train_prior_mode="bptt", bptt_chunks=3).train()
    loss, _ = p.forward(unroll_window(p.config, [10, 20], [0, 0]))
    loss.backward()
    assert p.model.scene_to_state.proj.weight.grad.abs().sum() > 0


def test_a_checkpoint_without_the_route_loads_with_it_at_zero(tmp_path, caplog):
    plain = EvoScenePolicy(tiny_config(**{**ROUTED, "scene_to_state": False}))
    plain.save_pretrained(tmp_path / "ckpt")
    torch.manual_seed(1)
    with caplog.at_level(logging.WARNING):
        routed = EvoScenePolicy.from_pretrained(tmp_path / "ckpt", config=tiny_config(**ROUTED))
    assert "scene-to-state route is not in the checkpoint" in caplog.text
    assert "gated prior carry" not in caplog.text
    assert routed.model.scene_to_state.proj.weight.abs().sum() == 0
    for k, v in plain.state_dict().items():
        torch.testing.assert_close(routed.state_dict()[k], v)
    routed.save_pretrained(tmp_path / "routed")
    again = EvoScenePolicy.from_pretrained(tmp_path / "routed")
    assert again.config.memory.scene_to_state and again.model.scene_to_state is not None


def test_no_prior_slots_no_route():
    with pytest.raises(EvoSceneConfigError, match="scene_to_state"):
        tiny_config(scene_to_state=True, scene_prefix=False, scene_tokens=False, loss_hooks=[], prior_mode="cold")


# The same route aimed at the keypoint features inside r_t (`scene_to_keypoints`).
KEYPOINTED = dict(n_action_steps=2, chunk_size=4, num_key_frames=2, keypoints_per_view=2, keypoint_route="both",
                  keypoint_presence=True)


def build_keypointed(**kw):
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**KEYPOINTED, "scene_to_keypoints": True, **kw}))


def test_the_keypoint_route_starts_at_zero_and_changes_no_action():
    routed = build_keypointed()
    plain = EvoScenePolicy(tiny_config(**KEYPOINTED))
    plain.load_state_dict(routed.state_dict(), strict=False)
    assert plain.model.scene_to_keypoints is None
    assert routed.model.scene_to_keypoints.proj.out_features == routed.model.keypoints.state_features
    batch, noise = make_batch(routed.config, with_actions=False), fixed_noise(routed, 2)
    torch.testing.assert_close(first_actions(routed, batch, noise), first_actions(plain, batch, noise))


def test_once_trained_the_keypoint_route_moves_the_actions_through_the_state_projection_only():
    p = build_keypointed()
    batch, noise = make_batch(p.config, with_actions=False), fixed_noise(p, 2)
    prior = p.model.first_chunk_prior(2) + torch.randn(2, p.config.n_prior_slots, p.model.hidden_size)
    weight = torch.randn_like(p.model.scene_to_keypoints.proj.weight) * 0.5

    def route_effect():
        with torch.no_grad():
            p.model.scene_to_keypoints.proj.weight.copy_(weight)
        routed = first_actions(p, batch, noise, prior)
        with torch.no_grad():
            p.model.scene_to_keypoints.proj.weight.zero_()
        return (routed - first_actions(p, batch, noise, prior)).abs().mean()

    assert route_effect() > 1e-3
    kp = slice(p.model.state_in.in_features - p.model.keypoints.state_features, None)
    with torch.no_grad():
        p.model.state_in.weight[:, kp] = 0.0  # the keypoint columns of the state projection
    assert route_effect() == 0


def test_the_unrolled_action_loss_trains_the_keypoint_route_and_a_checkpoint_without_it_loads_at_zero(
        tmp_path, caplog):
    p = build_keypointed(train_prior_mode="bptt", bptt_chunks=3).train()
    loss, _ = p.forward(unroll_window(p.config, [10, 20], [0, 0]))
    loss.backward()
    assert p.model.scene_to_keypoints.proj.weight.grad.abs().sum() > 0
    EvoScenePolicy(tiny_config(**KEYPOINTED)).save_pretrained(tmp_path / "plain")
    with caplog.at_level(logging.WARNING):
        routed = EvoScenePolicy.from_pretrained(tmp_path / "plain",
                                                config=tiny_config(**KEYPOINTED, scene_to_keypoints=True))
    assert "scene-to-keypoints route is not in the checkpoint" in caplog.text
    assert routed.model.scene_to_keypoints.proj.weight.abs().sum() == 0


@pytest.mark.parametrize("bad", [dict(keypoints_per_view=0), dict(keypoint_route="prefix")])
def test_no_keypoints_in_the_state_no_keypoint_route(bad):
    with pytest.raises(EvoSceneConfigError, match="scene_to_keypoints"):
        tiny_config(**{**KEYPOINTED, **bad, "scene_to_keypoints": True})
