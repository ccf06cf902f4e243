"""The no-grad planar path of PinholeCamera.project / unproject (cameras/_planar.py).

It must give the checking path's results (to rounding), the reference formulas' pixels, the
same validity masks, the documented errors for non-finite input, and undistortion at least as
accurate as Newton's method from the distorted point in the input precision.
"""

from __future__ import annotations

import shutil

import pytest
import torch

from torchcam3d import _native, set_backend
from torchcam3d.cameras import PinholeCamera, _kernels, _planar
from torchcam3d.cameras import _reference as ref
from torchcam3d.cameras._bc import _bc_coeffs
from torchcam3d.cameras.distortion import _tolerances, brown_conrady_max_radius2

from ._helpers import BC5, BC8, points_in_front, random_K, random_poses

DISTORTIONS = {"none": None, "bc4": BC5[:4], "bc5": BC5, "bc8": BC8}


def _camera(generator, n, dist, dtype, **kw):
    d = None if dist is None else torch.tensor(dist, dtype=dtype).expand(n, -1).clone()
    if d is not None:
        d[1:] *= 0.7  # per-camera coefficients
    return PinholeCamera(K=random_K(n, generator, dtype), cam_from_world=random_poses(n, generator, dtype),
                         height=48, width=64, distortion=d, **kw)


def _checking_path(cam, fn, *args):
    """The same call through the autograd path (a parameter that needs a gradient)."""
    cam.set_learnable(pose=True)
    try:
        with torch.enable_grad():
            return tuple(t.detach() for t in fn(*args))
    finally:
        cam.set_learnable(pose=False)


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(_planar, "CHUNK", 37)  # several chunks and a partial last one


