"""COLMAP text models: parsing, every camera model against its reference formula, round trips."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchcam3d.cameras import FisheyeCamera, PinholeCamera
from torchcam3d.io.colmap import (
    COLMAP_MODELS,
    ColmapCamera,
    camera_to_colmap,
    colmap_to_camera,
    read_cameras_txt,
    read_colmap_model,
    read_images_txt,
    write_cameras_txt,
    write_colmap_model,
    write_images_txt,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "cameras" / "colmap"


def _points_cam(generator, n=30):
    xy = (torch.rand(n, 2, generator=generator, dtype=torch.float64) - 0.5) * 0.8
    z = 1.0 + torch.rand(n, 1, generator=generator, dtype=torch.float64)
    return torch.cat((xy * z, z), dim=-1)


def _colmap_reference(c: ColmapCamera, points_cam: torch.Tensor) -> torch.Tensor:
    """COLMAP's own model formulas (colmap/sensor/models.h), written out per model."""
    x, y = (points_cam[:, :2] / points_cam[:, 2:]).unbind(-1)
    p = c.params
    if c.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        k1 = p[3] if len(p) > 3 else 0.0
        k2 = p[4] if len(p) > 4 else 0.0
        p1 = p2 = 0.0
    else:
        fx, fy, cx, cy = p[:4]
        k1, k2 = (p[4], p[5]) if len(p) > 4 else (0.0, 0.0)
        p1, p2 = (p[6], p[7]) if len(p) > 4 else (0.0, 0.0)
    r2 = x * x + y * y
    radial = k1 * r2 + k2 * r2 * r2
    du = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dv = y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    return torch.stack((fx * (x + du) + cx, fy * (y + dv) + cy), dim=-1)


def test_read_cameras_txt_fixture():
    cams = read_cameras_txt(DATA / "cameras.txt")
    assert list(cams) == [1, 2, 3, 4, 5, 6, 7]
    assert cams[1] == ColmapCamera(1, "SIMPLE_PINHOLE", 3072, 2304, (2559.81, 1536.0, 1152.0))
    assert cams[7].model == "FULL_OPENCV" and len(cams[7].params) == 12
    assert cams[3].params[0] == 1650.3399999999999


def test_read_images_txt_fixture():
    images = read_images_txt(DATA / "images.txt")
    assert list(images) == [1, 2, 3, 4, 5, 6, 7, 8]
    assert images[1].points2d.shape == (3, 2) and images[1].point3d_ids.tolist() == [58396, 59027, -1]
    assert images[2].points2d.shape == (0, 2)  # empty POINTS2D line
    assert images[3].name == "left/000001.png" and images[3].camera_id == 2
    assert images[1].q_wxyz == (0.851773, 0.0165051, 0.503764, -0.142941)


def test_quaternion_convention_matches_scipy():
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    im = read_images_txt(DATA / "images.txt")[1]
    qw, qx, qy, qz = im.q_wxyz
    ref = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()  # scipy is scalar-last
    T = im.cam_from_world()
    np.testing.assert_allclose(T[:3, :3].numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3].numpy(), im.t)


@pytest.mark.parametrize("camera_id", [1, 2, 3, 4, 5])
def test_pinhole_models_match_colmap_formulas(camera_id, generator):
    c = read_cameras_txt(DATA / "cameras.txt")[camera_id]
    cam = colmap_to_camera(c)
    assert isinstance(cam, PinholeCamera)
    pts = _points_cam(generator)
    pixels = cam.project_cam(pts[None])
    torch.testing.assert_close(pixels[0], _colmap_reference(c, pts), rtol=0, atol=1e-9)


def test_full_opencv_matches_cv2(generator):
    cv2 = pytest.importorskip("cv2")
    c = read_cameras_txt(DATA / "cameras.txt")[7]
    fx, fy, cx, cy, *dist = c.params
    K_cv = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])  # COLMAP -> OpenCV pixels
    pts = _points_cam(generator)
    ref, _ = cv2.projectPoints(pts.numpy(), np.zeros(3), np.zeros(3), K_cv, np.array(dist))
    ours = colmap_to_camera(c).project_cam(pts[None])[0]
    np.testing.assert_allclose(ours.numpy() - 0.5, ref[:, 0], rtol=0, atol=1e-9)


