"""P3P minimal solver: exact solutions, agreement with OpenCV's solveP3P, degenerate samples."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.geometry import p3p

from .conftest import random_rotation

cv2 = pytest.importorskip("cv2")
F64 = torch.float64
K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)


def _samples(b, seed=0, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    T = torch.eye(4, dtype=F64).repeat(b, 1, 1)
    T[:, :3, :3] = torch.stack([random_rotation(g, 0.5) for _ in range(b)])
    T[:, :3, 3] = 0.3 * torch.randn(b, 3, generator=g, dtype=F64) + torch.tensor([0, 0, 5.0])
    X = torch.rand(b, 3, 3, generator=g, dtype=F64) * 2 - 1
    Xc = X @ T[:, :3, :3].mT + T[:, None, :3, 3]
    x = Xc[..., :2] / Xc[..., 2:] * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    return X.to(dtype), x.to(dtype), T


def _closest(Ts, valid, T):
    err = (Ts.to(F64) - T.unsqueeze(-3)).flatten(-2).norm(dim=-1) / T.norm(dim=(-1, -2))[..., None]
    return torch.where(valid, err, torch.full_like(err, float("inf"))).min(-1).values


def test_truth_is_among_the_solutions():
    X, x, T = _samples(400)
    Ts, valid = p3p(X, x, K)
    assert Ts.shape == (400, 4, 4, 4) and valid.shape == (400, 4)
    err = _closest(Ts, valid, T)
    assert float(err.median()) < 1e-11
    assert float((err < 1e-8).double().mean()) >= 0.97  # the rest: near-degenerate triangles
    assert float(err.max()) < 1e-3
    # every valid solution reprojects the three points exactly
    Xc = X.unsqueeze(-3) @ Ts[..., :3, :3].mT + Ts[..., None, :3, 3]
    uv = Xc[..., :2] / Xc[..., 2:] * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    res = (uv - x.unsqueeze(-3)).norm(dim=-1).amax(-1)
    assert float(res[valid].median()) < 1e-8
    assert bool((Xc[..., 2][valid] > 0).all())


def test_same_solutions_as_opencv():
    X, x, T = _samples(20, seed=1)
    Ts, valid = p3p(X, x, K)
    for i in range(20):
        n, rvecs, tvecs = cv2.solveP3P(
            X[i].numpy(), x[i].numpy(), K.numpy(), None, flags=cv2.SOLVEPNP_P3P
        )
        assert n >= 1
        ours = Ts[i][valid[i]]
        for rv, tv in zip(rvecs, tvecs, strict=True):
            Tcv = torch.eye(4, dtype=F64)
            Tcv[:3, :3] = torch.from_numpy(cv2.Rodrigues(rv)[0])
            Tcv[:3, 3] = torch.from_numpy(tv).flatten()
            d = (ours - Tcv).flatten(-2).norm(dim=-1).min()
            assert float(d) < 1e-6 * float(Tcv.norm())
        assert int(valid[i].sum()) == n


def test_batched_and_float32():
    X, x, T = _samples(12, seed=2)
    Ts, valid = p3p(X.reshape(3, 4, 3, 3), x.reshape(3, 4, 3, 2), K)
    assert Ts.shape == (3, 4, 4, 4, 4) and valid.shape == (3, 4, 4)
    ref, ref_valid = p3p(X, x, K)
    assert torch.equal(valid.reshape(12, 4), ref_valid)
    X32, x32, _ = _samples(50, seed=3, dtype=torch.float32)
    Ts32, v32 = p3p(X32, x32, K.float())
    assert Ts32.dtype == torch.float32
    _, _, T3 = _samples(50, seed=3)
    assert float(_closest(Ts32, v32, T3).median()) < 1e-5


def test_degenerate_samples_have_no_solution():
    X, x, _ = _samples(3, seed=4)
    X[0, 2] = 0.5 * (X[0, 0] + X[0, 1])  # collinear world points
    X[1, 1] = X[1, 0]  # two coincident world points
    _, valid = p3p(X, x, K)
    assert not bool(valid[0].any()) and not bool(valid[1].any()) and bool(valid[2].any())


def test_validation():
    X, x, _ = _samples(2)
    with pytest.raises(ShapeError, match="points_world must have shape"):
        p3p(X[:, :2], x[:, :2], K)
    with pytest.raises(ShapeError, match="pixels must have shape"):
        p3p(X, x[..., :1], K)
    with pytest.raises(ShapeError, match="K must have shape"):
        p3p(X, x, K[:2])
