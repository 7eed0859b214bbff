"""What each policy costs on this machine: per-chunk latency at batch 1, training step time, parameters,
checkpoint sizes and peak memory, for EvoScene tiny, the same model with no scene prefix, and LeRobot's ACT and
Diffusion Policy sized as in benchmarks/evidence.py, and the camera-failure recipe (`evoscene_views_lost`: its
chunk is a deployed call with the recurrent prior and the one-step write-back, its training step one unroll of
6 calls, every later call blind).

    .venv/bin/python benchmarks/cost_table.py --out benchmarks/results/cost_table.json [--repeats 20]

Every row runs in its own subprocess (its peak RSS is its own: torch keeps no peak counter on CPU). Inside
it, one chunk is `reset()` then `select_action` (the call that computes a chunk, on every policy), and a
training step is forward + backward + AdamW step on a synthetic batch of 8 with the suite's shapes (three
96 px views, 10-D state, 4-D actions, 16-step chunks). Training-only heads are off in every row: their cost
is in results/supervision_step_time.txt. Rows are timed one after another, so read ratios as rough on a
shared machine; the JSON holds the command, threads and torch version.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from evidence import CAMERA_FAILURE_SPAN, CHUNK, EXECUTED, ROWS, views_lost_unroll  # noqa: E402

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

VIEWS = ("head", "wrist", "external")
RES, STATE, ACTION, BATCH = 96, 10, 4, 8
POLICY_ROWS = ("evoscene", "evoscene_no_prefix", "evoscene_views_lost", "act", "diffusion")


def features():
    inputs = {f"observation.images.{v}": PolicyFeature(FeatureType.VISUAL, (3, RES, RES)) for v in VIEWS}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (STATE,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION,))}


def overrides(args: tuple[str, ...]) -> dict:
    """`--policy.x=v` arguments of an evidence row -> config fields (JSON values where they parse); a dotted
    name (`--policy.memory.x=v`) goes into its group's dict."""
    out = {}
    for a in args:
        key, value = a.removeprefix("--policy.").split("=", 1)
        try:
            value = tuple(json.loads(value)) if value.startswith("[") else json.loads(value)
        except json.JSONDecodeError:
            value = None if value == "null" else value
        *groups, name = key.split(".")
        into = out
        for g in groups:
            into = into.setdefault(g, {})
        into[name] = value
    return out


def views_lost_recipe() -> dict:
    """The camera-failure recipe's deployed and unrolled stage as config fields: the evidence runner's views_lost
    row over its ceiling's flags, unrolling the camera-failure span, with the recurrent prior on."""
    fields = overrides((*ROWS["views_lost_ceiling"].train_args, *views_lost_unroll(CAMERA_FAILURE_SPAN)))
    fields["loss_hooks"] = list(fields["loss_hooks"])
    return {**fields, "prior_mode": "recurrent"}


def build(row: str, extra: dict | None = None):
    """The row's policy on the suite's features; `extra` overrides config fields of a peer row's arguments."""
    inputs, outputs = features()
    torch.manual_seed(0)
    if row.startswith("evoscene"):
        from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
        from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

        fields = json.loads((REPO / "policy_configs" / "evoscene_tiny.json").read_text())["policy"]
        fields = {k: v for k, v in fields.items() if k != "type"}
        fields.update(chunk_size=CHUNK, n_action_steps=EXECUTED, input_features=inputs, output_features=outputs)
        if row == "evoscene_no_prefix":
            fields.update(scene_prefix=False, scene_tokens=False, prior_mode="cold")
        if row == "evoscene_views_lost":
            for k, v in views_lost_recipe().items():
                fields[k] = {**fields.get(k, {}), **v} if isinstance(v, dict) else v
        return EvoScenePolicy(EvoSceneConfig.from_fields(**fields))
    if row == "act":
        from lerobot.policies.act.configuration_act import ACTConfig
        from lerobot.policies.act.modeling_act import ACTPolicy

        return ACTPolicy(ACTConfig(input_features=inputs, output_features=outputs,
                                   **{**overrides(ROWS["act"].train_args), **(extra or {})}))
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    return DiffusionPolicy(DiffusionConfig(input_features=inputs, output_features=outputs,
                                           **{**overrides(ROWS["diffusion"].train_args), **(extra or {})}))


def observation(policy, b: int) -> dict:
    g = torch.Generator().manual_seed(0)
    obs = {f"observation.images.{v}": torch.rand(b, 3, RES, RES, generator=g) for v in VIEWS}
    obs["observation.state"] = torch.randn(b, STATE, generator=g)
    if hasattr(policy.config, "tokenizer_max_length"):  # what EvoScene's processor adds (the task string)
        n = policy.config.tokenizer_max_length
        obs["observation.language.tokens"] = torch.randint(3, 200, (b, n), generator=g)
        obs["observation.language.attention_mask"] = torch.ones(b, n, dtype=torch.bool)
    return obs


