"""The one choice of video decoder for reading datasets: torchcodec where it loads, pyav otherwise.

torchcodec decodes our AV1 dataset videos about 2x faster than pyav on CPU, so it is used wherever it imports
and finds FFmpeg's shared libraries. The choice is LeRobot's own default
(`lerobot.utils.import_utils.get_safe_default_video_backend`): the presets leave ``dataset.video_backend``
unset, so lerobot-train makes the same choice as this package's own readers. This wrapper only replaces
LeRobot's long warning traceback on the fallback with one line saying how to fix it.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import warnings

logger = logging.getLogger(__name__)

BACKENDS = ("torchcodec", "pyav")
FFMPEG_HINT = (
    "install FFmpeg's shared libraries (e.g. `apt-get install ffmpeg` on Debian/Ubuntu, or conda's ffmpeg)"
)


@functools.cache
def video_backend() -> str:
    """'torchcodec' when torchcodec imports and loads its FFmpeg libraries, else 'pyav' (cached)."""
    from lerobot.utils import import_utils

    lerobot_logger = logging.getLogger(import_utils.__name__)
    was_disabled = lerobot_logger.disabled
    lerobot_logger.disabled = True  # its fallback warning carries the whole FFmpeg load traceback
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            backend = import_utils.get_safe_default_video_backend()
    finally:
        lerobot_logger.disabled = was_disabled
    if backend != "torchcodec":
        if importlib.util.find_spec("torchcodec") is None:
            logger.warning("torchcodec is not installed: decoding dataset videos with pyav (slower).")
        else:
            logger.warning(f"torchcodec could not load FFmpeg, decoding dataset videos with pyav (slower); "
                           f"to fix, {FFMPEG_HINT}.")
    return backend
