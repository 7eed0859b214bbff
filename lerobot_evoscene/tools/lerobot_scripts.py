"""LeRobot's own scripts (lerobot-train, lerobot-eval) run as subprocesses by the demo and the benchmarks.

One home for how they are called: the offline environment they run in, the logs that say what made them, and
the lerobot-eval command line on the suite, so every result table's evaluations are made the same way.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent  # lerobot-train / lerobot-eval of this interpreter's environment
# Nothing may download; idle OpenMP threads sleep rather than spin on the shared cores.
SCRIPT_ENV = {"HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled",
              "OMP_WAIT_POLICY": "PASSIVE"}


def _header(cmd: list) -> str:
    return "$ " + " ".join(str(c) for c in cmd)


def run_timed(cmd: list, log: Path) -> float:
    """Run a script with its whole output in `log` (first line: the command); seconds taken. Exits on failure
    with the log's tail, since a benchmark cannot go on without the stage."""
    print("  " + _header(cmd), flush=True)
    t0 = time.time()
    with open(log, "w") as f:
        f.write(_header(cmd) + "\n")
        f.flush()
        r = subprocess.run([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT, env={**os.environ, **SCRIPT_ENV})
    if r.returncode:
        raise SystemExit(f"{cmd[0]} failed (exit {r.returncode}); see {log}:\n{log.read_text()[-3000:]}")
    return time.time() - t0


def run_logged(cmd: list, log: Path, env: dict | None = None) -> None:
    """Run a LeRobot script, mirror its progress lines to the console, keep the full output in `log`."""
    print("  " + _header(cmd), flush=True)
    with open(log, "w") as f:
        f.write(_header(cmd) + "\n")
        proc = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, **(env or {})}, bufsize=1)
        for line in proc.stdout:
            f.write(line)
            noise = any(w in line for w in ("torchcodec", "libav", "FFmpeg", "OSError: "))
            if not noise and (" step:" in line or "'pc_success'" in line or "Error" in line):
                print("  " + line.rstrip()[-200:], flush=True)
        proc.wait()
    if proc.returncode != 0:
        tail = log.read_text()[-3000:]
        raise RuntimeError(f"{cmd[0]} failed (exit {proc.returncode}); full log: {log}\n{tail}")


def run_side_by_side(jobs: dict[str, tuple[list, Path]], env: dict | None = None) -> None:
    """Run LeRobot scripts as concurrent processes, one thread each, every output in its own log.

    An evaluation here is bound by single-threaded MuJoCo rendering, so evaluations side by side use every
    core where one after another leave all but one idle.
    """
    procs = {}
    for name, (cmd, log) in jobs.items():
        print(f"  [{name}] " + _header(cmd), flush=True)
        f = open(log, "w")
        f.write(_header(cmd) + "\n")
        f.flush()
        job_env = {**os.environ, **(env or {}), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        procs[name] = (subprocess.Popen([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT, env=job_env),
                       f, log)
    failed = []
    for name, (proc, f, log) in procs.items():
        proc.wait()
        f.close()
        if proc.returncode != 0:
            failed.append(f"{name} (exit {proc.returncode}, full log {log}):\n{log.read_text()[-2000:]}")
        else:
            print(f"  [{name}] done", flush=True)
    if failed:
        raise RuntimeError("lerobot-eval failed for " + "\n".join(failed))


def suite_eval_command(policy: Path, out: Path, task: str, randomized: bool, *, episodes: int, seed: int,
                       view_dropout: float = 0.0, extra: tuple[str, ...] = ()) -> list:
    """lerobot-eval of a checkpoint folder on a suite task: `episodes` seeded from `seed` (episode i from seed
    + i, so two runs pair up episode by episode), synchronous envs, CPU; `extra` adds --env.* / --policy.*."""
    from lerobot_evoscene.envs.env_config import ENV_TYPE  # imports LeRobot: only once a command is built

    return [BIN / "lerobot-eval", f"--policy.path={policy}", *extra, f"--env.type={ENV_TYPE}", f"--env.task={task}",
            f"--env.randomized={str(randomized).lower()}", f"--env.view_dropout={view_dropout}",
            f"--eval.n_episodes={episodes}", f"--eval.batch_size={min(10, episodes)}", "--eval.use_async_envs=false",
            "--policy.device=cpu", f"--seed={seed}", f"--output_dir={out}"]
