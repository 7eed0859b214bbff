"""What a prior at any executed count costs at inference: the scene-only second pass against dense offsets.

With `key_frame_sampling="sampled"` a chunk co-denoises its scene at `key_frame_offsets` only; when the next
observation comes after a count that is not one of them, the next call first denoises the previous chunk's
scene at that count in a scene-only pass over the previous prefix (lerobot_evoscene/model/key_frame_offsets.py).
The alternative, denoising the scene at every offset 1..chunk_size in the joint pass, pays on every call.
All variants are built in one process and timed interleaved; the ratios against the fixed-offset chunk count.

    .venv/bin/python benchmarks/off_grid_write_back.py --config policy_configs/ablation_full.json \
        --out benchmarks/results/off_grid_write_back_cpu.txt
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from chunk_latency import build_policy, chunk_seconds, make_obs, write_report  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="policy_configs/ablation_full.json")
    p.add_argument("--n-action-steps", type=int, default=4)
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    common = dict(n_action_steps=a.n_action_steps, key_frame_offsets=[], loss_hooks=[])
    fixed = build_policy(a.config, True, a.device, a.resolution, **common)
    cfg = fixed.config
    # Off the grid: a re-observation after twice the planned count (a slow inference, an async client).
    on_grid = cfg.key_frame_offsets[-1]
    off_grid = next(k for k in (2 * on_grid, *range(cfg.chunk_size, 0, -1)) if k <= cfg.chunk_size
                    and k not in cfg.key_frame_offsets)
    sampled = build_policy(a.config, True, a.device, a.resolution, key_frame_sampling="sampled", **common)
    dense = build_policy(a.config, True, a.device, a.resolution, **{
        **common, "num_key_frames": cfg.chunk_size, "key_frame_offsets": list(range(1, cfg.chunk_size + 1))})
    obs = make_obs(fixed, a.batch_size, a.device, a.resolution)
    runs = {
        "fixed offsets, count on the grid": (fixed, on_grid),
        "sampled, count on the grid (joint pass only)": (sampled, on_grid),
        "sampled, count off the grid (+ scene-only pass)": (sampled, off_grid),
        "dense offsets 1..chunk in the joint pass": (dense, on_grid),
    }
    for policy, _ in runs.values():  # warm-up, and a pending chunk for every timed call to settle
        for _ in range(3):
            chunk_seconds(policy, obs, a.device)
    times = {name: [] for name in runs}
    names = list(runs)
    for i in range(a.repeats):
        for name in names[i % len(names):] + names[: i % len(names)]:
            policy, executed = runs[name]
            times[name].append(chunk_seconds(policy, obs, a.device, executed_steps=executed))
    med = {name: statistics.median(t) * 1000 for name, t in times.items()}
    base = med[names[0]]
    lines = [
        f"command: {' '.join(sys.argv)}",
        f"device: {a.device} ({torch.cuda.get_device_name() if a.device.startswith('cuda') else 'CPU, ' + str(torch.get_num_threads()) + ' threads'})",
        f"torch {torch.__version__}; batch {a.batch_size}; {len(cfg.image_keys)} views at {a.resolution}px -> "
        f"{cfg.image_size}px; chunk {cfg.chunk_size}; key frames {cfg.key_frame_offsets}; "
        f"{cfg.num_inference_steps} Euler steps; counts: on the grid {on_grid}, off it {off_grid}",
        f"scene tokens per chunk: fixed/sampled {fixed.model.n_scene_tokens}, dense {dense.model.n_scene_tokens}",
        f"latency per chunk call, median of {a.repeats} (ms), ratio to the fixed-offset call:",
        *[f"  {name}: {m:.1f}  ({m / base:.3f})" for name, m in med.items()],
    ]
    write_report(lines, a.out)


if __name__ == "__main__":
    main()
