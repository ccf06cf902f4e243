"""The splatting variant of the 3D BARF experiment: a Gaussian cloud refined with the poses.

Same protocol as :mod:`torchcam3d.refine.multiview` (held-out views, BARF's se(3)
perturbation, Sim(3)-aligned pose errors, held-out PSNR after test-time pose optimisation), but
the scene is a :class:`~torchcam3d.scene.gaussians.GaussianCloud` rendered by EWA splatting
(:func:`~torchcam3d.render.render_points`) and every iteration renders whole images of a few
training views. Coarse-to-fine runs over an image pyramid: early iterations render and compare
at ``1/f`` of the resolution (targets area-averaged, the splats' screen-space dilation widened
to match), optionally with an extra Gaussian blur of both images that fades out, so the
photometric loss is smooth over the large initial pose errors; later levels sharpen it.

The cloud is initialised without the true geometry: by a visual hull voted from the
foreground masks with the *perturbed* cameras (the inputs only), or uniformly in a box.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..cameras.base import CameraBase
from ..scene.gaussians import GaussianCloud, carve_visual_hull, foreground_masks
from ._runtime import frozen
from .config import replace_config
from .data import load_blender
from .joint import (
    _ramped_decay,
    check_finite_loss,
    lr_gamma,
    refinement_cameras,
)
from .metrics import (
    apply_sim3_to_cameras,
    pose_error_summary,
    pose_errors,
    psnr,
    ssim,
)
from .multiview import heldout_cameras, perturb, split_views
from .schema import SplatConfig

__all__ = ["SplatConfig", "SplatTrainer", "BASELINES", "baseline_configs", "render_cloud",
           "setup", "evaluate", "history_entry", "optimize_heldout_poses"]


BASELINES: dict[str, dict] = {
    "no_refine": {"learn_poses": False},
}
"""Baselines on the same perturbation draws: field overrides of the main config (see also
:func:`baseline_configs`, which adds the one without coarse-to-fine)."""


def baseline_configs(cfg: SplatConfig) -> dict[str, SplatConfig]:
    """The baselines of ``cfg`` on the same draw: no refinement, and no coarse-to-fine.

    Without coarse-to-fine every iteration renders at full resolution (``views_per_step`` of
    the finest level) the final number of Gaussians from the start, without the extra blur.
    """
    out = {name: replace_config(cfg, **change) for name, change in BASELINES.items()}
    out["no_c2f"] = replace_config(
        cfg, pyramid=(1,), pyramid_progress=(), views_per_step=cfg.train.views_per_step[-1:],
        blur_sigma=0.0, split_progress=(),
        num_gaussians=cfg.scene.num_gaussians * 2 ** len(cfg.scene.split_progress))
    return out


def render_cloud(cloud: GaussianCloud, cameras: CameraBase, factor: int = 1,
                 background: float = 1.0):
    """Render ``cloud`` into ``cameras`` at ``1/factor`` of their image size.

    The intrinsics are scaled by ``1/factor`` (the image is ``height // factor`` by
    ``width // factor``) and the splats' screen-space dilation grows to ``0.3 + (factor^2 - 1)
    / 12`` px^2 at the coarse size, the variance of the box filter that averages ``factor^2``
    pixels into one.

    Returns:
        ``(V, 3, height // factor, width // factor)`` images.

    Examples:
        >>> cloud = GaussianCloud(torch.zeros(1, 3), 0.1, torch.full((1, 3), 0.2), 0.9)
        >>> T = torch.eye(4).unsqueeze(0); T[0, 2, 3] = 3.0  # camera 3 units before the origin
        >>> from torchcam3d.cameras import PinholeCamera
        >>> K = torch.tensor([[40.0, 0, 8], [0, 40, 8], [0, 0, 1]])
        >>> cams = PinholeCamera(K=K, cam_from_world=T, height=16, width=16)
        >>> render_cloud(cloud, cams, factor=2).shape
        torch.Size([1, 3, 8, 8])
    """
    cams = cameras.downscaled(factor)
    dilation = 0.3 + (factor * factor - 1) / 12.0
    return cloud(cams, background=background, dilation=dilation).image


def _blur(images: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma < 0.3:
        return images
    import kornia

    k = 2 * math.ceil(3 * sigma) + 1
    return kornia.filters.gaussian_blur2d(images, (k, k), (sigma, sigma), border_type="replicate")


def _init_cloud(cfg: SplatConfig, images: torch.Tensor, cameras: CameraBase,
                generator: torch.Generator) -> GaussianCloud:
    dtype = images.dtype
    if cfg.scene.init == "random":
        sc = cfg.scene
        return GaussianCloud.random(sc.num_gaussians, sc.bounds, scale=sc.init_scale,
                                    opacity=sc.init_opacity, generator=generator, dtype=dtype)
    cams = cameras.detach()
    masks = foreground_masks(images, cfg.data.background)
    points, colors = carve_visual_hull(cams, masks, images, bounds=cfg.scene.bounds,
                                       resolution=cfg.scene.hull_resolution,
                                       min_fraction=cfg.scene.hull_fraction)
    pick = torch.randint(0, points.shape[0], (cfg.scene.num_gaussians,), generator=generator)
    voxel = (cfg.scene.bounds[1] - cfg.scene.bounds[0]) / cfg.scene.hull_resolution
    return GaussianCloud.from_points(points[pick], colors[pick], scale=cfg.scene.init_scale,
                                     opacity=cfg.scene.init_opacity, jitter=voxel / 2,
                                     generator=generator)


class SplatTrainer:
    """Joint optimisation of a Gaussian cloud and the training cameras on whole images.

    Every step renders ``views_per_step`` training views (cycling through random
    permutations so every view is seen equally often) at the current pyramid level, compares
    them with the area-downsampled targets by MSE, and steps two Adam optimisers (Gaussians,
    poses) whose learning rates decay exponentially. All randomness comes from ``generator``,
    checkpointed with the rest of the state.

    Args:
        cloud: the scene.
        cameras: the training views' camera module
            (:func:`~torchcam3d.refine.joint.refinement_cameras`).
        images: ``(N, 3, H, W)`` training images.
        cfg: the experiment config.
        generator: random source (view order).
    """

    def __init__(self, cloud: GaussianCloud, cameras: CameraBase, images: torch.Tensor,
                 cfg: SplatConfig, generator: torch.Generator):
        self.cloud, self.cameras, self.cfg, self.generator = cloud, cameras, cfg, generator
        self.images = images
        self.height, self.width = images.shape[-2:]
        self.targets = [images if f == 1 else F.avg_pool2d(images, f) for f in cfg.train.pyramid]
        self.iteration = 0
        self._queue = torch.empty(0, dtype=torch.long)
        self._splits_done = 0
        t = cfg.train
        self._spec = [("means", t.lr_means), ("log_scales", t.lr_scales),
                      ("quaternions", t.lr_quaternions), ("opacity_logits", t.lr_opacity),
                      ("color_logits", t.lr_colors)]
        self.gammas = [lr_gamma(*lr, cfg.train.iterations) for _, lr in self._spec]
        self._scene_optimizer()
        pose_params = [p for p in cameras.parameters() if p.requires_grad]
        self.pose_optimizer = torch.optim.Adam(pose_params or [cameras.delta],
                                               lr=self._pose_lr())
        self.learn_any_pose = bool(pose_params)

    reregistrations: tuple[dict, ...] = ()
    """Re-registrations of outlying cameras (the splatting trainer makes none)."""

    def cam_from_world(self) -> torch.Tensor:
        """``(N, 4, 4)`` current training cameras."""
        return self.cameras.cam_from_world

    def focal(self) -> torch.Tensor:
        """Focal length ``fx`` of the first view in pixels (0-dim; not learned here)."""
        return self.cameras.fx[0]

    def _pose_lr(self) -> float:
        """Pose learning rate of the current iteration: decay times a ramp from 0 (warm-up)."""
        t = self.cfg.train
        return _ramped_decay(t.lr_pose, t.pose_warmup, t.iterations, self.iteration, ramp_from=0)

    def _scene_optimizer(self) -> None:
        """(Re)build the Gaussians' Adam at the scheduled learning rates of this iteration."""
        self.scene_optimizer = torch.optim.Adam(
            [{"params": [getattr(self.cloud, n)], "lr": lr[0] * g ** self.iteration, "name": n}
             for (n, lr), g in zip(self._spec, self.gammas, strict=True)])

    def _splits_due(self) -> int:
        """Number of splits scheduled up to the current iteration."""
        return sum(self.iteration >= round(p * self.cfg.train.iterations)
                   for p in self.cfg.scene.split_progress)

    def level(self) -> int:
        """Index of the current pyramid level."""
        progress = self.iteration / self.cfg.train.iterations
        return sum(progress >= p for p in self.cfg.train.pyramid_progress)

    def blur_sigma(self) -> float:
        """Extra blur at the current iteration, full-resolution pixels."""
        t = self.cfg.train
        if t.blur_sigma <= 0 or t.blur_end <= 0:
            return 0.0
        return t.blur_sigma * max(0.0, 1.0 - self.iteration / t.iterations / t.blur_end)

    def _views(self, k: int) -> torch.Tensor:
        n = self.images.shape[0]
        k = min(k, n)
        if self._queue.numel() < k:
            self._queue = torch.cat((self._queue, torch.randperm(n, generator=self.generator)))
        views, self._queue = self._queue[:k], self._queue[k:]
        return views

    def step(self, check_finite: bool = True) -> torch.Tensor:
        """One iteration; returns the MSE at the current level (0-dim, detached).

        ``check_finite`` raises :class:`~torchcam3d.refine.joint.NonFiniteLossError` before
        stepping on a NaN/inf loss (a host read; see
        :func:`~torchcam3d.refine.joint.run_training`)."""
        c, lvl = self.cfg, self.level()
        if self._splits_done < self._splits_due():
            self.cloud = self.cloud.split(self.generator)
            self._splits_done += 1
            self._scene_optimizer()
        f = c.train.pyramid[lvl]
        views = self._views(c.train.views_per_step[lvl])
        image = render_cloud(self.cloud, self.cameras[views], f, c.data.background)
        target = self.targets[lvl][views]
        sigma = self.blur_sigma() / f
        loss = (_blur(image, sigma) - _blur(target, sigma)).square().mean()
        if check_finite:
            check_finite_loss(loss, self.iteration)
        self.scene_optimizer.zero_grad(set_to_none=True)
        self.pose_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.scene_optimizer.step()
        if self.learn_any_pose:
            self.pose_optimizer.step()
        for group, gamma in zip(self.scene_optimizer.param_groups, self.gammas, strict=True):
            group["lr"] *= gamma
        self.iteration += 1
        for group in self.pose_optimizer.param_groups:
            group["lr"] = self._pose_lr()
        return loss.detach()

    def state_dict(self) -> dict:
        """Everything needed to resume: modules, optimisers, iteration, view queue, generator."""
        return {"cloud": self.cloud.state_dict(), "cameras": self.cameras.state_dict(),
                "scene_optimizer": self.scene_optimizer.state_dict(),
                "pose_optimizer": self.pose_optimizer.state_dict(),
                "iteration": self.iteration, "queue": self._queue.clone(),
                "splits_done": self._splits_done,
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`."""
        self.cloud = GaussianCloud.from_state_dict(state["cloud"])
        self.cameras.load_state_dict(state["cameras"])
        self.iteration = int(state["iteration"])
        self._splits_done = int(state["splits_done"])
        self._scene_optimizer()
        self.scene_optimizer.load_state_dict(state["scene_optimizer"])
        self.pose_optimizer.load_state_dict(state["pose_optimizer"])
        self._queue = state["queue"].clone()
        self.generator.set_state(state["generator"])


def optimize_heldout_poses(trainer: SplatTrainer, cameras: CameraBase, images: torch.Tensor
                           ) -> CameraBase:
    """Photometric refinement of held-out cameras (full images, scene frozen), in place."""
    c = trainer.cfg
    adam = torch.optim.Adam([cameras.delta], lr=c.evaluation.test_lr)
    with frozen(trainer.cloud.parameters()):
        for _ in range(c.evaluation.test_iterations):
            image = render_cloud(trainer.cloud, cameras, 1, c.data.background)
            loss = (image - images).square().mean()
            adam.zero_grad()
            loss.backward()
            adam.step()
    return cameras


def evaluate(trainer: SplatTrainer, true_train: torch.Tensor, true_test: torch.Tensor,
             test_images: torch.Tensor, cfg: SplatConfig) -> tuple[dict, torch.Tensor | None]:
    """Aligned pose errors of the training cameras and held-out novel-view metrics, and the
    held-out renders (``None`` without held-out views)."""
    est = trainer.cam_from_world().detach()
    errs = pose_errors(est, true_train)
    result = {
        **pose_error_summary(errs, true_train),
        "focal": float(trainer.focal()),
        "num_gaussians": len(trainer.cloud),
    }
    if true_test.shape[0] > 0:
        cams = heldout_cameras(trainer, apply_sim3_to_cameras(true_test,
                                                              errs["sim"].inverse()))
        if cfg.evaluation.test_iterations > 0:
            optimize_heldout_poses(trainer, cams, test_images)
        with torch.no_grad():
            renders = render_cloud(trainer.cloud, cams, 1, cfg.data.background).clamp(0, 1)
        result["psnr_heldout"] = float(torch.stack(
            [psnr(r, t) for r, t in zip(renders, test_images, strict=True)]).mean())
        result["ssim_heldout"] = float(ssim(renders, test_images))
        return result, renders
    return result, None


def setup(cfg: SplatConfig):
    """Data, trainer, true training / held-out cameras and held-out images of a run."""
    dtype = getattr(torch, cfg.data.dtype)
    data = load_blender(cfg.data.data, cfg.data.split, cfg.data.background, dtype=dtype)
    train_idx, test_idx = split_views(len(data.names), cfg.data.holdout_every,
                                      cfg.data.holdout_last)
    true_train = data.cam_from_world[train_idx]
    init = perturb(cfg.protocol, true_train)
    generator = torch.Generator().manual_seed(cfg.protocol.seed)
    images = data.images[train_idx]
    cameras = refinement_cameras(data.cameras[train_idx], init, learn_pose=cfg.protocol.learn_poses,
                                 pose_frame=cfg.protocol.pose_frame,
                                 pose_pivot=cfg.protocol.pose_pivot)
    cloud = _init_cloud(cfg, images, cameras, generator)
    trainer = SplatTrainer(cloud, cameras, images, cfg, generator)
    return data, trainer, true_train, data.cam_from_world[test_idx], data.images[test_idx]


def history_entry(trainer: SplatTrainer, true_train: torch.Tensor, loss: float) -> dict:
    """One point of the error curve."""
    errs = pose_errors(trainer.cam_from_world().detach(), true_train, undefined="nan")
    return {"iteration": trainer.iteration, "loss": loss,
            "rotation_error_deg": float(errs["rotation_deg"].mean()),
            "translation_error_x100": float(100 * errs["translation"].mean())}
