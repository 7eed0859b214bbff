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
FAST = ["--policy.image_size=56", "--policy.vlm_num_layers=2", "--policy.chunk_size=8", "--policy.n_action_steps=8",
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
