"""The from-scratch visual path: keypoints, their mask rules, their routes, checkpoints with and without them."""

import json
import shutil
from pathlib import Path

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config
from safetensors.torch import load_file
from teacher_data import synthetic_cache

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.augmentation import random_shift, shift_offsets
from lerobot_evoscene.model.masks import IMAGE, LANGUAGE, OBS_SLOT, PRIOR_SLOT, prefix_allowed
from lerobot_evoscene.model.visual_keypoints import KeypointStem
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

GOLDEN = Path(__file__).parent / "golden"
K = 3


def kp_policy(route="both", seed=0, **overrides):
    torch.manual_seed(seed)
    return EvoScenePolicy(tiny_config(keypoints_per_view=K, keypoint_route=route, keypoint_channels=8, **overrides))


def prefix_of(policy, batch):
    inp = policy._inputs(batch, training=False)
    prior = policy.model.scene_prefix.first_chunk_prior(inp.batch_size)
    return policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)


def wired_stem(colour_in: tuple[float, float, float], presence: bool = False) -> KeypointStem:
    """A 32 px stem with one keypoint whose every channel is `colour_in` . RGB at each pixel (after GroupNorm
    and ReLU: the pixels that weigh most in stand out)."""
    stem = KeypointStem((3, 32, 32), 1, 8, presence=presence)
    with torch.no_grad():
        for m in stem.stem:
            if isinstance(m, torch.nn.Conv2d):
                m.weight.zero_(), m.bias.zero_()
        stem.stem[0].weight[:, :3, 1, 1] = torch.tensor(colour_in)
        for conv in (stem.stem[3], stem.stem[6]):
            conv.weight[:, :, 1, 1] = torch.eye(8)
        stem.spatial_softmax.nets.weight.fill_(10.0)
        stem.spatial_softmax.nets.bias.zero_()
    return stem


def test_spatial_softmax_finds_a_bright_square():
    """With a stem that passes brightness through, the expected (x, y) moves with the square."""
    img = torch.zeros(2, 3, 32, 32)
    img[0, :, 2:6, 2:6] = 1.0  # top left
    img[1, :, 26:30, 26:30] = 1.0  # bottom right
    with torch.no_grad():
        kp = wired_stem((1.0, 1.0, 1.0))(img)
    assert kp.shape == (2, 1, 2)
    assert (kp[0, 0] < -0.3).all() and (kp[1, 0] > 0.3).all(), kp


RED_NOT_BLUE = (1.0, 0.0, -1.0)  # a keypoint that fires on red pixels and not on blue ones


def test_presence_says_whether_the_feature_fired_wherever_it_is():
    """The third channel tells a red square from a blue one at the same place (the keypoint is where it is
    either way, or nowhere), and reads alike for red squares at two places; (x, y) is the presence-free stem's."""
    img = torch.zeros(3, 3, 32, 32)
    img[0, 0, 2:6, 2:6] = 1.0  # red, top left
    img[1, 0, 26:30, 26:30] = 1.0  # red, bottom right
    img[2, 2, 2:6, 2:6] = 1.0  # blue, top left
    with torch.no_grad():
        kp = wired_stem(RED_NOT_BLUE, presence=True)(img)
        xy = wired_stem(RED_NOT_BLUE, presence=False)(img)
    assert kp.shape == (3, 1, 3)
    torch.testing.assert_close(kp[..., :2], xy)
    red_a, red_b, blue = kp[:, 0, 2].tolist()
    assert abs(red_a - red_b) < 0.1 * (red_a - blue), (red_a, red_b, blue)


@pytest.mark.parametrize("route", ["prefix", "both"])
def test_keypoint_tokens_are_image_tokens_of_their_view(route):
    policy = kp_policy(route)
    batch = make_batch(policy.config, with_actions=False)
    prefix = prefix_of(policy, batch)
    layout = prefix.layout
    vlm_tokens = policy.model.backbone.tokens_per_image
    assert policy.model.tokens_per_image == vlm_tokens + K
    allowed = prefix_allowed(layout)
    for v in range(layout.num_views):
        img = layout.span(IMAGE, v)
        assert img.stop - img.start == vlm_tokens + K
        kp = list(range(img.stop - K, img.stop))  # appended after the view's merged patches
        for w in range(layout.num_views):
            obs = layout.span(OBS_SLOT, w)
            assert bool(allowed[obs][:, kp].all()) == (v == w)  # only this view's obs slots read them
            assert not allowed[obs][:, kp].any() or v == w
        assert not allowed[layout.span(PRIOR_SLOT)][:, kp].any()  # priors never see raw tokens
        scene_keys = list(range(layout.span(OBS_SLOT, 0).start, layout.length))
        assert not allowed[kp][:, scene_keys].any()  # keypoint tokens never see a scene slot
        assert allowed[kp][:, layout.span(LANGUAGE)].all()
    # The tokens carry the keypoints: another image of view 0 changes view 0's keypoint-token inputs only.
    other = dict(batch)
    key0 = policy.image_keys[0]
    other[key0] = torch.rand_like(batch[key0])
    kp_a = policy.model.keypoints(policy._inputs(batch, False).images)
    kp_b = policy.model.keypoints(policy._inputs(other, False).images)
    assert not torch.allclose(kp_a[:, 0], kp_b[:, 0]) and torch.allclose(kp_a[:, 1:], kp_b[:, 1:])


