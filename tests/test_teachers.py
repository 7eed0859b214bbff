"""Teachers: features equal a direct computation from depth and cameras; the precomputed cache equals the
teacher run on the fly; missing or mismatched teacher data fails with the command that fixes it."""

import math

import numpy as np
import pytest
import torch
from helpers import tiny_config
from teacher_data import VIEWS, camera, write_dataset

from lerobot_evoscene.data.precompute_teachers import precompute_teachers
from lerobot_evoscene.data.video import video_backend
from lerobot_evoscene.teachers import TeacherCache, TeacherError, TeacherGrid, make_teacher
from lerobot_evoscene.teachers.sim_geometry import (
    DEPTH_SUBGRID,
    POINT_BASE_PERIOD_M,
    POINT_FREQUENCIES,
    unproject,
)

CAMERAS = [f"observation.images.{v}" for v in VIEWS]


# --- a direct reference, written independently of the torch code -------------------------------------
def _bins(n_in: int, n_out: int) -> list[tuple[int, int]]:
    return [((i * n_in) // n_out, -(-((i + 1) * n_in) // n_out)) for i in range(n_out)]


def ref_depth_features(depth: np.ndarray, grid: int, sub: int = DEPTH_SUBGRID) -> np.ndarray:
    ld = np.log(np.maximum(depth.astype(np.float64), 1e-3))
    n = grid * sub
    cells = np.array([[ld[r0:r1, c0:c1].mean() for c0, c1 in _bins(depth.shape[1], n)]
                      for r0, r1 in _bins(depth.shape[0], n)])
    return np.stack([cells[pi * sub:(pi + 1) * sub, pj * sub:(pj + 1) * sub].ravel()
                     for pi in range(grid) for pj in range(grid)])


def ref_point_features(depth: np.ndarray, k: np.ndarray, t_wc: np.ndarray, grid: int) -> np.ndarray:
    h, w = depth.shape
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    enc = np.zeros((h, w, 3 * 2 * POINT_FREQUENCIES))
    for v in range(h):
        for u in range(w):
            z = float(depth[v, u])
            p_cam = np.array([(u - cx) / fx * z, (v - cy) / fy * z, z])
            p = t_wc[:3, :3] @ p_cam + t_wc[:3, 3]
            feats = []
            for c in range(3):
                for fn in (np.sin, np.cos):
                    feats += [fn(2 * math.pi / POINT_BASE_PERIOD_M * 2**l * p[c]) for l in range(POINT_FREQUENCIES)]
            enc[v, u] = feats
    return np.stack([enc[r0:r1, c0:c1].mean(axis=(0, 1)) for r0, r1 in _bins(h, grid) for c0, c1 in _bins(w, grid)])


def frame_batch(row: dict, keys: list[str]) -> dict:
    return {k: torch.as_tensor(np.asarray(row[k]))[None] for k in keys}


# --- sim geometry --------------------------------------------------------------------------------------
def test_sim_features_equal_direct_computation():
    rng = np.random.default_rng(1)
    grid = TeacherGrid.from_sizes(56)  # 4x4 depth patches, 2x2 3D tokens, over a 24 px frame
    teacher = make_teacher("sim_geometry", grid)
    frames = {}
    for i, v in enumerate(VIEWS):
        k, t = camera(i)
        frames[f"teacher.depth.{v}"] = torch.tensor(rng.uniform(0.3, 4.0, (1, 24, 24)), dtype=torch.float32)
        frames[f"teacher.intrinsics.{v}"] = torch.tensor(k.reshape(1, 9))
        frames[f"teacher.extrinsics.{v}"] = torch.tensor(t.reshape(1, 16))
    out = teacher.features(frames, CAMERAS)
    assert out["depth"].shape == (1, 3, 16, DEPTH_SUBGRID**2) and out["scene"].shape == (1, 3, 4, 36)
    for i, v in enumerate(VIEWS):
        d = frames[f"teacher.depth.{v}"][0].numpy()
        k, t = camera(i)
        np.testing.assert_allclose(out["depth"][0, i].numpy(), ref_depth_features(d, 4), atol=1e-5)
        np.testing.assert_allclose(out["scene"][0, i].numpy(), ref_point_features(d, k, t, 2), atol=1e-5)


def test_unprojected_points_project_back_to_their_pixels():
    k, t = camera(2)
    depth = torch.rand(1, 24, 24, dtype=torch.float64) * 3 + 0.5
    pts = unproject(depth, torch.tensor(k, dtype=torch.float64)[None], torch.tensor(t, dtype=torch.float64)[None])
    t_cw = np.linalg.inv(t.astype(np.float64))
    cam = pts[0].reshape(-1, 3).numpy() @ t_cw[:3, :3].T + t_cw[:3, 3]
    uvw = cam @ k.astype(np.float64).T
    v, u = np.meshgrid(np.arange(24), np.arange(24), indexing="ij")
    np.testing.assert_allclose(uvw[:, 0] / uvw[:, 2], u.ravel(), atol=1e-6)
    np.testing.assert_allclose(uvw[:, 1] / uvw[:, 2], v.ravel(), atol=1e-6)
    np.testing.assert_allclose(cam[:, 2], depth.reshape(-1).numpy(), atol=1e-9)


# --- the precomputed cache -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def teacher_dataset(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("ds") / "teachers_ds", episodes=(5, 4))
    path = precompute_teachers(root, "local/teachers", image_size=56, progress=False)
    return root, path


def test_precomputed_targets_equal_on_the_fly(teacher_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, path = teacher_dataset
    assert path == root / "teachers" / "sim_geometry.safetensors"
    cache = TeacherCache.load(path)
    ds = LeRobotDataset("local/teachers", root=root)
    table = ds.hf_dataset.with_format("numpy")
    teacher = make_teacher("sim_geometry", TeacherGrid.from_sizes(56))
    keys = [c for cam in CAMERAS for c in teacher.required_keys(cam)]
    assert cache.last_index.tolist() == [4] * 5 + [8] * 4
    views = CAMERAS[::-1]  # any subset/order of the cached cameras
    for i in range(len(ds)):
        live = teacher.features(frame_batch(table[i], keys), views)
        for kind in ("depth", "scene"):
            torch.testing.assert_close(cache.targets(torch.tensor([i]), kind, views), live[kind])
    # Key frames t + k, clamped to the episode's last frame (frame 4 ends episode 0, frame 8 episode 1).
    future = cache.targets(torch.tensor([3, 5]), "scene", views, offsets=[1, 2, 6])
    for b, frames in enumerate([(4, 4, 4), (6, 7, 8)]):
        for j, f in enumerate(frames):
            live = teacher.features(frame_batch(table[f], keys), views)["scene"][0]
            torch.testing.assert_close(future[b, j], live)


def test_policy_without_teacher_features_names_the_file_and_command(teacher_dataset, depth_model):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    root, _ = teacher_dataset
    meta = LeRobotDatasetMetadata("local/teachers", root=root)
    with pytest.raises(TeacherError, match=r"(?s)hf_depth.safetensors does not exist.*precompute_teachers "
                                           r"--root .* --repo-id local/teachers --teacher hf_depth"):
        EvoScenePolicy(tiny_config(loss_hooks=["rep"], teacher="hf_depth", teacher_model_path=depth_model),
                       dataset_meta=meta)
    # Features for another grid: the error says what differs and how to recompute.
    with pytest.raises(TeacherError, match=r"(?s)depth_grid is 4 in the file, the config needs 8.*--image-size 112"):
        EvoScenePolicy(tiny_config(loss_hooks=["geo"], image_size=112), dataset_meta=meta)
    policy = EvoScenePolicy(tiny_config(loss_hooks=["geo", "rep", "pred"]), dataset_meta=meta)
    assert all(h._cache is not None for h in policy.loss_hooks.values())


def test_dataset_without_teacher_columns_is_refused(tmp_path):
    root = write_dataset(tmp_path / "plain", episodes=(2,), teacher=False)
    with pytest.raises(TeacherError, match=r"no columns \['teacher.depth.head'.*record_suite.*--teacher hf_depth"):
        precompute_teachers(root, "local/teachers", progress=False)


# --- transformers depth teacher ----------------------------------------------------------------------------
def tiny_depth_model(path) -> str:
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    torch.manual_seed(0)
    backbone = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                            image_size=56, patch_size=14, out_features=["stage1", "stage2", "stage3", "stage4"],
                            reshape_hidden_states=False)
    cfg = DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 32, 32],
                              fusion_hidden_size=16, head_hidden_size=8, patch_size=14)
    DepthAnythingForDepthEstimation(cfg).save_pretrained(str(path))
    return str(path)


