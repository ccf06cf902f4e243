"""The ``plot_*`` family (machinevisiontoolbox's ``CentralCamera.plot*`` in torchcam3d terms).

A *virtual image plane* is a 2D matplotlib axes showing the image rectangle ``[0, width] x
[0, height]`` in torchcam3d pixels (origin at the top-left corner, v pointing down).  Cameras
are given either as a camera module (``.K``, ``.cam_from_world``, ``.height``, ``.width``) or
as ``K (3, 3)`` / ``cam_from_world (4, 4)`` tensors with ``height=``, ``width=``.
"""

from __future__ import annotations

import torch

from ..geometry.camera_matrix import camera_matrix, project_points
from ..geometry.lines import project_line

__all__ = [
    "plot_camera",
    "plot_image_plane",
    "plot_point",
    "plot_line2",
    "plot_line3",
    "plot_epiline",
    "plot_wireframe",
    "plot_flowfield",
    "plot_reprojection_errors",
]


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _camera(camera=None, K=None, cam_from_world=None, height=None, width=None, index: int = 0):
    if camera is not None:
        K = camera.K[index]
        cam_from_world = camera.cam_from_world[index]
        height, width = camera.height, camera.width
    if K is None:
        raise ValueError("give a camera module or K (and cam_from_world)")
    if cam_from_world is None:
        cam_from_world = torch.eye(4, dtype=K.dtype, device=K.device)
    if height is None or width is None:
        raise ValueError("height= and width= are needed without a camera module")
    return K.detach().cpu(), cam_from_world.detach().cpu(), int(height), int(width)


def _plane(camera, K, cam_from_world, height, width, ax):
    """:func:`_camera`, and ``ax`` or a new virtual image plane of that camera."""
    Kc, T, h, w = _camera(camera, K, cam_from_world, height, width)
    ax = ax if ax is not None else plot_image_plane(K=Kc, cam_from_world=T, height=h, width=w)
    return Kc, T, h, w, ax


