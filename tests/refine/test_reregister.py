"""Re-registration of outlying cameras: hypotheses, focus point, and recovery of a lost camera."""

import math

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.cameras.transforms import look_at_cam_from_world
from torchcam3d.lie import se3_exp
from torchcam3d.refine.metrics import rotation_error_deg
from torchcam3d.refine.reregister import (
    ReregisterConfig,
    camera_residuals,
    focus_point,
    look_at_hypotheses,
    reregister_outliers,
)

# Coloured soft balls around the origin: an asymmetric scene rendered in closed form.
_CENTERS = torch.tensor([[0.0, 0.0, 0.0], [0.7, 0.0, 0.1], [0.0, 0.6, -0.2], [-0.4, -0.4, 0.5],
                         [0.2, -0.6, -0.4]], dtype=torch.float64)
_RADII = torch.tensor([0.45, 0.25, 0.3, 0.22, 0.2], dtype=torch.float64)
_COLORS = torch.tensor([[0.9, 0.2, 0.1], [0.1, 0.8, 0.2], [0.2, 0.3, 0.9], [0.9, 0.9, 0.1],
                        [0.7, 0.1, 0.8]], dtype=torch.float64)


def _render(origins, directions):
    """Soft silhouettes of the balls over a white background (differentiable)."""
    rel = _CENTERS - origins.unsqueeze(-2)  # (B, K, 3)
    along = (rel * directions.unsqueeze(-2)).sum(-1, keepdim=True)
    dist = (rel - along * directions.unsqueeze(-2)).norm(dim=-1)  # ray-to-centre distance
    alpha = torch.sigmoid((_RADII - dist) / 0.03) * (along.squeeze(-1) > 0)
    # nearer balls first: composite in order of depth
    order = torch.argsort(along.squeeze(-1), dim=-1)
    a = torch.gather(alpha, -1, order)
    c = _COLORS[order]  # (B, K, 3)
    trans = torch.cumprod(torch.cat((torch.ones_like(a[..., :1]), 1 - a[..., :-1]), -1), -1)
    w = (a * trans).unsqueeze(-1)
    return (w * c).sum(-2) + (1 - w.sum(-2))


def _sphere_cameras(n=24, radius=4.0):
    eyes = []
    for i in range(n):
        az = 2 * math.pi * i / n
        el = math.radians(15 + 40 * ((i * 7) % n) / n)
        eyes.append([radius * math.cos(el) * math.cos(az), radius * math.cos(el) * math.sin(az),
                     radius * math.sin(el)])
    eyes = torch.tensor(eyes, dtype=torch.float64)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3)
    return look_at_cam_from_world(eyes, torch.zeros(n, 3, dtype=torch.float64), up)


def _camera(T, learn=False):
    K = torch.tensor([[40.0, 0, 16], [0, 40, 16], [0, 0, 1]], dtype=torch.float64)
    return PinholeCamera(K=K, cam_from_world=T, height=32, width=32, learn_pose=learn,
                         pose_frame="world", shared_intrinsics=True, shared_focal=True)


def _images(T):
    cams = _camera(T)
    with torch.no_grad():
        o, d = cams.rays()
        return _render(o.reshape(-1, 3), d.reshape(-1, 3)).reshape(len(T), 32, 32, 3)


def test_look_at_hypotheses_look_at_the_focus_from_the_given_radius():
    T = _sphere_cameras(3)[1]
    focus = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64)
    H = look_at_hypotheses(T, focus, 3.5, (10.0, 20.0), 5.0, (15.0,))
    assert torch.equal(H[0], T)
    rings = 1 + round(2 * math.pi * 10 / 5) + round(2 * math.pi * 20 / 5)
    assert H.shape == (1 + 3 * rings, 4, 4)
    R, t = H[1:, :3, :3], H[1:, :3, 3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(
        len(R), 3, 3), atol=1e-12, rtol=0)
    assert torch.allclose(torch.linalg.det(R), torch.ones(len(R), dtype=torch.float64))
    centers = -(R.transpose(1, 2) @ t.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close((centers - focus).norm(dim=-1),
                               torch.full((len(R),), 3.5, dtype=torch.float64))
    # the focus projects onto the optical axis: its camera-frame x and y are zero, z positive
    f_cam = (R @ focus) + t
    torch.testing.assert_close(f_cam[:, :2], torch.zeros(len(R), 2, dtype=torch.float64),
                               atol=1e-12, rtol=0)
    assert bool((f_cam[:, 2] > 0).all())
    # ring angles: the centres' directions are 0, 10 or 20 degrees from the current one
    d0 = -(T[:3, :3].T @ T[:3, 3]) - focus
    cos = ((centers - focus) @ (d0 / d0.norm())) / 3.5
    angles = torch.rad2deg(torch.acos(cos.clamp(-1, 1)))
    assert set(angles.round().int().tolist()) == {0, 10, 20}


def test_focus_point_of_cameras_looking_at_a_point_and_of_parallel_cameras():
    T = _sphere_cameras(10)
    shift = torch.eye(4, dtype=torch.float64)
    shift[:3, 3] = torch.tensor([0.3, -0.1, 0.2])
    p, rms = focus_point(T @ torch.linalg.inv(shift))  # the world moved: they look at `shift`
    torch.testing.assert_close(p, torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64))
    assert rms < 1e-9
    parallel = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
    parallel[:, 0, 3] = torch.arange(5.0)
    assert focus_point(parallel)[1] == math.inf


