"""OpenCV FileStorage YAML: safe parsing, cv2 cross-checks, round trips, malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from torchcam3d.cameras.conventions import K_from_opencv
from torchcam3d.io import opencv_yaml
from torchcam3d.io.opencv_yaml import (
    read_opencv_calibration,
    read_opencv_yaml,
    write_opencv_calibration,
    write_opencv_yaml,
)

CALIB = Path(__file__).resolve().parents[1] / "data" / "cameras" / "calibration" / "left_intrinsics.yml"


def test_loader_is_a_safe_loader():
    assert issubclass(opencv_yaml._OpenCVLoader, yaml.SafeLoader)


def test_read_opencv_sample_calibration():
    data = read_opencv_yaml(CALIB)
    K = data["camera_matrix"]
    assert K.dtype == torch.float64 and K.shape == (3, 3)
    assert K[0, 0].item() == 5.3591573396163199e02 and K[1, 2].item() == 2.3557082909788173e02
    assert data["distortion_coefficients"].shape == (5, 1)
    assert data["per_view_reprojection_errors"].dtype == torch.float32
    assert data["extrinsic_parameters"].shape == (13, 6)
    assert data["nframes"] == 13 and data["image_width"] == 640 and data["aspectRatio"] == 1.0


def test_read_matches_cv2_filestorage():
    cv2 = pytest.importorskip("cv2")
    data = read_opencv_yaml(CALIB)
    fs = cv2.FileStorage(str(CALIB), cv2.FILE_STORAGE_READ)
    try:
        for key in ("camera_matrix", "distortion_coefficients", "extrinsic_parameters",
                    "per_view_reprojection_errors"):
            ref = fs.getNode(key).mat()
            np.testing.assert_array_equal(data[key].numpy(), ref)
        assert data["avg_reprojection_error"] == fs.getNode("avg_reprojection_error").real()
    finally:
        fs.release()


def _sample():
    return {
        "camera_matrix": torch.tensor([[535.9157339616, 0, 342.28], [0, 535.9, 235.57], [0, 0, 1]],
                                      dtype=torch.float64),
        "dist": torch.tensor([-0.266, -0.0385, 1.78e-3, -2.8e-4, 0.238], dtype=torch.float64),
        "errors": torch.tensor([[0.1, 1.0 / 3.0]], dtype=torch.float32),
        "mask": torch.tensor([[0, 255, 7]], dtype=torch.uint8),
        "ids": torch.tensor([[-5, 2**30]], dtype=torch.int32),
        "special": torch.tensor([[float("nan"), float("inf"), -float("inf"), 1e20]],
                                dtype=torch.float64),
        "nframes": 13,
        "square_size": 0.025,
        "tiny": 1e-300,
        "name": "left camera: 'A' #1",
        "stereo": {"baseline": 0.12, "R": torch.eye(3, dtype=torch.float64)},
    }


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], torch.Tensor):
            ref = b[k] if b[k].ndim == 2 else b[k][:, None]
            assert a[k].dtype == ref.dtype, k
            torch.testing.assert_close(a[k], ref, rtol=0, atol=0, equal_nan=True)
        elif isinstance(a[k], dict):
            _assert_same(a[k], b[k])
        else:
            assert a[k] == b[k], k


def test_write_read_round_trip_exact(tmp_path):
    p = tmp_path / "out.yml"
    write_opencv_yaml(p, _sample())
    assert p.read_text().startswith("%YAML:1.0\n---\n")
    _assert_same(read_opencv_yaml(p), _sample())


def test_written_file_reads_in_cv2(tmp_path):
    cv2 = pytest.importorskip("cv2")
    p = tmp_path / "out.yml"
    data = _sample()
    write_opencv_yaml(p, data)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    try:
        for key in ("camera_matrix", "errors", "mask", "ids", "special"):
            ref = data[key].numpy()
            got = fs.getNode(key).mat()
            np.testing.assert_array_equal(got, ref)
            assert got.dtype == ref.dtype
        np.testing.assert_array_equal(fs.getNode("dist").mat()[:, 0], data["dist"].numpy())
        assert fs.getNode("nframes").real() == 13
        assert fs.getNode("name").string() == data["name"]
        assert fs.getNode("stereo").getNode("baseline").real() == 0.12
    finally:
        fs.release()


def test_reads_cv2_written_file(tmp_path):
    cv2 = pytest.importorskip("cv2")
    p = tmp_path / "cv.yml"
    M = np.random.default_rng(0).normal(size=(3, 4))
    v = np.arange(5, dtype=np.uint8)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("M", M)
    fs.write("v", v)  # a 1-D array: OpenCV writes !!opencv-nd-matrix
    fs.write("big", 1e20)
    fs.release()
    data = read_opencv_yaml(p)
    np.testing.assert_array_equal(data["M"].numpy(), M)
    assert data["v"].dtype == torch.uint8 and data["v"].tolist() == v.tolist()
    assert data["big"] == 1e20


def test_calibration_camera_matches_cv2(generator):
    cv2 = pytest.importorskip("cv2")
    cam = read_opencv_calibration(CALIB)
    data = read_opencv_yaml(CALIB)
    assert len(cam) == 13 and (cam.height, cam.width) == (480, 640)
    torch.testing.assert_close(cam.K[0], K_from_opencv(data["camera_matrix"]), rtol=0, atol=0)
    board = torch.zeros(54, 3, dtype=torch.float64)
    jj, ii = torch.meshgrid(torch.arange(9.0), torch.arange(6.0), indexing="xy")
    board[:, 0], board[:, 1] = jj.flatten() * 0.025, ii.flatten() * 0.025
    pixels, _ = cam.project(board)
    ext = data["extrinsic_parameters"].numpy()
    for i in (0, 7, 12):
        ref, _ = cv2.projectPoints(board.numpy(), ext[i, :3], ext[i, 3:],
                                   data["camera_matrix"].numpy(),
                                   data["distortion_coefficients"].numpy())
        np.testing.assert_allclose(pixels[i].numpy() - 0.5, ref[:, 0], rtol=0, atol=1e-9)


def test_calibration_round_trip(tmp_path):
    cam = read_opencv_calibration(CALIB)
    p = tmp_path / "calib.yml"
    write_opencv_calibration(p, cam, avg_reprojection_error=0.39)
    back = read_opencv_calibration(p)
    assert torch.equal(back.K, cam.K) and torch.equal(back.distortion, cam.distortion)
    torch.testing.assert_close(back.cam_from_world, cam.cam_from_world, rtol=0, atol=1e-14)
    assert read_opencv_yaml(p)["avg_reprojection_error"] == 0.39


def _write(tmp_path, text):
    p = tmp_path / "bad.yml"
    p.write_text(text)
    return p


MATRIX = "%YAML:1.0\n---\nK: !!opencv-matrix\n   rows: {r}\n   cols: {c}\n   dt: {dt}\n   data: [ {data} ]\n"


@pytest.mark.parametrize("fields, message", [
    (dict(r=2, c=2, dt="d", data="1, 2, 3"), r"bad\.yml:3: K: 2 x 2 matrix needs 4 values, data has 3"),
    (dict(r=1, c=2, dt="d", data="1, abc"), r"bad\.yml:3: K: data\[1\] must be a number, got 'abc'"),
    (dict(r=1, c=2, dt="q", data="1, 2"), r"bad\.yml:3: K: unknown dt 'q'"),
    (dict(r=1, c=2, dt="u", data="1, 2.5"), r"bad\.yml:3: K: data\[1\] must be an integer"),
    (dict(r=1, c=2, dt="u", data="1, 300"), r"bad\.yml:3: K: value 300 does not fit dt 'u'"),
    (dict(r=-1, c=2, dt="d", data="1, 2"), r"bad\.yml:3: K: matrix sizes must be non-negative"),
])
def test_malformed_matrix(tmp_path, fields, message):
    with pytest.raises(ValueError, match=message):
        read_opencv_yaml(_write(tmp_path, MATRIX.format(**fields)))


def test_matrix_missing_field(tmp_path):
    text = "%YAML:1.0\n---\nx: 1\nK: !!opencv-matrix\n   rows: 1\n   dt: d\n   data: [ 1 ]\n"
    with pytest.raises(ValueError, match=r"bad\.yml:4: K: matrix is missing cols"):
        read_opencv_yaml(_write(tmp_path, text))


def test_nested_key_is_named(tmp_path):
    text = ("%YAML:1.0\n---\nstereo:\n   R: !!opencv-matrix\n      rows: 1\n      cols: 1\n"
            "      dt: d\n      data: [ 1, 2 ]\n")
    with pytest.raises(ValueError, match=r"bad\.yml:4: stereo\.R: 1 x 1 matrix needs 1 values"):
        read_opencv_yaml(_write(tmp_path, text))


def test_duplicate_key(tmp_path):
    with pytest.raises(ValueError, match=r"bad\.yml:4: duplicate key 'a' \(first on line 3\)"):
        read_opencv_yaml(_write(tmp_path, "%YAML:1.0\n---\na: 1\na: 2\n"))


def test_syntax_error_names_line(tmp_path):
    with pytest.raises(ValueError, match=r"bad\.yml:4:"):
        read_opencv_yaml(_write(tmp_path, "%YAML:1.0\n---\na: [1, 2\nb: 3\n"))


def test_python_tags_are_not_evaluated(tmp_path):
    marker = tmp_path / "pwned"
    text = f"%YAML:1.0\n---\nx: !!python/object/apply:os.system [\"touch {marker}\"]\n"
    with pytest.raises(ValueError, match=r"bad\.yml:3:.*python/object/apply"):
        read_opencv_yaml(_write(tmp_path, text))
    assert not marker.exists()


def test_calibration_missing_key(tmp_path):
    p = tmp_path / "c.yml"
    write_opencv_yaml(p, {"image_width": 640, "image_height": 480})
    with pytest.raises(ValueError, match=r"c\.yml: missing key 'camera_matrix'"):
        read_opencv_calibration(p)


def test_calibration_bad_extrinsics_shape(tmp_path):
    p = tmp_path / "c.yml"
    write_opencv_yaml(p, {"image_width": 640, "image_height": 480,
                          "camera_matrix": torch.eye(3, dtype=torch.float64),
                          "extrinsic_parameters": torch.zeros(2, 5, dtype=torch.float64)})
    with pytest.raises(ValueError, match=r"c\.yml: extrinsic_parameters must be an N x 6"):
        read_opencv_calibration(p)


def test_write_rejects_int64(tmp_path):
    with pytest.raises(ValueError, match="no OpenCV dt code"):
        write_opencv_yaml(tmp_path / "x.yml", {"a": torch.zeros(2, dtype=torch.int64)})


def test_write_rejects_bad_key(tmp_path):
    with pytest.raises(ValueError, match="not a valid OpenCV FileStorage name"):
        write_opencv_yaml(tmp_path / "x.yml", {"a b": 1})


def test_yaml_scalars_resolve_as_in_opencv(tmp_path):
    text = ("%YAML 1.2\n---\nyes_word: yes\nday: 2024-01-01\nsep: 1_000\nhex: 0x1F\nflag: true\n"
            "none: null\nbig: 1e+20\nquote: \"it\\'s\"\n")
    assert read_opencv_yaml(_write(tmp_path, text)) == {
        "yes_word": "yes", "day": "2024-01-01", "sep": "1_000", "hex": 31, "flag": 1,
        "none": None, "big": 1e20, "quote": "it's"}


def test_yaml_aliases_refused(tmp_path):
    text = "%YAML:1.0\n---\na: &x [1, 2]\nb: *x\n"
    with pytest.raises(ValueError, match=r"bad\.yml:4: YAML aliases \(\*x\) are refused"):
        read_opencv_yaml(_write(tmp_path, text))


def test_ros_camera_info_yaml(tmp_path):
    text = ("image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\n"
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 319.5, 0, 500, 239.5, 0, 0, 1]\n"
            "distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n"
            "  data: [-0.1, 0.01, 0, 0, 0]\n")
    cam = read_opencv_calibration(_write(tmp_path, text))
    assert cam.K.dtype == torch.float64 and cam.cx.item() == 320.0
    assert cam.distortion[0].tolist() == [-0.1, 0.01, 0, 0, 0]
