"""Synthetic bundle-adjustment problems with known truth, for tests and benchmarks.

:func:`make_ba_problem` places ``N`` pinhole cameras around a scene (``layout="around"``: on a
band of a sphere, looking at the scene) or along a path (``layout="along"``: a street-side
sequence like BAL's Ladybug problems, cameras looking sideways), samples points inside the
cameras' frusta, keeps for each point a random subset of the cameras that see it (inside the
image, in front of the camera, at most ``max_observations_per_point``), adds Gaussian pixel
noise and a fraction of outliers (uniform pixels in the image), and perturbs the truth into an
initial estimate. Camera 0 keeps its true pose in the initial estimate, so a solve with
``fix_cameras=(0,)`` is directly comparable with the truth up to scale.

Examples:
    >>> prob = make_ba_problem(BAProblemConfig(num_cameras=5, num_points=50),
    ...                        generator=torch.Generator().manual_seed(0))
    >>> prob.points_true.shape, prob.pixels.shape[1]
    (torch.Size([50, 3]), 2)
    >>> bool((torch.bincount(prob.point_index) >= 2).all())
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..cameras import PinholeCamera
from ..cameras.distortion import brown_conrady_max_radius2
from ..lie import se3_exp, se3_from_rt
from ._ba_model import reprojection_jacobians

__all__ = ["BAProblem", "BAProblemConfig", "make_ba_problem", "ladybug_like_config"]


@dataclass(frozen=True)
class BAProblemConfig:
    """Settings of :func:`make_ba_problem`.

    Attributes:
        num_cameras: ``N``.
        num_points: ``P`` (every point gets at least ``min_observations_per_point``).
        layout: ``"around"`` (sphere band looking at the origin) or ``"along"`` (a path along
            world x, cameras looking along world +y, z up).
        height, width: image size in pixels.
        focal: focal length in pixels (``fx = fy``; principal point at the image centre).
        distortion: Brown-Conrady coefficients in OpenCV order, e.g. ``(k1, k2, 0, 0, 0)``,
            or None.
        scene_radius: ``"around"``: radius of the point cloud (world units).
        camera_distance: ``"around"``: distance of the cameras from the origin.
        spacing: ``"along"``: distance between consecutive cameras.
        depth_range: ``"along"``: ``(near, far)`` depths of the sampled points.
        min_observations_per_point, max_observations_per_point: each point's track length is
            drawn uniformly in this range and clipped to the number of cameras seeing it.
        noise_sigma: standard deviation of the pixel noise per coordinate (pixels).
        outlier_fraction: fraction of observations replaced by uniform random pixels.
        rotation_noise: std of the initial rotation error per axis (radians).
        translation_noise: std of the initial translation error per axis (world units).
        point_noise: std of the initial point error per axis (world units).
        focal_noise: relative std of the initial focal error (log scale).
        distortion_noise: std of the initial error of each non-zero distortion coefficient
            (coefficients that are zero in the truth stay zero).
    """

    num_cameras: int = 10
    num_points: int = 200
    layout: str = "around"
    height: int = 480
    width: int = 640
    focal: float = 500.0
    distortion: tuple[float, ...] | None = None
    scene_radius: float = 1.0
    camera_distance: float = 4.0
    spacing: float = 0.5
    depth_range: tuple[float, float] = (3.0, 10.0)
    min_observations_per_point: int = 2
    max_observations_per_point: int = 6
    noise_sigma: float = 1.0
    outlier_fraction: float = 0.0
    rotation_noise: float = 0.01
    translation_noise: float = 0.02
    point_noise: float = 0.02
    focal_noise: float = 0.0
    distortion_noise: float = 0.0


def ladybug_like_config(scale: int = 1, **overrides) -> BAProblemConfig:
    """The size of BAL's smallest Ladybug problem (49 cameras, 7,776 points, ~31,800
    observations) times ``scale``, with BAL's camera model (one focal, ``k1``, ``k2``).

    Examples:
        >>> ladybug_like_config().num_points
        7776
    """
    base = dict(
        num_cameras=49 * scale, num_points=7776 * scale, layout="along",
        height=1024, width=768, focal=400.0, distortion=(-0.05, 0.01, 0.0, 0.0, 0.0),
        min_observations_per_point=2, max_observations_per_point=6, noise_sigma=0.5,
    )
    base.update(overrides)
    return BAProblemConfig(**base)


@dataclass
class BAProblem:
    """A synthetic problem: truth, observations and a perturbed initial estimate.

    Tensors ``K_*`` are ``(N, 3, 3)`` (torchcam3d pixel convention), ``cam_from_world_*``
    ``(N, 4, 4)`` (OpenCV camera frame), ``distortion_*`` ``(N, D)`` or None, points
    ``(P, 3)`` world frame; observations ``camera_index``, ``point_index`` ``(M,)`` long,
    ``pixels`` ``(M, 2)`` (noisy, with outliers), ``pixels_true`` ``(M, 2)`` noise-free,
    ``inlier`` ``(M,)`` bool.
    """

    K_true: torch.Tensor
    cam_from_world_true: torch.Tensor
    distortion_true: torch.Tensor | None
    points_true: torch.Tensor
    K_initial: torch.Tensor
    cam_from_world_initial: torch.Tensor
    distortion_initial: torch.Tensor | None
    initial_points: torch.Tensor
    camera_index: torch.Tensor
    point_index: torch.Tensor
    pixels: torch.Tensor
    pixels_true: torch.Tensor
    inlier: torch.Tensor
    height: int
    width: int
    noise_sigma: float

    def _cameras(self, K, T, dist):
        return PinholeCamera(K=K, cam_from_world=T, height=self.height, width=self.width,
                             distortion=dist)

    def true_cameras(self):
        """The true cameras as a :class:`~torchcam3d.cameras.PinholeCamera`."""
        return self._cameras(self.K_true, self.cam_from_world_true, self.distortion_true)

    def initial_cameras(self):
        """The perturbed cameras as a :class:`~torchcam3d.cameras.PinholeCamera`."""
        return self._cameras(self.K_initial, self.cam_from_world_initial,
                             self.distortion_initial)

    def expected_rms(self, num_effective_parameters: int, inliers_only: bool = True) -> float:
        """Expected RMS residual coordinate at the optimum (pixels).

        With ``M`` observations (``2 M`` residual coordinates), i.i.d. Gaussian noise of std
        ``sigma`` and ``p`` effectively estimated parameters (free parameters minus remaining
        gauge freedoms), the minimum sum of squares is ``sigma^2 chi^2(2 M - p)``, so
        ``E[cost] = sigma^2 (2 M - p)`` and the RMS is about ``sigma sqrt((2 M - p) / (2 M))``.
        """
        M = int(self.inlier.sum()) if inliers_only else self.inlier.numel()
        return self.noise_sigma * math.sqrt((2 * M - num_effective_parameters) / (2 * M))


def _look_at(centres: torch.Tensor, targets: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """``cam_from_world`` ``(N, 4, 4)`` of OpenCV cameras at ``centres`` looking at ``targets``."""
    z = torch.nn.functional.normalize(targets - centres, dim=-1)
    x = torch.nn.functional.normalize(torch.linalg.cross(z, up.expand_as(z)), dim=-1)
    y = torch.linalg.cross(z, x)
    R = torch.stack((x, y, z), dim=-2)  # rows: camera axes in world coordinates
    return se3_from_rt(R, -(R @ centres.unsqueeze(-1))[..., 0])


def _camera_poses(cfg: BAProblemConfig, g: torch.Generator, dtype) -> torch.Tensor:
    N = cfg.num_cameras
    up = torch.tensor([0.0, 0.0, 1.0], dtype=dtype)
    if cfg.layout == "around":
        jitter = 0.3 * torch.rand(N, generator=g, dtype=dtype)
        az = 2 * math.pi * (torch.arange(N, dtype=dtype) + jitter) / N
        el = math.radians(30.0) * (2 * torch.rand(N, generator=g, dtype=dtype) - 1)
        centres = cfg.camera_distance * torch.stack(
            (torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az), torch.sin(el)), -1
        )
        targets = 0.2 * cfg.scene_radius * torch.randn(N, 3, generator=g, dtype=dtype)
    elif cfg.layout == "along":
        s = torch.arange(N, dtype=dtype) * cfg.spacing
        jitter = 0.05 * cfg.spacing * torch.randn(N, 3, generator=g, dtype=dtype)
        centres = torch.stack((s, torch.zeros_like(s), torch.zeros_like(s)), -1) + jitter
        yaw = math.radians(15.0) * (2 * torch.rand(N, generator=g, dtype=dtype) - 1)
        pitch = math.radians(5.0) * (2 * torch.rand(N, generator=g, dtype=dtype) - 1)
        view = torch.stack(
            (torch.sin(yaw), torch.cos(yaw) * torch.cos(pitch), torch.sin(pitch)), -1
        )
        targets = centres + view
    else:
        raise ValueError(f"layout must be 'around' or 'along', got {cfg.layout!r}")
    return _look_at(centres, targets, up)


def _project_all(T, K, dist, points):
    """Pixels ``(N, C, 2)`` and depths ``(N, C)`` of ``C`` points in all ``N`` cameras (depth 0
    where the projection is invalid: behind the camera or outside the distortion's range)."""
    N, C = T.shape[0], points.shape[0]
    R = T[:, None, :3, :3].expand(N, C, 3, 3).reshape(-1, 3, 3)
    t = T[:, None, :3, 3].expand(N, C, 3).reshape(-1, 3)
    X = points.expand(N, C, 3).reshape(-1, 3)
    intr = torch.stack((K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]), -1)
    intr = intr[:, None].expand(N, C, 4).reshape(-1, 4)
    d = r2 = None
    if dist is not None:
        d = dist[:, None].expand(N, C, -1).reshape(N * C, -1)
        r2 = brown_conrady_max_radius2(dist)[:, None].expand(N, C).reshape(-1)  # per camera
    out = reprojection_jacobians(R, t, X, intr, d, with_jacobians=False, r2_max=r2)
    depth = torch.where(out["valid"], out["depth"], torch.zeros_like(out["depth"]))
    return out["pixels"].reshape(N, C, 2), depth.reshape(N, C)


