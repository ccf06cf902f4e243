"""LLFF poses_bounds.npy: the bundled fern scene (its geometry proves the axis convention),
image-folder choice and focal scaling, round trips, errors naming the file."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import torchcam3d
from torchcam3d.cameras import PinholeCamera
from torchcam3d.cameras.conventions import blender_to_cam_from_world
from torchcam3d.io.llff import LLFFScene, llff_image_files, read_llff, write_llff

FERN = Path(torchcam3d.__file__).resolve().parent / "data" / "llff_fern"
F_FULL = 3260.526332878   # the stored full-resolution focal of fern, pixels (rounded)


@pytest.fixture(scope="module")
def fern8() -> LLFFScene:
    return read_llff(FERN, factor=8)


def test_read_fern_images_8(fern8):
    cams = fern8.cameras
    assert isinstance(cams, PinholeCamera) and len(cams) == 20 == len(fern8.image_paths)
    assert (cams.height, cams.width) == (378, 504)  # 3024 x 4032 / 8
    assert [p.name for p in fern8.image_paths] == [f"image{i:03d}.png" for i in range(20)]
    assert fern8.image_folder == FERN / "images_8"
    raw = np.load(FERN / "poses_bounds.npy")
    assert np.array_equal(fern8.poses_bounds, raw) and fern8.path == FERN / "poses_bounds.npy"
    f = torch.as_tensor(raw[:, 14], dtype=torch.float64)
    assert torch.equal(cams.fx, f / 8) and torch.equal(cams.fy, f / 8)  # 504/4032 = 1/8 exactly
    assert abs(cams.fx[0].item() - F_FULL / 8) < 1e-6
    assert torch.all(cams.cx == 252.0) and torch.all(cams.cy == 189.0)
    assert torch.equal(fern8.bounds, torch.as_tensor(raw[:, 15:], dtype=torch.float64))
    assert cams.distortion is None


def test_read_fern_images_16_same_poses(fern8):
    s16 = read_llff(FERN, factor=16, dtype=torch.float32, learn_pose=True)
    assert (s16.cameras.height, s16.cameras.width) == (189, 252)
    assert s16.image_paths[0].name == "IMG_4026.png" and s16.image_paths[-1].name == "IMG_4045.png"
    assert s16.cameras.dtype == torch.float32 and s16.cameras.delta.requires_grad
    torch.testing.assert_close(s16.cameras.fx.double(), fern8.cameras.fx / 2, rtol=1e-6, atol=0)
    torch.testing.assert_close(s16.cameras.cam_from_world.double(),
                               fern8.cameras.cam_from_world, rtol=0, atol=1e-5)


def test_read_from_npy_path_and_explicit_folder(fern8):
    a = read_llff(FERN / "poses_bounds.npy", images="images_8")
    b = read_llff(FERN, images=FERN / "images_8")
    for s in (a, b):
        assert s.image_paths == fern8.image_paths
        assert torch.equal(s.cameras.K, fern8.cameras.K)


def test_no_images_uses_the_stored_size_over_factor():
    full = read_llff(FERN, images=None)
    assert (full.cameras.height, full.cameras.width) == (3024, 4032) and full.image_paths == []
    assert full.image_folder is None
    four = read_llff(FERN, factor=4, images=None)
    assert (four.cameras.height, four.cameras.width) == (756, 1008)
    assert torch.equal(four.cameras.fx, full.cameras.fx / 4)
    with pytest.raises(ValueError, match=r"3024x4032 \(h x w\) is not divisible by factor=5"):
        read_llff(FERN, factor=5, images=None)


def test_fern_matches_nerf_load_llff_opengl_poses(fern8):
    """NeRF's load_llff: poses = [c1, -c0, c2, t] (OpenGL camera-to-world), focal = f / factor."""
    m = torch.as_tensor(fern8.poses_bounds[:, :15].reshape(20, 3, 5), dtype=torch.float64)
    gl = torch.stack((m[..., 1], -m[..., 0], m[..., 2], m[..., 3]), dim=-1)
    gl = torch.cat((gl, torch.tensor([0.0, 0, 0, 1], dtype=torch.float64).expand(20, 1, 4)), 1)
    assert torch.equal(fern8.cameras.cam_from_world, blender_to_cam_from_world(gl))


