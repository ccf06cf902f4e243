"""One camera batch through several file formats and converters must come back unchanged."""

from __future__ import annotations

from pathlib import Path

import torch

from torchcam3d.cameras.interop import (
    from_kornia,
    from_opencv,
    from_pytorch3d,
    to_kornia,
    to_opencv,
    to_pytorch3d,
)
from torchcam3d.io import (
    read_colmap_model,
    read_opencv_calibration,
    read_transforms_json,
    write_colmap_model,
    write_opencv_calibration,
    write_transforms_json,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "cameras"


def _assert_same(a, b, atol=1e-12):
    assert type(a) is type(b) and (a.height, a.width) == (b.height, b.width)
    torch.testing.assert_close(a.K, b.K, rtol=0, atol=atol)
    torch.testing.assert_close(a.cam_from_world, b.cam_from_world, rtol=0, atol=atol)
    if a.distortion is None:
        assert b.distortion is None or not bool(b.distortion.any())
    else:
        n = a.distortion.shape[-1]
        torch.testing.assert_close(a.distortion, b.distortion[:, :n], rtol=0, atol=0)


def test_opencv_calibration_through_colmap_and_transforms_json(tmp_path):
    cam = read_opencv_calibration(DATA / "calibration" / "left_intrinsics.yml")
    names = [f"left{i:02d}.jpg" for i in range(1, len(cam) + 1)]
    write_colmap_model(tmp_path / "sparse", {1: cam}, {1: names})
    model = read_colmap_model(tmp_path / "sparse")
    assert model.colmap_cameras[1].model == "FULL_OPENCV"  # k3 != 0 needs FULL_OPENCV
    _assert_same(cam, model.cameras[1], atol=1e-14)
    write_transforms_json(tmp_path / "transforms.json", model.cameras[1],
                          [tmp_path / n for n in names])
    back = read_transforms_json(tmp_path / "transforms.json").cameras
    _assert_same(cam, back, atol=1e-14)
    write_opencv_calibration(tmp_path / "again.yml", back)
    _assert_same(cam, read_opencv_calibration(tmp_path / "again.yml"), atol=1e-14)


def test_lego_through_every_converter():
    cam = read_transforms_json(DATA / "lego" / "transforms_train.json").cameras
    same = from_opencv(*to_opencv(cam), height=cam.height, width=cam.width)
    same = from_pytorch3d(**to_pytorch3d(same, in_ndc=True), in_ndc=True)
    same = from_kornia(to_kornia(same))
    _assert_same(cam, same, atol=1e-12)
