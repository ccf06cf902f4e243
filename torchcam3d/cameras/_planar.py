"""The no-grad default path of :meth:`PinholeCamera.project` / ``unproject``: planar kernels.

When no gradient is needed (and the backend is not ``"compiled"``; the ``"native"`` backend
sends ``unproject`` to its C kernel, :func:`_unproject_native`) the camera modules compute on
*planes*: the pose transform writes ``x``, ``y``, ``z`` as three contiguous ``(N, P)``
tensors (nine ``addcmul`` passes reading the interleaved ``(P, 3)`` input once per
coordinate, instead of a ``(P, 3) @ (3, 3)`` batched GEMM whose inner size 3 runs far below
bandwidth), every later pass is a contiguous elementwise one, and the result is interleaved
once at the end.  The formulas are the same functions as the autograd path's: the fused
projection's :func:`~torchcam3d.cameras._fused.forward_planes` and the Newton solve
:func:`~torchcam3d.cameras._kernels.bc_newton` (Brown-Conrady terms of :mod:`._bc`).

Validation is folded into the kernels.  A non-finite coordinate of a point makes every
transformed coordinate of that point non-finite (``inf * 0`` is NaN), so one ``aminmax`` of
the transformed ``z`` (which the projection needs anyway to test ``z > 0``) detects NaN / inf
points; for unprojection the ``aminmax`` of the normalised pixels gives the Newton scale and
the finiteness of the pixels at once.  When such a reduction finds a non-finite value the
kernel returns ``None`` and the caller runs the checking path, which raises the documented
error naming the argument (or, for finite inputs that overflowed, computes as before).
"""

from __future__ import annotations

import torch

from .. import _native
from .._backend import get_backend
from ._bc import _bc_coeffs
from ._fused import forward_planes
from ._kernels import (
    COMPILED_NEWTON_STEPS,
    _fixed_point_start,
    _max_abs,
    bc_newton,
    compiled_kernels_enabled,
    maybe_compiled,
    narrow_start,
    undistort_planes,
)
from .distortion import _tolerances, brown_conrady_max_radius2

__all__ = ["project_planar", "unproject_planar"]

#: Newton steps at most (the same bound as :func:`~torchcam3d.cameras.brown_conrady_undistort`).
MAX_ITERATIONS = 20

#: Points per chunk: the temporaries of one chunk (a few dozen planes of 512 KiB in float32)
#: stay in the processor's cache, so the elementwise passes do not each stream the whole
#: batch through main memory.
CHUNK = 1 << 17


def _finite(t: torch.Tensor) -> bool:
    """Whether every entry is finite, in one ``aminmax`` pass."""
    lo, hi = torch.aminmax(t)
    return bool(torch.isfinite(lo) & torch.isfinite(hi))


def transform_planes(R, t, points, z_out=None) -> list[torch.Tensor]:
    """``x, y, z`` ``(N, P)`` of ``R (N, 3, 3, 1)``, ``t (N, 3, 1)`` applied to ``points (P, 3)``
    or ``(N, P, 3)`` (``z_out``: where to write ``z``).

    The input's columns are copied out once (three strided reads) and the nine
    multiply-adds run on contiguous planes.
    """
    px, py, pz = (q.contiguous() for q in points.unbind(-1))
    planes = []
    for i in range(3):
        w = torch.mul(px, R[:, i, 0], out=z_out if i == 2 else None).add_(t[:, i])
        planes.append(w.addcmul_(py, R[:, i, 1]).addcmul_(pz, R[:, i, 2]))
    return planes


