"""Prefix and suffix masks, checked rule by rule over random layouts."""

import random

import pytest
import torch

from lerobot_evoscene.model.masks import (
    IMAGE,
    LANGUAGE,
    OBS_SLOT,
    PRIOR_SLOT,
    PrefixLayout,
    expert_attention_mask,
    prefix_allowed,
    prefix_attention_mask,
    suffix_allowed,
)


def random_layouts(n=25, seed=0):
    rng = random.Random(seed)
    for _ in range(n):
        v = rng.randint(1, 4)
        yield PrefixLayout.build([rng.randint(1, 5) for _ in range(v)], rng.randint(1, 6), rng.randint(1, 4),
                                 rng.randint(1, 5))


@pytest.mark.parametrize("layout", list(random_layouts()))
def test_prefix_rules(layout):
    allowed = prefix_allowed(layout)
    kinds, views = layout.token_kinds_and_views()
    for q in range(layout.length):
        for k in range(layout.length):
            kq, kk, vq, vk = kinds[q], kinds[k], views[q], views[k]
            if kq in (IMAGE, LANGUAGE):
                expected = kk in (IMAGE, LANGUAGE)  # pretrained pathway never sees a scene slot
            elif kq == OBS_SLOT:
                expected = kk in (IMAGE, OBS_SLOT) and vq == vk  # own view's images, own group
            else:
                expected = kk in (OBS_SLOT, PRIOR_SLOT)  # all obs slots and the priors, no raw tokens
            assert bool(allowed[q, k]) == expected, (kq, vq, kk, vk)
    # Nothing but prior slots sees the prior slots.
    prior = layout.span(PRIOR_SLOT)
    seers = allowed[:, prior].any(dim=1).nonzero().flatten().tolist()
    assert set(seers) == set(range(prior.start, prior.stop))


def test_padding_keys_hidden_and_rows_never_empty():
    layout = PrefixLayout.build([3, 2], 5, 2, 3)
    valid = torch.ones(2, layout.length, dtype=torch.bool)
    lang = layout.span(LANGUAGE)
    valid[0, lang.start + 2 : lang.stop] = False
    m = prefix_attention_mask(layout, valid)
    padded = list(range(lang.start + 2, lang.stop))
    for q in range(layout.length):
        for k in padded:
            assert bool(m[0, q, k]) == (q == k)
    assert m[1, :, lang].any()  # row 1 has no padding
    assert m.any(dim=-1).all()


@pytest.mark.parametrize("n_state,n_scene,n_action", [(1, 6, 4), (1, 1, 1), (2, 3, 5)])
def test_suffix_block_causal(n_state, n_scene, n_action):
    s = suffix_allowed(n_state, n_scene, n_action)
    block = [0] * n_state + [1] * n_scene + [2] * n_action
    for q, bq in enumerate(block):
        for k, bk in enumerate(block):
            assert bool(s[q, k]) == (bk <= bq)
    valid = torch.tensor([[True, True, False, True]])
    full = expert_attention_mask(valid, n_state, n_scene, n_action)
    assert full.shape == (1, len(block), 4 + len(block))
    assert torch.equal(full[0, :, :4], valid.expand(len(block), -1))  # every suffix token sees the valid prefix