def training_batch(policy) -> dict:
    cfg = policy.config
    if getattr(cfg, "train_prior_mode", None) == "bptt":
        return unrolled_batch(policy)
    batch = observation(policy, BATCH)
    steps = getattr(cfg, "n_obs_steps", 1)
    if hasattr(cfg, "horizon"):  # Diffusion Policy reads an observation history, even of one step
        batch = {k: (v[:, None].expand(-1, steps, *v.shape[1:]).contiguous() if k.startswith("observation.images")
                     or k == "observation.state" else v) for k, v in batch.items()}
    horizon = getattr(cfg, "horizon", None) or cfg.chunk_size
    batch["action"] = torch.randn(BATCH, horizon, ACTION)
    batch["action_is_pad"] = torch.zeros(BATCH, horizon, dtype=torch.bool)
    batch["index"] = torch.arange(BATCH)
    return batch


def unrolled_batch(policy) -> dict:
    """A BPTT sample as lerobot-train reads it: W frames P steps apart, (W-1)P + chunk_size actions, one episode
    per row whose calls all lie inside it."""
    cfg = policy.config
    w, p = cfg.memory.bptt_chunks, cfg.warm_prior_period
    batch = observation(policy, BATCH)
    g = torch.Generator().manual_seed(1)
    for k in [k for k in batch if k.startswith("observation.images")]:
        batch[k] = torch.rand(BATCH, w, 3, RES, RES, generator=g)
    batch["observation.state"] = torch.randn(BATCH, w, STATE, generator=g)
    batch["observation.state_is_pad"] = torch.zeros(BATCH, w, dtype=torch.bool)
    n = (w - 1) * p + cfg.chunk_size
    batch["action"] = torch.randn(BATCH, n, ACTION, generator=g)
    batch["action_is_pad"] = torch.zeros(BATCH, n, dtype=torch.bool)
    batch["index"] = torch.arange(BATCH) * 100
    batch["episode_index"] = torch.arange(BATCH)
    return batch


def training_step(policy, opt, batch) -> float:
    """Seconds of one forward + backward + optimizer step."""
    t = time.perf_counter()
    loss, _ = policy.forward(batch)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return time.perf_counter() - t


def folder_mib(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


def measure_row(row: str, repeats: int) -> dict:
    policy = build(row)
    params = sum(p.numel() for p in policy.parameters())
    with tempfile.TemporaryDirectory() as tmp:
        policy.train()
        policy.save_pretrained(Path(tmp) / "train")
        policy.eval()
        policy.save_pretrained(Path(tmp) / "deploy")  # EvoScene's export: eval mode, no training-only state
        sizes = {"train_ckpt_mib": folder_mib(Path(tmp) / "train"), "deploy_ckpt_mib": folder_mib(Path(tmp) / "deploy")}
    obs = observation(policy, 1)
    chunk = []
    with torch.inference_mode():
        for i in range(repeats + 2):
            policy.reset()
            t = time.perf_counter()
            policy.select_action(obs)
            if i >= 2:  # two warm-up chunks
                chunk.append(time.perf_counter() - t)
    rss_inference = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    batch = training_batch(policy)
    step = []
    for i in range(max(3, repeats // 4) + 1):
        t = training_step(policy, opt, batch)
        if i:
            step.append(t)
    return {"row": row, "params": params, **sizes, "chunk_ms_batch1": 1000 * statistics.median(chunk),
            "train_step_s_batch8": statistics.median(step), "peak_rss_mib_inference": rss_inference,
            "peak_rss_mib_training": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", default=",".join(POLICY_ROWS))
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--row", help=argparse.SUPPRESS)  # the subprocess of one row
    a = p.parse_args(argv)
    if a.row:
        print(json.dumps(measure_row(a.row, a.repeats)))
        return
    rows = []
    for row in a.rows.split(","):
        if row not in POLICY_ROWS:
            raise SystemExit(f"unknown row {row!r}; choose from {list(POLICY_ROWS)}")
        r = subprocess.run([sys.executable, __file__, "--row", row, "--repeats", str(a.repeats)], capture_output=True,
                           text=True)
        if r.returncode:
            raise SystemExit(f"row {row} failed:\n{r.stderr[-3000:]}")
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    base = next((r for r in rows if r["row"] == "evoscene"), None)
    for r in rows:
        if base:
            r["train_step_vs_evoscene"] = r["train_step_s_batch8"] / base["train_step_s_batch8"]
    result = {"command": " ".join(["benchmarks/cost_table.py", *(argv or sys.argv[1:])]),
              "torch": torch.__version__, "threads": torch.get_num_threads(), "peak_memory": "process RSS (CPU)",
              "rows": rows}
    print("| row | params | chunk, batch 1 | training step, batch 8 | x EvoScene | checkpoint train / deploy | "
          "peak RSS inference / training |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['row']} | {r['params'] / 1e6:.2f} M | {r['chunk_ms_batch1']:.0f} ms | "
              f"{r['train_step_s_batch8']:.2f} s | {r.get('train_step_vs_evoscene', 0):.2f} | "
              f"{r['train_ckpt_mib']:.1f} / {r['deploy_ckpt_mib']:.1f} MiB | "
              f"{r['peak_rss_mib_inference']:.0f} / {r['peak_rss_mib_training']:.0f} MiB |")
    if a.out:
        write_json(a.out, result)


if __name__ == "__main__":
    main()
