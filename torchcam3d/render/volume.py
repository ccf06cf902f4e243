"""Volume rendering along rays: NeRF's quadrature of the emission-absorption model.

For sorted samples ``t_1 < ... < t_S`` in ``[near, far]`` along a ray ``o + t d`` (``d`` a
unit vector, so ``t`` is in scene units), each sample owns the interval between the midpoints
to its neighbours (the first starts at ``near``, the last ends at ``far``), of length
``delta_i``. With density ``sigma_i`` and colour ``c_i`` at the sample (Max 1995; NeRF eq. 3):

    alpha_i = 1 - exp(-sigma_i delta_i),  T_i = prod_{j<i} (1 - alpha_j),  w_i = T_i alpha_i,
    colour = sum_i w_i c_i + (1 - sum_i w_i) background,  depth = sum_i w_i t_i.

For samples at bin centres this is exact for a density that is constant in each bin.

Forward-facing scenes (LLFF) reach to infinity. With ``spacing="disparity"`` the samples are
uniform in inverse depth between ``1 / near`` and ``1 / far`` (``far`` may be ``inf``), and the
quadrature runs in the normalised disparity coordinate ``s`` in ``[0, 1]`` (``delta_i`` are
intervals of ``s``, so the density is per unit of ``s``, as NeRF's NDC rays integrate in NDC
depth): the infinite last interval of a world-space quadrature never appears.
Stratified sampling draws one uniform sample per bin (NeRF eq. 2); importance resampling
(NeRF sec. 5.2) draws extra samples from the piecewise-constant pdf of the first pass's
weights and renders all samples together with the same field.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .._checks import (
    ShapeError,
    broadcast_batch,
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
)

__all__ = ["VolumeRender", "render_rays", "sample_along_rays", "composite"]


class VolumeRender(NamedTuple):
    """Result of :func:`render_rays`.

    Attributes:
        color: ``(..., 3)`` composited colour (background included).
        depth: ``(...)`` expected termination distance ``sum w_i t_i`` (scene units, along the
            unit direction); 0 where the ray sees only background.
        opacity: ``(...)`` accumulated weight ``sum w_i`` in ``[0, 1]``.
        weights: ``(..., S)`` per-sample weights ``w_i``.
        t: ``(..., S)`` sample distances.
    """

    color: torch.Tensor
    depth: torch.Tensor
    opacity: torch.Tensor
    weights: torch.Tensor
    t: torch.Tensor


def sample_along_rays(
    shape: tuple[int, ...],
    near: float,
    far: float,
    num_samples: int,
    *,
    stratified: bool,
    dtype: torch.dtype,
    device: torch.device,
    generator: torch.Generator | None = None,
    uniform: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(*shape, num_samples)`` distances: bin centres, or one uniform draw per bin.

    ``uniform`` ``(*shape, num_samples)`` in ``[0, 1)`` replaces the stratified draw (callers
    that shard a batch across processes draw the whole batch's numbers once).

    Examples:
        >>> sample_along_rays((1,), 2.0, 6.0, 4, stratified=False, dtype=torch.float32,
        ...                   device=torch.device("cpu"))
        tensor([[2.5000, 3.5000, 4.5000, 5.5000]])
    """
    step = (far - near) / num_samples
    idx = torch.arange(num_samples, dtype=dtype, device=device)
    if stratified and uniform is not None:
        if not isinstance(uniform, torch.Tensor) or tuple(uniform.shape) != (*shape, num_samples):
            got = tuple(uniform.shape) if isinstance(uniform, torch.Tensor) else type(uniform)
            raise ShapeError(f"uniform has shape {got}, expected {(*shape, num_samples)}")
        check_floating(uniform, "uniform")
        u = uniform.to(device=device, dtype=dtype)  # drawn where the generator lives
    elif stratified:
        u = torch.rand(*shape, num_samples, dtype=dtype, generator=generator)
        u = u.to(device)
    else:
        u = torch.full((*shape, num_samples), 0.5, dtype=dtype, device=device)
    return near + (idx + u) * step


def _intervals(t: torch.Tensor, near: float, far: float) -> torch.Tensor:
    mid = (t[..., 1:] + t[..., :-1]) / 2
    lo = torch.cat((torch.full_like(t[..., :1], near), mid), dim=-1)
    hi = torch.cat((mid, torch.full_like(t[..., :1], far)), dim=-1)
    return hi - lo


