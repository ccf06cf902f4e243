"""NeRF / nerfstudio transforms.json: the real lego file, nerfstudio fields, round trips, errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, PinholeCamera
from torchcam3d.cameras.conventions import from_blender
from torchcam3d.io.blender import image_size, read_transforms_json, write_transforms_json

LEGO = Path(__file__).resolve().parents[1] / "data" / "cameras" / "lego"


def test_read_lego_transforms():
    scene = read_transforms_json(LEGO / "transforms_train.json")
    cams = scene.cameras
    assert isinstance(cams, PinholeCamera) and len(cams) == 100 == len(scene.image_paths)
    assert (cams.height, cams.width) == (100, 100)  # from r_0.png's header
    angle = json.loads((LEGO / "transforms_train.json").read_text())["camera_angle_x"]
    f = 50.0 / math.tan(angle / 2)
    torch.testing.assert_close(cams.fx, torch.full((100,), f, dtype=torch.float64))
    assert torch.all(cams.cx == 50.0) and torch.all(cams.cy == 50.0)
    assert scene.image_paths[0] == (LEGO / "train" / "r_0.png").resolve()
    assert scene.image_paths[99].name == "r_99.png"
    assert scene.meta["camera_angle_x"] == angle and "rotation" in scene.frames[0]


def test_lego_cameras_look_at_the_object():
    """Every NeRF-synthetic camera looks at the origin from about 4 units away."""
    cams = read_transforms_json(LEGO / "transforms_train.json").cameras
    pixels, depth = cams.project(torch.zeros(1, 3, dtype=torch.float64))
    assert torch.all((depth > 3.5) & (depth < 4.5))
    assert torch.all((pixels - 50.0).abs() < 2.0)
    torch.testing.assert_close(cams.centers.norm(dim=-1), depth[:, 0], rtol=1e-3, atol=0)


def test_matches_from_blender():
    doc = json.loads((LEGO / "transforms_train.json").read_text())
    T = torch.tensor([f["transform_matrix"] for f in doc["frames"]], dtype=torch.float64)
    ref = from_blender(T, camera_angle_x=doc["camera_angle_x"], height=100, width=100)
    cams = read_transforms_json(LEGO / "transforms_train.json").cameras
    assert torch.equal(cams.cam_from_world, ref.cam_from_world)
    torch.testing.assert_close(cams.K, ref.K, rtol=1e-15, atol=0)


def test_folder_and_split():
    scene = read_transforms_json(LEGO, split="train")
    assert len(scene.cameras) == 100


def test_explicit_size_scales_focal():
    scene = read_transforms_json(LEGO / "transforms_train.json", height=800, width=800,
                                 dtype=torch.float32)
    assert scene.cameras.dtype == torch.float32
    angle = scene.meta["camera_angle_x"]
    torch.testing.assert_close(scene.cameras.fx[0].item(), 400.0 / math.tan(angle / 2))


def test_png_header_size():
    assert image_size(LEGO / "train" / "r_0.png") == (100, 100)


def test_lego_round_trip(tmp_path):
    scene = read_transforms_json(LEGO / "transforms_train.json")
    out = tmp_path / "transforms.json"
    shutil.copytree(LEGO / "train", tmp_path / "train")
    paths = [tmp_path / "train" / p.name for p in scene.image_paths]
    write_transforms_json(out, scene.cameras, paths)
    doc = json.loads(out.read_text())
    assert doc["frames"][0]["file_path"] == "train/r_0.png"
    assert abs(doc["camera_angle_x"] - scene.meta["camera_angle_x"]) < 1e-15
    back = read_transforms_json(out)
    assert torch.equal(back.cameras.K, scene.cameras.K)
    torch.testing.assert_close(back.cameras.cam_from_world, scene.cameras.cam_from_world,
                               rtol=0, atol=1e-14)
    assert back.image_paths == [p.resolve() for p in paths]
    original = torch.tensor([f["transform_matrix"] for f in scene.frames], dtype=torch.float64)
    written = torch.tensor([f["transform_matrix"] for f in doc["frames"]], dtype=torch.float64)
    torch.testing.assert_close(written, original, rtol=0, atol=1e-14)


def _nerfstudio_doc():
    return {
        "camera_model": "OPENCV", "w": 64, "h": 48, "fl_x": 60.5, "fl_y": 61.25, "cx": 31.75,
        "cy": 24.5, "k1": -0.1, "k2": 0.02, "p1": 1e-3, "p2": -2e-3,
        "frames": [
            {"file_path": "images/frame_00001.jpg",
             "transform_matrix": [[1, 0, 0, 0.5], [0, 0, -1, -3], [0, 1, 0, 0.25], [0, 0, 0, 1]]},
            {"file_path": "images/frame_00002.jpg", "fl_x": 70.0, "fl_y": 70.0,
             "transform_matrix": [[0, 0, 1, 3], [1, 0, 0, 0], [0, 1, 0, 0.1], [0, 0, 0, 1]]},
        ],
    }


def test_nerfstudio_fields_and_per_frame_intrinsics(tmp_path):
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(_nerfstudio_doc()))
    cams = read_transforms_json(p).cameras
    assert (cams.height, cams.width) == (48, 64)
    assert cams.fx.tolist() == [60.5, 70.0] and cams.fy.tolist() == [61.25, 70.0]
    assert cams.cx.tolist() == [31.75, 31.75]  # nerfstudio cx is already corner-based
    torch.testing.assert_close(cams.distortion[0], torch.tensor([-0.1, 0.02, 1e-3, -2e-3, 0.0],
                                                                dtype=torch.float64))


def test_nerfstudio_round_trip_per_frame(tmp_path):
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(_nerfstudio_doc()))
    scene = read_transforms_json(p)
    out = tmp_path / "out" / "transforms.json"
    out.parent.mkdir()
    write_transforms_json(out, scene.cameras, scene.image_paths)
    doc = json.loads(out.read_text())
    assert "camera_angle_x" not in doc and "fl_x" in doc["frames"][0]
    assert doc["frames"][0]["file_path"] == "../images/frame_00001.jpg"
    back = read_transforms_json(out)
    assert torch.equal(back.cameras.K, scene.cameras.K)
    assert torch.equal(back.cameras.distortion, scene.cameras.distortion)
    assert back.image_paths == scene.image_paths


def test_fisheye_model(tmp_path):
    doc = _nerfstudio_doc()
    doc.update(camera_model="OPENCV_FISHEYE", k3=0.003, k4=-0.001)
    del doc["p1"], doc["p2"]
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(doc))
    cams = read_transforms_json(p).cameras
    assert isinstance(cams, FisheyeCamera)
    assert cams.distortion[0].tolist() == [-0.1, 0.02, 0.003, -0.001]
    write_transforms_json(tmp_path / "w.json", cams, read_transforms_json(p).image_paths)
    back = read_transforms_json(tmp_path / "w.json").cameras
    assert isinstance(back, FisheyeCamera) and torch.equal(back.distortion, cams.distortion)


def _bad(tmp_path, doc_or_text):
    p = tmp_path / "transforms.json"
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else json.dumps(doc_or_text))
    return p


def test_invalid_json_names_line(tmp_path):
    with pytest.raises(ValueError, match=r"transforms\.json:3: invalid JSON"):
        read_transforms_json(_bad(tmp_path, '{\n "frames": [\n  {,}\n]}'))


def test_missing_frames(tmp_path):
    with pytest.raises(ValueError, match=r"transforms\.json: missing key 'frames'"):
        read_transforms_json(_bad(tmp_path, {"camera_angle_x": 0.5}))


def test_missing_transform_matrix(tmp_path):
    doc = _nerfstudio_doc()
    del doc["frames"][1]["transform_matrix"]
    with pytest.raises(ValueError, match=r"frames\[1\]: missing key 'transform_matrix'"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_numeric_matrix_entry(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][0]["transform_matrix"][1][2] = "x"
    with pytest.raises(ValueError, match=r"frames\[0\]\.transform_matrix\[1\]\[2\] must be a finite"):
        read_transforms_json(_bad(tmp_path, doc))


def test_wrong_matrix_shape(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][0]["transform_matrix"] = [[1, 0, 0], [0, 1, 0]]
    with pytest.raises(ValueError, match=r"frames\[0\]\.transform_matrix must be a 4 x 4"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_rigid_pose(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][1]["transform_matrix"][0][0] = 2.0
    with pytest.raises(ValueError, match=r"frames\[1\]\.transform_matrix: .*not a rigid"):
        read_transforms_json(_bad(tmp_path, doc))


def test_missing_focal(tmp_path):
    doc = _nerfstudio_doc()
    del doc["fl_x"]
    with pytest.raises(ValueError, match=r"frames\[0\]\.: missing key 'camera_angle_x'"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_numeric_focal(tmp_path):
    doc = _nerfstudio_doc()
    doc["fl_y"] = "sixty"
    with pytest.raises(ValueError, match=r"frames\[0\]\.fl_y must be a finite number"):
        read_transforms_json(_bad(tmp_path, doc))


def test_mismatched_frame_sizes(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][1]["w"] = 128
    with pytest.raises(ValueError, match=r"frames\[1\]: width 128 differs from width=64"):
        read_transforms_json(_bad(tmp_path, doc))


def test_size_argument_contradicts_json(tmp_path):
    with pytest.raises(ValueError, match=r"height 48 differs from height=50"):
        read_transforms_json(_bad(tmp_path, _nerfstudio_doc()), height=50)


def test_unknown_camera_model(tmp_path):
    doc = _nerfstudio_doc()
    doc["camera_model"] = "EQUIRECTANGULAR"
    with pytest.raises(ValueError, match=r"camera_model 'EQUIRECTANGULAR' is not supported"):
        read_transforms_json(_bad(tmp_path, doc))


def test_perspective_k4_rejected(tmp_path):
    doc = _nerfstudio_doc()
    doc["k4"] = 0.01
    with pytest.raises(ValueError, match=r"k4: nerfstudio's r\^8 term"):
        read_transforms_json(_bad(tmp_path, doc))


def test_no_size_anywhere(tmp_path):
    doc = _nerfstudio_doc()
    del doc["w"], doc["h"]
    with pytest.raises(ValueError, match=r"no 'w'/'h' keys"):
        read_transforms_json(_bad(tmp_path, doc))


def test_split_with_file_path_rejected():
    with pytest.raises(ValueError, match="needs a folder"):
        read_transforms_json(LEGO / "transforms_train.json", split="train")
