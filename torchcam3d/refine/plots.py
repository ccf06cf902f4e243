"""PNG figures of refinement runs (matplotlib, Agg backend): error curves, cameras, renders."""

from __future__ import annotations

from pathlib import Path

import torch

from .._checks import check_shape
from ..lie import se3_inverse

__all__ = ["plot_history", "plot_cameras", "plot_views", "plot_planar", "frustum_segments"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(history: list[dict], keys: list[str], path: str | Path, title: str) -> None:
    """Curves of ``history[i][key]`` against ``history[i]['iteration']``, one panel per key."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(keys), figsize=(4.5 * len(keys), 3.5))
    axes = [axes] if len(keys) == 1 else axes
    its = [h["iteration"] for h in history]
    for ax, key in zip(axes, keys, strict=True):
        ax.semilogy(its, [max(h[key], 1e-6) for h in history])
        ax.set_xlabel("iteration")
        ax.set_ylabel(key)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def frustum_segments(cam_from_world: torch.Tensor, size: float) -> torch.Tensor:
    """Line segments of camera frustums in the world frame, for drawing.

    Cameras follow the OpenCV convention (+z forward). Per camera: the 4 edges from the centre
    to the corners of a rectangle at depth ``size`` (half-width ``size / 1.5``), then the 4
    edges of that rectangle.

    Args:
        cam_from_world: ``(N, 4, 4)`` rigid world-to-camera transforms.
        size: depth of the rectangle in world units (> 0).

    Returns:
        ``(N * 8, 2, 3)`` float64 segment end points in the world frame.

    Raises:
        ShapeError: if ``cam_from_world`` is not ``(N, 4, 4)``.
        ValueError: if ``size`` is not positive.
    """
    check_shape(cam_from_world, ("N", 4, 4), "cam_from_world")
    if not size > 0:
        raise ValueError(f"size must be positive, got {size}")
    world_from_cam = se3_inverse(cam_from_world.double())
    corners = torch.tensor([[-1, -1, 1.5], [1, -1, 1.5], [1, 1, 1.5], [-1, 1, 1.5]],
                           dtype=torch.float64) * size / 1.5
    rot, centre = world_from_cam[:, :3, :3], world_from_cam[:, None, :3, 3]  # (N, 1, 3)
    w = corners @ rot.transpose(-1, -2) + centre  # (N, 4, 3)
    rays = torch.stack((centre.expand_as(w), w), dim=2)  # (N, 4, 2, 3)
    rims = torch.stack((w, w.roll(-1, dims=1)), dim=2)
    return torch.cat((rays, rims), dim=1).reshape(-1, 2, 3)


def _frustums(ax, cam_from_world: torch.Tensor, color: str, label: str, size: float):
    """Draw the frustums as one line collection (one artist: fast for hundreds of cameras)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    segments = frustum_segments(cam_from_world, size)
    ax.add_collection3d(Line3DCollection(segments.numpy(), colors=color, linewidths=0.6,
                                         label=label))
    return segments


def plot_cameras(true: torch.Tensor, before: torch.Tensor, after: torch.Tensor,
                 path: str | Path, size: float = 0.3) -> None:
    """Frustums of the true cameras with the aligned initial and final estimates."""
    plt = _plt()
    fig = plt.figure(figsize=(10, 5))
    for i, (est, name) in enumerate(((before, "initial (aligned)"), (after, "refined (aligned)"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.computed_zorder = False  # in the order drawn: the estimates over the truth
        points = torch.cat((_frustums(ax, true, "tab:blue", "true", size),
                            _frustums(ax, est, "tab:red", name, size))).reshape(-1, 3)
        lo, hi = points.min(0).values, points.max(0).values  # collections do not autoscale
        ax.auto_scale_xyz(*zip(lo.tolist(), hi.tolist(), strict=True))
        ax.set_title(name)
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _img(x: torch.Tensor):
    return x.detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy()


def plot_views(renders: torch.Tensor, truth: torch.Tensor, path: str | Path,
               max_views: int = 5) -> None:
    """Rendered (top) against true (bottom) views, ``(V, 3, H, W)`` each."""
    plt = _plt()
    v = min(max_views, renders.shape[0])
    fig, axes = plt.subplots(2, v, figsize=(2.2 * v, 4.6), squeeze=False)
    for j in range(v):
        axes[0][j].imshow(_img(renders[j]))
        axes[1][j].imshow(_img(truth[j]))
        for a in (axes[0][j], axes[1][j]):
            a.axis("off")
    axes[0][0].set_title("rendered", fontsize=8, loc="left")
    axes[1][0].set_title("true", fontsize=8, loc="left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_planar(image: torch.Tensor, corners_true, corners_est, pred: torch.Tensor,
                truth: torch.Tensor, path: str | Path) -> None:
    """The image with true (blue) and estimated (red) patch outlines, and the patches."""
    plt = _plt()
    n = pred.shape[0]
    fig = plt.figure(figsize=(3 * n, 7))
    ax = fig.add_subplot(2, 1, 1)
    ax.imshow(_img(image))
    for ct, ce in zip(corners_true, corners_est, strict=True):
        for c, col in ((ct, "tab:blue"), (ce, "tab:red")):
            xs = [p[0] for p in c] + [c[0][0]]
            ys = [p[1] for p in c] + [c[0][1]]
            ax.plot(xs, ys, color=col, lw=1)
    ax.axis("off")
    for j in range(n):
        a = fig.add_subplot(4, n, 2 * n + j + 1)
        a.imshow(pred[j].clamp(0, 1).numpy())
        a.axis("off")
        b = fig.add_subplot(4, n, 3 * n + j + 1)
        b.imshow(truth[j].clamp(0, 1).numpy())
        b.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