def composite(
    rgb: torch.Tensor, density: torch.Tensor, t: torch.Tensor, near: float, far: float,
    background: torch.Tensor | float | None,
) -> VolumeRender:
    """Quadrature of the volume rendering integral for given samples.

    Args:
        rgb: ``(..., S, 3)`` sample colours.
        density: ``(..., S)`` non-negative densities (inverse scene units).
        t: ``(..., S)`` sorted sample distances in ``[near, far]``.
        near, far: integration range.
        background: colour behind the volume: a float, a ``(3,)`` tensor, or ``None`` (black,
            i.e. no background term).

    Returns:
        :class:`VolumeRender`.

    Examples:
        >>> t = torch.tensor([[1.5]]); out = composite(torch.ones(1, 1, 3), torch.tensor([[0.0]]),
        ...                                            t, 1.0, 2.0, 1.0)
        >>> out.color, out.opacity
        (tensor([[1., 1., 1.]]), tensor([0.]))
    """
    sizes = check_shape(rgb, ("...", "S", 3), "rgb")
    for name, x in (("density", density), ("t", t)):
        try:
            check_shape(x, ("...", sizes["S"]), name)
        except ShapeError as e:
            raise ShapeError(f"{e} (S = {sizes['S']} samples of rgb)") from None
    for name, x in (("rgb", rgb), ("density", density), ("t", t)):
        check_floating(x, name)
    check_same_device_dtype(("rgb", rgb), ("density", density), ("t", t))
    broadcast_batch(("rgb", rgb.shape[:-2]), ("density", density.shape[:-1]),
                    ("t", t.shape[:-1]))
    delta = _intervals(t, near, far)
    alpha = 1 - torch.exp(-density * delta)  # (..., S)
    # T_i = exp(-sum_{j<i} sigma_j delta_j): exclusive cumulative sum, stable and differentiable.
    tau = density * delta
    trans = torch.exp(-(torch.cumsum(tau, dim=-1) - tau))
    weights = trans * alpha
    opacity = weights.sum(-1)
    color = (weights.unsqueeze(-1) * rgb).sum(-2)
    if background is not None:
        color = color + (1 - opacity).unsqueeze(-1) * torch.as_tensor(
            background, dtype=color.dtype, device=color.device)
    depth = (weights * t).sum(-1)
    return VolumeRender(color, depth, opacity, weights, t)


def _importance(t: torch.Tensor, weights: torch.Tensor, near: float, far: float, n: int,
                generator: torch.Generator | None,
                uniform: torch.Tensor | None = None) -> torch.Tensor:
    """Inverse-CDF samples from the piecewise-constant pdf of ``weights`` over the bins."""
    mid = (t[..., 1:] + t[..., :-1]) / 2
    edges = torch.cat((torch.full_like(t[..., :1], near), mid,
                       torch.full_like(t[..., :1], far)), dim=-1)  # (..., S+1)
    # A uniform floor keeps the pdf proper on empty rays (all weights zero).
    pdf = weights.detach() + 1e-5 * weights.sum(-1, keepdim=True).detach().clamp_min(1.0)
    cdf = torch.cumsum(pdf, dim=-1)
    cdf = torch.cat((torch.zeros_like(cdf[..., :1]), cdf / cdf[..., -1:]), dim=-1)
    if uniform is None:
        u = torch.rand(*t.shape[:-1], n, dtype=t.dtype, generator=generator).to(t.device)
    elif tuple(uniform.shape) != (*t.shape[:-1], n):
        raise ShapeError(f"importance_uniform has shape {tuple(uniform.shape)}, expected "
                         f"{(*t.shape[:-1], n)}")
    else:
        u = uniform.to(device=t.device, dtype=t.dtype)
    idx = torch.searchsorted(cdf.contiguous(), u.contiguous(), right=True).clamp(1, t.shape[-1])
    c0, c1 = cdf.gather(-1, idx - 1), cdf.gather(-1, idx)
    e0, e1 = edges.gather(-1, idx - 1), edges.gather(-1, idx)
    frac = (u - c0) / (c1 - c0)  # c1 > c0: every bin has positive mass thanks to the floor
    return e0 + frac * (e1 - e0)


