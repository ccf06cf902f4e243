"""The joint pose + scene optimiser (BARF's training loop, without global state).

:class:`PoseCorrection` holds zero-initialised se(3) corrections (and optionally a shared
log-focal residual) of the training cameras; by default the correction multiplies on the
right, in the world frame, as in BARF.

:class:`JointOptimizer` draws ``rays_per_batch`` random pixels across all training views per
iteration, renders them through the scene with :func:`~torchcam3d.render.volume.render_rays`,
and steps two Adam optimisers (scene and poses) whose learning rates decay exponentially from
their start to their end value over the run (BARF: scene 5e-4 -> 1e-4, poses 1e-3 -> 1e-5).
All randomness comes from one ``torch.Generator`` whose state is checkpointed, so a resumed run
continues bit for bit like an uninterrupted one. Under an initialised ``torch.distributed``
process group the optimiser is data-parallel (:mod:`torchcam3d.refine.distributed`): every
process draws the same full batch, renders its shard and the gradients are averaged.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from ..cameras import compose_pose_delta
from ..render.volume import render_rays
from . import distributed
from .config import check_resume_config
from .data import intrinsics, pixel_rays

__all__ = ["PoseCorrection", "JointOptimizer", "NonFiniteLossError", "check_finite_loss",
           "OptimConfig", "lr_gamma", "pose_lr", "focal_lr", "save_checkpoint",
           "load_checkpoint"]


def save_checkpoint(state: dict, path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename it over ``path``: an
    interruption during the write (Ctrl-C, SIGTERM) leaves the previous checkpoint whole.

    Raises whatever ``torch.save`` raises (e.g. for a missing folder), before ``path`` is
    touched.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> save_checkpoint({"iteration": 3}, path)
        >>> torch.load(path, weights_only=True), sorted(p.name for p in path.parent.iterdir())
        ({'iteration': 3}, ['checkpoint.pt'])
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, config, *, mmap: bool = False) -> dict:
    """``torch.load(path, weights_only=True)`` of a checkpoint to resume under ``config``.

    Args:
        path: a checkpoint written with :func:`save_checkpoint`, holding the JSON text of its
            run's config under ``"config"``.
        config: the config dataclass of the resuming run.
        mmap: map the file instead of reading it (to look at the config only).

    Returns:
        The checkpoint's dict.

    Raises:
        ConfigError: when the checkpoint's config differs from ``config`` outside
            :data:`~torchcam3d.refine.config.RESUME_FREE_KEYS`, naming every such key
            (:func:`~torchcam3d.refine.config.check_resume_config`).
        FileNotFoundError: when there is no file at ``path``.

    Example:
        >>> import json, tempfile
        >>> from torchcam3d.refine.config import config_to_dict
        >>> from torchcam3d.refine.planar import PlanarConfig
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> save_checkpoint({"iteration": 3, "config": json.dumps(config_to_dict(
        ...     PlanarConfig(threads=2)))}, path)
        >>> load_checkpoint(path, PlanarConfig(threads=1))["iteration"]
        3
    """
    state = torch.load(path, weights_only=True, mmap=mmap)
    check_resume_config(state["config"], config, path)
    return state


class _TrainingClock:
    """Wall-clock and process CPU seconds of training, summed over the resumed parts of a run.

    :meth:`tick` adds the time since the previous :meth:`tick` or :meth:`restart` (or since
    construction), so setup, evaluation or a pause between calls is left out by restarting.
    """

    def __init__(self, seconds: float = 0.0, cpu_seconds: float = 0.0) -> None:
        self.seconds, self.cpu_seconds = float(seconds), float(cpu_seconds)
        self.restart()

    @classmethod
    def from_state(cls, state: dict) -> _TrainingClock:
        """The clock of a checkpoint (``cpu_seconds`` 0 in checkpoints written before it)."""
        return cls(state["seconds"], state.get("cpu_seconds", 0.0))

    def restart(self) -> None:
        self._marks = (time.perf_counter(), time.process_time())

    def tick(self) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        self.seconds += wall - self._marks[0]
        self.cpu_seconds += cpu - self._marks[1]
        self._marks = (wall, cpu)

    def as_dict(self) -> dict:
        """``{"seconds": ..., "cpu_seconds": ...}`` for checkpoints and metrics."""
        return {"seconds": self.seconds, "cpu_seconds": self.cpu_seconds}


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite: the run stops instead of corrupting the scene."""


