"""Plücker lines, line/quadric projection, visual-servo Jacobians, flow fields (MVTB examples)."""

from __future__ import annotations

import math

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras.conventions import fov_from_focal
from torchcam3d.geometry.camera_matrix import camera_matrix, project_points
from torchcam3d.geometry.lines import (
    adjugate,
    pixel_rays_plucker,
    plucker_closest_points,
    plucker_intersection,
    plucker_join,
    plucker_matrix,
    plucker_point_nearest_origin,
    project_line,
    project_quadric,
)
from torchcam3d.geometry.visjac import (
    flowfield,
    visjac_e,
    visjac_l,
    visjac_p,
    visjac_p_normalised,
    visjac_p_polar,
)

from ._mvtb import F64, S_INV, K_default, K_mvtb, S, rotx, se3, trans


def _unit_sign(v, ref):
    """``v / ||v||`` with the sign that makes the inner product with ``ref`` positive (tie-safe,
    unlike a sign taken from the largest entry)."""
    v = v / v.norm()
    return v * torch.sign((v * ref).sum())


def test_mvtb_default_camera_K_and_fov():
    # MVTB CentralCamera.Default(): K = [[800, 0, 500], [0, 800, 500], [0, 0, 1]] with
    # centre-based pixels -> principal point 500.5 here; fov() = [1.1172, 1.1172].
    K = K_default()
    torch.testing.assert_close(
        K, torch.tensor([[800.0, 0, 500.5], [0, 800, 500.5], [0, 0, 1]], dtype=F64)
    )
    fov = fov_from_focal(K[0, 0], 1000)
    assert float(fov) == pytest.approx(1.1172, abs=1e-4)


def test_mvtb_plucker_join_and_project_line():
    # MVTB: Line3.Join((-3,-4,5), (5,2,6)) = Plucker([-34, 43, 14, -8, -6, -1]);
    # CentralCamera().project_line(line) = (0.7907, -1, -0.3256) up to scale, for a camera with
    # f = 1, unit pixels, principal point 0 (0.5 in our pixels): l_mvtb = S^T l_ours.
    L = plucker_join(torch.tensor([-3.0, -4, 5], dtype=F64), torch.tensor([5.0, 2, 6], dtype=F64))
    torch.testing.assert_close(L, torch.tensor([-34.0, 43, 14, -8, -6, -1], dtype=F64))
    line = project_line(K_mvtb(1.0, 1.0, (0.0, 0.0)), torch.eye(4, dtype=F64), L)
    mv = torch.tensor([0.7907, -1.0, -0.3256], dtype=F64)
    torch.testing.assert_close(_unit_sign(line @ S, mv), mv / mv.norm(), atol=1e-4, rtol=0)


def test_project_line_contains_projected_points():
    K = K_default()
    T = se3(rotx(0.1), (0.1, -0.2, 0.5))
    p, q = torch.tensor([0.3, -0.2, 4.0], dtype=F64), torch.tensor([-0.5, 0.4, 6.0], dtype=F64)
    line = project_line(K, T, plucker_join(p, q))
    pix, _ = project_points(camera_matrix(K, T), torch.stack([p, q, 0.3 * p + 0.7 * q]))
    d = torch.cat([pix, torch.ones(3, 1, dtype=F64)], -1) @ line
    assert float(d.abs().max()) < 1e-9


def test_mvtb_ray_example():
    # MVTB CentralCamera.Default().ray((100, 200)) = Plucker([0, 0, 0, -0.5, -0.375, 1])
    L = pixel_rays_plucker(
        K_default(), torch.eye(4, dtype=F64), torch.tensor([[100.5, 200.5]], dtype=F64)
    )
    torch.testing.assert_close(L[0], torch.tensor([0.0, 0, 0, -0.5, -0.375, 1], dtype=F64))