def render_rays(
    field,
    origins: torch.Tensor,
    directions: torch.Tensor,
    *,
    near: float,
    far: float,
    num_samples: int,
    stratified: bool = True,
    background: torch.Tensor | float | None = 1.0,
    importance_samples: int = 0,
    generator: torch.Generator | None = None,
    stratified_uniform: torch.Tensor | None = None,
    importance_uniform: torch.Tensor | None = None,
    spacing: str = "linear",
) -> VolumeRender:
    """Render rays through a radiance field.

    Args:
        field: callable ``field(points (..., S, 3), directions (..., S, 3)) -> (rgb (..., S, 3),
            density (..., S))``, e.g. :class:`torchcam3d.scene.GridField`.
        origins: ``(..., 3)`` ray origins (world frame).
        directions: ``(..., 3)`` unit ray directions (world frame).
        near, far: sampling range along the ray, scene units, ``0 <= near < far``.
        num_samples: samples per ray of the first pass.
        stratified: one uniform draw per bin (training) instead of bin centres (evaluation).
        background: background colour (float or ``(3,)``); BARF's Blender runs use white (1).
        importance_samples: extra samples per ray drawn from the first pass's weights; the
            first pass then runs without gradients and all samples are rendered together.
        generator: random generator for stratified and importance samples.
        stratified_uniform: optional ``(..., num_samples)`` numbers in ``[0, 1)`` used for the
            stratified draw instead of ``generator`` (a data-parallel run draws a whole batch's
            numbers once and gives each process its rows, so it matches one process exactly).
        importance_uniform: likewise ``(..., importance_samples)`` for importance sampling.
        spacing: ``"linear"`` (uniform in distance, density per scene unit) or ``"disparity"``
            (uniform in inverse distance, density per unit of normalised disparity; ``far`` may
            be ``inf``, ``near`` must be > 0).

    Returns:
        :class:`VolumeRender` with ``color (..., 3)``, ``depth (...)``, ``opacity (...)``,
        ``weights (..., S')`` and ``t (..., S')``, ``S' = num_samples + importance_samples``.

    Raises:
        ShapeError: if origins and directions are not matching ``(..., 3)``.
        ValueError: for an empty or negative range or ``num_samples < 1``.

    Examples:
        >>> field = lambda p, d: (torch.ones_like(p), torch.full(p.shape[:-1], 1e3))
        >>> out = render_rays(field, torch.zeros(2, 3), torch.tensor([[0., 0., 1.]] * 2),
        ...                   near=1.0, far=2.0, num_samples=8, stratified=False)
        >>> out.color.shape, round(float(out.opacity[0]), 4)
        (torch.Size([2, 3]), 1.0)
    """
    check_shape(origins, ("...", 3), "origins")
    check_shape(directions, ("...", 3), "directions")
    if origins.shape != directions.shape:
        raise ShapeError(f"origins {tuple(origins.shape)} and directions "
                         f"{tuple(directions.shape)} must have the same shape")
    check_floating(origins, "origins")
    check_floating(directions, "directions")
    check_same_device_dtype(("origins", origins), ("directions", directions))
    check_finite(origins, "origins")
    check_finite(directions, "directions")
    if spacing not in ("linear", "disparity"):
        raise ValueError(f"spacing must be 'linear' or 'disparity', got {spacing!r}")
    if not (0 <= near < far) or (spacing == "linear" and far == float("inf")):
        raise ValueError(f"need 0 <= near < far (far finite with linear spacing), got "
                         f"near={near}, far={far}")
    if spacing == "disparity" and near <= 0:
        raise ValueError(f"disparity spacing needs near > 0, got near={near}")
    if num_samples < 1 or importance_samples < 0:
        raise ValueError(f"need num_samples >= 1 and importance_samples >= 0, got "
                         f"{num_samples}, {importance_samples}")
    batch = origins.shape[:-1]
    # Samples and quadrature run in one variable u over [lo, hi]: the distance itself
    # (linear), or the normalised disparity s in [0, 1] mapped to distances (disparity).
    if spacing == "disparity":
        lo, hi = 0.0, 1.0
        inv_near, inv_far = 1.0 / near, 1.0 / far  # 1 / inf == 0.0

        def distance(u: torch.Tensor) -> torch.Tensor:
            # s may round to 1 in float32: depths stop at 1e4 near (NDC depth 1 - 2e-4)
            return 1.0 / (inv_near + u * (inv_far - inv_near)).clamp_min(1e-4 * inv_near)
    else:
        lo, hi, distance = near, far, None

    def evaluate(u: torch.Tensor) -> VolumeRender:
        t_ = u if distance is None else distance(u)
        points = origins.unsqueeze(-2) + t_.unsqueeze(-1) * directions.unsqueeze(-2)
        dirs = directions.unsqueeze(-2).expand_as(points)
        rgb, density = field(points, dirs)
        out = composite(rgb, density, u, lo, hi, background)
        return out if distance is None else out._replace(depth=(out.weights * t_).sum(-1), t=t_)

    u = sample_along_rays(batch, lo, hi, num_samples, stratified=stratified,
                          dtype=origins.dtype, device=origins.device, generator=generator,
                          uniform=stratified_uniform)
    if importance_samples == 0:
        return evaluate(u)
    with torch.no_grad():
        first = evaluate(u)
    u_fine = _importance(u, first.weights, lo, hi, importance_samples, generator,
                         importance_uniform)
    u_all, _ = torch.sort(torch.cat((u, u_fine), dim=-1), dim=-1)
    return evaluate(u_all.detach())
