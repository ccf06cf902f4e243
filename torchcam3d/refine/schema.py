"""The configs of the 3D refinement experiments, nested by concern.

:class:`RefineConfig` (``torchcam3d refine``, a radiance field) and :class:`SplatConfig`
(``torchcam3d splat``, a Gaussian cloud) share the sections :class:`DataConfig`,
:class:`ProtocolConfig`, the evaluation and the run settings, and differ in the scene model
(:class:`FieldConfig`, :class:`GaussianConfig`) and its training (:class:`TrainConfig`,
:class:`SplatTrainConfig`). Keys load with their section (``scene.grid_resolutions``) or,
being unique within a config, without it (:mod:`torchcam3d.refine.config`).

Examples:
    >>> from torchcam3d.refine.config import load_config
    >>> cfg = load_config(RefineConfig, None, ["seed=3", "scene.grid_resolutions=[8, 16]"])
    >>> cfg.protocol.seed, cfg.scene.grid_resolutions, cfg.train.iterations
    (3, (8, 16), 12000)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from .config import ConfigError

__all__ = ["DataConfig", "ProtocolConfig", "EvalConfig", "RunConfig", "FieldConfig",
           "TrainConfig", "RefineConfig", "GaussianConfig", "SplatTrainConfig", "SplatConfig"]


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True)
class DataConfig:
    """Where the images and true cameras come from, and what the run computes in."""

    data: str = "lego_100"
    """Bundled scene name (``lego_100``, ``lego_200``, ``llff_fern``), a Blender folder of
    ``transforms_<split>.json`` files, or any scene :func:`torchcam3d.io.load_scene` reads
    (``transforms.json``, LLFF ``poses_bounds.npy``, COLMAP model)."""
    split: str = "train"
    """Which ``transforms_<split>.json`` of a Blender folder to read."""
    factor: int = 1
    """Image downsampling factor of LLFF / COLMAP scenes (their ``images_<factor>`` folder)."""
    holdout_every: int = 10
    """Every n-th view (index 0, n, 2n, ...) is held out for novel-view evaluation (0: none)."""
    holdout_last: float = 0.0
    """Instead, hold out this fraction of the views at the end (BARF's LLFF protocol: 0.1)."""
    rescale: Literal["none", "near_bound"] = "none"
    """The world of the run: as read, or (``near_bound``, BARF's LLFF protocol) centred on the
    mean camera (whose pose becomes the identity) and scaled so that 0.75 times the smallest
    near bound is 1; translation errors are reported in this scale, exported cameras in the
    file's world."""
    background: float = 1.0
    """Background grey level the images are composited over and the scene renders (BARF:
    white)."""
    distortion: tuple[float, ...] | None = None
    """Lens distortion of every view's camera, replacing what the files give (LLFF's
    ``poses_bounds.npy`` gives none): 4, 5 or 8 coefficients of the data's camera model
    (Brown-Conrady ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` for pinhole data, Kannala-Brandt ``k1..k4``
    for fisheye). ``None``: as the files give it. The 3D refinement only."""
    dtype: Literal["float32", "float64"] = "float32"
    """Floating-point type of the run."""
    device: str = "cpu"
    """Device of every tensor of the run: ``cpu``, ``cuda`` or ``cuda:N`` (under ``torchrun``
    with ``cuda``, each process takes ``cuda:LOCAL_RANK``). The perturbation is drawn on the
    host, so a seed gives the same initial cameras on every device; every draw of the
    training itself is made on the device (3D refinement; the splatting run is CPU-only)."""

    def __post_init__(self):
        _check(self.holdout_every >= 0, f"holdout_every must be >= 0, got {self.holdout_every}")
        _check(0.0 <= self.holdout_last < 1.0,
               f"holdout_last must be in [0, 1), got {self.holdout_last}")
        _check(self.factor >= 1, f"factor must be >= 1, got {self.factor}")
        _check(0.0 <= self.background <= 1.0,
               f"background must be in [0, 1], got {self.background}")
        if self.distortion is not None:
            _check(len(self.distortion) in (4, 5, 8) and all(
                math.isfinite(v) for v in self.distortion),
                f"distortion must be 4, 5 or 8 finite coefficients, got {list(self.distortion)}")


@dataclass(frozen=True)
class ProtocolConfig:
    """The perturbation of the training cameras and what is learned (BARF's protocol)."""

    seed: int = 0
    """Seed of the perturbation draw and of every other random choice of the run."""
    init_poses: Literal["perturb", "identity"] = "perturb"
    """Initial training cameras: the true ones perturbed by the noise below, or every camera at
    the identity pose (BARF's LLFF protocol; the noise is then unused)."""
    noise: Literal["se3", "rotation_translation"] = "se3"
    """Perturbation protocol: BARF's se(3) noise, or independent rotation/translation noise."""
    noise_std: float = 0.15
    """Standard deviation of each se(3) noise component (BARF: 0.15)."""
    noise_rotation_deg: float = 5.0
    """Per-axis rotation noise in degrees (``rotation_translation`` protocol)."""
    noise_translation: float = 0.1
    """Per-axis translation noise in scene units (``rotation_translation`` protocol)."""
    learn_poses: bool = True
    """Optimise the camera poses (False gives the no-refinement baseline)."""
    pose_frame: Literal["world", "camera"] = "world"
    """Pose corrections act in the world frame (BARF, ``P0 @ exp(d)``) or the camera frame."""
    pose_pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Point (in ``pose_frame``'s coordinates, scene units) about which the pose corrections
    rotate (:func:`~torchcam3d.cameras.compose_pose_delta`). The origin suits object-centred
    scenes; for a forward-facing capture in the mean camera's frame (``rescale:
    near_bound``) a point on the optical axis at the scene's depth makes a rotation an orbit
    about the scene, so Adam's per-parameter steps follow the weakly constrained
    parallax direction instead of fighting the yaw/sideways ambiguity (the fern config:
    ``[0, 0, 2]``; docs/barf.md)."""
    learn_focal: bool = False
    """Also optimise one focal length shared by all views (a log-space residual)."""
    focal_init_error: float = 0.0
    """Relative error of the initial focal length (0.05 starts 5% too long)."""

    def __post_init__(self):
        _check(self.noise_std >= 0 and self.noise_rotation_deg >= 0
               and self.noise_translation >= 0, "noise levels must be >= 0")
        _check(self.focal_init_error > -1, "focal_init_error must be > -1")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation on the held-out views (test-time pose refinement, then rendering)."""

    test_iterations: int = 100
    """Test-time photometric pose-optimisation steps of the held-out views (BARF: 100)."""
    test_lr: float = 1e-3
    """Adam learning rate of the test-time pose optimisation."""
    test_rays: int = 1024
    """Rays per test-time step, drawn across the held-out views (radiance fields)."""
    eval_chunk: int = 4096
    """Rays per chunk when rendering full images (radiance fields)."""

    def __post_init__(self):
        _check(self.test_iterations >= 0, "test_iterations must be >= 0")
        _check(self.test_lr > 0 and self.test_rays > 0 and self.eval_chunk > 0,
               "test_lr, test_rays and eval_chunk must be > 0")


@dataclass(frozen=True)
class RunConfig:
    """Logging, checkpoints and threads (free to change when a run is resumed)."""

    log_every: int = 100
    """Iterations between pose-error evaluations (the error curve)."""
    checkpoint_every: int = 500
    """Iterations between checkpoints (also written on Ctrl-C)."""
    threads: int = 1
    """``torch.set_num_threads`` for the run (0 leaves torch's default; 1 is fastest on a
    shared CPU, where threads of one process wait for each other)."""

    def __post_init__(self):
        _check(self.log_every > 0 and self.checkpoint_every > 0,
               "log_every and checkpoint_every must be > 0")
        _check(self.threads >= 0, f"threads must be >= 0, got {self.threads}")


@dataclass(frozen=True)
class FieldConfig:
    """The radiance field and how rays sample it."""

    field: Literal["grid", "mlp"] = "grid"
    """Scene representation: multi-resolution feature grids (fast) or BARF's MLP."""
    coarse_to_fine: tuple[float, float] | None = (0.1, 0.5)
    """Progress range ``[start, end]`` of the coarse-to-fine schedule; null disables it."""
    grid_resolutions: tuple[int, ...] = (16, 32, 64)
    """Grid sizes per level, coarse to fine."""
    grid_features: int = 4
    """Feature channels per grid level."""
    grid_bounds: tuple[float, float] = (-1.3, 1.3)
    """The grid covers the cube ``[lo, hi]^3`` in scene units."""
    grid_hidden: int = 64
    """Hidden width of the grid field's colour decoder."""
    grid_tv: float = 0.0
    """Weight of the grids' total-variation penalty in the loss (0: none; the fern config:
    0.1). Without it, cells that few views see grow floaters that explain single views and
    hold the cameras in a wrong solution (docs/barf.md)."""
    view_freqs: int | None = 4
    """Bands of the view-direction encoding (BARF: 4; null: view-independent colour)."""
    mlp_width: int = 256
    """Hidden width of BARF's MLP."""
    mlp_depth: int = 8
    """Number of point layers of BARF's MLP."""
    xyz_freqs: int = 10
    """Positional-encoding bands of points (BARF: 10)."""
    near: float = 2.5
    """Near bound of the samples along each ray (BARF's Blender depth range [2, 6])."""
    far: float = 5.5
    """Far bound of the samples along each ray (``.inf`` with ``forward_facing``)."""
    forward_facing: bool = False
    """A forward-facing scene (LLFF): samples uniform in disparity between ``near`` and
    ``far`` (which may be infinite), and the field evaluated in the NDC of a camera at the
    world origin looking along +z with the data's intrinsics (grid bounds a little wider than
    [-1, 1]): :class:`~torchcam3d.scene.NDCField`."""
    num_samples: int = 96
    """Stratified samples per ray (BARF: 128)."""
    importance_samples: int = 0
    """Extra samples per ray from importance resampling."""
    occupancy_every: int = 100
    """Iterations between updates of the grid field's empty-space mask (0: never)."""
    occupancy_warmup: int = 200
    """First iteration at which the empty-space mask is computed."""
    occupancy_threshold: float = 0.5
    """Density (per scene unit) below which a grid cell counts as empty."""

    def __post_init__(self):
        _check(len(self.grid_resolutions) > 0 and min(self.grid_resolutions) >= 2,
               f"grid_resolutions must hold sizes >= 2, got {self.grid_resolutions}")
        _check(self.grid_bounds[0] < self.grid_bounds[1], "grid_bounds must be [lo, hi], lo < hi")
        _check(self.grid_tv >= 0, f"grid_tv must be >= 0, got {self.grid_tv}")
        _check(self.grid_tv == 0 or self.field == "grid",
               f"grid_tv needs field: grid (got field: {self.field})")
        _check(0 < self.near < self.far, f"need 0 < near < far, got {self.near}, {self.far}")
        _check(self.forward_facing or self.far < float("inf"),
               "far = inf needs forward_facing: true (samples uniform in disparity)")
        _check(self.num_samples >= 1 and self.importance_samples >= 0,
               "num_samples must be >= 1 and importance_samples >= 0")
        if self.coarse_to_fine is not None:
            a, b = self.coarse_to_fine
            _check(0 <= a < b <= 1, f"coarse_to_fine must satisfy 0 <= start < end <= 1, "
                                    f"got {list(self.coarse_to_fine)}")


@dataclass(frozen=True)
class TrainConfig:
    """The joint optimisation of a radiance field and the cameras."""

    iterations: int = 12000
    """Number of joint iterations."""
    rays_per_batch: int = 512
    """Rays per iteration, drawn across all training views (BARF: 1024)."""
    background_ray_weight: float = 0.1
    """Relative probability of drawing a ray through plain background (1: uniform rays)."""
    lr_scene: tuple[float, float] = (5e-3, 5e-4)
    """Start and end learning rate of the MLP weights (BARF's MLP: 5e-4 -> 1e-4)."""
    lr_grid: tuple[float, float] = (2e-2, 2e-3)
    """Start and end learning rate of the feature grids."""
    lr_pose: tuple[float, float] = (5e-3, 5e-5)
    """Start and end learning rate of the pose corrections (BARF: 1e-3 -> 1e-5 over 200k)."""
    pose_warmup: float = 0.05
    """Fraction of the run over which the pose learning rate ramps up linearly from 0 (0: no
    ramp): the scene forms before Adam's unit-size steps can push a camera out of its basin."""
    lr_focal: tuple[float, float] | None = None
    """Start and end learning rate of the log-focal residual (null: ``lr_pose``)."""
    focal_warmup: float | None = None
    """Fraction of the run over which the focal learning rate ramps up (null: ``pose_warmup``)."""
    focal_end: float = 1.0
    """Fraction of the run after which the focal stays frozen (1: it learns to the end). The
    learned-focal configs stop it where coarse-to-fine starts (docs/barf.md: the focal drifts
    during coarse-to-fine and nothing pulls it back once the scene has formed)."""
    focal_anneal: bool = False
    """With ``focal_end < 1``: the focal's learning rate decays from ``lr_focal[0]`` to
    ``lr_focal[1]`` by ``focal_end`` instead of by the end of the run, so the focal is frozen
    after its steps have shrunk rather than mid-wander (docs/barf.md)."""
    focal_dolly: bool = False
    """Scale the camera translations with the learned focal (a dolly-zoom reparametrisation,
    :func:`~torchcam3d.refine.joint.current_poses`): the focal parameter then follows only
    the perspective signal, the per-camera corrections the image-size signal."""
    fused_adam: bool = False
    """Step the scene parameters with PyTorch's fused Adam (the same update, far faster for
    large grids on a CPU; rounding differs from the default implementation)."""
    reregister_at: tuple[float, ...] = (0.5, 0.75)
    """Progress points after which cameras with an outlying photometric residual are
    re-registered against the current scene (empty: never; :mod:`torchcam3d.refine.reregister`):
    a camera left in a wrong basin is found by its residual and moved to the best of a set of
    pose hypotheses looking at the scene centre, refined photometrically."""
    reregister_factor: float = 3.0
    """A camera is an outlier when its photometric residual exceeds this factor times the
    median."""
    centre_pose_gradient: bool = False
    """Remove the cameras' common mode from every step of the pose residuals (world frame):
    one rigid motion of the whole rig, which the images do not constrain and which otherwise
    drifts while the scene is blank (the fern config; docs/barf.md)."""

    def __post_init__(self):
        _check(self.iterations >= 1, f"iterations must be >= 1, got {self.iterations}")
        _check(self.rays_per_batch >= 1, "rays_per_batch must be >= 1")
        _check(0 < self.background_ray_weight <= 1, "background_ray_weight must be in (0, 1]")
        rates = [self.lr_scene, self.lr_grid, self.lr_pose] + (
            [self.lr_focal] if self.lr_focal is not None else [])
        _check(all(a > 0 and b > 0 for a, b in rates), "learning rates must be > 0")
        _check(0 <= self.pose_warmup <= 1, "pose_warmup must be in [0, 1]")
        _check(self.reregister_factor > 1, "reregister_factor must be > 1")
        _check(not (self.reregister_at and self.focal_dolly),
               "reregister_at cannot be combined with focal_dolly (the re-registration sets "
               "the module's poses directly): set reregister_at to []")


@dataclass(frozen=True)
class RefineConfig:
    """Config of the 3D joint pose + radiance-field refinement (``torchcam3d refine``)."""

    data: DataConfig = field(default_factory=DataConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    scene: FieldConfig = field(default_factory=FieldConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=RunConfig)


@dataclass(frozen=True)
class GaussianConfig:
    """The Gaussian cloud and its initialisation."""

    init: Literal["hull", "random"] = "hull"
    """Scene initialisation: visual hull of the masks seen by the perturbed cameras, or a box."""
    num_gaussians: int = 1000
    """Initial number of Gaussians (drawn from the hull voxels, or uniform in the box)."""
    split_progress: tuple[float, ...] = (0.15, 0.4)
    """Progress at which every Gaussian splits into two smaller ones (coarse-to-fine growth)."""
    bounds: tuple[float, float] = (-1.3, 1.3)
    """The hull is carved (or the random cloud drawn) in the cube ``[lo, hi]^3``."""
    hull_resolution: int = 48
    """Voxels per axis of the visual hull."""
    hull_fraction: float = 0.8
    """Fraction of the training cameras that must see a voxel as foreground."""
    init_scale: float = 0.06
    """Initial standard deviation of every Gaussian, scene units."""
    init_opacity: float = 0.3
    """Initial opacity of every Gaussian."""

    def __post_init__(self):
        _check(self.num_gaussians >= 1, "num_gaussians must be >= 1")
        _check(self.bounds[0] < self.bounds[1], "bounds must be [lo, hi] with lo < hi")
        _check(self.init_scale > 0 and 0 < self.init_opacity < 1,
               "init_scale must be > 0 and init_opacity in (0, 1)")


@dataclass(frozen=True)
class SplatTrainConfig:
    """The joint optimisation of a Gaussian cloud and the cameras on whole images."""

    iterations: int = 2500
    """Number of joint iterations."""
    pyramid: tuple[int, ...] = (4, 2, 1)
    """Downsampling factor of each coarse-to-fine level, coarse to fine (``[1]``: no c2f)."""
    pyramid_progress: tuple[float, ...] = (0.15, 0.4)
    """Progress (fraction of the iterations) at which each next level starts."""
    views_per_step: tuple[int, ...] = (24, 8, 4)
    """Training views rendered per iteration at each level."""
    blur_sigma: float = 0.0
    """Extra Gaussian blur of rendering and target at the start, full-resolution pixels."""
    blur_end: float = 0.3
    """Progress at which the extra blur has faded (linearly) to zero."""
    lr_means: tuple[float, float] = (2e-3, 2e-5)
    """Start and end learning rate of the Gaussian means (scene units)."""
    lr_scales: tuple[float, float] = (5e-3, 5e-3)
    """Start and end learning rate of the log-scales."""
    lr_quaternions: tuple[float, float] = (1e-3, 1e-3)
    """Start and end learning rate of the quaternions."""
    lr_opacity: tuple[float, float] = (5e-2, 5e-2)
    """Start and end learning rate of the opacity logits."""
    lr_colors: tuple[float, float] = (2e-2, 2e-3)
    """Start and end learning rate of the colour logits."""
    lr_pose: tuple[float, float] = (1e-2, 1e-4)
    """Start and end learning rate of the pose corrections."""
    pose_warmup: float = 0.05
    """Progress over which the pose learning rate ramps up linearly from 0 (the scene first
    settles on the initial cameras)."""

    def __post_init__(self):
        levels = len(self.pyramid)
        _check(self.iterations >= 1, f"iterations must be >= 1, got {self.iterations}")
        _check(levels > 0 and all(f >= 1 for f in self.pyramid),
               f"pyramid must hold factors >= 1, got {self.pyramid}")
        _check(len(self.pyramid_progress) == levels - 1,
               f"pyramid_progress needs {levels - 1} values for {levels} levels, "
               f"got {self.pyramid_progress}")
        _check(len(self.views_per_step) == levels and all(v >= 1 for v in self.views_per_step),
               f"views_per_step needs {levels} values >= 1, got {self.views_per_step}")
        rates = [self.lr_means, self.lr_scales, self.lr_quaternions, self.lr_opacity,
                 self.lr_colors, self.lr_pose]
        _check(all(a > 0 and b > 0 for a, b in rates), "learning rates must be > 0")


@dataclass(frozen=True)
class SplatConfig:
    """Config of the 3D joint pose + Gaussian-splatting refinement (``torchcam3d splat``)."""

    data: DataConfig = field(default_factory=DataConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    scene: GaussianConfig = field(default_factory=GaussianConfig)
    train: SplatTrainConfig = field(default_factory=SplatTrainConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=lambda: RunConfig(log_every=50, checkpoint_every=100))

    def __post_init__(self):
        _check(not self.protocol.learn_focal and self.protocol.focal_init_error == 0,
               "the splatting refinement learns no focal length: learn_focal and "
               "focal_init_error are for torchcam3d refine")
        _check(self.data.device == "cpu", "the splatting refinement runs on the CPU only "
                                          f"(device {self.data.device!r})")
        _check(self.data.distortion is None, "data.distortion: the splatting run renders "
                                             "undistorted pinhole cameras only (leave it null)")
