"""Planar alignment: conventions (BARF's sl(3) basis, warp direction, coordinates, GT draw,
warp error) and tiny end-to-end runs."""

import dataclasses
import json

import pytest
import torch

from torchcam3d.lie.sl3 import sl3_act, sl3_exp
from torchcam3d.refine.planar import (
    PlanarConfig,
    _corners_inside,
    _crop_grid,
    draw_warps,
    mosaic_schedule,
    relative_warps,
    run_planar,
    sample_image,
    warp_points,
)
from torchcam3d.refine.planar_mosaic import (
    MosaicAligner,
    gaussian_lowpass,
    homography_point_jacobian,
    sl3_exp_jacobian,
)


def _smooth_image(height=60, width=80, dtype=torch.float64):
    """A band-limited RGB test image (bilinear interpolation is nearly exact on it)."""
    y = torch.linspace(-1, 1, height, dtype=dtype)[:, None]
    x = torch.linspace(-1, 1, width, dtype=dtype)[None, :]
    return torch.stack((0.5 + 0.4 * torch.sin(2.1 * x + 1.3 * y),
                        0.5 + 0.4 * torch.cos(1.7 * x - 2.3 * y),
                        0.5 + 0.3 * torch.sin(1.1 * x * y + 0.7 * x)))


def _gt_problem(image, crop, noise_h, noise_t):
    """Config, GT warps ``(5, 8)`` and the crop grid ``(5, P, 2)`` of a draw on ``image``."""
    height, width = image.shape[-2:]
    cfg = PlanarConfig(crop=crop, noise_h=noise_h, noise_t=noise_t)
    true = draw_warps(cfg, height, width)
    xy = _crop_grid(height, width, cfg.crop, torch.float64).expand(5, -1, -1)
    return cfg, true, xy


def test_sl3_exp_uses_barf_generator_order(generator):
    # BARF warp.py: A = [[h5, h3, h1], [h4, -h5 - h6, h2], [h7, h8, h6]], H = expm(A).
    h = torch.randn(6, 8, generator=generator, dtype=torch.float64) * 0.3
    h1, h2, h3, h4, h5, h6, h7, h8 = h.unbind(-1)
    A = torch.stack([torch.stack([h5, h3, h1], -1), torch.stack([h4, -h5 - h6, h2], -1),
                     torch.stack([h7, h8, h6], -1)], -2)
    torch.testing.assert_close(sl3_exp(h), torch.linalg.matrix_exp(A))


def test_warp_maps_patch_coordinates_to_image_coordinates():
    # h1 = 2 k / max(H, W) moves the patch's footprint k whole pixels to the right (and h2
    # down): the warped patch is exactly the image crop shifted by k pixels. An inverted warp
    # direction, a swapped x/y or an aspect-ratio error in the normalisation breaks this.
    image = torch.rand(3, 36, 48, generator=torch.Generator().manual_seed(0),
                       dtype=torch.float64)
    height, width, crop = 36, 48, 12
    xy = _crop_grid(height, width, crop, torch.float64)
    r0, c0 = height // 2 - crop // 2, width // 2 - crop // 2
    for dx, dy in [(0, 0), (3, 0), (0, -2), (-5, 4)]:
        h = torch.zeros(1, 8, dtype=torch.float64)
        h[0, 0], h[0, 1] = 2 * dx / max(height, width), 2 * dy / max(height, width)
        patch = sample_image(image, warp_points(xy[None], h))[0].reshape(crop, crop, 3)
        expected = image[:, r0 + dy:r0 + dy + crop, c0 + dx:c0 + dx + crop].permute(1, 2, 0)
        torch.testing.assert_close(patch, expected)


def test_crop_grid_matches_barf_normalisation():
    # BARF: x = ((j + 0.5) / W * 2 - 1) * W / max(H, W), crop rows H//2 - c//2 .. H//2 + c//2.
    grid = _crop_grid(360, 480, 180, torch.float64).reshape(180, 180, 2)
    torch.testing.assert_close(grid[0, 0], torch.tensor([(150.5 / 480 * 2 - 1),
                                                         (90.5 / 360 * 2 - 1) * 0.75],
                                                        dtype=torch.float64))
    assert torch.allclose(grid[-1, -1], -grid[0, 0])  # centred crop


