"""Files written before switches were removed, or before fields moved into option groups, still load: a
checkpoint's config.json and a train preset with the removed switches at their old defaults load (one log line);
a removed switch set to anything else is refused, naming the commit that last had it. A field written at the top
level (a file, or a flat --policy.<name>) is read into its group."""

import dataclasses
import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import draccus
from draccus.utils import DecodingError
import pytest
import torch
from helpers import fixed_noise, make_batch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from safetensors.torch import load_file

from lerobot_evoscene.configuration_evoscene import (GROUPS, MOVED_FIELDS, REMOVED_FIELDS, EvoSceneConfig,
                                                     EvoSceneConfigError, migrate_flat_cli_args)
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
    assert policy.config.memory.prior_carry == "gated" and policy.config.train_prior_mode == "bptt"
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


# --- option groups: fields that moved under scratch / memory / inference -------------------------------------

def test_the_config_offers_at_most_60_top_level_options():
    own = {f.name for f in dataclasses.fields(EvoSceneConfig) if f.init}
    base = {f.name for f in dataclasses.fields(PreTrainedConfig)}
    assert len(own - base) <= 60, len(own - base)
    # Every moved field has exactly one home, in its group, and no option of the same name is left on top.
    assert not set(MOVED_FIELDS) & own
    for name, group in MOVED_FIELDS.items():
        assert name in {f.name for f in dataclasses.fields(GROUPS[group])}


def test_an_old_flat_checkpoint_reads_its_keys_into_the_groups(tmp_path, caplog):
    old = json.loads((OLD / "config.json").read_text())
    assert {"prior_carry", "keypoints_per_view", "vlm_hidden_size"} <= set(old)
    with caplog.at_level(logging.INFO, logger="lerobot_evoscene.configuration_evoscene"):
        cfg = PreTrainedConfig.from_pretrained(edited_copy(tmp_path))
    moved = [r.getMessage() for r in caplog.records if "option groups" in r.getMessage()]
    assert len(moved) == 1, moved  # one line for the file, not one per key
    for name, group in MOVED_FIELDS.items():
        if name in old:
            assert getattr(getattr(cfg, group), name) == old[name], name
        assert getattr(cfg, name) is None  # nothing kept under the old name
    cfg.save_pretrained(tmp_path / "new")
    saved = json.loads((tmp_path / "new" / "config.json").read_text())
    assert not set(MOVED_FIELDS) & set(saved) and saved["memory"]["prior_carry"] == "gated"
    assert PreTrainedConfig.from_pretrained(tmp_path / "new") == cfg


def test_a_group_override_on_the_command_line_wins_over_an_old_file(tmp_path):
    src = edited_copy(tmp_path, scene_noise_scale=0.5, action_noise_scale=0.25)
    cfg = PreTrainedConfig.from_pretrained(src, cli_overrides=["--memory.scene_noise_scale=0.0"])
    assert cfg.memory.scene_noise_scale == 0.0 and cfg.inference.action_noise_scale == 0.25


def test_a_train_preset_written_flat_still_trains_the_same_policy(tmp_path):
    flat = json.loads(PRESET.read_text())
    for group in GROUPS:
        flat["policy"].update(flat["policy"].pop(group, {}))
    assert "keypoints_per_view" in flat["policy"]
    path = tmp_path / "flat.json"
    path.write_text(json.dumps(flat))
    args = ["--dataset.repo_id=local/x"]
    old = draccus.parse(TrainPipelineConfig, config_path=str(path), args=args).policy
    old.check()
    new = draccus.parse(TrainPipelineConfig, config_path=str(PRESET), args=args).policy
    assert old == new and new.scratch.keypoints_per_view == 16


def test_a_flat_policy_option_on_the_command_line_is_read_as_its_new_name(capsys):
    args = migrate_flat_cli_args(["--dataset.repo_id=local/x", "--policy.type=evoscene",
                                  "--policy.keypoints_per_view=4", "--policy.action_noise_scale", "0",
                                  "--policy.memory.bptt_chunks=4"])
    err = capsys.readouterr().err
    assert "--policy.keypoints_per_view is --policy.scratch.keypoints_per_view now" in err
    cfg = draccus.parse(TrainPipelineConfig, args=args)
    assert (cfg.policy.scratch.keypoints_per_view, cfg.policy.inference.action_noise_scale,
            cfg.policy.memory.bptt_chunks) == (4, 0.0, 4)
    # Another policy type keeps its own fields.
    act = ["--policy.type=act", "--policy.donor_view=head"]
    assert migrate_flat_cli_args(act) == act
    # A removed switch stops the command with the commit that last had it, not just "unrecognized arguments".
    with pytest.raises(SystemExit, match=r"--policy.carry_lr_scale is a removed switch \(last in commit 7c87dfe"):
        migrate_flat_cli_args(["--policy.type=evoscene", "--policy.carry_lr_scale=2.0"])


def test_lerobots_commands_see_the_rewritten_command_line():
    """LeRobot imports the plugin (lerobot_policy_evoscene) before it parses sys.argv."""
    code = ("import sys; sys.argv = ['lerobot-eval', '--policy.path=x', '--policy.replan_mismatch=0.5'];"
            "import lerobot_policy_evoscene; print(sys.argv[2])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "--policy.inference.replan_mismatch=0.5"
    assert "--policy.replan_mismatch is --policy.inference.replan_mismatch now" in out.stderr
