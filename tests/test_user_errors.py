"""What a careless user meets at the public entry points: a config error from lerobot-train shows the project's
message, a checkpoint whose config.json disagrees with its weights is refused, a damaged weights file is named,
and out-of-range images and executed counts are refused on every call."""

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import make_batch, tiny_config

from lerobot_evoscene.checkpoint_checks import METADATA_KEY
from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.modeling_evoscene import EvoSceneCheckpointError, EvoScenePolicy
from lerobot_evoscene.tools.export import export_deployment

BIN = Path(sys.executable).parent
TINY = Path(__file__).parents[1] / "policy_configs" / "evoscene_tiny.json"
GOLDEN = Path(__file__).parent / "golden"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny checkpoint without loss hooks (the tiny preset's default), saved for deployment."""
    torch.manual_seed(0)
    policy = EvoScenePolicy(tiny_config())
    policy.eval()
    path = tmp_path_factory.mktemp("ckpt") / "policy"
    policy.save_pretrained(path)
    return path


def edited(src: Path, dst: Path, **changes) -> Path:
    shutil.copytree(src, dst)
    cfg = json.loads((dst / "config.json").read_text())
    for name, value in changes.items():
        *groups, leaf = name.split(".")
        owner = cfg
        for g in groups:
            owner = owner[g]
        owner[leaf] = value
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


@pytest.mark.parametrize("changes,needle", [
    ({"chunk_size": 16, "n_action_steps": 16}, r"`chunk_size` is 16 but the weights were trained with 8"),
    ({"key_frame_offsets": [2, 5, 8]}, r"`key_frame_offsets` is \[2, 5, 8\] but the weights were trained with "
                                       r"\[3, 6, 8\]"),
    ({"image_size": 112}, r"`image_size` is 112 but the weights were trained with 56"),
    ({"expert_time_conditioning": "sinusoidal"}, r"`expert_time_conditioning` is 'sinusoidal'"),
])
def test_a_config_json_edited_after_training_is_refused_naming_both_values(checkpoint, tmp_path, changes, needle):
    with pytest.raises(EvoSceneCheckpointError, match=needle):
        EvoScenePolicy.from_pretrained(edited(checkpoint, tmp_path / "ckpt", **changes))


def test_the_trained_values_travel_in_the_weights_and_through_an_export(checkpoint, tmp_path):
    from safetensors import safe_open

    with safe_open(str(checkpoint / "model.safetensors"), framework="pt") as f:
        trained = json.loads(f.metadata()[METADATA_KEY])
    assert trained["chunk_size"] == 8 and trained["image_keys"] == tiny_config().image_keys
    deploy = export_deployment(checkpoint, tmp_path / "deploy")
    assert EvoScenePolicy.from_pretrained(deploy).config.chunk_size == 8
    with pytest.raises(EvoSceneCheckpointError, match="`chunk_size` is 16"):
        EvoScenePolicy.from_pretrained(edited(deploy, tmp_path / "deploy_edited", chunk_size=16, n_action_steps=16))


def test_an_old_checkpoint_without_the_record_loads_with_one_line(tmp_path, caplog):
    src = tmp_path / "old"
    shutil.copytree(GOLDEN / "pre_removal_checkpoint", src)
    with caplog.at_level(logging.INFO, logger="lerobot_evoscene.checkpoint_checks"):
        EvoScenePolicy.from_pretrained(src)
    lines = [r.getMessage() for r in caplog.records if "could not be checked" in r.getMessage()]
    assert len(lines) == 1 and "model.safetensors" in lines[0]


def test_a_truncated_weights_file_is_named_with_the_fix(checkpoint, tmp_path):
    dst = tmp_path / "cut"
    shutil.copytree(checkpoint, dst)
    weights = dst / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(EvoSceneCheckpointError, match=r"model.safetensors cannot be read .*damaged.*Copy it again"):
        EvoScenePolicy.from_pretrained(dst)


@pytest.fixture
def policy(checkpoint):
    p = EvoScenePolicy.from_pretrained(checkpoint)
    p.reset()
    return p


def test_a_float_image_outside_0_1_is_refused_with_the_range_seen(policy):
    batch = make_batch(policy.config, with_actions=False)
    batch["observation.images.head"] = batch["observation.images.head"] * 255.0
    with pytest.raises(EvoSceneInputError, match=r"`observation.images.head` must be a float image in \[0, 1\]; "
                                                 r"its values range over \[.*, 2[45]\d.*\] \(a 0..255 image"):
        policy.predict_action_chunk(batch)
    # A hair outside [0, 1] (interpolation overshoot) is accepted.
    batch["observation.images.head"] = (batch["observation.images.head"] / 255.0 * 1.005).clamp(max=1.005)
    assert policy.predict_action_chunk(batch).shape[1] == policy.config.chunk_size


@pytest.mark.parametrize("bad,error,needle", [
    (2.5, TypeError, r"executed_steps=2.5 \(float\) must be an int"),
    (True, TypeError, r"executed_steps=True \(bool\) must be an int"),
    (0, ValueError, r"executed_steps=0: .*between 1 and 8"),
    (999, ValueError, r"executed_steps=999: .*between 1 and 8"),
])
def test_executed_steps_are_checked_on_every_call_the_first_included(policy, bad, error, needle):
    batch = make_batch(policy.config, with_actions=False)
    with pytest.raises(error, match=needle):  # right after reset(): no chunk to settle yet
        policy.predict_action_chunk(batch, executed_steps=bad)
    policy.predict_action_chunk(batch)
    with pytest.raises(error, match=needle):  # and with a chunk pending
        policy.predict_action_chunk(batch, executed_steps=bad)
    assert policy.predict_action_chunk(batch, executed_steps=torch.tensor(3)).shape[1] == 8


@pytest.mark.slow
def test_lerobot_train_shows_the_projects_message_for_a_bad_policy_value(tmp_path):
    base = ["--dataset.repo_id=local/none", f"--dataset.root={tmp_path / 'none'}", f"--output_dir={tmp_path / 'o'}"]
    cases = {
        "`chunk_size` must be positive, got -1.": ["--policy.type=evoscene", "--policy.chunk_size=-1"],
        "`n_action_steps` (32) is larger than `chunk_size` (16)": [f"--config_path={TINY}", "--policy.n_action_steps=32"],
        "`memory.prior_carry`='sideways' is not supported; choose one of ['replace', 'gated']":
            ["--policy.type=evoscene", "--policy.memory.prior_carry=sideways"],
    }
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    procs = {msg: subprocess.Popen([str(BIN / "lerobot-train"), *args, *base], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env=env) for msg, args in cases.items()}
    for msg, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode != 0 and msg in err, (msg, err[-3000:])
