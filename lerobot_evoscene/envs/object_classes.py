"""Task-object classes per pixel (``teacher.objects.<view>``, see ``lerobot_evoscene.keys``) from MuJoCo's
segmentation render: what the depth teacher misses, a flat goal disc and a cue's colour.

An object's class is the palette colour nearest its current colour, so a lamp that turns from red to blue
changes class, and one that goes out (hidden) leaves the map. The cover is its own class whatever its colour.
"""

from __future__ import annotations

import numpy as np

from lerobot_evoscene.envs.events import OCCLUDER
from lerobot_evoscene.envs.tasks import BLUE, GREEN, GREY, RED, YELLOW
from lerobot_evoscene.keys import OBJECT_CLASSES

PALETTE = {"red": RED, "green": GREEN, "blue": BLUE, "yellow": YELLOW, "grey": GREY}
COVER = "cover"
assert (*PALETTE, COVER) == OBJECT_CLASSES, "keys.OBJECT_CLASSES and the palette name the same classes in order"


def geom_classes(scene) -> np.ndarray:
    """(ngeom,) class per geom of the scene's current model: 0 for anything but a task object, else 1 + the
    index into OBJECT_CLASSES (the layout of the recorded maps)."""
    model = scene.model
    out = np.zeros(model.ngeom, dtype=np.int32)
    rgb = np.array([c[:3] for c in PALETTE.values()])
    for name in scene.spec.object_names():
        for g in scene.object_geoms(name):
            if name == OCCLUDER:
                out[g] = OBJECT_CLASSES.index(COVER) + 1
            else:
                out[g] = int(np.argmin(((rgb - model.geom_rgba[g, :3]) ** 2).sum(axis=1))) + 1
    return out


def object_class_map(classes: np.ndarray, geom_ids: np.ndarray) -> np.ndarray:
    """(R, R) geom ids of a segmentation render (-1: none) and `geom_classes` -> (R, R) float32 classes (0: no
    task object)."""
    return np.where(geom_ids >= 0, classes[np.clip(geom_ids, 0, None)], 0).astype(np.float32)