def project_planar(T, points_world, intrinsics, distortion, chunk: int | None = None):
    """``(pixels (N, P, 2), depth (N, P), valid (N, P))`` or ``None`` (non-finite input).

    ``T (N, 4, 4)``, ``intrinsics (N, 1, 4)``, ``distortion (N, 1, D)`` or ``None``.
    """
    R, t = T[:, :3, :3, None], T[:, :3, 3, None]  # (N, 3, 3, 1), (N, 3, 1)
    n, p = T.shape[0], points_world.shape[-2]
    chunk = chunk or CHUNK
    like = dict(dtype=points_world.dtype, device=points_world.device)
    r2max = None
    if distortion is not None:
        r2max = brown_conrady_max_radius2(distortion)  # also checks the coefficient count
    if compiled_kernels_enabled():
        fn = maybe_compiled(_project_fused)
        pixels, depth, valid, finite = fn(points_world, R, t, intrinsics, distortion, r2max)
        return (pixels, depth, valid) if bool(finite) else None
    pixels, depth = torch.empty(n, p, 2, **like), torch.empty(n, p, **like)
    valid = torch.empty(n, p, dtype=torch.bool, device=like["device"])
    for s in range(0, p, chunk):
        e = min(s + chunk, p)
        x, y, z = transform_planes(R, t, points_world[..., s:e, :], depth[:, s:e])
        lo, hi = torch.aminmax(z)
        if not bool(torch.isfinite(lo) & torch.isfinite(hi)):
            return None
        in_front = bool(lo > 0)
        _, v, _ = forward_planes(x, y, z, intrinsics, distortion, r2max, False, pixels[:, s:e],
                                 in_front)
        valid[:, s:e] = v
    return pixels, depth, valid


def unproject_planar(T, pixels, depth, intrinsics, distortion, chunk: int | None = None):
    """``(points_world (N, P, 3), valid (N, P))`` or ``None`` (non-finite input).

    ``pixels (P, 2)`` or ``(N, P, 2)``, ``depth`` of the same batch shape.  Undistortion by
    Newton's method (:func:`~torchcam3d.cameras._kernels.bc_newton`) to the input precision's
    tolerance plus one polishing step, in float64 for float32 input (the float32 residual's
    rounding would otherwise be the largest error), from one fixed-point step and one Newton
    step in the input precision; the result is rounded once, when the points are written.
    """
    if get_backend() == "native" and pixels.device.type == "cpu":
        lib = _native.load("unproject")
        if lib is not None:
            return _unproject_native(lib, T, pixels, depth, intrinsics, distortion)
    if not compiled_kernels_enabled() and not (_finite(pixels) and _finite(depth)):
        return None
    wide = dict(dtype=torch.float64, device=pixels.device)
    T, intrinsics = T.to(**wide), intrinsics.to(**wide)
    R, t = T[:, :3, :3, None], T[:, :3, 3, None]
    n, p = T.shape[0], pixels.shape[-2]
    chunk = chunk or CHUNK
    fx, fy, cx, cy = intrinsics.unbind(-1)  # (N, 1)
    c_args = r2max = tol = tol_valid = None
    if distortion is not None:
        c_args = _bc_coeffs(distortion.to(**wide))  # (N, 1) each
        r2max = brown_conrady_max_radius2(distortion).to(**wide)
        tol, tol_valid = _tolerances(pixels)
    if compiled_kernels_enabled():
        fn = maybe_compiled(_unproject_fused)
        c_args = c_args or (None,) * 8
        points, valid, finite = fn(pixels, depth, R, t, intrinsics, *c_args, r2max,
                                   COMPILED_NEWTON_STEPS, tol_valid)
        return (points, valid) if bool(finite) else None
    points = torch.empty(n, p, 3, dtype=pixels.dtype, device=pixels.device)
    valid = torch.ones(n, p, dtype=torch.bool, device=pixels.device)
    for s in range(0, p, chunk):
        e = min(s + chunk, p)
        u, v = pixels[..., s:e, :].unbind(-1)
        x, y = torch.sub(u, cx).div_(fx), torch.sub(v, cy).div_(fy)  # float64
        if distortion is not None:
            if pixels.dtype != x.dtype:  # the first steps in the input precision
                start = narrow_start(x, y, pixels.dtype, c_args, 1)
            else:
                start = _fixed_point_start(x, y, c_args)
            x, y, valid[:, s:e] = bc_newton(
                x, y, c_args, r2max, MAX_ITERATIONS, tol, tol_valid,
                start=start, polish=True, scale=1 + _max_abs(x, y),
            )
        d = depth[..., s:e]
        dx, dy, dz = x.mul_(d).sub_(t[:, 0]), y.mul_(d).sub_(t[:, 1]), d - t[:, 2]
        for j in range(3):
            points[:, s:e, j] = (dx * R[:, 0, j]).addcmul_(dy, R[:, 1, j]).addcmul_(dz, R[:, 2, j])
    return points, valid