def test_g_depth_masks_the_keypoint_tokens_of_the_masked_view():
    torch.manual_seed(0)
    cfg = tiny_config(keypoints_per_view=K, keypoint_route="prefix", keypoint_channels=8, loss_hooks=["geo"],
                      aux_width=32, aux_num_heads=2)
    policy = EvoScenePolicy(cfg)
    for hook in policy.loss_hooks.values():
        hook.bind_teacher_cache(synthetic_cache(cfg))
    prefix = prefix_of(policy, make_batch(cfg, with_actions=False))
    g_depth = policy.loss_hooks["geo"].decoder
    image_hidden = prefix.image_hidden
    assert image_hidden.shape[2] == policy.model.tokens_per_image
    base = g_depth(image_hidden, prefix.s_obs, prefix.s_p)
    changed = image_hidden.clone()
    changed[:, 0, -K:] += 3.0 * torch.randn_like(changed[:, 0, -K:])  # view 0's keypoint tokens only
    out = g_depth(changed, prefix.s_obs, prefix.s_p)
    assert torch.allclose(out[:, 0], base[:, 0], atol=1e-6)  # view 0's prediction cannot read them
    assert not torch.allclose(out[:, 1], base[:, 1])  # other views' predictions do


def test_state_route_feeds_the_expert_state_token():
    policy = kp_policy("state")
    batch = make_batch(policy.config, with_actions=False)
    prefix = prefix_of(policy, batch)
    assert policy.model.tokens_per_image == policy.model.backbone.tokens_per_image  # no prefix tokens
    v = len(policy.image_keys)
    assert policy.model.state_in.in_features == policy.state_dim + v * K * 2
    inp = policy._inputs(batch, False)
    a, z = fixed_noise(policy, 2)
    tau = torch.full((2,), 0.5)
    with torch.no_grad():
        base, _ = policy.model.velocity(prefix, inp.state, z, a, tau)
        prefix.keypoints = prefix.keypoints + 0.5  # same prefix cache, other keypoints
        moved, _ = policy.model.velocity(prefix, inp.state, z, a, tau)
    assert not torch.allclose(base, moved)


@pytest.mark.parametrize("presence", [False, True])
def test_keypoint_policy_trains_and_its_checkpoint_reloads_and_acts_identically(tmp_path, presence):
    policy = kp_policy("both", random_shift_px=2, keypoint_presence=presence)
    features = 3 if presence else 2  # (x, y), and with presence how strongly the feature fired
    assert policy.model.state_in.in_features == policy.state_dim + len(policy.image_keys) * K * features
    assert policy.model.keypoints.token_proj.in_features == features
    loss, _ = policy.forward(make_batch(policy.config))
    loss.backward()
    stem_grad = policy.model.keypoints.stem.stem[0].weight.grad
    assert stem_grad is not None and stem_grad.abs().sum() > 0
    policy.eval()
    policy.save_pretrained(tmp_path / "ckpt")
    saved = json.loads((tmp_path / "ckpt" / "config.json").read_text())["scratch"]
    assert (saved["keypoints_per_view"], saved["keypoint_route"], saved["random_shift_px"],
            saved["keypoint_presence"]) == (K, "both", 2, presence)
    reloaded = EvoScenePolicy.from_pretrained(tmp_path / "ckpt")
    batch = make_batch(policy.config, with_actions=False)
    outs = []
    for p in (policy, reloaded):
        p.reset()
        outs.append(p.predict_action_chunk(batch, noise=fixed_noise(p, 2)))
    assert torch.equal(outs[0], outs[1])


def test_random_shift_moves_content_and_is_keyed_by_sample():
    img = torch.zeros(1, 3, 16, 16)
    img[0, :, 8, 8] = 1.0
    offsets = torch.tensor([[[4, 2]]])  # pad 2: dx = +2 px left shift of content, dy = 0
    (out,) = random_shift([img], 2, offsets)
    assert out[0, 0, 8, 6] == 1.0 and out.sum() == img.sum()
    normal = torch.randn(1000, 1, 2)
    o = shift_offsets(normal, 3)
    assert o.min() == 0 and o.max() == 6  # the whole range, nothing outside it
    # Training shifts come from the per-sample noise: the same batch and call give the same loss.
    losses = []
    for _ in range(2):
        policy = kp_policy("both", random_shift_px=3)
        policy.reseed_training_noise(7)
        losses.append(policy.forward(make_batch(policy.config))[0].item())
    assert losses[0] == losses[1]


def test_a_checkpoint_saved_before_the_visual_path_still_loads_and_acts_the_same(tmp_path):
    src = tmp_path / "old"
    shutil.copytree(GOLDEN / "pre_keypoints_checkpoint", src)
    policy = EvoScenePolicy.from_pretrained(src)
    assert policy.model.keypoints is None
    policy.reset()
    cfg = policy.config
    actions = policy.predict_action_chunk(make_batch(cfg, with_actions=False), noise=fixed_noise(policy, 2))
    expected = load_file(str(GOLDEN / "pre_keypoints_actions.safetensors"))["actions"]
    assert torch.allclose(actions, expected, atol=1e-5)


def test_paper_preset_builds_the_same_modules_and_keys_as_before():
    """The paper preset leaves the visual path off: its deployed state dict is the golden one, key by key."""
    from test_presets import paper_policy_on_meta

    policy = paper_policy_on_meta()
    keys = {k: list(v.shape) for k, v in policy.state_dict().items() if not k.startswith("loss_hooks.")}
    golden = json.loads((GOLDEN / "paper_preset_state_dict.json").read_text())
    assert sorted(keys) == sorted(golden)
    assert keys == golden


@pytest.mark.parametrize("field,value", [
    ("keypoints_per_view", -1), ("keypoint_route", "everywhere"), ("keypoint_channels", 0), ("random_shift_px", -2),
])
def test_bad_visual_path_values_name_the_field(field, value):
    with pytest.raises(EvoSceneConfigError, match=field):
        tiny_config(**{field: value})
