"""`lerobot-eval` runs a random-init built-in policy on a suite task through the installed plugin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

LEROBOT_EVAL = Path(sys.executable).parent / "lerobot-eval"


@pytest.mark.slow
def test_lerobot_eval_act_on_suite_task_writes_metrics_and_videos(tmp_path):
    if not LEROBOT_EVAL.exists():
        pytest.fail(f"{LEROBOT_EVAL} not found: install LeRobot 0.6.1 into this interpreter's environment")
    out = tmp_path / "eval"
    cmd = [
        str(LEROBOT_EVAL),
        "--env.type=evoscene_fetch",  # found through the installed lerobot_policy_evoscene plugin
        "--env.task=stack",
        "--env.episode_length=8",
        "--env.resolution=64",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",  # two async (forkserver) workers
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.pretrained_backbone_weights=null",  # no torchvision download
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert info["per_task"][0]["task_group"] == "stack"
    videos = sorted((out / "videos" / "stack_0").glob("eval_episode_*.mp4"))
    assert len(videos) == 2 and all(v.stat().st_size > 0 for v in videos)


@pytest.mark.slow
def test_lerobot_eval_rejects_unknown_task_with_the_valid_names(tmp_path):
    cmd = [
        str(LEROBOT_EVAL), "--env.type=evoscene_fetch", "--env.task=fly", "--policy.type=act",
        "--policy.device=cpu", "--policy.pretrained_backbone_weights=null", f"--output_dir={tmp_path / 'e'}",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=300)
    assert r.returncode != 0
    assert "Unknown EvoScene task(s) ['fly']" in r.stdout + r.stderr and "cue_goal" in r.stdout + r.stderr
