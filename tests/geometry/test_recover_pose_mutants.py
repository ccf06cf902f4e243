"""recover_pose over random scenes: the cheirality test must use both cameras.

Counting only the points in front of the first camera picks a wrong rotation in a sizeable
share of random two-view scenes (the twisted pair puts the points in front of camera 1 but
behind camera 2), so a single hand-picked scene is not enough to tell the two apart.
"""

import pytest
import torch

from torchcam3d.geometry.essential import recover_pose
from torchcam3d.lie import so3_exp, so3_hat


def _scene(seed, n=40):
    g = torch.Generator().manual_seed(seed)
    dt = torch.float64
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=dt)
    omega = (torch.rand(3, generator=g, dtype=dt) - 0.5) * 0.8
    R = so3_exp(omega)
    t = torch.randn(3, generator=g, dtype=dt)
    t = t / t.norm()
    X = torch.empty(n, 3, dtype=dt)
    X[:, :2] = (torch.rand(n, 2, generator=g, dtype=dt) - 0.5) * 4
    X[:, 2] = 4 + 4 * torch.rand(n, generator=g, dtype=dt)
    X2 = X @ R.T + t
    keep = X2[:, 2] > 0.5
    X, X2 = X[keep], X2[keep]
    x1 = (X / X[:, 2:]) @ K.T
    x2 = (X2 / X2[:, 2:]) @ K.T
    E = so3_hat(t) @ R
    return E, x1[:, :2], x2[:, :2], K, R, t, X


def _rot_err(Ra, Rb):
    return float((Ra - Rb).abs().max())


def test_right_rotation_and_translation_in_20_random_scenes():
    wrong = []
    for seed in range(20):
        E, x1, x2, K, R, t, X = _scene(seed)
        res = recover_pose(E, x1, x2, K)
        T = res.cam2_from_cam1
        if _rot_err(T[:3, :3], R) > 1e-9 or not torch.allclose(T[:3, 3], t, atol=1e-8):
            wrong.append(seed)
    assert wrong == []


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_all_points_count_and_the_structure_is_recovered(seed):
    E, x1, x2, K, R, t, X = _scene(seed)
    res = recover_pose(E, x1, x2, K)
    n = x1.shape[0]
    assert res.num_good == n
    assert bool(res.inliers.all())
    # unit baseline and |t| = 1 here, so the triangulated points are the scene's points
    assert torch.allclose(res.points_cam1, X, atol=1e-7)


def test_distance_threshold_drops_far_points():
    E, x1, x2, K, R, t, X = _scene(1)
    X2 = X @ R.T + t
    z = torch.cat((X[:, 2], X2[:, 2])).sort().values
    m = z.shape[0] // 2
    thr = float(z[m - 1] + z[m]) / 2  # halfway between two depths: no point on the edge
    res = recover_pose(E, x1, x2, K, distance_threshold=thr)
    expect = (X[:, 2] < thr) & (X2[:, 2] < thr)
    assert torch.equal(res.inliers, expect)
    assert res.num_good == int(expect.sum())
    assert _rot_err(res.cam2_from_cam1[:3, :3], R) < 1e-9


def test_mask_limits_the_counted_points():
    E, x1, x2, K, R, t, X = _scene(2)
    mask = torch.zeros(x1.shape[0], dtype=torch.bool)
    mask[::3] = True
    res = recover_pose(E, x1, x2, K, mask=mask)
    assert torch.equal(res.inliers, mask)
    assert res.num_good == int(mask.sum())


def test_second_intrinsics_are_used_for_the_second_view():
    E, x1, x2, K, R, t, X = _scene(4)
    K2 = K.clone()
    K2[0, 0], K2[1, 1], K2[0, 2] = 800.0, 780.0, 300.0
    X2 = X @ R.T + t
    x2b = ((X2 / X2[:, 2:]) @ K2.T)[:, :2]
    res = recover_pose(E, x1, x2b, K, K2)
    assert _rot_err(res.cam2_from_cam1[:3, :3], R) < 1e-9
    assert torch.allclose(res.cam2_from_cam1[:3, 3], t, atol=1e-8)
    assert res.num_good == x1.shape[0]
