"""``fused_adam``: the fused scene optimiser takes the same steps as the default one."""

import dataclasses

import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.refine.joint import JointOptimizer, OptimConfig, refinement_cameras
from torchcam3d.scene.fields import GridField


def _run(fused: bool) -> tuple[list[torch.Tensor], JointOptimizer]:
    torch.manual_seed(0)
    field = GridField(resolutions=[4, 8], features=2, hidden=8, coarse_to_fine=None).double()
    cams = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    cams[:, 2, 3] = 3.0
    K = torch.tensor([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]], dtype=torch.float64)
    cameras = refinement_cameras(PinholeCamera(K=K, cam_from_world=cams, height=8, width=8),
                                 cams)
    images = torch.rand(2, 3, 8, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    cfg = OptimConfig(iterations=5, rays_per_batch=32, num_samples=8, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-2, 1e-3),
                      lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-3), occupancy_warmup=10**6)
    cfg = dataclasses.replace(cfg, fused_adam=fused)
    opt = JointOptimizer(field, cameras, images, cfg, torch.Generator().manual_seed(2))
    for _ in range(5):
        opt.step()
    return [p.detach().clone() for p in field.parameters()], opt


def test_fused_adam_matches_default_steps():
    plain, opt_plain = _run(False)
    fused, opt_fused = _run(True)
    assert opt_fused.scene_optimizer.defaults["fused"] is True
    assert not opt_plain.scene_optimizer.defaults["fused"]
    moved = [(a - b).abs().max() for a, b in zip(plain, _run(False)[0], strict=True)]
    assert max(moved) == 0  # the default path is deterministic
    for a, b in zip(plain, fused, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
