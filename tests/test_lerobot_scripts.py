"""EvoScene through LeRobot's own lerobot-train and lerobot-eval, on a tiny recorded suite dataset."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_evoscene.data.record_suite import record_suite

BIN = Path(sys.executable).parent
ROOT = Path(__file__).parents[1]
TINY = ROOT / "policy_configs" / "evoscene_tiny.json"
FAST = ["--policy.image_size=56", "--policy.scratch.vlm_num_layers=2", "--policy.chunk_size=8", "--policy.n_action_steps=8",
        "--policy.num_inference_steps=2"]

pytestmark = pytest.mark.slow


def run(cmd, timeout=900):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-6000:])
    return out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "pick_place"
    record_suite(root, "local/pick_place", "pick_place", episodes=2, seed=0, resolution=64)
    return root


@pytest.fixture(scope="module")
def checkpoint(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    run([BIN / "lerobot-train", f"--config_path={TINY}", "--dataset.repo_id=local/pick_place",
         f"--dataset.root={dataset}", f"--output_dir={out}", "--steps=3", "--batch_size=2", "--save_freq=3",
         "--log_freq=1", *FAST])
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "policy_preprocessor.json").is_file()
    return ckpt


def test_lerobot_train_writes_a_checkpoint(checkpoint):
    cfg = json.loads((checkpoint / "config.json").read_text())
    assert cfg["type"] == "evoscene" and cfg["chunk_size"] == 8
    assert (checkpoint.parent / "training_state" / "training_step.json").is_file()


def test_lerobot_eval_runs_the_checkpoint_on_a_suite_task(checkpoint, tmp_path):
    out = tmp_path / "eval"
    run([BIN / "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=evoscene_fetch", "--env.task=pick_place",
         "--env.resolution=64", "--env.episode_length=20", "--eval.n_episodes=1", "--eval.batch_size=1",
         "--policy.device=cpu", f"--output_dir={out}"])
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert list((out / "videos").rglob("*.mp4"))


def test_scene_sensitivity_tool_reports_policy_blind_and_expert_spread(checkpoint, tmp_path):
    out = tmp_path / "sens.json"
    r = run([sys.executable, "-m", "lerobot_evoscene.tools.scene_sensitivity", f"--checkpoint={checkpoint}",
             "--task=reach", "--randomized", "--scenes=4", "--actions=3", "--resolution=64", f"--out={out}"])
    assert "cosine with expert" in r.stdout
    res = json.loads(out.read_text())
    assert res["scenes"] == 4 and res["expert_spread"] > 0.05  # Rand markers lie in every direction
    for k in ("policy_spread", "policy_cosine", "blind_spread", "blind_cosine"):
        assert -1.0 <= res[k] <= 10.0, (k, res[k])


PAPER = ROOT / "policy_configs" / "evoscene_paper.json"
# The paper preset's recipe (hooks, weights, warm prior, horizon, bf16 storage, gradient checkpointing) at tiny
# sizes: only sizes and devices change.
PAPER_AT_TINY_SIZES = [
    "--policy.pretrained_backbone_path=null", "--policy.device=cpu",
    "--policy.image_size=56", "--policy.scratch.vlm_hidden_size=64", "--policy.scratch.vlm_num_layers=2",
    "--policy.scratch.vlm_num_heads=4", "--policy.scratch.vlm_num_kv_heads=2", "--policy.scratch.vlm_intermediate_size=128",
    "--policy.scratch.vision_depth=1", "--policy.scratch.vision_hidden_size=32", "--policy.scratch.vision_num_heads=2",
    "--policy.scratch.vision_intermediate_size=64", "--policy.expert_width=32", "--policy.expert_intermediate_size=0",
    "--policy.aux_width=0", "--policy.chunk_size=8", "--policy.n_action_steps=8",
    "--policy.num_inference_steps=2", "--policy.tokenizer_max_length=32", "--num_workers=0",
]


def test_paper_recipe_trains_every_loss_through_lerobot_train(dataset, tmp_path):
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_evoscene.data.precompute_teachers import precompute_teachers

    cfg = draccus.parse(TrainPipelineConfig, config_path=str(PAPER),
                        args=["--dataset.repo_id=local/pick_place", f"--dataset.root={dataset}", *PAPER_AT_TINY_SIZES])
    p = cfg.policy
    assert p.loss_hooks == ["rep", "pred", "geo"] and p.train_prior_mode == "warm"
    assert p.dtype == "bfloat16" and p.gradient_checkpointing  # the preset's own switches, not overridden
    precompute_teachers(dataset, "local/pick_place", teacher=p.teacher, image_size=p.image_size,
                        template_bank_size=p.template_bank_size, scene_decoder_tokens=p.scene_decoder_tokens,
                        output=tmp_path / "teacher.safetensors")
    out = tmp_path / "run"
    log = run([BIN / "lerobot-train", f"--config_path={PAPER}", "--dataset.repo_id=local/pick_place",
               f"--dataset.root={dataset}", f"--output_dir={out}", "--steps=4", "--batch_size=2", "--save_freq=4",
               "--log_freq=1", f"--policy.teacher_cache={tmp_path / 'teacher.safetensors'}", *PAPER_AT_TINY_SIZES])
    text = log.stdout + log.stderr
    step_lines = [line for line in text.splitlines() if " step:" in line]
    assert len(step_lines) >= 4, text[-3000:]
    for term in ("act_fm:", "scene_fm:", "rep:", "pred:", "geo:"):
        assert all(term in line for line in step_lines), (term, step_lines[-1])