def check_finite_loss(loss: torch.Tensor | float, iteration: int) -> None:
    """Raise :class:`NonFiniteLossError` if ``loss`` (0-dim tensor or float) is NaN or infinite.

    Example:
        >>> check_finite_loss(torch.tensor(0.5), 3)
        >>> check_finite_loss(torch.tensor(float("nan")), 3)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchcam3d.refine.joint.NonFiniteLossError: loss is nan at iteration 3: stopping ...
    """
    value = float(loss.detach()) if isinstance(loss, torch.Tensor) else float(loss)
    if not math.isfinite(value):
        raise NonFiniteLossError(
            f"loss is {value} at iteration {iteration}: stopping before the "
            "scene is corrupted (lower the learning rates or check the data)")


class PoseCorrection(nn.Module):
    """Learnable corrections of N cameras and a shared focal ``f0 exp(dlog_f)``.

    ``frame="world"`` (BARF's choice, the default) gives ``init @ se3_exp(delta)``: the
    correction moves the world about its origin, so one rotation undoes BARF's perturbation
    (which orbits the camera about the scene). ``frame="camera"`` gives ``se3_exp(delta) @
    init`` (rotation about the camera centre). These are the camera modules' two
    ``pose_frame`` values (:func:`~torchcam3d.cameras.compose_pose_delta`); this module adds
    one focal length shared by all cameras. Both span the same cameras; the world frame is far
    better conditioned for object-centred captures.

    ``focal_dolly=True`` couples the focal to the camera distances: every camera's
    ``cam_from_world`` translation is multiplied by ``exp(dlog_f)`` (its centre moves away from
    the world origin by the factor the focal grows by). A longer focal with cameras farther
    away by the same factor leaves the image of an object at the origin unchanged up to
    perspective (a dolly zoom), so the focal parameter then moves only along that nearly flat
    valley, driven by the perspective signal, while the per-camera corrections take the
    well-observed image-size signal. Without it, the focal and the 90 camera distances have to
    move together along the valley, which Adam's per-coordinate steps do not do (measured in
    docs/barf.md: the focal overshoots the truth while the scene is coarse and stays there).
    The coupling is a reparametrisation: the same cameras and focal are reachable either way.

    Args:
        init_cam_from_world: ``(N, 4, 4)`` initial cameras (a buffer).
        focal: initial focal length in pixels.
        learn_pose: learn ``delta (N, 6)``.
        learn_focal: learn one log-focal residual shared by all cameras.
        frame: where the correction acts, ``"world"`` or ``"camera"``.
        focal_dolly: scale the camera translations with the focal (see above).

    Example:
        >>> corr = PoseCorrection(torch.eye(4).expand(2, 4, 4), 50.0)
        >>> torch.equal(corr.cam_from_world(), torch.eye(4).expand(2, 4, 4))
        True
    """

    def __init__(self, init_cam_from_world: torch.Tensor, focal: float, learn_pose: bool = True,
                 learn_focal: bool = False, frame: Literal["world", "camera"] = "world",
                 focal_dolly: bool = False):
        super().__init__()
        if frame not in ("world", "camera"):
            raise ValueError(f"frame must be 'world' or 'camera', got {frame!r}")
        self.frame = frame
        self.focal_dolly = bool(focal_dolly)
        self.register_buffer("init_cam_from_world", init_cam_from_world.clone())
        self.register_buffer("init_focal", torch.tensor(float(focal),
                                                        dtype=init_cam_from_world.dtype))
        n = init_cam_from_world.shape[0]
        self.delta = nn.Parameter(init_cam_from_world.new_zeros(n, 6), requires_grad=learn_pose)
        self.dlog_focal = nn.Parameter(init_cam_from_world.new_zeros(()),
                                       requires_grad=learn_focal)

    def cam_from_world(self, index: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, 4, 4)`` current cameras, or ``(len(index), 4, 4)`` for a subset."""
        cams = compose_pose_delta(self.init_cam_from_world, self.delta, self.frame)  # N << rays
        if self.focal_dolly:
            cams = _scale_translation(cams, torch.exp(self.dlog_focal))
        return cams if index is None else cams[index]

    def focal(self) -> torch.Tensor:
        """Current focal length in pixels (0-dim)."""
        return self.init_focal * torch.exp(self.dlog_focal)


def _scale_translation(cam_from_world: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``(N, 4, 4)`` cameras with their translations (so their centres) scaled by ``factor``."""
    top = torch.cat((cam_from_world[..., :3, :3], cam_from_world[..., :3, 3:] * factor), -1)
    return torch.cat((top, cam_from_world[..., 3:, :]), -2)


