"""How small can LeRobot's ACT and Diffusion Policy get on the suite's inputs? Training step time of peer sizes
against EvoScene tiny's, interleaved in one process so the ratios survive a noisy machine.

    .venv/bin/python benchmarks/peer_sizing.py --rounds 8 --out benchmarks/results/peer_sizing_cpu.json

The evidence runner sizes its peers to cost at most about 2.5x EvoScene tiny per step. Each candidate is the
evidence runner's row (benchmarks/evidence.py ROWS) with a few size fields changed; everything else keeps
LeRobot's defaults. A training step is forward + backward + AdamW on cost_table.py's synthetic batch of 8
(three 96 px views, 16-step chunks). Each round times one step of every candidate in turn (after one warm-up
round); the ratio is the median over rounds of candidate / EvoScene in the same round.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cost_table  # noqa: E402  synthetic suite-shaped inputs and the rows' builders

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

# name -> (row, size overrides on top of the evidence row's arguments); {} is the evidence row itself.
CANDIDATES: dict[str, tuple[str, dict]] = {
    "act, dim 256, 2 encoder layers, 4 VAE layers": ("act", dict(dim_model=256, n_heads=8, dim_feedforward=1024,
                                                                 n_encoder_layers=2, n_vae_encoder_layers=4)),
    "act, dim 128, 1 encoder layer, 1 VAE layer (evidence row)": ("act", {}),
    "diffusion, down_dims 64/128/256, crop 84, 2 obs steps": ("diffusion", dict(down_dims=(64, 128, 256),
                                                                                n_obs_steps=2)),
    "diffusion, down_dims 32/64/128, crop 84, 2 obs steps": ("diffusion", dict(n_obs_steps=2)),
    "diffusion, down_dims 32/64/128, crop 64, 2 obs steps": ("diffusion", dict(crop_shape=(64, 64), n_obs_steps=2)),
    "diffusion, down_dims 32/64/128, crop 84, 1 obs step (evidence row)": ("diffusion", {}),
    "diffusion, down_dims 128/256/512, crop 84, 2 obs steps": ("diffusion", dict(down_dims=(128, 256, 512),
                                                                                 n_obs_steps=2)),
    "diffusion, down_dims 256/512/1024, crop 84, 2 obs steps": ("diffusion", dict(down_dims=(256, 512, 1024),
                                                                                  n_obs_steps=2)),
}


class Stepper:
    def __init__(self, policy):
        self.policy = policy.train()
        self.opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
        self.batch = cost_table.training_batch(policy)
        self.params = sum(p.numel() for p in policy.parameters())

    def step(self) -> float:
        return cost_table.training_step(self.policy, self.opt, self.batch)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--only", default="", help="time only the candidates whose name contains this (EvoScene always)")
    a = p.parse_args(argv)
    steppers = {"evoscene tiny (no heads)": Stepper(cost_table.build("evoscene"))}
    steppers.update({name: Stepper(cost_table.build(row, extra)) for name, (row, extra) in CANDIDATES.items()
                     if a.only in name})
    times = {name: [] for name in steppers}
    for r in range(a.rounds + 1):
        for name, s in steppers.items():
            t = s.step()
            if r:  # round 0 warms up
                times[name].append(t)
        print(f"round {r}/{a.rounds}", flush=True)
    base = times["evoscene tiny (no heads)"]
    rows = [{"candidate": name, "params": s.params, "step_s_median": round(statistics.median(times[name]), 3),
             "vs_evoscene_median": round(statistics.median(t / b for t, b in zip(times[name], base)), 2)}
            for name, s in steppers.items()]
    print("| candidate | parameters | training step, batch 8 | x EvoScene tiny |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['candidate']} | {r['params'] / 1e6:.1f} M | {r['step_s_median']:.2f} s | "
              f"{r['vs_evoscene_median']:.2f} |")
    if a.out:
        write_json(a.out, {"command": " ".join(["benchmarks/peer_sizing.py", *(argv or sys.argv[1:])]),
                           "torch": torch.__version__, "threads": torch.get_num_threads(), "rounds": a.rounds,
                           "rows": rows})


if __name__ == "__main__":
    main()