def test_a_lost_camera_is_found_by_its_residual_and_re_registered():
    true = _sphere_cameras(16)
    images = _images(true)
    est = true.clone()
    lost = 7
    # the camera drifted 25 degrees over the sphere and looks past the centre
    omega = torch.tensor([0.0, 0.0, math.radians(25)], dtype=torch.float64)
    turn = se3_exp(torch.cat((torch.tensor([0.1, -0.05, 0.0], dtype=torch.float64), omega)))
    est[lost] = true[lost] @ turn
    small = se3_exp(0.002 * torch.randn(16, 6, generator=torch.Generator().manual_seed(0),
                                        dtype=torch.float64))
    est = est @ small  # everyone else is off by a few tenths of a degree
    cams = _camera(est, learn=True)
    adam = torch.optim.Adam([cams.delta], lr=1e-3)
    cams.rays(torch.zeros(1, 2, dtype=torch.float64))[0].sum().backward()
    adam.step()  # give Adam a state to reset
    before = rotation_error_deg(cams.cam_from_world[:, :3, :3].detach(), true[:, :3, :3])
    assert before[lost] > 20
    others = cams.cam_from_world.detach().clone()
    res = camera_residuals(_render, cams, images)
    assert int(torch.argmax(res)) == lost and float(res[lost]) > 5 * float(res.median())
    cfg = ReregisterConfig(angles_deg=(10.0, 20.0, 30.0), spacing_deg=10.0, roll_deg=(),
                           keep=4, steps=60, rays=256, lr=5e-3)
    report = reregister_outliers(_render, cams, images, [], adam, cfg,
                                 torch.Generator().manual_seed(0))
    assert report.outliers == [lost] and report.replaced == [lost]
    assert report.after[0] < 0.2 * report.before[0]
    after = rotation_error_deg(cams.cam_from_world[:, :3, :3].detach(), true[:, :3, :3])
    assert float(after[lost]) < 1.0
    keep = torch.arange(16) != lost
    assert torch.equal(cams.cam_from_world.detach()[keep], others[keep])  # nobody else moved
    assert float(adam.state[cams.delta]["exp_avg"][lost].abs().max()) == 0


def test_nothing_changes_without_outliers_or_without_a_focus():
    true = _sphere_cameras(12)
    images = _images(true)
    cams = _camera(true, learn=True)
    report = reregister_outliers(_render, cams, images, [], None, ReregisterConfig(),
                                 torch.Generator())
    assert report.outliers == [] and report.replaced == []
    torch.testing.assert_close(cams.cam_from_world.detach(), true)


def test_config_is_checked():
    with pytest.raises(ValueError, match="factor"):
        ReregisterConfig(factor=1.0)
    with pytest.raises(ValueError, match="accept"):
        ReregisterConfig(accept=1.5)
    with pytest.raises(ValueError, match="spacing"):
        ReregisterConfig(spacing_deg=0)
    with pytest.raises(ValueError, match="angles_deg"):
        ReregisterConfig(angles_deg=())


def test_a_camera_lost_far_beyond_the_first_search_is_found_by_the_wide_one():
    true = _sphere_cameras(16)
    images = _images(true)
    lost = 5
    turn = se3_exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.radians(90)],
                                dtype=torch.float64))  # 90 degrees about the world's z axis
    est = true.clone()
    est[lost] = true[lost] @ turn
    local = dict(angles_deg=(10.0, 20.0, 30.0), spacing_deg=10.0, roll_deg=(), keep=4,
                 steps=60, rays=256, lr=5e-3)
    cams = _camera(est.clone(), learn=True)
    report = reregister_outliers(_render, cams, images, [], None,
                                 ReregisterConfig(**local, wide_angles_deg=()),
                                 torch.Generator().manual_seed(0))
    assert report.outliers == [lost] and report.replaced == []  # out of the first search's reach
    cams = _camera(est.clone(), learn=True)
    wide = ReregisterConfig(**local)  # the default second search: 10-180 degrees, 10 apart
    report = reregister_outliers(_render, cams, images, [], None, wide,
                                 torch.Generator().manual_seed(0))
    assert report.replaced == [lost] and report.after[0] < 0.5 * report.before[0]
    after = rotation_error_deg(cams.cam_from_world[:, :3, :3].detach(), true[:, :3, :3])
    # back in the truth's basin (measured 8.0 degrees after the 60 pose-only steps here); the
    # joint training that follows a re-registration in a run finishes the job
    assert float(after[lost]) < 15.0
