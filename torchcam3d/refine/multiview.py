"""The 3D BARF experiment: perturbed Blender cameras, joint refinement, aligned evaluation.

Protocol (BARF, ``options/barf_blender.yaml`` and ``model/barf.py``): every tenth view is held
out; the training cameras are perturbed with ``P = P_gt @ exp(xi)``, ``xi ~ N(0, 0.15^2 I)``;
the scene and the pose corrections are optimised jointly with coarse-to-fine scheduling;
evaluation aligns the estimated camera centres to the true ones by Sim(3) and reports the mean
rotation error (degrees) and translation error (x100), then maps each held-out true camera into
the learned frame, refines it photometrically (100 Adam steps, scene frozen) and reports PSNR
and SSIM of its rendering.
"""

from __future__ import annotations

import dataclasses

import torch

from ..cameras.base import CameraBase
from ..scene.fields import GridField, NDCField, NeuralField
from ._runtime import frozen
from .data import MultiViewData, load_multiview, with_distortion
from .joint import (
    JointOptimizer,
    OptimConfig,
    refinement_cameras,
)
from .metrics import (
    apply_sim3_to_cameras,
    pose_error_summary,
    pose_errors,
    psnr,
    ssim,
)
from .perturb import perturb_rotation_translation, perturb_se3
from .schema import EvalConfig, FieldConfig, ProtocolConfig, RefineConfig

__all__ = ["RefineConfig", "BASELINES", "setup", "evaluate", "history_entry", "build_field",
           "perturb", "split_views", "run_device", "heldout_cameras", "render_images",
           "test_time_optimize"]


BASELINES: dict[str, dict] = {
    "no_refine": {"learn_poses": False, "learn_focal": False},
    "no_c2f": {"coarse_to_fine": None},
}
"""Baselines on the same perturbation draws: field overrides of the main config.

``no_refine`` keeps the initial cameras as they are, the initial focal length included (a
learned-focal run's ``no_refine`` row shows the focal's initial error)."""


def build_field(scene: FieldConfig, cameras: CameraBase | None = None) -> torch.nn.Module:
    """The scene representation named by ``scene.field``; for a forward-facing scene wrapped
    in the NDC of a camera with the intrinsics of ``cameras[0]`` at the world origin."""
    if scene.field == "grid":
        field = GridField(scene.grid_resolutions, scene.grid_features, scene.grid_bounds,
                          scene.coarse_to_fine, scene.grid_hidden, scene.view_freqs,
                          occupancy_threshold=scene.occupancy_threshold)
    else:
        field = NeuralField(scene.xyz_freqs, scene.view_freqs, scene.mlp_width, scene.mlp_depth,
                            4, scene.coarse_to_fine)
    if not scene.forward_facing:
        return field
    if cameras is None:
        raise ValueError("a forward-facing field needs the cameras (its NDC intrinsics)")
    return NDCField(field, float(cameras.fx[0]), float(cameras.fy[0]), cameras.width,
                    cameras.height, scene.near)


def _optim_config(cfg: RefineConfig) -> OptimConfig:
    """The optimiser's settings, gathered from the train, scene and data sections."""
    names = {f.name for f in dataclasses.fields(OptimConfig)}
    values = {}
    for section in (cfg.train, cfg.scene, cfg.data):
        values.update({f.name: getattr(section, f.name) for f in dataclasses.fields(section)
                       if f.name in names})
    values["focal_dolly"] = cfg.train.focal_dolly and cfg.protocol.learn_focal
    values["spacing"] = "disparity" if cfg.scene.forward_facing else "linear"
    return OptimConfig(**values)


