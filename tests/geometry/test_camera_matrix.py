"""Camera matrices: MVTB C / points2C / decomposeC / project_point examples, RQ, validation."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.geometry.camera_matrix import (
    camera_matrix,
    decompose_camera_matrix,
    estimate_camera_matrix,
    project_points,
    rq3,
)
from torchcam3d.geometry.primitives import chessboard_points, cube_edges, mkcube, mkgrid

from ._mvtb import F64, K_default, K_mvtb, S, rotx, roty, rotz, se3, trans


def test_mvtb_C_example():
    # MVTB: camera.C() and camera.C(SE3.Trans(0.1, 0, 0)); their pose is world_from_cam and
    # their pixels are centre-based, so C_ours = S @ C_mvtb with cam_from_world = inverse pose.
    C0 = camera_matrix(K_default(), torch.eye(4, dtype=F64))
    C1 = camera_matrix(K_default(), torch.linalg.inv(trans(0.1)))
    mv0 = torch.tensor([[800.0, 0, 500, 0], [0, 800, 500, 0], [0, 0, 1, 0]], dtype=F64)
    mv1 = torch.tensor([[800.0, 0, 500, -80], [0, 800, 500, 0], [0, 0, 1, 0]], dtype=F64)
    torch.testing.assert_close(C0, S @ mv0)
    torch.testing.assert_close(C1, S @ mv1)


def test_mvtb_project_point_example():
    # MVTB: CentralCamera.Default().project_point((0.3, 0.4, 2)) -> (620, 660), centre-based.
    C = camera_matrix(K_default(), torch.eye(4, dtype=F64))
    pix, depth = project_points(C, torch.tensor([[0.3, 0.4, 2.0]], dtype=F64))
    torch.testing.assert_close(pix, torch.tensor([[620.5, 660.5]], dtype=F64))
    assert float(depth) == 2.0


def test_mvtb_points2C_example():
    # MVTB points2C: cube of side 0.2 at objpose Trans(0.1,0.2,1.5)*RPY(0.1,0.2,0.3) (zyx),
    # camera f=15 mm, 10 um pixels, 1280x1024.  MVTB adds 0.05 px noise with its own RNG,
    # so its C matches ours (noise free) to ~0.2 %; its residual 0.0377 px is noise.
    K = K_mvtb(0.015, 10e-6, (640, 512))
    obj = trans(0.1, 0.2, 1.5) @ se3(rotz(0.3) @ roty(0.2) @ rotx(0.1))
    P = mkcube(0.2)
    pix, _ = project_points(camera_matrix(K, obj), P)
    res = estimate_camera_matrix(P, pix)
    C_mvtb = torch.tensor(
        [
            [852.8155, -233.0621, 633.5638, 740.0291],
            [222.9807, 990.0484, 294.836, 711.964],
            [-0.131, 0.0655, 0.6488, 1.0],
        ],
        dtype=F64,
    )
    back = torch.linalg.solve(S, res.C)
    back = back / back[2, 3]
    assert float((back - C_mvtb).abs().max() / C_mvtb.abs().max()) < 3e-3
    assert float(res.residual) < 1e-9
    # and the estimate decomposes into the true camera
    K2, T2 = decompose_camera_matrix(res.C)
    torch.testing.assert_close(K2, K, atol=1e-6, rtol=1e-9)
    torch.testing.assert_close(T2, obj, atol=1e-9, rtol=0)


def test_mvtb_decomposeC_example():
    # MVTB: decomposeC(CentralCamera().C(SE3(0.1, 0, 0))) -> f = 1, pp = 0, pose t = 0.1
    K = K_mvtb(1.0, 1.0, (0.0, 0.0))
    C = camera_matrix(K, torch.linalg.inv(trans(0.1)))
    K2, cam_from_world = decompose_camera_matrix(-2.5 * C)
    torch.testing.assert_close(K2, K)
    torch.testing.assert_close(torch.linalg.inv(cam_from_world), trans(0.1))


def test_camera_matrix_with_noise_has_small_residual():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(30, 3, generator=g, dtype=F64) + torch.tensor([-0.5, -0.5, 3.0], dtype=F64)
    C = camera_matrix(K_default(), se3(rotx(0.1), (0.1, 0.0, 0.2)))
    pix = project_points(C, X)[0] + 0.1 * torch.randn(30, 2, generator=g, dtype=F64)
    res = estimate_camera_matrix(X, pix)
    assert 0.05 < float(res.residual) < 0.5 and res.errors.shape == (30,)


def test_rq3_properties():
    g = torch.Generator().manual_seed(1)
    M = torch.randn(5, 3, 3, generator=g, dtype=F64)
    Rm, Q = rq3(M)
    torch.testing.assert_close(Rm @ Q, M)
    torch.testing.assert_close(Q @ Q.transpose(-1, -2), torch.eye(3, dtype=F64).expand(5, 3, 3))
    assert bool((torch.diagonal(Rm, dim1=-2, dim2=-1) > 0).all())
    torch.testing.assert_close(Rm.tril(-1), torch.zeros_like(Rm))


def test_gradcheck_camera_matrix_dlt():
    g = torch.Generator().manual_seed(2)
    X = torch.rand(7, 3, generator=g, dtype=F64) + torch.tensor([0.0, 0.0, 3.0], dtype=F64)
    C = camera_matrix(K_mvtb(1.0, 1.0, (0, 0)), se3(roty(0.1), (0.1, 0, 0)))
    pix = (
        project_points(C, X)[0] + 0.01 * torch.randn(7, 2, generator=g, dtype=F64)
    ).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: estimate_camera_matrix(X, p).C, (pix,))


def test_primitives():
    assert mkgrid(3, 1.0).shape == (9, 3) and mkcube(1.0).shape == (8, 3)
    edges = cube_edges()
    V = mkcube(2.0)
    assert bool(((V[edges[:, 0]] - V[edges[:, 1]]).norm(dim=-1) == 2.0).all())
    cb = chessboard_points(9, 6, 0.025)
    assert cb.shape == (54, 3) and float(cb[9, 1]) == 0.025 and float(cb[1, 0]) == 0.025
    moved = mkgrid(2, 1.0, world_from_object=trans(z=2.0))
    assert bool((moved[:, 2] == 2.0).all())
    with pytest.raises(ValueError, match="at least 2 points"):
        mkgrid(1)
    with pytest.raises(ValueError, match="at least 2x2"):
        chessboard_points(1, 5, 0.1)
    with pytest.raises(ValueError, match="square size must be positive"):
        chessboard_points(3, 3, 0.0)


def test_validation():
    X = mkcube(1.0) + torch.tensor([0, 0, 5.0], dtype=F64)
    pix = torch.zeros(8, 2, dtype=F64)
    with pytest.raises(ValueError, match="at least 6"):
        estimate_camera_matrix(X[:5], pix[:5])
    with pytest.raises(ShapeError, match="pixels must have shape"):
        estimate_camera_matrix(X, pix[:7])
    with pytest.raises(ValueError, match="coplanar"):
        estimate_camera_matrix(mkgrid(3, 1.0), torch.rand(9, 2, dtype=F64))
    with pytest.raises(ValueError, match="non-finite"):
        estimate_camera_matrix(X * float("nan"), pix)
    with pytest.raises(ValueError, match="singular"):
        decompose_camera_matrix(torch.zeros(3, 4, dtype=F64))
    with pytest.raises(ShapeError, match="C must have shape"):
        decompose_camera_matrix(torch.zeros(3, 3, dtype=F64))