def test_opencv_fisheye_matches_cv2(generator):
    cv2 = pytest.importorskip("cv2")
    c = read_cameras_txt(DATA / "cameras.txt")[6]
    fx, fy, cx, cy, *dist = c.params
    K_cv = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])
    pts = _points_cam(generator)
    ref, _ = cv2.fisheye.projectPoints(pts.numpy()[None], np.zeros(3), np.zeros(3), K_cv,
                                       np.array(dist))
    cam = colmap_to_camera(c)
    assert isinstance(cam, FisheyeCamera)
    np.testing.assert_allclose(cam.project_cam(pts[None])[0].numpy() - 0.5, ref[0], atol=1e-9)


def test_read_colmap_model_groups_by_camera():
    model = read_colmap_model(DATA)
    assert sorted(model.cameras) == [1, 2, 3, 4, 5, 6, 7]
    assert len(model.cameras[1]) == 2 and model.image_ids[1] == [1, 2]
    assert model.image_names[1] == ["P1180141.JPG", "P1180142.JPG"]
    im = model.images[2]
    torch.testing.assert_close(model.cameras[1].cam_from_world[1], im.cam_from_world())
    assert model.cameras[1].dtype == torch.float64


def test_text_camera_text_round_trip_is_exact(tmp_path):
    model = read_colmap_model(DATA)
    write_colmap_model(tmp_path, model.cameras, model.image_names,
                       models={k: c.model for k, c in model.colmap_cameras.items()},
                       image_ids=model.image_ids)
    again = read_cameras_txt(tmp_path / "cameras.txt")
    assert again == model.colmap_cameras  # every parameter bit for bit
    images = read_images_txt(tmp_path / "images.txt")
    for image_id, im in model.images.items():
        new = images[image_id]
        assert (new.name, new.camera_id, new.t) == (im.name, im.camera_id, im.t)
        q = torch.tensor(im.q_wxyz, dtype=torch.float64)
        q = q / q.norm() * torch.sign(q[0])
        torch.testing.assert_close(torch.tensor(new.q_wxyz, dtype=torch.float64), q, atol=1e-15,
                                   rtol=0)


def test_write_then_read_text_identical_numbers(tmp_path):
    cams = read_cameras_txt(DATA / "cameras.txt")
    images = read_images_txt(DATA / "images.txt")
    write_cameras_txt(tmp_path / "cameras.txt", cams)
    write_images_txt(tmp_path / "images.txt", images)
    assert read_cameras_txt(tmp_path / "cameras.txt") == cams
    back = read_images_txt(tmp_path / "images.txt")
    for k, im in images.items():
        assert back[k].q_wxyz == im.q_wxyz and back[k].t == im.t
        assert torch.equal(back[k].points2d, im.points2d)
        assert torch.equal(back[k].point3d_ids, im.point3d_ids)


def test_camera_to_colmap_picks_smallest_exact_model():
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=torch.float64)
    d = torch.zeros(5, dtype=torch.float64)
    assert camera_to_colmap(PinholeCamera(K=K, height=480, width=640)).model == "SIMPLE_PINHOLE"
    d[0] = 0.1
    cam = PinholeCamera(K=K, height=480, width=640, distortion=d)
    assert camera_to_colmap(cam).model == "SIMPLE_RADIAL"
    d[2] = 0.01
    cam = PinholeCamera(K=K, height=480, width=640, distortion=d)
    assert camera_to_colmap(cam).model == "OPENCV"
    d[4] = 0.01
    cam = PinholeCamera(K=K, height=480, width=640, distortion=d)
    c = camera_to_colmap(cam)
    assert c.model == "FULL_OPENCV" and c.params[8] == 0.01


