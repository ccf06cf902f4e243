"""Camera pose and focal length recovered by Adam through the soft silhouette of the bunny.

The classic PyTorch3D camera-position tutorial, but for the full se(3) pose delta of the camera
module (``learn_pose=True``) and for its intrinsics. The bunny is decimated by vertex
clustering (1,699 faces) so that 300 steps run in tens of seconds on a shared CPU; sigma
follows a coarse-to-fine schedule (squared pixels).
"""

from __future__ import annotations

import math

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import so3_exp, so3_log
from torchcam3d.render import rasterize_mesh, soft_silhouette

from ._scenes import bunny, bunny_camera, decimate


@pytest.fixture(autouse=True)
def _one_thread():
    # hundreds of small steps: thread synchronisation dominates on a shared 2-core machine
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _perturbed_pose(T_true, degrees, fraction, seed=0):
    """Orbit the camera by ``degrees`` about the bunny (world origin), move its centre by
    ``fraction`` of the distance."""
    g = torch.Generator().manual_seed(seed)
    dt = T_true.dtype
    axis = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=dt), dim=0)
    shift = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=dt), dim=0)
    orbit = torch.eye(4, dtype=dt)
    orbit[:3, :3] = so3_exp(axis * math.radians(degrees))
    T0 = T_true @ orbit
    R0 = T0[:3, :3]
    dist = float(torch.linalg.inv(T_true)[:3, 3].norm())
    centre = -R0.T @ T0[:3, 3] + fraction * dist * shift
    T0[:3, 3] = -R0 @ centre
    return T0, dist


def _pose_errors(T, T_true, dist):
    angle = math.degrees(float(so3_log(T[:3, :3] @ T_true[:3, :3].T).norm()))
    c, c_true = torch.linalg.inv(T)[:3, 3], torch.linalg.inv(T_true)[:3, 3]
    return angle, 100.0 * float((c - c_true).norm()) / dist


def _fit(cam, true, verts, faces, *, steps, lr, decay, sigmas):
    targets = {}
    if isinstance(lr, dict):  # learning rate per parameter name
        groups = [{"params": [p], "lr": lr[n]} for n, p in cam.named_parameters()
                  if p.requires_grad]
        opt = torch.optim.Adam(groups)
    else:
        opt = torch.optim.Adam([p for p in cam.parameters() if p.requires_grad], lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=decay ** (1 / steps))
    for it in range(steps):
        sigma = sigmas[min(len(sigmas) - 1, it * len(sigmas) // steps)]
        if sigma not in targets:
            with torch.no_grad():
                fr = rasterize_mesh(true, verts, faces, blur_sigma=sigma, faces_per_pixel=4,
                                    order="distance")
                targets[sigma] = soft_silhouette(fr, sigma=sigma)
        fr = rasterize_mesh(cam, verts, faces, blur_sigma=sigma, faces_per_pixel=4, order="distance")
        loss = ((soft_silhouette(fr, sigma=sigma) - targets[sigma]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()


def _pose_run(size, cell, degrees, fraction, steps, focal_error=0.0):
    # the blur schedule is fixed in NDC units (2.0 ... 0.5 px^2 at 64x64), so it scales with
    # the squared image size
    verts, faces = decimate(*bunny(torch.float32), cell)
    true = bunny_camera(size, torch.float32)
    T_true = true.cam_from_world.detach()[0]
    T0, dist = _perturbed_pose(T_true, degrees, fraction)
    K0 = true.K.detach().clone()
    K0[:, :2, :2] *= 1 + focal_error
    joint = focal_error != 0
    cam = PinholeCamera(K=K0, cam_from_world=T0, height=size, width=size, learn_pose=True,
                        learn_intrinsics=joint, shared_focal=joint)
    assert _pose_errors(T0, T_true, dist)[0] == pytest.approx(degrees, rel=1e-4)
    lr = dict(delta=0.05, dlog_focal=0.01, dprincipal=0.1) if joint else 0.05
    scale = (size / 64) ** 2
    _fit(cam, true, verts, faces, steps=steps, lr=lr, decay=0.2,
         sigmas=tuple(s * scale for s in (2.0, 1.26, 0.79, 0.5)))
    focal = 100.0 * float((cam.fx.detach() / true.fx.detach() - 1).abs()[0])
    return (*_pose_errors(cam.cam_from_world.detach()[0], T_true, dist), focal)


@pytest.mark.slow
def test_pose_from_silhouette_10_degrees_10_percent():
    angle, shift, _ = _pose_run(64, 0.06, 10.0, 0.10, 300)
    assert angle < 0.5 and shift < 0.5


@pytest.mark.slow
def test_pose_and_focal_jointly_from_silhouette():
    # the same start with a 5 % focal error and the intrinsics learnable (shared focal +
    # principal point). Focal length and distance trade off through the perspective only: the
    # image scale fixes f / d, and f and d separately follow from how the silhouette's shape
    # changes with the viewing distance, a sub-pixel effect. At 64x64 the run ended on that
    # ridge (0.097 deg, 0.508 % of the distance, 0.513 % focal after 300 steps; lower or
    # higher focal learning rates, Adam's beta2 at 0.99 or 0.95 and other decays were all
    # worse); at 96x96, with the same blur in NDC units, the silhouette resolves it: measured
    # 0.098 deg, 0.152 % and 0.177 % (issue 3 asks for < 0.5 deg, 0.5 % and 0.5 %).
    angle, shift, focal = _pose_run(96, 0.06, 10.0, 0.10, 300, focal_error=0.05)
    assert angle < 0.5 and shift < 0.5 and focal < 0.5, (angle, shift, focal)


def test_pose_from_silhouette_small():
    # default-suite version: coarser mesh, smaller image and perturbation, fewer steps
    angle, shift, _ = _pose_run(64, 0.08, 5.0, 0.05, 150)
    assert angle < 1.0 and shift < 1.5, (angle, shift)


def test_focal_from_silhouette():
    verts, faces = decimate(*bunny(torch.float32), 0.06)
    true = bunny_camera(64, torch.float32)
    K0 = true.K.detach().clone()
    K0[:, 0, 0] *= 1.05
    K0[:, 1, 1] *= 1.05
    cam = PinholeCamera(K=K0, cam_from_world=true.cam_from_world.detach(), height=64, width=64,
                        learn_intrinsics=True)
    _fit(cam, true, verts, faces, steps=100, lr=0.01, decay=0.1, sigmas=(1.0, 0.5))
    rel = (cam.fx.detach() / true.fx.detach() - 1).abs()
    assert float(rel) < 0.005
    assert float((cam.fy.detach() / true.fy.detach() - 1).abs()) < 0.005
