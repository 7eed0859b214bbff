"""Write cue recall targets (memory/cue_recall.py): a checkpoint's keypoint features of a lit recording, for
training on the dark recording of the same episodes.

    python -m lerobot_evoscene.data.record_suite --root LIT --task remember_side --episodes 200 --randomized \
        --events=show:cue@cue ...                      # the same episodes (same seeds), the cue never hidden
    python -m lerobot_evoscene.memory.cue_recall_targets --checkpoint CKPT --lit-root LIT --root DATA

Writes ``<DATA>/teachers/cue_recall.safetensors``. The two recordings must be the same episodes frame for frame:
the suite's experts act on the hidden fact, never on what the cameras show, so keeping the cue in view changes
the frames and nothing else; the frame indices, robot states and each episode's recorded facts are compared
and a mismatch is refused. CKPT's keypoint stem
(a checkpoint trained with the cue in view reads it from there) gives the targets; it is not trained further.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from tqdm import tqdm

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.data.episode_events import read_episode_record
from lerobot_evoscene.data.video import video_backend
from lerobot_evoscene.memory.cue_recall import CueRecallTargets, default_targets_path

logger = logging.getLogger(__name__)


def recording_columns(dataset) -> dict[str, np.ndarray]:
    table = dataset.hf_dataset.with_format("numpy", columns=["index", "episode_index", OBS_STATE])
    return {c: np.asarray(table[c]) for c in ("index", "episode_index", OBS_STATE)}


def check_same_episodes(dark: dict[str, np.ndarray], lit: dict[str, np.ndarray], dark_root, lit_root) -> None:
    """Refuse two recordings that are not the same episodes frame for frame: the frames, the robot states and
    each episode's recorded facts must agree."""
    why = None
    if len(dark["index"]) != len(lit["index"]):
        why = f"{len(dark['index'])} frames against {len(lit['index'])}"
    elif not (np.array_equal(dark["index"], lit["index"]) and np.array_equal(dark["episode_index"],
                                                                            lit["episode_index"])):
        why = "their frames fall in other episodes"
    else:
        gap = np.abs(dark[OBS_STATE].astype(np.float64) - lit[OBS_STATE].astype(np.float64)).max(axis=-1)
        if (gap > 1e-4).any():
            first = int(np.argmax(gap > 1e-4))
            why = (f"the robot states part at frame {int(dark['index'][first])} (episode "
                   f"{int(dark['episode_index'][first])}) by {float(gap[first]):.3g}")
    if why is None:
        for episode in np.unique(dark["episode_index"]).tolist():
            # The recorded facts name what the cameras and the robot state need not show (remember_side's arm
            # holds one pose in every episode): the cue and the timeline.
            facts = [read_episode_record(root, episode)["facts"] for root in (dark_root, lit_root)]
            if facts[0] != facts[1]:
                why = f"episode {episode} records {facts[0]} against {facts[1]}"
                break
    if why:
        raise EvoSceneConfigError(
            f"The lit recording at {lit_root} is not the dark recording at {dark_root} with the cue kept in view: "
            f"{why}. Record both with the same record_suite arguments (task, episodes, --randomized, seed), the lit "
            "one with the task's cue_visible_events added (--events=show:cue@cue; on occluded_reach "
            "--events=hide:occluder@cue)."
        )


def write_cue_recall_targets(checkpoint: str | Path, lit_root: str | Path, root: str | Path,
                             repo_id: str = "local/dataset", output: str | Path | None = None,
                             batch_size: int = 64, progress: bool = True) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    dark = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    lit = LeRobotDataset(repo_id, root=lit_root, video_backend=video_backend())
    check_same_episodes(recording_columns(dark), recording_columns(lit), root, lit_root)
    policy = EvoScenePolicy.from_pretrained(str(checkpoint)).eval()
    stem = policy.model.keypoints
    if stem is None:
        raise EvoSceneConfigError(f"The checkpoint at {checkpoint} has no visual keypoints (scratch.keypoints_per_view=0).")
    missing = [k for k in policy.image_keys if k not in lit.meta.camera_keys]
    if missing:
        raise EvoSceneConfigError(f"Cameras {missing} of the checkpoint are not in the lit recording at {lit_root}.")

    loader = torch.utils.data.DataLoader(lit, batch_size=batch_size, shuffle=False, num_workers=0)
    index, keypoints = [], []
    with torch.no_grad(), tqdm(total=len(lit), desc="cue recall targets", unit="frame", disable=not progress) as bar:
        for batch in loader:
            keypoints.append(stem([batch[k].float() for k in policy.image_keys]).cpu())
            index.append(batch["index"].reshape(-1).long())
            bar.update(len(index[-1]))
    metadata = {"camera_keys": json.dumps(policy.image_keys), "checkpoint": str(checkpoint),
                "lit_root": str(lit_root)}
    path = CueRecallTargets(torch.cat(index), torch.cat(keypoints), metadata).save(
        output or default_targets_path(dark.root))
    logger.info("Wrote the lit keypoints of %d frames to %s", len(lit), path)
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="pretrained_model folder whose keypoint stem gives the targets")
    p.add_argument("--lit-root", required=True, help="the recording with the cue kept in view")
    p.add_argument("--root", required=True, help="the recording to train on (the cue hidden as the task hides it)")
    p.add_argument("--repo-id", default="local/dataset")
    p.add_argument("--output", default=None, help="file to write; default <root>/teachers/cue_recall.safetensors")
    p.add_argument("--batch-size", type=int, default=64)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        path = write_cue_recall_targets(a.checkpoint, a.lit_root, a.root, a.repo_id, a.output, a.batch_size)
    except EvoSceneConfigError as e:
        p.error(str(e))
    print(path)


if __name__ == "__main__":
    main()