def test_camera_to_colmap_refuses_lossy_model():
    K = torch.tensor([[500.0, 0, 320], [0, 501.0, 240], [0, 0, 1]], dtype=torch.float64)
    with pytest.raises(ValueError, match="one focal length"):
        camera_to_colmap(PinholeCamera(K=K, height=480, width=640), model="SIMPLE_PINHOLE")
    d = torch.tensor([0.1, 0, 0, 0, 0.2], dtype=torch.float64)
    with pytest.raises(ValueError, match="cannot represent distortion coefficient 4"):
        camera_to_colmap(PinholeCamera(K=K, height=480, width=640, distortion=d), model="OPENCV")


def test_camera_to_colmap_refuses_mixed_intrinsics():
    K = torch.tensor([[[500.0, 0, 320], [0, 500, 240], [0, 0, 1]],
                      [[510.0, 0, 320], [0, 510, 240], [0, 0, 1]]], dtype=torch.float64)
    with pytest.raises(ValueError, match="different intrinsics"):
        camera_to_colmap(PinholeCamera(K=K, height=480, width=640))


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("line, message", [
    ("1 PINHOLE 640 480 500 500 320", r"cameras\.txt:2: model PINHOLE has 4 parameters, got 3"),
    ("1 KANNALA 640 480 500 500 320 240", r"cameras\.txt:2: unknown COLMAP camera model 'KANNALA'"),
    ("1 PINHOLE 640 480 500 abc 320 240", r"cameras\.txt:2: parameter 1 must be a number, got 'abc'"),
    ("x PINHOLE 640 480 500 500 320 240", r"cameras\.txt:2: CAMERA_ID must be an integer"),
    ("1 PINHOLE 640 0 500 500 320 240", r"cameras\.txt:2: image size must be positive"),
    ("1 PINHOLE 640", r"cameras\.txt:2: expected CAMERA_ID MODEL WIDTH HEIGHT"),
    ("1 PINHOLE 640 480 nan 500 320 240", r"cameras\.txt:2: parameter 0 must be finite"),
])
def test_malformed_cameras_txt(tmp_path, line, message):
    p = _write(tmp_path, "cameras.txt", "# comment\n" + line + "\n")
    with pytest.raises(ValueError, match=message):
        read_cameras_txt(p)


def test_duplicate_camera_id(tmp_path):
    p = _write(tmp_path, "cameras.txt", "1 SIMPLE_PINHOLE 4 4 1 2 2\n1 SIMPLE_PINHOLE 4 4 1 2 2\n")
    with pytest.raises(ValueError, match=r"cameras\.txt:2: duplicate CAMERA_ID 1"):
        read_cameras_txt(p)


@pytest.mark.parametrize("text, message", [
    ("1 1 0 0 0 0 0 0 1\n\n", r"images\.txt:1: expected IMAGE_ID QW"),
    ("1 1 0 0 0 0 zero 0 1 a.png\n\n", r"images\.txt:1: TY must be a number, got 'zero'"),
    ("1 0 0 0 0 0 0 0 1 a.png\n\n", r"images\.txt:1: quaternion .* is zero"),
    ("1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0\n", r"images\.txt:2: POINTS2D must be triples"),
    ("1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0 x\n", r"images\.txt:2: POINT3D_ID must be an integer"),
    ("# c\n1 1 0 0 0 0 0 0 1 a.png", r"images\.txt:2: image 1 has no POINTS2D line"),
    ("1 1 0 0 0 0 0 0 1 a.png\n\n1 1 0 0 0 0 0 0 1 b.png\n\n", r"images\.txt:3: duplicate IMAGE_ID 1"),
])
def test_malformed_images_txt(tmp_path, text, message):
    p = _write(tmp_path, "images.txt", text)
    with pytest.raises(ValueError, match=message):
        read_images_txt(p)


def test_model_with_unknown_camera_id(tmp_path):
    shutil.copy(DATA / "cameras.txt", tmp_path / "cameras.txt")
    _write(tmp_path, "images.txt", "1 1 0 0 0 0 0 0 99 a.png\n\n")
    with pytest.raises(ValueError, match="refers to camera 99"):
        read_colmap_model(tmp_path)


