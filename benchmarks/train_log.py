"""Shared by the step-time benchmarks: run LeRobot's lerobot-train at a fixed thread count and read the
`updt_s` / `data_s` it logs per window (the first window, warm-up, is dropped)."""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys

LOG = re.compile(r"updt_s:([0-9.]+) data_s:([0-9.]+)")
LOSS = re.compile(r" step:\S+ .*? loss:([0-9.]+)")


def losses(log: str, log_freq: int) -> dict[int, float]:
    """{step: loss} of every window lerobot-train logged, one line each `log_freq` steps. The steps are counted,
    not read: the log prints 1050 as "1K"."""
    return {(i + 1) * log_freq: float(v) for i, v in enumerate(LOSS.findall(log))}


def run_lerobot_train(args: list[str], threads: int) -> tuple[list[str], str]:
    """lerobot-train with `args`; returns the command and its whole output. Raises with the log tail on failure."""
    cmd = [str(os.path.join(os.path.dirname(sys.executable), "lerobot-train")), *args]
    # A fixed thread count keeps runs comparable on a shared machine (oversubscribed OpenMP spins).
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
           "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return cmd, r.stdout + r.stderr


def step_windows(log: str, name: str) -> tuple[float, float, list[tuple[float, float]]]:
    """(mean updt_s, mean data_s, [(updt_s, data_s) per window]) after the warm-up window."""
    windows = [(float(u), float(d)) for u, d in LOG.findall(log)][1:]
    if not windows:
        raise RuntimeError(f"No updt_s/data_s lines in the lerobot-train log of {name}:\n{log[-2000:]}")
    return statistics.mean(u for u, _ in windows), statistics.mean(d for _, d in windows), windows
