"""bundle_adjust: convergence to the noise floor, robust losses, gauge, intrinsics, errors."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import se3_exp
from torchcam3d.optim.ba_problems import BAProblemConfig, make_ba_problem
from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small problems gain nothing from threads; on a shared, loaded CPU two threads make the
    many small ops wait on each other (10x slower), so these tests run single-threaded."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _problem(seed=0, **kw):
    cfg = dict(num_cameras=8, num_points=150)
    cfg.update(kw)
    return make_ba_problem(BAProblemConfig(**cfg), generator=torch.Generator().manual_seed(seed))


def _solve(p, **kw):
    return bundle_adjust(p.initial_cameras(), p.initial_points, p.camera_index, p.point_index,
                         p.pixels, **kw)


def _effective_parameters(p, intrinsics_per_group=0, groups=0):
    # 6 per camera + 3 per point + intrinsics, minus the 7 similarity gauge freedoms
    return 6 * len(p.K_true) + 3 * p.points_true.shape[0] + intrinsics_per_group * groups - 7


@pytest.mark.parametrize("layout", ["around", "along"])
@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_converges_to_noise_floor(layout, solver):
    """RMS of the residual coordinates within 5 % of sigma sqrt((2M - p) / (2M))."""
    p = _problem(layout=layout, rotation_noise=0.02, translation_noise=0.05, point_noise=0.05)
    res = _solve(p, config=BundleAdjustConfig(linear_solver=solver))
    expected = p.expected_rms(_effective_parameters(p))
    assert res.report.termination != "max_iterations"
    assert abs(res.rms - expected) <= 0.05 * expected
    assert res.report.costs[-1] < 1e-2 * res.report.costs[0]
    # the optimum is at least as good as the truth (up to the convergence tolerance)
    truth = (p.pixels - p.pixels_true).pow(2).sum().item()
    assert res.squared_error <= truth * (1 + 1e-4)


def test_dense_and_cg_agree():
    p = _problem(seed=3)
    a = _solve(p, fix_scale=True, config=BundleAdjustConfig(linear_solver="dense"))
    b = _solve(p, fix_scale=True, config=BundleAdjustConfig(linear_solver="cg",
                                                             cg_tolerance=1e-8))
    assert b.report.cg_iterations > 0
    assert abs(a.cost - b.cost) <= 1e-6 * a.cost
    torch.testing.assert_close(a.points_world, b.points_world, atol=1e-5, rtol=0)


@pytest.mark.parametrize("scale", [1.5, 2.0])
def test_robust_loss_with_outliers(scale):
    """5 % outliers: inlier RMS within 10 % of the inliers' noise floor."""
    p = _problem(seed=1, num_points=200, outlier_fraction=0.05)
    res = _solve(p, loss="cauchy", loss_scale=scale)
    inl = p.inlier
    rms_in = res.residuals[inl].pow(2).sum().div(2 * int(inl.sum())).sqrt().item()
    expected = p.expected_rms(_effective_parameters(p), inliers_only=True)
    assert abs(rms_in - expected) <= 0.10 * expected
    assert res.report.loss.startswith("CauchyLoss")
    # plain least squares is dragged away by the outliers
    l2 = _solve(p)
    rms_l2 = l2.residuals[inl].pow(2).sum().div(2 * int(inl.sum())).sqrt().item()
    assert rms_l2 > 1.2 * expected


def test_tukey_with_cauchy_warm_start_reaches_the_inlier_noise_floor():
    """The redescending Tukey loss from the perturbed start: within 10 % after a Cauchy warm
    start (the default); without it, observations that start beyond the scale are lost."""
    p = _problem(seed=1, num_points=200, outlier_fraction=0.05)
    inl = p.inlier
    expected = p.expected_rms(_effective_parameters(p), inliers_only=True)

    def inlier_rms(res):
        return res.residuals[inl].pow(2).sum().div(2 * int(inl.sum())).sqrt().item()

    res = _solve(p, loss="tukey", loss_scale=5.0)
    assert abs(inlier_rms(res) - expected) <= 0.10 * expected
    r = res.report
    assert r.warm_start_loss == "CauchyLoss(scale=5.0)" and r.warm_start_iterations > 0
    assert r.iterations == r.warm_start_iterations + len(r.costs) - 1
    assert r.loss.startswith("TukeyLoss")
    cold = _solve(p, loss="tukey", loss_scale=5.0,
                  config=BundleAdjustConfig(redescending_warm_start=False))
    assert cold.report.warm_start_iterations == 0
    assert inlier_rms(cold) > 1.5 * expected