@dataclass(frozen=True)
class OptimConfig:
    """Settings of :class:`JointOptimizer` (a subset of the experiment config)."""

    iterations: int
    rays_per_batch: int
    num_samples: int
    importance_samples: int
    near: float
    far: float
    background: float
    lr_scene: tuple[float, float]
    lr_grid: tuple[float, float]
    lr_pose: tuple[float, float]
    occupancy_every: int = 100
    occupancy_warmup: int = 200
    background_ray_weight: float = 1.0
    pose_warmup: float = 0.0
    pixel_jitter: bool = False
    lr_focal: tuple[float, float] | None = None
    focal_warmup: float | None = None
    focal_start: float = 0.0
    focal_end: float = 1.0
    focal_anneal: bool = False
    fused_adam: bool = False

    def __post_init__(self):
        if not 0.0 <= self.focal_start < self.focal_end <= 1.0:
            raise ValueError("focal_start and focal_end must satisfy 0 <= focal_start < "
                             f"focal_end <= 1, got {self.focal_start} and {self.focal_end}")
        if self.focal_anneal and self.focal_end >= 1.0:
            raise ValueError("focal_anneal needs focal_end < 1 (the focal's decay then ends "
                             "where it is frozen)")


def lr_gamma(start: float, end: float, iterations: int) -> float:
    """Per-iteration factor of an exponential decay from ``start`` to ``end``."""
    return (end / start) ** (1.0 / max(iterations, 1))


def _ramped_decay(lr: tuple[float, float], warmup: float, iterations: int,
                  iteration: int, ramp_from: int = 1) -> float:
    """``lr[0] * gamma ** iteration * min(1, (iteration + ramp_from) / (warmup * iterations))``.

    ``gamma = lr_gamma(*lr, iterations)``; no ramp when ``warmup`` is 0. The joint optimiser
    ramps from ``1 / n`` at iteration 0 (``ramp_from=1``); the splatting trainer from 0.
    """
    start, end = lr
    value = start * lr_gamma(start, end, iterations) ** iteration
    n = warmup * iterations
    return value * min(1.0, (iteration + ramp_from) / n) if n > 0 else value


