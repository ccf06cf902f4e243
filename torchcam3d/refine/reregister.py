"""Re-registration of badly registered cameras during joint refinement.

Joint pose + scene refinement (BARF) leaves a few cameras of some perturbation draws in a
wrong basin: the scene forms around the well-registered majority, and a camera that started
on the wrong side of a symmetric structure settles 20-30 degrees from the truth, where the
Sim(3) alignment over all cameras then spreads its error into everyone's. Such a camera is
visible in its photometric residual: it sees the formed scene from the wrong place.

:func:`reregister_outliers` finds the cameras whose residual is far above the median
(:func:`camera_residuals`, ``factor`` times the median) and re-registers each against the
current scene, in the spirit of CBARF's replacement of badly registered cameras: it scores a
set of pose hypotheses (:func:`look_at_hypotheses`: poses looking at the point the
well-registered cameras look at (:func:`focus_point`), from their median distance, on rings
about the camera's current direction; when none of them does, a second, coarser search over the
whole sphere of directions), refines the best few by a short
pose-only photometric optimisation with the scene frozen, and keeps the best one when its
residual is clearly lower than the camera's current one. The camera's Adam moments are reset
so the joint optimisation carries on from the new pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..cameras.base import CameraBase, _pose_delta_reaching
from ._runtime import frozen

__all__ = ["ReregisterConfig", "camera_residuals", "focus_point", "look_at_hypotheses",
           "reregister_outliers", "ReregisterReport"]


@dataclass(frozen=True)
class ReregisterConfig:
    """Settings of :func:`reregister_outliers`.

    Attributes:
        factor: a camera is an outlier when its residual exceeds ``factor`` times the median
            and ``min_residual``.
        min_residual: residual (mean squared error of colours in [0, 1]) below which a camera
            is never an outlier (1e-3: 30 dB).
        grid_stride: residuals are the mean squared error over the pixel centres of every
            ``grid_stride``-th row and column.
        angles_deg: angles of the hypotheses' rings about the camera's current direction from
            the focus point (:func:`look_at_hypotheses`).
        spacing_deg: spacing of the hypotheses along each ring.
        roll_deg: roll angles about the view axis (both signs).
        wide_angles_deg, wide_spacing_deg: the second search, over the whole sphere of
            directions about the focus (no rolls), made for a camera the first one leaves an
            outlier (empty: none).
        max_focus_rms: re-register only when the well-registered cameras' view axes meet
            within this RMS distance (scene units) of their focus point: an object-centred
            capture (:func:`focus_point`); otherwise nothing is changed.
        keep: hypotheses refined photometrically.
        steps: Adam steps of each refinement.
        rays: random rays per refinement step.
        lr: Adam learning rate of the refinement (se(3) units).
        accept: the best refined hypothesis replaces the camera when its residual is below
            ``accept`` times the camera's current residual.
        max_fraction: at most this fraction of the cameras is re-registered at once.
    """

    factor: float = 3.0
    min_residual: float = 1e-3
    grid_stride: int = 4
    angles_deg: tuple[float, ...] = (8.0, 16.0, 24.0, 32.0, 40.0)
    spacing_deg: float = 8.0
    roll_deg: tuple[float, ...] = (15.0,)
    wide_angles_deg: tuple[float, ...] = tuple(float(a) for a in range(10, 181, 10))
    wide_spacing_deg: float = 10.0
    keep: int = 8
    max_focus_rms: float = 0.5
    steps: int = 60
    rays: int = 256
    lr: float = 4e-3
    accept: float = 0.7
    max_fraction: float = 0.2

    def __post_init__(self):
        if not self.factor > 1:
            raise ValueError(f"factor must be > 1, got {self.factor}")
        if not self.min_residual >= 0:
            raise ValueError(f"min_residual must be >= 0, got {self.min_residual}")
        if not self.angles_deg:
            raise ValueError("angles_deg must hold at least one ring")
        if self.grid_stride < 1 or self.keep < 1 or self.rays < 1:
            raise ValueError("grid_stride, keep and rays must be >= 1")
        if not self.spacing_deg > 0 or not self.wide_spacing_deg > 0:
            raise ValueError("spacing_deg and wide_spacing_deg must be > 0")
        if self.steps < 0 or not self.lr > 0:
            raise ValueError(f"steps must be >= 0 and lr > 0, got {self.steps}, {self.lr}")
        if not 0 < self.accept <= 1 or not 0 < self.max_fraction <= 1:
            raise ValueError("accept and max_fraction must be in (0, 1]")


@dataclass
class ReregisterReport:
    """What :func:`reregister_outliers` did.

    Attributes:
        residuals: ``(N,)`` residual of every camera before.
        outliers: indices of the cameras found above ``factor`` times the median.
        replaced: indices of the cameras given a new pose.
        before, after: residuals of the outliers before and after (equal where not replaced).
    """

    residuals: torch.Tensor
    outliers: list[int]
    replaced: list[int]
    before: list[float]
    after: list[float]


def _grid_pixels(cameras: CameraBase, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel centres ``(P, 2)`` on a regular grid and their integer ``(row, col)``."""
    dev = cameras.device
    rows = torch.arange(stride // 2, cameras.height, stride, device=dev)
    cols = torch.arange(stride // 2, cameras.width, stride, device=dev)
    rr, cc = torch.meshgrid(rows, cols, indexing="ij")
    rr, cc = rr.reshape(-1), cc.reshape(-1)
    pix = torch.stack((cc, rr), -1).to(cameras.dtype) + 0.5
    return pix, torch.stack((rr, cc), -1)


def camera_residuals(render, cameras: CameraBase, colors: torch.Tensor, stride: int = 4,
                     chunk: int = 8192) -> torch.Tensor:
    """Per-camera photometric residual: MSE over a regular pixel grid (no gradients).

    Args:
        render: ``render(origins (B, 3), directions (B, 3)) -> colours (B, 3)``.
        cameras: ``N`` cameras.
        colors: ``(N, H, W, 3)`` target images.
        stride: grid spacing in pixels.
        chunk: rays per render call.

    Returns:
        ``(N,)`` mean squared errors.
    """
    pix, rc = _grid_pixels(cameras, stride)
    n, p = len(cameras), pix.shape[0]
    index = torch.arange(n, device=pix.device).repeat_interleave(p)
    pixels = pix.repeat(n, 1)
    target = colors[index, rc[:, 0].repeat(n), rc[:, 1].repeat(n)]
    out = []
    with torch.no_grad():
        for s in range(0, n * p, chunk):
            o, d = cameras.rays(pixels[s:s + chunk], index=index[s:s + chunk])
            out.append(render(o, d))
    err = (torch.cat(out) - target).square().mean(-1)
    return err.reshape(n, p).mean(-1)


def focus_point(cam_from_world: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The point nearest to all view axes ``(3,)`` (least squares) and how well they meet.

    For an object-centred capture the cameras' optical axes pass near the object's centre;
    the point minimising the summed squared distances to the axes estimates it.

    Args:
        cam_from_world: ``(N, 4, 4)`` cameras.

    Returns:
        ``(point, rms)``: the point and the root-mean-square distance of the axes from it
        (scene units; ``inf`` when the axes are all parallel).

    Examples:
        >>> from torchcam3d.cameras.transforms import look_at_cam_from_world
        >>> eyes = torch.tensor([[4.0, 0, 0], [0, 4, 0], [0, 0, 4]])
        >>> ups = torch.tensor([[0, 0, 1.0], [0, 0, 1.0], [0, 1.0, 0]])
        >>> T = look_at_cam_from_world(eyes, torch.zeros(3, 3), ups)
        >>> p, rms = focus_point(T)
        >>> bool(p.abs().max() < 1e-5), rms < 1e-5
        (True, True)
    """
    R, t = cam_from_world[:, :3, :3].double(), cam_from_world[:, :3, 3].double()
    c = -(R.transpose(1, 2) @ t.unsqueeze(-1)).squeeze(-1)
    z = R[:, 2]
    P = torch.eye(3, dtype=torch.float64, device=c.device) - z.unsqueeze(-1) * z.unsqueeze(-2)
    A, b = P.sum(0), (P @ c.unsqueeze(-1)).sum(0).squeeze(-1)
    if float(torch.linalg.cond(A)) > 1e6:
        return c.mean(0).to(cam_from_world.dtype), math.inf
    point = torch.linalg.solve(A, b)
    dist = (P @ (point - c).unsqueeze(-1)).squeeze(-1).norm(dim=-1)
    return point.to(cam_from_world.dtype), float(dist.square().mean().sqrt())


def look_at_hypotheses(cam_from_world: torch.Tensor, focus: torch.Tensor, radius: float,
                       angles_deg=(8.0, 16.0, 24.0, 32.0, 40.0), spacing_deg: float = 8.0,
                       roll_deg=(15.0,)) -> torch.Tensor:
    """Poses looking at ``focus`` from a sphere of ``radius`` about it, around a camera.

    The camera centres lie on rings about the direction from ``focus`` to the camera's
    current centre, at the given angles (plus that direction itself), about ``spacing_deg``
    apart along each ring; every hypothesis looks at ``focus``, its image ``y`` axis as near
    the current one as the new view direction allows, and is repeated rolled by each of
    ``+-roll_deg`` about its view axis. The first hypothesis is ``cam_from_world`` itself.

    Args:
        cam_from_world: ``(4, 4)`` the camera's current pose.
        focus: ``(3,)`` the point the capture looks at (:func:`focus_point`).
        radius: distance of the hypotheses from ``focus``.

    Returns:
        ``(H, 4, 4)`` poses.

    Examples:
        >>> T = torch.eye(4); T[2, 3] = 4.0  # at (0, 0, -4), looking at the origin
        >>> H = look_at_hypotheses(T, torch.zeros(3), 4.0, (), 8.0, ())
        >>> H.shape, bool(torch.allclose(H[1], T, atol=1e-6))
        (torch.Size([2, 4, 4]), True)
    """
    like = dict(dtype=cam_from_world.dtype, device=cam_from_world.device)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    center = -(R.T @ t)
    d0 = center - focus
    d0 = d0 / d0.norm().clamp_min(1e-12)
    # two unit vectors perpendicular to d0
    helper = R[0] if float((R[0] @ d0).abs()) < 0.9 else R[1]
    e1 = helper - (helper @ d0) * d0
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(d0, e1)
    dirs = [d0]
    for angle in angles_deg:
        a = math.radians(angle)
        n = max(4, round(2 * math.pi * angle / spacing_deg))
        for k in range(n):
            phi = 2 * math.pi * k / n
            dirs.append(math.cos(a) * d0 + math.sin(a) * (math.cos(phi) * e1 + math.sin(phi) * e2))
    d = torch.stack(dirs)  # (M, 3)
    centers = focus + radius * d
    z = -d  # look at the focus
    x = torch.linalg.cross(R[1].expand_as(z), z)
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    y = torch.linalg.cross(z, x)
    rolls = [0.0] + [s * math.radians(r) for r in roll_deg for s in (1.0, -1.0)]
    poses = [cam_from_world]
    for roll in rolls:
        cr, sr = math.cos(roll), math.sin(roll)
        xr, yr = cr * x + sr * y, -sr * x + cr * y
        Rh = torch.stack((xr, yr, z), dim=-2)  # rows: the camera axes in world coordinates
        T = torch.zeros(len(d), 4, 4, **like)
        T[:, :3, :3] = Rh
        T[:, :3, 3] = -(Rh @ centers.unsqueeze(-1)).squeeze(-1)
        T[:, 3, 3] = 1
        poses.extend(T.unbind(0))
    return torch.stack(poses)


def _hypothesis_cameras(cameras: CameraBase, i: int, poses: torch.Tensor) -> CameraBase:
    """Camera ``i``'s intrinsics at ``poses (H, 4, 4)``, pose residual learnable (world frame)."""
    return cameras.at_poses(poses.detach(), view=i, learn_pose=True, pose_frame="world")


def _score(render, cams: CameraBase, pix: torch.Tensor, target: torch.Tensor,
           chunk: int = 8192) -> torch.Tensor:
    """``(H,)`` MSE of each camera of ``cams`` on pixels ``pix (P, 2)`` against ``target``."""
    with torch.no_grad():
        o, d = cams.rays(pix)  # (H, P, 3)
        o, d = o.reshape(-1, 3), d.reshape(-1, 3)
        color = torch.cat([render(o[s:s + chunk], d[s:s + chunk])
                           for s in range(0, o.shape[0], chunk)])
    return (color.reshape(len(cams), -1, 3) - target).square().mean((-1, -2))


def _refine(render, cams: CameraBase, colors_i: torch.Tensor, cfg: ReregisterConfig,
            generator: torch.Generator) -> None:
    """Pose-only photometric refinement of every camera of ``cams`` (in place)."""
    h, w = cams.height, cams.width
    adam = torch.optim.Adam([cams.delta], lr=cfg.lr)
    for _ in range(cfg.steps):
        row = torch.randint(0, h, (cfg.rays,), generator=generator, device=generator.device)
        col = torch.randint(0, w, (cfg.rays,), generator=generator, device=generator.device)
        pix = torch.stack((col, row), -1).to(cams.dtype) + 0.5
        o, d = cams.rays(pix)
        color = render(o.reshape(-1, 3), d.reshape(-1, 3)).reshape(*o.shape[:2], 3)
        loss = (color - colors_i[row, col]).square().mean()
        adam.zero_grad()
        loss.backward()
        adam.step()


def _search(render, cameras: CameraBase, i: int, hyp: torch.Tensor, pix: torch.Tensor,
            target: torch.Tensor, colors_i: torch.Tensor, cfg: ReregisterConfig,
            generator: torch.Generator) -> tuple[float, torch.Tensor, float]:
    """Score hypotheses ``hyp (H, 4, 4)`` of camera ``i`` (``hyp[0]`` its current pose), refine
    the best ``cfg.keep`` (the current pose always among them); returns the best refined
    residual, its pose and the current pose's residual."""
    cams = _hypothesis_cameras(cameras, i, hyp)
    scores = _score(render, cams, pix, target)
    top = torch.argsort(scores)[:cfg.keep]
    if not bool((top == 0).any()):  # the current pose is always refined as well
        top = torch.cat((torch.zeros(1, dtype=top.dtype, device=top.device), top[:-1]))
    cams = _hypothesis_cameras(cameras, i, hyp[top])
    _refine(render, cams, colors_i, cfg, generator)
    refined = _score(render, cams, pix, target)
    best = int(torch.argmin(refined))
    return float(refined[best]), cams.cam_from_world[best].detach(), float(scores[0])


def reregister_outliers(render, cameras: CameraBase, colors: torch.Tensor,
                        parameters, pose_optimizer: torch.optim.Optimizer | None,
                        cfg: ReregisterConfig, generator: torch.Generator) -> ReregisterReport:
    """Find the cameras with outlying photometric residuals and re-register them.

    Args:
        render: ``render(origins (B, 3), directions (B, 3)) -> colours (B, 3)`` through the
            current scene (with the scene's own stochasticity turned off).
        cameras: the training cameras; their ``delta`` rows of replaced cameras are set so
            that ``cameras.cam_from_world[i]`` is the new pose.
        colors: ``(N, H, W, 3)`` target images.
        parameters: the scene's parameters (frozen during the search, restored after).
        pose_optimizer: the optimiser holding ``cameras.delta``; the Adam moments of replaced
            rows are reset (``None``: nothing to reset).
        cfg: :class:`ReregisterConfig`.
        generator: random source of the refinement rays, on the cameras' device.

    Returns:
        :class:`ReregisterReport`.
    """
    with frozen(parameters):
        res = camera_residuals(render, cameras, colors, cfg.grid_stride)
        median = res.median()
        order = torch.argsort(res, descending=True)
        limit = max(1, int(cfg.max_fraction * len(cameras)))
        bar = max(cfg.factor * float(median), cfg.min_residual)
        outliers = [int(i) for i in order[:limit] if float(res[i]) > bar]
        poses = cameras.cam_from_world.detach()
        inliers = torch.ones(len(cameras), dtype=torch.bool, device=poses.device)
        inliers[outliers] = False
        focus, rms = focus_point(poses[inliers])
        if rms > cfg.max_focus_rms:
            outliers = []  # not an object-centred capture: no hypotheses to try
        centers = cameras.centers.detach()
        radius = float((centers[inliers] - focus).norm(dim=-1).median())
        pix, rc = _grid_pixels(cameras, cfg.grid_stride)
        searches = [(cfg.angles_deg, cfg.spacing_deg, cfg.roll_deg)]
        if cfg.wide_angles_deg:
            searches.append((cfg.wide_angles_deg, cfg.wide_spacing_deg, ()))
        replaced, before, after = [], [], []
        for i in outliers:
            target = colors[i, rc[:, 0], rc[:, 1]]
            old, found = None, None
            for angles, spacing, rolls in searches:
                hyp = look_at_hypotheses(poses[i], focus, radius, angles, spacing, rolls)
                score, pose, current = _search(render, cameras, i, hyp, pix, target, colors[i],
                                               cfg, generator)
                old = current if old is None else old  # the current pose's residual
                if score < cfg.accept * old:
                    found = score, pose
                    break
            before.append(old)
            if found is not None:
                _set_pose(cameras, i, found[1], pose_optimizer)
                replaced.append(i)
            after.append(old if found is None else found[0])
    return ReregisterReport(res, outliers, replaced, before, after)


def _set_pose(cameras: CameraBase, i: int, target: torch.Tensor,
              optimizer: torch.optim.Optimizer | None) -> None:
    """Set ``cameras.delta[i]`` so that camera ``i`` is at ``target (4, 4)``; reset the Adam
    momentum of that row (the direction it held belongs to the old basin)."""
    with torch.no_grad():
        cameras.delta[i] = _pose_delta_reaching(cameras.init_cam_from_world[i], target,
                                                cameras.pose_frame, cameras.pose_pivot)
    if optimizer is not None:
        state = optimizer.state.get(cameras.delta, {})
        if "exp_avg" in state:
            state["exp_avg"][i] = 0