def split_views(n: int, holdout_every: int, holdout_last: float = 0.0
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices of training and held-out views: every ``holdout_every``-th, or with
    ``holdout_last > 0`` the last ``int(n * holdout_last)`` views (BARF's LLFF split)."""
    from .config import ConfigError

    idx = torch.arange(n)
    if holdout_last > 0:
        test = idx >= n - int(n * holdout_last)
    elif holdout_every > 0:
        test = idx % holdout_every == 0
    else:
        test = torch.zeros(n, dtype=torch.bool)
    if int((~test).sum()) < 3:
        raise ConfigError(f"the split holds out {int(test.sum())} of the {n} views and leaves "
                          f"{int((~test).sum())} to train on; a refinement needs at least 3 "
                          "(check holdout_every / holdout_last)")
    return idx[~test], idx[test]


def rescaled(data: MultiViewData, rescale: str) -> MultiViewData:
    """The data in the world ``DataConfig.rescale`` names: as read (``none``), or
    (``near_bound``, BARF's LLFF normalisation) centred on the mean camera (its pose becomes
    the identity, so a forward-facing scene looks along +z from the origin) and scaled so that
    0.75 times the smallest near bound is 1."""
    if rescale == "none":
        return data
    if data.bounds is None:
        raise ValueError("rescale: near_bound needs a scene with depth bounds (LLFF, COLMAP)")
    T = data.cameras.cam_from_world.detach().to(torch.float64)
    R, t = T[:, :3, :3], T[:, :3, 3]
    centres = -(R.transpose(1, 2) @ t.unsqueeze(-1)).squeeze(-1)
    U, _, Vh = torch.linalg.svd(R.sum(0))  # chordal mean of the cam_from_world rotations
    mean_R = U @ torch.diag(torch.tensor([1.0, 1.0, float(torch.det(U @ Vh))],
                                         dtype=U.dtype)) @ Vh
    A, b = mean_R, -(mean_R @ centres.mean(0))  # X_c = A X + b: the mean camera's frame
    s = 1.0 / (0.75 * float(data.bounds[:, 0].min()))
    new = T.clone()
    new[:, :3, :3] = R @ A.T
    new[:, :3, 3] = s * (t - (R @ A.T @ b.unsqueeze(-1)).squeeze(-1))
    cams = data.cameras
    dist = None if cams.distortion is None else cams.distortion.detach()
    dtype = cams.K.dtype
    return dataclasses.replace(data, cameras=cams._like(cams.K.detach(), new.to(dtype), dist),
                               bounds=data.bounds * s, world_from_file=(s, A, b))


def perturb(protocol: ProtocolConfig, cam_from_world: torch.Tensor) -> torch.Tensor:
    """Initial training cameras for ``protocol.seed``: the true ones perturbed, or all at
    the identity (``protocol.init_poses == "identity"``)."""
    if protocol.init_poses == "identity":
        return torch.eye(4, dtype=cam_from_world.dtype).expand_as(cam_from_world).clone()
    g = torch.Generator().manual_seed(protocol.seed)
    if protocol.noise == "se3":
        return perturb_se3(cam_from_world, protocol.noise_std, g)
    return perturb_rotation_translation(cam_from_world, protocol.noise_rotation_deg,
                                        protocol.noise_translation, g)


def heldout_cameras(trainer, cam_from_world: torch.Tensor) -> CameraBase:
    """Held-out cameras ``(V, 4, 4)`` with the training cameras' current intrinsics (of any
    trainer with ``cameras``), their pose residual learnable in the camera frame (test-time
    pose optimisation)."""
    return trainer.cameras.at_poses(cam_from_world, learn_pose=True, pose_frame="camera")


def render_images(opt: JointOptimizer, cameras: CameraBase, chunk: int) -> torch.Tensor:
    """Render full images ``(V, 3, H, W)`` of ``cameras`` (no gradients)."""
    h, w = cameras.height, cameras.width
    pix = cameras.pixel_centers().reshape(-1, 2)
    out = []
    with torch.no_grad():
        for i in range(len(cameras)):
            colors = []
            for s in range(0, h * w, chunk):
                p = pix[s:s + chunk]
                index = torch.full((p.shape[0],), i, dtype=torch.long, device=p.device)
                o, d = cameras.rays(p, index=index)
                colors.append(opt.render(o, d, stratified=False).color)
            out.append(torch.cat(colors).reshape(h, w, 3).permute(2, 0, 1))
    return torch.stack(out)


def test_time_optimize(opt: JointOptimizer, cameras: CameraBase, images: torch.Tensor,
                       cfg: EvalConfig, generator: torch.Generator) -> CameraBase:
    """Photometric refinement of held-out cameras (:func:`heldout_cameras`), scene frozen.

    Steps the cameras' pose residuals in place and returns them."""
    adam = torch.optim.Adam([cameras.delta], lr=cfg.test_lr)
    colors = images.permute(0, 2, 3, 1)
    v, h, w, _ = colors.shape
    dtype, device = cameras.dtype, generator.device
    draw = dict(generator=generator, device=device)
    with frozen(opt.field.parameters()):
        for _ in range(cfg.test_iterations):
            view = torch.randint(0, v, (cfg.test_rays,), **draw)
            row = torch.randint(0, h, (cfg.test_rays,), **draw)
            col = torch.randint(0, w, (cfg.test_rays,), **draw)
            pix = torch.stack((col, row), -1).to(dtype) + 0.5
            o, d = cameras.rays(pix, index=view)
            loss = (opt.render(o, d, stratified=True).color - colors[view, row, col]).square()
            adam.zero_grad()
            loss.mean().backward()
            adam.step()
    return cameras


test_time_optimize.__test__ = False  # a library function, not a pytest test


def evaluate(opt: JointOptimizer, true_train: torch.Tensor, true_test: torch.Tensor,
             test_images: torch.Tensor, cfg: RefineConfig) -> tuple[dict, torch.Tensor | None]:
    """Aligned pose errors of the training cameras and held-out novel-view metrics, and the
    held-out renders (``None`` without held-out views, or while the alignment is undefined:
    every training camera at the identity, as in the no-refinement baseline of an
    identity-initialised run; the errors are then NaN)."""
    est = opt.cam_from_world().detach()
    errs = pose_errors(est, true_train, undefined="nan")
    result = {**pose_error_summary(errs, true_train), "focal": float(opt.focal().detach())}
    if true_test.shape[0] > 0 and not bool(errs["rotation_deg"].isnan().any()):
        cams = heldout_cameras(opt, apply_sim3_to_cameras(true_test, errs["sim"].inverse()))
        g = torch.Generator(cams.device).manual_seed(cfg.protocol.seed + 1)
        if cfg.evaluation.test_iterations > 0:
            test_time_optimize(opt, cams, test_images, cfg.evaluation, g)
        renders = render_images(opt, cams, cfg.evaluation.eval_chunk).clamp(0, 1)
        result["psnr_heldout"] = float(torch.stack(
            [psnr(r, t) for r, t in zip(renders, test_images, strict=True)]).mean())
        result["ssim_heldout"] = float(ssim(renders, test_images))
        return result, renders
    return result, None


def history_entry(opt: JointOptimizer, true_train: torch.Tensor, loss: float) -> dict:
    """One point of the error curve (the focal too, when it is learned)."""
    errs = pose_errors(opt.cam_from_world().detach(), true_train, undefined="nan")
    entry = {"iteration": opt.iteration, "loss": loss,
             "rotation_error_deg": float(errs["rotation_deg"].mean()),
             "translation_error_x100": float(100 * errs["translation"].mean())}
    if opt.cameras.dlog_focal.requires_grad:  # learned focal: its trajectory (pixels)
        entry["focal"] = float(opt.focal().detach())
    return entry


def run_device(cfg: RefineConfig) -> torch.device:
    """The device of a run: ``cfg.data.device``, with ``cuda`` under ``torchrun`` meaning
    ``cuda:LOCAL_RANK``.

    Raises:
        ConfigError: an unknown device, or CUDA asked for where none is available.
    """
    import os

    from .config import ConfigError

    try:
        device = torch.device(cfg.data.device)
    except (RuntimeError, ValueError):
        raise ConfigError(f"config key 'data.device': expected cpu, cuda or cuda:N, got "
                          f"{cfg.data.device!r}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"config key 'data.device': {cfg.data.device!r} asked for, but torch "
                              "finds no CUDA device")
        if device.index is None and "LOCAL_RANK" in os.environ:
            device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"config key 'data.device': {device} does not exist "
                              f"({torch.cuda.device_count()} CUDA devices)")
    elif device.type != "cpu":
        raise ConfigError(f"config key 'data.device': expected cpu, cuda or cuda:N, got "
                          f"{cfg.data.device!r}")
    return device


def setup(cfg: RefineConfig):
    """Data, trainer, true training / held-out cameras and held-out images of a run."""
    dtype, device, prot = getattr(torch, cfg.data.dtype), run_device(cfg), cfg.protocol
    data = load_multiview(cfg.data.data, cfg.data.split, factor=cfg.data.factor,
                          background=cfg.data.background, dtype=dtype)
    if cfg.data.distortion is not None:
        from .config import ConfigError

        try:
            data = with_distortion(data, cfg.data.distortion)
        except ValueError as err:
            raise ConfigError(f"config key 'data.distortion': {err}") from None
    data = rescaled(data, cfg.data.rescale)
    train_idx, test_idx = split_views(len(data.names), cfg.data.holdout_every,
                                      cfg.data.holdout_last)
    true_train = data.cam_from_world[train_idx]
    init = perturb(prot, true_train)  # on the host: the same draw on every device
    with torch.random.fork_rng(devices=[]):  # the field's initialisation, global RNG kept
        torch.manual_seed(prot.seed)
        # on the host: the same on every device
        field = build_field(cfg.scene, data.cameras).to(dtype)
    field = field.to(device)
    cameras = refinement_cameras(data.cameras[train_idx], init,
                                 focal_scale=1 + prot.focal_init_error,
                                 learn_pose=prot.learn_poses, learn_focal=prot.learn_focal,
                                 pose_frame=prot.pose_frame,
                                 pose_pivot=prot.pose_pivot).to(device)
    generator = torch.Generator(device).manual_seed(prot.seed)
    images = data.images.to(device)
    opt = JointOptimizer(field, cameras, images[train_idx.to(device)], _optim_config(cfg),
                         generator)
    return (data, opt, true_train.to(device), data.cam_from_world[test_idx].to(device),
            images[test_idx.to(device)])
