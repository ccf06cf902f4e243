"""find_essential's cheirality test before the final fit, and its accuracy against pycolmap's
LO-RANSAC (COLMAP's estimate_essential_matrix, which also refines and checks cheirality)."""

import math

import pytest
import torch

from torchcam3d.geometry import find_essential, recover_pose
from torchcam3d.lie import so3_exp

F64 = torch.float64
K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)


def _scene(seed, n=600, outliers=0.4, behind=0.0, noise=1.0):
    """Random motion (about 10 degrees, unit baseline mostly sideways), points 4-8 baselines
    deep, 1 px noise; a share ``outliers`` of random matches and a share ``behind`` of exact
    matches of points behind one or both cameras (they satisfy the epipolar constraint)."""
    g = torch.Generator().manual_seed(seed)
    R = so3_exp((torch.rand(3, generator=g, dtype=F64) - 0.5) * 0.35)
    t = torch.cat([torch.randn(2, generator=g, dtype=F64), 0.3 * torch.randn(1, generator=g,
                                                                               dtype=F64)])
    t = t / t.norm()
    X = torch.empty(n, 3, dtype=F64)
    X[:, :2] = (torch.rand(n, 2, generator=g, dtype=F64) - 0.5) * 4
    X[:, 2] = 4 + 4 * torch.rand(n, generator=g, dtype=F64)
    kind = torch.rand(n, generator=g)
    back = kind < behind
    # behind camera 1 (and mostly camera 2), or in front of camera 1 and behind camera 2
    flip = back & (torch.rand(n, generator=g) < 0.5)
    X[flip] = -X[flip]
    X2 = X @ R.T + t
    only2 = back & ~flip
    X2[only2] = -X2[only2]
    X[only2] = (X2[only2] - t) @ R  # camera-1 coordinates of the flipped camera-2 points
    x1 = (X / X[:, 2:]) @ K.T
    x2 = (X2 / X2[:, 2:]) @ K.T
    x1 = x1[:, :2] + noise * torch.randn(n, 2, generator=g, dtype=F64)
    x2 = x2[:, :2] + noise * torch.randn(n, 2, generator=g, dtype=F64)
    out = ~back & (torch.rand(n, generator=g) < outliers)
    x2[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(
        [640.0, 480.0], dtype=F64)
    return x1, x2, R, t, back


def _errors(R_est, t_est, R, t):
    c = (float((R_est.T @ R).trace()) - 1) / 2
    ct = float(t_est @ t) / float(t_est.norm() * t.norm())
    return math.degrees(math.acos(max(-1.0, min(1.0, c)))), math.degrees(
        math.acos(max(-1.0, min(1.0, ct))))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_inliers_lie_in_front_of_both_cameras(seed):
    # 15 % of the matches are points behind a camera: they satisfy the epipolar constraint
    # (Sampson distance at the noise level), so only the cheirality test can drop them.
    x1, x2, R, t, back = _scene(seed, behind=0.15)
    res = find_essential(x1, x2, K, threshold=3.0, generator=torch.Generator().manual_seed(0))
    assert int(back.sum()) > 60
    assert int((res.inliers & back).sum()) == 0
    rp = recover_pose(res.E, x1, x2, K, mask=res.inliers, distance_threshold=float("inf"))
    # every returned inlier triangulates (DLT) in front of both cameras under E's motion
    assert rp.num_good == int(res.inliers.sum())
    assert torch.equal(rp.inliers, res.inliers)
    r_err, t_err = _errors(rp.cam2_from_cam1[:3, :3], rp.cam2_from_cam1[:3, 3], R, t)
    assert r_err < 1.0 and t_err < 2.0
    assert float(res.errors[res.inliers].max()) <= 3.0


def test_refit_on_the_cheirality_inliers_is_consistent():
    # the returned E is the Sampson least-squares fit of the returned inliers: refining it on
    # them again does not lower the cost
    from torchcam3d.geometry.essential import _gauss_newton_essential

    x1, x2, *_ = _scene(5, behind=0.15)
    res = find_essential(x1, x2, K, threshold=3.0, generator=torch.Generator().manual_seed(0))
    m = res.inliers
    Ki = torch.linalg.inv(K)
    E2 = _gauss_newton_essential(res.E, x1[m], x2[m], Ki, Ki.T, 30)
    from torchcam3d.geometry import sampson_distance

    c1 = float(sampson_distance(Ki.T @ res.E @ Ki, x1[m], x2[m]).pow(2).sum())
    c2 = float(sampson_distance(Ki.T @ E2 @ Ki, x1[m], x2[m]).pow(2).sum())
    assert c1 <= c2 * (1 + 1e-9)


def test_accuracy_at_least_pycolmaps():
    pycolmap = pytest.importorskip("pycolmap")
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480,
                          params=[800.0, 780.0, 320.0, 240.0])
    ours, theirs = [], []
    for seed in range(30):
        x1, x2, R, t, _ = _scene(seed)
        res = find_essential(x1, x2, K, threshold=3.0, generator=torch.Generator().manual_seed(0))
        T = recover_pose(res.E, x1, x2, K, mask=res.inliers).cam2_from_cam1
        ours.append(_errors(T[:3, :3], T[:3, 3], R, t))
        opt = pycolmap.RANSACOptions(max_error=3.0, confidence=0.999, min_num_trials=0,
                                     max_num_trials=2000, random_seed=seed, num_threads=1)
        m = pycolmap.estimate_essential_matrix(x1.numpy(), x2.numpy(), cam, cam, opt)
        m = torch.from_numpy(m["cam2_from_cam1"].matrix())
        theirs.append(_errors(m[:, :3], m[:, 3], R, t))
    ours, theirs = torch.tensor(ours, dtype=F64), torch.tensor(theirs, dtype=F64)
    # mean rotation and translation-direction errors (degrees) over the 30 scenes: 0.194 / 0.268
    # against pycolmap's 0.196 / 0.271 (without the cheirality test before the final fit,
    # 0.226 / 0.514).  The two agree to 1e-3 degrees on most scenes and
    # differ where one point near the threshold is in one inlier set and not in the other,
    # either way: single scenes do not rank them, means over many do.
    mo, mt = ours.mean(0), theirs.mean(0)
    assert float(mo[0]) <= 1.02 * float(mt[0]), (mo, mt)
    assert float(mo[1]) <= 1.02 * float(mt[1]), (mo, mt)
    assert float(ours.max()) < 1.5