def _unproject_native(lib, T, pixels, depth, intrinsics, distortion):
    """:func:`unproject_planar` by the C kernel ``torchcam3d/_csrc/unproject.c`` (the same
    steps, vectorised; for float32 input the start and the first Newton steps in float, the
    stopping test and the polishing step in double), in ranges of pixels taken in turn by
    :func:`torch.get_num_threads` threads."""
    n, p = T.shape[0], pixels.shape[-2]
    wide = dict(dtype=torch.float64, device=pixels.device)
    cams = torch.zeros(n, _CAM_STRIDE, **wide)
    cams[:, 0:4] = intrinsics[:, 0].to(**wide)
    cams[:, 12] = float("inf")
    if distortion is not None:
        # (the radius scan checks the coefficient count); OpenCV's order is the kernel's
        cams[:, 12] = brown_conrady_max_radius2(distortion).to(**wide).reshape(n)
        cams[:, 4:4 + distortion.shape[-1]] = distortion[:, 0].to(**wide)
        tol, tol_valid = _tolerances(pixels)
    else:
        tol = tol_valid = 0.0
    cams[:, 13:22] = T[:, :3, :3].reshape(n, 9).to(**wide)
    cams[:, 22:25] = T[:, :3, 3].to(**wide)
    pixels, depth = pixels.contiguous(), depth.contiguous()
    shared = pixels.dim() == 2
    points = torch.empty(n, p, 3, dtype=pixels.dtype, device=pixels.device)
    valid = torch.empty(n, p, dtype=torch.bool, device=pixels.device)
    fn = _native.typed(lib, "torchcam3d_unproject", pixels.dtype)
    args = (cams.data_ptr(), n)
    rest = (p, pixels.data_ptr(), 0 if shared else 2 * p, depth.data_ptr(), 0 if shared else p,
            points.data_ptr(), valid.data_ptr(), int(distortion is not None), MAX_ITERATIONS,
            tol, tol_valid)
    threads = _native.thread_count(n * p)
    pieces = 1 if threads == 1 else -(-n * p // _NATIVE_PIECE)  # taken by the threads in turn
    flags = _native.parallel_ranges(lambda s, e: fn(*args, s, e, *rest), p, threads, pieces)
    return None if any(flags) else (points, valid)


#: Doubles per camera in the native kernel's parameter block (``torchcam3d/_csrc/unproject.c``).
_CAM_STRIDE = 25
#: Pixels (over all cameras) per range of the native kernel's threads.
_NATIVE_PIECE = 1 << 16


# --------------------------------------------------------------------------- compiled backend


def _project_fused(points_world, R, t, intrinsics, coeffs, r2max):
    """:func:`project_planar` as one branch-free kernel for ``torch.compile`` (the compiled
    backend): pixels, depth, validity and whether every transformed ``z`` is finite."""
    x, y, z = transform_planes(R, t, points_world)
    pixels, valid, _ = forward_planes(x, y, z, intrinsics, coeffs, r2max, True)
    return pixels, z, valid, torch.isfinite(z).all()


def _unproject_fused(pixels, depth, R, t, intrinsics, k1, k2, p1, p2, k3, k4, k5, k6, r2max,
                     iterations: int, tol_valid):
    """:func:`unproject_planar` as one branch-free kernel for ``torch.compile``: the compiled
    backend's fixed-step undistortion (:func:`~torchcam3d.cameras._kernels.undistort_planes`),
    back-projection and the inverse pose; also whether pixels and depth are finite."""
    fx, fy, cx, cy = intrinsics.unbind(-1)
    xd, yd = (pixels[..., 0] - cx) / fx, (pixels[..., 1] - cy) / fy  # float64 (intrinsics)
    if k1 is None:
        x, y, valid = xd, yd, torch.ones(xd.shape, dtype=torch.bool, device=xd.device)
    else:
        cw = (k1, k2, p1, p2, k3, k4, k5, k6)
        x, y, valid = undistort_planes(xd, yd, pixels.dtype, cw, r2max, iterations, tol_valid)
    d = depth.to(x.dtype)
    dx, dy, dz = x * d - t[:, 0], y * d - t[:, 1], d - t[:, 2]
    planes = [dx * R[:, 0, j] + dy * R[:, 1, j] + dz * R[:, 2, j] for j in range(3)]
    finite = torch.isfinite(pixels).all() & torch.isfinite(depth).all()
    return torch.stack(planes, dim=-1).to(pixels.dtype), valid, finite