def test_mvtb_project_quadric_example():
    # MVTB: unit sphere, camera pose Trans(0.2, 0.1, -5) * Rx(0.2), f = 15 mm: it prints the dual
    # conic P Q* P^T (its pixels): dual_ours = S dual_mvtb S^T.
    K = K_mvtb(0.015, 10e-6, (500, 500))
    cam_from_world = torch.linalg.inv(trans(0.2, 0.1, -5) @ se3(rotx(0.2)))
    Q = torch.diag(torch.tensor([1.0, 1, 1, -1], dtype=F64))
    mv = torch.tensor(
        [
            [-2166031.6261, -7965097.3688, -10128.1232],
            [-7965097.3688, -11963644.9528, -18212.0607],
            [-10128.1232, -18212.0607, -23.2084],
        ],
        dtype=F64,
    )
    dual = project_quadric(K, cam_from_world, Q, dual=True)
    back = S_INV @ dual @ S_INV.T
    torch.testing.assert_close(
        back / back[2, 2], mv / mv[2, 2], rtol=1e-5, atol=1e-3
    )  # 4 printed decimals
    # the point conic passes through the silhouette: tangent rays touch the sphere
    conic = project_quadric(K, cam_from_world, Q)
    torch.testing.assert_close(adjugate(dual) / adjugate(dual).norm(), conic)


def test_plucker_geometry():
    a, b = torch.tensor([1.0, 0, 0], dtype=F64), torch.tensor([1.0, 1, 0], dtype=F64)
    L1 = plucker_join(a, b)  # x = 1, z = 0, along y
    L2 = plucker_join(
        torch.tensor([0.0, 2, 1], dtype=F64), torch.tensor([3.0, 2, 1], dtype=F64)
    )  # y=2, z=1
    p1, p2, d = plucker_closest_points(L1, L2)
    torch.testing.assert_close(p1, torch.tensor([1.0, 2, 0], dtype=F64))
    torch.testing.assert_close(p2, torch.tensor([1.0, 2, 1], dtype=F64))
    assert float(d) == pytest.approx(1.0)
    L3 = plucker_join(torch.tensor([0.0, 2, 0], dtype=F64), torch.tensor([3.0, 2, 0], dtype=F64))
    torch.testing.assert_close(plucker_intersection(L1, L3), torch.tensor([1.0, 2, 0], dtype=F64))
    torch.testing.assert_close(
        plucker_point_nearest_origin(L1), torch.tensor([1.0, 0, 0], dtype=F64)
    )
    M = plucker_matrix(L1)
    torch.testing.assert_close(M, -M.T)
    assert float(torch.linalg.matrix_rank(M)) == 2
    with pytest.raises(ValueError, match="do not intersect"):
        plucker_intersection(L1, L2)
    with pytest.raises(ValueError, match="parallel"):
        plucker_closest_points(L1, plucker_join(a + 1, b + 1))
    with pytest.raises(ShapeError, match="p must have shape"):
        plucker_join(torch.zeros(2), torch.zeros(3))


def test_mvtb_visjac_p_example():
    # MVTB: CentralCamera.Default().visjac_p((200, 300), 2); pixel (200, 300) -> (200.5, 300.5)
    J = visjac_p(K_default(), torch.tensor([200.5, 300.5], dtype=F64), 2.0)
    mv = torch.tensor(
        [[-400.0, 0, -150, 75, -912.5, -200], [0, -400, -100, 850, -75, 300]], dtype=F64
    )
    torch.testing.assert_close(J, mv)


def test_mvtb_visjac_p_polar_example():
    # MVTB visjac_p_polar((200, 300), 2) prints -J in our convention: its rows are the
    # derivatives for the opposite velocity sign (compare visjac_p, where both agree).
    J = visjac_p_polar(torch.tensor([200.0, 300.0], dtype=F64), 2.0)
    mv = torch.tensor(
        [
            [0.0015, 0.0008, 0.0, -0.0016, 0.0029, 1.0],
            [0.2436, -0.4366, -150.0, 78597.63, 43847.3779, 0.0],
        ],
        dtype=F64,
    )
    torch.testing.assert_close(-J, mv, atol=6e-5, rtol=1e-6)


def test_visjac_p_polar_consistent_with_cartesian():
    g = torch.Generator().manual_seed(0)
    xy = torch.randn(5, 2, generator=g, dtype=F64) * 0.3
    Jc = visjac_p_normalised(xy, 2.5)
    r = xy.norm(dim=-1)
    phi = torch.atan2(xy[:, 1], xy[:, 0])
    Jp = visjac_p_polar(torch.stack([phi, r], -1), 2.5)
    c, s = torch.cos(phi), torch.sin(phi)
    dr = c[:, None] * Jc[:, 0] + s[:, None] * Jc[:, 1]
    dphi = (-s[:, None] * Jc[:, 0] + c[:, None] * Jc[:, 1]) / r[:, None]
    torch.testing.assert_close(Jp[:, 1], dr)
    torch.testing.assert_close(Jp[:, 0], dphi)


