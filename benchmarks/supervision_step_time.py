"""lerobot-train step time with the full training-only supervision versus none, tiny preset.

    python benchmarks/supervision_step_time.py [--root DIR] [--steps 40] [--log-freq 10] [--out FILE]

Records a small sim-suite dataset into --root when it is missing, precomputes its teacher features once, then
runs lerobot-train twice in this invocation on the same data: `ablation_full.json` (L_geo, L_rep, L_pred) and
`ablation_baseline.json` (no loss hooks). LeRobot logs `updt_s` (forward + backward + optimizer step) and
`data_s` (batch loading) averaged over each log window; the first window (warm-up) is dropped.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from train_log import run_lerobot_train, step_windows

REPO = Path(__file__).resolve().parents[1]
PRESETS = {"full": REPO / "policy_configs" / "ablation_full.json",
           "off": REPO / "policy_configs" / "ablation_baseline.json"}


def ensure_dataset(root: Path, repo_id: str, task: str, episodes: int, image_size: int) -> None:
    from lerobot_evoscene.data.precompute_teachers import precompute_teachers
    from lerobot_evoscene.data.record_suite import record_suite
    from lerobot_evoscene.teachers import default_cache_path

    if not (root / "meta" / "info.json").is_file():
        record_suite(root, repo_id, task, episodes=episodes, seed=0)
    if not default_cache_path(root, "sim_geometry").is_file():
        precompute_teachers(root, repo_id, image_size=image_size)


def train(preset: Path, root: Path, repo_id: str, steps: int, log_freq: int, out: Path,
          threads: int) -> tuple[list[str], str]:
    return run_lerobot_train([f"--config_path={preset}", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
                              f"--steps={steps}", f"--log_freq={log_freq}", "--save_checkpoint=false",
                              f"--output_dir={out}"], threads)  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "evoscene_bench_pick_place")
    p.add_argument("--repo-id", default="local/bench_pick_place")
    p.add_argument("--task", default="pick_place")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--log-freq", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="OMP/MKL threads of each lerobot-train run")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "supervision_step_time.txt")
    a = p.parse_args()
    image_size = json.loads(PRESETS["full"].read_text())["policy"]["image_size"]
    ensure_dataset(a.root, a.repo_id, a.task, a.episodes, image_size)

    lines = [f"command: python benchmarks/{Path(__file__).name} --steps {a.steps} --log-freq {a.log_freq} "
             f"--episodes {a.episodes} --task {a.task} --threads {a.threads}",
             f"machine: {os.cpu_count()} CPU cores visible (shared), OMP/MKL threads per run: {a.threads}", ""]
    means, upds = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, preset in PRESETS.items():
            cmd, log = train(preset, a.root, a.repo_id, a.steps, a.log_freq, Path(tmp) / name, a.threads)
            upd, data, windows = step_windows(log, name)
            means[name], upds[name] = upd + data, upd
            lines += [f"[{name}] {preset.name}: {' '.join(cmd[1:])}",
                      f"[{name}] updt_s mean {upd:.3f} (windows {[round(u, 3) for u, _ in windows]})",
                      f"[{name}] data_s mean {data:.3f}", f"[{name}] step_s (updt + data) {upd + data:.3f}", ""]
    lines.append(f"full/off step-time ratio (updt_s + data_s): {means['full'] / means['off']:.3f} (target <= 1.3)")
    lines.append(f"full/off updt_s ratio: {upds['full'] / upds['off']:.3f}")
    text = "\n".join(lines) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
