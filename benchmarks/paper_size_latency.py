"""Per-chunk latency of the paper's architecture (Qwen2.5-VL-3B sizes, random weights), scene prefix on vs off,
and what a write-back off the key-frame grid adds there (the sampled key frames' scene-only pass).

    .venv/bin/python benchmarks/paper_size_latency.py --out benchmarks/results/paper_size_latency_cpu.txt

Rows, each built alone (a float32 build holds about 17 GB), at batch 1, three views at the preset's 224 px:
  - scene prefix on, sampled key frames, count on the grid (`n_action_steps`: the joint pass only);
  - the same policy, count off the grid (joint pass + scene-only pass over the previous prefix);
  - no scene prefix (no prior or observation slots, no scene tokens): the LingBot-VLA row.
The sampled key frames' offset embedding adds no work to the joint pass, so the first row is also the fixed
preset's chunk. `--dtype float32` by default: the paper runs bfloat16 on GPUs, but a CPU without bf16 matrix
units runs bf16 matmuls far slower than float32 (the report prints both rates, measured), so float32 is the
figure that finishes here. `--tiny` swaps in the tiny preset to check the script in seconds.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from chunk_latency import build_policy, chunk_seconds, make_obs, write_report  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def matmul_gflops(dtype: torch.dtype, m: int = 256, k: int = 2048, n: int = 4096) -> float:
    a, w = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    a @ w
    t = time.perf_counter()
    for _ in range(3):
        a @ w
    return 2 * m * k * n * 3 / (time.perf_counter() - t) / 1e9


def build(preset: Path, tiny: bool, resolution: int, scene_tokens: bool, **overrides):
    from lerobot_evoscene.model.backbone import QWEN2_5_VL_3B_SIZES

    sizes = {"pretrained_backbone_path": None, **({} if tiny else QWEN2_5_VL_3B_SIZES)}
    return build_policy(str(preset), scene_tokens, "cpu", resolution, dtype="float32", loss_hooks=[], **sizes,
                        **overrides)


def timed(policy, obs, repeats: int, executed: int | None) -> list[float]:
    chunk_seconds(policy, obs, "cpu")  # warm-up, and a pending chunk for the first timed call to settle
    return [chunk_seconds(policy, obs, "cpu", executed_steps=executed) for _ in range(repeats)]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=REPO / "policy_configs" / "evoscene_paper.json")
    p.add_argument("--tiny", action="store_true", help="the tiny preset's sizes instead of Qwen2.5-VL-3B's")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--off-grid", type=int, default=0, help="executed count off the grid (0: half the chunk)")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    preset = REPO / "policy_configs" / "evoscene_tiny.json" if a.tiny else a.config
    resolution = json.loads(preset.read_text())["policy"]["image_size"]
    rates = {str(d).removeprefix("torch."): round(matmul_gflops(d), 1) for d in (torch.float32, torch.bfloat16)}
    print(f"matmul GFLOPS on this CPU: {rates}", flush=True)

    t0 = time.time()
    policy = build(preset, a.tiny, resolution, True, key_frame_sampling="sampled")
    cfg = policy.config
    params_on = sum(p.numel() for p in policy.parameters())
    off_grid = a.off_grid or next(k for k in range(cfg.chunk_size // 2, 0, -1) if k not in cfg.key_frame_offsets)
    obs = make_obs(policy, 1, "cpu", resolution)
    print(f"built the prefix-on policy ({params_on / 1e9:.2f} B parameters) in {time.time() - t0:.0f} s", flush=True)
    on_grid = timed(policy, obs, a.repeats, cfg.n_action_steps)
    print(f"  on the grid: {[round(x, 2) for x in on_grid]} s", flush=True)
    off = timed(policy, obs, a.repeats, off_grid)
    print(f"  off the grid ({off_grid} executed): {[round(x, 2) for x in off]} s", flush=True)
    scene_tokens = policy.model.n_scene_tokens
    del policy
    gc.collect()

    t0 = time.time()
    bare = build(preset, a.tiny, resolution, False, scene_prefix=False, train_prior_mode="cold")
    params_off = sum(p.numel() for p in bare.parameters())
    print(f"built the no-prefix policy ({params_off / 1e9:.2f} B parameters) in {time.time() - t0:.0f} s", flush=True)
    no_prefix = timed(bare, obs, a.repeats, None)
    print(f"  no scene prefix: {[round(x, 2) for x in no_prefix]} s", flush=True)

    med = {"on": statistics.median(on_grid), "off_grid": statistics.median(off), "none": statistics.median(no_prefix)}
    lines = [
        f"command: benchmarks/paper_size_latency.py {' '.join(argv if argv is not None else sys.argv[1:])}",
        f"device: CPU, {torch.get_num_threads()} threads; torch {torch.__version__}; float32 weights and compute; "
        f"matmul GFLOPS float32 {rates['float32']}, bfloat16 {rates['bfloat16']}",
        f"sizes: {'tiny preset' if a.tiny else 'Qwen2.5-VL-3B (random weights)'}, {cfg.chunk_size}-step chunk, "
        f"{cfg.num_inference_steps} Euler steps, {len(cfg.image_keys)} views at {resolution} px, batch 1; "
        f"parameters: prefix on {params_on / 1e9:.3f} B, off {params_off / 1e9:.3f} B; scene tokens {scene_tokens}",
        f"per-chunk latency, median of {a.repeats} after one warm-up (s):",
        f"  scene prefix on, count on the grid ({cfg.n_action_steps}): {med['on']:.2f}  (1.000)",
        f"  scene prefix on, count off the grid ({off_grid}, + scene-only pass): {med['off_grid']:.2f}  "
        f"({med['off_grid'] / med['on']:.3f})",
        f"  no scene prefix: {med['none']:.2f}  ({med['none'] / med['on']:.3f}); prefix on / off "
        f"{med['on'] / med['none']:.3f}",
        f"peak RSS of the process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.1f} GiB",
    ]
    write_report(lines, a.out)


if __name__ == "__main__":
    main()
