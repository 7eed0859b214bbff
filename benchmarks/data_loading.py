"""lerobot-train's batch-loading time with pyav versus torchcodec, and with a loader worker, tiny preset.

    python benchmarks/data_loading.py [--root DIR] [--episodes 30] [--steps 60] [--log-freq 10] [--out FILE]

Records a small randomized `reach` dataset into --root when it is missing (no teacher data: the tiny preset
has no loss hooks), then runs LeRobot's own lerobot-train on it three times in this invocation:
`--dataset.video_backend=pyav --num_workers=0`, `--dataset.video_backend=torchcodec --num_workers=0`, and
the faster of the two with `--num_workers=1`. LeRobot logs `data_s` (waiting for the next batch) and
`updt_s` (forward + backward + optimizer step) averaged over each log window; the first window (warm-up:
decoder and worker start) is dropped. The presets leave `dataset.video_backend` unset, so real runs use
LeRobot's default (`lerobot_evoscene.data.video.video_backend()`): torchcodec where FFmpeg loads.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from train_log import run_lerobot_train, step_windows

REPO = Path(__file__).resolve().parents[1]
PRESET = REPO / "policy_configs" / "evoscene_tiny.json"


def ensure_dataset(root: Path, repo_id: str, episodes: int, seed: int) -> None:
    from lerobot_evoscene.data.record_suite import record_suite

    if not (root / "meta" / "info.json").is_file():
        record_suite(root, repo_id, "reach", episodes=episodes, seed=seed, randomized=True, teacher=False)


def measure(root: Path, repo_id: str, backend: str, workers: int, a, tmp: Path) -> dict:
    name = f"{backend}, num_workers={workers}"
    cmd, log = run_lerobot_train(
        [f"--config_path={PRESET}", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
         f"--dataset.video_backend={backend}", f"--num_workers={workers}", f"--steps={a.steps}",
         f"--log_freq={a.log_freq}", f"--batch_size={a.batch_size}", "--policy.device=cpu",
         "--policy.push_to_hub=false", "--wandb.enable=false", "--save_checkpoint=false",
         f"--output_dir={tmp / f'{backend}_{workers}'}"], a.threads)  # fmt: skip
    upd, data, windows = step_windows(log, name)
    print(f"[{name}] data_s {data:.3f} updt_s {upd:.3f}", flush=True)
    return {"name": name, "backend": backend, "cmd": cmd, "updt": upd, "data": data,
            "data_windows": [round(d, 3) for _, d in windows], "updt_windows": [round(u, 3) for u, _ in windows]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "evoscene_bench_reach_rand")
    p.add_argument("--repo-id", default="local/bench_reach_rand")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--log-freq", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--threads", type=int, default=1, help="OMP/MKL threads of each lerobot-train run")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "data_loading.txt")
    a = p.parse_args()
    ensure_dataset(a.root, a.repo_id, a.episodes, a.seed)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for backend in ("pyav", "torchcodec"):
            rows.append(measure(a.root, a.repo_id, backend, 0, a, Path(tmp)))
        fastest = min(rows, key=lambda r: r["data"])["backend"]
        rows.append(measure(a.root, a.repo_id, fastest, 1, a, Path(tmp)))

    lines = [f"command: python benchmarks/{Path(__file__).name} --episodes {a.episodes} --steps {a.steps} "
             f"--log-freq {a.log_freq} --batch-size {a.batch_size} --threads {a.threads}",
             f"machine: {os.cpu_count()} CPU cores visible (shared), OMP/MKL threads per run: {a.threads}",
             f"dataset: {a.root} (reach, randomized, {a.episodes} episodes, 3 cameras, AV1)", ""]
    lines += [f"[{r['name']}] {' '.join(r['cmd'][1:])}" for r in rows]
    lines += [f"[{r['name']}] data_s windows {r['data_windows']}, updt_s windows {r['updt_windows']}" for r in rows]
    lines += ["", f"{'setting':<28} {'data_s':>7} {'updt_s':>7} {'data share':>10}"]
    lines += [f"{r['name']:<28} {r['data']:>7.3f} {r['updt']:>7.3f} {r['data'] / (r['data'] + r['updt']):>10.1%}"
              for r in rows]
    pyav, tc = rows[0]["data"], rows[1]["data"]
    lines += ["", f"pyav/torchcodec data_s ratio (num_workers=0): {pyav / tc:.2f}"]
    text = "\n".join(lines) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
