"""Frames per second the suite recorder writes (expert rollout + 3 RGB + 3 depth renders + encoding).

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/envs/recorder_fps.py \
        --episodes 10 --out benchmarks/envs/recorder_fps.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_evoscene.data.record_suite import record_suite_report  # noqa: E402
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--tasks", default="pick_place,stack")
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in a.tasks.split(","):
            for teacher in (True, False):
                root = Path(tmp) / f"{task}_{teacher}"
                rep = record_suite_report(root, f"local/{task}", task, a.episodes, resolution=a.resolution,
                                          teacher=teacher)
                size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
                rows.append({"task": task, "teacher": teacher, "episodes": rep.episodes, "frames": rep.frames,
                             "seconds": round(rep.seconds, 2), "frames_per_s": round(rep.fps_written, 1),
                             "failed_seeds": rep.failed_seeds, "dataset_mb": round(size / 2**20, 2)})
                print(json.dumps(rows[-1]))
    meta = {"resolution": a.resolution, "machine": f"{platform.machine()} {os.cpu_count()} cpus"}
    write_json(Path(a.out), {"meta": meta, "results": rows})


if __name__ == "__main__":
    main()
