"""`accelerate launch --num_processes 2` of lerobot-train (CPU, gloo) with every training-only head on matches
one process at the same global batch."""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from lerobot_evoscene.data.precompute_teachers import precompute_teachers
from lerobot_evoscene.data.record_suite import record_suite
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

BIN = Path(sys.executable).parent
TINY = Path(__file__).parents[1] / "policy_configs" / "evoscene_tiny.json"
ARGS = ["--policy.image_size=56", "--policy.scratch.vlm_num_layers=2", "--policy.chunk_size=8", "--policy.n_action_steps=8",
        "--policy.num_inference_steps=2", '--policy.loss_hooks=["rep","pred","geo"]', "--steps=3", "--save_freq=3",
        "--log_freq=1", "--num_workers=0"]
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}

pytestmark = pytest.mark.slow


def run(cmd) -> str:
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, env=ENV)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-6000:])
    return out.stdout + out.stderr


def run_distributed(cmd, done_marker: Path, grace_s: float = 60.0) -> str:
    """Run the 2-process job; once its last checkpoint exists and the log says training ended, allow `grace_s`
    for the process group to exit, then end it: on a loaded 2-core box a gloo rank can hang in teardown after
    its peer has exited, with the results already written."""
    proc = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=ENV, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline, ended_at = time.time() + 900, None
    while proc.poll() is None and time.time() < deadline:
        if ended_at is None and done_marker.exists() and any("End of training" in ln for ln in list(lines)):
            ended_at = time.time()
        if ended_at is not None and time.time() - ended_at > grace_s:
            break
        time.sleep(1)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        assert ended_at is not None, "".join(lines)[-6000:]
    else:
        assert proc.returncode == 0, "".join(lines)[-6000:]
    reader.join(timeout=10)
    return "".join(lines)


def logged(log: str, key: str) -> dict[int, float]:
    return {int(s): float(v) for s, v in re.findall(rf"step:(\d+) .*? {key}:([0-9.]+)", log)}


def test_two_processes_match_one_at_the_same_global_batch(tmp_path):
    data = record_suite(tmp_path / "data", "local/mp", "reach", episodes=3, seed=0, resolution=64)
    precompute_teachers(data, "local/mp", image_size=56, progress=False)
    common = [f"--config_path={TINY}", "--dataset.repo_id=local/mp", f"--dataset.root={data}", *ARGS]
    one_log = run([BIN / "lerobot-train", *common, "--batch_size=4", f"--output_dir={tmp_path / 'one'}"])
    # accelerate's --cpu flag always starts one process; --multi_gpu goes through torchrun, and lerobot-train's
    # Accelerator(cpu=True) (policy.device=cpu) then joins the two processes over gloo.
    two_ckpt = tmp_path / "two" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors"
    two_log = run_distributed([BIN / "accelerate", "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1",
                               "--mixed_precision=no", "--dynamo_backend=no", BIN / "lerobot-train", *common,
                               "--batch_size=2", f"--output_dir={tmp_path / 'two'}"], two_ckpt)
    assert "Effective batch size: 2 x 2 = 4" in two_log
    for key in ("loss", "grdn", "act_fm", "rep", "pred", "geo"):
        a, b = logged(one_log, key), logged(two_log, key)
        assert set(a) == set(b) == {1, 2, 3}, (key, a, b)
        for step in a:
            assert abs(a[step] - b[step]) <= 2e-3 + 1e-3 * abs(a[step]), (key, step, a, b)
    one = EvoScenePolicy.from_pretrained(tmp_path / "one" / "checkpoints" / "last" / "pretrained_model")
    two = EvoScenePolicy.from_pretrained(tmp_path / "two" / "checkpoints" / "last" / "pretrained_model")
    assert set(two.loss_hooks) == {"rep", "pred", "geo"}
    diffs = []
    for (name, a), b in zip(one.state_dict().items(), two.state_dict().values()):
        diffs.append((name, (a - b).abs().max().item()))
    worst = max(diffs, key=lambda d: d[1])
    print("max param diff", worst)
    assert worst[1] < 2e-4, worst
    # The runs trained (weights moved away from the shared initialisation) and agree with each other.
    torch.manual_seed(1000)
    fresh = EvoScenePolicy(one.config)
    moved = max((a - f).abs().max().item() for a, f in zip(one.state_dict().values(), fresh.state_dict().values()))
    assert moved > 3e-4  # at least one optimizer step of lr 3e-4
