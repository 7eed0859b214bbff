"""Faults: resume equals an uninterrupted run, a killed run leaves a loadable checkpoint, both checkpoint
kinds evaluate."""

import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from lerobot_evoscene.data.record_suite import record_suite
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.tools.export import export_deployment

BIN = Path(sys.executable).parent
TINY = Path(__file__).parents[1] / "policy_configs" / "evoscene_tiny.json"
FAST = ["--policy.image_size=56", "--policy.scratch.vlm_num_layers=2", "--policy.chunk_size=8", "--policy.n_action_steps=8",
        "--policy.num_inference_steps=2", "--batch_size=2", "--log_freq=1"]
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}

pytestmark = pytest.mark.slow


def run(cmd, timeout=900):
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, env=ENV)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-6000:])
    return out.stdout + out.stderr


def losses(log: str) -> dict[int, float]:
    return {int(s): float(v) for s, v in re.findall(r"step:(\d+) .*?loss:([0-9.]+)", log)}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "push"
    record_suite(root, "local/push", "push", episodes=2, seed=3, resolution=64)
    return root


@pytest.fixture(scope="module")
def two_step_run(dataset, tmp_path_factory):
    """One 2-step run with a checkpoint at step 2, shared: the resume test continues it, the evaluation test
    reads its step-2 checkpoint."""
    out = tmp_path_factory.mktemp("run") / "part"
    run(train_cmd(dataset, out, 2, 2))
    return out


def train_cmd(dataset, out, steps, save_freq):
    return [BIN / "lerobot-train", f"--config_path={TINY}", "--dataset.repo_id=local/push", f"--dataset.root={dataset}",
            f"--output_dir={out}", f"--steps={steps}", f"--save_freq={save_freq}", *FAST]


def test_resume_continues_with_the_same_losses(dataset, two_step_run, tmp_path):
    full = losses(run(train_cmd(dataset, tmp_path / "full", 4, 2)))
    cfg = two_step_run / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
    resumed = losses(run([BIN / "lerobot-train", f"--config_path={cfg}", "--resume=true", "--steps=4"]))
    assert set(resumed) >= {3, 4}, resumed
    for step in (3, 4):
        assert abs(resumed[step] - full[step]) <= 2e-3, (step, resumed, full)


def test_a_training_checkpoint_without_its_noise_state_says_what_a_resume_loses(two_step_run, tmp_path, caplog):
    """What --resume loads: the step's pretrained_model beside its training_state."""
    step = tmp_path / "000002"
    shutil.copytree(two_step_run / "checkpoints" / "000002", step)
    (step / "pretrained_model" / "training_noise_state.safetensors").unlink()
    with caplog.at_level(logging.WARNING, logger="lerobot_evoscene.modeling_evoscene"):
        EvoScenePolicy.from_pretrained(step / "pretrained_model")
    assert any("training_noise_state.safetensors is missing" in r.getMessage() and "losses will not repeat"
               in r.getMessage() for r in caplog.records)


def test_killed_run_leaves_its_last_checkpoint_loadable(dataset, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([str(c) for c in train_cmd(dataset, out, 500, 2)], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    first = out / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors"
    deadline = time.time() + 600
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    time.sleep(3)  # kill somewhere in the middle of later steps or checkpoint writes
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    last = out / "checkpoints" / "last" / "pretrained_model"
    policy = EvoScenePolicy.from_pretrained(last)
    assert policy.config.chunk_size == 8
    assert all(torch.isfinite(p).all() for p in policy.parameters())


def test_training_and_deployment_checkpoints_both_evaluate(two_step_run, tmp_path):
    ckpt = two_step_run / "checkpoints" / "000002" / "pretrained_model"
    deploy = export_deployment(ckpt, tmp_path / "deploy")
    evals = {}
    for name, path in (("train", ckpt), ("deploy", deploy)):  # side by side, one core each
        out = tmp_path / f"eval_{name}"
        cmd = [BIN / "lerobot-eval", f"--policy.path={path}", "--env.type=evoscene_fetch", "--env.task=push",
               "--env.resolution=64", "--env.episode_length=10", "--eval.n_episodes=1", "--eval.batch_size=1",
               "--policy.device=cpu", f"--output_dir={out}"]
        evals[name] = (out, subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                             text=True, env={**ENV, "OMP_NUM_THREADS": "1"}))
    for name, (out, proc) in evals.items():
        log, _ = proc.communicate(timeout=900)
        assert proc.returncode == 0, (name, log[-6000:])
        assert (out / "eval_info.json").is_file()