def test_fixed_camera_is_bitwise_fixed():
    p = _problem(seed=2)
    cams = p.initial_cameras()
    res = _solve(p, fix_cameras=(0, 3))
    assert torch.equal(res.cameras.cam_from_world[0], cams.cam_from_world[0])
    assert torch.equal(res.cameras.cam_from_world[3], cams.cam_from_world[3])
    assert not torch.equal(res.cameras.cam_from_world[1], cams.cam_from_world[1])
    assert torch.equal(res.cameras.K, cams.K)  # intrinsics not optimised


def test_fix_scale_makes_the_solution_unique(generator):
    """Two different starts in the same gauge reach the same cameras and points."""
    p = _problem(seed=4, layout="along")
    opts = BundleAdjustConfig(function_tolerance=1e-14, gradient_tolerance=1e-14,
                               parameter_tolerance=1e-14)
    cams = p.initial_cameras()
    a = _solve(p, fix_scale=True, config=opts)
    # a second start: other poses of cameras 2.. and other points; camera 0 (fixed) and the
    # fixed centre coordinate of camera 1 stay, so both solves share one gauge
    T = cams.cam_from_world.clone()
    xi = torch.cat((0.05 * torch.randn(6, 3, generator=generator, dtype=T.dtype),
                    0.02 * torch.randn(6, 3, generator=generator, dtype=T.dtype)), -1)
    T[2:] = se3_exp(xi) @ T[2:]
    start = PinholeCamera(K=cams.K, cam_from_world=T, height=p.height, width=p.width)
    X = p.initial_points + 0.05 * torch.randn(p.initial_points.shape, generator=generator,
                                              dtype=T.dtype)
    b = bundle_adjust(start, X, p.camera_index, p.point_index, p.pixels, fix_scale=True,
                      config=opts)
    torch.testing.assert_close(a.points_world, b.points_world, atol=1e-6, rtol=0)
    torch.testing.assert_close(a.cameras.cam_from_world, b.cameras.cam_from_world, atol=1e-7,
                               rtol=0)
    axis = int((cams.centers[1] - cams.centers[0]).abs().argmax())
    torch.testing.assert_close(a.cameras.centers[1, axis], cams.centers[1, axis], atol=1e-12,
                               rtol=0)
    assert torch.equal(a.cameras.cam_from_world[0], cams.cam_from_world[0])


def test_without_fixed_scale_the_gauge_is_free_but_cost_is_the_same():
    p = _problem(seed=4, layout="along")
    a = _solve(p, fix_scale=True)
    b = _solve(p, fix_cameras=())
    assert abs(a.cost - b.cost) <= 1e-4 * a.cost


def test_optimize_shared_intrinsics():
    """One shared focal + k1, k2 from a 3 % focal error; recovers the truth."""
    p = _problem(seed=5, num_cameras=10, num_points=300, distortion=(-0.1, 0.02, 0.0, 0.0, 0.0),
                 focal_noise=0.0)
    cams = p.initial_cameras()
    K0 = cams.K.clone()
    K0[:, 0, 0] *= 1.03
    K0[:, 1, 1] *= 1.03
    dist0 = cams.distortion.clone()
    dist0[:, 0] += 0.05
    start = PinholeCamera(K=K0, cam_from_world=cams.cam_from_world, height=p.height,
                          width=p.width, distortion=dist0)
    res = bundle_adjust(start, p.initial_points, p.camera_index, p.point_index, p.pixels,
                        optimize_intrinsics=("focal", "k1", "k2"), intrinsics_groups="all")
    expected = p.expected_rms(_effective_parameters(p, 3, 1))
    assert abs(res.rms - expected) <= 0.05 * expected
    fx = res.cameras.fx
    assert torch.all(fx == fx[0])  # shared
    assert abs(float(fx[0]) / float(p.K_true[0, 0, 0]) - 1) < 5e-3
    assert abs(float(res.cameras.distortion[0, 0]) - (-0.1)) < 0.01
    assert torch.all(res.cameras.distortion[:, 2:] == 0)  # not optimised


def test_per_camera_intrinsic_groups():
    p = _problem(seed=6, num_cameras=6, num_points=200, focal_noise=0.01)
    groups = torch.tensor([0, 0, 0, 1, 1, 1])
    res = _solve(p, optimize_intrinsics=("fx", "fy"), intrinsics_groups=groups)
    ratio = res.cameras.fx / p.K_initial[:, 0, 0]  # one residual per group on top of each
    torch.testing.assert_close(ratio[:3], ratio[:1].expand(3))
    torch.testing.assert_close(ratio[3:], ratio[3:4].expand(3))


