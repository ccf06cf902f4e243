"""The "compiled" backend's kernels, run eagerly: they must agree with the eager backend.

``set_backend("compiled")`` routes undistortion and the fused projection through kernels of
their own (fixed-point start, Newton steps with a float64 finish, fused forward/backward).
Compiling them needs a C++ compiler and tens of seconds, so these tests replace
:func:`torch.compile` by the identity: the same kernel code runs, uncompiled, and its results
are compared with the default eager path.
"""

import pytest
import torch

from torchcam3d.cameras.distortion import brown_conrady_distort, brown_conrady_undistort
from torchcam3d.cameras.projection import pinhole_project, undistort_pixels

DT = torch.float64


# every coefficient non-zero (k1, k2, p1, p2, k3, k4, k5, k6): a dropped or swapped one shows
COEFFS = torch.tensor([-0.21, 0.05, 1.3e-3, -8e-4, -0.012, 0.03, -0.01, 0.004], dtype=DT)
K = torch.tensor([420.0, 410.0, 322.0, 241.0], dtype=DT)  # fx, fy, cx, cy (all different)


def _pixels(dtype, n=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    xy = (torch.rand(n, 2, generator=g, dtype=DT) - 0.5) * 0.9
    xy_d = brown_conrady_distort(xy, COEFFS)
    uv = torch.stack((xy_d[:, 0] * K[0] + K[2], xy_d[:, 1] * K[1] + K[3]), -1)
    return xy.to(dtype), xy_d.to(dtype), uv.to(dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_undistort_pixels_compiled_path_agrees_with_eager(compiled_eagerly, dtype):
    xy, _, uv = _pixels(dtype)
    k, coeffs = K.to(dtype), COEFFS.to(dtype)
    eager, ok_e = undistort_pixels(uv, k, coeffs)
    with compiled_eagerly():
        comp, ok_c = undistort_pixels(uv, k, coeffs)
    assert comp.dtype == dtype and ok_c.dtype == torch.bool
    assert bool(ok_e.all()) and bool(ok_c.all())
    ideal = torch.stack((xy[:, 0] * k[0] + k[2], xy[:, 1] * k[1] + k[3]), -1)
    tol = 1e-9 if dtype == torch.float64 else 2e-3
    assert torch.allclose(comp, ideal, atol=tol, rtol=0)
    assert torch.allclose(comp, eager, atol=tol, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_brown_conrady_undistort_compiled_path_agrees_with_eager(compiled_eagerly, dtype):
    xy, xy_d, _ = _pixels(dtype, seed=1)
    coeffs = COEFFS.to(dtype)
    eager, _ = brown_conrady_undistort(xy_d, coeffs)
    with compiled_eagerly():
        comp, ok = brown_conrady_undistort(xy_d, coeffs)
    assert comp.dtype == dtype
    assert bool(ok.all())
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    assert torch.allclose(comp, xy, atol=tol, rtol=0)
    assert torch.allclose(comp, eager, atol=tol, rtol=0)


def test_compiled_undistortion_flags_points_beyond_the_valid_radius(compiled_eagerly):
    # strong barrel distortion folds over: far-out distorted points have no valid inverse
    coeffs = torch.tensor([-0.6, 0.0, 0.0, 0.0, 0.0], dtype=DT)
    xy_d = torch.tensor([[0.1, 0.05], [2.0, 1.5]], dtype=DT)
    eager, ok_e = brown_conrady_undistort(xy_d, coeffs)
    with compiled_eagerly():
        comp, ok_c = brown_conrady_undistort(xy_d, coeffs)
    assert ok_e.tolist() == [True, False]
    assert ok_c.tolist() == [True, False]
    assert torch.allclose(comp[0], eager[0], atol=1e-12)


@pytest.mark.parametrize("ndist", [0, 4, 5, 8])
def test_fused_projection_compiled_path_values_and_gradients(compiled_eagerly, ndist):
    g = torch.Generator().manual_seed(ndist)
    pts = torch.rand(2, 30, 3, generator=g, dtype=DT) - 0.5
    pts[..., 2] = 2 + pts[..., 2]
    intr = K.expand(2, 1, 4).clone()
    dist = COEFFS[:ndist].expand(2, 1, ndist).clone() if ndist else None

    def run():
        p = pts.clone().requires_grad_(True)
        k = intr.clone().requires_grad_(True)
        d = None if dist is None else dist.clone().requires_grad_(True)
        pix, valid = pinhole_project(p, k, d)[:2]
        w = torch.linspace(-1, 2, pix.numel(), dtype=DT).reshape(pix.shape)
        (pix * w).sum().backward()
        return pix.detach(), valid, p.grad, k.grad, None if d is None else d.grad

    eager = run()
    with compiled_eagerly():
        comp = run()
    assert bool(comp[1].all())
    for a, b in zip(eager, comp, strict=True):
        if a is None:
            assert b is None
        else:
            assert torch.allclose(a, b, rtol=1e-10, atol=1e-10)


def test_compiled_undistort_pixels_broadcasts_batched_distortion(compiled_eagerly):
    # pixels (2, 7, 2), shared intrinsics (4,), per-camera distortion (2, 1, 5)
    coeffs = torch.tensor([[[-0.2, 0.04, 1e-3, -5e-4, 0.0]], [[0.1, -0.02, 0.0, 1e-3, 0.0]]],
                          dtype=DT)
    g = torch.Generator().manual_seed(3)
    xy = (torch.rand(2, 7, 2, generator=g, dtype=DT) - 0.5) * 0.6
    xy_d = torch.stack([brown_conrady_distort(xy[i], coeffs[i, 0]) for i in range(2)])
    uv = torch.stack((xy_d[..., 0] * K[0] + K[2], xy_d[..., 1] * K[1] + K[3]), -1)
    eager, _ = undistort_pixels(uv, K, coeffs)
    with compiled_eagerly():
        comp, ok = undistort_pixels(uv, K, coeffs)
    assert comp.shape == (2, 7, 2) and ok.shape == (2, 7)
    assert bool(ok.all())
    assert torch.allclose(comp, eager, atol=1e-9, rtol=0)