def test_draw_warps_offsets_identity_first_and_corners_inside():
    t = 0.2
    exact = draw_warps(PlanarConfig(noise_h=0.0, noise_t=t), 360, 480)
    expected = torch.zeros(5, 8, dtype=torch.float64)
    expected[:, :2] = torch.tensor([(0, 0), (-t, -t), (-t, t), (t, -t), (t, t)])
    torch.testing.assert_close(exact, expected)
    for seed in range(4):
        warps = draw_warps(PlanarConfig(seed=seed), 360, 480)
        assert torch.equal(warps, draw_warps(PlanarConfig(seed=seed), 360, 480))
        assert torch.equal(warps[0], torch.zeros(8, dtype=torch.float64))
        assert all(_corners_inside(w, 360, 480, 180) for w in warps)
        noise = warps[1:] - expected[1:]
        assert noise.abs().max() < 0.6 and noise.std() > 0.03  # N(0, 0.1^2) draws
    assert not torch.equal(draw_warps(PlanarConfig(seed=0), 360, 480),
                           draw_warps(PlanarConfig(seed=1), 360, 480))


def test_corner_check_rejects_a_patch_leaving_the_image():
    h = torch.zeros(8, dtype=torch.float64)
    assert _corners_inside(h, 360, 480, 180)
    h[0] = 0.7  # 0.7 * 240 px = 168 px to the right: the right edge leaves the image
    assert not _corners_inside(h, 360, 480, 180)


def test_gt_warps_reproduce_the_patches_and_are_the_minimum(generator):
    # The patches are the image sampled through the GT warps, so the image as the field gives
    # zero loss at the GT warps, a zero warp gradient there, and a larger loss anywhere near.
    image = _smooth_image()
    cfg, true, xy = _gt_problem(image, 24, 0.05, 0.1)
    targets = sample_image(image, warp_points(xy, true))
    h = true.clone().requires_grad_(True)
    loss = (sample_image(image, warp_points(xy, h)) - targets).square().mean()
    loss.backward()
    assert float(loss.detach()) == 0.0
    assert h.grad.abs().max() < 1e-12
    for _ in range(5):
        delta = torch.randn(5, 8, generator=generator, dtype=torch.float64) * 0.02
        delta[0] = 0
        near = (sample_image(image, warp_points(xy, true + delta)) - targets).square().mean()
        assert near > 1e-7


def test_patches_warped_back_with_gt_warps_reproduce_the_image():
    # Invert the GT warps: image pixels x inside patch i's footprint read patch i at
    # H_i^-1 x and must give back the image (up to the two bilinear interpolations).
    image = _smooth_image(120, 160)
    cfg, true, xy = _gt_problem(image, 60, 0.05, 0.1)
    patches = sample_image(image, warp_points(xy, true)).reshape(5, 60, 60, 3)
    height, width = image.shape[-2:]
    m = max(height, width)
    ys = (torch.arange(height, dtype=torch.float64) + 0.5) / height * 2 - 1
    xs = (torch.arange(width, dtype=torch.float64) + 0.5) / width * 2 - 1
    Y, X = torch.meshgrid(ys * height / m, xs * width / m, indexing="ij")
    pix = torch.stack((X, Y), -1).reshape(1, -1, 2).expand(5, -1, -1)
    back = sl3_act(torch.linalg.inv(sl3_exp(true)), pix)  # patch coordinates
    half = xy[0, -1]  # crop's last pixel centre: inside the patch when |back| <= half
    inside = (back.abs() <= half).all(-1)
    # Read the patch at `back`: its pixel centres span [-half, half] in x and y.
    grid = back / (half * 60 / 59)
    patch_img = patches.permute(0, 3, 1, 2)
    read = torch.nn.functional.grid_sample(patch_img, grid.unsqueeze(1), align_corners=False)
    read = read[:, :, 0].transpose(1, 2)  # (5, H*W, 3)
    truth = image.reshape(3, -1).t().expand(5, -1, -1)
    assert inside.sum(1).min() > 1000
    err = (read - truth).abs()[inside]
    assert err.max() < 2e-3


def test_alignment_with_the_exact_image_as_a_frozen_field_recovers_the_warps():
    # Photometric gradient descent on the warps alone (the field is the true, smooth image)
    # converges to the GT: the warp direction, gradients and fixed first patch are consistent.
    image = _smooth_image(120, 160)
    cfg, true, xy = _gt_problem(image, 60, 0.03, 0.08)
    targets = sample_image(image, warp_points(xy, true))
    warp = torch.zeros(5, 8, dtype=torch.float64, requires_grad=True)
    adam = torch.optim.Adam([warp], lr=1e-2)
    for _ in range(150):
        loss = (sample_image(image, warp_points(xy, warp)) - targets).square().mean()
        adam.zero_grad()
        loss.backward()
        adam.step()
        with torch.no_grad():
            warp[0].zero_()
    err = (warp.detach() - true).norm(dim=-1)
    assert err[1:].max() < 0.2 * true.norm(dim=-1)[1:].min()
    translation_err = (warp.detach()[:, :2] - true[:, :2]).abs().max()
    assert translation_err < 5e-3


