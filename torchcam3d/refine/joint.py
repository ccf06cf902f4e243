"""The joint pose + scene optimiser (BARF's training loop, without global state).

The training cameras are a camera module (:func:`refinement_cameras`): its zero-initialised
se(3) residuals (by default on the right, in the world frame, as in BARF) and optionally its
one shared log-focal residual are learned, and every ray comes from its
:meth:`~torchcam3d.cameras.base.CameraBase.rays`.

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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from .._checks import check_floating, check_same_device_dtype, check_shape
from ..cameras.base import CameraBase
from ..render.volume import render_rays
from . import distributed
from ._runtime import deferred_interrupts
from .config import check_resume_config
from .reregister import ReregisterConfig, reregister_outliers

__all__ = ["refinement_cameras", "current_poses", "dolly_factor", "JointOptimizer",
           "NonFiniteLossError", "check_finite_loss", "run_training",
           "OptimConfig", "lr_gamma", "pose_lr", "focal_lr", "save_checkpoint",
           "load_checkpoint"]


def save_checkpoint(state: dict, path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename it over ``path``: an
    interruption during the write (Ctrl-C, SIGTERM) leaves the previous checkpoint whole.

    Raises whatever ``torch.save`` raises (e.g. for a missing folder), before ``path`` is
    touched.

    Examples:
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
        ConfigError: for a file that is not a readable torchcam3d checkpoint (truncated, or
            written by something else).

    Examples:
        >>> import json, tempfile
        >>> from torchcam3d.refine.config import config_to_dict
        >>> from torchcam3d.refine.planar import PlanarConfig
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> save_checkpoint({"iteration": 3, "config": json.dumps(config_to_dict(
        ...     PlanarConfig(threads=2)))}, path)
        >>> load_checkpoint(path, PlanarConfig(threads=1))["iteration"]
        3
    """
    from .config import ConfigError

    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint {path}")
    try:
        state = torch.load(path, weights_only=True, mmap=mmap, map_location="cpu")
    except Exception as err:  # torch raises RuntimeError, pickle errors, EOFError, ...
        raise ConfigError(f"{path} is not a readable checkpoint ({type(err).__name__}: "
                          f"{str(err).splitlines()[0] if str(err) else 'no detail'}); "
                          "remove it or choose another --out") from None
    if not isinstance(state, dict) or not isinstance(state.get("config"), str):
        raise ConfigError(f"{path} is not a torchcam3d checkpoint (no config in it); remove it "
                          "or choose another --out")
    check_resume_config(state["config"], config, path)
    return state


def run_training(trainer, end: int, *, log_every: int, checkpoint_every: int, log, save,
                 clock: _TrainingClock, bar) -> bool:
    """Step ``trainer`` (``.iteration``, ``.step(check_finite=...)``) up to iteration ``end``.

    The loop of the 3D experiments. After every ``log_every``-th step (and the last) the loss
    is read, checked for NaN/inf and passed to ``log(loss: float)``; after every
    ``checkpoint_every``-th the clock ticks and ``save()`` writes a checkpoint, after the
    same check, so a checkpoint of a non-finite state is never written. Ctrl-C and SIGTERM
    (:func:`~torchcam3d.refine._runtime.deferred_interrupts`) end the loop between two
    steps, so the state the caller then saves is exactly that of an uninterrupted run at the
    same iteration.

    Returns:
        Whether the loop was interrupted.

    Raises:
        NonFiniteLossError: the loss became NaN/inf.
        KeyboardInterrupt: a second interrupt while the first was pending.
    """
    with deferred_interrupts() as stop:
        try:
            while trainer.iteration < end and not stop.requested:
                it = trainer.iteration + 1
                at_log = it % log_every == 0 or it == end
                at_save = it % checkpoint_every == 0
                loss = trainer.step(check_finite=False)
                bar.update(1)
                if at_log or at_save:
                    check_finite_loss(loss, trainer.iteration - 1)
                if at_log:
                    log(float(loss))
                if at_save:
                    clock.tick()
                    save()
        finally:
            bar.close()
    return stop.requested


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

    Examples:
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


