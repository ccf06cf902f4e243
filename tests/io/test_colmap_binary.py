"""COLMAP binary models, every COLMAP camera model, and agreement with pycolmap on a real model."""

from __future__ import annotations

import shutil
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, PinholeCamera
from torchcam3d.io.colmap import (
    _SPECS,
    COLMAP_MODEL_IDS,
    ColmapCamera,
    ColmapImage,
    camera_to_colmap,
    colmap_to_camera,
    read_cameras_bin,
    read_cameras_txt,
    read_colmap_model,
    read_images_bin,
    read_images_txt,
    read_points3d_bin,
    write_cameras_bin,
    write_cameras_txt,
    write_colmap_model,
    write_images_bin,
    write_images_txt,
)

FERN = Path(__file__).resolve().parents[1] / "data" / "colmap_fern"
MODEL_FILES = ("cameras.bin", "images.bin", "points3D.bin")


@pytest.fixture(scope="module")
def fern():
    return read_colmap_model(FERN)


def test_real_model_reads(fern):
    assert fern.format == "bin" and not fern.unsupported
    assert list(fern.cameras) == [1] and len(fern.cameras[1]) == 20
    assert fern.colmap_cameras[1].model == "SIMPLE_RADIAL"
    assert len(fern.points) == 1867
    assert sum(len(t) for t in fern.points.tracks) == 11366
    assert sum(int((im.point3d_ids >= 0).sum()) for im in fern.images.values()) == 11366


def test_real_model_matches_pycolmap(fern):
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction(str(FERN))
    assert sorted(rec.cameras) == sorted(fern.colmap_cameras)
    for camera_id, cam in rec.cameras.items():
        ours = fern.colmap_cameras[camera_id]
        assert (ours.model, ours.width, ours.height) == (cam.model.name, cam.width, cam.height)
        assert ours.params == tuple(cam.params.tolist())
    assert sorted(rec.images) == sorted(fern.images)
    batch = fern.cameras[1]
    for i, image_id in enumerate(fern.image_ids[1]):
        image = rec.images[image_id]
        ours = fern.images[image_id]
        assert ours.name == image.name and fern.image_names[1][i] == image.name
        ref = np.eye(4)
        ref[:3] = image.cam_from_world().matrix()
        np.testing.assert_allclose(batch.cam_from_world[i].numpy(), ref, rtol=0, atol=1e-15)
        xy = np.array([p.xy for p in image.points2D])
        ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in image.points2D])
        assert np.array_equal(ours.points2d.numpy(), xy)
        assert np.array_equal(ours.point3d_ids.numpy(), ids)
    assert sorted(rec.points3D) == sorted(fern.points.point3d_ids.tolist())
    for j, pid in enumerate(fern.points.point3d_ids.tolist()):
        point = rec.points3D[pid]
        assert np.array_equal(fern.points.points_world[j].numpy(), point.xyz)
        assert np.array_equal(fern.points.colors[j].numpy(), point.color)
        assert fern.points.errors[j].item() == point.error
        track = [(e.image_id, e.point2D_idx) for e in point.track.elements]
        assert sorted(map(tuple, fern.points.tracks[j].tolist())) == sorted(track)


def test_real_model_reprojection_matches_colmap_errors(fern):
    """The camera module's projection reproduces COLMAP's stored mean reprojection errors."""
    batch, pts = fern.cameras[1], fern.points
    row = {pid: j for j, pid in enumerate(pts.point3d_ids.tolist())}
    sums = torch.zeros(len(pts), dtype=torch.float64)
    counts = torch.zeros(len(pts), dtype=torch.float64)
    for i, image_id in enumerate(fern.image_ids[1]):
        im = fern.images[image_id]
        seen = im.point3d_ids >= 0
        rows = torch.tensor([row[int(p)] for p in im.point3d_ids[seen]])
        uv, _ = batch[i].project(pts.points_world[rows])
        sums.index_add_(0, rows, (uv[0] - im.points2d[seen]).norm(dim=-1))
        counts.index_add_(0, rows, torch.ones(len(rows), dtype=torch.float64))
    torch.testing.assert_close(sums / counts, pts.errors, rtol=0, atol=1e-9)


