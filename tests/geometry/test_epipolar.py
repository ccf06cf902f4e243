"""Fundamental / essential matrices, pose recovery and epipolar distances."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.geometry._five_point import essential_five_point
from torchcam3d.geometry.epipolar import (
    _refine_fundamental,
    _refine_fundamental_lm,
    epidist,
    epipolar_lines,
    epipoles,
    essential_from_cameras,
    essential_from_fundamental,
    find_fundamental,
    fundamental_7point,
    fundamental_8point,
    fundamental_from_cameras,
    fundamental_from_essential,
    sampson_distance,
    symmetric_epipolar_distance,
)
from torchcam3d.geometry.essential import decompose_essential, find_essential, recover_pose
from torchcam3d.geometry.primitives import mkgrid

from ._mvtb import F64, K_default, K_mvtb, S, project, rotx, roty, se3, trans
from .conftest import project as project_cfw

cv2 = pytest.importorskip("cv2")


def _unit(M, ref=None):
    """``M / ||M||``; with ``ref``, the sign that makes the inner product with ``ref`` positive.

    Matrices defined up to scale are compared through this.  The sign of the inner product is
    far from zero whenever ``M`` is close to ``+-ref``; a sign taken from the largest entry is
    not tie-safe (MVTB's E has two entries of magnitude 0.6513, and which one wins depends on
    the last bit of the computed E).
    """
    M = M / M.norm()
    return M if ref is None else M * torch.sign((M * ref).sum())


def _views(two_view_scene, noise=0.0, outliers=0.0, seed=0):
    X, K, T1, T2, _ = two_view_scene
    g = torch.Generator().manual_seed(seed)
    x1, x2 = project_cfw(K, T1, X), project_cfw(K, T2, X)
    x1 = x1 + noise * torch.randn(x1.shape, generator=g, dtype=F64)
    x2 = x2 + noise * torch.randn(x2.shape, generator=g, dtype=F64)
    out = torch.rand(X.shape[0], generator=g) < outliers
    x2[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(
        [640.0, 480.0], dtype=F64
    )
    return x1, x2, ~out, K, T1, T2


def test_noise_free_F_and_E_recover_truth(two_view_scene):
    x1, x2, _, K, T1, T2 = _views(two_view_scene)
    F_true = _unit(fundamental_from_cameras(K, T1, K, T2))
    for method in ("8point", "ransac"):
        F = find_fundamental(x1, x2, method=method, generator=torch.Generator().manual_seed(0)).F
        assert float((_unit(F, F_true) - F_true).norm()) < 1e-8, method
    Fcv, _ = cv2.findFundamentalMat(x1.numpy(), x2.numpy(), cv2.FM_8POINT)
    assert float((_unit(torch.from_numpy(Fcv), F_true) - F_true).norm()) < 1e-6
    E_true = _unit(essential_from_cameras(T1, T2))
    for method in (None, "ransac"):
        E = find_essential(x1, x2, K, method=method, generator=torch.Generator().manual_seed(0)).E
        assert float((_unit(E, E_true) - E_true).norm()) < 1e-8, method
    Ecv, _ = cv2.findEssentialMat(x1.numpy(), x2.numpy(), K.numpy(), cv2.RANSAC, 0.999, 1.0)
    assert float((_unit(torch.from_numpy(Ecv[:3]), E_true) - E_true).norm()) < 1e-6


def test_seven_point_contains_truth(two_view_scene):
    x1, x2, _, K, T1, T2 = _views(two_view_scene)
    Fs, real = fundamental_7point(x1[:7], x2[:7])
    F_true = _unit(fundamental_from_cameras(K, T1, K, T2))
    d = min(float((_unit(Fs[i], F_true) - F_true).norm()) for i in range(3) if real[i])
    assert d < 1e-7
    res = find_fundamental(x1[:7], x2[:7], method="7point")
    assert float(res.errors.max()) < 1e-6


def test_five_point_contains_truth(two_view_scene):
    x1, x2, _, K, T1, T2 = _views(two_view_scene)
    Ki = torch.linalg.inv(K)
    m1 = (x1 @ Ki[:2, :2].T + Ki[:2, 2]).reshape(-1, 5, 2)[:10]
    m2 = (x2 @ Ki[:2, :2].T + Ki[:2, 2]).reshape(-1, 5, 2)[:10]
    Es, good = essential_five_point(m1, m2)
    E_true = _unit(essential_from_cameras(T1, T2))
    for k in range(10):
        d = min(float((_unit(Es[k, i], E_true) - E_true).norm()) for i in range(10) if good[k, i])
        assert d < 1e-8


def test_dedicated_refinement_matches_general_lm(two_view_scene):
    x1, x2, *_ = _views(two_view_scene, noise=1.0, seed=2)
    F0 = fundamental_8point(x1, x2)
    fast, ref = _refine_fundamental(F0, x1, x2), _refine_fundamental_lm(F0, x1, x2, 100)
    ref = ref * torch.sign((fast * ref).sum())
    assert float((fast - ref).norm()) < 1e-8
    cost = sampson_distance(fast, x1, x2).pow(2).sum()
    assert float(cost) <= float(sampson_distance(ref, x1, x2).pow(2).sum()) * (1 + 1e-12)
    assert float(cost) < float(sampson_distance(F0, x1, x2).pow(2).sum())
    assert float(torch.linalg.svdvals(fast)[2]) < 1e-12  # rank 2


@pytest.mark.parametrize("method,cv_method", [("ransac", "FM_RANSAC"), ("lmeds", "FM_LMEDS")])
def test_robust_fundamental_vs_opencv(two_view_scene, method, cv_method):
    # 1 px noise in both images: the point-line distance has sigma ~ sqrt(2) px, so a 5 px
    # threshold keeps > 99.9 % of the inliers.
    x1, x2, inl, *_ = _views(two_view_scene, noise=1.0, outliers=0.3)
    res = find_fundamental(
        x1, x2, method=method, threshold=5.0, generator=torch.Generator().manual_seed(0)
    )
    assert float((res.inliers & inl).sum() / inl.sum()) >= 0.99
    Fcv, _ = cv2.findFundamentalMat(x1.numpy(), x2.numpy(), getattr(cv2, cv_method), 5.0, 0.99)
    ours = sampson_distance(res.F, x1[inl], x2[inl]).pow(2).mean()
    theirs = sampson_distance(torch.from_numpy(Fcv), x1[inl], x2[inl]).pow(2).mean()
    assert float(ours) <= float(theirs) * (1 + 1e-6)


@pytest.mark.parametrize("method,cv_method", [("ransac", "RANSAC"), ("lmeds", "LMEDS")])
def test_robust_essential_vs_opencv(two_view_scene, method, cv_method):
    x1, x2, inl, K, *_ = _views(two_view_scene, noise=1.0, outliers=0.3)
    res = find_essential(
        x1, x2, K, method=method, threshold=4.0, generator=torch.Generator().manual_seed(0)
    )
    assert float((res.inliers & inl).sum() / inl.sum()) >= 0.99
    Ecv, _ = cv2.findEssentialMat(
        x1.numpy(), x2.numpy(), K.numpy(), getattr(cv2, cv_method), 0.999, 4.0
    )
    Ki = torch.linalg.inv(K)
    ours = sampson_distance(Ki.T @ res.E @ Ki, x1[inl], x2[inl]).pow(2).mean()
    theirs = sampson_distance(Ki.T @ torch.from_numpy(Ecv[:3]) @ Ki, x1[inl], x2[inl]).pow(2).mean()
    assert float(ours) <= float(theirs) * (1 + 1e-6)


def test_recover_pose_and_decompose_match_opencv(two_view_scene):
    x1, x2, inl, K, T1, T2 = _views(two_view_scene, noise=0.5, outliers=0.2, seed=4)
    E = find_essential(x1, x2, K, threshold=3.0, generator=torch.Generator().manual_seed(0))
    # Same two rotations and the same translation up to sign (which of R1/R2 comes first and
    # the sign of t depend on the SVD's sign convention).
    R1, R2, t = decompose_essential(E.E)
    cR1, cR2, ct = (torch.from_numpy(a) for a in cv2.decomposeEssentialMat(E.E.numpy()))
    pairs = min(
        float((R1 - cR1).norm() + (R2 - cR2).norm()), float((R1 - cR2).norm() + (R2 - cR1).norm())
    )
    assert pairs < 1e-9
    assert min(float((t - ct.flatten()).norm()), float((t + ct.flatten()).norm())) < 1e-9
    mask = E.inliers.numpy().astype(np.uint8)[:, None].copy()
    ngood, Rc, tc, mc = cv2.recoverPose(E.E.numpy(), x1.numpy(), x2.numpy(), K.numpy(), mask=mask)
    rp = recover_pose(E.E, x1, x2, K, mask=E.inliers)
    torch.testing.assert_close(rp.cam2_from_cam1[:3, :3], torch.from_numpy(Rc), atol=1e-10, rtol=0)
    torch.testing.assert_close(
        rp.cam2_from_cam1[:3, 3], torch.from_numpy(tc).flatten(), atol=1e-10, rtol=0
    )
    assert rp.num_good == int(ngood) and torch.equal(rp.inliers, torch.from_numpy(mc.ravel() > 0))
    t_true = T2[:3, 3] / T2[:3, 3].norm()
    assert float((rp.cam2_from_cam1[:3, :3] - T2[:3, :3]).norm()) < 1e-2
    assert float((rp.cam2_from_cam1[:3, 3] - t_true).norm()) < 5e-2


def test_mvtb_F_examples():
    # MVTB CentralCamera.F: camera1 pose Tx(-0.1) Ry(0.4), camera2 Tx(0.1) Ry(-0.4) (poses are
    # world_from_cam), f=2 mm, 10 um pixels, principal point 500.  F_mvtb = S^T F_ours S.
    K = K_mvtb(0.002, 10e-6, (500, 500))
    T1 = trans(-0.1) @ se3(roty(0.4))
    T2 = trans(0.1) @ se3(roty(-0.4))
    F = fundamental_from_cameras(K, torch.linalg.inv(T1), K, torch.linalg.inv(T2))
    mv = torch.tensor(
        [[0.0, -0.0, 0.001], [-0.0, 0.0, 0.0019], [0.001, 0.0001, -0.9735]], dtype=F64
    )
    torch.testing.assert_close(S.T @ F @ S, mv, atol=6e-5, rtol=0)
    # camera1.F(SE3.Tx(0.2)): second view = first view moved by Tx(0.2)
    F2 = fundamental_from_cameras(K, torch.linalg.inv(T1), K, torch.linalg.inv(T1 @ trans(0.2)))
    mv2 = torch.tensor([[0.0, 0, 0], [0, 0, 0.001], [0, -0.001, 0]], dtype=F64)
    torch.testing.assert_close(S.T @ F2 @ S, mv2, atol=6e-5, rtol=0)


def test_mvtb_epiline_example():
    # MVTB epiline: Default cameras, camera2 pose SE3(0.1, 0.05, 0), P = (-0.2, 0.3, 5);
    # lines transform as l_mvtb = S^T l_ours.
    K = K_default()
    F = fundamental_from_cameras(
        K, torch.eye(4, dtype=F64), K, torch.linalg.inv(trans(0.1, 0.05, 0))
    )
    P = torch.tensor([[-0.2, 0.3, 5.0]], dtype=F64)
    p1 = project(K, torch.eye(4, dtype=F64), P)
    line = torch.cat([p1, torch.ones(1, 1, dtype=F64)], -1) @ F.T
    torch.testing.assert_close(
        line @ S, torch.tensor([[-0.0001, 0.0001, -0.0393]], dtype=F64), atol=6e-5, rtol=0
    )
    # the conjugate point (452, 540) in MVTB pixels lies on the line
    p2 = project(K, trans(0.1, 0.05, 0), P)
    torch.testing.assert_close(p2 - 0.5, torch.tensor([[452.0, 540.0]], dtype=F64))
    assert float(epidist(F, p1, p2)) < 1e-9


def test_mvtb_points2E_example():
    # MVTB points2E on a 3x3 planar grid prints E = [[0, .2754, 0], [.2754, 0, -.6513],
    # [0, .6513, 0]] (unit norm): that is the true E of the two cameras (checked here through
    # essential_from_cameras), and it is among the five-point solutions of a coplanar sample.
    # Coplanar points leave a two-fold ambiguity: find_essential returns an essential matrix
    # that explains every point exactly (the true one or its twin).
    K = K_mvtb(0.002, 10e-6, (500, 500))
    T1 = trans(-0.1) @ se3(roty(0.4))
    T2 = trans(0.1) @ se3(roty(-0.4))
    E = essential_from_cameras(torch.linalg.inv(T1), torch.linalg.inv(T2))
    mv = torch.tensor([[0.0, 0.2754, 0.0], [0.2754, 0.0, -0.6513], [0.0, 0.6513, 0.0]], dtype=F64)
    torch.testing.assert_close(_unit(E, mv), _unit(mv), atol=1e-4, rtol=0)
    P = mkgrid(3, 1.0, world_from_object=trans(z=1) @ se3(rotx(0.1)) @ se3(roty(0.2)))
    p1, p2 = project(K, T1, P), project(K, T2, P)
    Ki = torch.linalg.inv(K)
    m1, m2 = p1 @ Ki[:2, :2].T + Ki[:2, 2], p2 @ Ki[:2, :2].T + Ki[:2, 2]
    for pick in ([0, 1, 3, 5, 8], [0, 2, 4, 6, 7], [1, 3, 5, 7, 8]):  # no three collinear
        Es, good = essential_five_point(m1[None, pick], m2[None, pick])
        En = E / E.norm()  # sign-invariant distance (E has two entries of equal magnitude)
        d = [
            min(float((Es[0, i] - En).norm()), float((Es[0, i] + En).norm()))
            for i in range(10)
            if good[0, i]
        ]
        assert min(d) < 1e-8
    res = find_essential(p1, p2, K, generator=torch.Generator().manual_seed(0))
    assert bool(res.inliers.all()) and float(res.errors.max()) < 1e-6
    sv = torch.linalg.svdvals(res.E)
    torch.testing.assert_close(sv, torch.tensor([1.0, 1.0, 0.0], dtype=F64), atol=1e-9, rtol=0)


def test_conversions_and_lines(two_view_scene):
    x1, x2, _, K, T1, T2 = _views(two_view_scene)
    E = essential_from_cameras(T1, T2)
    F = fundamental_from_essential(E, K)
    torch.testing.assert_close(essential_from_fundamental(F, K), E)
    torch.testing.assert_close(F, fundamental_from_cameras(K, T1, K, T2))
    l2 = epipolar_lines(F, x1[:5])
    assert (
        float((l2 @ torch.cat([x2[:5], torch.ones(5, 1, dtype=F64)], -1).T).diagonal().abs().max())
        < 1e-9
    )
    l1 = epipolar_lines(F, x2[:5], image=2)
    torch.testing.assert_close(l1[:, :2].norm(dim=-1), torch.ones(5, dtype=F64))
    D = epidist(F, x1[:4], x2[:6])
    assert D.shape == (4, 6) and float(D.diagonal().max()) < 1e-9 and float(D[0, 1]) > 1e-3
    assert float(symmetric_epipolar_distance(F, x1, x2).max()) < 1e-15
    e1, e2 = epipoles(F)
    assert float((F @ e1).norm()) < 1e-12 and float((F.T @ e2).norm()) < 1e-12
    # OpenCV's computeCorrespondEpilines: same normalised lines up to sign (pixel-convention
    # free here because x1, x2 and F are all in one convention)
    ce = torch.from_numpy(
        cv2.computeCorrespondEpilines(x1[:5].numpy()[:, None], 1, F.numpy())[:, 0]
    )
    torch.testing.assert_close(
        l2 * torch.sign((l2 * ce).sum(-1, keepdim=True)), ce, atol=1e-9, rtol=0
    )


def test_gradcheck_8point_and_refined(two_view_scene):
    # The sign of F is fixed against the value at the unperturbed input, so that it cannot
    # flip between the finite-difference evaluations.
    x1, x2, _, K, T1, T2 = _views(two_view_scene, noise=0.3)
    a, b = (x1[:10] / 100).requires_grad_(True), (x2[:10] / 100).requires_grad_(True)
    F0 = fundamental_8point(a, b).detach()
    assert torch.autograd.gradcheck(lambda p, q: _unit(fundamental_8point(p, q), F0), (a, b))
    # The refinement stops on a relative cost decrease of 1e-10, so the finite differences
    # carry its stopping error divided by eps: eps = 1e-4 instead of the default 1e-6 (the
    # worst entry then uses about 0.2 % of the tolerance instead of 2 %; the O(eps^2)
    # truncation error stays below that).
    y1, y2, *_ = _views(two_view_scene)
    y1, y2 = y1[:12] / 100, (y2[:12] / 100).requires_grad_(True)
    F0 = find_fundamental(y1, y2.detach()).F
    assert torch.autograd.gradcheck(
        lambda q: _unit(find_fundamental(y1, q).F, F0), (y2,), eps=1e-4, atol=1e-5
    )


def test_gradcheck_essential_refined(two_view_scene):
    # zero-residual data: the implicit Gauss-Newton gradient of the LM solution is exact.  The
    # LM stops on a relative cost decrease of 1e-10 and the finite differences carry its
    # stopping error divided by eps: eps = 1e-4 instead of the default 1e-6 (the worst entry
    # then uses about 1 % of the tolerance instead of 7 %, and 250 % at eps = 1e-7).
    x1, x2, _, K, *_ = _views(two_view_scene)
    Kn = K / 100
    Kn[2, 2] = 1
    y1, y2 = x1[:12] / 100, (x2[:12] / 100).requires_grad_(True)
    E0 = find_essential(y1, y2.detach(), Kn, method=None).E
    assert torch.autograd.gradcheck(
        lambda q: _unit(find_essential(y1, q, Kn, method=None).E, E0), (y2,), eps=1e-4, atol=1e-5
    )


def test_validation(two_view_scene):
    x1, x2, *_ = _views(two_view_scene)
    K = torch.eye(3, dtype=F64)
    with pytest.raises(ValueError, match="at least 8"):
        find_fundamental(x1[:7], x2[:7])
    with pytest.raises(ValueError, match="exactly 7"):
        find_fundamental(x1[:9], x2[:9], method="7point")
    with pytest.raises(ValueError, match="method must be one of"):
        find_fundamental(x1, x2, method="5point")
    with pytest.raises(ShapeError, match="same shape"):
        find_fundamental(x1, x2[:-1])
    with pytest.raises(ValueError, match="non-finite"):
        find_essential(x1 * float("inf"), x2, K)
    with pytest.raises(ShapeError, match="K1 must have shape"):
        find_essential(x1, x2, torch.eye(4, dtype=F64))
    with pytest.raises(ValueError, match="method must be None"):
        find_essential(x1, x2, K, method="prosac")
    with pytest.raises(ValueError, match="image must be 1 or 2"):
        epipolar_lines(torch.eye(3, dtype=F64), x1, image=3)
    line = torch.stack([torch.arange(10, dtype=F64), torch.arange(10, dtype=F64)], -1)
    with pytest.raises(ValueError, match="collinear"):
        find_fundamental(line, x2[:10])


def test_mvtb_points2F_example():
    # MVTB points2F on the 3x3 planar grid prints one F (residual 2.26e-6).  Coplanar points do
    # not determine F (the 8-point design matrix has a 3-dimensional null space), so the
    # printed matrix is one arbitrary member of the family; we check the property it shows:
    # the estimate explains the correspondences at least as well as MVTB's residual.
    K = K_mvtb(0.002, 10e-6, (500, 500))
    T1 = trans(-0.1) @ se3(roty(0.4))
    T2 = trans(0.1) @ se3(roty(-0.4))
    P = mkgrid(3, 1.0, world_from_object=trans(z=1) @ se3(rotx(0.1)) @ se3(roty(0.2)))
    p1, p2 = project(K, T1, P), project(K, T2, P)
    res = find_fundamental(p1, p2, method="8point", refine=False)
    h1 = torch.cat([p1, torch.ones(9, 1, dtype=F64)], -1)
    h2 = torch.cat([p2, torch.ones(9, 1, dtype=F64)], -1)
    algebraic = ((h2 @ (res.F / res.F[2, 2])) * h1).sum(-1).abs().max()
    assert float(algebraic) < 2.2567392544778285e-06
    assert int(torch.linalg.matrix_rank(res.F)) == 2


def test_mvtb_camera_centre_example():
    # MVTB: CentralCamera.Default(pose=SE3.Trans(1, 2, 3)).centre == (1, 2, 3)
    from torchcam3d.cameras import PinholeCamera

    cam = PinholeCamera(
        K=K_default(), cam_from_world=torch.linalg.inv(trans(1, 2, 3)), height=1000, width=1000
    )
    torch.testing.assert_close(cam.centers[0], torch.tensor([1.0, 2, 3], dtype=F64))


def test_essential_names_live_in_essential_only():
    import torchcam3d.geometry as geometry
    import torchcam3d.geometry.epipolar as ep
    import torchcam3d.geometry.essential as es

    for name in ("find_essential", "recover_pose", "decompose_essential", "EssentialResult"):
        assert getattr(geometry, name) is getattr(es, name)
        assert not hasattr(ep, name)  # epipolar sits below essential: no import back up