def test_relative_warps_express_every_patch_in_patch_0s_frame(generator):
    h = torch.randn(5, 8, generator=generator, dtype=torch.float64) * 0.1
    rel = relative_warps(h)
    assert rel[0].abs().max() < 1e-12
    torch.testing.assert_close(sl3_exp(rel), torch.linalg.solve(sl3_exp(h[:1]), sl3_exp(h)))
    h[0] = 0
    torch.testing.assert_close(relative_warps(h), h)


_TINY = dict(crop=32, grid_resolutions=(4, 8), iterations=3, log_every=1, threads=1,
             pixels_per_batch=512)


def test_run_planar_metrics_are_the_sl3_warp_error(tmp_path):
    m = run_planar(PlanarConfig(**_TINY), tmp_path, progress=False)
    est, true = torch.tensor(m["warps_estimated"]), torch.tensor(m["warps_true"])
    per_patch = (est.double() - true).norm(dim=-1)
    assert m["per_patch_warp_error"][0] == 0.0
    assert m["warp_error"] == pytest.approx(float(per_patch.mean()), rel=1e-6)
    assert m["initial_warp_error"] == pytest.approx(float(true.norm(dim=-1).mean()))
    assert json.loads((tmp_path / "metrics.json").read_text())["warp_error"] == m["warp_error"]
    assert len(m["history"]) == 3


def test_free_gauge_reports_warps_relative_to_patch_0(tmp_path):
    m = run_planar(PlanarConfig(**_TINY, gauge="free"), tmp_path, progress=False)
    assert max(abs(v) for v in m["warps_estimated"][0]) < 1e-9
    assert m["per_patch_warp_error"][0] < 1e-9


def test_run_planar_is_deterministic_per_seed(tmp_path):
    a = run_planar(PlanarConfig(**_TINY), tmp_path / "a", progress=False)
    b = run_planar(PlanarConfig(**_TINY), tmp_path / "b", progress=False)
    assert a["warps_estimated"] == b["warps_estimated"]


def test_tiny_end_to_end_mosaic_run_recovers_the_warps_and_the_baseline_does_not(tmp_path):
    # The fast method (field: mosaic, coarse-to-fine LM) on BARF's protocol at half scale:
    # cat.jpg at 240x180, 90 px patches, the blur schedule halved. About 46x lower warp error
    # in 30 steps; without coarse-to-fine the same draw fails.
    from PIL import Image

    from torchcam3d.refine.planar import _DATA_ROOT

    small = tmp_path / "cat_small.png"
    Image.open(_DATA_ROOT / "cat.jpg").resize((240, 180), Image.BILINEAR).save(small)
    cfg = PlanarConfig(image=str(small), crop=90, field="mosaic", coarse_to_fine=(0.0, 0.7),
                       blur=(12.0, 0.5), dof_blur=(6.0, 4.0, 2.0), window_ramp=4.0,
                       iterations=30, log_every=30, threads=1)
    m = run_planar(cfg, tmp_path / "c2f", progress=False)
    assert m["initial_warp_error"] > 0.25
    assert m["warp_error"] < 0.05 * m["initial_warp_error"]
    assert m["psnr"] > 33
    base = run_planar(dataclasses.replace(cfg, coarse_to_fine=None), tmp_path / "base",
                      progress=False)
    assert base["warp_error"] > 10 * m["warp_error"]


def test_mosaic_schedule_releases_parameters_as_the_blur_shrinks():
    cfg = PlanarConfig(field="mosaic", coarse_to_fine=(0.0, 0.5), blur=(16.0, 1.0),
                       dof_blur=(8.0, 5.0, 2.0), reference_ramp=(0.1, 0.3))
    sigma, free, others = mosaic_schedule(cfg, 0.0)
    assert sigma == 16.0 and free.tolist() == [True, True] + [False] * 6 and others == 0.0
    sigma, free, others = mosaic_schedule(cfg, 0.25)  # geometric halfway: sqrt(16 * 1)
    assert sigma == pytest.approx(4.0) and others == pytest.approx(0.75)
    assert free.tolist() == [True] * 6 + [False, False]
    sigma, free, _ = mosaic_schedule(cfg, 0.5)
    assert sigma == 0.0 and free.all()
    assert mosaic_schedule(cfg, 0.2)[2] == pytest.approx(0.5)
    sigma, free, others = mosaic_schedule(dataclasses.replace(cfg, coarse_to_fine=None), 0.0)
    assert sigma == 0.0 and free.all() and others == 1.0


