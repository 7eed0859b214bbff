"""The paper preset on one GPU, checked in one run that writes one JSON (`benchmarks/gpu_check.sh` runs it).

    bash benchmarks/gpu_check.sh                                   # on a GPU: benchmarks/results/gpu_check_<card>.json
    bash benchmarks/gpu_check.sh --reduced --device cpu --out F    # the same code, 2 layers, on CPU (a slow test)

Sections, each timed; an out-of-memory error is recorded in its section and the run goes on:
  - `latency`: per-chunk latency at batch 1 of the paper architecture (Qwen2.5-VL-3B sizes, random weights, the
    VLM in bf16 as deployed), scene prefix on and off, alternating in one run;
  - `compile`: the prefix-on policy's `predict_action_chunk` under `torch.compile`, compile time and latency
    beside the eager latency;
  - `inference_memory`: `torch.cuda.max_memory_allocated` over those chunks (the process's peak RSS on CPU);
  - `train_step`: one warm-up and one measured training step of the preset itself (its per-process batch,
    precision, gradient checkpointing and warm prior), peak memory and step time.
Targets (the JSON's `targets`): at most 120 ms per chunk and 10 GB at inference, and the training step within
`benchmarks/paper_memory.py`'s 70 GiB budget. `--reduced` runs every section at the tiny test sizes (the preset's
recipe and switches, 2 VLM layers 64 wide, 56 px views), batch 2 and 2 repeats, so that a typo shows on CPU in
a minute, not on a GPU's first run.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import statistics
import sys
import time
import traceback
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from chunk_latency import make_obs  # noqa: E402
from paper_memory import PRESET, optimizer, paper_config, training_batch, training_step  # noqa: E402

TARGETS = {"chunk_ms": 120.0, "inference_gb": 10.0, "train_step_gib": 70.0}
# --reduced: the preset's recipe and switches at the tiny test sizes, so every line runs on CPU in about a minute.
REDUCED = dict(scratch=dict(vlm_hidden_size=64, vlm_num_layers=2, vlm_num_heads=4, vlm_num_kv_heads=2,
                            vlm_intermediate_size=128, vision_depth=1, vision_hidden_size=32, vision_num_heads=2,
                            vision_intermediate_size=64),
               image_size=56, expert_width=32, expert_intermediate_size=0, aux_width=0, chunk_size=8,
               n_action_steps=8, num_inference_steps=2)


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def reset_peak(device: str) -> None:
    gc.collect()
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def peak_gib(device: str) -> float:
    if device.startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**30
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB


def build(device: str, size: dict, **overrides):
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    cfg = paper_config(**size, **overrides)
    cfg.device = device
    torch.manual_seed(0)
    with torch.device(device):  # random init on the card: no 4 B-parameter copy through host memory
        policy = EvoScenePolicy(cfg)
    return policy.to(device)


def observation(policy, device: str) -> dict:
    return make_obs(policy, 1, device, policy.config.image_size)


@torch.inference_mode()
def chunk_seconds(policy, obs, device: str, predict=None) -> float:
    predict = predict or policy.predict_action_chunk
    sync(device)
    t = time.perf_counter()
    predict(obs)
    sync(device)
    return time.perf_counter() - t


def section(name: str, out: dict, device: str, fn) -> None:
    """Run one section into out[name]; out-of-memory is a result, anything else still stops the run."""
    t = time.time()
    try:
        out[name] = fn()
    except torch.OutOfMemoryError as e:
        out[name] = {"out_of_memory": True, "message": str(e).splitlines()[0]}
    out[name]["seconds"] = round(time.time() - t, 1)
    print(f"{name}: {json.dumps(out[name])}", flush=True)
    reset_peak(device)


def latency_and_memory(device: str, size: dict, repeats: int, out: dict) -> None:
    policies = {}

    def latency():
        policies["on"] = build(device, size, dtype="bfloat16", loss_hooks=[])
        policies["off"] = build(device, size, dtype="bfloat16", loss_hooks=[], scene_prefix=False, scene_tokens=False,
                                prior_mode="cold", train_prior_mode="cold")
        obs = observation(policies["on"], device)
        for p in policies.values():
            p.eval()
            chunk_seconds(p, obs, device)
        times = {"on": [], "off": []}
        for i in range(repeats):
            for v in (("on", "off") if i % 2 == 0 else ("off", "on")):
                times[v].append(chunk_seconds(policies[v], obs, device))
        med = {v: statistics.median(t) * 1000 for v, t in times.items()}
        return {"chunk_ms_prefix_on": round(med["on"], 1), "chunk_ms_prefix_off": round(med["off"], 1),
                "ratio_on_off": round(med["on"] / med["off"], 3), "repeats": repeats,
                "parameters_b": round(sum(p.numel() for p in policies["on"].parameters()) / 1e9, 3)}

    section("latency", out, device, latency)
    policies.pop("off", None)

    def inference_memory():
        policy = policies.get("on") or build(device, size, dtype="bfloat16", loss_hooks=[])
        obs = observation(policy, device)
        reset_peak(device)
        for _ in range(3):
            chunk_seconds(policy, obs, device)
        return {"peak_gib": round(peak_gib(device), 2), "measure": "cuda max_memory_allocated"
                if device.startswith("cuda") else "process peak RSS (includes the interpreter)"}

    section("inference_memory", out, device, inference_memory)

    def compiled():
        policy = policies.get("on") or build(device, size, dtype="bfloat16", loss_hooks=[])
        obs = observation(policy, device)
        eager = [chunk_seconds(policy, obs, device) for _ in range(repeats)]
        predict = torch.compile(policy.predict_action_chunk)
        t = time.perf_counter()
        chunk_seconds(policy, obs, device, predict)
        compile_s = time.perf_counter() - t
        timed = []
        for _ in range(repeats):
            timed.append(chunk_seconds(policy, obs, device, predict))
        return {"compile_s": round(compile_s, 1), "chunk_ms_compiled": round(statistics.median(timed) * 1000, 1),
                "chunk_ms_eager": round(statistics.median(eager) * 1000, 1)}

    section("compile", out, device, compiled)
    policies.clear()


def train_step(device: str, size: dict, batch_size: int | None, out: dict) -> None:
    preset = json.loads(PRESET.read_text())
    b = batch_size or preset["batch_size"]

    def step():
        from lerobot_evoscene.teachers import TeacherCache

        policy = build(device, size).train()
        cache = TeacherCache.random(policy.config, frames=64, episode_length=32)
        for hook in policy.loss_hooks.values():
            hook.bind_teacher_cache(cache)
        opt, clip = optimizer(policy)
        batch = {k: v.to(device) for k, v in training_batch(policy.config, b).items()}
        seconds = []
        for _ in range(2):  # the first step makes the optimizer states
            sync(device)
            t = time.perf_counter()
            loss = training_step(policy, batch, opt, clip)
            sync(device)
            seconds.append(time.perf_counter() - t)
        cfg = policy.config
        return {"batch": b, "dtype": cfg.dtype, "gradient_checkpointing": cfg.gradient_checkpointing,
                "train_prior_mode": cfg.train_prior_mode, "loss": round(loss.item(), 4),
                "step_s": round(seconds[-1], 2), "peak_gib": round(peak_gib(device), 2)}

    section("train_step", out, device, step)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--reduced", action="store_true", help="tiny sizes, batch 2, 2 repeats (a check of the script)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=None, help="training batch (default: the preset's)")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("no CUDA device here; run with --device cpu --reduced to check the script on CPU")
    size = REDUCED if a.reduced else {}
    repeats, batch = (2, 2) if a.reduced else (a.repeats, a.batch_size)
    card = torch.cuda.get_device_name() if a.device.startswith("cuda") else "CPU"
    out: dict = {"command": "bash benchmarks/gpu_check.sh " + " ".join(argv if argv is not None else sys.argv[1:]),
                 "card": card, "torch": torch.__version__, "reduced": a.reduced, "targets": TARGETS}
    t = time.time()
    latency_and_memory(a.device, size, repeats, out)
    train_step(a.device, size, batch, out)
    out["seconds"] = round(time.time() - t, 1)
    path = a.out or (Path(__file__).resolve().parent / "results" /
                     f"gpu_check_{card.lower().replace(' ', '_')}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    try:
        main()
    except Exception:
        traceback.print_exc()
        sys.exit(1)