@pytest.mark.parametrize("dist", sorted(DISTORTIONS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shared", [True, False])
def test_project_matches_checking_path_and_reference(generator, dist, dtype, shared, small_chunks):
    cam = _camera(generator, 3, DISTORTIONS[dist], dtype)
    T = cam.cam_from_world.detach()
    R, t = T[:, :3, :3], T[:, None, :3, 3]
    points_cam = points_in_front(torch.eye(4, dtype=dtype).expand(3, 4, 4), 150, generator)
    points_cam[:, :5, 2] *= -1  # behind the cameras
    points_cam[:, 5:8, 0] = 150 * points_cam[:, 5:8, 2]  # x/z = 150: r2 above r2max (1e4 at most)
    pts = (points_cam - t) @ R
    pts = pts[0] if shared else pts
    calls = []
    real = _planar.project_planar
    with pytest.MonkeyPatch.context() as m:
        m.setattr(_planar, "project_planar", lambda *a, **k: calls.append(1) or real(*a, **k))
        with torch.no_grad():
            pixels, depth, valid = cam.project(pts, return_valid=True)
    assert calls, "the planar path was not taken"
    pixels_c, depth_c, valid_c = _checking_path(cam, lambda p: cam.project(p, return_valid=True), pts)
    assert pixels.shape == pixels_c.shape and pixels.dtype == dtype
    assert torch.equal(valid, valid_c)
    if not shared:
        assert not bool(valid[:, :5].any()) and bool(valid[:, 8:].all())
        assert bool(valid[:, 5:8].all()) if dist == "none" else not bool(valid[:, 5:8].any())
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    rtol = 1e-5 if dtype == torch.float32 else 1e-12
    near = torch.ones(pixels.shape[1], dtype=torch.bool)
    near[5:8] = False  # x/z = 150: the transform's rounding is 150x larger in pixels there
    torch.testing.assert_close(pixels[:, near], pixels_c[:, near], atol=tol, rtol=rtol)
    torch.testing.assert_close(pixels[:, ~near], pixels_c[:, ~near], atol=200 * tol, rtol=rtol)
    torch.testing.assert_close(depth, depth_c, atol=tol, rtol=1e-6)
    # the reference formulas at the valid points
    R, t = cam.cam_from_world[:, :3, :3], cam.cam_from_world[:, None, :3, 3]
    points_cam = pts @ R.transpose(-1, -2) + t
    coeffs = None if cam.distortion is None else cam.distortion[:, None]
    expected = ref.pinhole_project(points_cam, cam.intrinsics[:, None], coeffs).detach()
    torch.testing.assert_close(pixels[:, near][valid[:, near]], expected[:, near][valid[:, near]],
                               atol=tol, rtol=rtol)


@pytest.fixture(params=["native", "eager"])
def unproject_backend(request):
    """The native C kernel (the default backend) and the PyTorch planar kernel."""
    if request.param == "native" and _native.load("unproject") is None:
        pytest.skip(f"native kernel unavailable: {_native.native_status()['unproject']}")
    with set_backend(request.param):
        yield request.param


@pytest.mark.parametrize("dist", sorted(DISTORTIONS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shared", [True, False])
def test_unproject_matches_checking_path(generator, dist, dtype, shared, small_chunks,
                                         unproject_backend):
    cam = _camera(generator, 3, DISTORTIONS[dist], dtype)
    pts = points_in_front(cam.cam_from_world, 150, generator, spread=0.5)
    with torch.no_grad():
        pixels, depth = cam.project(pts)
    pixels[:, :3] += torch.tensor([1e5, 0.0], dtype=dtype)  # beyond the invertible region
    if shared:
        pixels, depth = pixels[0], depth[0]
    calls = []
    real = _planar.unproject_planar
    with pytest.MonkeyPatch.context() as m:
        m.setattr(_planar, "unproject_planar", lambda *a, **k: calls.append(1) or real(*a, **k))
        with torch.no_grad():
            world, valid = cam.unproject(pixels, depth, return_valid=True)
    assert calls, "the planar path was not taken"
    world_c, valid_c = _checking_path(cam, lambda *a: cam.unproject(*a, return_valid=True),
                                      pixels, depth)
    assert world.shape == world_c.shape and world.dtype == dtype
    assert torch.equal(valid, valid_c)
    if dist != "none":
        assert not bool(valid[:, :3].any()) and bool(valid[:, 3:].all())
    tol = 2e-5 if dtype == torch.float32 else 1e-11
    torch.testing.assert_close(world, world_c, atol=tol, rtol=tol)
    if not shared:  # the round trip (the shifted pixels excepted)
        torch.testing.assert_close(world[:, 3:], pts[:, 3:], atol=tol, rtol=tol)


def _old_newton_error(xd64, coeffs64, truth):
    """Max error of Newton from the distorted point in float32 without polishing (the
    previous default) -- the bar the planar path must not fall below."""
    xd = xd64.float()
    c = _bc_coeffs(coeffs64.float())
    tol, tol_valid = _tolerances(xd)
    r2max = brown_conrady_max_radius2(coeffs64.float())
    x, y, _ = _kernels.bc_newton(xd[:, 0].contiguous(), xd[:, 1].contiguous(), c, r2max, 20, tol,
                                 tol_valid)
    return float((torch.stack((x, y), -1).double() - truth).abs().max())


@pytest.mark.parametrize("dist", ["bc5", "bc8"])
def test_unproject_float32_accuracy(generator, dist, unproject_backend):
    """Max error in pixels against a float64 truth: within float32 input rounding, and no
    worse than float32 Newton from the distorted point (the previous default)."""
    k64 = torch.tensor(DISTORTIONS[dist], dtype=torch.float64)
    f, c = 500.0, torch.tensor([320.0, 240.0], dtype=torch.float64)
    K = torch.tensor([[f, 0, 320.0], [0, f, 240.0], [0, 0, 1]], dtype=torch.float64)
    ideal = torch.rand(50_000, 2, generator=generator, dtype=torch.float64) * torch.tensor([640.0, 480.0], dtype=torch.float64)
    xy = (ideal - c) / f
    distorted = (ref.brown_conrady_distort(xy, k64) * f + c).float()  # float32 input pixels
    cam = PinholeCamera(K=K.float(), height=480, width=640, distortion=k64.float())
    depth = torch.full((xy.shape[0],), 3.0)
    with torch.no_grad():
        points, valid = cam.unproject(distorted, depth, return_valid=True)
    assert bool(valid.all())
    p = points[0].double()
    err = float((p[:, :2] / p[:, 2:] * f + c - ideal).abs().max())
    # the float32 input pixels alone are off by up to half a unit in the last place (3.1e-5 px
    # at 640 px); a float32 solve adds its residual's rounding on top
    xd64 = (distorted.double() - c) / f
    old = _old_newton_error(xd64, k64, xy) * f
    assert err < 7e-5, err
    assert err <= old, (err, old)


def test_polish_step_brings_newton_to_rounding(generator):
    k = torch.tensor(BC8, dtype=torch.float64)
    xy = 0.6 * (2 * torch.rand(2000, 2, generator=generator, dtype=torch.float64) - 1)
    xd = ref.brown_conrady_distort(xy, k)
    c = _bc_coeffs(k)
    r2max = brown_conrady_max_radius2(k)
    args = (xd[:, 0].contiguous(), xd[:, 1].contiguous(), c, r2max, 20, 1e-6, 1e-5)
    x0, y0, v0 = _kernels.bc_newton(*args)  # stops once the residual is below 1e-6 (1 + |xd|)
    x1, y1, v1 = _kernels.bc_newton(*args, polish=True)
    assert torch.equal(v0, v1) and bool(v1.all())
    e0 = float((torch.stack((x0, y0), -1) - xy).abs().max())
    e1 = float((torch.stack((x1, y1), -1) - xy).abs().max())
    assert e1 < 1e-13 and e1 < e0 / 100, (e0, e1)


@pytest.mark.parametrize("where", ["x", "y", "z"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_points_raise_through_planar_path(generator, where, bad, small_chunks):
    cam = _camera(generator, 2, BC5, torch.float32)
    pts = points_in_front(cam.cam_from_world, 100, generator)[0]
    pts[90, "xyz".index(where)] = bad  # in the last chunk
    with torch.no_grad(), pytest.raises(ValueError, match="points_world contains non-finite"):
        cam.project(pts)


@pytest.mark.parametrize("arg", ["pixels", "depth"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_pixels_or_depth_raise_through_planar_path(generator, arg, bad,
                                                              unproject_backend):
    cam = _camera(generator, 2, BC5, torch.float32)
    pixels, depth = torch.rand(100, 2) * 40, torch.full((100,), 2.0)
    (pixels if arg == "pixels" else depth).view(-1)[-1] = bad
    with torch.no_grad(), pytest.raises(ValueError, match=f"{arg} contains non-finite"):
        cam.unproject(pixels, depth)


def test_finite_points_that_overflow_keep_the_checking_paths_result(generator):
    cam = _camera(generator, 2, BC5, torch.float32)
    pts = points_in_front(cam.cam_from_world, 10, generator)[0]
    pts[3] = torch.tensor([3e38, 3e38, 3e38])  # finite; the pose transform overflows
    with torch.no_grad():
        pixels, depth, valid = cam.project(pts, return_valid=True)
    pixels_c, depth_c, valid_c = _checking_path(cam, lambda p: cam.project(p, return_valid=True), pts)
    assert torch.equal(valid, valid_c)
    torch.testing.assert_close(pixels, pixels_c, equal_nan=True)


def test_planar_path_not_taken_with_gradients(generator, monkeypatch):
    cam = _camera(generator, 1, BC5, torch.float64)
    pts = points_in_front(cam.cam_from_world, 10, generator)[0]

    def refuse(*a, **k):
        raise AssertionError("planar path taken")

    monkeypatch.setattr(_planar, "project_planar", refuse)
    monkeypatch.setattr(_planar, "unproject_planar", refuse)
    g = pts.clone().requires_grad_()
    cam.project(g)[0].sum().backward()  # gradient needed: autograd path
    assert g.grad is not None and bool(torch.isfinite(g.grad).all())
    cam.set_learnable(intrinsics=True)
    cam.project(pts)
    cam.unproject(torch.rand(5, 2, dtype=torch.float64) * 40 + 1, torch.ones(5, dtype=torch.float64))
    cam.set_learnable(intrinsics=False)
    # integer, empty and mismatched inputs go to the checking path (its errors)
    assert not cam._planar_ok(pts.float(), 3) and not cam._planar_ok(pts[:0], 3)
    assert not cam._planar_ok(torch.rand(5, 2), 2, torch.ones(4))


def _compiled_matches_eager(generator, dist, dtype, enter):
    cam = _camera(generator, 2, DISTORTIONS[dist], dtype)
    pts = points_in_front(cam.cam_from_world, 200, generator, spread=0.5)
    with torch.no_grad():
        pixels, depth, valid = cam.project(pts, return_valid=True)
        world, valid_u = cam.unproject(pixels, depth, return_valid=True)
        with enter():
            pixels_c, depth_c, valid_c = cam.project(pts, return_valid=True)
            world_c, valid_uc = cam.unproject(pixels, depth, return_valid=True)
            bad = pts.clone()
            bad[0, 7, 2] = float("nan")
            with pytest.raises(ValueError, match="points_world contains non-finite"):
                cam.project(bad)
            with pytest.raises(ValueError, match="depth contains non-finite"):
                cam.unproject(pixels, depth.masked_fill(depth > 3.9, float("inf")))
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    assert torch.equal(valid, valid_c) and torch.equal(valid_u, valid_uc) and bool(valid_u.all())
    torch.testing.assert_close(pixels_c, pixels, atol=tol, rtol=1e-6)
    torch.testing.assert_close(depth_c, depth, atol=tol, rtol=1e-6)
    torch.testing.assert_close(world_c, world, atol=10 * tol, rtol=1e-5)


@pytest.mark.parametrize("dist", ["none", "bc5", "bc8"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_backend_planar_kernels_run_eagerly_match(generator, dist, dtype, compiled_eagerly):
    """The compiled backend's branch-free planar kernels (torch.compile replaced by the
    identity) give the eager planar path's results."""
    _compiled_matches_eager(generator, dist, dtype, compiled_eagerly)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None,
                    reason="needs a C++ compiler")
def test_compiled_backend_planar_kernels_match(generator):
    _compiled_matches_eager(generator, "bc5", torch.float32, lambda: set_backend("compiled"))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shapes", [((1, 5000), (1, 1)), ((5000,), ()), ((5000,), (3, 1)), ((3, 700), (3, 1)), ((9,), (9,))])
def test_bc_polynomials_are_bit_identical_to_out_of_place_addcmul(generator, dtype, shapes):
    """The radial polynomials accumulate a broadcast coefficient in place (faster) with the
    arithmetic of ``torch.addcmul`` (fused multiply-add): bundle adjustment and every other
    caller keep their results bit for bit."""
    from torchcam3d.cameras._bc import _bc_polynomial, _bc_polynomial_slope2

    r_shape, c_shape = shapes
    r2 = torch.rand(r_shape, generator=generator, dtype=dtype)
    c1, c2, c3 = (torch.randn(c_shape, generator=generator, dtype=dtype) for _ in range(3))
    poly = torch.addcmul(c1, r2, torch.addcmul(c2, r2, c3)).mul_(r2).add_(1)
    slope = torch.addcmul(2 * c1, r2, torch.addcmul(4 * c2, r2, 6 * c3))
    assert torch.equal(_bc_polynomial(r2, c1, c2, c3), poly)
    assert torch.equal(_bc_polynomial_slope2(r2, c1, c2, c3), slope)
    assert torch.equal(_bc_polynomial(r2, c1, c2), torch.addcmul(c1, r2, c2).mul_(r2).add_(1))


@pytest.mark.skipif(_native.load("unproject") is None, reason="native kernel unavailable")
@pytest.mark.parametrize("coeffs", [[-0.28, 0.07, 1e-3, -5e-4], [-0.4, 0.2, 1e-3, 2e-3, -0.05],
                                    [-0.5, 0.3, 0.0, 0.0, -0.1],
                                    [0.1, -0.05, 1e-3, 2e-3, 0.01, 0.05, -0.02, 0.01]])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_unproject_of_strong_lenses_over_the_whole_image(coeffs, dtype):
    # every pixel of a 640x480 image, corners and the region past the monotonic radius
    # included: the pixels the native kernel's vectorised pass leaves unconverged finish one
    # by one, so the validity masks and the points are the PyTorch kernel's
    v, u = torch.meshgrid(torch.arange(480, dtype=dtype) + 0.5,
                          torch.arange(640, dtype=dtype) + 0.5, indexing="ij")
    pixels = torch.stack([u, v], -1).reshape(-1, 2)
    depth = 1 + torch.rand(pixels.shape[0], generator=torch.Generator().manual_seed(0),
                           dtype=dtype)
    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=dtype)
    cam = PinholeCamera(K=K, height=480, width=640, distortion=torch.tensor(coeffs, dtype=dtype))
    with torch.no_grad():
        native, valid_n = cam.unproject(pixels, depth, return_valid=True)
        with set_backend("eager"):
            eager, valid_e = cam.unproject(pixels, depth, return_valid=True)
    assert int((valid_n != valid_e).sum()) <= 2  # a pixel on the validity test's edge at most
    both = valid_n & valid_e
    assert int(both.sum()) > 0.9 * pixels.shape[0]
    tol = 2e-5 if dtype == torch.float32 else 1e-10
    assert float((native - eager)[both].abs().max()) < tol * 2
