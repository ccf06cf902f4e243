"""Synthetic bundle-adjustment problems: visibility, tracks, noise, outliers, reproducibility."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.optim.ba_problems import BAProblemConfig, ladybug_like_config, make_ba_problem


def _make(seed=0, **kw):
    return make_ba_problem(BAProblemConfig(**kw), generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("layout", ["around", "along"])
def test_observations_are_visible_and_tracks_bounded(layout):
    p = _make(layout=layout, num_cameras=12, num_points=300, max_observations_per_point=5)
    cams = p.true_cameras()
    pix, depth = cams.project(p.points_true)  # (N, P, 2), (N, P)
    u = pix[p.camera_index, p.point_index]
    torch.testing.assert_close(u, p.pixels_true)
    assert bool((depth[p.camera_index, p.point_index] > 0).all())
    assert bool(((u >= 0) & (u < torch.tensor([p.width, p.height], dtype=u.dtype))).all())
    counts = torch.bincount(p.point_index, minlength=300)
    assert int(counts.min()) >= 2 and int(counts.max()) <= 5
    # no camera observes a point twice
    pairs = p.camera_index * 300 + p.point_index
    assert pairs.unique().numel() == pairs.numel()


def test_noise_level_and_outliers():
    p = _make(num_cameras=10, num_points=600, noise_sigma=0.7, outlier_fraction=0.05)
    err = (p.pixels - p.pixels_true)[p.inlier]
    assert abs(float(err.std()) / 0.7 - 1) < 0.05
    n_out = int((~p.inlier).sum())
    assert n_out == round(0.05 * p.inlier.numel())
    per_point = torch.bincount(p.point_index[~p.inlier], minlength=600)
    assert int(per_point.max()) <= 1  # at most one outlier per point
    counts = torch.bincount(p.point_index, minlength=600)
    assert bool((counts[p.point_index[~p.inlier]] >= 3).all())


def test_initial_values_are_perturbed_except_camera_zero():
    p = _make(rotation_noise=0.01, translation_noise=0.02, point_noise=0.03)
    assert torch.equal(p.cam_from_world_initial[0], p.cam_from_world_true[0])
    assert not torch.equal(p.cam_from_world_initial[1], p.cam_from_world_true[1])
    d = p.initial_points - p.points_true
    assert abs(float(d.std()) / 0.03 - 1) < 0.15


def test_reproducible_with_generator(dtype):
    a = make_ba_problem(BAProblemConfig(num_points=50), generator=torch.Generator().manual_seed(3),
                        dtype=dtype)
    b = make_ba_problem(BAProblemConfig(num_points=50), generator=torch.Generator().manual_seed(3),
                        dtype=dtype)
    assert torch.equal(a.pixels, b.pixels) and a.pixels.dtype == dtype


def test_ladybug_like_size():
    cfg = ladybug_like_config(num_points=500, num_cameras=10)
    p = make_ba_problem(cfg, generator=torch.Generator().manual_seed(0))
    assert p.distortion_true.shape == (10, 5)
    mean_track = p.pixels.shape[0] / 500
    assert 3.5 < mean_track < 4.5  # BAL Ladybug-49: 31,843 / 7,776 = 4.1


def test_errors():
    with pytest.raises(ValueError, match="layout must be"):
        _make(layout="spiral")
    with pytest.raises(ValueError, match="min_observations_per_point"):
        _make(min_observations_per_point=1)
    with pytest.raises(ValueError, match="outlier_fraction"):
        _make(outlier_fraction=1.5)
