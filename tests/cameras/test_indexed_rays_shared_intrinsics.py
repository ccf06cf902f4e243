"""Per-ray camera indices in ``CameraBase.rays`` and one intrinsics residual per batch."""

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras import FisheyeCamera, OrthographicCamera, PinholeCamera
from torchcam3d.cameras.batching import concat_cameras
from torchcam3d.lie import se3_exp


def _cams(cls, n, dtype, **kw):
    g = torch.Generator().manual_seed(3)
    T = se3_exp(0.3 * torch.randn(n, 6, generator=g, dtype=torch.float64)).to(dtype)
    K = torch.tensor([[40.0, 0, 17.5], [0, 33.0, 12.25], [0, 0, 1]], dtype=dtype)
    K = K.expand(n, 3, 3).clone()
    K[:, 0, 0] += torch.arange(n, dtype=dtype)  # a different fx per camera
    extra = {}
    if cls is PinholeCamera:
        extra["distortion"] = torch.tensor([0.05, -0.01, 0.001, -0.002, 0.0], dtype=dtype)
    if cls is FisheyeCamera:
        extra["distortion"] = torch.tensor([0.02, -0.01, 0.003, 0.0], dtype=dtype)
    return cls(K=K, cam_from_world=T, height=24, width=36, **extra, **kw)


@pytest.mark.parametrize("cls", [PinholeCamera, FisheyeCamera, OrthographicCamera])
def test_indexed_rays_equal_each_cameras_own_rays(cls, dtype):
    cams = _cams(cls, 4, dtype)
    g = torch.Generator().manual_seed(0)
    pix = (torch.rand(50, 2, generator=g, dtype=torch.float64) * torch.tensor([36.0, 24.0])
           ).to(dtype)
    index = torch.randint(0, 4, (50,), generator=g)
    o, d, valid = cams.rays(pix, return_valid=True, index=index)
    assert o.shape == d.shape == (50, 3) and valid.shape == (50,)
    o_all, d_all, v_all = cams.rays(pix, return_valid=True)  # (N, P, 3): every camera
    rows = torch.arange(50)
    tol = dict(rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-12)
    torch.testing.assert_close(o, o_all[index, rows], **tol)
    torch.testing.assert_close(d, d_all[index, rows], **tol)
    assert torch.equal(valid, v_all[index, rows])


def test_indexed_rays_backpropagate_into_the_indexed_cameras_only():
    cams = _cams(PinholeCamera, 3, torch.float64, learn_pose=True, learn_intrinsics=True)
    pix = torch.tensor([[5.0, 6.0], [20.0, 3.0]], dtype=torch.float64)
    o, d = cams.rays(pix, index=torch.tensor([2, 2]))
    (o.sum() + d.sum()).backward()
    assert cams.delta.grad[:2].abs().max() == 0 and cams.delta.grad[2].abs().max() > 0
    assert cams.dlog_focal.grad[:2].abs().max() == 0 and cams.dlog_focal.grad[2].abs().max() > 0


