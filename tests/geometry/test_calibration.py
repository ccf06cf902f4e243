"""Calibration: OpenCV's sample chessboard images, synthetic ground truth, undistortion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras.distortion import brown_conrady_distort
from torchcam3d.geometry.calibration import (
    CalibrationConfig,
    calibrate_camera,
    init_intrinsics_zhang,
    pose_from_homography,
)
from torchcam3d.geometry.homography import homography_dlt
from torchcam3d.geometry.primitives import chessboard_points
from torchcam3d.geometry.undistort import (
    find_chessboard_corners,
    optimal_new_camera_matrix,
    undistort_image,
)
from torchcam3d.lie import se3_exp

cv2 = pytest.importorskip("cv2")
DATA = Path(__file__).resolve().parents[1] / "data" / "calibration"
F64 = torch.float64


@pytest.fixture(scope="module")
def chessboard_views():
    """Corners of the 14 images, detected once per module (OpenCV's detector + cornerSubPix)."""
    obj, ours, theirs, size = [], [], [], None
    board = chessboard_points(9, 6, 0.025)
    for path in sorted(DATA.glob("left*.jpg")):
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = img.shape
        corners = find_chessboard_corners(img, (9, 6))
        if corners is None:
            continue
        obj.append(board)
        ours.append(corners)
        theirs.append((corners - 0.5).numpy().astype(np.float32)[:, None])  # back to OpenCV pixels
    return obj, ours, theirs, size


@pytest.fixture(scope="module")
def default_calibration(chessboard_views):
    obj, ours, _, (H, W) = chessboard_views
    return calibrate_camera(obj, ours, height=H, width=W)


def test_corners_match_opencv_convention(chessboard_views):
    obj, ours, theirs, _ = chessboard_views
    assert len(ours) == 14
    img = cv2.imread(str(DATA / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(img, (9, 6))
    c = cv2.cornerSubPix(
        img, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    )
    torch.testing.assert_close(ours[0], torch.from_numpy(c.reshape(-1, 2).astype(np.float64)) + 0.5)
    as_tensor = find_chessboard_corners(torch.from_numpy(img).double() / 255, (9, 6))
    torch.testing.assert_close(as_tensor, ours[0], atol=1e-3, rtol=0)
    assert find_chessboard_corners(np.zeros((50, 50), np.uint8), (9, 6)) is None


@pytest.mark.parametrize(
    "flags,config",
    [
        (0, CalibrationConfig()),
        ("CALIB_FIX_ASPECT_RATIO", CalibrationConfig(fix_aspect_ratio=True)),
    ],
    ids=["default", "fix_aspect_ratio"],
)
def test_real_images_match_opencv(chessboard_views, default_calibration, flags, config):
    obj, ours, theirs, (H, W) = chessboard_views
    res = (
        default_calibration
        if flags == 0
        else calibrate_camera(obj, ours, height=H, width=W, config=config)
    )
    cv_flags = 0 if flags == 0 else getattr(cv2, flags)
    rms, K, d, _, _, sd_int, _, per_view = cv2.calibrateCameraExtended(
        [o.numpy().astype(np.float32) for o in obj], theirs, (W, H), None, None, flags=cv_flags
    )
    K = torch.from_numpy(K)
    d = torch.from_numpy(d).flatten()
    sd = torch.from_numpy(sd_int).flatten()
    assert (
        abs(float(res.K[0, 0] / K[0, 0]) - 1) < 2e-3
        and abs(float(res.K[1, 1] / K[1, 1]) - 1) < 2e-3
    )
    # principal point: ours = OpenCV's + 0.5 (pixel-corner origin)
    assert float((res.K[:2, 2] - (K[:2, 2] + 0.5)).abs().max()) < 0.5
    assert bool(((res.distortion - d).abs() <= sd[4:9]).all())
    # our covariance estimate agrees with OpenCV's stdDeviationsIntrinsics
    # (with a fixed aspect ratio OpenCV reports the focal uncertainty on fy only)
    reported = sd[:9] > 0
    torch.testing.assert_close(
        res.std_intrinsics[reported], sd[:9][reported], rtol=0.05, atol=1e-12
    )
    assert float(res.rms) <= rms + 0.005
    assert res.cam_from_board.shape == (14, 4, 4) and res.per_view_rms.shape == (14,)
    torch.testing.assert_close(
        res.per_view_rms, torch.from_numpy(per_view).flatten(), atol=5e-3, rtol=0
    )
    assert res.camera.K.shape == (1, 3, 3) and res.camera.distortion.shape == (1, 5)
    if config.fix_aspect_ratio:
        assert float(res.K[0, 0]) == pytest.approx(float(res.K[1, 1]), rel=1e-12)


def _synthetic(noise, seed=0, views=10, coeffs=(-0.25, 0.08, 1e-3, -5e-4, -0.02)):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[820.0, 0, 330.5], [0, 815.0, 245.0], [0, 0, 1]], dtype=F64)
    dist = torch.tensor(coeffs, dtype=F64)
    board = chessboard_points(9, 6, 0.03) - torch.tensor([0.12, 0.075, 0.0], dtype=F64)
    obj, img, poses = [], [], []
    for _ in range(views):
        xi = torch.cat(
            [
                0.05 * torch.randn(2, generator=g, dtype=F64),
                torch.tensor([0.6], dtype=F64) + 0.1 * torch.randn(1, generator=g, dtype=F64),
                0.35 * torch.randn(3, generator=g, dtype=F64),
            ]
        )
        T = se3_exp(torch.cat([torch.zeros(3, dtype=F64), xi[3:]]))
        T[:3, 3] = xi[:3]
        Xc = board @ T[:3, :3].T + T[:3, 3]
        xy = brown_conrady_distort(Xc[:, :2] / Xc[:, 2:], dist)
        pix = xy * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
        obj.append(board)
        img.append(pix + noise * torch.randn(pix.shape, generator=g, dtype=F64))
        poses.append(T)
    return obj, img, K, dist, torch.stack(poses)


def test_synthetic_noise_free_recovers_truth():
    obj, img, K, dist, poses = _synthetic(0.0)
    res = calibrate_camera(obj, img, height=480, width=640)
    torch.testing.assert_close(res.K, K, atol=1e-6, rtol=1e-9)
    torch.testing.assert_close(res.distortion, dist, atol=1e-8, rtol=0)
    torch.testing.assert_close(res.cam_from_board, poses, atol=1e-8, rtol=0)
    assert float(res.rms) < 1e-8


def test_synthetic_with_noise_within_noise():
    obj, img, K, dist, _ = _synthetic(0.2, seed=1)
    res = calibrate_camera(obj, img, height=480, width=640)
    est = torch.cat([res.K[0, 0:1], res.K[1, 1:2], res.K[:2, 2], res.distortion])
    truth = torch.cat([K[0, 0:1], K[1, 1:2], K[:2, 2], dist])
    assert bool(((est - truth).abs() <= 4 * res.std_intrinsics).all())  # within 4 sigma
    assert float(res.std_intrinsics[0]) < 5.0
    # the residual RMS matches the noise level (2 coordinates, 0.2 px each, minus the dof)
    assert 0.15 < float(res.rms) < 0.3


def test_options_fix_principal_point_zero_tangent_eight_coefficients():
    obj, img, K, _, _ = _synthetic(0.0, coeffs=(-0.2, 0.05, 0.0, 0.0, 0.0))
    cfg = CalibrationConfig(fix_principal_point=True, zero_tangent=True)
    K_init = K.clone()
    res = calibrate_camera(obj, img, height=480, width=640, K_init=K_init, config=cfg)
    torch.testing.assert_close(res.K[:2, 2], K[:2, 2])
    assert float(res.distortion[2:4].abs().max()) == 0.0
    res8 = calibrate_camera(
        obj, img, height=480, width=640, config=CalibrationConfig(num_coefficients=8)
    )
    assert res8.distortion.shape == (8,) and float(res8.rms) < 1e-6
    res_k3 = calibrate_camera(obj, img, height=480, width=640, config=CalibrationConfig(fix_k=(3,)))
    assert float(res_k3.distortion[4]) == 0.0 and float(res_k3.rms) < 1e-6


def test_zhang_initialisation_and_pose():
    obj, img, K, _, poses = _synthetic(0.0, coeffs=(0.0, 0.0, 0.0, 0.0, 0.0))
    Hs = torch.stack([homography_dlt(o[:, :2], x) for o, x in zip(obj, img, strict=True)])
    K0 = init_intrinsics_zhang(Hs, height=480, width=640)
    torch.testing.assert_close(K0, K, atol=1e-6, rtol=1e-8)
    torch.testing.assert_close(pose_from_homography(K, Hs), poses, atol=1e-9, rtol=0)
    Kc = init_intrinsics_zhang(Hs[:2], height=480, width=640)  # 2 views: centred principal point
    assert float(Kc[0, 2]) == 320.0 and abs(float(Kc[0, 0]) - 820) < 40


def test_undistort_image_matches_opencv(chessboard_views, default_calibration):
    obj, ours, _, (H, W) = chessboard_views
    res = default_calibration
    img = cv2.imread(str(DATA / "left12.jpg"), cv2.IMREAD_GRAYSCALE)
    K_cv = res.K.clone()
    K_cv[:2, 2] -= 0.5
    und = (
        undistort_image(torch.from_numpy(img).double()[None] / 255, res.K, res.distortion)[0] * 255
    )
    ref = cv2.undistort(img, K_cv.numpy(), res.distortion.numpy()).astype(np.float64)
    diff = (und - torch.from_numpy(ref)).abs()[10:-10, 10:-10]
    assert float(diff.mean()) < 1.0
    for alpha in (0.0, 1.0):
        nK, _ = cv2.getOptimalNewCameraMatrix(K_cv.numpy(), res.distortion.numpy(), (W, H), alpha)
        ours_nK = optimal_new_camera_matrix(res.K, res.distortion, height=H, width=W, alpha=alpha)
        nK = torch.from_numpy(nK)
        nK[:2, 2] += 0.5
        torch.testing.assert_close(
            ours_nK, nK, atol=0.05, rtol=0
        )  # OpenCV undistorts points iteratively
    und1 = undistort_image(
        torch.from_numpy(img).double()[None] / 255, res.K, res.distortion, alpha=1.0
    )
    assert und1.shape == (1, H, W)


def test_undistort_gradients_flow():
    img = torch.rand(1, 1, 12, 16, dtype=F64, requires_grad=True)
    K = torch.tensor([[20.0, 0, 8], [0, 20, 6], [0, 0, 1]], dtype=F64)
    d = torch.tensor([-0.1, 0.01, 0, 0, 0], dtype=F64, requires_grad=True)
    undistort_image(img, K, d).sum().backward()
    assert img.grad is not None and d.grad is not None and bool(torch.isfinite(d.grad).all())


def test_validation():
    obj, img, *_ = _synthetic(0.0, views=3)
    with pytest.raises(ValueError, match="3 object point sets but 2"):
        calibrate_camera(obj, img[:2], height=480, width=640)
    with pytest.raises(ShapeError, match=r"image_points\[0\] must have shape"):
        calibrate_camera(obj, [img[0][:10]] + img[1:], height=480, width=640)
    bad = [o.clone() for o in obj]
    bad[1][0, 2] = 0.1
    with pytest.raises(ValueError, match="not planar"):
        calibrate_camera(bad, img, height=480, width=640)
    with pytest.raises(ValueError, match="at least 4 per view"):
        calibrate_camera([o[:3] for o in obj], [x[:3] for x in img], height=480, width=640)
    nan = [x.clone() for x in img]
    nan[0][0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        calibrate_camera(obj, nan, height=480, width=640)
    with pytest.raises(ValueError, match="at least 2 views"):
        calibrate_camera(obj[:1], img[:1], height=480, width=640)
    with pytest.raises(TypeError, match="sequences"):
        calibrate_camera(torch.stack(obj), torch.stack(img), height=480, width=640)
    with pytest.raises(ValueError, match="num_coefficients"):
        CalibrationConfig(num_coefficients=6)
    with pytest.raises(ValueError, match="alpha must be"):
        optimal_new_camera_matrix(torch.eye(3, dtype=F64), None, height=4, width=4, alpha=2.0)
    with pytest.raises(ValueError, match="4, 5 or 8"):
        undistort_image(
            torch.zeros(1, 4, 4, dtype=F64), torch.eye(3, dtype=F64), torch.zeros(3, dtype=F64)
        )


def test_fisheye_calibration_recovers_truth_and_matches_opencv():
    # synthetic views generated with the cameras module's FisheyeCamera (independent model code)
    from torchcam3d.cameras import FisheyeCamera

    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[300.0, 0, 322.0], [0, 302.0, 241.0], [0, 0, 1]], dtype=F64)
    k = torch.tensor([0.05, -0.02, 0.004, -0.001], dtype=F64)
    board = chessboard_points(9, 6, 0.03) - torch.tensor([0.12, 0.075, 0.0], dtype=F64)
    obj, img, poses = [], [], []
    for _ in range(8):
        rot = 0.4 * torch.randn(3, generator=g, dtype=F64)
        T = se3_exp(torch.cat([torch.zeros(3, dtype=F64), rot]))
        T[:3, 3] = torch.cat(
            [0.05 * torch.randn(2, generator=g, dtype=F64), torch.tensor([0.35], dtype=F64)]
        )
        pix, _ = FisheyeCamera(K=K, cam_from_world=T, height=480, width=640, distortion=k).project(
            board
        )
        obj.append(board)
        img.append(pix[0])
        poses.append(T)
    res = calibrate_camera(
        obj, img, height=480, width=640, config=CalibrationConfig(model="fisheye")
    )
    torch.testing.assert_close(res.K, K, atol=1e-6, rtol=0)
    torch.testing.assert_close(res.distortion, k, atol=1e-8, rtol=0)
    torch.testing.assert_close(res.cam_from_board, torch.stack(poses), atol=1e-8, rtol=0)
    assert type(res.camera).__name__ == "FisheyeCamera" and float(res.rms) < 1e-8
    _, Kc, Dc, _, _ = cv2.fisheye.calibrate(
        [o.numpy().reshape(-1, 1, 3) for o in obj],
        [(i - 0.5).numpy().reshape(-1, 1, 2) for i in img],
        (640, 480),
        None,
        None,
        flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC,
    )
    Kc = torch.from_numpy(Kc)
    torch.testing.assert_close(res.K[:2, :2], Kc[:2, :2], atol=1e-6, rtol=0)
    torch.testing.assert_close(res.K[:2, 2], Kc[:2, 2] + 0.5, atol=1e-6, rtol=0)
    torch.testing.assert_close(res.distortion, torch.from_numpy(Dc).flatten(), atol=1e-8, rtol=0)
    with pytest.raises(ValueError, match="k1..k4"):
        CalibrationConfig(model="fisheye", fix_k=(5,))
    with pytest.raises(ValueError, match="model must be"):
        CalibrationConfig(model="omnidir")


def test_gradcheck_refined_calibration():
    # implicit (Gauss-Newton) gradients of the LM solution, exact for zero-residual data; the
    # input is a small perturbation direction of the corners of view 0
    obj, img, *_ = _synthetic(0.0, views=4, coeffs=(-0.1, 0.01, 0.0, 0.0, 0.0))
    direction = torch.randn(img[0].shape, generator=torch.Generator().manual_seed(3), dtype=F64)

    def fk(s):
        pts = [img[0] + s * direction] + img[1:]
        res = calibrate_camera(
            obj, pts, height=480, width=640, config=CalibrationConfig(num_coefficients=4)
        )
        return torch.cat([res.K[0, :], res.K[1, 1:], res.distortion])

    # The LM stops (step / cost tests) with the solution of a perturbed input up to ~1e-9 px
    # from its optimum, and finite differences divide that by eps: with the default
    # eps = 1e-6 the worst entry used 60 % of the tolerance (125 % at eps = 5e-7).  With
    # eps = 1e-4 it uses under 1 % for every eps in 3e-5 .. 3e-4, and the O(eps^2)
    # truncation error is smaller still.
    s = torch.zeros((), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(fk, (s,), eps=1e-4, atol=1e-5, rtol=1e-4)
