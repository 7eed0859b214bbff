"""Views lost in training (memory/lost_views.py): blanking touches only the policy's image inputs, never the
recording, the teacher targets or the co-denoising target; a view-less call is one whose prior was carried from a
call that saw; and in an unroll the action loss of a view-less call reaches the seeing call's frames only through
the written-back scene."""

import pytest
import torch
from helpers import make_batch, seeing_call_write_back, tiny_config, unroll_window
from teacher_data import synthetic_cache

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.memory.lost_views import blank_views, lost_view_mask
from lerobot_evoscene.memory.truncated_bptt import split_calls
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

HOOKS = dict(loss_hooks=["geo", "rep", "pred"], aux_width=32, aux_num_heads=2)


def policy(seed: int = 0, **overrides) -> EvoScenePolicy:
    torch.manual_seed(seed)
    p = EvoScenePolicy(tiny_config(**overrides))
    cache = synthetic_cache(p.config)
    for hook in p.loss_hooks.values():
        if hasattr(hook, "bind_teacher_cache"):
            hook.bind_teacher_cache(cache)
    p.train()
    return p


def recorded_targets(p: EvoScenePolicy) -> list:
    """Every teacher-target lookup the hooks make: (kind, frames, features)."""
    seen = []
    for hook in p.loss_hooks.values():
        cache = getattr(hook, "_cache", None)
        if cache is None or hasattr(cache.targets, "recorded"):
            continue
        lookup = cache.targets

        def spy(frame_index, kind, *args, _lookup=lookup, **kwargs):
            out = _lookup(frame_index, kind, *args, **kwargs)
            seen.append((kind, frame_index.clone(), out.clone()))
            return out

        spy.recorded = True
        cache.targets = spy
    return seen


def test_a_lost_view_is_a_black_frame_and_the_inputs_stay_as_they_were():
    images = [torch.rand(3, 3, 8, 8) for _ in range(2)]
    before = [i.clone() for i in images]
    lost = lost_view_mask(torch.tensor([[0.1, 0.9], [0.9, 0.9], [0.9, 0.2]]), 0.5,
                          torch.tensor([False, True, False]))
    assert lost.tolist() == [[True, False], [True, True], [False, True]]
    out = blank_views(images, lost)
    assert out[0][0].abs().sum() == 0 and out[0][1].abs().sum() == 0 and torch.equal(out[0][2], images[0][2])
    assert out[1][1].abs().sum() == 0 and torch.equal(out[1][0], images[1][0])
    assert all(torch.equal(a, b) for a, b in zip(images, before))


def test_blanking_changes_the_prefix_but_not_the_recording_the_teacher_targets_or_the_scene_target():
    seeing, blind = policy(**HOOKS), policy(train_view_dropout=1.0, **HOOKS)
    blind.load_state_dict(seeing.state_dict())
    batch = make_batch(seeing.config)
    batch["index"] = torch.tensor([3, 25])
    recording = {k: v.clone() for k, v in batch.items() if torch.is_tensor(v)}
    out = {}
    for name, p in (("seeing", seeing), ("blind", blind)):
        targets = recorded_targets(p)
        inp = p._inputs(batch, training=True)
        per_sample, logs, prefix, z0 = p.chunk_loss(batch, inp, p.model.first_chunk_prior(2))
        out[name] = (prefix.s_p.detach(), z0, targets, logs)
    assert out["blind"][3]["views_blanked"] == 1.0 and "views_blanked" not in out["seeing"][3]
    assert not torch.allclose(out["blind"][0], out["seeing"][0])  # the prefix saw black frames
    torch.testing.assert_close(out["blind"][1], out["seeing"][1])  # z_0: from the frames as recorded
    assert len(out["seeing"][2]) == len(out["blind"][2]) > 0
    for (k1, f1, t1), (k2, f2, t2) in zip(out["seeing"][2], out["blind"][2]):
        assert k1 == k2 and torch.equal(f1, f2) and torch.equal(t1, t2)
    assert all(torch.equal(batch[k], v) for k, v in recording.items())


def test_a_batch_with_one_blanked_row_keeps_every_rows_scene_target_and_the_seeing_rows_prefix():
    p = policy(**HOOKS)
    batch = make_batch(p.config)
    batch["index"] = torch.tensor([3, 25])
    inp = p._inputs(batch, training=True)
    prior = p.model.first_chunk_prior(2)
    _, _, seen, z_seen = p.chunk_loss(batch, inp, prior)
    _, logs, one, z_one = p.chunk_loss(batch, inp, prior, views_lost=torch.tensor([False, True]))
    assert logs["views_blanked"] == 0.5
    torch.testing.assert_close(z_one, z_seen)  # the blanked row's target from its frames as recorded
    torch.testing.assert_close(one.s_p[0], seen.s_p[0])
    assert not torch.allclose(one.s_p[1], seen.s_p[1])