# ------------------------------------------------------------------ geometry of the real data


def test_fern_cameras_face_one_way(fern8):
    """A forward-facing capture: every optical axis within 15 degrees of the mean one, and every
    camera centre within a few units of the others (handheld, 17-80 units from the scene)."""
    cams = fern8.cameras
    axes = cams.cam_from_world[:, 2, :3]  # the camera's +z in world coordinates
    mean = axes.mean(0) / axes.mean(0).norm()
    assert torch.rad2deg(torch.acos((axes @ mean).clamp(max=1))).max() < 15.0
    spread = (cams.centers - cams.centers.mean(0)).norm(dim=-1).max()
    assert spread < 0.5 * fern8.bounds[:, 0].min()


def test_fern_scene_between_bounds_in_front_of_every_camera(fern8):
    """The points at depth near..far on each optical axis are in front of every other camera,
    inside its image, at a depth within its own bounds (with 25 % slack)."""
    cams, bounds = fern8.cameras, fern8.bounds
    axes = cams.cam_from_world[:, 2, :3]
    s = torch.linspace(0, 1, 6, dtype=torch.float64)
    depth = bounds[:, :1] + s * (bounds[:, 1:] - bounds[:, :1])            # (N, 6)
    points = (cams.centers[:, None] + depth[..., None] * axes[:, None]).reshape(-1, 3)
    pixels, z = cams.project(points)                                       # (N, 6N, ...)
    assert torch.all(z > 0)
    assert torch.all((pixels[..., 0] > 0) & (pixels[..., 0] < cams.width))
    assert torch.all((pixels[..., 1] > 0) & (pixels[..., 1] < cams.height))
    near, far = bounds[:, :1].min(), bounds[:, 1:].max()
    assert torch.all((z > 0.75 * near) & (z < 1.25 * far))