def test_mvtb_visjac_l_example():
    J = visjac_l(torch.tensor([0.2, 500.0], dtype=F64), torch.tensor([0.0, 0, 1, -3], dtype=F64))
    mv = torch.tensor(
        [
            [-0.0, -0.0, 0.0, -490.0333, -99.3347, -1.0],
            [-0.3267, -0.0662, 166.6667, 49667.5314, -245017.6245, 0.0],
        ],
        dtype=F64,
    )
    torch.testing.assert_close(J, mv, atol=6e-5, rtol=1e-7)


def _ellipse_params(points):
    u, v = points[:, 0], points[:, 1]
    A = torch.stack([v * v, -2 * u * v, 2 * u, 2 * v, torch.ones_like(u)], -1)
    return torch.linalg.lstsq(A, -(u * u)[:, None]).solution[:, 0]


def test_visjac_e_matches_finite_differences():
    # MVTB's visjac_e example has no printed output; check against the actual motion of a circle
    t = torch.linspace(0, 2 * math.pi, 40, dtype=F64)[:-1]
    circle = torch.stack(
        [0.3 + 0.2 * torch.cos(t), -0.1 + 0.2 * torch.sin(t), torch.full_like(t, 2.0)], -1
    )
    plane = torch.tensor([0.0, 0, 1, -2.0], dtype=F64)  # Z = 2
    E = _ellipse_params(circle[:, :2] / circle[:, 2:])
    J = visjac_e(E, plane)
    nu = torch.tensor([0.1, -0.2, 0.3, 0.05, -0.1, 0.2], dtype=F64)
    h = 1e-6
    moved = circle - h * (nu[:3] + torch.linalg.cross(nu[3:].expand_as(circle), circle))
    dE = (_ellipse_params(moved[:, :2] / moved[:, 2:]) - E) / h
    torch.testing.assert_close(J @ nu, dE, rtol=1e-4, atol=1e-5)


def test_visjac_p_matches_finite_differences():
    X = torch.tensor([[0.3, -0.2, 2.0], [-0.4, 0.1, 3.0]], dtype=F64)
    nu = torch.tensor([0.1, -0.2, 0.3, 0.05, -0.1, 0.2], dtype=F64)
    h = 1e-7
    moved = X - h * (nu[:3] + torch.linalg.cross(nu[3:].expand_as(X), X))
    d = (moved[:, :2] / moved[:, 2:] - X[:, :2] / X[:, 2:]) / h
    torch.testing.assert_close(
        visjac_p_normalised(X[:, :2] / X[:, 2:], X[:, 2]) @ nu, d, rtol=1e-5, atol=1e-6
    )


def test_flowfield():
    # MVTB CentralCamera.Default().flowfield([0, 0, 0, 0, 1, 0]): rotation about y moves all
    # points left (negative u) with a v component proportional to x y.
    pix, flow = flowfield(
        K_default(), torch.tensor([0.0, 0, 0, 0, 1, 0], dtype=F64), height=1000, width=1000
    )
    assert pix.shape == flow.shape and pix.shape[0] == 400
    assert bool((flow[:, 0] < 0).all())
    c = int((pix - 500.5).norm(dim=-1).argmin())
    x = float((pix[c, 0] - 500.5) / 800)
    assert float(flow[c, 0]) == pytest.approx(-800 * (1 + x * x), rel=1e-9)


def test_validation():
    with pytest.raises(ValueError, match="d != 0"):
        visjac_l(torch.tensor([0.2, 1.0], dtype=F64), torch.tensor([0.0, 0, 1, 0], dtype=F64))
    with pytest.raises(ValueError, match="not describe an ellipse"):
        visjac_e(
            torch.tensor([-1.0, 0, 0, 0, -1], dtype=F64), torch.tensor([0.0, 0, 1, -1], dtype=F64)
        )
    with pytest.raises(ValueError, match="empty"):
        visjac_e(
            torch.tensor([1.0, 0, 0, 0, 1], dtype=F64), torch.tensor([0.0, 0, 1, -1], dtype=F64)
        )
    with pytest.raises(ShapeError, match="velocity must have shape"):
        flowfield(K_default(), torch.zeros(5, dtype=F64), height=10, width=10)
    with pytest.raises(ShapeError, match="Q must have shape"):
        project_quadric(K_default(), torch.eye(4, dtype=F64), torch.eye(3, dtype=F64))
