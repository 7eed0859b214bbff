"""Dataset key names and the conventions of the teacher data, in one place.

Policy inputs follow LeRobot's names (``observation.images.<view>``, ``observation.state``, ``action``).
Teacher data (depth and camera geometry, for training-time supervision only) lives under keys that do
not start with ``observation.``, so LeRobot never feeds it to a policy; the suite's recorder stores it
beside the dataset (``lerobot_evoscene.data.teacher_data``) so that training never loads it.

Conventions of the teacher data:

- ``teacher.depth.<view>``: float32 (H, W), metric depth along the camera's optical axis (z-depth, not
  ray length) in metres, same pixel grid as the RGB frame. Values are clipped to ``DEPTH_MAX_M``; pixels
  that see nothing (sky, far plane) read exactly ``DEPTH_MAX_M``.
- ``teacher.intrinsics.<view>``: float32 (9,), the row-major 3x3 pinhole matrix K in pixels, OpenCV
  convention (pixel centres at integer coordinates, so the principal point of an undistorted W x H image
  is ((W - 1) / 2, (H - 1) / 2)): ``[u, v, 1]^T ~ K @ [x, y, z]^T`` for a point in camera coordinates.
- ``teacher.extrinsics.<view>``: float32 (16,), the row-major 4x4 camera-to-world transform T_wc in the
  OpenCV camera convention (x right, y down, z forward): ``p_world = T_wc @ [p_cam, 1]``. MuJoCo cameras
  look along -z with y up; the conversion flips their y and z axes.
- ``teacher.objects.<view>`` (recorded with ``--teacher-objects``): float32 (H, W), the task-object class of
  each pixel from the simulator's segmentation render, same pixel grid as the RGB frame: 0 where no task
  object shows (table, floor, robot, background), ``i`` where a pixel shows an object of class
  ``OBJECT_CLASSES[i - 1]``. Hidden objects show nowhere. What depth misses is here: a flat goal disc, and the
  colour of a cue.
"""

from __future__ import annotations

VIEWS: tuple[str, ...] = ("head", "wrist", "external")

STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
TEACHER_PREFIX = "teacher."

# Layout of the suite's vectors (Fetch robot). Velocities are displacements per control step (x dt), as in
# gymnasium-robotics' Fetch observations; fingers are the two finger slide joints (0 closed, 0.05 open).
STATE_NAMES: tuple[str, ...] = (
    "grip_x", "grip_y", "grip_z",
    "finger_r", "finger_l",
    "grip_dx", "grip_dy", "grip_dz",
    "finger_r_d", "finger_l_d",
)  # fmt: skip
ACTION_NAMES: tuple[str, ...] = ("dx", "dy", "dz", "gripper")  # displacement x 0.05 m; gripper > 0 opens
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)

# Far clip for teacher depth: the scene fits in 3 m, so anything beyond is background.
DEPTH_MAX_M = 10.0

# Task-object classes of `teacher.objects.<view>`: an object's current colour names its class (the suite's
# objects are told apart by colour: a green goal, a red or blue cue), the cover its own.
OBJECT_CLASSES: tuple[str, ...] = ("red", "green", "blue", "yellow", "grey", "cover")

# Meta-World recordings use LeRobot's single-camera key.
METAWORLD_IMAGE_KEY = "observation.image"


def _check_view(view: str) -> str:
    if view not in VIEWS:
        raise ValueError(f"Unknown view {view!r}; valid views are {list(VIEWS)}.")
    return view


def image_key(view: str) -> str:
    return f"{IMAGE_PREFIX}{_check_view(view)}"


def teacher_column(kind: str, view: str) -> str:
    """`teacher.<kind>.<view>` for any camera name (other datasets name their cameras freely)."""
    return f"{TEACHER_PREFIX}{kind}.{view}"


def depth_key(view: str) -> str:
    return teacher_column("depth", _check_view(view))


def intrinsics_key(view: str) -> str:
    return teacher_column("intrinsics", _check_view(view))


def extrinsics_key(view: str) -> str:
    return teacher_column("extrinsics", _check_view(view))


def objects_key(view: str) -> str:
    return teacher_column("objects", _check_view(view))


def teacher_keys(views: tuple[str, ...] = VIEWS) -> list[str]:
    return [k for v in views for k in (depth_key(v), intrinsics_key(v), extrinsics_key(v))]


def env_pixels_key(view: str) -> str:
    """Key of a view inside the env observation, as LeRobot's ``preprocess_observation`` reads it."""
    return f"pixels/{_check_view(view)}"