def _sample_candidates(cfg, T, K, g, count, dtype) -> torch.Tensor:
    """Points inside random cameras' frusta (undistorted rays), ``(count, 3)``."""
    N = T.shape[0]
    home = torch.randint(0, N, (count,), generator=g)
    u = torch.rand(count, generator=g, dtype=dtype) * cfg.width
    v = torch.rand(count, generator=g, dtype=dtype) * cfg.height
    ray = torch.stack(((u - K[home, 0, 2]) / K[home, 0, 0], (v - K[home, 1, 2]) / K[home, 1, 1],
                       torch.ones_like(u)), -1)
    if cfg.layout == "around":
        near, far = cfg.camera_distance - cfg.scene_radius, cfg.camera_distance + cfg.scene_radius
    else:
        near, far = cfg.depth_range
    depth = near + (far - near) * torch.rand(count, generator=g, dtype=dtype)
    points_cam = ray * depth.unsqueeze(-1)
    R, t = T[home, :3, :3], T[home, :3, 3]
    return ((points_cam - t).unsqueeze(-2) @ R)[..., 0, :]  # R^T (p - t)


def _observe(cfg, T, K, dist, g, dtype):
    """Points and their tracks: ``(points (P,3), camera_index, point_index)``."""
    N = T.shape[0]
    kmin, kmax = cfg.min_observations_per_point, min(cfg.max_observations_per_point, N)
    if kmin < 2 or kmax < kmin:
        raise ValueError(f"need 2 <= min_observations_per_point <= max_observations_per_point "
                         f"<= num_cameras, got {kmin}, {cfg.max_observations_per_point}, {N}")
    chunk = min(max(256, (1 << 19) // N), max(256, 4 * cfg.num_points))
    kept_points, kept_cams = [], []
    total, attempts = 0, 0
    while total < cfg.num_points:
        attempts += 1
        if attempts > 10_000:
            raise ValueError("too few sampled points are seen by enough cameras; check the config")
        X = _sample_candidates(cfg, T, K, g, chunk, dtype)
        pix, depth = _project_all(T, K, dist, X)
        visible = ((depth > 0.1) & (pix[..., 0] >= 0) & (pix[..., 0] < cfg.width)
                   & (pix[..., 1] >= 0) & (pix[..., 1] < cfg.height)).T  # (C, N)
        length = torch.randint(kmin, kmax + 1, (chunk,), generator=g)
        length = torch.minimum(length, visible.sum(-1))
        keep = length >= kmin
        keys = torch.rand(chunk, N, generator=g, dtype=dtype).masked_fill(~visible, -1.0)
        order = torch.argsort(keys, dim=-1, descending=True)[:, :kmax]  # (C, kmax)
        slot_ok = torch.arange(kmax).unsqueeze(0) < length.unsqueeze(-1)
        kept_points.append(X[keep])
        kept_cams.append(torch.where(slot_ok, order, -1)[keep])
        total += int(keep.sum())
    points = torch.cat(kept_points)[: cfg.num_points]
    cams = torch.cat(kept_cams)[: cfg.num_points]  # (P, kmax), -1 = unused slot
    pt = torch.arange(cfg.num_points).unsqueeze(-1).expand_as(cams)
    used = cams >= 0
    return points, cams[used], pt[used]


def make_ba_problem(
    config: BAProblemConfig | None = None,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> BAProblem:
    """Generate a synthetic bundle-adjustment problem with known truth.

    Args:
        config: :class:`BAProblemConfig` (defaults if None).
        generator: CPU ``torch.Generator`` for reproducibility.
        dtype: floating dtype of every tensor.
        device: where the returned tensors live (generated on the CPU first).

    Returns:
        :class:`BAProblem`; observations are sorted by point.

    Raises:
        ValueError: an unknown layout or impossible track lengths.

    Examples:
        >>> p = make_ba_problem(BAProblemConfig(num_cameras=6, num_points=30, layout="along"),
        ...                     generator=torch.Generator().manual_seed(1))
        >>> int(p.camera_index.max()) < 6 and p.inlier.all().item()
        True
    """
    cfg = config or BAProblemConfig()
    if not 0.0 <= cfg.outlier_fraction < 1.0:
        raise ValueError(f"outlier_fraction must lie in [0, 1), got {cfg.outlier_fraction}")
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    N = cfg.num_cameras
    T = _camera_poses(cfg, g, dtype)
    K = torch.zeros(N, 3, 3, dtype=dtype)
    K[:, 0, 0] = K[:, 1, 1] = cfg.focal
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = cfg.width / 2, cfg.height / 2, 1.0
    dist = None
    if cfg.distortion is not None:
        dist = torch.tensor(cfg.distortion, dtype=dtype).expand(N, -1).clone()
    points, cam_idx, pt_idx = _observe(cfg, T, K, dist, g, dtype)
    intr = torch.stack((K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]), -1)
    pix_true = reprojection_jacobians(
        T[cam_idx, :3, :3], T[cam_idx, :3, 3], points[pt_idx], intr[cam_idx],
        None if dist is None else dist[cam_idx], with_jacobians=False,
    )["pixels"]
    M = pix_true.shape[0]
    pixels = pix_true + cfg.noise_sigma * torch.randn(M, 2, generator=g, dtype=dtype)
    inlier = torch.ones(M, dtype=torch.bool)
    n_out = int(round(cfg.outlier_fraction * M))
    if n_out:
        # At most one outlier per point, on points with >= 3 observations: the inliers of each
        # point then outnumber its outlier, so a robust estimator can tell which one it is.
        counts = torch.bincount(pt_idx, minlength=cfg.num_points)
        key = torch.rand(M, generator=g, dtype=dtype)  # a random observation per point
        best = torch.full((cfg.num_points,), -1.0, dtype=dtype)
        best = best.scatter_reduce(0, pt_idx, key, reduce="amax")
        eligible = (key == best[pt_idx]) & (counts[pt_idx] >= 3)
        order = torch.randperm(M, generator=g)
        candidates = order[eligible[order]]
        if candidates.numel() < n_out:
            raise ValueError(
                f"outlier_fraction={cfg.outlier_fraction} needs {n_out} points with >= 3 "
                f"observations, only {candidates.numel()} exist"
            )
        which = candidates[:n_out]
        size = torch.tensor([cfg.width, cfg.height], dtype=dtype)
        pixels[which] = torch.rand(n_out, 2, generator=g, dtype=dtype) * size
        inlier[which] = False
    xi = torch.cat((cfg.translation_noise * torch.randn(N, 3, generator=g, dtype=dtype),
                    cfg.rotation_noise * torch.randn(N, 3, generator=g, dtype=dtype)), -1)
    xi[0] = 0  # camera 0 keeps its true pose (the natural gauge reference)
    T0 = se3_exp(xi) @ T
    T0[0] = T[0]
    K0 = K.clone()
    scale = torch.exp(cfg.focal_noise * torch.randn(N, generator=g, dtype=dtype))
    K0[:, 0, 0] = K[:, 0, 0] * scale
    K0[:, 1, 1] = K[:, 1, 1] * scale
    dist0 = None
    if dist is not None:
        noise = cfg.distortion_noise * torch.randn(dist.shape, generator=g, dtype=dtype)
        dist0 = dist + noise * (dist != 0)  # only the coefficients the model uses
    X0 = points + cfg.point_noise * torch.randn(points.shape, generator=g, dtype=dtype)
    dev = torch.device(device) if device is not None else torch.device("cpu")

    def to(x):
        return None if x is None else x.to(dev)

    return BAProblem(
        K_true=to(K), cam_from_world_true=to(T), distortion_true=to(dist), points_true=to(points),
        K_initial=to(K0), cam_from_world_initial=to(T0), distortion_initial=to(dist0),
        initial_points=to(X0), camera_index=to(cam_idx), point_index=to(pt_idx),
        pixels=to(pixels), pixels_true=to(pix_true), inlier=to(inlier),
        height=cfg.height, width=cfg.width, noise_sigma=cfg.noise_sigma,
    )