def refinement_cameras(true_cameras: CameraBase, init_cam_from_world: torch.Tensor, *,
                       focal_scale: float = 1.0, learn_pose: bool = True,
                       learn_focal: bool = False, pose_frame: str = "world",
                       pose_pivot: Sequence[float] | None = None) -> CameraBase:
    """The camera module a refinement learns: the data's intrinsics and distortion, the initial
    (perturbed) poses, and one focal shared by all views.

    The module is of the data cameras' class (:class:`~torchcam3d.cameras.PinholeCamera`,
    :class:`~torchcam3d.cameras.FisheyeCamera`) with ``shared_intrinsics=True`` and
    ``shared_focal=True``: its ``dlog_focal`` is one ``(1, 1)`` log-factor of every view's
    ``fx`` and ``fy`` (one physical camera, as in BARF-style data), its ``delta`` the ``(N, 6)``
    se(3) pose residuals acting in ``pose_frame`` (BARF: ``"world"``, ``init @ exp(delta)``).

    Args:
        true_cameras: the data's cameras (their intrinsics and distortion are taken).
        init_cam_from_world: ``(N, 4, 4)`` initial poses.
        focal_scale: factor of the initial focal lengths (``1.05`` starts 5 % too long).
        learn_pose: learn ``delta``.
        learn_focal: learn ``dlog_focal`` (the principal point and distortion stay fixed).
        pose_frame: ``"world"`` or ``"camera"``.
        pose_pivot: centre of the residuals' rotation in ``pose_frame``
            (:func:`~torchcam3d.cameras.compose_pose_delta`); ``None``: the origin.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> K = torch.tensor([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]])
        >>> data = PinholeCamera(K=K, cam_from_world=torch.eye(4).expand(3, 4, 4).clone(),
        ...                      height=48, width=64)
        >>> cams = refinement_cameras(data, data.cam_from_world, learn_focal=True)
        >>> tuple(cams.delta.shape), tuple(cams.dlog_focal.shape), cams.pose_frame
        ((3, 6), (1, 1), 'world')
    """
    n = true_cameras.K.shape[0]
    check_shape(init_cam_from_world, (n, 4, 4), "init_cam_from_world")
    check_floating(init_cam_from_world, "init_cam_from_world")
    check_same_device_dtype(("true_cameras", true_cameras.K),
                            ("init_cam_from_world", init_cam_from_world))
    K = true_cameras.K.detach().clone()
    K[:, 0, 0] *= focal_scale
    K[:, 1, 1] *= focal_scale
    dist = true_cameras.distortion
    cams = type(true_cameras)(
        K=K, cam_from_world=init_cam_from_world, height=true_cameras.height,
        width=true_cameras.width, distortion=None if dist is None else dist.detach(),
        shared_focal=True, shared_intrinsics=True, pose_frame=pose_frame, pose_pivot=pose_pivot,
        learn_pose=learn_pose)
    cams.dlog_focal.requires_grad_(bool(learn_focal))
    return cams


def dolly_factor(cameras: CameraBase) -> torch.Tensor:
    """``exp(dlog_focal)`` of a shared-focal camera batch (0-dim): the factor by which
    ``focal_dolly`` scales the camera centres (see :class:`OptimConfig`)."""
    if cameras.dlog_focal.numel() != 1:
        raise ValueError("focal_dolly needs one focal shared by all views "
                         "(shared_intrinsics=True, shared_focal=True)")
    return torch.exp(cameras.dlog_focal).reshape(())


