"""Point primitives for tests, demos and calibration targets: planar grids, cubes, boards.

All return ``(N, 3)`` points (shapes last, no 3xN columns) in the object frame, optionally
mapped by ``world_from_object (4, 4)``.
"""

from __future__ import annotations

import torch

from .._checks import check_shape

__all__ = ["mkgrid", "mkcube", "cube_edges", "chessboard_points"]


def _place(points: torch.Tensor, world_from_object: torch.Tensor | None) -> torch.Tensor:
    if world_from_object is None:
        return points
    check_shape(world_from_object, (4, 4), "world_from_object")
    if world_from_object.device != points.device or world_from_object.dtype != points.dtype:
        raise ValueError(
            f"world_from_object has dtype {world_from_object.dtype} on "
            f"{world_from_object.device} but dtype= / device= ask for {points.dtype} on "
            f"{points.device}; torchcam3d never casts silently, convert one of them explicitly")
    return points @ world_from_object[:3, :3].T + world_from_object[:3, 3]


def mkgrid(
    n: int | tuple[int, int] = 2,
    side: float | tuple[float, float] = 1.0,
    *,
    world_from_object: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Planar ``nx x ny`` grid of side ``side`` centred at the origin in the z = 0 plane.

    The points of machinevisiontoolbox's ``mkgrid``, as rows (x varies slowest).

    Returns:
        ``(nx * ny, 3)``.

    Examples:
        >>> mkgrid(2, 1.0).tolist()
        [[-0.5, -0.5, 0.0], [-0.5, 0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0]]
    """
    if dtype is None:
        dtype = torch.get_default_dtype()
    nx, ny = (n, n) if isinstance(n, int) else n
    sx, sy = (side, side) if isinstance(side, (int, float)) else side
    if nx < 2 or ny < 2:
        raise ValueError(f"a grid needs at least 2 points per side, got {(nx, ny)}")
    x = torch.linspace(-sx / 2, sx / 2, nx, dtype=dtype, device=device)
    y = torch.linspace(-sy / 2, sy / 2, ny, dtype=dtype, device=device)
    X, Y = torch.meshgrid(x, y, indexing="ij")
    P = torch.stack([X.reshape(-1), Y.reshape(-1), torch.zeros_like(X).reshape(-1)], -1)
    return _place(P, world_from_object)


def mkcube(
    side: float = 1.0,
    *,
    world_from_object: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The 8 vertices of an axis-aligned cube of edge ``side`` centred at the origin.

    Returns:
        ``(8, 3)``; see :func:`cube_edges` for the 12 edges as vertex index pairs.

    Examples:
        >>> mkcube(2.0)[0].tolist()
        [-1.0, -1.0, -1.0]
    """
    s = side / 2
    v = (
        torch.tensor(
            [
                [-1, -1, -1],
                [-1, -1, 1],
                [-1, 1, -1],
                [-1, 1, 1],
                [1, -1, -1],
                [1, -1, 1],
                [1, 1, -1],
                [1, 1, 1],
            ],
            dtype=dtype,
            device=device,
        )
        * s
    )
    return _place(v, world_from_object)


def cube_edges() -> torch.Tensor:
    """``(12, 2)`` vertex-index pairs of the edges of :func:`mkcube`'s cube.

    Examples:
        >>> cube_edges().shape
        torch.Size([12, 2])
    """
    e = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return torch.tensor(e, dtype=torch.long)


def chessboard_points(
    columns: int,
    rows: int,
    square: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Inner-corner positions of a chessboard in its own frame (z = 0), OpenCV's order.

    Point ``k = r * columns + c`` is ``(c * square, r * square, 0)``, matching the corner order
    of ``cv2.findChessboardCorners`` with ``pattern_size = (columns, rows)``.

    Returns:
        ``(rows * columns, 3)``.

    Examples:
        >>> chessboard_points(3, 2, 0.5)[:4].tolist()
        [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.5, 0.0]]
    """
    if columns < 2 or rows < 2:
        raise ValueError(f"a chessboard needs at least 2x2 inner corners, got {columns}x{rows}")
    if not square > 0:
        raise ValueError(f"square size must be positive, got {square}")
    r, c = torch.meshgrid(
        torch.arange(rows, dtype=dtype, device=device),
        torch.arange(columns, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack(
        [
            c.reshape(-1) * square,
            r.reshape(-1) * square,
            torch.zeros(rows * columns, dtype=dtype, device=device),
        ],
        -1,
    )
