"""The video decoder choice: torchcodec and pyav decode a recorded suite dataset to the same frames, and the
one place that chooses falls back to pyav with one short line instead of LeRobot's traceback."""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

from lerobot_evoscene.keys import VIEWS, image_key  # noqa: E402
from lerobot_evoscene.data.record_suite import record_suite_report  # noqa: E402
from lerobot_evoscene.data.video import BACKENDS, video_backend  # noqa: E402

RES = 32
# Measured max |pyav - torchcodec| over every frame of every view of this dataset: 0.0 (bit-identical; pyav's
# bundled FFmpeg vs. Debian 12's FFmpeg 5.1 under torchcodec 0.11). AV1 decoding is bit-exact by spec; the
# tolerance leaves room for one-level rounding differences of the YUV->RGB conversion in other FFmpeg builds.
ATOL = 1.5 / 255


@pytest.fixture(scope="module")
def suite_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("vb") / "reach"
    report = record_suite_report(root, "local/test_vb", "reach", episodes=2, seed=3, resolution=RES, teacher=False)
    return root, report


def _frames(root, backend: str, indices: list[int]) -> dict[int, dict]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test_vb", root=root, video_backend=backend)
    assert ds._video_backend == backend
    return {i: ds[i] for i in indices}


def test_video_backend_is_one_of_the_two_and_cached():
    assert video_backend() in BACKENDS
    assert video_backend() is video_backend()


def test_fallback_is_pyav_with_one_short_line(monkeypatch, caplog):
    if importlib.util.find_spec("torchcodec") is None:
        pytest.skip("torchcodec is not installed: nothing to fail loading")
    real_import = importlib.import_module

    def failing_import(name, *args, **kwargs):
        if name == "torchcodec":
            raise OSError("Could not load libtorchcodec. Likely causes: FFmpeg is not properly installed ...")
        return real_import(name, *args, **kwargs)

    video_backend.cache_clear()
    try:
        monkeypatch.setattr(importlib, "import_module", failing_import)
        with caplog.at_level(logging.WARNING):
            assert video_backend() == "pyav"
    finally:
        monkeypatch.undo()
        video_backend.cache_clear()
    records = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.name for r in records] == ["lerobot_evoscene.data.video"]  # LeRobot's traceback is silenced
    msg = records[0].getMessage()
    assert "\n" not in msg and "pyav" in msg and "apt-get install ffmpeg" in msg
    assert not logging.getLogger("lerobot.utils.import_utils").disabled


@pytest.mark.slow
def test_torchcodec_and_pyav_decode_the_same_frames(suite_ds):
    root, report = suite_ds
    if video_backend() == "pyav":
        pytest.skip("torchcodec cannot load FFmpeg's shared libraries here (install ffmpeg); only pyav decodes")
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    ep1 = int(LeRobotDatasetMetadata("local/test_vb", root=root).episodes[1]["dataset_from_index"])
    # First, middle and last frames of both episodes (one video file per camera holds both, so the second
    # episode's frames are read at an offset into the file).
    indices = sorted({0, 1, ep1 // 2, ep1 - 1, ep1, ep1 + 1, report.frames - 1})
    pyav = _frames(root, "pyav", indices)
    tc = _frames(root, "torchcodec", indices)
    worst = 0.0
    for i in indices:
        assert pyav[i]["index"].item() == tc[i]["index"].item() == i
        assert pyav[i]["timestamp"].item() == pytest.approx(tc[i]["timestamp"].item())
        for v in VIEWS:
            a, b = pyav[i][image_key(v)], tc[i][image_key(v)]
            assert a.shape == b.shape == (3, RES, RES) and a.dtype == b.dtype == torch.float32
            assert a.std() > 0.02  # real images, not black frames
            worst = max(worst, (a - b).abs().max().item())
    assert worst <= ATOL, f"pyav and torchcodec frames differ by up to {worst:.4f} (> {ATOL:.4f})"
    # Frames a few steps apart differ far beyond the tolerance (the arm moves), so a decoder returning a
    # neighbouring frame would be caught.
    assert max((pyav[0][image_key(v)] - pyav[ep1 // 2][image_key(v)]).abs().max().item() for v in VIEWS) > 10 * ATOL