def _fundamental(T1: torch.Tensor, T2: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    T = T2 @ torch.linalg.inv(T1)
    R, t = T[:3, :3], T[:3, 3]
    tx = torch.zeros(3, 3, dtype=T.dtype)
    tx[0, 1], tx[0, 2], tx[1, 2] = -t[2], t[1], -t[0]
    tx = tx - tx.T
    Ki = torch.linalg.inv(K)
    return Ki.T @ tx @ R @ Ki


def _sampson(F: torch.Tensor, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    h1 = torch.cat((x1, torch.ones_like(x1[:, :1])), 1)
    h2 = torch.cat((x2, torch.ones_like(x2[:, :1])), 1)
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    num = (h2 * Fx1).sum(1) ** 2
    return (num / (Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)).sqrt()


def _matches(cv2, path1: Path, path2: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """SIFT matches with Lowe's ratio test, torchcam3d pixels (OpenCV's + 0.5)."""
    sift = cv2.SIFT_create(1000)
    k1, d1 = sift.detectAndCompute(cv2.imread(str(path1), cv2.IMREAD_GRAYSCALE), None)
    k2, d2 = sift.detectAndCompute(cv2.imread(str(path2), cv2.IMREAD_GRAYSCALE), None)
    good = [a for a, b in cv2.BFMatcher().knnMatch(d1, d2, k=2) if a.distance < 0.7 * b.distance]
    x1 = torch.tensor([k1[m.queryIdx].pt for m in good], dtype=torch.float64) + 0.5
    x2 = torch.tensor([k2[m.trainIdx].pt for m in good], dtype=torch.float64) + 0.5
    return x1, x2


@pytest.mark.parametrize("i, j", [(0, 19), (3, 4), (5, 15)])
def test_fern_image_matches_obey_the_poses(fern8, i, j):
    """Features matched between two real fern photos lie on the epipolar lines of the read
    poses (median Sampson distance well under a pixel), triangulate between the bounds, and
    reproject inside the other images. Reading the LLFF columns as OpenGL's (a 90-degree roll
    of every camera) fails the same test by more than 5 pixels: it catches a wrong reorder."""
    cv2 = pytest.importorskip("cv2")
    from torchcam3d.geometry import triangulate

    cams = fern8.cameras
    x1, x2 = _matches(cv2, fern8.image_paths[i], fern8.image_paths[j])
    assert len(x1) > 50
    T = cams.cam_from_world
    err = _sampson(_fundamental(T[i], T[j], cams.K[0]), x1, x2)
    assert err.median() < 0.6 and (err < 2.0).double().mean() > 0.8

    m = torch.as_tensor(fern8.poses_bounds[:, :15].reshape(20, 3, 5)[:, :, :4])
    as_gl = blender_to_cam_from_world(
        torch.cat((m, torch.tensor([0.0, 0, 0, 1], dtype=m.dtype).expand(20, 1, 4)), 1))
    wrong = _sampson(_fundamental(as_gl[i], as_gl[j], cams.K[0]), x1, x2)
    assert wrong.median() > 5.0

    inl = err < 2.0
    pair = cams[[i, j]]
    result = triangulate(pair, torch.stack((x1[inl], x2[inl])))
    assert result.valid.double().mean() > 0.95
    X = result.points_world[result.valid]
    pixels, z = cams.project(X)
    near, far = fern8.bounds[[i, j], 0].min(), fern8.bounds[[i, j], 1].max()
    zi = z[[i, j]]
    assert ((zi > 0.9 * near) & (zi < 1.1 * far)).double().mean() > 0.95
    inside = (z > 0) & (pixels[..., 0] > 0) & (pixels[..., 0] < cams.width) \
        & (pixels[..., 1] > 0) & (pixels[..., 1] < cams.height)
    assert inside.double().mean() > 0.85


# ------------------------------------------------------------------ writing


def test_write_round_trip(fern8, tmp_path):
    out = write_llff(tmp_path, fern8.cameras, fern8.bounds, factor=8)
    assert out == tmp_path / "poses_bounds.npy"
    written = np.load(out)
    assert written.shape == (20, 17) and written.dtype == np.float64
    np.testing.assert_allclose(written, fern8.poses_bounds, rtol=0, atol=1e-12)
    assert np.array_equal(written[:, [4, 9, 14, 15, 16]], fern8.poses_bounds[:, [4, 9, 14, 15, 16]])
    back = read_llff(tmp_path, images=FERN / "images_8")
    assert torch.equal(back.cameras.K, fern8.cameras.K)
    torch.testing.assert_close(back.cameras.cam_from_world, fern8.cameras.cam_from_world,
                               rtol=0, atol=1e-13)


def test_write_refuses_what_llff_cannot_hold(fern8, tmp_path):
    cams = fern8.cameras
    K = cams.K.clone()
    K[:, 1, 1] *= 1.01
    with pytest.raises(ValueError, match="fx != fy"):
        write_llff(tmp_path, PinholeCamera(K=K, cam_from_world=cams.cam_from_world,
                                           height=cams.height, width=cams.width), fern8.bounds)
    K = cams.K.clone()
    K[:, 0, 2] += 3.0
    with pytest.raises(ValueError, match="principal point at the image centre"):
        write_llff(tmp_path, PinholeCamera(K=K, cam_from_world=cams.cam_from_world,
                                           height=cams.height, width=cams.width), fern8.bounds)
    dist = torch.zeros(20, 4, dtype=torch.float64)
    dist[:, 0] = 0.1
    with pytest.raises(ValueError, match="no distortion"):
        write_llff(tmp_path, PinholeCamera(K=cams.K, cam_from_world=cams.cam_from_world,
                                           height=cams.height, width=cams.width,
                                           distortion=dist), fern8.bounds)
    with pytest.raises(ValueError, match=r"bounds must have shape \(20, 2\)"):
        write_llff(tmp_path, cams, fern8.bounds[:5])
    with pytest.raises(ValueError, match="0 < near <= far"):
        write_llff(tmp_path, cams, fern8.bounds.flip(-1))


# ------------------------------------------------------------------ folders and bad inputs


def _scene(tmp_path: Path, arr: np.ndarray | None = None) -> Path:
    """A copy of fern at factor 16 (images_16/ and, unless given, the real poses_bounds)."""
    shutil.copytree(FERN / "images_16", tmp_path / "images_16")
    np.save(tmp_path / "poses_bounds.npy", np.load(FERN / "poses_bounds.npy") if arr is None
            else arr)
    return tmp_path


def test_non_image_files_are_skipped(tmp_path):
    folder = _scene(tmp_path)
    (folder / "images_16" / "notes.txt").write_text("not an image")
    (folder / "images_16" / "sub.png").mkdir()
    (folder / "images_16" / ".DS_Store").write_bytes(b"\0")
    scene = read_llff(folder, factor=16)
    assert len(scene.image_paths) == 20 and all(p.suffix == ".png" for p in scene.image_paths)
    names = [p.name for p in llff_image_files(folder / "images_16")]
    assert names == sorted(names) and "notes.txt" not in names and "sub.png" not in names


def test_missing_image_folder_lists_the_found_ones():
    with pytest.raises(FileNotFoundError, match=r"no image folder images/ .*'images_16', 'images_8'"):
        read_llff(FERN)
    with pytest.raises(FileNotFoundError, match="images_4/"):
        read_llff(FERN, factor=4)
    with pytest.raises(ValueError, match="not both"):
        read_llff(FERN, factor=8, images="images_8")
    with pytest.raises(ValueError, match="factor must be a positive integer"):
        read_llff(FERN, factor=0)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="poses_bounds.npy does not exist"):
        read_llff(tmp_path, images=None)


def test_wrong_shape_names_file(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    folder = _scene(tmp_path, arr[:, :15])
    with pytest.raises(ValueError, match=r"poses_bounds\.npy: poses_bounds must have shape \(N, 17\)"):
        read_llff(folder, factor=16)


def test_not_an_npy_file(tmp_path):
    (tmp_path / "poses_bounds.npy").write_text("hello")
    with pytest.raises(ValueError, match=r"poses_bounds\.npy: not a readable \.npy"):
        read_llff(tmp_path, images=None)


def test_non_rigid_row_names_file_and_row(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    arr[3, 0] *= 1.5  # R[0, 0] of row 3
    folder = _scene(tmp_path, arr)
    with pytest.raises(ValueError, match=r"poses_bounds\.npy: row 3: .*not a rigid transform"):
        read_llff(folder, factor=16)


def test_count_mismatch_names_file(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    folder = _scene(tmp_path, arr[:19])
    with pytest.raises(ValueError, match=r"poses_bounds\.npy: 19 poses but 20 images"):
        read_llff(folder, factor=16)


def test_aspect_ratio_mismatch_names_file(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    arr[:, [4, 9]] = arr[:, [9, 4]]  # a portrait h, w for landscape images
    folder = _scene(tmp_path, arr)
    with pytest.raises(ValueError, match=r"poses_bounds\.npy: images in .* are 189x252 .*not a "
                                         r"scaled copy of the stored 4032x3024"):
        read_llff(folder, factor=16)


def test_a_one_pixel_rounding_is_accepted(tmp_path):
    """A size that is a scaled copy up to rounding (3023 / 16 = 188.9 -> 189) is accepted; each
    axis gets its own scale so the resampled pixel grid is exact."""
    arr = np.load(FERN / "poses_bounds.npy")
    arr[:, 4] = 3023.0
    cams = read_llff(_scene(tmp_path, arr), factor=16).cameras
    assert math.isclose(cams.fy[0].item(), arr[0, 14] * 189 / 3023, rel_tol=1e-15)
    assert math.isclose(cams.fx[0].item(), arr[0, 14] / 16, rel_tol=1e-15)


def test_stored_sizes_must_agree(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    arr[7, 4] = 3000.0
    with pytest.raises(ValueError, match=r"row 7 stores image size 3000x4032"):
        read_llff(_scene(tmp_path, arr), factor=16)


def test_bad_bounds(tmp_path):
    arr = np.load(FERN / "poses_bounds.npy")
    arr[2, 15] = -1.0
    with pytest.raises(ValueError, match=r"row 2 has bounds near=-1"):
        read_llff(_scene(tmp_path, arr), factor=16)


def test_images_of_different_sizes(tmp_path):
    folder = _scene(tmp_path)
    shutil.copy(FERN / "images_8" / "image000.png", folder / "images_16" / "IMG_4030.png")
    with pytest.raises(ValueError, match=r"IMG_4030\.png: image size 378x504 differs"):
        read_llff(folder, factor=16)