def current_poses(cameras: CameraBase, focal_dolly: bool = False) -> torch.Tensor:
    """``(N, 4, 4)`` current cameras of a refinement: the module's ``cam_from_world``, with
    ``focal_dolly`` its translations (so its centres) scaled by :func:`dolly_factor`."""
    cams = cameras.cam_from_world
    if not focal_dolly:
        return cams
    top = torch.cat((cams[..., :3, :3], cams[..., :3, 3:] * dolly_factor(cameras)), -1)
    return torch.cat((top, cams[..., 3:, :]), -2)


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
    lr_focal: tuple[float, float] | None = None
    focal_warmup: float | None = None
    focal_end: float = 1.0
    focal_anneal: bool = False
    fused_adam: bool = False
    focal_dolly: bool = False
    """Scale the camera translations with the learned focal (a dolly-zoom reparametrisation,
    :func:`current_poses`): a longer focal with cameras farther away by the same factor leaves
    the image of an object at the origin unchanged up to perspective, so the focal residual
    then follows only the perspective signal and the per-camera residuals the image-size
    signal (docs/barf.md). The same cameras and focal are reachable either way."""
    reregister_at: tuple[float, ...] = ()
    """Progress points (fractions of the run) after which cameras with an outlying photometric
    residual are re-registered against the current scene
    (:func:`~torchcam3d.refine.reregister.reregister_outliers`)."""
    reregister_factor: float = 3.0
    """A camera is an outlier when its residual exceeds this factor times the median."""
    centre_pose_gradient: bool = False
    """Subtract the mean over the cameras from every step's gradient of the pose residuals
    (world frame only). A residual shared by all cameras is one rigid motion of the whole rig
    about the pivot, which the images cannot tell from a moved scene: while the scene is
    still blank, that common mode drifts freely and can carry the cameras out of the scene's
    frustum. The projection removes it from the steps (the Sim(3)-aligned errors do not
    depend on it)."""
    grid_tv: float = 0.0
    """Weight of the grid field's smoothness penalty
    (:meth:`~torchcam3d.scene.fields.FeatureGrid.total_variation`) in the training loss (0:
    none). The returned loss stays the photometric MSE."""
    spacing: str = "linear"
    """Samples along each ray uniform in distance (``"linear"``) or in disparity
    (``"disparity"``, forward-facing scenes; :func:`~torchcam3d.render.volume.render_rays`)."""

    def __post_init__(self):
        if any(not 0 < p < 1 for p in self.reregister_at):
            raise ValueError(f"reregister_at must lie in (0, 1), got {self.reregister_at}")
        if self.reregister_at and self.focal_dolly:
            raise ValueError("reregister_at cannot be combined with focal_dolly (the "
                             "re-registration sets the module's poses directly): set "
                             "reregister_at to []")
        if not self.grid_tv >= 0:
            raise ValueError(f"grid_tv must be >= 0, got {self.grid_tv}")
        if not 0.0 < self.focal_end <= 1.0:
            raise ValueError(f"focal_end must satisfy 0 < focal_end <= 1, got {self.focal_end}")
        if self.focal_anneal and self.focal_end >= 1.0:
            raise ValueError("focal_anneal needs focal_end < 1 (the focal's decay then ends "
                             "where it is frozen)")


def _centred(grad: torch.Tensor) -> torch.Tensor:
    """The gradient of the ``(N, 6)`` pose residuals less its mean over the cameras."""
    return grad - grad.mean(0, keepdim=True)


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

    Examples:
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
    ``focal_end < 1`` the rate is 0 from
    iteration ``round(focal_end * iterations)`` on (the schedule is otherwise unchanged): the
    focal is frozen for the rest of the run. With ``focal_anneal`` as well, the decay from
    ``lr_focal[0]`` to ``lr_focal[1]`` ends at that iteration instead of at the end of the run
    (the ramp keeps its length), so the focal's steps have shrunk when it is frozen: under Adam
    a parameter moves by about its learning rate per step, and at a constant rate the gradient
    noise of the ray batches keeps the focal wandering.

    Examples:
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
    if not config.focal_anneal:
        return _ramped_decay(lr, warmup, config.iterations, iteration)
    # annealed: the same ramp (warmup * iterations steps), the decay from lr[0] to lr[1] over
    # the iterations up to the freeze
    return _ramped_decay(lr, warmup * config.iterations / n_end, n_end, iteration)


