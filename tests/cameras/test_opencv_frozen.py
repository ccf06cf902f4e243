"""Frozen OpenCV reference values (no OpenCV needed); regenerate with fixtures/make_opencv_fixtures.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, PinholeCamera
from torchcam3d.cameras.distortion import brown_conrady_undistort, kannala_brandt_undistort
from torchcam3d.lie import se3_from_rt

REF = json.loads((Path(__file__).parent / "fixtures" / "opencv_reference.json").read_text())
F64 = torch.float64


def _tensor(x):
    return torch.tensor(x, dtype=F64)


def _K_ours():
    K = _tensor(REF["K"])
    K[0, 2] += 0.5  # OpenCV pixel centres are integers; ours are at +0.5
    K[1, 2] += 0.5
    return K


def _pose():
    return se3_from_rt(_tensor(REF["R"]), _tensor(REF["tvec"]))


@pytest.mark.parametrize("name", list(REF["cases"]))
def test_project_points_frozen(name):
    case = REF["cases"][name]
    dist = _tensor(case["dist"]) if case["dist"] else None
    cam = PinholeCamera(K=_K_ours(), cam_from_world=_pose(), height=480, width=640, distortion=dist)
    pixels, _ = cam.project(_tensor(REF["points_world"]))
    assert (pixels[0] - (_tensor(case["pixels"]) + 0.5)).abs().max() < 1e-9


@pytest.mark.parametrize("name", ["bc5", "rational8"])
def test_undistort_points_frozen(name):
    case = REF["cases"][name]
    K = _tensor(REF["K"])
    xy_d = (_tensor(case["pixels"]) - K[:2, 2]) / K.diagonal()[:2]
    xy, valid = brown_conrady_undistort(xy_d, _tensor(case["dist"]))
    assert valid.all()
    assert (xy - _tensor(case["undistorted"])).abs().max() < 1e-8


@pytest.mark.parametrize("name", list(REF["cases"]))
def test_jacobian_blocks_frozen(name):
    case = REF["cases"][name]
    dist = _tensor(case["dist"]) if case["dist"] else None
    cam = PinholeCamera(K=_K_ours(), cam_from_world=_pose(), height=480, width=640, distortion=dist)
    J = cam.project_jacobians(_tensor(REF["points_world"]))
    P = len(REF["points_world"])
    J_cv = _tensor(case["jacobian"]).reshape(P, 2, -1)  # OpenCV pads an empty distortion to 5
    ours_t = J.d_pose[0, :, :, :3]  # left perturbation translation block == d/dt
    D = len(case["dist"])
    for ours, ref in ((ours_t, J_cv[..., 3:6]), (J.d_intrinsics[0], J_cv[..., 6:10])):
        assert ((ours - ref).abs().max() / ref.abs().max()) < 1e-6
    if D:
        ref = J_cv[..., 10 : 10 + D]
        assert ((J.d_distortion[0] - ref).abs().max() / ref.abs().max()) < 1e-6


def test_fisheye_frozen():
    f = REF["fisheye"]
    cam = FisheyeCamera(K=_K_ours(), cam_from_world=_pose(), height=480, width=640, distortion=_tensor(f["dist"]))
    pixels, _, valid = cam.project(_tensor(f["points_world"]), return_valid=True)
    assert valid.all()
    assert (pixels[0] - (_tensor(f["pixels"]) + 0.5)).abs().max() < 1e-9
    K = _tensor(REF["K"])
    xy_d = (_tensor(f["pixels"]) - K[:2, 2]) / K.diagonal()[:2]
    xy, v = kannala_brandt_undistort(xy_d, _tensor(f["dist"]))
    assert v.all() and (xy - _tensor(f["undistorted"])).abs().max() < 1e-8
