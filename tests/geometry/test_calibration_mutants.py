"""calibrate_camera details the other tests leave open (mutation-testing survivors): a fixed
aspect ratio other than 1 and the analytic normal equations of the pinhole model."""

import pytest
import torch

from torchcam3d.cameras.distortion import brown_conrady_distort
from torchcam3d.geometry import CalibrationConfig, calibrate_camera, chessboard_points
from torchcam3d.geometry import calibration as calib_mod
from torchcam3d.lie import so3_exp

F64 = torch.float64


def _views(K, dist, views=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    board = chessboard_points(9, 6, 0.03) - torch.tensor([0.12, 0.075, 0.0], dtype=F64)
    obj, img = [], []
    for _ in range(views):
        R = so3_exp(0.35 * torch.randn(3, generator=g, dtype=F64))
        t = torch.cat([0.05 * torch.randn(2, generator=g, dtype=F64),
                       0.6 + 0.1 * torch.randn(1, generator=g, dtype=F64)])
        Xc = board @ R.T + t
        xy = brown_conrady_distort(Xc[:, :2] / Xc[:, 2:], dist)
        obj.append(board)
        img.append(xy * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2])
    return obj, img


def test_fixed_aspect_ratio_other_than_one_is_kept_and_truth_recovered():
    K = torch.tensor([[820.0, 0, 330.5], [0, 779.0, 245.0], [0, 0, 1]], dtype=F64)  # fy/fx 0.95
    dist = torch.tensor([-0.25, 0.08, 1e-3, -5e-4, -0.02], dtype=F64)
    obj, img = _views(K, dist)
    K0 = torch.tensor([[790.0, 0, 320.0], [0, 750.5, 240.0], [0, 0, 1]], dtype=F64)  # 0.95 too
    res = calibrate_camera(obj, img, height=480, width=640, K_init=K0,
                           config=CalibrationConfig(fix_aspect_ratio=True))
    assert float(res.K[1, 1] / res.K[0, 0]) == pytest.approx(0.95, rel=1e-12)
    torch.testing.assert_close(res.K, K, atol=1e-6, rtol=1e-9)
    assert float(res.rms) < 1e-8


def test_pinhole_calibration_uses_the_analytic_normal_equations(monkeypatch):
    calls = []
    original = calib_mod._Model.normal_equations

    def spy(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(calib_mod._Model, "normal_equations", spy)
    K = torch.tensor([[820.0, 0, 330.5], [0, 815.0, 245.0], [0, 0, 1]], dtype=F64)
    dist = torch.tensor([-0.25, 0.08, 1e-3, -5e-4, -0.02], dtype=F64)
    obj, img = _views(K, dist, views=6, seed=1)
    res = calibrate_camera(obj, img, height=480, width=640)
    torch.testing.assert_close(res.K, K, atol=1e-6, rtol=1e-9)
    assert len(calls) >= 3  # one per linearisation of the LM loop
