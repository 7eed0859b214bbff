"""Malformed batches get an EvoSceneInputError that names the key and the fix, never a crash in torch."""

import random

import pytest
import torch
from helpers import make_batch, tiny_config

from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config())


CAM = "observation.images.head"


def test_missing_cameras(policy):
    """One absent camera is a lost view (tests/test_lost_views.py); none of them is an error."""
    batch = make_batch(policy.config)
    del batch[CAM]
    assert torch.isfinite(policy.forward(batch)[0])
    for key in policy.config.image_keys:
        batch.pop(key, None)
    with pytest.raises(EvoSceneInputError, match="lacks `observation.images.head`.*No camera.*rename_map"):
        policy.forward(batch)


def test_extra_camera(policy):
    batch = make_batch(policy.config, with_actions=False)
    batch["observation.images.left_wrist"] = torch.rand(2, 3, 32, 32)
    with pytest.raises(EvoSceneInputError, match="left_wrist.*not configured"):
        policy.select_action(batch)


@pytest.mark.parametrize("bad", [
    torch.randint(0, 255, (2, 3, 32, 32), dtype=torch.uint8),  # dtype: raw frames, not preprocessed
    torch.rand(2, 32, 32, 3),  # HWC instead of CHW
    torch.rand(2, 32, 32),  # no channel axis
])
def test_wrong_image_shape_or_dtype(policy, bad):
    batch = make_batch(policy.config)
    batch[CAM] = bad
    with pytest.raises(EvoSceneInputError, match="observation.images.head"):
        policy.forward(batch)


@pytest.mark.parametrize("key", ["observation.state", "action"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_state_or_action_names_episode_and_frame(policy, key, value):
    batch = make_batch(policy.config)
    batch["episode_index"] = torch.tensor([3, 7])
    batch["index"] = torch.tensor([120, 455])
    batch[key] = batch[key].clone()
    batch[key][1, 0] = value
    with pytest.raises(EvoSceneInputError, match=r"row 1 \(episode 7, frame index 455\)"):
        policy.forward(batch)


def test_wrong_state_dim(policy):
    batch = make_batch(policy.config)
    batch["observation.state"] = torch.randn(2, 7)
    with pytest.raises(EvoSceneInputError, match=r"observation.state.*\(2, 10\)"):
        policy.forward(batch)


def test_missing_task_string_in_preprocessor(policy):
    pre, _ = make_evoscene_pre_post_processors(policy.config, None)
    raw = {k: torch.rand(3, 32, 32) for k in policy.config.image_keys}
    raw["observation.state"] = torch.randn(10)
    with pytest.raises(EvoSceneInputError, match="language instruction under the batch key 'task'"):
        pre(raw)


def corrupt(batch: dict, rng: random.Random) -> dict:
    """One random malformation of a valid batch."""
    batch = dict(batch)
    keys = [k for k in batch if k.startswith("observation.") or k == "action"]
    key = rng.choice(keys)
    kind = rng.choice(["drop", "nan", "shape", "dtype", "batch", "none", "list"])
    x = batch[key]
    if kind == "drop":
        del batch[key]
    elif kind == "nan" and x.is_floating_point():
        x = x.clone()
        x.view(-1)[rng.randrange(x.numel())] = float("nan")
        batch[key] = x
    elif kind == "shape":
        batch[key] = x.reshape(-1) if x.ndim > 1 else x[:, None, None]
    elif kind == "dtype":
        batch[key] = x.to(torch.float64 if not x.is_floating_point() else torch.int64)
    elif kind == "batch":
        batch[key] = torch.cat([x, x[:1]])
    elif kind == "none":
        batch[key] = None
    else:
        batch[key] = x.tolist()
    return batch


def test_fuzz_malformed_batches_always_raise_input_error(policy):
    rng = random.Random(0)
    base = make_batch(policy.config)
    raised = 0
    for _ in range(60):
        batch = corrupt(base, rng)
        try:
            policy.forward(batch)
        except EvoSceneInputError as e:
            assert "`" in str(e)  # the message names a key
            raised += 1
        # A malformation that keeps the batch valid (e.g. float64 tokens converted) may pass; nothing else
        # may escape: any other exception type fails the test.
    assert raised >= 40


def test_fuzz_malformed_raw_observations_through_the_preprocessor(policy):
    """Raw observations (as lerobot-eval hands them over) corrupted at random: the preprocessor or the policy
    raises EvoSceneInputError, never a torch broadcasting error."""
    pre, _ = make_evoscene_pre_post_processors(policy.config, {
        "observation.state": {"mean": torch.zeros(10), "std": torch.ones(10)},
        "action": {"mean": torch.zeros(4), "std": torch.ones(4)},
    })
    rng = random.Random(1)
    base = {k: v for k, v in make_batch(policy.config, with_actions=False).items()
            if not k.startswith("observation.language")}
    raised = 0
    for _ in range(40):
        raw = corrupt(base, rng)
        raw["task"] = ["reach the marker"] * 2
        try:
            policy.select_action(pre(raw))
            policy.reset()
        except EvoSceneInputError:
            raised += 1
            policy.reset()
    assert raised >= 25
    policy.reset()
    assert policy.select_action(pre({**base, "task": ["reach the marker"] * 2})).shape == (2, 4)


def test_unknown_teacher_or_loss_hook_names_the_choices():
    from lerobot_evoscene.teachers import TeacherError

    with pytest.raises(TeacherError, match="'pi3' is not a known teacher; choose one of"):
        EvoScenePolicy(tiny_config(teacher="pi3", loss_hooks=["rep"]))
    with pytest.raises(ValueError, match=r"Unknown loss hook\(s\) \['nope'\].*registered hooks"):
        EvoScenePolicy(tiny_config(loss_hooks=["nope"]))