@pytest.fixture(scope="module")
def depth_model(tmp_path_factory):
    return tiny_depth_model(tmp_path_factory.mktemp("models") / "depth_model")


def test_hf_depth_teacher_from_a_local_folder(teacher_dataset, depth_model, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    model = depth_model
    root, _ = teacher_dataset
    grid = TeacherGrid.from_sizes(56)
    teacher = make_teacher("hf_depth", grid, model)
    assert teacher.feature_dims(model) == (DEPTH_SUBGRID**2, 32)
    assert not any(p.requires_grad for p in teacher.model.parameters())
    out_path = precompute_teachers(root, "local/teachers", teacher="hf_depth", image_size=56,
                                   teacher_model_path=model, output=tmp_path / "hf.safetensors",
                                   batch_size=4, progress=False)
    cache = TeacherCache.load(out_path)
    assert cache.depth.shape == (9, 3, 16, 4) and cache.scene.shape == (9, 3, 4, 32)
    item = LeRobotDataset("local/teachers", root=root)[6]
    live = teacher.features({k: item[k][None] for k in CAMERAS}, CAMERAS)
    for kind in ("depth", "scene"):
        torch.testing.assert_close(cache.targets(torch.tensor([6]), kind, CAMERAS), live[kind], atol=1e-4, rtol=1e-4)


def test_hf_depth_teacher_needs_a_local_folder(tmp_path):
    with pytest.raises(TeacherError, match="not a local folder.*never downloads"):
        make_teacher("hf_depth", TeacherGrid.from_sizes(56), str(tmp_path / "nowhere"))


# --- a recorded sim-suite frame ------------------------------------------------------------------------------
@pytest.mark.slow
def test_recorded_sim_frame_features_equal_direct_computation(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_evoscene.data.record_suite import record_suite
    from lerobot_evoscene.envs.tasks import TASK_NAMES

    root = record_suite(tmp_path / "sim", "local/sim", TASK_NAMES[0], episodes=1, resolution=32)
    path = precompute_teachers(root, "local/sim", image_size=56, progress=False)
    cache = TeacherCache.load(path)
    from lerobot_evoscene.data.teacher_data import read_columns

    n = LeRobotDataset("local/sim", root=root, video_backend=video_backend()).num_frames
    data = read_columns(root, [f"teacher.{k}.{v}" for k in ("depth", "intrinsics", "extrinsics") for v in VIEWS])
    for i in (0, n // 2):
        row = {k: t[i].numpy() for k, t in data.items()}
        for j, v in enumerate(VIEWS):
            d = np.asarray(row[f"teacher.depth.{v}"])
            k = np.asarray(row[f"teacher.intrinsics.{v}"]).reshape(3, 3)
            t = np.asarray(row[f"teacher.extrinsics.{v}"]).reshape(4, 4)
            assert abs(k[0, 1]) < 1e-6  # the reference assumes no skew
            idx = torch.tensor([int(row["index"])])
            np.testing.assert_allclose(cache.targets(idx, "depth", [CAMERAS[j]])[0, 0].numpy(),
                                       ref_depth_features(d, 4), atol=1e-5)
            np.testing.assert_allclose(cache.targets(idx, "scene", [CAMERAS[j]])[0, 0].numpy(),
                                       ref_point_features(d, k, t, 2), atol=1e-4)


def test_a_truncated_teacher_cache_names_the_file_and_the_command(teacher_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    root, path = teacher_dataset
    cut = tmp_path / "sim_geometry.safetensors"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    meta = LeRobotDatasetMetadata("local/teachers", root=root)
    with pytest.raises(TeacherError, match=rf"(?s){cut} cannot be read .*damaged.*precompute_teachers --root "):
        EvoScenePolicy(tiny_config(loss_hooks=["geo"], teacher_cache=str(cut)), dataset_meta=meta)
