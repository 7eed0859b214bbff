"""Does the tiny preset's expert read what its cameras show? A synthetic probe, in-process, no simulator.

    python benchmarks/vision_probe.py --target position [--steps 1000] [--square 12] [--view head]
        [--seeds 0,1] [--variants preset,vlm_only]
    python benchmarks/vision_probe.py --target brightness

Variants are config overrides of the tiny preset (VARIANTS below; `preset` is evoscene_tiny.json as it is,
`vlm_only` the Qwen2.5-VL image path alone), each trained from scratch on every seed in one run. The chosen
view (`--view`, default head) shows either a bright square at a random place on grey (`position`: the action chunk is the
square's (x, y)) or a uniform grey level (`brightness`: the action is that level); the other views are
constant. Actions are scaled to unit variance. Every --eval-every steps it prints the one-step estimate of
the action at tau=1 (x_1 - v, an estimate of E[a | observation]) against the truth, with the true images and
with the images shuffled across the batch. A policy that reads the images scores lower with the true ones;
a blind policy at best predicts the mean, MSE 1.0, with both.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

REPO = Path(__file__).resolve().parents[1]
VIEWS = ("head", "wrist", "external")
RES, STATE_DIM, ACTION_DIM = 96, 10, 4


# Visual-path variants compared side by side: overrides of the tiny preset's policy fields.
VARIANTS = {
    "preset": {},
    "vlm_only": {"keypoints_per_view": 0, "random_shift_px": 0},
    "kp_prefix": {"keypoints_per_view": 16, "keypoint_route": "prefix"},
    "kp_state": {"keypoints_per_view": 16, "keypoint_route": "state"},
    "kp_both": {"keypoints_per_view": 16, "keypoint_route": "both"},
}


def make_policy(overrides: dict) -> EvoScenePolicy:
    preset = json.loads((REPO / "policy_configs" / "evoscene_tiny.json").read_text())["policy"]
    preset.pop("type")
    preset.update(overrides)
    features = {f"observation.images.{v}": PolicyFeature(FeatureType.VISUAL, (3, RES, RES)) for v in VIEWS}
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (STATE_DIM,))
    cfg = EvoSceneConfig.from_fields(**{**preset, "loss_hooks": [], "input_features": features,
                            "output_features": {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}})
    return EvoScenePolicy(cfg)


def make_batch(cfg: EvoSceneConfig, b: int, gen: torch.Generator, target: str, square: int,
               view: str = "head") -> dict:
    u = torch.rand(b, 2, generator=gen)
    if target == "brightness":
        head = u[:, :1, None, None].expand(b, 3, RES, RES).clone()
        u[:, 1] = u[:, 0]
    else:
        head = torch.full((b, 3, RES, RES), 0.5)
        for i, (x, y) in enumerate((u * (RES - square)).long().tolist()):
            head[i, :, y : y + square, x : x + square] = 1.0
    actions = torch.zeros(b, cfg.chunk_size, ACTION_DIM)
    actions[..., :2] = ((u - 0.5) / (1 / 12) ** 0.5)[:, None]  # U[0, 1] scaled to unit variance
    tokens = torch.zeros(b, cfg.tokenizer_max_length, dtype=torch.long)
    mask = torch.zeros(b, cfg.tokenizer_max_length, dtype=torch.bool)
    tokens[:, :3], mask[:, :3] = 5, True
    levels = {"head": 0.4, "wrist": 0.3, "external": 0.7}  # constant grey for the views that show nothing
    cams = {f"observation.images.{v}": torch.full((b, 3, RES, RES), levels[v]) for v in VIEWS}
    cams[f"observation.images.{view}"] = head
    return {**cams, "observation.state": torch.zeros(b, STATE_DIM), "observation.language.tokens": tokens,
            "observation.language.attention_mask": mask, "action": actions,
            "action_is_pad": torch.zeros(b, cfg.chunk_size, dtype=torch.bool)}


@torch.no_grad()
def one_step_mse(policy: EvoScenePolicy, batch: dict, shuffle: bool) -> float:
    """MSE of x_1 - v(x_1, tau=1) against the action's first two dims."""
    inp = policy._inputs(batch, training=True)
    b = inp.batch_size
    images = [im.roll(1, 0) for im in inp.images] if shuffle else inp.images
    prior = policy.model.scene_prefix.first_chunk_prior(b)
    prefix = policy.model.encode_prefix(images, inp.lang_tokens, inp.lang_mask, prior)
    gen = torch.Generator().manual_seed(3)
    noise = torch.randn(inp.actions.shape, generator=gen)
    scene = torch.randn(b, policy.model.num_scene_frames, policy.config.n_prior_slots, policy.model.hidden_size,
                        generator=gen)
    v_a, _ = policy.model.velocity(prefix, inp.state, scene, noise, torch.ones(b))
    return (((noise - v_a) - inp.actions)[..., :2] ** 2).mean().item()


def run(a, variant: str, seed: int) -> list[tuple[int, float, float]]:
    torch.manual_seed(seed)
    policy = make_policy(VARIANTS[variant])
    cfg = policy.config
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.optimizer_lr, betas=cfg.optimizer_betas,
                            weight_decay=cfg.optimizer_weight_decay)
    train_gen = torch.Generator().manual_seed(seed + 1)
    held_out = make_batch(cfg, 32, torch.Generator().manual_seed(seed + 99), a.target, a.square, a.view)
    print(f"--- variant={variant} seed={seed} ({VARIANTS[variant] or 'evoscene_tiny.json'})", flush=True)
    start, rows = time.time(), []
    for step in range(a.steps + 1):
        if step % a.eval_every == 0:
            policy.eval()
            true, shuffled = one_step_mse(policy, held_out, False), one_step_mse(policy, held_out, True)
            policy.train()
            rows.append((step, true, shuffled))
            print(f"step {step:5d}  true images {true:.3f}  shuffled images {shuffled:.3f}  "
                  f"({time.time() - start:.0f} s)", flush=True)
        if step == a.steps:
            break
        loss, _ = policy.forward(make_batch(cfg, a.batch_size, train_gen, a.target, a.square, a.view))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.optimizer_grad_clip_norm)
        opt.step()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", choices=("position", "brightness"), default="position")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument("--square", type=int, default=12, help="side of the square in pixels (position target)")
    p.add_argument("--view", choices=VIEWS, default="head", help="the view that shows the square or level")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", default="0", help="comma-separated seeds; each variant trains once per seed")
    p.add_argument("--variants", default="preset", help=f"comma-separated, from {list(VARIANTS)}")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    variants, seeds = a.variants.split(","), [int(x) for x in a.seeds.split(",")]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        p.error(f"unknown variant(s) {unknown}; choose from {list(VARIANTS)}")
    print(f"target={a.target} square={a.square} view={a.view} batch={a.batch_size} (tiny preset, no loss hooks); "
          "one-step MSE on 32 held-out scenes, a blind mean predictor scores 1.0")
    final = {}
    for variant in variants:
        for seed in seeds:
            final[variant, seed] = run(a, variant, seed)[-1]
    print(f"summary at step {a.steps} (true vs shuffled images, ratio):")
    for (variant, seed), (_, true, shuffled) in final.items():
        print(f"  {variant:10s} seed {seed}: {true:.3f} vs {shuffled:.3f}  ({true / shuffled:.2f})")


if __name__ == "__main__":
    main()