def test_binary_round_trip_is_byte_identical(fern, tmp_path):
    fern.write(tmp_path / "bin", format="bin")
    for name in MODEL_FILES:
        assert (tmp_path / "bin" / name).read_bytes() == (FERN / name).read_bytes(), name
    fern.write(tmp_path / "txt", format="txt")
    again = read_colmap_model(tmp_path / "txt")
    assert again.format == "txt"
    again.write(tmp_path / "bin2", format="bin")
    for name in MODEL_FILES:
        assert (tmp_path / "bin2" / name).read_bytes() == (FERN / name).read_bytes(), name


def test_text_and_binary_readers_agree_with_pycolmaps_text(fern, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    pycolmap.Reconstruction(str(FERN)).write_text(str(tmp_path))
    txt = read_colmap_model(tmp_path)
    assert txt.format == "txt"
    assert txt.colmap_cameras == fern.colmap_cameras
    for image_id, im in fern.images.items():
        other = txt.images[image_id]
        assert (other.name, other.camera_id) == (im.name, im.camera_id)
        np.testing.assert_allclose(other.q_wxyz, im.q_wxyz, rtol=1e-15, atol=1e-16)
        assert torch.equal(other.point3d_ids, im.point3d_ids)
        torch.testing.assert_close(other.points2d, im.points2d, rtol=1e-15, atol=0)
    torch.testing.assert_close(txt.points.points_world, fern.points.points_world,
                               rtol=1e-15, atol=0)


@pytest.mark.parametrize("format", ["bin", "txt"])
def test_pycolmap_reads_what_we_write(fern, tmp_path, format):
    pycolmap = pytest.importorskip("pycolmap")
    cams = fern.cameras[1]
    write_colmap_model(tmp_path, {1: cams}, {1: fern.image_names[1]}, format=format)
    assert {p.name for p in tmp_path.iterdir()} == {f"{n}.{format}" for n in
                                                   ("cameras", "images", "points3D")}
    rec = pycolmap.Reconstruction(str(tmp_path))
    assert rec.num_images() == 20 and rec.num_points3D() == 0
    assert rec.cameras[1].params.tolist() == list(fern.colmap_cameras[1].params)
    for i, image in enumerate(sorted(rec.images.values(), key=lambda im: im.image_id)):
        assert image.name == fern.image_names[1][i]
        np.testing.assert_allclose(image.cam_from_world().matrix(),
                                   cams.cam_from_world[i, :3].numpy(), atol=1e-12)


def test_write_colmap_model_refuses_reused_ids(fern, tmp_path):
    cams = fern.cameras[1]
    with pytest.raises(ValueError, match="used twice"):
        write_colmap_model(tmp_path, {1: cams[:2], 2: cams[2:4]},
                           {1: ["a", "b"], 2: ["c", "d"]}, image_ids={1: [1, 2], 2: [2, 3]})


# ---------------------------------------------------------------------------- camera models

_F = 300.0
_PARAMS = {  # non-zero distortion wherever the torchcam3d camera can hold it
    "SIMPLE_PINHOLE": [_F, 320, 240],
    "PINHOLE": [_F, 310, 321, 239],
    "SIMPLE_RADIAL": [_F, 320, 240, -0.05],
    "RADIAL": [_F, 320, 240, -0.05, 0.01],
    "OPENCV": [_F, 310, 320, 240, -0.05, 0.01, 0.002, -0.001],
    "FULL_OPENCV": [_F, 310, 320, 240, -0.05, 0.01, 0.002, -0.001, 0.003, 0.01, -0.02, 0.004],
    "OPENCV_FISHEYE": [_F, 310, 320, 240, 0.05, -0.01, 0.002, -0.001],
    "SIMPLE_RADIAL_FISHEYE": [_F, 320, 240, 0.05],
    "RADIAL_FISHEYE": [_F, 320, 240, 0.05, -0.01],
    "SIMPLE_FISHEYE": [_F, 320, 240],
    "FISHEYE": [_F, 310, 320, 240],
    "THIN_PRISM_FISHEYE": [_F, 310, 320, 240, 0.05, -0.01, 0, 0, 0.002, -0.001, 0, 0],
    "RAD_TAN_THIN_PRISM_FISHEYE": [_F, 310, 320, 240, 0.05, -0.01, 0.002, -0.001] + [0] * 8,
    "FOV": [_F, 310, 320, 240, 0.0],
    "SIMPLE_DIVISION": [_F, 320, 240, 0.0],
    "DIVISION": [_F, 310, 320, 240, 0.0],
    "EUCM": [_F, 310, 320, 240, 0.0, 1.3],
}
_REFUSED = {  # the same models with a term the torchcam3d camera cannot hold
    "THIN_PRISM_FISHEYE": ([_F, 310, 320, 240, 0.05, -0.01, 0.001, 0, 0, 0, 0, 0], "p1=0.001"),
    "RAD_TAN_THIN_PRISM_FISHEYE": ([_F, 310, 320, 240] + [0] * 11 + [0.01], "s3=0.01"),
    "FOV": ([_F, 310, 320, 240, 0.9], "omega=0.9"),
    "SIMPLE_DIVISION": ([_F, 320, 240, -0.1], "k=-0.1"),
    "DIVISION": ([_F, 310, 320, 240, -0.1], "k=-0.1"),
    "EUCM": ([_F, 310, 320, 240, 0.5, 1.0], "alpha=0.5"),
    "EQUIRECTANGULAR": ([640.0, 480.0], "no torchcam3d camera module"),
}


def test_every_colmap_model_is_mapped_or_refused():
    assert set(_PARAMS) | set(_REFUSED) == set(COLMAP_MODEL_IDS)


@pytest.mark.parametrize("model", sorted(_PARAMS))
def test_camera_models_match_pycolmap_projection(model):
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(7)
    pts = np.c_[rng.uniform(-0.8, 0.8, (60, 2)), np.ones(60)] * rng.uniform(1, 3, (60, 1))
    ref = pycolmap.Camera(model=model, width=640, height=480, params=_PARAMS[model])
    cam = colmap_to_camera(ColmapCamera(1, model, 640, 480, tuple(map(float, _PARAMS[model]))))
    assert isinstance(cam, FisheyeCamera) == ("FISHEYE" in model)
    ours = cam.project_cam(torch.from_numpy(pts)[None])[0].numpy()
    np.testing.assert_allclose(ours, ref.img_from_cam(pts), rtol=0, atol=1e-9)
    # and back: the model written from the module is the one read (params bit for bit)
    back = camera_to_colmap(cam, model=model)
    free = {i for i, _ in _SPECS[model].free}  # params the camera does not depend on
    assert [p for i, p in enumerate(back.params) if i not in free] == \
        [float(p) for i, p in enumerate(_PARAMS[model]) if i not in free]


@pytest.mark.parametrize("model", sorted(_REFUSED))
def test_unmappable_camera_is_refused_by_name(model):
    params, what = _REFUSED[model]
    camera = ColmapCamera(4, model, 640, 480, tuple(map(float, params)))
    with pytest.raises(ValueError, match=rf"camera 4: COLMAP camera model {model}.*{what}"):
        colmap_to_camera(camera)


def test_smallest_fisheye_models():
    K = torch.tensor([[300.0, 0, 320], [0, 300, 240], [0, 0, 1]], dtype=torch.float64)
    d = torch.zeros(4, dtype=torch.float64)
    assert camera_to_colmap(FisheyeCamera(K=K, height=480, width=640, distortion=d)).model == \
        "SIMPLE_FISHEYE"
    d[0] = 0.1
    assert camera_to_colmap(FisheyeCamera(K=K, height=480, width=640, distortion=d)).model == \
        "SIMPLE_RADIAL_FISHEYE"
    d[2] = 0.01
    assert camera_to_colmap(FisheyeCamera(K=K, height=480, width=640, distortion=d)).model == \
        "OPENCV_FISHEYE"
    with pytest.raises(ValueError, match="cannot be written"):
        camera_to_colmap(PinholeCamera(K=K, height=480, width=640), model="EQUIRECTANGULAR")


def test_model_with_an_unsupported_camera_still_loads(tmp_path, fern):
    cams = dict(fern.colmap_cameras)
    cams[2] = ColmapCamera(2, "FOV", 504, 378, (400.0, 400.0, 252.0, 189.0, 0.8))
    images = dict(fern.images)
    first = images[min(images)]
    images[99] = ColmapImage(99, first.q_wxyz, first.t, 2, "wide.jpg")
    write_cameras_bin(tmp_path / "cameras.bin", cams)
    write_images_bin(tmp_path / "images.bin", images)
    with pytest.warns(UserWarning, match=r"camera 2: COLMAP camera model FOV with omega=0\.8"):
        model = read_colmap_model(tmp_path)
    assert list(model.cameras) == [1] and len(model.cameras[1]) == 20
    assert 2 in model.unsupported and model.images[99].camera_id == 2
    assert model.points is None


def test_rigs_and_frames_files_are_tolerated(tmp_path):
    for name in FERN.iterdir():
        shutil.copy(name, tmp_path / name.name)
    (tmp_path / "rigs.txt").write_text("# a COLMAP 3.12 rigs file\n1 1 CAMERA 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = read_colmap_model(tmp_path)
    assert len(model.cameras[1]) == 20


# ---------------------------------------------------------------------------- malformed files


@pytest.mark.parametrize("name, reader", [("cameras.bin", read_cameras_bin),
                                          ("images.bin", read_images_bin),
                                          ("points3D.bin", read_points3d_bin)])
def test_truncated_binary_files_name_the_byte(tmp_path, name, reader):
    data = (FERN / name).read_bytes()
    for cut in (3, 9, len(data) // 2, len(data) - 1):
        path = tmp_path / name
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=rf"{name}: byte \d+: "):
            reader(path)
    path.write_bytes(data + b"\0")
    with pytest.raises(ValueError, match="1 bytes after the last"):
        reader(path)


def test_binary_count_is_checked_before_the_body(tmp_path):
    path = tmp_path / "points3D.bin"
    path.write_bytes(struct.pack("<Q", 10**12) + b"\0" * 100)
    with pytest.raises(ValueError, match=r"byte 0: header declares 1000000000000 points but the "
                                         r"file holds at most 1"):
        read_points3d_bin(path)


def test_binary_camera_errors(tmp_path):
    path = tmp_path / "cameras.bin"
    path.write_bytes(struct.pack("<QIiQQ", 1, 1, 99, 640, 480))
    with pytest.raises(ValueError, match="camera 1: unknown COLMAP camera model id 99"):
        read_cameras_bin(path)
    path.write_bytes(struct.pack("<QIiQQ3d", 1, 1, 0, 0, 480, 1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="image size must be positive"):
        read_cameras_bin(path)
    path.write_bytes(struct.pack("<QIiQQ3d", 1, 1, 0, 640, 480, float("nan"), 2.0, 3.0))
    with pytest.raises(ValueError, match="parameter 0 must be finite"):
        read_cameras_bin(path)


def test_binary_image_errors(tmp_path):
    path = tmp_path / "images.bin"
    head = struct.pack("<QI7dI", 1, 5, 0, 0, 0, 0, 0, 0, 1, 1)
    path.write_bytes(head + b"a.png\0" + struct.pack("<Q", 0))
    with pytest.raises(ValueError, match=r"image 5: quaternion \(qw, qx, qy, qz\) is zero"):
        read_images_bin(path)
    head = struct.pack("<QI7dI", 1, 5, 1, 0, 0, 0, 0, 0, 1, 1)
    path.write_bytes(head + b"\xff\xfe.png\0" + struct.pack("<Q", 0))
    with pytest.raises(ValueError, match="image 5's name is not UTF-8"):
        read_images_bin(path)


def test_text_files_not_utf8_name_the_line(tmp_path):
    path = tmp_path / "images.txt"
    path.write_bytes(b"# header\n1 1 0 0 0 0 0 0 1 \xff.png\n\n")
    with pytest.raises(ValueError, match=r"images\.txt:2: not UTF-8 text"):
        read_images_txt(path)


def test_text_points2d_fast_path_keeps_the_messages(tmp_path):
    path = tmp_path / "images.txt"
    path.write_text("1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0 3 4.0 nan -1\n")
    with pytest.raises(ValueError, match=r"images\.txt:2: POINTS2D coordinate must be finite"):
        read_images_txt(path)
    path.write_text("1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0 3 4.0 5.0 1.5\n")
    with pytest.raises(ValueError, match=r"images\.txt:2: POINT3D_ID must be an integer, got '1.5'"):
        read_images_txt(path)


def test_text_and_binary_writers_agree(fern, tmp_path):
    write_cameras_txt(tmp_path / "cameras.txt", fern.colmap_cameras)
    write_cameras_bin(tmp_path / "cameras.bin", fern.colmap_cameras)
    assert read_cameras_txt(tmp_path / "cameras.txt") == read_cameras_bin(tmp_path / "cameras.bin")
    write_images_txt(tmp_path / "images.txt", fern.images)
    txt = read_images_txt(tmp_path / "images.txt")
    assert all(txt[k].q_wxyz == im.q_wxyz and torch.equal(txt[k].points2d, im.points2d)
               for k, im in fern.images.items())