def pose_lr(config: OptimConfig, iteration: int) -> float:
    """Learning rate of the pose corrections at ``iteration``.

    Exponential decay from ``lr_pose[0]`` to ``lr_pose[1]`` over the run, multiplied during the
    first ``n = pose_warmup * iterations`` iterations (``pose_warmup`` is a fraction of the run,
    like the coarse-to-fine range) by the linear ramp ``(iteration + 1) / n``. Adam moves every
    parameter by about its learning rate per step whatever the gradient's size, so while the
    scene is still blank the poses would otherwise take full-size steps along meaningless
    gradients (a camera can leave its basin before the scene can pull it back).

    Example:
        >>> cfg = OptimConfig(100, 8, 4, 0, 2.0, 6.0, 1.0, (1e-3, 1e-4), (1e-2, 1e-3),
        ...                   (1e-2, 1e-4), pose_warmup=0.1)
        >>> round(pose_lr(cfg, 0), 6), round(pose_lr(cfg, 100), 6)  # ramp 1/10; end value
        (0.001, 0.0001)
    """
    return _ramped_decay(config.lr_pose, config.pose_warmup, config.iterations, iteration)


def focal_lr(config: OptimConfig, iteration: int) -> float:
    """Learning rate of the shared log-focal residual: like :func:`pose_lr` with ``lr_focal``
    and ``focal_warmup`` (each defaults to the pose value when ``None``).

    One global parameter with a consistent gradient moves by about its learning rate every
    step under Adam, so it needs a far smaller rate than the per-camera poses. With
    ``focal_start > 0`` the rate is 0 for the first ``focal_start * iterations`` iterations and
    the ramp and decay run over the rest of the run. With ``focal_end < 1`` the rate is 0 from
    iteration ``round(focal_end * iterations)`` on (the schedule is otherwise unchanged): the
    focal is frozen for the rest of the run. With ``focal_anneal`` as well, the decay from
    ``lr_focal[0]`` to ``lr_focal[1]`` ends at that iteration instead of at the end of the run
    (the ramp keeps its length), so the focal's steps have shrunk when it is frozen: under Adam
    a parameter moves by about its learning rate per step, and at a constant rate the gradient
    noise of the ray batches keeps the focal wandering.

    Example:
        >>> cfg = OptimConfig(100, 8, 4, 0, 2.0, 6.0, 1.0, (1e-3, 1e-4), (1e-2, 1e-3),
        ...                   (1e-2, 1e-4), lr_focal=(1e-3, 1e-5), focal_warmup=0.5)
        >>> round(focal_lr(cfg, 24), 6), round(focal_lr(cfg, 100), 6)
        (0.000166, 1e-05)
    """
    lr = config.lr_pose if config.lr_focal is None else config.lr_focal
    warmup = config.pose_warmup if config.focal_warmup is None else config.focal_warmup
    n_end = round(config.focal_end * config.iterations)
    if config.focal_end < 1 and iteration >= n_end:
        return 0.0
    last = n_end if config.focal_anneal else config.iterations  # where the decay ends
    if config.focal_start <= 0 and not config.focal_anneal:
        # the general form below with n0 = 0 and span = iterations, without the rounding of
        # warmup * iterations / span, so these schedules stay bitwise those of earlier runs
        return _ramped_decay(lr, warmup, config.iterations, iteration)
    # Frozen until n0 = focal_start * iterations; then the same ramp (warmup * iterations
    # steps) and the decay from lr[0] to lr[1] over the iterations up to `last`.
    n0 = round(config.focal_start * config.iterations)
    span = last - n0
    if iteration < n0 or span <= 0:
        return 0.0
    return _ramped_decay(lr, warmup * config.iterations / span, span, iteration - n0)


