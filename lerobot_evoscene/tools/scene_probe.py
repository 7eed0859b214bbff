"""Scene depth read from the scene alone: a linear probe fitted on frozen s_p to each view's teacher depth.

    python -m lerobot_evoscene.tools.scene_probe --checkpoint CKPT --dataset-root DIR --repo-id local/reach \
        [--held-out 0.2] [--grid 12] [--donor-view head] [--out result.json] [--figure probe.png]

The paper decodes geometry from s_p through a frozen 3D head (App. F/G). g_depth (the `geo` hook) also reads
the other views' image tokens, so its decode overstates what the scene representation holds; this probe sees
s_p and nothing else. It is fitted (ridge regression, its strength chosen on a validation split of the training
episodes) on training episodes and scored on held-out episodes, at every re-observation frame (every
`n_action_steps` frames from each episode's start), for:
- `recurrent`: the checkpoint's s_p with the prior carried along the episode's recorded frames, each chunk's
  written-back key frame becoming the next chunk's prior (the deployed path, on the expert's frames);
- `cold`: the same checkpoint's s_p with the learned first-chunk prior at every frame;
- `random_init`: the same probe on a random-init model of the same config (recurrent carry);
- `mean_depth`: the training frames' mean log-depth per pixel, no features at all.
`--donor-view V` adds the paper's donor-prior test on s_p (`donor_view_test`): camera V's frame replaced by
another episode's, the carried probe's error on V's true depth from the own against the other episode's prior.
Depth targets are the teacher's per-view depth (the recorder's teacher data), average-pooled in log space to a
`grid` x `grid` map per view.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402  (after the rendering backend is set)

RIDGE_STRENGTHS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)  # per training sample, on standardized features
DELTA1 = 1.25  # the depth literature's threshold: a pixel is right when max(d/d*, d*/d) < 1.25


def log_depth_grid(depth: torch.Tensor, grid: int) -> torch.Tensor:
    """(N, R, R) metres -> (N, grid², ) mean log-depth per cell (log space, so near and far cells weigh alike)."""
    x = torch.log(depth.float().clamp_min(1e-3))[:, None]
    return torch.nn.functional.adaptive_avg_pool2d(x, grid).flatten(1)


def depth_errors(pred_log: np.ndarray, true_log: np.ndarray, views: list[str]) -> dict:
    """Per view and mean: AbsRel, RMSE of log-depth, δ1; inputs (N, V, grid²) log-depth."""
    pred, true = np.exp(pred_log), np.exp(true_log)
    out = {}
    for i, v in enumerate(views):
        p, t = pred[:, i], true[:, i]
        ratio = np.maximum(p / t, t / p)
        out[v] = {"abs_rel": float(np.mean(np.abs(p - t) / t)),
                  "rmse_log": float(np.sqrt(np.mean((pred_log[:, i] - true_log[:, i]) ** 2))),
                  "delta1": float(np.mean(ratio < DELTA1))}
    out["mean"] = {k: float(np.mean([out[v][k] for v in views])) for k in ("abs_rel", "rmse_log", "delta1")}
    return out


class RidgeProbe:
    """Linear map from standardized features to targets, closed form (deterministic, seconds on a CPU)."""

    def __init__(self, strength: float):
        self.strength = strength

    def fit(self, x: np.ndarray, y: np.ndarray) -> "RidgeProbe":
        self.mu, self.sd = x.mean(0), x.std(0) + 1e-6
        self.y_mu = y.mean(0)
        z = (x - self.mu) / self.sd
        a = z.T @ z + self.strength * len(z) * np.eye(z.shape[1])
        self.w = np.linalg.solve(a, z.T @ (y - self.y_mu))
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mu) / self.sd) @ self.w + self.y_mu


def fit_probe(x: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int = 0) -> RidgeProbe:
    """Strength by held-out error on a fifth of the training episodes, then refit on all of them."""
    eps = np.unique(groups)
    val = np.random.default_rng(seed).choice(eps, size=max(1, len(eps) // 5), replace=False)
    is_val = np.isin(groups, val)

    def err(s):
        p = RidgeProbe(s).fit(x[~is_val], y[~is_val]).predict(x[is_val])
        return float(np.mean((p - y[is_val]) ** 2))

    best = min(RIDGE_STRENGTHS, key=err)
    return RidgeProbe(best).fit(x, y)


@torch.no_grad()
def collect_scene_states(conditions: dict[str, tuple], preprocessor, dataset, frames_by_episode: dict[int, list[int]],
                         group: int = 16, seed: int = 0, donor_view: str | None = None
                         ) -> dict[str, dict[int, np.ndarray]]:
    """s_p (flattened) at each listed frame, per condition `name: (policy, carry)`.

    `carry` writes each chunk's scene back as the next chunk's prior (the deployed path); otherwise every frame
    starts from the learned first-chunk prior. Episodes run `group` at a time as batch rows, in step: a row
    whose episode has ended repeats its last frame, and what it gives is not kept. Each frame is decoded once.

    `donor_view` (the paper's App. G protocol, on carried conditions): at each frame, also the s_p of the same
    chunk with that camera's frame taken from another row's episode (the next row, at the same step), once from
    the row's own carried prior (`<name>/own_view_replaced`) and once from that other episode's prior
    (`<name>/donor_view_replaced`). Neither is written back: the carry itself runs on the true frames.
    """
    from torch.utils.data import default_collate

    from lerobot_evoscene.prior_donor import donor_prior, with_donor_view

    n = {name: pol.config.n_action_steps for name, (pol, _) in conditions.items()}
    modes = {name: pol.config.prior_mode for name, (pol, _) in conditions.items()}
    out: dict[str, dict[int, np.ndarray]] = {name: {} for name in conditions}
    episodes = list(frames_by_episode)
    try:
        for name, (pol, carry) in conditions.items():
            pol.eval()
            if carry:
                pol.config.prior_mode = "recurrent"
        for g in range(0, len(episodes), group):
            rows = [frames_by_episode[e] for e in episodes[g : g + group]]
            for pol, _ in conditions.values():
                pol.reset()
            torch.manual_seed(seed + g)  # the sampling noise of the carried chunks
            for k in range(max(len(r) for r in rows)):
                frames = [r[min(k, len(r) - 1)] for r in rows]
                items = [{key: v for key, v in dataset[f].items()
                          if key.startswith("observation.") or key in ("task", "index")} for f in frames]
                batch = preprocessor(default_collate(items))

                def keep(key: str, s_p: torch.Tensor) -> None:  # rows whose episode has ended give nothing
                    for row, r in enumerate(rows):
                        if k < len(r):
                            out.setdefault(key, {})[r[k]] = s_p[row].float().flatten().numpy()

                for name, (pol, carry) in conditions.items():
                    inp = pol._inputs(batch, training=False)
                    if carry and donor_view:
                        own = pol.scene_prior  # what this chunk starts from, before it is advanced
                        own = pol.model.first_chunk_prior(len(frames)) if own is None else own
                        replaced = with_donor_view(inp.images, pol.image_keys, donor_view)
                        for tag, prior in (("own_view_replaced", own), ("donor_view_replaced", donor_prior(own))):
                            keep(f"{name}/{tag}",
                                 pol.model.encode_prefix(replaced, inp.lang_tokens, inp.lang_mask, prior).s_p)
                    if carry:  # the deployed chunk (predict_action_chunk's): its prefix's s_p, and the prior advanced
                        pol._plan(inp, executed_steps=n[name])
                        s_p = pol.last_chunk_info["s_p"]
                    else:
                        prior = pol.model.first_chunk_prior(len(frames))
                        s_p = pol.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior).s_p
                    keep(name, s_p)
    finally:
        for name, (pol, _) in conditions.items():
            pol.config.prior_mode = modes[name]
    return out


def scene_depth_probe(checkpoint: Path, dataset_root: Path, repo_id: str, held_out: float = 0.2, grid: int = 12,
                      max_episodes: int | None = None, seed: int = 0, donor_view: str | None = None) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.keys import depth_key
    from lerobot_evoscene.data.teacher_data import read_columns
    from lerobot_evoscene.data.video import video_backend
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.teachers.base import view_name

    t0 = time.time()
    policy = EvoScenePolicy.from_pretrained(checkpoint)
    if policy.model.scene_prefix is None:
        raise ValueError(f"{checkpoint} has no scene prefix (scene_prefix=false): there is no s_p to probe.")
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    views = [view_name(k) for k in policy.image_keys]
    if donor_view and donor_view not in views:
        raise ValueError(f"--donor-view {donor_view!r} is no camera of this checkpoint; its cameras are {views}.")
    try:
        columns = read_columns(dataset_root, [depth_key(v) for v in views])
    except (FileNotFoundError, KeyError) as e:
        raise ValueError(f"{dataset_root} has no teacher depth to probe against ({e}); record it with the "
                         "recorder's teacher data on (record_suite without --no-teacher).") from e
    n = policy.config.n_action_steps
    episodes = sorted({int(e) for e in columns["episode_index"]})
    if max_episodes:
        episodes = episodes[:max_episodes]
    if len(episodes) < 5:
        raise ValueError(f"the probe needs at least 5 episodes (train, validation, held-out); {dataset_root} "
                         f"gives {len(episodes)}.")
    frames_by_episode = {}
    for ep in episodes:
        idx = columns["index"][columns["episode_index"] == ep]
        frames_by_episode[ep] = [int(i) for i in idx[::n]]  # re-observation frames: every n from the start
    n_test = max(1, round(held_out * len(episodes)))
    test_eps = set(episodes[-n_test:])  # the last episodes: other seeds than any the probe was fitted on
    row_of = {int(i): r for r, i in enumerate(columns["index"])}
    frames = [f for ep in episodes for f in frames_by_episode[ep]]
    ep_of = {f: ep for ep in episodes for f in frames_by_episode[ep]}
    rows = [row_of[f] for f in frames]
    y = torch.stack([log_depth_grid(columns[depth_key(v)][rows], grid) for v in views], dim=1).numpy()  # (N,V,G²)
    is_test = np.array([ep_of[f] in test_eps for f in frames])
    groups = np.array([ep_of[f] for f in frames])
    dataset = LeRobotDataset(repo_id, root=dataset_root, video_backend=video_backend())

    torch.manual_seed(seed)
    random_policy = EvoScenePolicy(policy.config)
    conditions = {"recurrent": (policy, True), "cold": (policy, False), "random_init": (random_policy, True)}
    y_flat = y.reshape(len(y), -1)
    results, predictions = {}, {}
    states = collect_scene_states(conditions, pre, dataset, frames_by_episode, seed=seed, donor_view=donor_view)
    probes = {}
    for name in conditions:
        x = np.stack([states[name][f] for f in frames])
        probe = probes[name] = fit_probe(x[~is_test], y_flat[~is_test], groups[~is_test], seed)
        pred = probe.predict(x[is_test]).reshape(-1, len(views), grid * grid)
        results[name] = {**depth_errors(pred, y[is_test], views), "ridge_strength": probe.strength,
                         "features": int(x.shape[1])}
        predictions[name] = pred
        print(f"  {name:12s} held-out AbsRel {results[name]['mean']['abs_rel']:.3f}  "
              f"δ1 {results[name]['mean']['delta1']:.3f}", flush=True)
    mean_pred = np.broadcast_to(y[~is_test].mean(0), y[is_test].shape)
    results["mean_depth"] = depth_errors(mean_pred, y[is_test], views)
    predictions["mean_depth"] = mean_pred
    test_frames = [f for f, t in zip(frames, is_test) if t]
    donor = None
    if donor_view:
        donor = donor_view_test(probes["recurrent"], states, test_frames, [ep_of[f] for f in test_frames],
                                y[is_test], views.index(donor_view), grid)
        donor["view"] = donor_view
        d = donor["own_vs_donor"]
        print(f"  {donor_view} view replaced: AbsRel own prior {donor['own_view_replaced']['abs_rel']:.3f}, donor "
              f"prior {donor['donor_view_replaced']['abs_rel']:.3f}; own better in {d['won']} episodes, worse in "
              f"{d['lost']} (p={d['sign_test_p']:.3f})", flush=True)
    return {
        "checkpoint": str(checkpoint), "dataset": str(dataset_root), "views": views, "grid": grid,
        "n_action_steps": n, "train_episodes": len(episodes) - n_test, "held_out_episodes": n_test,
        "train_frames": int((~is_test).sum()), "held_out_frames": int(is_test.sum()),
        "decoder": "ridge regression on frozen s_p (prior slots' final VLM states), nothing else",
        "results": results, "donor_view_test": donor, "wall_time_s": round(time.time() - t0, 1),
        "_figure": {"truth": y[is_test], "predictions": predictions},
    }


def donor_view_test(probe: RidgeProbe, states: dict, frames: list[int], episodes: list[int], y: np.ndarray,
                    view: int, grid: int) -> dict:
    """The probe fitted on the carried s_p, read on the replaced view's true depth from the s_p of a chunk whose
    view came from another episode: own prior against that episode's prior. A prior that holds its own scene
    gives the lower error; per held-out episode (mean AbsRel over its frames), won and lost with a sign test."""
    from lerobot_evoscene.tools.success_stats import sign_test_p

    def decode(tag):
        x = np.stack([states[f"recurrent/{tag}"][f] for f in frames])
        pred = probe.predict(x).reshape(len(frames), -1, grid * grid)[:, view]
        true = y[:, view]
        per_frame = np.mean(np.abs(np.exp(pred) - np.exp(true)) / np.exp(true), axis=1)
        return depth_errors(pred[:, None], true[:, None], ["view"])["view"], per_frame

    (own, own_f), (other, other_f) = decode("own_view_replaced"), decode("donor_view_replaced")
    eps = sorted(set(episodes))
    by_ep = {e: (np.mean([o for o, x in zip(own_f, episodes) if x == e]),
                 np.mean([d for d, x in zip(other_f, episodes) if x == e])) for e in eps}
    won = sum(o < d for o, d in by_ep.values())
    lost = sum(o > d for o, d in by_ep.values())
    return {"own_view_replaced": own, "donor_view_replaced": other,
            "own_vs_donor": {"abs_rel_margin": float(other["abs_rel"] - own["abs_rel"]), "episodes": len(eps),
                             "won": int(won), "lost": int(lost), "sign_test_p": sign_test_p(won, lost)}}


def probe_figure(result: dict, out: Path) -> Path:
    """The held-out frame farthest from the mean depth (where the scene is least like the average one): each
    view's teacher depth beside the probe's decode from each condition's s_p, labelled."""
    from lerobot_evoscene.tools.diagnostics import _pyplot

    plt = _pyplot()
    fig_data, views, g = result["_figure"], result["views"], result["grid"]
    truth, preds = fig_data["truth"], fig_data["predictions"]
    frame = int(np.argmax(np.abs(preds["mean_depth"] - truth).mean(axis=(1, 2))))
    rows = [("teacher depth", truth[frame]),
            ("probe on s_p, recurrent prior", preds["recurrent"][frame]),
            ("probe on s_p, cold prior", preds["cold"][frame]),
            ("probe on random-init s_p", preds["random_init"][frame]),
            ("mean depth (no features)", preds["mean_depth"][frame])]
    fig, axes = plt.subplots(len(rows), len(views), figsize=(3 * len(views), 2.8 * len(rows)), squeeze=False)
    for j, view in enumerate(views):
        t = np.exp(truth[frame][j])
        vmin, vmax = float(np.percentile(t, 1)), float(np.percentile(t, 85))
        for r, (label, maps) in enumerate(rows):
            im = axes[r, j].imshow(np.exp(maps[j]).reshape(g, g), cmap="magma_r", vmin=vmin, vmax=vmax)
            axes[r, j].set_title(f"{view}: {label}", fontsize=8)
            axes[r, j].axis("off")
        fig.colorbar(im, ax=axes[-1, j], fraction=0.046, label="depth (m)")
    fig.suptitle("Scene depth decoded from s_p alone by a linear probe (held-out frame)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, required=True, help="a pretrained_model folder")
    p.add_argument("--dataset-root", type=Path, required=True, help="a suite recording with teacher data")
    p.add_argument("--repo-id", required=True)
    p.add_argument("--held-out", type=float, default=0.2, help="fraction of episodes (the last ones) held out")
    p.add_argument("--grid", type=int, default=12, help="depth cells per side per view")
    p.add_argument("--max-episodes", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="write the result as JSON here")
    p.add_argument("--figure", type=Path, default=None, help="draw the first held-out frame's decode here")
    p.add_argument("--donor-view", default=None, help="also the donor test (App. G): this camera's frame replaced "
                   "by another episode's, s_p from the own against that episode's prior, scored on this view")
    a = p.parse_args(argv)
    if not (a.checkpoint / "config.json").is_file():
        p.error(f"--checkpoint {a.checkpoint} has no config.json; give a folder saved by save_pretrained.")
    if not 0.0 < a.held_out < 1.0 or a.grid < 1:
        p.error("--held-out must be in (0, 1) and --grid >= 1.")
    try:
        r = scene_depth_probe(a.checkpoint, a.dataset_root, a.repo_id, a.held_out, a.grid, a.max_episodes, a.seed,
                              a.donor_view)
    except ValueError as e:
        p.error(str(e))
    if a.figure:
        print(probe_figure(r, a.figure))
    r.pop("_figure")
    print(f"held-out depth error of a linear probe on s_p ({r['held_out_frames']} frames of "
          f"{r['held_out_episodes']} episodes; mean over views):")
    for name, res in r["results"].items():
        m = res["mean"]
        print(f"  {name:12s} AbsRel {m['abs_rel']:.3f}  RMSE(log) {m['rmse_log']:.3f}  δ1 {m['delta1']:.3f}")
    if a.out:
        write_json(a.out, r)


if __name__ == "__main__":
    main()