def _visible_pixels(P: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Pixels of ``points (N, 3)`` under the camera matrix ``P``; NaN (not drawn) behind it."""
    pix, depth = project_points(P, points)
    return torch.where((depth > 0).unsqueeze(-1), pix, torch.full_like(pix, float("nan")))


def plot_image_plane(
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    title: str | None = None,
):
    """A virtual image plane: axes with the image rectangle, v axis pointing down.

    Returns:
        the matplotlib axes.
    """
    plt = _plt()
    _, _, h, w = _camera(camera, K, cam_from_world, height, width)
    if ax is None:
        _, ax = plt.subplots()
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (pixels)")
    ax.set_ylabel("v (pixels)")
    ax.plot([0, w, w, 0, 0], [0, 0, h, h, 0], "k-", lw=0.8)
    if title:
        ax.set_title(title)
    return ax


def plot_point(
    points: torch.Tensor,
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    fmt: str = "o",
    **kwargs,
):
    """Plot ``points``: ``(N, 3)`` world points (projected) or ``(N, 2)`` pixels, on the virtual
    image plane.  Points behind the camera are not drawn.  Returns ``(axes, pixels (N, 2))``."""
    Kc, T, h, w, ax = _plane(camera, K, cam_from_world, height, width, ax)
    pts = points.detach().cpu().to(Kc.dtype)
    if pts.shape[-1] == 3:
        pix = _visible_pixels(camera_matrix(Kc, T), pts)
    else:
        pix = pts
    ax.plot(pix[:, 0].numpy(), pix[:, 1].numpy(), fmt, **kwargs)
    return ax, pix


def _clip_line(line: torch.Tensor, h: int, w: int):
    a, b, c = (float(x) for x in line)
    pts = []
    if abs(b) > 1e-12:
        for u in (0.0, float(w)):
            v = -(a * u + c) / b
            if 0 <= v <= h:
                pts.append((u, v))
    if abs(a) > 1e-12:
        for v in (0.0, float(h)):
            u = -(b * v + c) / a
            if 0 <= u <= w:
                pts.append((u, v))
    return pts[:2] if len(pts) >= 2 else None


def plot_line2(
    lines: torch.Tensor,
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    fmt: str = "-",
    **kwargs,
):
    """Plot homogeneous image lines ``(N, 3)`` or ``(3,)`` (``a u + b v + c = 0``), clipped to the
    image.  Returns the axes."""
    Kc, T, h, w, ax = _plane(camera, K, cam_from_world, height, width, ax)
    for line in lines.detach().cpu().reshape(-1, 3):
        seg = _clip_line(line, h, w)
        if seg is not None:
            ax.plot([seg[0][0], seg[1][0]], [seg[0][1], seg[1][1]], fmt, **kwargs)
    return ax


def plot_line3(
    lines: torch.Tensor,
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    fmt: str = "-",
    **kwargs,
):
    """Project Plücker lines ``(N, 6)`` and plot them on the virtual image plane."""
    Kc, T, h, w = _camera(camera, K, cam_from_world, height, width)
    img_lines = project_line(Kc, T, lines.detach().cpu().to(Kc.dtype).reshape(-1, 6))
    return plot_line2(
        img_lines, K=Kc, cam_from_world=T, height=h, width=w, ax=ax, fmt=fmt, **kwargs
    )


def plot_epiline(
    F: torch.Tensor,
    points1: torch.Tensor,
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    fmt: str = "-",
    **kwargs,
):
    """Plot the epipolar lines ``F x1`` of pixels ``points1 (N, 2)`` (image 1) in image 2."""
    from ..geometry.epipolar import epipolar_lines

    lines = epipolar_lines(F.detach().cpu(), points1.detach().cpu().to(F.dtype))
    return plot_line2(
        lines,
        camera,
        K=K,
        cam_from_world=cam_from_world,
        height=height,
        width=width,
        ax=ax,
        fmt=fmt,
        **kwargs,
    )


def plot_wireframe(
    points_world: torch.Tensor,
    edges: torch.Tensor,
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    fmt: str = "-",
    steps: int = 21,
    **kwargs,
):
    """Project the edges ``(E, 2)`` (vertex indices) of a wireframe with vertices ``(V, 3)``; each
    edge is sampled at ``steps`` points so that edges crossing behind the camera are cut."""
    Kc, T, h, w, ax = _plane(camera, K, cam_from_world, height, width, ax)
    P = camera_matrix(Kc, T)
    X = points_world.detach().cpu().to(Kc.dtype)
    s = torch.linspace(0, 1, steps, dtype=Kc.dtype)
    for i, j in edges.tolist():
        seg = X[i] + s[:, None] * (X[j] - X[i])
        pix = _visible_pixels(P, seg)
        ax.plot(pix[:, 0].numpy(), pix[:, 1].numpy(), fmt, **kwargs)
    return ax


def plot_camera(
    camera=None,
    *,
    K=None,
    cam_from_world=None,
    height=None,
    width=None,
    ax=None,
    scale: float = 1.0,
    color: str = "r",
    label: str | None = None,
):
    """Draw camera frustums in a 3D axes (all cameras of a module, or one given by tensors).

    The frustum apex is the camera centre; its far face is the image rectangle unprojected to
    depth ``scale``.  Returns the 3D axes.
    """
    plt = _plt()
    if ax is None:
        fig = plt.figure()
        ax = fig.add_subplot(projection="3d")
    n = len(camera) if camera is not None else 1
    for i in range(n):
        Kc, T, h, w = _camera(camera, K, cam_from_world, height, width, index=i)
        corners = torch.tensor([[0.0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=Kc.dtype)
        rays = corners @ torch.linalg.inv(Kc).T * scale  # camera frame, depth = scale
        world_from_cam = torch.linalg.inv(T)
        pts = rays @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        c = world_from_cam[:3, 3]
        for k in range(4):
            ax.plot(*zip(c.tolist(), pts[k].tolist(), strict=True), color=color)
            ax.plot(*zip(pts[k].tolist(), pts[(k + 1) % 4].tolist(), strict=True), color=color)
        if label:
            ax.text(*c.tolist(), label if n == 1 else f"{label}{i}")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    return ax


def plot_flowfield(
    pixels: torch.Tensor, flow: torch.Tensor, *, height: int, width: int, ax=None, **kwargs
):
    """Quiver plot of an optical flow field (see :func:`torchcam3d.geometry.flowfield`)."""
    ax = ax if ax is not None else plot_image_plane(K=torch.eye(3), height=height, width=width)
    p, f = pixels.detach().cpu(), flow.detach().cpu()
    ax.quiver(
        p[:, 0].numpy(), p[:, 1].numpy(), f[:, 0].numpy(), f[:, 1].numpy(), angles="xy", **kwargs
    )
    return ax


def plot_reprojection_errors(
    errors: list[torch.Tensor], *, path=None, title: str = "reprojection errors"
):
    """Figure with the residual scatter (all views) and the per-view RMS bars.

    Args:
        errors: per view ``(M_v, 2)`` residuals in pixels (``CalibrationResult.errors``).
        path: if given, save the figure there (PNG) and close it.

    Returns:
        the matplotlib figure (``None`` when saved and closed).
    """
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for v, e in enumerate(errors):
        e = e.detach().cpu()
        a1.scatter(e[:, 0].numpy(), e[:, 1].numpy(), s=4, label=str(v))
    a1.set_xlabel("du (px)")
    a1.set_ylabel("dv (px)")
    a1.set_aspect("equal")
    a1.set_title(title)
    rms = [float(e.detach().pow(2).sum(-1).mean().sqrt()) for e in errors]
    a2.bar(range(len(rms)), rms)
    a2.set_xlabel("view")
    a2.set_ylabel("RMS (px)")
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return None
    return fig
