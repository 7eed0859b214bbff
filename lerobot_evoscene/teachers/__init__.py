"""Frozen teachers of the training-only supervision and the cache of their precomputed features."""

from lerobot_evoscene.teachers.base import (
    Teacher,
    TeacherError,
    TeacherGrid,
    make_teacher,
    register_teacher,
    registered_teachers,
    teacher_class,
    view_name,
)
# The built-in teachers register themselves on import; any use of the teachers package imports this first.
from lerobot_evoscene.teachers import hf_depth, sim_geometry, sim_objects  # noqa: F401,E402
from lerobot_evoscene.teachers.cache import TeacherCache, bind_teacher_cache, default_cache_path, precompute_command

__all__ = [
    "Teacher", "TeacherCache", "TeacherError", "TeacherGrid", "bind_teacher_cache", "default_cache_path",
    "make_teacher", "precompute_command", "register_teacher", "registered_teachers", "teacher_class", "view_name",
]