def test_sl3_exp_jacobian_matches_autograd(generator):
    h = torch.randn(3, 8, generator=generator, dtype=torch.float64) * 0.3
    jac = sl3_exp_jacobian(h)
    for i in range(3):
        ref = torch.autograd.functional.jacobian(sl3_exp, h[i])  # (3, 3, 8)
        torch.testing.assert_close(jac[i], ref)


def test_homography_point_jacobian_matches_autograd(generator):
    h = torch.randn(2, 8, generator=generator, dtype=torch.float64) * 0.2
    xy = torch.rand(7, 2, generator=generator, dtype=torch.float64) - 0.5
    warped, jac = homography_point_jacobian(xy, sl3_exp(h), sl3_exp_jacobian(h))
    torch.testing.assert_close(warped, warp_points(xy.expand(2, -1, -1), h))
    for i in range(2):
        ref = torch.autograd.functional.jacobian(lambda v: warp_points(xy[None], v[None])[0],
                                                 h[i])  # (7, 2, 8)
        torch.testing.assert_close(jac[i], ref)


def test_gaussian_lowpass_matches_scipy_and_pools_wide_blurs(generator):
    from scipy.ndimage import gaussian_filter

    x = torch.rand(2, 3, 40, 40, generator=generator, dtype=torch.float64)
    # The pixel's own box counts for 1/12 of the variance: the kernel is sqrt(1.7^2 - 1/12);
    # same support as ours (ceil(3 s) = 6 taps a side), zero padding.
    s = (1.7**2 - 1 / 12) ** 0.5
    ref = gaussian_filter(x.numpy(), sigma=(0, 0, s, s), mode="constant", truncate=6 / s)
    torch.testing.assert_close(gaussian_lowpass(x, 1.7), torch.from_numpy(ref))
    assert gaussian_lowpass(x, 0.2) is x
    wide = gaussian_lowpass(torch.ones(1, 1, 128, 128, dtype=torch.float64), 12.0)
    assert wide.shape == (1, 1, 16, 16)  # pooled by 8, then sigma ~1.5 cells (5 a side)
    torch.testing.assert_close(wide[..., 5:11, 5:11], torch.ones(1, 1, 6, 6, dtype=torch.float64))
    assert wide[0, 0, 0, 0] < 0.5  # zero padding outside


def test_mosaic_residual_vanishes_at_the_true_warps(generator):
    # Patches of a smooth image through known warps: the leave-one-out mosaic residual is ~0
    # there, and an LM step from the true warps stays put.
    image = _smooth_image(120, 160, torch.float32)
    height, width = image.shape[-2:]
    cfg = PlanarConfig(crop=60, noise_h=0.05, noise_t=0.1)
    true = draw_warps(cfg, height, width).float()
    xy = _crop_grid(height, width, cfg.crop, torch.float32)
    patches = sample_image(image, warp_points(xy.expand(5, -1, -1), true))
    patches = patches.reshape(5, 60, 60, 3).permute(0, 3, 1, 2).contiguous()
    aligner = MosaicAligner(patches, xy, height, width, window_ramp=4.0)
    free = torch.ones(8, dtype=torch.bool)
    score = aligner.residual_score(true)
    assert score[0] == 0 or score[0] < 1e-4
    assert score[1:].max() < 1e-4
    warp, _ = aligner.step(true, 0.0, free, 1.0)
    assert (warp - true).abs().max() < 2e-3
    near = true.clone()
    near[1:, :2] += 0.02
    assert (aligner.residual_score(near)[1:] > 10 * score[1:].max()).all()


def test_mosaic_field_needs_the_fixed_first_patch(tmp_path):
    cfg = PlanarConfig(crop=32, field="mosaic", gauge="free", iterations=1, threads=1)
    with pytest.raises(ValueError, match="gauge"):
        run_planar(cfg, tmp_path, progress=False)


def test_bad_warp_shape_and_gauge_are_rejected(tmp_path):
    from torchcam3d._checks import ShapeError
    from torchcam3d.refine.config import ConfigError, load_config

    with pytest.raises(ShapeError, match="h"):
        sl3_exp(torch.zeros(5, 7))
    config = tmp_path / "c.yaml"
    config.write_text("gauge: loose\n")
    with pytest.raises(ConfigError, match="gauge"):
        load_config(PlanarConfig, config, [])


