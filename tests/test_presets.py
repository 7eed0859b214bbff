"""The lerobot-train presets parse, and the paper preset's architecture fits together at full size."""

import json
from pathlib import Path

import draccus
import pytest
import torch
from helpers import tiny_config
from lerobot.configs.train import TrainPipelineConfig

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig, EvoSceneConfigError
from lerobot_evoscene.model.backbone import QWEN2_5_VL_3B_SIZES
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

PRESETS = sorted((Path(__file__).parents[1] / "policy_configs").glob("*.json"))


@pytest.mark.parametrize("path", PRESETS, ids=lambda p: p.name)
def test_preset_parses_as_a_train_config(path):
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])
    assert isinstance(cfg.policy, EvoSceneConfig)
    assert cfg.policy.push_to_hub is False


def test_tiny_and_paper_presets_exist():
    names = [p.name for p in PRESETS]
    assert any("tiny" in n for n in names) and "evoscene_paper.json" in names


def paper_policy_on_meta() -> EvoScenePolicy:
    """The paper preset at Qwen2.5-VL-3B's dimensions, random init on the meta device (no weights), no hooks."""
    fields = json.loads((PRESETS[0].parent / "evoscene_paper.json").read_text())["policy"]
    sizes = QWEN2_5_VL_3B_SIZES
    drop = ("type", "device", "pretrained_backbone_path", "dtype", "loss_hooks")
    keep = {k: v for k, v in fields.items() if k not in drop}
    cfg = tiny_config(**{**keep, **sizes})
    with torch.device("meta"):
        return EvoScenePolicy(cfg)


def test_paper_preset_matches_appendix_a_and_builds_at_full_size():
    fields = json.loads((PRESETS[0].parent / "evoscene_paper.json").read_text())["policy"]
    assert (fields["n_obs_slots"], fields["n_prior_slots"], fields["num_key_frames"], fields["chunk_size"]) == (8, 16, 3, 50)
    assert (fields["image_size"], fields["num_inference_steps"], fields["optimizer_lr"]) == (224, 10, 1e-4)
    assert (fields["lambda_geo"], fields["lambda_rep"], fields["lambda_pred"], fields["lambda_scene_fm"]) == (0.04, 0.10, 0.10, 0.01)
    # Checks head_dim / KV-head compatibility of the expert with the VLM without any weights.
    policy = paper_policy_on_meta()
    expert = policy.model.expert
    assert len(expert.layers) == 36 and expert.width == 768
    assert expert.config.head_dim == 128 and expert.config.num_key_value_heads == 2
    n_vlm = sum(p.numel() for p in policy.model.backbone.parameters())
    n_expert = sum(p.numel() for p in expert.parameters())
    assert 3.0e9 < n_vlm < 4.5e9 and 2e8 < n_expert < 6e8, (n_vlm, n_expert)


@pytest.mark.parametrize("field,value,needle", [
    ("n_action_steps", 99, "n_action_steps"),
    ("key_frame_offsets", [3, 2, 8], "key_frame_offsets"),
    ("key_frame_offsets", [2, 4, 20], "key_frame_offsets"),
    ("image_size", 100, "image_size"),
    ("backbone", "llava", "backbone"),
    ("prior_mode", "sometimes", "prior_mode"),
    ("n_obs_steps", 2, "n_obs_steps"),
])
def test_bad_config_values_name_the_field(field, value, needle):
    with pytest.raises(EvoSceneConfigError, match=needle):
        tiny_config(**{field: value})


# Appendix A (Table "Hyperparameters introduced by EvoScene-VLA") and Alg. 1, field by field. D = 2048 and
# V = 3 come from the backbone weights and the dataset, not from the preset.
APPENDIX_A = {
    "backbone": "qwen2_5_vl",
    "pretrained_backbone_path": "Qwen/Qwen2.5-VL-3B-Instruct",
    "dtype": "bfloat16",  # bf16 storage; the action expert runs in fp32 whatever this says
    "gradient_checkpointing": True,  # what fits one 80 GB card (benchmarks/results/paper_memory.json)
    "image_size": 224,
    "n_obs_slots": 8,
    "n_prior_slots": 16,
    "num_key_frames": 3,
    "chunk_size": 50,
    "n_action_steps": 50,  # re-observation period: one chunk (50 steps)
    "num_inference_steps": 10,
    "lambda_geo": 0.04,
    "lambda_rep": 0.10,
    "lambda_pred": 0.10,
    "lambda_scene_fm": 0.01,
    "optimizer_lr": 1e-4,
    "time_sampling": "uniform",
    "loss_hooks": ["rep", "pred", "geo"],  # Eq. total loss: L_geo, L_rep, L_pred all trained
    "train_prior_mode": "warm",  # Alg. 1's carried prior s̄_t (learned embedding only at an episode's first chunk)
    "pred_layer_norm": True,  # DESIGN.md: LN form of L_pred (Alg. 1 writes a raw L1; see README)
}


def test_paper_preset_is_the_papers_recipe_through_lerobots_parser():
    path = PRESETS[0].parent / "evoscene_paper.json"
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])
    policy = cfg.policy
    for field, value in APPENDIX_A.items():
        assert getattr(policy, field) == value, (field, getattr(policy, field), value)
    assert cfg.steps == 20_000  # 20k updates of the global batch 256 (examples/multi_gpu.sh's processes)
    opt = policy.get_optimizer_preset()
    assert type(opt).__name__ == "AdamWConfig" and opt.lr == 1e-4
    assert policy.get_scheduler_preset() is None  # constant learning rate
    # Template bank size 256 = (224 / 14)^2: 0 resolves to one template per depth patch.
    assert policy.template_bank_size in (0, 256) and (policy.image_size // 14) ** 2 == 256


def test_tiny_preset_says_what_it_trains():
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(PRESETS[0].parent / "evoscene_tiny.json"),
                        args=["--dataset.repo_id=local/x"])
    # No training-only heads and the cold prior unless asked (the demo adds the heads): README's Presets row.
    assert cfg.policy.loss_hooks == [] and cfg.policy.train_prior_mode == "cold"


def test_the_paper_preset_fits_the_memory_plan_and_multi_gpu_reaches_the_global_batch():
    """The per-process batch is one the plan says fits an 80 GB card with the preset's switches, and
    examples/multi_gpu.sh's defaults run that batch on as many processes as make the paper's 256."""
    import re

    root = PRESETS[0].parents[1]
    preset = json.loads((root / "policy_configs" / "evoscene_paper.json").read_text())
    fields = preset["policy"]
    plan = json.loads((root / "benchmarks" / "results" / "paper_memory.json").read_text())
    (row,) = [r for r in plan["rows"] if (r["dtype"], r["gradient_checkpointing"], r["train_prior_mode"]) ==
              (fields["dtype"], fields["gradient_checkpointing"], fields["train_prior_mode"])]
    assert 1 <= preset["batch_size"] <= row["largest_batch"], (preset["batch_size"], row)
    script = (root / "examples" / "multi_gpu.sh").read_text()
    defaults = dict(re.findall(r"\$\{(NUM_GPUS|PER_GPU_BATCH):-(\d+)\}", script))
    assert int(defaults["PER_GPU_BATCH"]) == preset["batch_size"]
    assert int(defaults["NUM_GPUS"]) * preset["batch_size"] == 256
    # The precision comes from the policy's dtype (lerobot-train's accelerator reads it), not from the launcher.
    assert "--mixed_precision" not in script
