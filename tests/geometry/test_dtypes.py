"""dtype follows the inputs (float32 in -> float32 out) for the main estimators."""

from __future__ import annotations

import torch

from torchcam3d.geometry import (
    apply_homography,
    calibrate_camera,
    camera_matrix,
    chessboard_points,
    find_essential,
    find_fundamental,
    find_homography,
    project_points,
    solve_pnp,
    triangulate,
)
from torchcam3d.lie import se3_exp

F32 = torch.float32


def _scene():
    g = torch.Generator().manual_seed(0)
    X = (torch.rand(60, 3, generator=g) * 2 - 1 + torch.tensor([0.0, 0.0, 6.0])).to(F32)
    K = torch.tensor([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]], dtype=F32)
    T2 = se3_exp(torch.tensor([-1.0, 0.1, 0.0, 0.02, -0.1, 0.03], dtype=F32))
    P = camera_matrix(K, torch.stack([torch.eye(4, dtype=F32), T2]))
    x = torch.stack([project_points(P[v], X)[0] for v in range(2)])
    return X, x, K, T2, P


def test_float32_estimators():
    X, x, K, T2, P = _scene()
    H = torch.tensor([[1.1, 0.05, 20.0], [-0.03, 0.95, 10.0], [2e-4, 1e-4, 1.0]], dtype=F32)
    rh = find_homography(
        x[0], apply_homography(H, x[0]), method="ransac", generator=torch.Generator().manual_seed(0)
    )
    assert rh.H.dtype == F32 and float((rh.H - H).abs().max()) < 1e-2
    rf = find_fundamental(x[0], x[1], method="ransac", generator=torch.Generator().manual_seed(0))
    assert rf.F.dtype == F32 and float(rf.errors.max()) < 0.05
    re = find_essential(x[0], x[1], K, generator=torch.Generator().manual_seed(0))
    assert re.E.dtype == F32 and float(re.errors.max()) < 0.05
    rt = triangulate(P, x, refine=True)
    assert rt.points_world.dtype == F32 and float((rt.points_world - X).abs().max()) < 1e-2
    rp = solve_pnp(X, x[1], K)
    assert rp.cam_from_world.dtype == F32 and float((rp.cam_from_world - T2).abs().max()) < 1e-3


def test_float32_calibration():
    g = torch.Generator().manual_seed(1)
    K = torch.tensor([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]], dtype=F32)
    board = (
        chessboard_points(9, 6, 0.03) - torch.tensor([0.12, 0.075, 0.0], dtype=torch.float64)
    ).to(F32)
    obj, img = [], []
    for _ in range(6):
        T = se3_exp(
            torch.cat([torch.tensor([0.0, 0.0, 0.6]), 0.3 * torch.randn(3, generator=g)]).to(F32)
        )
        T[:3, 3] = torch.tensor([0.0, 0.0, 0.6], dtype=F32)
        obj.append(board)
        img.append(project_points(camera_matrix(K, T), board)[0])
    res = calibrate_camera(obj, img, height=480, width=640)
    assert res.K.dtype == F32 and res.cam_from_board.dtype == F32
    assert float((res.K - K).abs().max()) < 0.5 and float(res.rms) < 1e-2
