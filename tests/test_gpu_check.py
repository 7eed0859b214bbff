"""benchmarks/gpu_check.sh: the prepared GPU check runs end to end on CPU in its reduced mode and writes every
section; an out-of-memory error becomes a recorded result, any other error still stops the run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from subprocess_limits import FRESH_PYTHON_TIMEOUT_S

ROOT = Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import gpu_check  # noqa: E402


def test_out_of_memory_is_recorded_in_its_section_and_the_run_goes_on():
    out = {}

    def too_big():
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 80.00 GiB\nmore lines")

    gpu_check.section("train_step", out, "cpu", too_big)
    assert out["train_step"]["out_of_memory"] is True
    assert out["train_step"]["message"] == "CUDA out of memory. Tried to allocate 80.00 GiB"
    assert "seconds" in out["train_step"]

    def typo():
        raise NameError("a typo is not a result")

    with pytest.raises(NameError):
        gpu_check.section("latency", out, "cpu", typo)


def test_the_cuda_check_refuses_a_machine_without_cuda_and_says_how_to_check_the_script():
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(SystemExit):
        gpu_check.main(["--device", "cuda"])


@pytest.mark.slow
def test_the_reduced_check_runs_every_section_on_cpu(tmp_path):
    out = tmp_path / "gpu_check.json"
    run = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--reduced", "--device", "cpu",
                          "--out", str(out)], capture_output=True, text=True, timeout=FRESH_PYTHON_TIMEOUT_S)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["reduced"] is True and result["card"] == "CPU"
    assert set(gpu_check.TARGETS) == set(result["targets"])
    for name in ("latency", "inference_memory", "compile", "train_step"):
        assert "out_of_memory" not in result[name], (name, result[name])
    lat = result["latency"]
    assert lat["chunk_ms_prefix_on"] > 0 and lat["chunk_ms_prefix_off"] > 0 and lat["parameters_b"] > 0
    assert result["compile"]["compile_s"] > 0 and result["compile"]["chunk_ms_compiled"] > 0
    assert result["inference_memory"]["peak_gib"] > 0
    step = result["train_step"]
    preset = json.loads((ROOT / "policy_configs" / "evoscene_paper.json").read_text())["policy"]
    # The training step is the preset's own: its precision, checkpointing and prior, at the reduced batch.
    assert (step["dtype"], step["gradient_checkpointing"], step["train_prior_mode"]) == (
        preset["dtype"], preset.get("gradient_checkpointing", False), preset["train_prior_mode"])
    assert step["batch"] == 2 and math.isfinite(step["loss"]) and step["peak_gib"] > 0
