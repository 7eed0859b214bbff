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
from lerobot_evoscene.teachers.cache import TeacherCache, bind_teacher_cache, default_cache_path, precompute_command

__all__ = [
    "Teacher", "TeacherCache", "TeacherError", "TeacherGrid", "bind_teacher_cache", "default_cache_path",
    "make_teacher", "precompute_command", "register_teacher", "registered_teachers", "teacher_class", "view_name",
]
