"""What a lit checkpoint's states hold of the cue, read off a dark recording and its lit counterfactual.

    python benchmarks/cue_recall_floor.py --checkpoint CKPT --lit-root LIT --root DATA --episodes 40 \
        --out benchmarks/results/memory/cue_recall/floor.json

For the first N episodes of both recordings (the same episodes, checked as cue recall's targets are) it runs the
checkpoint on every frame from its first-chunk prior and compares, phase by phase (cue lit, delay, decision and
after), the lit frame's states with the dark one's:
  - keypoints: cue recall's loss with the route at zero (mean squared lit - dark gap), and its floor for a
    route that writes one constant per phase (knowing nothing of the cue) or one per phase and cue: what a
    carried scene that keeps the colour can at best bring the loss down to;
  - s_p, the corrected scene: the same mean squared gap, beside s_p's own variance.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

PHASES = ("cue lit", "delay", "decision and after")


def _phase(facts: dict, frame: int) -> int:
    return 0 if frame < facts["cue_steps"] else (1 if frame < facts["decision_step"] else 2)


def _constant_floor(gap: torch.Tensor, groups: torch.Tensor) -> float:
    """Mean squared error left when each group's gap is replaced by that group's mean."""
    left = sum(float(((gap[groups == g] - gap[groups == g].mean(0)) ** 2).sum()) for g in groups.unique())
    return left / gap.numel()


def measure(checkpoint: str, lit_root: str, root: str, episodes: int, repo_id: str = "local/dataset") -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.memory.cue_recall_targets import check_same_episodes, recording_columns
    from lerobot_evoscene.data.episode_events import read_episode_record
    from lerobot_evoscene.data.video import video_backend
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    chosen = list(range(episodes))
    dark = LeRobotDataset(repo_id, root=root, video_backend=video_backend(), episodes=chosen)
    lit = LeRobotDataset(repo_id, root=lit_root, video_backend=video_backend(), episodes=chosen)
    check_same_episodes(recording_columns(dark), recording_columns(lit), root, lit_root)
    policy = EvoScenePolicy.from_pretrained(checkpoint).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=checkpoint)

    def states(dataset):
        kp, s_p, phase, cue = [], [], [], []
        with torch.no_grad():
            for raw in torch.utils.data.DataLoader(dataset, batch_size=64, shuffle=False):
                facts = [read_episode_record(dataset.root, int(e))["facts"] for e in raw["episode_index"]]
                phase += [_phase(f, int(i)) for f, i in zip(facts, raw["frame_index"], strict=True)]
                cue += [f["cue"] for f in facts]
                inp = policy._inputs(pre(raw), training=False)
                prefix = policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask,
                                                    policy.model.first_chunk_prior(inp.batch_size))
                kp.append(prefix.keypoints.flatten(1))
                s_p.append(prefix.s_p.flatten(1))
        return torch.cat(kp), torch.cat(s_p), torch.tensor(phase), cue

    kp_dark, sp_dark, phase, cue = states(dark)
    kp_lit, sp_lit, _, _ = states(lit)
    cue_id = torch.tensor([sorted(set(cue)).index(c) for c in cue])
    kp_gap, sp_gap = kp_lit - kp_dark, sp_lit - sp_dark
    rows = {}
    for p, name in enumerate(PHASES):
        m = phase == p
        if not bool(m.any()):
            continue
        rows[name] = {
            "frames": int(m.sum()),
            "keypoint_recall_route_zero": round(float((kp_gap[m] ** 2).mean()), 5),
            "keypoint_recall_floor_cue_blind": round(_constant_floor(kp_gap[m], torch.zeros(int(m.sum()))), 5),
            "keypoint_recall_floor_per_cue": round(_constant_floor(kp_gap[m], cue_id[m]), 5),
            "scene_gap_mse": round(float((sp_gap[m] ** 2).mean()), 6),
            "scene_variance": round(float(sp_dark[m].var()), 4),
        }
    return {"checkpoint": checkpoint, "lit_root": lit_root, "root": root, "episodes": episodes,
            "frames": len(phase), "phases": rows}


def main(argv: list[str] | None = None) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from lerobot_evoscene.tools.result_file import write_json

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--lit-root", required=True)
    p.add_argument("--root", required=True)
    p.add_argument("--repo-id", default="local/dataset")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    result = measure(a.checkpoint, a.lit_root, a.root, a.episodes, a.repo_id)
    for name, row in result["phases"].items():
        print(f"{name:>20}: {row}")
    if a.out:
        write_json(Path(a.out), result)


if __name__ == "__main__":
    main()
