"""Analytic projection Jacobians against autograd where the other tests do not look: the
fisheye model's small-angle series branch and the orthographic model's validity rule."""

import torch
from torch.autograd.functional import jacobian

from torchcam3d.cameras.jacobians import (
    fisheye_project_jacobians,
    orthographic_project_jacobians,
)
from torchcam3d.cameras.projection import fisheye_project, orthographic_project

DT = torch.float64
INTR = torch.tensor([500.0, 480.0, 320.0, 240.0], dtype=DT)


def test_fisheye_point_jacobian_in_the_small_angle_series_branch():
    # s^2 = (x/z)^2 + (y/z)^2 below 0.1 eps^(1/3) (~6.1e-7 in float64): the series branch
    dist = torch.tensor([0.8, -0.6, 0.05, -0.01], dtype=DT)
    pts = torch.tensor([[6.0e-4, 3.0e-4, 1.0], [-5.0e-4, 4.0e-4, 1.0]], dtype=DT)
    assert float(((pts[:, :2] / pts[:, 2:]) ** 2).sum(-1).max()) < 6.0e-7
    J = fisheye_project_jacobians(pts, INTR, dist)
    for i in range(pts.shape[0]):
        ref = jacobian(lambda p: fisheye_project(p, INTR, dist)[0], pts[i])
        assert torch.allclose(J.d_points_cam[i], ref, rtol=0, atol=1e-11)
        assert torch.allclose(J.pixels[i], fisheye_project(pts[i], INTR, dist)[0], atol=1e-12)


def test_fisheye_point_jacobian_just_outside_the_series_branch():
    dist = torch.tensor([0.8, -0.6, 0.05, -0.01], dtype=DT)
    pts = torch.tensor([[2.0e-3, -1.0e-3, 1.0]], dtype=DT)
    J = fisheye_project_jacobians(pts, INTR, dist)
    ref = jacobian(lambda p: fisheye_project(p, INTR, dist)[0], pts[0])
    assert torch.allclose(J.d_points_cam[0], ref, rtol=0, atol=1e-9)


def test_orthographic_jacobians_valid_for_any_positive_depth():
    pts = torch.tensor([[0.3, -0.2, 0.25], [0.1, 0.1, 0.9], [0.0, 0.0, 3.0], [0.2, 0.1, -0.5]],
                       dtype=DT)
    J = orthographic_project_jacobians(pts, INTR)
    pix, _, valid = orthographic_project(pts, INTR)
    assert J.valid.tolist() == [True, True, True, False]
    assert valid.tolist() == J.valid.tolist()
    assert torch.allclose(J.pixels[:3], pix[:3])
    expect = torch.tensor([[500.0, 0, 0], [0, 480.0, 0]], dtype=DT)
    for i in range(3):
        assert torch.equal(J.d_points_cam[i], expect)
    assert torch.equal(J.d_points_cam[3], torch.zeros(2, 3, dtype=DT))
