"""Each recorded episode's event schedule, stored beside the dataset's own metadata.

``<root>/meta/evoscene_events/episode_XXXXXX.json`` holds the episode's scheduled events (the env's and the
task's, ``lerobot_evoscene.envs.events``) and the facts its layout hides from the policy (a memory task's
cue and timeline). LeRobotDataset v3 keeps per-episode metadata in a parquet table whose columns LeRobot
owns; a sidecar file under ``meta/`` travels with the dataset (``push_to_hub`` uploads ``meta/``) and leaves
LeRobot's files untouched. An episode without events or facts gets no file and reads back as empty.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from lerobot_evoscene.envs.events import Event

EVENTS_DIR = Path("meta") / "evoscene_events"


def episode_events_path(root: str | Path, episode_index: int) -> Path:
    return Path(root) / EVENTS_DIR / f"episode_{episode_index:06d}.json"


def write_episode_events(
    root: str | Path, episode_index: int, events: Sequence[Event], facts: dict | None = None
) -> Path | None:
    if not events and not facts:
        return None
    path = episode_events_path(root, episode_index)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"episode_index": episode_index, "events": [e.to_dict() for e in sorted(events)], "facts": facts or {}}
    path.write_text(json.dumps(record, indent=1))
    return path


def read_episode_record(root: str | Path, episode_index: int) -> dict:
    """``{"episode_index", "events": tuple[Event, ...], "facts": dict}``; empty for an episode without a file."""
    path = episode_events_path(root, episode_index)
    if not path.exists():
        return {"episode_index": episode_index, "events": (), "facts": {}}
    record = json.loads(path.read_text())
    if record.get("episode_index") != episode_index:
        raise ValueError(f"{path} describes episode {record.get('episode_index')!r}, not {episode_index}.")
    record["events"] = tuple(Event.from_dict(d) for d in record["events"])
    return record


def read_episode_events(root: str | Path, episode_index: int) -> tuple[Event, ...]:
    return read_episode_record(root, episode_index)["events"]
