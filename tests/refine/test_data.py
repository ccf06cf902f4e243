import pytest
import torch

from torchcam3d.cameras import PinholeCamera, compose_pose_delta
from torchcam3d.lie import se3_exp
from torchcam3d.refine.data import load_blender, resolve_data_path
from torchcam3d.refine.joint import JointOptimizer, OptimConfig, refinement_cameras


def _cameras(cam_from_world, focal, height, width):
    """Pinhole cameras of one focal, principal point at the image centre (BARF's intrinsics)."""
    K = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]],
                     dtype=cam_from_world.dtype)
    return PinholeCamera(K=K, cam_from_world=cam_from_world, height=height, width=width)


def test_bundled_lego_loads_with_opencv_cameras_looking_at_the_scene():
    data = load_blender("lego_100")
    assert data.images.shape == (100, 3, 100, 100) and data.height == data.width == 100
    assert isinstance(data.cameras, PinholeCamera) and len(data.cameras) == 100
    torch.testing.assert_close(data.cameras.principal_point, torch.full((100, 2), 50.0))
    assert 0 <= float(data.images.min()) and float(data.images.max()) <= 1
    assert data.focal == pytest.approx(50 / torch.tan(torch.tensor(0.6911112070083618 / 2)).item())
    R, t = data.cam_from_world[:, :3, :3], data.cam_from_world[:, :3, 3]
    centers = -(R.transpose(1, 2) @ t[..., None])[..., 0]
    # The lego cameras sit on a sphere of radius ~4 and their +z (OpenCV forward) axis looks
    # at the origin.
    torch.testing.assert_close(centers.norm(dim=-1), torch.full((100,), 4.0311), atol=1e-3,
                               rtol=0)
    forward = R[:, 2, :]
    assert torch.all((forward * -centers / centers.norm(dim=-1, keepdim=True)).sum(-1) > 0.99)
    # The background (corner pixel) is composited to white.
    torch.testing.assert_close(data.images[:, :, 0, 0], torch.ones(100, 3))


def test_missing_scene_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no scene .no_such_scene."):
        resolve_data_path("no_such_scene")
    with pytest.raises(FileNotFoundError, match="transforms_val.json"):
        load_blender("lego_100", split="val")


def test_indexed_camera_rays_pass_through_the_projected_point(dtype):
    g = torch.Generator().manual_seed(0)
    T = se3_exp(torch.randn(3, 6, dtype=torch.float64, generator=g) * 0.3).to(dtype)
    cams = _cameras(T, 120.0, 80, 100)
    point = torch.tensor([0.2, -0.1, 3.0], dtype=dtype)
    x_cam = T[:, :3, :3] @ point + T[:, :3, 3]  # (3, 3): the point in each camera
    pix = (cams.K @ x_cam.unsqueeze(-1)).squeeze(-1)
    pix = pix[:, :2] / pix[:, 2:]  # (3, 2): its image in each camera
    index = torch.tensor([2, 0, 1, 2])  # each ray: the point's pixel in camera index[p]
    origin, direction = cams.rays(pix[index], index=index)
    assert origin.shape == direction.shape == (4, 3) and origin.dtype == dtype
    torch.testing.assert_close(direction.norm(dim=-1), torch.ones(4, dtype=dtype))
    s = ((point - origin) * direction).sum(-1, keepdim=True)
    torch.testing.assert_close(origin + s * direction, point.expand(4, 3), atol=1e-4, rtol=0)
    # the ray through the pixel of another camera misses the point
    o, d = cams.rays(pix[[0]], index=torch.tensor([1]))
    s = ((point - o) * d).sum(-1, keepdim=True)
    assert float((o + s * d - point).norm()) > 1e-2


def test_foreground_weighted_ray_sampling_prefers_the_object():
    images = torch.ones(2, 3, 20, 20)
    images[:, :, 8:12, 8:12] = 0.2  # a small dark object on white
    cfg = OptimConfig(iterations=1, rays_per_batch=4000, num_samples=4, importance_samples=0,
                      near=1.0, far=2.0, background=1.0, lr_scene=(1e-3, 1e-3),
                      lr_grid=(1e-3, 1e-3), lr_pose=(1e-3, 1e-3), background_ray_weight=0.05)
    eye = torch.eye(4).expand(2, 4, 4)
    cams = refinement_cameras(_cameras(eye, 10.0, 20, 20), eye)
    opt = JointOptimizer(torch.nn.Linear(1, 1), cams, images, cfg, torch.Generator())
    _, pixels, colors = opt.sample_batch()
    near_object = ((pixels - 10).abs() < 4.5).all(-1).float().mean()
    assert near_object > 0.5  # 64 of 400 pixels (16%) lie in the dilated object box
    with pytest.raises(ValueError, match="background_ray_weight"):
        JointOptimizer(torch.nn.Linear(1, 1), cams, images,
                       OptimConfig(**{**cfg.__dict__, "background_ray_weight": 0.0}),
                       torch.Generator())


def test_focal_residual_receives_gradients():
    eye = torch.eye(4).expand(3, 4, 4)
    cams = refinement_cameras(_cameras(eye, 50.0, 40, 40), eye, learn_focal=True)
    assert cams.dlog_focal.shape == (1, 1) and cams.dlog_focal.requires_grad
    (cams.fx[0] * 2).backward()
    assert cams.dlog_focal.grad is not None and float(cams.dlog_focal.grad) == pytest.approx(100)
    # one residual for every view's fx and fy (one physical camera)
    cams.dlog_focal.grad = None
    cams.focal.sum().backward()
    assert float(cams.dlog_focal.grad) == pytest.approx(6 * 50)
    fixed = refinement_cameras(_cameras(eye, 50.0, 40, 40), eye)
    assert not fixed.dlog_focal.requires_grad and fixed.delta.requires_grad
    for make in (lambda: refinement_cameras(_cameras(eye, 50.0, 40, 40), eye, pose_frame="body"),
                 lambda: PinholeCamera(K=torch.eye(3), cam_from_world=eye, height=4, width=4,
                                       pose_frame="body"),
                 lambda: compose_pose_delta(eye, torch.zeros(3, 6), "body")):
        with pytest.raises(ValueError, match="frame"):
            make()


def test_ray_pixels_are_the_centres_of_the_pixels_of_their_target_colour():
    g = torch.Generator().manual_seed(0)
    images = torch.rand(3, 3, 7, 9, generator=g)
    cfg = OptimConfig(iterations=1, rays_per_batch=5000, num_samples=4, importance_samples=0,
                      near=1.0, far=2.0, background=1.0, lr_scene=(1e-3, 1e-3),
                      lr_grid=(1e-3, 1e-3), lr_pose=(1e-3, 1e-3))
    eye = torch.eye(4).expand(3, 4, 4)
    cams = refinement_cameras(_cameras(eye, 10.0, 7, 9), eye)
    opt = JointOptimizer(torch.nn.Linear(1, 1), cams, images, cfg, torch.Generator())
    view, pixels, colors = opt.sample_batch()
    col, row = pixels.floor().long().unbind(-1)
    torch.testing.assert_close(colors, images[view, :, row, col], rtol=0, atol=0)
    offset = pixels - pixels.floor()
    torch.testing.assert_close(offset, torch.full_like(offset, 0.5), rtol=0, atol=0)