class JointOptimizer:
    """Jointly optimise a radiance field and camera corrections on ray batches.

    Args:
        field: radiance field (``set_progress`` for coarse-to-fine; grids are parameters whose
            name contains ``"grid"`` and get ``lr_grid``).
        cameras: the training views' camera module (:func:`refinement_cameras`); its learnable
            ``delta`` and ``dlog_focal`` are stepped.
        images: ``(N, 3, H, W)`` training images.
        config: :class:`OptimConfig`.
        generator: source of every random draw (rays, stratified samples), on the device of
            ``images`` and ``cameras`` (draws are made there, never copied from the host);
            under ``torch.distributed`` it must be seeded identically on every process.
    """

    def __init__(self, field: nn.Module, cameras: CameraBase, images: torch.Tensor,
                 config: OptimConfig, generator: torch.Generator):
        self.field, self.cameras, self.config, self.generator = field, cameras, config, generator
        devices = {images.device, cameras.device, generator.device}
        if len(devices) > 1:
            raise ValueError("images, cameras and generator must be on one device, got "
                             f"{images.device}, {cameras.device} and {generator.device}")
        if config.focal_dolly:
            dolly_factor(cameras)  # checks that the focal is one shared value
        if config.grid_tv > 0:
            try:  # a wrapper (NDCField) forwards it to the field it wraps, whatever that is
                field.total_variation()
            except AttributeError:
                raise ValueError(f"grid_tv > 0 needs a grid field (one with "
                                 f"total_variation()), got a {type(field).__name__} without "
                                 "one") from None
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
                       for name, p in (("pose", cameras.delta), ("focal", cameras.dlog_focal))
                       if p.requires_grad]
        self.pose_optimizer = torch.optim.Adam(
            pose_groups or [{"params": [cameras.delta], "lr": 0.0, "name": "pose"}])
        self.learn_any_pose = bool(pose_groups)
        if config.centre_pose_gradient and cameras.delta.requires_grad:
            if cameras.pose_frame != "world":
                raise ValueError("centre_pose_gradient needs pose_frame='world' (a residual "
                                 "shared by all cameras is then one rigid motion of the rig)")
            cameras.delta.register_hook(_centred)
        self.reregistrations: list[dict] = []
        self._reregister_iterations = sorted({round(p * config.iterations)
                                              for p in config.reregister_at})
        self._reregister = ReregisterConfig(factor=config.reregister_factor)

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
        return cdf / cdf[-1]

    def sample_batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Random ``(view, pixel (B, 2), target colour (B, 3))`` drawn across all views.

        Uniform over all pixels, or (``background_ray_weight < 1``) with plain-background
        pixels down-weighted: most lego pixels are white background that carry no pose signal.
        The ray goes through the pixel centre.
        """
        n, h, w, _ = self.colors.shape
        b, g = self.config.rays_per_batch, self.generator
        if self.ray_cdf is None:
            view = torch.randint(0, n, (b,), generator=g, device=g.device)
            row = torch.randint(0, h, (b,), generator=g, device=g.device)
            col = torch.randint(0, w, (b,), generator=g, device=g.device)
        else:
            u = torch.rand(b, dtype=torch.float64, generator=g, device=g.device)
            flat = torch.searchsorted(self.ray_cdf, u).clamp_max(n * h * w - 1)
            view, row, col = flat // (h * w), (flat // w) % h, flat % w
        pixels = torch.stack((col, row), dim=-1).to(self.colors.dtype) + 0.5
        return view, pixels, self.colors[view, row, col]  # drawn on the images' device

    def sample_uniform(self, batch: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The batch's stratified ``(B, S)`` and importance ``(B, I)`` uniform numbers.

        Drawn in the order :func:`~torchcam3d.render.volume.render_rays` would draw them, so
        pre-drawing does not change a single-process run.
        """
        c, dtype, g = self.config, self.colors.dtype, self.generator
        strat = torch.rand(batch, c.num_samples, dtype=dtype, generator=g, device=g.device)
        imp = (torch.rand(batch, c.importance_samples, dtype=dtype, generator=g, device=g.device)
               if c.importance_samples > 0 else None)
        return strat, imp

    def cam_from_world(self) -> torch.Tensor:
        """``(N, 4, 4)`` current training cameras (:func:`current_poses`)."""
        return current_poses(self.cameras, self.config.focal_dolly)

    def focal(self) -> torch.Tensor:
        """Current focal length ``fx`` of the first view in pixels (0-dim)."""
        return self.cameras.fx[0]

    def train_rays(self, view: torch.Tensor, pixels: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """World rays ``(B, 3)`` through ``pixels (B, 2)`` of training views ``view (B,)``."""
        origins, directions = self.cameras.rays(pixels, index=view)
        if self.config.focal_dolly:
            origins = origins * dolly_factor(self.cameras)
        return origins, directions

    def render(self, origins: torch.Tensor, directions: torch.Tensor, *, stratified: bool,
               uniform: tuple[torch.Tensor, torch.Tensor | None] | None = None):
        """Render rays ``(B, 3)`` through the field.

        ``uniform`` optionally gives the stratified and importance numbers
        (:meth:`sample_uniform`) instead of drawing them from the generator.
        """
        c = self.config
        strat, imp = uniform if uniform is not None else (None, None)
        return render_rays(self.field, origins, directions, near=c.near, far=c.far,
                           num_samples=c.num_samples, stratified=stratified,
                           background=c.background, importance_samples=c.importance_samples,
                           generator=self.generator, stratified_uniform=strat,
                           importance_uniform=imp, spacing=c.spacing)

    def step(self, check_finite: bool = True) -> torch.Tensor:
        """One iteration: set progress, render a batch, step both optimisers.

        Args:
            check_finite: raise :class:`NonFiniteLossError` before stepping when the loss is
                NaN or infinite. The check reads the loss on the host; :func:`run_training`
                does it only at its logging and checkpoint steps, so the training step
                itself does not wait for the device.

        Returns:
            The batch's MSE (0-dim, detached; averaged over the processes when distributed).
        """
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
        origins, directions = self.train_rays(view, pixels)
        out = self.render(origins, directions, stratified=True, uniform=(strat, imp))
        loss = (out.color - target).square().mean()
        loss_all = distributed.all_reduce_mean(loss.detach())  # every process stops together
        if check_finite:
            check_finite_loss(loss_all, self.iteration)
        self.scene_optimizer.zero_grad(set_to_none=True)
        self.pose_optimizer.zero_grad(set_to_none=True)
        # every process adds the same penalty, so the averaged gradients hold it once
        objective = loss + c.grid_tv * self.field.total_variation() if c.grid_tv > 0 else loss
        objective.backward()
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
        if (self.learn_any_pose and self.cameras.delta.requires_grad
                and self.iteration in self._reregister_iterations):
            self.reregister()
        return loss_all

    def reregister(self) -> dict:
        """Re-register the cameras with outlying photometric residuals against the current
        scene (:func:`~torchcam3d.refine.reregister.reregister_outliers`); the summary is
        appended to :attr:`reregistrations` and returned.

        Its random rays come from a generator seeded by the iteration, so the main generator's
        sequence (and a resumed run) is unchanged by it."""
        g = torch.Generator(self.generator.device).manual_seed(1_000_003 * (self.iteration + 1))
        report = reregister_outliers(
            lambda o, d: self.render(o, d, stratified=False).color, self.cameras, self.colors,
            self.field.parameters(), self.pose_optimizer, self._reregister, g)
        entry = {"iteration": self.iteration, "median_residual": float(report.residuals.median()),
                 "outliers": report.outliers, "replaced": report.replaced,
                 "residual_before": report.before, "residual_after": report.after}
        self.reregistrations.append(entry)
        return entry

    def state_dict(self) -> dict:
        """Everything needed to resume: modules, optimisers, iteration, generator state."""
        return {
            "field": self.field.state_dict(),
            "cameras": self.cameras.state_dict(),
            "scene_optimizer": self.scene_optimizer.state_dict(),
            "pose_optimizer": self.pose_optimizer.state_dict(),
            "iteration": self.iteration,
            "generator": self.generator.get_state(),
            "reregistrations": list(self.reregistrations),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`."""
        self.field.load_state_dict(state["field"])
        self.cameras.load_state_dict(state["cameras"])
        self.scene_optimizer.load_state_dict(state["scene_optimizer"])
        self.pose_optimizer.load_state_dict(state["pose_optimizer"])
        self.iteration = int(state["iteration"])
        self.generator.set_state(state["generator"])
        self.reregistrations = list(state.get("reregistrations", []))