def test_folder_without_model(tmp_path):
    (tmp_path / "cameras.bin").write_bytes(b"\x00")
    with pytest.raises(FileNotFoundError, match=r"holds no COLMAP model .*cameras\.bin"):
        read_colmap_model(tmp_path)
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        read_colmap_model(tmp_path / "missing")


def test_read_points3d_and_model_links():
    from torchcam3d.io.colmap import read_points3d_txt

    pts = read_points3d_txt(DATA / "points3D.txt")
    assert pts.point3d_ids.tolist() == [58396, 59027, 7]
    assert pts.points_world.dtype == torch.float64 and pts.points_world[1, 1].item() == 2.5e-05
    assert pts.colors.dtype == torch.uint8 and pts.colors[1].tolist() == [0, 0, 255]
    assert pts.tracks[0].tolist() == [[1, 0]]
    model = read_colmap_model(DATA)
    assert model.points is not None and len(model.points.tracks) == 3


def test_points3d_round_trip(tmp_path):
    from torchcam3d.io.colmap import read_points3d_txt, write_points3d_txt

    pts = read_points3d_txt(DATA / "points3D.txt")
    write_points3d_txt(tmp_path / "points3D.txt", pts)
    back = read_points3d_txt(tmp_path / "points3D.txt")
    for name in ("point3d_ids", "points_world", "colors", "errors"):
        assert torch.equal(getattr(back, name), getattr(pts, name))
    assert all(torch.equal(a, b) for a, b in zip(back.tracks, pts.tracks, strict=True))


@pytest.mark.parametrize("line, message", [
    ("1 0 0 0 1 2 3", r"points3D\.txt:1: expected POINT3D_ID X Y Z R G B ERROR"),
    ("1 0 0 0 1 2 3 0.5 4", r"points3D\.txt:1: expected POINT3D_ID"),
    ("1 0 y 0 1 2 3 0.5", r"points3D\.txt:1: Y must be a number, got 'y'"),
    ("1 0 0 0 1 2 300 0.5", r"points3D\.txt:1: colour \[1, 2, 300\] outside 0..255"),
])
def test_malformed_points3d(tmp_path, line, message):
    from torchcam3d.io.colmap import read_points3d_txt

    with pytest.raises(ValueError, match=message):
        read_points3d_txt(_write(tmp_path, "points3D.txt", line + "\n"))


def test_model_with_broken_track(tmp_path):
    for name in ("cameras.txt", "images.txt"):
        shutil.copy(DATA / name, tmp_path / name)
    _write(tmp_path, "points3D.txt", "58396 0 0 0 1 2 3 0.5 1 1\n")
    with pytest.raises(ValueError, match=r"point 58396 lists \(image 1, keypoint 1\)"):
        read_colmap_model(tmp_path)


_finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(model=st.sampled_from(sorted(COLMAP_MODELS)), data=st.data())
def test_property_text_camera_text_exact(tmp_path_factory, model, data):
    from torchcam3d.io.colmap import _SPECS

    spec = _SPECS[model]
    n = COLMAP_MODELS[model]
    focal = st.floats(1e-3, 1e6, allow_nan=False)
    params = [data.draw(focal if i in spec.intrinsics[:2] else _finite) for i in range(n)]
    for i, value in spec.fixed + spec.free:  # the params the torchcam3d camera cannot hold
        params[i] = value
    width, height = data.draw(st.integers(1, 10000)), data.draw(st.integers(1, 10000))
    path = tmp_path_factory.mktemp("colmap") / "cameras.txt"
    write_cameras_txt(path, [ColmapCamera(3, model, width, height, tuple(params))])
    parsed = read_cameras_txt(path)[3]
    assert parsed.params == tuple(params)
    back = camera_to_colmap(colmap_to_camera(parsed), model=model, camera_id=3)
    assert back == parsed