def test_indexed_rays_gradcheck():
    cams = _cams(PinholeCamera, 2, torch.float64, learn_pose=True, learn_intrinsics=True)
    pix = torch.tensor([[5.0, 6.0], [20.0, 3.0], [30.0, 20.0]], dtype=torch.float64)
    index = torch.tensor([1, 0, 1])

    class Rays(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.cams = cams

        def forward(self):
            o, d = self.cams.rays(pix, index=index)
            return torch.cat((o, d), -1)

    rays = Rays()

    def f(delta, dlog_focal, dprincipal):
        params = {"cams.delta": delta, "cams.dlog_focal": dlog_focal,
                  "cams.dprincipal": dprincipal}
        return torch.func.functional_call(rays, params, ())

    g = torch.Generator().manual_seed(1)
    args = [(0.01 * torch.randn(p.shape, generator=g, dtype=torch.float64)).requires_grad_()
            for p in (cams.delta, cams.dlog_focal, cams.dprincipal)]
    assert torch.autograd.gradcheck(f, args)


def test_indexed_rays_reject_bad_input():
    cams = _cams(PinholeCamera, 3, torch.float32)
    pix = torch.zeros(4, 2)
    with pytest.raises(ShapeError, match="index"):
        cams.rays(pix, index=torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        cams.rays(pix, index=torch.zeros(4))
    with pytest.raises(ShapeError, match=r"\(P, 2\)"):
        cams.rays(torch.zeros(3, 4, 2), index=torch.zeros(4, dtype=torch.long))
    with pytest.raises(ShapeError, match=r"\(P, 2\)"):
        cams.rays(None, index=torch.zeros(4, dtype=torch.long))
    with pytest.raises(IndexError):
        cams.rays(pix, index=torch.tensor([0, 1, 2, 3]))


@pytest.mark.parametrize("shared_focal", [False, True])
def test_shared_intrinsics_is_one_residual_for_the_whole_batch(shared_focal):
    cams = _cams(PinholeCamera, 4, torch.float64, learn_intrinsics=True, learn_distortion=True,
                 shared_intrinsics=True, shared_focal=shared_focal)
    assert cams.dlog_focal.shape == (1, 1 if shared_focal else 2)
    assert cams.dprincipal.shape == (1, 2) and cams.ddistortion.shape == (1, 5)
    init_focal = cams.focal.detach().clone()
    with torch.no_grad():
        cams.dlog_focal.fill_(0.1)
        cams.dprincipal.copy_(torch.tensor([[1.0, -2.0]]))
        cams.ddistortion[0, 0] = 0.01
    # every view moves by the same factor / offset, keeping its own initial value
    torch.testing.assert_close(cams.focal, init_focal * torch.exp(torch.tensor(0.1)))
    torch.testing.assert_close(cams.principal_point[:, 0] - 17.5, torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(cams.distortion[:, 0], torch.full((4,), 0.06, dtype=torch.float64))
    # gradients of all views accumulate into the one residual
    pts = torch.tensor([[0.1, 0.2, 3.0]], dtype=torch.float64)
    cams.project(pts)[0].sum().backward()
    assert cams.dlog_focal.grad.shape == (1, 1 if shared_focal else 2)
    # state dicts round-trip and refuse a camera of the other kind
    twin = _cams(PinholeCamera, 4, torch.float64, shared_intrinsics=True,
                 shared_focal=shared_focal)
    twin.load_state_dict(cams.state_dict())
    torch.testing.assert_close(twin.focal, cams.focal)
    other = _cams(PinholeCamera, 4, torch.float64, shared_focal=shared_focal)
    with pytest.raises((ValueError, RuntimeError)):
        other.load_state_dict(cams.state_dict())
    assert "shared_intrinsics" in repr(cams)


def test_shared_intrinsics_survives_indexing_and_refuses_mixed_concatenation():
    cams = _cams(PinholeCamera, 4, torch.float32, shared_intrinsics=True)
    sub = cams[[0, 2]]
    assert sub.shared_intrinsics and sub.dlog_focal.shape == (1, 2) and len(sub) == 2
    torch.testing.assert_close(sub.K, cams.K[[0, 2]])
    both = concat_cameras([cams[[0]], cams[[1, 3]]])
    assert len(both) == 3 and both.shared_intrinsics
    with pytest.raises(ValueError, match="shared_intrinsics"):
        concat_cameras([cams, _cams(PinholeCamera, 2, torch.float32)])


@pytest.mark.parametrize("cls", [PinholeCamera, FisheyeCamera])
def test_downscaled_cameras_keep_class_distortion_and_the_graph(cls):
    cams = _cams(cls, 2, torch.float64, learn_pose=True)
    half = cams.downscaled(2)
    assert type(half) is cls and (half.height, half.width) == (12, 18)
    torch.testing.assert_close(half.distortion, cams.distortion.detach())
    torch.testing.assert_close(half.K[:, :2], cams.K[:, :2].detach() / 2)
    # a point projects to half the pixel coordinates (corner-origin pixels)
    pts = torch.tensor([[0.1, -0.2, 3.0]], dtype=torch.float64)
    torch.testing.assert_close(half.project(pts)[0], cams.project(pts)[0] / 2)
    half.project(pts)[0].sum().backward()
    assert cams.delta.grad is not None and cams.delta.grad.abs().max() > 0
    assert cams.downscaled(1) is cams
    with pytest.raises(ValueError, match="factor"):
        cams.downscaled(0)


def test_at_poses_places_one_views_camera_elsewhere():
    cams = _cams(PinholeCamera, 3, torch.float64)
    T = cams.cam_from_world.detach()[[2, 0]]
    moved = cams.at_poses(T, view=1, learn_pose=True, pose_frame="world")
    assert type(moved) is PinholeCamera and len(moved) == 2 and moved.learn_pose
    assert moved.pose_frame == "world"
    torch.testing.assert_close(moved.K, cams.K[1].detach().expand(2, 3, 3))
    torch.testing.assert_close(moved.distortion, cams.distortion[1].detach().expand(2, 5))
    torch.testing.assert_close(moved.cam_from_world, T)
    with pytest.raises(IndexError):
        cams.at_poses(T, view=3)