class JointOptimizer:
    """Jointly optimise a radiance field and camera corrections on ray batches.

    Args:
        field: radiance field (``set_progress`` for coarse-to-fine; grids are parameters whose
            name contains ``"grid"`` and get ``lr_grid``).
        poses: :class:`PoseCorrection` for the training views.
        images: ``(N, 3, H, W)`` training images.
        config: :class:`OptimConfig`.
        generator: source of every random draw (rays, stratified samples); under
            ``torch.distributed`` it must be seeded identically on every process.
    """

    def __init__(self, field: nn.Module, poses: PoseCorrection, images: torch.Tensor,
                 config: OptimConfig, generator: torch.Generator):
        self.field, self.poses, self.config, self.generator = field, poses, config, generator
        self.colors = images.permute(0, 2, 3, 1).contiguous()  # (N, H, W, 3)
        self.iteration = 0
        self.ray_cdf = self._ray_cdf(images, config.background, config.background_ray_weight)
        grid = [p for n, p in field.named_parameters() if "grid" in n]
        other = [p for n, p in field.named_parameters() if "grid" not in n]
        groups = [{"params": other, "lr": config.lr_scene[0], "name": "scene"}]
        self.gammas = [lr_gamma(*config.lr_scene, config.iterations)]
        if grid:
            groups.append({"params": grid, "lr": config.lr_grid[0], "name": "grid"})
            self.gammas.append(lr_gamma(*config.lr_grid, config.iterations))
        # fused Adam: one kernel per tensor, ~10x faster on large CPU grids (same update rule,
        # different rounding order); opt-in so existing configs stay bit-identical
        self.scene_optimizer = torch.optim.Adam(groups, fused=True if config.fused_adam else None)
        pose_groups = [{"params": [p], "lr": 0.0, "name": name}
                       for name, p in (("pose", poses.delta), ("focal", poses.dlog_focal))
                       if p.requires_grad]
        self.pose_optimizer = torch.optim.Adam(
            pose_groups or [{"params": [poses.delta], "lr": 0.0, "name": "pose"}])
        self.learn_any_pose = bool(pose_groups)

    @staticmethod
    def _ray_cdf(images: torch.Tensor, background: float, weight: float) -> torch.Tensor | None:
        """CDF over all pixels: weight 1 near the object, ``weight`` on plain background."""
        if weight >= 1.0:
            return None
        if weight <= 0.0:
            raise ValueError(f"background_ray_weight must be in (0, 1], got {weight}")
        fg = ((images - background).abs().amax(1, keepdim=True) > 2 / 255).to(images.dtype)
        fg = torch.nn.functional.max_pool2d(fg, 5, 1, 2)[:, 0]  # (N, H, W): object + 2 px
        pdf = (fg + weight * (1 - fg)).reshape(-1).double()
        cdf = torch.cumsum(pdf, 0)
        return (cdf / cdf[-1]).cpu()

    def sample_batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Random ``(view, pixel (B, 2), target colour (B, 3))`` drawn across all views.

        Uniform over all pixels, or (``background_ray_weight < 1``) with plain-background
        pixels down-weighted: most lego pixels are white background that carry no pose signal.
        The ray goes through the pixel centre, or (``pixel_jitter``) through a uniformly random
        point of the pixel's square: then the expected rendering is the pixel's area average,
        the forward model of images downsampled with a box filter (the bundled lego views),
        instead of a point sample that aliases differently in every view.
        """
        n, h, w, _ = self.colors.shape
        b, g = self.config.rays_per_batch, self.generator
        if self.ray_cdf is None:
            view = torch.randint(0, n, (b,), generator=g)
            row = torch.randint(0, h, (b,), generator=g)
            col = torch.randint(0, w, (b,), generator=g)
        else:
            u = torch.rand(b, dtype=torch.float64, generator=g)
            flat = torch.searchsorted(self.ray_cdf, u).clamp_max(n * h * w - 1)
            view, row, col = flat // (h * w), (flat // w) % h, flat % w
        pixels = torch.stack((col, row), dim=-1).to(self.colors.dtype)
        if self.config.pixel_jitter:
            pixels = pixels + torch.rand(b, 2, dtype=self.colors.dtype, generator=g)
        else:
            pixels = pixels + 0.5
        view, row, col = (x.to(self.colors.device) for x in (view, row, col))
        return view, pixels.to(self.colors.device), self.colors[view, row, col]

    def sample_uniform(self, batch: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The batch's stratified ``(B, S)`` and importance ``(B, I)`` uniform numbers.

        Drawn in the order :func:`~torchcam3d.render.volume.render_rays` would draw them, so
        pre-drawing does not change a single-process run.
        """
        c, dtype = self.config, self.colors.dtype
        strat = torch.rand(batch, c.num_samples, dtype=dtype, generator=self.generator)
        imp = (torch.rand(batch, c.importance_samples, dtype=dtype, generator=self.generator)
               if c.importance_samples > 0 else None)
        return strat, imp

    def render(self, cam_from_world: torch.Tensor, pixels: torch.Tensor, *, stratified: bool,
               uniform: tuple[torch.Tensor, torch.Tensor | None] | None = None):
        """Render rays through ``pixels (..., 2)`` of cameras ``(..., 4, 4)``.

        ``uniform`` optionally gives the stratified and importance numbers
        (:meth:`sample_uniform`) instead of drawing them from the generator.
        """
        c = self.config
        K = intrinsics(self.poses.focal(), self.colors.shape[1], self.colors.shape[2],
                       cam_from_world)
        origins, directions = pixel_rays(cam_from_world, K, pixels)
        strat, imp = uniform if uniform is not None else (None, None)
        return render_rays(self.field, origins, directions, near=c.near, far=c.far,
                           num_samples=c.num_samples, stratified=stratified,
                           background=c.background, importance_samples=c.importance_samples,
                           generator=self.generator, stratified_uniform=strat,
                           importance_uniform=imp)

    def step(self) -> float:
        """One iteration: set progress, render a batch, step both optimisers; returns the MSE."""
        c = self.config
        self.field.set_progress(self.iteration / c.iterations)
        if (hasattr(self.field, "update_occupancy") and c.occupancy_every > 0
                and self.iteration >= c.occupancy_warmup
                and (self.iteration - c.occupancy_warmup) % c.occupancy_every == 0):
            self.field.update_occupancy()
        view, pixels, target = self.sample_batch()
        strat, imp = self.sample_uniform(view.shape[0])
        rows = distributed.shard(view.shape[0])  # all rows with one process
        view, pixels, target, strat = view[rows], pixels[rows], target[rows], strat[rows]
        imp = imp[rows] if imp is not None else None
        cam_from_world = self.poses.cam_from_world(view)  # (B, 4, 4)
        out = self.render(cam_from_world, pixels, stratified=True, uniform=(strat, imp))
        loss = (out.color - target).square().mean()
        loss_all = distributed.all_reduce_mean(loss.detach())  # every process stops together
        check_finite_loss(loss_all, self.iteration)
        self.scene_optimizer.zero_grad(set_to_none=True)
        self.pose_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        distributed.all_reduce_gradients(
            [p for g in self.scene_optimizer.param_groups + self.pose_optimizer.param_groups
             for p in g["params"]])
        self.scene_optimizer.step()
        if self.learn_any_pose:
            for group in self.pose_optimizer.param_groups:
                schedule = focal_lr if group["name"] == "focal" else pose_lr
                group["lr"] = schedule(c, self.iteration)
            self.pose_optimizer.step()
        for group, gamma in zip(self.scene_optimizer.param_groups, self.gammas, strict=True):
            group["lr"] *= gamma
        self.iteration += 1
        return float(loss_all)

    def state_dict(self) -> dict:
        """Everything needed to resume: modules, optimisers, iteration, generator state."""
        return {
            "field": self.field.state_dict(),
            "poses": self.poses.state_dict(),
            "scene_optimizer": self.scene_optimizer.state_dict(),
            "pose_optimizer": self.pose_optimizer.state_dict(),
            "iteration": self.iteration,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`."""
        self.field.load_state_dict(state["field"])
        self.poses.load_state_dict(state["poses"])
        self.scene_optimizer.load_state_dict(state["scene_optimizer"])
        self.pose_optimizer.load_state_dict(state["pose_optimizer"])
        self.iteration = int(state["iteration"])
        self.generator.set_state(state["generator"])
