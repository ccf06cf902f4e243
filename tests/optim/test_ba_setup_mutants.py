"""bundle_adjust's input checks: each error names its cause (mutation-testing survivors)."""

from types import SimpleNamespace

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import so3_exp
from torchcam3d.optim import bundle_adjust
from torchcam3d.optim._ba_setup import camera_tensors

DT = torch.float64


def _cameras(same_centre=False):
    K = torch.tensor([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT).repeat(2, 1, 1)
    T[1, :3, :3] = so3_exp(torch.tensor([0.0, 0.1, 0.0], dtype=DT))
    if not same_centre:
        T[1, 0, 3] = -0.5
    return PinholeCamera(K=K.expand(2, 3, 3), cam_from_world=T, height=240, width=320)


def _observations(cams, P=12):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(P, 3, generator=g, dtype=DT) - 0.5
    X[:, 2] += 4
    cam_idx = torch.arange(2).repeat_interleave(P)
    pt_idx = torch.arange(P).repeat(2)
    pix = torch.cat([cams[i].project(X)[0][0] for i in range(2)])
    return X, cam_idx, pt_idx, pix


def test_no_observations_is_an_error_that_says_so():
    cams = _cameras()
    X = torch.zeros(3, 3, dtype=DT)
    empty = torch.zeros(0, dtype=torch.long)
    with pytest.raises(ValueError, match="bundle_adjust needs at least one observation"):
        bundle_adjust(cams, X, empty, empty, torch.zeros(0, 2, dtype=DT))


def test_fix_scale_with_cameras_sharing_one_centre_names_them():
    cams = _cameras(same_centre=True)
    X, ci, pi, pix = _observations(cams)
    with pytest.raises(ValueError, match=r"cameras 0 and 1 share one centre.*baseline"):
        bundle_adjust(cams, X, ci, pi, pix, fix_scale=True)


def test_fix_scale_with_a_baseline_runs_and_keeps_it():
    cams = _cameras()
    X, ci, pi, pix = _observations(cams)
    res = bundle_adjust(cams, X, ci, pi, pix, fix_scale=True)
    T = res.cameras.cam_from_world.detach()
    c = -(T[:, :3, :3].transpose(-1, -2) @ T[:, :3, 3:])[..., 0]
    assert float((c[1] - c[0]).norm()) == pytest.approx(0.5, rel=1e-9)


def test_camera_tensors_batches_unbatched_tensors():
    K = torch.tensor([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT)
    T[0, 3] = 0.25
    cams = SimpleNamespace(model="pinhole", K=K, cam_from_world=T, distortion=None)
    K_, T_, d_ = camera_tensors(cams)
    assert K_.shape == (1, 3, 3) and T_.shape == (1, 4, 4) and d_ is None
    assert torch.equal(K_[0], K) and torch.equal(T_[0], T)
    dist = torch.tensor([0.1, -0.01], dtype=DT)
    cams = SimpleNamespace(model="pinhole", K=K, cam_from_world=T, distortion=dist)
    assert torch.equal(camera_tensors(cams)[2], dist[None])