def test_smallest_eigenvector_of_the_dlt_matrices():
    # recover_pose's DLT triangulation: the eigenvector of the smallest eigenvalue of A^T A
    # without an eigensolver, against torch.linalg.eigh, on well and badly conditioned A and on
    # rank-2 A (a two-dimensional null space: the eigensolver fallback, any null vector)
    from torchcam3d.geometry.essential import _smallest_eigenvector

    g = torch.Generator().manual_seed(3)
    U = torch.linalg.qr(torch.randn(300, 4, 4, generator=g, dtype=F64)).Q
    V = torch.linalg.qr(torch.randn(300, 4, 4, generator=g, dtype=F64)).Q
    sv = torch.rand(300, 4, generator=g, dtype=F64).sort(-1, descending=True).values + 0.1
    sv[100:200, 3] = 1e-7  # nearly singular (a consistent, slightly noisy match)
    sv[200:, 2:] = 0.0  # rank 2
    A = U @ torch.diag_embed(sv) @ V.transpose(-1, -2)
    v = _smallest_eigenvector(A)
    ref = torch.linalg.eigh(A.transpose(-1, -2) @ A).eigenvectors[..., 0]
    cos = (v * ref).sum(-1).abs()
    assert float((1 - cos[:200]).abs().max()) < 1e-12
    assert torch.allclose(v.norm(dim=-1), torch.ones(300, dtype=F64), atol=1e-14)
    assert float((A[200:] @ v[200:, :, None]).norm(dim=(-2, -1)).max()) < 1e-12