def test_float32_and_device(dtype, device):
    """dtype and device follow the inputs; float32 reaches the float64 optimum's RMS."""
    p = _problem(seed=7)  # float64 on the CPU: the reference
    ref = _solve(p)
    cams = p.initial_cameras()
    like = dict(dtype=dtype, device=device)
    start = PinholeCamera(K=cams.K.to(**like), cam_from_world=cams.cam_from_world.to(**like),
                          height=p.height, width=p.width)
    res = bundle_adjust(start, p.initial_points.to(**like), p.camera_index.to(device),
                        p.point_index.to(device), p.pixels.to(**like))
    assert res.points_world.dtype == dtype and res.points_world.device.type == device.type
    assert res.cameras.cam_from_world.dtype == dtype
    assert res.cameras.cam_from_world.device.type == device.type
    assert abs(res.rms - ref.rms) <= 0.01 * ref.rms
    expected = p.expected_rms(_effective_parameters(p))
    assert abs(ref.rms - expected) <= 0.05 * expected


def test_report_fields():
    p = _problem(seed=8, num_cameras=4, num_points=40)
    res = _solve(p, max_iterations=2)
    r = res.report
    assert r.iterations == res.iterations <= 2 and len(r.costs) == r.iterations + 1
    assert r.termination == "max_iterations" and r.time_s > 0
    assert r.costs[-1] == res.cost and r.linear_solver == "dense"
    assert r.num_parameters == 6 * 3 + 3 * 40


# ------------------------------------------------------------------ validation


@pytest.fixture
def small():
    return _problem(seed=9, num_cameras=4, num_points=30)


def _call(p, **over):
    args = dict(cameras=p.initial_cameras(), points_world=p.initial_points,
                camera_index=p.camera_index, point_index=p.point_index, pixels=p.pixels)
    kw = {k: over.pop(k) for k in list(over) if k not in args}
    args.update(over)
    return bundle_adjust(args.pop("cameras"), *args.values(), **kw)


def test_error_camera_index_out_of_range(small):
    ci = small.camera_index.clone()
    ci[0] = 4
    with pytest.raises(ValueError, match=r"camera_index must lie in \[0, 4\)"):
        _call(small, camera_index=ci)


def test_error_point_index_out_of_range(small):
    pi = small.point_index.clone()
    pi[0] = -1
    with pytest.raises(ValueError, match=r"point_index must lie in \[0, 30\)"):
        _call(small, point_index=pi)


def test_error_mismatched_lengths(small):
    with pytest.raises(ValueError, match="same length"):
        _call(small, point_index=small.point_index[:-1])
    with pytest.raises(ValueError, match=r"pixels must have shape"):
        _call(small, pixels=small.pixels[:-1])


def test_error_non_finite(small):
    px = small.pixels.clone()
    px[3, 1] = float("nan")
    with pytest.raises(ValueError, match="pixels contains non-finite"):
        _call(small, pixels=px)
    X = small.initial_points.clone()
    X[0, 0] = float("inf")
    with pytest.raises(ValueError, match="points_world contains non-finite"):
        _call(small, points_world=X)


def test_error_camera_without_observations(small):
    keep = small.camera_index != 2
    with pytest.raises(ValueError, match=r"cameras \[2\] have no observations"):
        _call(small, camera_index=small.camera_index[keep], point_index=small.point_index[keep],
              pixels=small.pixels[keep])


def test_error_point_with_one_observation(small):
    first = torch.nonzero(small.point_index == 5).flatten()[1:]
    keep = torch.ones_like(small.point_index, dtype=torch.bool)
    keep[first] = False
    with pytest.raises(ValueError, match="fewer than 2 observations"):
        _call(small, camera_index=small.camera_index[keep], point_index=small.point_index[keep],
              pixels=small.pixels[keep])


def test_error_bad_options(small):
    with pytest.raises(ValueError, match="fix_scale=True needs exactly one camera"):
        _call(small, fix_cameras=(), fix_scale=True)
    with pytest.raises(ValueError, match=r"fix_cameras must lie in \[0, 4\)"):
        _call(small, fix_cameras=(7,))
    with pytest.raises(ValueError, match="unknown robust loss"):
        _call(small, loss="hubber")
    with pytest.raises(ValueError, match="unknown parameter 'f'"):
        _call(small, optimize_intrinsics=("f",))
    with pytest.raises(ValueError, match="'k1' is not among"):
        _call(small, optimize_intrinsics=("k1",))
    with pytest.raises(ValueError, match="linear_solver"):
        _call(small, config=BundleAdjustConfig(linear_solver="qr"))


def test_error_wrong_types(small):
    with pytest.raises(TypeError, match="PinholeCamera"):
        _call(small, cameras=object())
    with pytest.raises(TypeError, match="integer dtype"):
        _call(small, camera_index=small.camera_index.double())
    with pytest.raises(ValueError, match="dtype"):
        _call(small, pixels=small.pixels.float())
    with pytest.raises(ValueError, match="points_world must have shape"):
        _call(small, points_world=small.initial_points[:, :2])


