"""Per-chunk latency and peak memory with scene tokens on versus off (same backbone and settings).

One chunk = one VLM prefix pass + `num_inference_steps` Euler steps of the action expert. Both variants
are built in one process and timed interleaved (this machine is noisy, so the ratio is what counts);
peak memory is measured in a fresh subprocess per variant (CUDA: max_memory_allocated; CPU: peak RSS).

    .venv/bin/python benchmarks/chunk_latency.py --config policy_configs/evoscene_tiny.json \
        --out benchmarks/results/chunk_latency_tiny_cpu.txt
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

VIEWS = ("head", "wrist", "external")


def build_policy(config_path: str, scene_tokens: bool, device: str, resolution: int, **overrides):
    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    fields = json.loads(Path(config_path).read_text())["policy"]
    fields = {k: v for k, v in fields.items() if k != "type"}
    fields.update(device=device, scene_tokens=scene_tokens, prior_mode="recurrent" if scene_tokens else "cold")
    fields.update(overrides)
    fields["input_features"] = {
        **{f"observation.images.{v}": PolicyFeature(FeatureType.VISUAL, (3, resolution, resolution)) for v in VIEWS},
        "observation.state": PolicyFeature(FeatureType.STATE, (10,)),
    }
    fields["output_features"] = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    torch.manual_seed(0)
    return EvoScenePolicy(EvoSceneConfig.from_fields(**fields)).to(device).eval()


def make_obs(policy, b: int, device: str, resolution: int):
    cfg = policy.config
    obs = {k: torch.rand(b, 3, resolution, resolution, device=device) for k in cfg.image_keys}
    obs["observation.state"] = torch.randn(b, 10, device=device)
    obs["observation.language.tokens"] = torch.randint(3, 200, (b, cfg.tokenizer_max_length), device=device)
    obs["observation.language.attention_mask"] = torch.ones(b, cfg.tokenizer_max_length, dtype=torch.bool,
                                                            device=device)
    return obs


def sync(device):
    if device.startswith("cuda"):
        torch.cuda.synchronize()


@torch.inference_mode()
def chunk_seconds(policy, obs, device, **kwargs) -> float:
    sync(device)
    t = time.perf_counter()
    policy.predict_action_chunk(obs, **kwargs)
    sync(device)
    return time.perf_counter() - t


def memory_child(args) -> None:
    policy = build_policy(args.config, args.variant == "on", args.device, args.resolution)
    obs = make_obs(policy, args.batch_size, args.device, args.resolution)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if args.device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    for _ in range(3):
        chunk_seconds(policy, obs, args.device)
    peak = (torch.cuda.max_memory_allocated() / 2**20 if args.device.startswith("cuda")
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps({"peak_mib": peak, "rss_before_mib": base_rss / 1024}))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="policy_configs/evoscene_tiny.json")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--variant", choices=["on", "off"], help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.variant:
        return memory_child(args)

    policies = {v: build_policy(args.config, v == "on", args.device, args.resolution) for v in ("on", "off")}
    obs = make_obs(policies["on"], args.batch_size, args.device, args.resolution)
    for pol in policies.values():  # warm-up
        for _ in range(2):
            chunk_seconds(pol, obs, args.device)
    times = {"on": [], "off": []}
    for i in range(args.repeats):
        for v in (("on", "off") if i % 2 == 0 else ("off", "on")):
            times[v].append(chunk_seconds(policies[v], obs, args.device))
    mem = {}
    for v in ("on", "off"):
        cmd = [sys.executable, __file__, "--config", args.config, "--device", args.device, "--variant", v,
               "--batch-size", str(args.batch_size), "--resolution", str(args.resolution)]
        mem[v] = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
    med = {v: statistics.median(t) * 1000 for v, t in times.items()}
    cfg = policies["on"].config
    lines = [
        f"command: {' '.join(sys.argv)}",
        f"device: {args.device} ({torch.cuda.get_device_name() if args.device.startswith('cuda') else 'CPU, ' + str(torch.get_num_threads()) + ' threads'})",
        f"torch {torch.__version__}; batch {args.batch_size}; {len(cfg.image_keys)} views at {args.resolution}px -> "
        f"{cfg.image_size}px; chunk {cfg.chunk_size}; {cfg.num_inference_steps} Euler steps; "
        f"scene tokens on: {policies['on'].model.n_scene_tokens}",
        f"latency per chunk, median of {args.repeats} (ms): on {med['on']:.1f}  off {med['off']:.1f}  "
        f"ratio on/off {med['on'] / med['off']:.3f}",
        f"peak memory (MiB, {'CUDA allocated' if args.device.startswith('cuda') else 'process RSS'}): "
        f"on {mem['on']['peak_mib']:.1f}  off {mem['off']['peak_mib']:.1f}  ratio on/off "
        f"{mem['on']['peak_mib'] / mem['off']['peak_mib']:.3f}"
        + ("" if args.device.startswith("cuda") else
           f"; growth while sampling: on {mem['on']['peak_mib'] - mem['on']['rss_before_mib']:.1f}  "
           f"off {mem['off']['peak_mib'] - mem['off']['rss_before_mib']:.1f}"),
        "target: latency ratio <= 1.15",
    ]
    write_report(lines, args.out)


def write_report(lines: list[str], out: Path | None) -> None:
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)


if __name__ == "__main__":
    main()
