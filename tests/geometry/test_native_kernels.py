"""The estimators' C kernels (torchcam3d/_csrc/geometry.c) against their PyTorch twins, and
the homography and PnP estimators on the native backend against the eager one."""

import ctypes

import numpy as np
import pytest
import torch

import torchcam3d as tc
from torchcam3d import _native
from torchcam3d.geometry import find_homography, solve_pnp
from torchcam3d.geometry._common import (
    _score_all,
    hartley_normalisation,
    native_errors,
    native_geometry,
    native_gram,
    ransac,
    scatter_spectra,
    well_spread,
)
from torchcam3d.geometry.homography import (
    _dlt_features,
    _gauss_newton_h,
    _minimal_homographies,
    _prepare_native,
    _transfer_error_batch,
    _transfer_gram,
    apply_homography,
)
from torchcam3d.geometry.p3p import _p3p
from torchcam3d.geometry.pnp import (
    _gauss_newton_pose,
    _pose_gram,
    _pose_gram_consts,
    _reprojection_errors_cols,
)

from .conftest import pnp_scene

F64 = torch.float64
LIB = _native.load("geometry")
pytestmark = [pytest.mark.skipif(LIB is None, reason="native geometry kernels unavailable"),
              pytest.mark.usefixtures("native_backend")]  # whatever TORCHCAM3D_BACKEND says


def _homography_scene(seed, n=300, outliers=0.3):
    g = torch.Generator().manual_seed(seed)
    H = torch.eye(3, dtype=F64) + 0.1 * torch.randn(3, 3, generator=g, dtype=F64)
    H[2, :2] *= 1e-3
    x1 = torch.rand(n, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    x2 = apply_homography(H, x1) + 0.5 * torch.randn(n, 2, generator=g, dtype=F64)
    bad = torch.rand(n, generator=g) < outliers
    x2[bad] = torch.rand(int(bad.sum()), 2, generator=g, dtype=F64) * 600
    return x1, x2, H, g


def _pnp_scene(seed, n=300, outliers=0.3):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[700.0, 0, 330], [0, 690, 250], [0, 0, 1]], dtype=F64)
    X, x, T = pnp_scene(g, K, torch.tensor([0.1, -0.2, 4.0], dtype=F64), n, noise=0.5)
    bad = torch.rand(n, generator=g) < outliers
    x[bad] = torch.rand(int(bad.sum()), 2, generator=g, dtype=F64) * 600
    return X, x, K, T, g


def _both_backends(run):
    """``run()`` on the native backend and on the eager one."""
    got = run()
    with tc.set_backend("eager"):
        return got, run()


def _columns(x1, x2):
    return torch.cat([x1, torch.ones_like(x1[:, :1])], -1).T.contiguous(), x2.T.contiguous()


def test_native_only_for_float64_cpu():
    a = torch.zeros(3, 2, dtype=F64)
    assert native_geometry(a, a) is LIB
    assert native_geometry(a, a.float()) is None
    with tc.set_backend("eager"):
        assert native_geometry(a, a) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_transfer_errors_and_scores_match_torch(seed):
    x1, x2, H, g = _homography_scene(seed)
    hom1, p2t = _columns(x1, x2)
    Hs = H + 0.02 * torch.randn(7, 3, 3, generator=g, dtype=F64)
    Hs[3, 2] = torch.tensor([1.0 / 300, 0.0, -1.0], dtype=F64)  # maps a line to infinity
    hom1[:, 5] = torch.tensor([300.0, 7.0, 1.0], dtype=F64)  # on that line: w = 0
    sel = torch.randint(0, hom1.shape[1], (50,), generator=g)
    for s in (None, sel):
        got = _transfer_error_batch(Hs, hom1, p2t, s)
        with tc.set_backend("eager"):
            ref = _transfer_error_batch(Hs, hom1, p2t, s)
        finite = torch.isfinite(ref)
        assert torch.equal(finite, torch.isfinite(got))
        torch.testing.assert_close(got[finite], ref[finite], rtol=1e-9, atol=1e-9)
    assert not bool(torch.isfinite(_transfer_error_batch(Hs[3:4], hom1, p2t)[0, 5]))
    n = hom1.shape[1]
    for method in ("msac", "ransac"):
        for thr2 in (1.0, 9.0, 1e4):
            with tc.set_backend("eager"):
                ref = _score_all(Hs, lambda m, _: _transfer_error_batch(m, hom1, p2t), method,
                                 thr2, n)
            got = native_errors(LIB.torchcam3d_h_errors, Hs, (hom1, p2t), n, None, method, thr2)
            torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-9)


