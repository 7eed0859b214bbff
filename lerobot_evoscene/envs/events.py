"""Scheduled scene events: what changes in an episode, and at which step.

An episode carries a schedule of events; each fires once, after the given number of control steps, so the
observation returned by that step is the first one to show it (step 0 fires at reset, in the first
observation). The schedule is the union of the env's configured events (``--env.events``) and the task's
own (a memory task's cue hide and show).

String syntax (``--env.events``, ``record_suite --events``): events separated by ``;``, each
``KIND[:TARGET[:DX,DY]]@STEP``:

  - ``hide:OBJ@S``, ``show:OBJ@S``: make a scene object invisible / visible again (it stays where it is);
  - ``drop_view:VIEW@S``: that camera returns black frames from step S on;
  - ``drop_views@S``: every camera returns black frames from step S on;
  - ``move:OBJ:DX,DY@S``: shift an object on the table by (DX, DY) metres;
  - ``occlude:OBJ[:DX,DY]@S``: an opaque cover drops over the object (offset by DX, DY metres); the object
    is still there, unseen.

On a memory task STEP may also name a point of the episode's own timeline, drawn at reset: ``cue`` (the step
the cue goes out) or ``decision`` (the decision step), optionally ``+N`` steps later: ``drop_views@cue`` blinds
the policy for the rest of the episode once the cue is gone, ``show:cue@cue`` keeps the cue in view (the
task's own hide fires first at the same step). At one step, moves and covers fire before hides and shows:
``hide:occluder@cue`` drops occluded_reach's cover unseen, where it would lie.

Example: ``--env.events='occlude:goal@8;drop_view:wrist@20'``. Object names are the task's scene bodies
(``goal``, ``block_red``, ``cue``, ...); an unknown one is refused when the env is built, with the list.

Only the standard library is imported: the env config (loaded at plugin discovery) parses schedules too.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from lerobot_evoscene.keys import VIEWS

HIDE, SHOW, DROP_VIEW, DROP_VIEWS, MOVE, OCCLUDE = "hide", "show", "drop_view", "drop_views", "move", "occlude"
KINDS: tuple[str, ...] = (HIDE, SHOW, DROP_VIEW, DROP_VIEWS, MOVE, OCCLUDE)
OBJECT_KINDS = (HIDE, SHOW, MOVE, OCCLUDE)
# The cover an ``occlude`` event drops: wide and flat, so that it hides where under it an object lies, and
# lower than the gripper's start height.
OCCLUDER = "occluder"
OCCLUDER_HALF = (0.11, 0.11, 0.02)
OCCLUDER_RGBA = (0.55, 0.40, 0.25, 1.0)

# Timeline points a memory task draws per episode, which a STEP may name (see the module doc).
ANCHORS = ("cue", "decision")
SYNTAX = (
    "events separated by ';', each KIND[:TARGET[:DX,DY]]@STEP with KIND one of "
    "hide:OBJ, show:OBJ, drop_view:VIEW, drop_views, move:OBJ:DX,DY, occlude:OBJ[:DX,DY], STEP an int or, on a "
    "memory task, cue[+N] or decision[+N], and no space after a colon (e.g. 'occlude:goal@8;drop_views@cue')"
)


@dataclass(frozen=True, order=True)
class Event:
    step: int
    kind: str
    target: str = ""
    offset: tuple[float, float] = (0.0, 0.0)
    anchor: str = ""  # "" : `step` counts from the reset; one of ANCHORS: steps after that timeline point

    def __str__(self) -> str:
        s = self.kind if not self.target else f"{self.kind}:{self.target}"
        if self.kind == MOVE or (self.kind == OCCLUDE and any(self.offset)):
            s += f":{self.offset[0]!r},{self.offset[1]!r}"
        if self.anchor:
            return f"{s}@{self.anchor}" + (f"+{self.step}" if self.step else "")
        return f"{s}@{self.step}"

    def to_dict(self) -> dict:
        d = {"step": self.step, "kind": self.kind, "target": self.target, "offset": list(self.offset)}
        return {**d, "anchor": self.anchor} if self.anchor else d

    @classmethod
    def from_dict(cls, d: dict) -> Event:
        return check(cls(int(d["step"]), str(d["kind"]), str(d.get("target", "")), _pair(d.get("offset", (0, 0))),
                         str(d.get("anchor", ""))))


def _pair(v) -> tuple[float, float]:
    x, y = v
    return (float(x), float(y))


class EventSyntaxError(ValueError):
    pass


def _bad(text: str, why: str, field: str) -> EventSyntaxError:
    return EventSyntaxError(f"{field}: cannot read {text!r} ({why}); expected {SYNTAX}.")


def check(event: Event, field: str = "events") -> Event:
    """Kind, target and offset agree with each other (object names are checked against the scene later)."""
    e = event
    if e.kind not in KINDS:
        raise _bad(str(e), f"unknown kind {e.kind!r}", field)
    if e.step < 0:
        raise _bad(str(e), "the step must be >= 0", field)
    if e.anchor and e.anchor not in ANCHORS:
        raise _bad(str(e), f"unknown timeline point {e.anchor!r}, points are {list(ANCHORS)}", field)
    if e.kind == DROP_VIEWS and e.target:
        raise _bad(str(e), "drop_views takes no target", field)
    if e.kind != DROP_VIEWS and not e.target:
        raise _bad(str(e), f"{e.kind} needs a target", field)
    if e.kind == DROP_VIEW and e.target not in VIEWS:
        raise _bad(str(e), f"unknown view {e.target!r}, views are {list(VIEWS)}", field)
    if e.kind == MOVE and not any(e.offset):
        raise _bad(str(e), "move needs a non-zero DX,DY offset in metres", field)
    if e.kind not in (MOVE, OCCLUDE) and any(e.offset):
        raise _bad(str(e), f"{e.kind} takes no offset", field)
    return e


_EVENT = re.compile(r"^(?P<kind>[a-z_]+)(?::(?P<target>[A-Za-z0-9_]+))?(?::(?P<offset>[^@]+))?@(?P<step>[^@]*)$")
_ANCHORED = re.compile(r"^(?P<anchor>[a-z_]+)(?:\+(?P<after>[0-9]+))?$")


def parse_events(spec: str | Sequence[Event] | None, field: str = "--env.events") -> tuple[Event, ...]:
    """A schedule from its string form (see the module doc), or a sequence of Events checked as is."""
    if spec is None:
        return ()
    if not isinstance(spec, str):
        return tuple(sorted(check(e, field) for e in spec))
    events = []
    for part in spec.split(";"):
        text = part.strip()
        if not text:
            continue
        m = _EVENT.match(text.replace(" ", ""))
        if m is None:
            raise _bad(text, "not of the form KIND[:TARGET[:DX,DY]]@STEP", field)
        anchored = _ANCHORED.match(m["step"])
        try:
            step = int(anchored["after"] or 0) if anchored else int(m["step"])
        except ValueError:
            raise _bad(text, f"the step {m['step']!r} is not an int, cue[+N] or decision[+N]", field) from None
        offset = (0.0, 0.0)
        if m["offset"] is not None:
            try:
                offset = _pair(float(x) for x in m["offset"].split(","))
            except ValueError:
                raise _bad(text, f"the offset {m['offset']!r} is not DX,DY in metres", field) from None
        anchor = anchored["anchor"] if anchored else ""
        events.append(check(Event(step, m["kind"], m["target"] or "", offset, anchor), field))
    return tuple(sorted(events))


def format_events(events: Iterable[Event]) -> str:
    """The string form that :func:`parse_events` reads back."""
    return ";".join(str(e) for e in sorted(events))


def resolve_anchors(events: Iterable[Event], timeline: dict[str, int], task: str,
                    field: str = "--env.events") -> tuple[Event, ...]:
    """The schedule with every timeline-anchored step made absolute from this episode's `timeline`."""
    out = []
    for e in events:
        if e.anchor and e.anchor not in timeline:
            raise ValueError(f"{field}: {str(e)!r} counts from the {e.anchor!r} point of a memory task's timeline, "
                             f"which task {task!r} has not; give the step as an int.")
        out.append(Event(timeline[e.anchor] + e.step, e.kind, e.target, e.offset) if e.anchor else e)
    return tuple(sorted(out))


