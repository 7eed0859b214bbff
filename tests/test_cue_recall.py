"""Cue recall: the scene-to-keypoints route is trained toward the keypoints a lit recording of the same episodes
shows; the targets come from real recordings that agree while the cue is in view and part once it is hidden."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers import make_batch, tiny_config
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.memory.cue_recall import CueRecallTargets, cue_recall_loss, default_targets_path

RECALL = dict(keypoints_per_view=2, keypoint_route="state", keypoint_presence=True, scene_to_keypoints=True)
FEATURES = (3, 2, 3)  # views, keypoints per view, (x, y, presence)


def write_targets(root, frames: int, seed: int = 0) -> CueRecallTargets:
    g = torch.Generator().manual_seed(seed)
    targets = CueRecallTargets(torch.arange(frames), torch.randn(frames, *FEATURES, generator=g),
                               {"camera_keys": '["observation.images.head", "observation.images.wrist", '
                                               '"observation.images.external"]'})
    targets.save(default_targets_path(root))
    return targets


def build(tmp_path, weight: float = 1.0, **kw) -> EvoScenePolicy:
    write_targets(tmp_path, 64)
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**RECALL, "cue_recall_weight": weight, **kw}),
                          dataset_meta=SimpleNamespace(root=tmp_path))


def test_targets_round_trip_and_are_read_by_global_index(tmp_path):
    written = write_targets(tmp_path, 10)
    read = CueRecallTargets.load(default_targets_path(tmp_path))
    torch.testing.assert_close(read.lookup(torch.tensor([7, 2])), written.keypoints[[7, 2]].flatten(1))
    with pytest.raises(EvoSceneConfigError, match=r"Frames \[12\] have no cue recall target"):
        read.lookup(torch.tensor([3, 12]))


def test_the_recall_trains_the_route_and_leaves_the_stem_alone(tmp_path):
    p = build(tmp_path).train()
    batch = make_batch(p.config)
    batch["index"] = torch.tensor([4, 9])
    inp = p._inputs(batch, True)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(2))
    recall = cue_recall_loss(p.model, prefix, p._cue_recall.lookup(batch["index"]))
    assert recall.shape == (2,) and bool((recall > 0).all())
    recall.sum().backward()
    assert p.model.scene_to_keypoints.proj.bias.grad.abs().sum() > 0
    assert all(q.grad is None or q.grad.abs().sum() == 0 for q in p.model.keypoints.stem.parameters())


def test_a_route_that_writes_the_lit_features_back_has_no_recall_loss(tmp_path):
    p = build(tmp_path).eval()
    batch = make_batch(p.config, b=1)
    inp = p._inputs(batch, False)
    with torch.no_grad():
        prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(1))
        target = p._cue_recall.lookup(torch.tensor([5]))
        p.model.scene_to_keypoints.proj.bias.copy_((target - prefix.keypoints.flatten(1))[0])
        assert cue_recall_loss(p.model, prefix, target).item() < 1e-10


def test_the_recall_joins_the_training_loss_at_its_weight(tmp_path):
    batch = make_batch(tiny_config(**RECALL))
    batch["index"] = torch.tensor([1, 30])
    losses = {}
    for weight in (0.0, 2.0):
        p = build(tmp_path, weight).train()
        p.reseed_training_noise(3)
        losses[weight] = p.forward(batch)
    (l0, _), (l2, logs) = losses[0.0], losses[2.0]
    assert "cue_recall" in logs and logs["cue_recall"] > 0
    torch.testing.assert_close(l2, l0 + 2.0 * logs["cue_recall"], rtol=1e-4, atol=1e-5)


def test_refusals(tmp_path):
    with pytest.raises(EvoSceneConfigError, match="scene_to_keypoints=false builds none"):
        tiny_config(cue_recall_weight=1.0)
    with pytest.raises(EvoSceneConfigError, match="must be >= 0"):
        tiny_config(**RECALL, cue_recall_weight=-1.0)
    with pytest.raises(EvoSceneConfigError, match="does not exist.*cue_recall_targets"):
        EvoScenePolicy(tiny_config(**RECALL, cue_recall_weight=1.0), dataset_meta=SimpleNamespace(root=tmp_path))
    write_targets(tmp_path, 8)
    with pytest.raises(EvoSceneConfigError, match=r"keypoints \(3, 2, 3\).*\(3, 4, 3\)"):
        EvoScenePolicy(tiny_config(**{**RECALL, "keypoints_per_view": 4}, cue_recall_weight=1.0),
                       dataset_meta=SimpleNamespace(root=tmp_path))


def test_a_reloaded_policy_needs_no_targets_and_training_without_them_is_refused(tmp_path):
    p = EvoScenePolicy(tiny_config(**RECALL, cue_recall_weight=1.0))  # as lerobot-eval builds it: no dataset
    assert p._cue_recall is None
    batch = make_batch(p.config)
    p.eval().reset()
    with torch.no_grad():
        assert p.select_action({k: v for k, v in batch.items() if k != ACTION and "is_pad" not in k}).shape[0] == 2
    batch["index"] = torch.tensor([0, 1])
    with pytest.raises(EvoSceneInputError, match="built without its metadata"):
        p.train().forward(batch)


# --- real recordings ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_lit_targets_agree_with_the_dark_recording_until_the_cue_is_hidden(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.memory.cue_recall_targets import write_cue_recall_targets
    from lerobot_evoscene.data.episode_events import read_episode_record
    from lerobot_evoscene.data.record_suite import record_suite
    from lerobot_evoscene.data.video import video_backend

    kw = dict(task="remember_side", episodes=1, seed=5, randomized=True, resolution=32, teacher=False)
    dark_root, lit_root = tmp_path / "dark", tmp_path / "lit"
    record_suite(dark_root, "local/rs", **kw)
    record_suite(lit_root, "local/rs", **kw, events="show:cue@cue")
    dark = LeRobotDataset("local/rs", root=dark_root, video_backend=video_backend())
    cams = list(dark.meta.camera_keys)
    cfg = tiny_config(**RECALL, input_features={
        **{c: PolicyFeature(FeatureType.VISUAL, (3, 32, 32)) for c in cams},
        OBS_STATE: PolicyFeature(FeatureType.STATE, tuple(dark.meta.features[OBS_STATE]["shape"]))},
        output_features={ACTION: PolicyFeature(FeatureType.ACTION, tuple(dark.meta.features[ACTION]["shape"]))})
    torch.manual_seed(0)
    EvoScenePolicy(cfg).save_pretrained(tmp_path / "ckpt")
    path = write_cue_recall_targets(tmp_path / "ckpt", lit_root, dark_root, "local/rs", progress=False)
    assert path == default_targets_path(dark_root)

    lit = CueRecallTargets.load(path)
    policy = EvoScenePolicy.from_pretrained(str(tmp_path / "ckpt")).eval()
    with torch.no_grad():
        frames = [dark[i] for i in range(len(dark))]
        own = policy.model.keypoints([torch.stack([f[c] for f in frames]) for c in policy.image_keys]).flatten(1)
    hide = read_episode_record(dark_root, 0)["facts"]["cue_steps"]
    gap = (lit.lookup(torch.arange(len(dark))) - own).abs().amax(dim=1)
    assert float(gap[:hide].max()) < 1e-4  # the same frames while the lamp is lit in both
    assert bool((gap[hide:] > 1e-3).all())  # the lamp in one and not the other

    record_suite(tmp_path / "other", "local/rs", **{**kw, "seed": 6}, events="show:cue@cue")
    with pytest.raises(EvoSceneConfigError, match="not the dark recording.*episode 0 records"):
        write_cue_recall_targets(tmp_path / "ckpt", tmp_path / "other", dark_root, "local/rs", progress=False)