def test_reprojection_errors_and_scores_match_torch():
    X, x, K, T, g = _pnp_scene(3)
    Xh, xt = _columns(X, x)
    Ts = T.repeat(5, 1, 1)
    Ts[:, :3, 3] += 0.05 * torch.randn(5, 3, generator=g, dtype=F64)
    Ts[2, :3, 3] = torch.tensor([0.0, 0.0, -0.5], dtype=F64)  # some points behind the camera
    C = K @ Ts[:, :3]
    sel = torch.randint(0, Xh.shape[1], (40,), generator=g)
    for s in (None, sel):
        got = _reprojection_errors_cols(C, Xh, xt, s)
        with tc.set_backend("eager"):
            ref = _reprojection_errors_cols(C, Xh, xt, s)
        assert torch.equal(torch.isinf(got), torch.isinf(ref)) and bool(torch.isinf(ref).any())
        finite = torch.isfinite(ref)
        torch.testing.assert_close(got[finite], ref[finite], rtol=1e-9, atol=1e-9)
    n = Xh.shape[1]
    for method in ("msac", "ransac"):
        with tc.set_backend("eager"):
            ref = _score_all(C, lambda m, _: _reprojection_errors_cols(m, Xh, xt), method, 9.0, n)
        got = native_errors(LIB.torchcam3d_pnp_errors, C, (Xh, xt), n, None, method, 9.0)
        torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-9)


def test_minimal_homographies_match_torch():
    x1, x2, H, g = _homography_scene(4, n=200)
    T1, T2inv, x1n, x2n, _, _ = _prepare_native(LIB, x1, x2)
    idx = torch.randint(0, 200, (300, 4), generator=g)
    x1n, x2n = x1n.clone(), x2n.clone()
    for xn in (x1n, x2n):  # samples holding 3, 5 and 7 have three (exactly) collinear points
        xn[3], xn[5], xn[7] = (torch.tensor(v, dtype=F64) for v in ([0.0, 0], [1.0, 0.5],
                                                                     [0.5, 0.25]))
    idx[0] = torch.tensor([3, 5, 7, 11])
    idx[1] = torch.tensor([9, 9, 9, 9])  # all four the same: singular system
    idx[2] = torch.tensor([1, 2, 3, 4])
    x2n[[1, 2]] = x2n[[2, 1]]  # swapped correspondences: the orientation changes
    ref_H, ref_ok = _minimal_homographies(x1n, x2n, idx, T1, T2inv)
    got_H = torch.empty(300, 3, 3, dtype=F64)
    got_ok = torch.empty(300, dtype=torch.bool)
    LIB.torchcam3d_h_minimal(300, idx.data_ptr(), x1n.data_ptr(), x2n.data_ptr(), T1.data_ptr(),
                             T2inv.data_ptr(), got_H.data_ptr(), got_ok.data_ptr())
    assert torch.equal(got_ok, ref_ok)
    assert not bool(got_ok[:3].any()) and int(got_ok.sum()) > 100
    scale = ref_H[ref_ok].flatten(-2).norm(dim=-1)[:, None, None]
    torch.testing.assert_close(got_H[ref_ok] / scale, ref_H[ref_ok] / scale, rtol=0, atol=1e-9)


