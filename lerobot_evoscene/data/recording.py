"""Writing scripted-expert demonstrations to a local LeRobotDataset (v3), shared by the recorders.

An episode is buffered in the dataset's episode buffer and saved only if the expert succeeded; a failed
episode is discarded and the next seed is tried.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

logger = logging.getLogger(__name__)

@dataclass
class RecordReport:
    root: Path
    episodes: int = 0
    frames: int = 0
    seeds: list[int] = field(default_factory=list)
    failed_seeds: list[int] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def fps_written(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        failed = f"; expert failed on seeds {self.failed_seeds} (not written)" if self.failed_seeds else ""
        return (
            f"wrote {self.episodes} episodes, {self.frames} frames to {self.root} in {self.seconds:.1f} s "
            f"({self.fps_written:.1f} frames/s, encoding included){failed}"
        )


def prepare_root(root: str | Path, overwrite: bool) -> Path:
    root = Path(root)
    if root.exists():
        if not overwrite:
            raise FileExistsError(
                f"Dataset directory {root} already exists. Pass --overwrite (overwrite=True) to delete and "
                "re-record it, or choose another --root."
            )
        if root.is_dir():
            shutil.rmtree(root)
        else:
            root.unlink()
    root.parent.mkdir(parents=True, exist_ok=True)
    return root


def quiet_library_output(verbose: bool = False) -> None:
    """Keep the recorder's own progress bar readable: the AV1 encoder and libav log every file they write at
    info level, and datasets draws a "Map:" bar for every episode it saves. LeRobot hands libav back to its own
    terminal logger after each file it encodes (`restore_default_callback`), so libav's own threshold is set
    too, which that logger obeys. `verbose` leaves all of it as the libraries set it."""
    if verbose:
        return
    os.environ.setdefault("SVT_LOG", "1")
    import av
    import datasets

    av.logging.set_level(av.logging.ERROR)
    av.logging.set_libav_level(av.logging.ERROR)
    datasets.disable_progress_bars()


def create_dataset(root: Path, repo_id: str, fps: int, features: dict, robot_type: str, verbose: bool = False):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    quiet_library_output(verbose)
    return LeRobotDataset.create(
        repo_id=repo_id,
        fps=fps,
        features=features,
        root=root,
        robot_type=robot_type,
        use_videos=True,
        image_writer_threads=2,
    )


def record_episodes(
    dataset,
    run_episode: Callable[[int, Callable[[dict], None]], bool],
    *,
    episodes: int,
    seed: int,
    task: str,
    max_attempts: int | None = None,
    desc: str = "recording",
    on_saved: Callable[[int, int, int], None] | None = None,
) -> RecordReport:
    """Record ``episodes`` successful expert episodes, trying seeds ``seed, seed + 1, ...``.

    ``run_episode(seed, add)`` must roll out one episode, call ``add(frame)`` for every frame (features
    only, no ``task``) and return whether the expert succeeded. Frames of a failed attempt are dropped.
    The caller finalizes the dataset (also when this raises), so several calls can fill one dataset.
    ``on_saved(episode_index, first_global_index, n_frames)`` runs after each episode is written.
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}.")
    max_attempts = max_attempts if max_attempts is not None else 2 * episodes + 10
    report = RecordReport(root=Path(dataset.root))
    start = time.perf_counter()
    next_seed = seed
    attempts = 0
    with tqdm(total=episodes, desc=desc, unit="ep") as bar:
        while report.episodes < episodes:
            if attempts >= max_attempts:
                raise RuntimeError(
                    f"The scripted expert succeeded on only {report.episodes} of {attempts} attempts "
                    f"(failed seeds {report.failed_seeds}); wanted {episodes} episodes. Check the task "
                    "settings (episode length, placement ranges)."
                )
            s = next_seed
            next_seed += 1
            attempts += 1
            n = 0

            def add(frame: dict) -> None:
                nonlocal n
                dataset.add_frame({**frame, "task": task})
                n += 1

            ok = run_episode(s, add)
            if ok and n > 0:
                dataset.save_episode()
                if on_saved is not None:
                    on_saved(dataset.meta.total_episodes - 1, dataset.meta.total_frames - n, n)
                report.episodes += 1
                report.frames += n
                report.seeds.append(s)
                bar.update(1)
            else:
                dataset.clear_episode_buffer()
                report.failed_seeds.append(s)
                logger.warning("expert failed on seed %d; episode discarded, trying seed %d", s, next_seed)
            bar.set_postfix(frames=report.frames, failed=len(report.failed_seeds))
    report.seconds = time.perf_counter() - start
    return report
