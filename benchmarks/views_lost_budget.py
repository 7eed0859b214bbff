"""The camera-failure recipe's training budget on this machine (issue 44: 45 minutes for a memory-task cell).
Run it alone on the machine. Its lerobot-train commands are the recipe's: the evidence runner's `views_lost_ceiling`
and `views_lost` rows (benchmarks/evidence.py, one home for the flags) over uncovered_reach's cue span of 6 calls,
at the steps of docs/notebook/views_lost.md's variants 7 and 8.

    python benchmarks/views_lost_budget.py --data <recording root> --out <dir> [--seed 0]
        # the complete run, timed stage by stage: <dir>/budget.json
    python benchmarks/views_lost_budget.py --data <recording root> --out <dir> --rate --ceiling <checkpoint>
        # short runs of the same two kinds of step: <dir>/step_rate.json, seconds per step and a projection
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from evidence import CAMERA_FAILURE_SPAN, CHUNK, CONFIGS, EXECUTED, ROWS, views_lost_unroll  # noqa: E402
from train_log import step_windows  # noqa: E402

from lerobot_evoscene.tools.lerobot_scripts import BIN  # noqa: E402
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

BUDGET_MIN = 45
CEILING_STEPS = 3600
UNROLL_STEPS = (400, 400)  # variant 7's stage, then variant 8's on top of it, each from a fresh optimizer
RATE_STEPS = {"ceiling": 400, "unroll": 100}


def common(data: Path, seed: int) -> list[str]:
    row = ROWS["views_lost_ceiling"]
    return [f"--config_path={CONFIGS / row.preset}", "--dataset.repo_id=local/uncovered_reach",
            f"--dataset.root={data}", "--batch_size=8", f"--seed={seed}", "--wandb.enable=false", "--log_freq=25",
            f"--policy.chunk_size={CHUNK}", f"--policy.n_action_steps={EXECUTED}"]


def unroll_args(deployed: bool) -> list[str]:
    """The unrolled stage; the one-step write-back is a deployment switch (training's unroll always writes back
    that estimate), set on the stage whose checkpoint is deployed."""
    return [a for a in views_lost_unroll(CAMERA_FAILURE_SPAN)
            if deployed or not a.startswith("--policy.memory.one_step_write_back")]


def stages(out: Path) -> list[tuple[str, int, list[str]]]:
    """The complete run: (name, steps, its own arguments), each unroll from the stage before."""
    last = lambda name: out / name / "checkpoints" / "last" / "pretrained_model"  # noqa: E731
    return [("ceiling", CEILING_STEPS, list(ROWS["views_lost_ceiling"].train_args)),
            ("unroll", UNROLL_STEPS[0], [f"--policy.path={last('ceiling')}", *unroll_args(deployed=False)]),
            ("unroll_more", UNROLL_STEPS[1], [f"--policy.path={last('unroll')}", *unroll_args(deployed=True)])]


def rate_stages(ceiling: Path) -> list[tuple[str, int, list[str]]]:
    return [("ceiling", RATE_STEPS["ceiling"], list(ROWS["views_lost_ceiling"].train_args)),
            ("unroll", RATE_STEPS["unroll"], [f"--policy.path={ceiling}", *unroll_args(deployed=False)])]


def train(name: str, steps: int, args: list[str], base: list[str], out: Path) -> dict:
    log = out / f"{name}.log"
    cmd = [str(BIN / "lerobot-train"), *base, f"--output_dir={out / name}", f"--steps={steps}", f"--save_freq={steps}",
           *args]
    # The machine's own OpenMP settings, as the committed runs had (the runners' SCRIPT_ENV sets a passive wait
    # policy; a short run under it here took 0.37 s per ceiling step against 0.29); offline, as every script here.
    t0 = time.perf_counter()
    with open(log, "w") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    wall = time.perf_counter() - t0
    updt_s, _, _ = step_windows(log.read_text(), name)
    print(f"{time.strftime('%H:%M:%S')} {name}: {steps} steps in {wall / 60:.1f} min", flush=True)
    return {"stage": name, "steps": steps, "wall_s": round(wall, 1), "args": " ".join(args),
            "updt_s": round(updt_s, 4)}


def machine() -> dict:
    import torch

    return {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="the uncovered_reach recording's root")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", action="store_true", help="short runs for step rates instead of the complete run")
    p.add_argument("--ceiling", type=Path, help="with --rate: a ceiling checkpoint the short unroll starts from")
    a = p.parse_args(argv)
    if a.rate and a.ceiling is None:
        p.error("--rate times an unrolled step from a trained ceiling: give its checkpoint with --ceiling")
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    base = common(a.data.resolve(), a.seed)
    done = [train(*stage, base, out) for stage in (rate_stages(a.ceiling.resolve()) if a.rate else stages(out))]
    if not a.rate:
        total = sum(s["wall_s"] for s in done)
        write_json(out / "budget.json", {"stages": done, "total_min": round(total / 60, 1), "budget_min": BUDGET_MIN,
                                         "within_budget": total <= BUDGET_MIN * 60, **machine()})
        print(f"total {total / 60:.1f} min against a budget of {BUDGET_MIN} min")
        return
    per_step = {s["stage"]: s["updt_s"] for s in done}
    startup = {s["stage"]: s["wall_s"] - s["steps"] * s["updt_s"] for s in done}
    projected = (CEILING_STEPS * per_step["ceiling"] + startup["ceiling"]
                 + sum(UNROLL_STEPS) * per_step["unroll"] + len(UNROLL_STEPS) * startup["unroll"])
    write_json(out / "step_rate.json", {
        "stages": done, "projected_min": round(projected / 60, 1), "budget_min": BUDGET_MIN,
        "how": "steps x the logged seconds per update + each stage's start-up (its wall time less its updates); "
               "a projection from short runs, not a complete run", **machine()})
    print(f"projected {projected / 60:.1f} min for {CEILING_STEPS} + {sum(UNROLL_STEPS)} steps "
          f"against a budget of {BUDGET_MIN} min")


if __name__ == "__main__":
    main()