def test_result_cameras_reproduce_the_residuals():
    """The returned camera module projects the returned points onto pixels + residuals."""
    p = _problem(seed=10, num_cameras=5, num_points=60, distortion=(-0.05, 0.01, 0, 0, 0))
    res = _solve(p, optimize_intrinsics=("focal", "k1"))
    pix, _ = res.cameras.project(res.points_world)  # (N, P, 2)
    pred = pix[p.camera_index, p.point_index]
    torch.testing.assert_close(pred - p.pixels, res.residuals, atol=1e-9, rtol=0)
    assert res.squared_error == pytest.approx(float(res.residuals.pow(2).sum()))


@pytest.mark.slow
def test_ladybug_sized_problem_with_intrinsics_reaches_the_noise_floor():
    """49 cameras, 7,776 points, ~31,000 observations, per-camera focal + k1, k2 (BAL's model)."""
    from torchcam3d.optim.ba_problems import ladybug_like_config

    p = make_ba_problem(ladybug_like_config(1, focal_noise=0.01, distortion_noise=0.005),
                        generator=torch.Generator().manual_seed(0))
    res = _solve(p, optimize_intrinsics=("focal", "k1", "k2"))
    expected = p.expected_rms(_effective_parameters(p, 3, 49))
    assert abs(res.rms - expected) <= 0.05 * expected
    assert res.report.linear_solver == "dense"


def test_observation_order_does_not_matter():
    """Observations are sorted by camera internally; results come back in the input order."""
    p = _problem(seed=10, num_cameras=5, num_points=60)
    perm = torch.randperm(p.camera_index.numel(), generator=torch.Generator().manual_seed(1))
    a = _solve(p)
    b = bundle_adjust(p.initial_cameras(), p.initial_points, p.camera_index[perm],
                      p.point_index[perm], p.pixels[perm])
    assert abs(a.cost - b.cost) <= 1e-10 * a.cost
    torch.testing.assert_close(b.residuals, a.residuals[perm], atol=1e-9, rtol=0)
    torch.testing.assert_close(b.points_world, a.points_world, atol=1e-9, rtol=0)


def test_max_damping_decrease_default_for_least_squares_and_robust_losses(monkeypatch):
    """l2: the damping falls up to 10x per accepted step by default (3x for robust losses);
    the faster decrease reaches the same minimum in no more iterations here."""
    import torchcam3d.optim.bundle as bundle

    p = _problem(seed=3, num_cameras=10, num_points=200, layout="along")
    seen = []
    real_loop = bundle.lm_loop

    def spy(*args, **kwargs):
        seen.append(kwargs["min_damping_factor"])
        return real_loop(*args, **kwargs)

    monkeypatch.setattr(bundle, "lm_loop", spy)
    fast = _solve(p, config=BundleAdjustConfig(function_tolerance=1e-10))
    nielsen = _solve(p, config=BundleAdjustConfig(function_tolerance=1e-10,
                                                  max_damping_decrease=3.0))
    _solve(p, loss="cauchy", max_iterations=3)
    assert seen == pytest.approx([0.1, 1 / 3, 1 / 3])
    assert fast.cost == pytest.approx(nielsen.cost, rel=1e-9)
    assert fast.iterations <= nielsen.iterations
    with pytest.raises(ValueError, match="max_damping_decrease must be >= 1"):
        _solve(p, config=BundleAdjustConfig(max_damping_decrease=0.5))


def test_thread_count_for_the_solve_and_restored(monkeypatch):
    """Below 100,000 observations the solve runs on one torch thread by default; num_threads
    sets the count; the caller's count is restored afterwards (also after an error)."""
    import torchcam3d.optim.bundle as bundle

    p = _problem(seed=4)
    seen = []
    real_loop = bundle.lm_loop

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real_loop(*args, **kwargs)

    monkeypatch.setattr(bundle, "lm_loop", spy)
    torch.set_num_threads(2)
    try:
        default = _solve(p)
        assert torch.get_num_threads() == 2
        two = _solve(p, config=BundleAdjustConfig(num_threads=2))
        monkeypatch.setattr(bundle, "_SINGLE_THREAD_OBSERVATIONS", 1)
        _solve(p)  # above the threshold: the caller's count
        with pytest.raises(ValueError, match="num_threads must be None or an integer >= 1"):
            _solve(p, config=BundleAdjustConfig(num_threads=0))
        with pytest.raises(ValueError):  # an input error inside the solve
            _solve(p, config=BundleAdjustConfig(num_threads=1, linear_solver="qr"))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    assert seen == [1, 2, 2]
    assert default.cost == pytest.approx(two.cost, rel=1e-9)
