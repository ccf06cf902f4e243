"""Bad input raises clear errors (ShapeError / ValueError naming the argument)."""

from __future__ import annotations

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.cameras import FisheyeCamera, OrthographicCamera, PinholeCamera, concat_cameras
from torchcam3d.cameras.distortion import brown_conrady_distort, kannala_brandt_distort

K = torch.tensor([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], dtype=torch.float64)
T = torch.eye(4, dtype=torch.float64)


def cam(**kw):
    args = dict(K=K, cam_from_world=T, height=48, width=64)
    args.update(kw)
    return PinholeCamera(**args)


def test_wrong_K_shape():
    with pytest.raises(ShapeError, match=r"K must have shape"):
        cam(K=K[:2])


def test_wrong_pose_shape():
    with pytest.raises(ShapeError, match=r"cam_from_world must have shape"):
        cam(cam_from_world=T[:3])


def test_inconsistent_batch_sizes():
    with pytest.raises(ShapeError, match="inconsistent camera batch sizes"):
        cam(K=K.expand(2, 3, 3), cam_from_world=T.expand(3, 4, 4))


def test_non_positive_focal():
    bad = K.clone()
    bad[0, 0] = 0
    with pytest.raises(ValueError, match="focal length fx"):
        cam(K=bad)
    bad = K.clone()
    bad[1, 1] = -3
    with pytest.raises(ValueError, match="focal length fy"):
        cam(K=bad)


@pytest.mark.parametrize("h,w", [(0, 64), (48, -1), (48.0, 64), (True, 64)])
def test_bad_image_size(h, w):
    with pytest.raises(ValueError, match="must be a positive int"):
        cam(height=h, width=w)


def test_non_finite_inputs():
    bad = K.clone()
    bad[0, 2] = float("nan")
    with pytest.raises(ValueError, match="K contains non-finite"):
        cam(K=bad)
    badT = T.clone()
    badT[0, 3] = float("inf")
    with pytest.raises(ValueError, match="cam_from_world contains non-finite"):
        cam(cam_from_world=badT)
    with pytest.raises(ValueError, match="distortion contains non-finite"):
        cam(distortion=torch.tensor([float("nan"), 0, 0, 0, 0], dtype=torch.float64))
    c = cam()
    with pytest.raises(ValueError, match="points_world contains non-finite"):
        c.project(torch.tensor([[0.0, 0.0, float("nan")]], dtype=torch.float64))
    with pytest.raises(ValueError, match="depth contains non-finite"):
        c.unproject(torch.zeros(1, 2, dtype=torch.float64), torch.tensor([float("inf")], dtype=torch.float64))


def test_skew_and_malformed_K():
    bad = K.clone()
    bad[0, 1] = 0.1
    with pytest.raises(ValueError, match="skew"):
        cam(K=bad)
    bad = K.clone()
    bad[2, 2] = 2
    with pytest.raises(ValueError, match=r"K must have the form"):
        cam(K=bad)


def test_non_rotation_pose():
    bad = T.clone()
    bad[0, 0] = 2
    with pytest.raises(ValueError, match="must be a rotation"):
        cam(cam_from_world=bad)
    bad = T.clone()
    bad[3, 0] = 1
    with pytest.raises(ValueError, match=r"last row \[0, 0, 0, 1\]"):
        cam(cam_from_world=bad)


def test_mismatched_dtype_and_device():
    with pytest.raises(ValueError, match="dtype"):
        cam(cam_from_world=T.float())
    with pytest.raises(ValueError, match="dtype"):
        cam().project(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="dtype"):
        cam(distortion=torch.zeros(5))
    if torch.cuda.is_available():  # pragma: no cover - CPU CI
        with pytest.raises(ValueError, match="device"):
            cam().project(torch.zeros(3, 3, dtype=torch.float64, device="cuda"))


def test_bad_distortion_size():
    with pytest.raises(ShapeError, match=r"D in \(4, 5, 8\)"):
        cam(distortion=torch.zeros(6, dtype=torch.float64))
    with pytest.raises(ShapeError, match="FisheyeCamera needs distortion"):
        FisheyeCamera(K=K, height=48, width=64)
    with pytest.raises(ShapeError, match=r"D in \(4,\)"):
        FisheyeCamera(K=K, height=48, width=64, distortion=torch.zeros(5, dtype=torch.float64))
    with pytest.raises(ValueError, match="has no distortion model"):
        OrthographicCamera(K=K, height=48, width=64, distortion=torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ShapeError, match="4, 5 or 8 coefficients"):
        brown_conrady_distort(torch.zeros(2), torch.zeros(3))
    with pytest.raises(ShapeError, match="4 coefficients"):
        kannala_brandt_distort(torch.zeros(3), torch.zeros(5))


def test_learn_distortion_without_distortion():
    with pytest.raises(ValueError, match="has no distortion"):
        cam(learn_distortion=True)


def test_wrong_point_and_pixel_shapes():
    c = cam(K=K.expand(2, 3, 3))
    with pytest.raises(ShapeError, match=r"points_world must have shape \(P, 3\) or \(N=2, P, 3\)"):
        c.project(torch.zeros(5, 2, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"points_world must have shape"):
        c.project(torch.zeros(3, 5, 3, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"pixels must have shape"):
        c.unproject(torch.zeros(2, 5, 3, dtype=torch.float64), torch.zeros(2, 5, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"depth must have shape"):
        c.unproject(torch.zeros(2, 5, 2, dtype=torch.float64), torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"pixels must have shape"):
        c.rays(torch.zeros(5, dtype=torch.float64))


def test_concat_mismatch():
    with pytest.raises(ValueError, match="they must match"):
        concat_cameras([cam(), cam(height=10)])
    with pytest.raises(ValueError, match="distortion size"):
        concat_cameras([cam(), cam(distortion=torch.zeros(5, dtype=torch.float64))])
    with pytest.raises(ValueError, match="at least one camera"):
        concat_cameras([])


def test_from_fov_and_scale_validation():
    with pytest.raises(ValueError, match=r"fov_y_deg must be in \(0, 180\)"):
        PinholeCamera.from_fov(180.0, height=10, width=10)
    with pytest.raises(ShapeError, match="fov_y_deg must be a number or have shape"):
        PinholeCamera.from_fov(torch.ones(2, 2), height=10, width=10)
    with pytest.raises(ValueError, match="scale must be positive"):
        OrthographicCamera.from_scale(0.0, height=10, width=10)
    with pytest.raises(ValueError, match="height must be a positive int"):
        PinholeCamera.from_fov(60.0, height=0, width=10)


def test_look_at_degenerate():
    with pytest.raises(ValueError, match="eye and at coincide"):
        PinholeCamera.look_at([1.0, 2, 3], [1.0, 2, 3], [0.0, 1, 0], fov=60.0, height=8, width=8)
    with pytest.raises(ValueError, match="parallel to the viewing direction"):
        PinholeCamera.look_at([0.0, 0, 0], [0.0, 1, 0], [0.0, 2, 0], fov=60.0, height=8, width=8)