def test_prepare_matches_hartley_normalisation():
    x1, x2, _, _ = _homography_scene(5)
    T1, T2inv, x1n, x2n, hom1, p2t = _prepare_native(LIB, x1, x2)
    T = hartley_normalisation(torch.stack([x1, x2]))
    torch.testing.assert_close(T1, T[0], rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(T2inv, torch.linalg.inv(T[1]), rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(x1n, apply_homography(T[0], x1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(x2n, apply_homography(T[1], x2), rtol=1e-12, atol=1e-12)
    ref_hom1, ref_p2t = _columns(x1, x2)
    assert torch.equal(hom1, ref_hom1) and torch.equal(p2t, ref_p2t)
    with pytest.raises(ValueError, match="coincide"):
        _prepare_native(LIB, x1, torch.ones_like(x2))


@pytest.mark.parametrize("masked", [False, True])
def test_grams_match_torch(masked):
    x1, x2, H, g = _homography_scene(6, n=777)  # not a multiple of the kernels' block
    hom1, p2t = _columns(x1, x2)
    mask = torch.rand(777, generator=g) < 0.6 if masked else None
    h = (H / H[2, 2]).reshape(-1).tolist()
    buf, read = native_gram(9)
    LIB.torchcam3d_h_gram((ctypes.c_double * 9)(*h), hom1.data_ptr(), p2t.data_ptr(), 777,
                          None if mask is None else mask.data_ptr(), buf)
    sel = slice(None) if mask is None else mask
    ref = _transfer_gram(h, hom1[:, sel], p2t[:, sel])
    np.testing.assert_allclose(read(), ref, rtol=1e-11, atol=1e-9)

    _, _, x1n, x2n, _, _ = _prepare_native(LIB, x1, x2)
    LIB.torchcam3d_dlt_gram(x1n.data_ptr(), x2n.data_ptr(), 777,
                            None if mask is None else mask.data_ptr(), buf)
    F = _dlt_features(x1n[sel], x2n[sel])
    np.testing.assert_allclose(read(), (F @ F.T).numpy(), rtol=1e-11, atol=1e-9)

    X, x, K, T, _ = _pnp_scene(7, n=777)
    Xh, xt = _columns(X, x)
    buf7, read7 = native_gram(7)
    fc = (ctypes.c_double * 4)(K[0, 0].item(), K[1, 1].item(), K[0, 2].item(), K[1, 2].item())
    LIB.torchcam3d_pnp_gram((ctypes.c_double * 12)(*T[:3].reshape(-1).tolist()), Xh.data_ptr(),
                            xt.data_ptr(), 777, None if mask is None else mask.data_ptr(), fc,
                            buf7)
    ref = _pose_gram(T.numpy(), Xh[:, sel], _pose_gram_consts(xt[:, sel], K))
    np.testing.assert_allclose(read7(), ref, rtol=1e-11, atol=1e-6)


def test_p3p_matches_torch():
    X, x, K, _, g = _pnp_scene(8, n=400, outliers=0.5)
    idx = torch.randint(0, 400, (500, 3), generator=g)
    idx[0] = torch.tensor([4, 4, 9])  # a repeated point: degenerate, no pose
    Ts = torch.empty(500, 4, 4, 4, dtype=F64)
    ok = torch.empty(500, 4, dtype=torch.bool)
    fc = torch.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    LIB.torchcam3d_p3p(500, idx.data_ptr(), X.data_ptr(), x.data_ptr(), fc.data_ptr(),
                       Ts.data_ptr(), ok.data_ptr())
    ref_T, ref_ok = _p3p(X[idx], x[idx], K)
    assert not bool(ok[0].any()) and not bool(ref_ok[0].any())
    matched = mismatched = 0
    for s in range(500):  # the four slots come in no particular order
        mine, theirs = Ts[s][ok[s]], ref_T[s][ref_ok[s]]
        if mine.shape[0] != theirs.shape[0]:
            mismatched += 1
            continue
        for T in theirs:
            d = (mine - T).flatten(-2).abs().amax(-1)
            assert float(d.min()) < 1e-7
            matched += 1
    assert matched > 500 and mismatched <= 2  # a root at the real/complex cut may differ
    assert torch.equal(Ts[ok][:, 3], torch.tensor([0.0, 0, 0, 1], dtype=F64).expand(matched, 4))


def test_refinements_match_across_backends():
    x1, x2, H, g = _homography_scene(9)
    hom1, p2t = _columns(x1, x2)
    mask = (_transfer_error_batch(H[None], hom1, p2t)[0] <= 9.0).contiguous()
    H0 = H + 1e-3 * torch.randn(3, 3, generator=g, dtype=F64)
    got = _gauss_newton_h(H0, hom1, p2t, 30, mask=mask)
    with tc.set_backend("eager"):
        ref = _gauss_newton_h(H0, hom1, p2t, 30, mask=mask)
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-9)

    X, x, K, T, g = _pnp_scene(10)
    Xh, xt = _columns(X, x)
    mask = (_reprojection_errors_cols((K @ T[:3])[None], Xh, xt)[0] <= 9.0).contiguous()
    T0 = T.clone()
    T0[:3, 3] += 0.01
    got, it = _gauss_newton_pose(T0, Xh, xt, K, 30, mask=mask)
    with tc.set_backend("eager"):
        ref, it_ref = _gauss_newton_pose(T0, Xh, xt, K, 30, mask=mask)
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)
    assert it == it_ref


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("method", ["ransac", "lmeds", None])
def test_find_homography_same_on_both_backends(seed, method):
    x1, x2, _, _ = _homography_scene(seed, outliers=0.3 if method else 0.0)

    got, ref = _both_backends(lambda: find_homography(
        x1, x2, method=method, threshold=3.0, generator=torch.Generator().manual_seed(seed)))
    assert torch.equal(got.inliers, ref.inliers) and got.iterations == ref.iterations
    torch.testing.assert_close(got.H, ref.H, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(got.errors, ref.errors, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("method", ["ransac", None])
def test_solve_pnp_same_on_both_backends(seed, method):
    X, x, K, _, _ = _pnp_scene(seed, outliers=0.3 if method else 0.0)

    got, ref = _both_backends(lambda: solve_pnp(
        X, x, K, method=method, threshold=3.0, generator=torch.Generator().manual_seed(seed)))
    assert torch.equal(got.inliers, ref.inliers) and got.iterations == ref.iterations
    torch.testing.assert_close(got.cam_from_world, ref.cam_from_world, rtol=1e-9, atol=1e-9)


def test_ransac_fused_scores_give_the_same_outcome():
    x1, x2, _, _ = _homography_scene(11, n=600, outliers=0.5)
    hom1, p2t = _columns(x1, x2)
    T1, T2inv, x1n, x2n, _, _ = _prepare_native(LIB, x1, x2)
    n = hom1.shape[0 + 1]

    def solver(idx):
        return _minimal_homographies(x1n, x2n, idx, T1, T2inv)

    def errors(Hs, sel=None):
        return _transfer_error_batch(Hs, hom1, p2t, sel)

    def scores(Hs, key, thr2):
        return native_errors(LIB.torchcam3d_h_errors, Hs, (hom1, p2t), n, None, key, thr2)

    for score in ("count", "msac"):
        outs = [ransac(solver, errors, n, 4, method="ransac", threshold=3.0, confidence=0.999,
                       max_iterations=500, generator=torch.Generator().manual_seed(2),
                       score=score, score_fn=fn) for fn in (None, scores)]
        assert torch.equal(outs[0].inliers, outs[1].inliers)
        assert outs[0].iterations == outs[1].iterations
        torch.testing.assert_close(outs[0].model, outs[1].model, rtol=0, atol=0)


def test_float32_estimators_take_the_pytorch_kernels():
    x1, x2, _, _ = _homography_scene(12)
    x1, x2 = x1.float(), x2.float()

    got, ref = _both_backends(lambda: find_homography(
        x1, x2, method="ransac", generator=torch.Generator().manual_seed(0)))
    assert torch.equal(got.H, ref.H) and torch.equal(got.inliers, ref.inliers)


@pytest.mark.parametrize("d", [2, 3])
def test_scatter_spectra_match_torch(d):
    g = torch.Generator().manual_seed(d)
    x = torch.randn(999, d, generator=g, dtype=F64) * torch.tensor([3.0, 1.0, 1e-4][:d],
                                                                     dtype=F64) + 50
    got = scatter_spectra(x)
    with tc.set_backend("eager"):
        ref = scatter_spectra(x)
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    x[3, d - 1] = float("nan")
    assert scatter_spectra(x) is None
    x[3, d - 1] = float("inf")
    assert scatter_spectra(x) is None


@pytest.mark.parametrize("thin", [1.0, 1e-2, 2e-3, 5e-4, 1e-4, 0.0])
def test_well_spread_closed_form_matches_the_eigensolver(thin):
    """The native 2-D test (closed-form eigenvalues of the C scatter matrix) gives the
    eager verdict (NumPy's eigensolver), on both sides of its 1e-6 eigenvalue ratio (a
    thinness of 1e-3 is the boundary), rotated so that no axis is special."""
    g = torch.Generator().manual_seed(int(thin * 1e4) + 1)
    for _ in range(5):
        x = torch.rand(200, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480 * thin],
                                                                      dtype=F64)
        a = float(torch.rand((), generator=g, dtype=F64)) * 3.0
        R = torch.tensor([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]], dtype=F64)
        x = x @ R.T + 1e3
        with tc.set_backend("eager"):
            ref = well_spread(x)
        assert well_spread(x) == ref
        assert ref == (thin > 1e-3)  # eigenvalue ratio about thin^2
    for bad in (float("nan"), float("inf")):
        x[7, 1] = bad
        assert not well_spread(x)
    assert not well_spread(torch.full((10, 2), 3.0, dtype=F64))  # coincident points