def test_views_are_lost_only_where_a_prior_was_carried_from_a_call_that_saw():
    p = policy(train_prior_mode="warm", train_views_lost=1.0)
    batch = make_batch(p.config, time_steps=2)
    inp = p._inputs(batch, training=True)
    inp.prev_is_pad[0] = True  # row 0 is an episode's first call: its prior is cold
    _, _, carried = p._training_prior(inp, batch)
    assert carried.tolist() == [False, True]
    assert p._views_lost(batch, 2, "cpu", carried).tolist() == [False, True]
    p.eval()  # never at evaluation
    assert p._views_lost(batch, 2, "cpu", carried) is None
    with pytest.raises(EvoSceneConfigError, match="train_views_lost.*carries none"):
        tiny_config(train_views_lost=0.5)
    with pytest.raises(EvoSceneConfigError, match="train_view_dropout` is a probability"):
        tiny_config(train_view_dropout=1.5)


def test_a_view_less_calls_action_loss_reaches_the_seeing_calls_frames_through_the_write_back():
    p = policy(train_prior_mode="bptt", bptt_chunks=2, train_views_lost=1.0)
    batch = unroll_window(p.config, [10, 20], [0, 1])
    (first, _), (second, _) = split_calls(batch, p.config)
    seen, _, handed = seeing_call_write_back(p, first)
    cold = p.model.first_chunk_prior(2)
    later = p._inputs(second, training=True)
    lost = torch.ones(2, dtype=torch.bool)
    loss, logs, _, _ = p.chunk_loss(second, later, handed, lost)
    assert logs["views_blanked"] == 1.0
    grads = torch.autograd.grad(loss.sum(), seen.images)
    assert all(g.abs().sum() > 0 for g in grads)  # the blind call's loss reads the first call's frames
    # ... and only through the carried scene: from a cold prior the same blind call cannot see them.
    cold_loss, _, _, _ = p.chunk_loss(second, later, cold, lost)
    assert torch.autograd.grad(cold_loss.sum(), seen.images, allow_unused=True) == (None,) * len(seen.images)


# --- a lost view is recognised and masked, not read as a dark scene -----------------------------------------

def test_a_lost_views_tokens_are_hidden_from_every_other_token():
    from lerobot_evoscene.model.masks import (IMAGE, OBS_SLOT, PRIOR_SLOT, PrefixLayout, prefix_attention_mask,
                                              view_token_valid)

    layout = PrefixLayout.build([3, 3, 3], 2, 2, 2)
    present = torch.tensor([[True, False, True], [True, True, True]])
    mask = prefix_attention_mask(layout, view_token_valid(layout, present))
    lost = list(range(layout.length))[layout.span(IMAGE, 1)] + list(range(layout.length))[layout.span(OBS_SLOT, 1)]
    for k in lost:  # row 0: nothing but the token itself reads view 1's image tokens or obs slots
        assert mask[0, :, k].nonzero().flatten().tolist() == [k]
    for q in list(range(layout.length))[layout.span(OBS_SLOT, 1)]:  # view 1's obs slots fall back on themselves
        assert mask[0, q].nonzero().flatten().tolist() == [q]
    prior = layout.span(PRIOR_SLOT)
    assert not mask[0, prior][:, layout.span(OBS_SLOT, 1)].any() and mask[0, prior][:, layout.span(OBS_SLOT, 0)].all()
    # Row 1 lost nothing: its mask is the layout's rule unchanged.
    assert torch.equal(mask[1], prefix_attention_mask(layout, torch.ones(1, layout.length, dtype=torch.bool))[0])


def test_an_absent_camera_and_a_black_frame_are_the_same_lost_view_and_all_lost_stays_finite(caplog, monkeypatch):
    from helpers import fixed_noise

    from lerobot_evoscene.model import inputs

    monkeypatch.setattr(inputs, "_WARNED_ABSENT", set())  # warned once per process: another test may have
    p = policy(keypoints_per_view=2)
    p.eval()
    batch = make_batch(p.config, with_actions=False)
    noise = fixed_noise(p, 2)
    black = {**batch, "observation.images.head": torch.zeros_like(batch["observation.images.head"])}
    absent = {k: v for k, v in batch.items() if k != "observation.images.head"}
    outs = []
    for b in (batch, black, absent):
        p.reset()
        outs.append(p.predict_action_chunk(b, noise=noise))
    assert torch.equal(outs[1], outs[2]) and not torch.allclose(outs[0], outs[1])
    assert any("absent from the batch: read as lost views" in r.getMessage() for r in caplog.records)
    # Every view lost: the prefix is language and slots only, and nothing turns NaN.
    dark = {k: (torch.zeros_like(v) if k.startswith("observation.images.") else v) for k, v in batch.items()}
    p.reset()
    assert torch.isfinite(p.predict_action_chunk(dark, noise=noise)).all()
    prefix = p.model.encode_prefix([dark[k] for k in p.image_keys], dark["observation.language.tokens"],
                                   dark["observation.language.attention_mask"].bool(), p.model.first_chunk_prior(2))
    assert torch.isfinite(prefix.hidden).all() and (prefix.keypoints == 0).all()
