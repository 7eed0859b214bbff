"""Lost-view recall: on the blind calls of an unroll the scene-to-keypoints route is trained toward the keypoints
the policy itself saw at the unroll's last seeing call (no file, no other checkpoint's stem); on a seeing call,
toward adding nothing; the loss reaches the route and, through the write-back, the seeing call's frames."""

import pytest
import torch
from helpers import seeing_call_write_back, tiny_config, unroll_window

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.memory.lost_view_recall import last_seen, lost_view_recall_loss
from lerobot_evoscene.memory.truncated_bptt import split_calls
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

RECALL = dict(train_prior_mode="bptt", bptt_chunks=3, n_action_steps=2, chunk_size=4, num_key_frames=2,
              train_views_lost=1.0, scene_noise_scale=0.0, keypoints_per_view=2, keypoint_route="state",
              keypoint_presence=True, scene_to_keypoints=True, lost_view_recall_weight=1.0)


def build(**kw) -> EvoScenePolicy:
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**RECALL, **kw})).train()


def unrolled_calls(p):
    batch = unroll_window(p.config, [10, 20], [0, 1])
    (first, _), (second, _), _ = split_calls(batch, p.config)
    seeing, prefix0, handed = seeing_call_write_back(p, first)
    return second, seeing, prefix0, handed


def test_a_blind_call_recalls_what_the_seeing_call_saw_and_a_seeing_call_adds_nothing():
    p = build()
    with torch.no_grad():
        p.model.scene_to_keypoints.proj.weight.normal_(0, 0.05)  # a route that writes something
    second, seeing, prefix0, handed = unrolled_calls(p)
    seen = last_seen(prefix0, None)
    torch.testing.assert_close(seen, prefix0.keypoints.flatten(1).detach())
    blind_inp = p._inputs(second, training=True)
    _, logs, prefix1, _ = p.chunk_loss(second, blind_inp, handed, torch.ones(2, dtype=torch.bool),
                                       seen_keypoints=seen)
    assert bool(prefix1.blind.all()) and bool((prefix1.keypoints == 0).all())  # its own keypoints are masked
    route = p.model.scene_to_keypoints(prefix1.s_p)
    torch.testing.assert_close(lost_view_recall_loss(p.model, prefix1, seen), ((route - seen) ** 2).mean(dim=1))
    assert logs["lost_view_recall"] == pytest.approx(((route - seen) ** 2).mean().item(), rel=1e-5)
    # A blind call hands on what it was handed; a seeing one, what it saw.
    assert torch.equal(last_seen(prefix1, seen), seen)
    route0 = p.model.scene_to_keypoints(prefix0.s_p)
    torch.testing.assert_close(lost_view_recall_loss(p.model, prefix0, seen), (route0 ** 2).mean(dim=1))


def test_the_recall_reaches_the_route_and_the_seeing_frames_and_its_target_is_not_differentiated():
    p = build()
    with torch.no_grad():  # zero at init: nothing flows back through a route that writes nothing
        p.model.scene_to_keypoints.proj.weight.normal_(0, 0.05)
    second, seeing, prefix0, handed = unrolled_calls(p)
    blind_inp = p._inputs(second, training=True)
    _, _, prefix1, _ = p.chunk_loss(second, blind_inp, handed, torch.ones(2, dtype=torch.bool))
    seen = last_seen(prefix0, None)
    assert not seen.requires_grad  # the stem is never pulled toward what the route writes
    loss = lost_view_recall_loss(p.model, prefix1, seen).sum()
    grads = torch.autograd.grad(loss, [p.model.scene_to_keypoints.proj.bias, *seeing.images])
    assert grads[0].abs().sum() > 0
    assert all(g.abs().sum() > 0 for g in grads[1:])  # through the write-back the blind call read


def test_the_unroll_logs_it_and_it_is_refused_where_no_call_is_blind_after_a_seeing_one():
    p = build()
    _, logs = p.unrolled_loss(unroll_window(p.config, [10, 20], [0, 1]))
    assert logs["lost_view_recall"] > 0
    with pytest.raises(EvoSceneConfigError, match="lost_view_recall_weight"):
        tiny_config(**{**RECALL, "train_prior_mode": "warm", "bptt_chunks": 3})
    with pytest.raises(EvoSceneConfigError, match="lost_view_recall_weight"):
        tiny_config(**{**RECALL, "scene_to_keypoints": False})
    with pytest.raises(EvoSceneConfigError, match="lost_view_recall_weight"):
        tiny_config(**{**RECALL, "lost_view_recall_weight": -1.0})