def needs_occluder(events: Iterable[Event]) -> bool:
    return any(e.kind == OCCLUDE for e in events)


def check_targets(events: Iterable[Event], objects: Iterable[str], task: str, field: str = "--env.events") -> None:
    objects = sorted(objects)
    for e in events:
        if e.kind in OBJECT_KINDS and e.target not in objects:
            raise ValueError(f"{field}: {str(e)!r} names no object of task {task!r}; its objects are {objects}.")


# Within one step, objects are placed before their visibility is set: ``hide:occluder@cue`` keeps out of view
# the cover that occluded_reach drops at that step (a cue-visible recording of it), as ``show:cue@cue`` follows
# remember_side's own hide.
FIRE_ORDER = (MOVE, OCCLUDE, HIDE, SHOW, DROP_VIEW, DROP_VIEWS)


class EpisodeEvents:
    """One episode's schedule, played on a scene (a ``fetch_scene.FetchScene``), and the views it dropped."""

    def __init__(self, events: Sequence[Event] = ()):
        self.events = tuple(sorted(events, key=lambda e: (e.step, FIRE_ORDER.index(e.kind), e)))
        self.dropped_views: set[str] = set()

    def fire(self, scene, step: int) -> None:
        """Apply every event due at ``step`` (the number of control steps taken so far)."""
        for e in self.events:
            if e.step != step:
                continue
            if e.kind == HIDE:
                scene.set_visible(e.target, False)
            elif e.kind == SHOW:
                scene.set_visible(e.target, True)
            elif e.kind == DROP_VIEW:
                self.dropped_views.add(e.target)
            elif e.kind == DROP_VIEWS:
                self.dropped_views.update(VIEWS)
            elif e.kind == MOVE:
                scene.move_object(e.target, e.offset)
            elif e.kind == OCCLUDE:
                xy = scene.object_xy(e.target)
                scene.place_object(OCCLUDER, (xy[0] + e.offset[0], xy[1] + e.offset[1]))
                scene.set_visible(OCCLUDER, True)