def test_mosaic_functions_reject_bad_shapes():
    from torchcam3d._checks import ShapeError

    with pytest.raises(ShapeError, match="x must have shape"):
        gaussian_lowpass(torch.zeros(4, 4), 2.0)
    with pytest.raises(ShapeError, match="h must have shape"):
        sl3_exp_jacobian(torch.zeros(2, 7))
    H, dH = torch.eye(3).expand(2, 3, 3), sl3_exp_jacobian(torch.zeros(2, 8))
    with pytest.raises(ShapeError, match="xy must have shape"):
        homography_point_jacobian(torch.zeros(5, 3), H, dH)
    with pytest.raises(ShapeError, match="H must have shape"):
        homography_point_jacobian(torch.zeros(5, 2), torch.eye(3), dH)
    with pytest.raises(ShapeError, match="one derivative per homography"):
        homography_point_jacobian(torch.zeros(5, 2), H, dH[:1])
    with pytest.raises(ShapeError, match="targets must have shape"):
        MosaicAligner(torch.zeros(5, 3, 4, 5), torch.zeros(20, 2), 30, 40)
    with pytest.raises(ShapeError, match="c \\* c = 16"):
        MosaicAligner(torch.zeros(5, 3, 4, 4), torch.zeros(15, 2), 30, 40)


@pytest.mark.parametrize("field", ["mlp", "grid", "mosaic"])
def test_resumed_planar_run_equals_an_uninterrupted_one(tmp_path, field):
    # Stop after 2 of 5 steps (checkpoint), resume: the warps, the history and the iteration
    # count are those of a straight run; the checkpoint loads with weights_only.
    cfg = PlanarConfig(**{**_TINY, "iterations": 5, "checkpoint_every": 2}, field=field,
                       mlp_width=16, mlp_depth=2)
    if field == "mosaic":
        cfg = dataclasses.replace(cfg, pixels_per_batch=0, blur=(4.0, 0.5),
                                  dof_blur=(3.0, 2.0, 1.0), window_ramp=2.0)
    straight = run_planar(cfg, tmp_path / "a", progress=False)
    part = run_planar(cfg, tmp_path / "b", progress=False, stop_after=2)
    assert part["iterations_done"] == 2 and len(part["history"]) == 2
    state = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert state["iteration"] == 2
    resumed = run_planar(cfg, tmp_path / "b", progress=False, resume=True)
    assert resumed["iterations_done"] == 5
    assert resumed["warps_estimated"] == straight["warps_estimated"]
    assert resumed["psnr"] == straight["psnr"]
    assert [h["loss"] for h in resumed["history"]] == [h["loss"] for h in straight["history"]]
    assert resumed["seconds"] >= part["seconds"] and resumed["cpu_seconds"] > 0
    again = run_planar(cfg, tmp_path / "b", progress=False, resume=True)  # already finished
    assert again["iterations_done"] == 5 and again["warps_estimated"] == straight["warps_estimated"]


def test_resuming_with_another_config_names_the_keys(tmp_path):
    from torchcam3d.refine.config import ConfigError

    cfg = PlanarConfig(**_TINY)
    run_planar(cfg, tmp_path, progress=False, stop_after=1)
    with pytest.raises(ConfigError, match=r"crop \(32 there, 16 now\), seed \(0 there, 1 now\)"):
        run_planar(dataclasses.replace(cfg, seed=1, crop=16), tmp_path, progress=False,
                   resume=True)
    # threads and the logging cadence may change
    m = run_planar(dataclasses.replace(cfg, threads=2, log_every=3), tmp_path, progress=False,
                   resume=True)
    assert m["iterations_done"] == 3


def test_interrupted_planar_run_reports_the_psnr_of_the_field_as_trained(tmp_path, monkeypatch):
    # Stopped at progress 0.2 of a coarse-to-fine [0, 0.8] run: the patches are rendered with
    # the encoding at that progress (the field was trained with the upper bands off), not with
    # the full encoding, whose untrained bands give noise.
    from torchcam3d.scene.image_fields import ImageMLP

    cfg = PlanarConfig(**{**_TINY, "iterations": 50}, field="mlp", mlp_width=32, mlp_depth=2,
                       coarse_to_fine=(0.0, 0.8))
    m = run_planar(cfg, tmp_path, progress=False, stop_after=10)
    assert m["iterations_done"] == 10
    seen = []
    original = ImageMLP.set_progress
    monkeypatch.setattr(ImageMLP, "set_progress",
                        lambda self, p: (seen.append(p), original(self, p))[1])
    again = run_planar(cfg, tmp_path, progress=False, resume=True, stop_after=10)
    assert seen == [pytest.approx(0.2)]
    assert again["psnr"] == m["psnr"]
