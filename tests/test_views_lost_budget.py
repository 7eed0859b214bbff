"""The camera-failure recipe's budget script runs the recipe's own commands: the committed timed run
(benchmarks/results/views_lost/budget_cpu.json) is of the same lerobot-train flags the evidence runner's rows give."""

import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
import views_lost_budget  # noqa: E402

COMMITTED = REPO / "benchmarks" / "results" / "views_lost" / "budget_cpu.json"


def flags(args: str | list[str]) -> set[str]:
    """The flags but --policy.path, whose folder depends on where the run was made."""
    items = args.split() if isinstance(args, str) else args
    return {a for a in items if not a.startswith("--policy.path=")}


def test_the_complete_run_is_the_committed_one():
    committed = json.loads(COMMITTED.read_text())["stages"]
    ours = views_lost_budget.stages(Path("/out"))
    assert [(n, s) for n, s, _ in ours] == [(c["stage"], c["steps"]) for c in committed]
    # The old script put keypoint presence into its common flags; it is the ceiling's and the unroll's here.
    presence = {"--policy.scratch.keypoint_presence=true"}
    for (_, _, args), c in zip(ours, committed):
        assert flags(args) - presence == flags(c["args"]) - presence
    assert ours[1][2][0] == "--policy.path=/out/ceiling/checkpoints/last/pretrained_model"
    assert ours[2][2][0] == "--policy.path=/out/unroll/checkpoints/last/pretrained_model"


def test_only_the_deployed_stage_sets_the_one_step_write_back_and_a_rate_run_needs_a_ceiling(tmp_path):
    one_step = "--policy.memory.one_step_write_back=true"
    assert one_step not in views_lost_budget.unroll_args(deployed=False)
    assert one_step in views_lost_budget.unroll_args(deployed=True)
    assert "--policy.memory.bptt_chunks=6" in views_lost_budget.unroll_args(deployed=True)
    with pytest.raises(SystemExit):
        views_lost_budget.main(["--data", str(tmp_path), "--out", str(tmp_path / "o"), "--rate"])
