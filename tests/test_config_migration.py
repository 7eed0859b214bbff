"""Files written before switches were removed still load: a checkpoint's config.json and a train preset with the
removed switches at their old defaults load (one log line); a removed switch set to anything else is refused,
naming the commit that last had it."""

import json
import logging
import shutil
from pathlib import Path

import draccus
from draccus.utils import DecodingError
import pytest
import torch
from helpers import fixed_noise, make_batch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from safetensors.torch import load_file

from lerobot_evoscene.configuration_evoscene import REMOVED_FIELDS, EvoSceneConfig, EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

GOLDEN = Path(__file__).parent / "golden"
OLD = GOLDEN / "pre_removal_checkpoint"  # saved at 7c87dfe: a gated carry trained by bptt, 100 config keys
PRESET = Path(__file__).parents[1] / "policy_configs" / "evoscene_tiny.json"


def edited_copy(tmp_path, **changes) -> Path:
    dst = tmp_path / "ckpt"
    shutil.copytree(OLD, dst)
    cfg = json.loads((dst / "config.json").read_text())
    cfg.update(changes)
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


def test_the_old_checkpoint_has_every_removed_switch_at_its_default():
    cfg = json.loads((OLD / "config.json").read_text())
    assert {k: cfg[k] for k in REMOVED_FIELDS} == {k: v[0] for k, v in REMOVED_FIELDS.items()}


def test_a_removed_switch_is_no_option():
    """Not a constructor argument, not on lerobot-train's command line, not kept when a file sets it."""
    with pytest.raises(TypeError):
        EvoSceneConfig(carry_lr_scale=1.0)
    with pytest.raises(SystemExit):
        draccus.parse(TrainPipelineConfig, args=["--dataset.repo_id=local/x", "--policy.type=evoscene",
                                                 "--policy.carry_lr_scale=1.0"])
    cfg = EvoSceneConfig()
    cfg.bptt_write_back = "one_step"
    assert cfg.bptt_write_back is None


def test_a_checkpoint_saved_before_the_removal_loads_and_acts_the_same(tmp_path, caplog):
    src = tmp_path / "old"
    shutil.copytree(OLD, src)
    with caplog.at_level(logging.INFO, logger="lerobot_evoscene.configuration_evoscene"):
        policy = EvoScenePolicy.from_pretrained(src)
    dropped = [r.getMessage() for r in caplog.records if "dropped the removed switch" in r.getMessage()]
    # One line per removed switch the file set away from null (write_back_steps' default was null).
    assert len(dropped) == 4 and any("carry_lr_scale" in m for m in dropped), dropped
    assert policy.config.prior_carry == "gated" and policy.config.train_prior_mode == "bptt"
    expected = load_file(str(GOLDEN / "pre_removal_actions.safetensors"))
    batch = make_batch(policy.config, with_actions=False)
    noise = fixed_noise(policy, 2)
    policy.reset()
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise), expected["first"])
    # The second chunk starts from the carried (gated) prior: the carry is unchanged too.
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise), expected["second"])
    # Saved again, the file is in the new layout and reloads without migration.
    policy.save_pretrained(tmp_path / "new")
    assert not set(REMOVED_FIELDS) & set(json.loads((tmp_path / "new" / "config.json").read_text()))


@pytest.mark.parametrize("key,value", [("carry_lr_scale", 10.0), ("bptt_decision_weight", 5.0),
                                       ("write_back_steps", 1), ("bptt_write_back", "euler"),
                                       ("bptt_write_back", "deployed"), ("prior_carry_init_keep", 0.9)])
def test_a_removed_switch_away_from_its_default_is_refused_naming_its_last_commit(tmp_path, key, value):
    src = edited_copy(tmp_path, **{key: value})
    for load in (EvoScenePolicy.from_pretrained, PreTrainedConfig.from_pretrained):
        with pytest.raises(EvoSceneConfigError, match=rf"`{key}`=.*last in commit 7c87dfe"):
            load(src)


def train_preset(tmp_path, **policy_changes) -> Path:
    preset = json.loads(PRESET.read_text())
    preset["policy"].update(policy_changes)
    path = tmp_path / "preset.json"
    path.write_text(json.dumps(preset))
    return path


def test_the_shipped_presets_load():
    for preset in sorted(PRESET.parent.glob("*.json")):
        cfg = draccus.parse(TrainPipelineConfig, config_path=str(preset), args=["--dataset.repo_id=local/x"])
        assert isinstance(cfg.policy, EvoSceneConfig), preset


def test_a_train_preset_with_removed_switches_at_their_defaults_loads(tmp_path):
    path = train_preset(tmp_path, bptt_write_back="one_step", carry_lr_scale=1.0, prior_carry_init_keep=0.5)
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])
    assert isinstance(cfg.policy, EvoSceneConfig) and cfg.policy.chunk_size == 16


def test_a_train_preset_with_a_removed_switch_set_is_refused(tmp_path):
    path = train_preset(tmp_path, bptt_write_back="euler")
    # draccus wraps it (the `policy` field is optional) and keeps the message: what lerobot-train prints.
    with pytest.raises((EvoSceneConfigError, DecodingError), match="bptt_write_back.*7c87dfe"):
        draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])


def test_the_policy_options_stay_on_the_command_line():
    """The migration must not hide EvoScene's fields from lerobot-train's parser."""
    cfg = draccus.parse(TrainPipelineConfig, args=["--dataset.repo_id=local/x", "--policy.type=evoscene",
                                                   "--policy.chunk_size=12", "--policy.n_action_steps=6",
                                                   "--policy.device=cpu", "--policy.push_to_hub=false"])
    assert isinstance(cfg.policy, EvoSceneConfig) and cfg.policy.chunk_size == 12


def test_a_checkpoint_override_on_the_command_line_still_applies_after_the_migration(tmp_path):
    cfg = PreTrainedConfig.from_pretrained(edited_copy(tmp_path), cli_overrides=["--prior_mode=cold"])
    assert cfg.prior_mode == "cold"


def test_other_policy_types_decode_as_before(tmp_path):
    preset = {"policy": {"type": "act", "device": "cpu", "push_to_hub": False, "chunk_size": 10,
                         "n_action_steps": 10}}
    path = tmp_path / "act.json"
    path.write_text(json.dumps(preset))
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])
    assert type(cfg.policy).__name__ == "ACTConfig" and cfg.policy.chunk_size == 10
