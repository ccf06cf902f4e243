"""Differentiable triangle-mesh rasterisation: exact z-buffer and SoftRas-style soft mode.

Conventions (see ``docs/render.md``):

* Pixels follow torchcam3d's convention: the centre of pixel (row i, col j) is the continuous
  point (j + 0.5, i + 0.5); faces are rasterised in pixel space after the camera's projection
  (distortion included: edges are straight between the projected vertices).
* ``depth`` is the camera-frame z (OpenCV: +z forward) of the surface point seen through the
  pixel centre, interpolated perspective-correctly (``1/z`` is affine in screen space).
* ``dist`` is the signed Euclidean distance in pixels from the pixel centre to the face's
  boundary, **negative inside** the face (PyTorch3D's sign); ``dist2`` is ``dist * |dist|``.
* ``blur_sigma`` is in **squared pixels**. PyTorch3D's tutorials use ``sigma = 1e-4`` in
  squared NDC units (NDC spans 2 across the shorter image side): convert with
  :func:`sigma_from_ndc`.

Algorithm (the no-autograd selection lives in :mod:`torchcam3d.render._mesh_kernels`).
Faces whose screen bounding box (expanded by the blur radius in soft mode) holds at most 32
pixel centres, the common case for scanned meshes, are evaluated on one flat list of all their
(face, pixel-centre) pairs, so the hard rasteriser is a fixed number of large passes whatever
the mesh; larger faces are grouped by box size (sizes above 12 px are padded up to a multiple
of 8) and each group is evaluated on a dense ``(faces, ny, nx)`` grid of pixel centres with
broadcasting, in pieces of at most ``chunk_size`` pairs so memory stays bounded. The edge
functions and the depth key are evaluated per (face, pixel-centre) pair, and the
``faces_per_pixel`` nearest candidates per pixel are kept with a ``scatter_reduce`` z-buffer
(K = 1) or a segmented sort (K > 1), merged across pieces; candidates that provably cannot
reach a pixel's top K are dropped before the sort, and equal keys (to float32 resolution) are
ordered by face id. This selection runs without autograd; the barycentrics, depth and
distances of the selected (pixel, face) pairs are then recomputed differentiably from the
projected vertices, so the backward pass costs O(N H W K) and gradients reach the vertices and,
through the camera's projection, its pose, intrinsics and distortion.

Soft mode keeps, per pixel, the ``K`` faces nearest in depth among the faces that contain the
pixel centre or lie within the blur radius ``r = sqrt(sigma * ln(1/1e-4 - 1))`` (where
``sigmoid(-d^2/sigma)`` drops below 1e-4) of it, measured by two lower bounds of the true
distance: the distance to every edge *line* and to the face's bounding box. The depth of a
pixel outside a face is that of the face point with the clamped, renormalised barycentrics
(PyTorch3D's ``clip_barycentric_coords``).

Near plane: :func:`rasterize_mesh` clips faces that cross ``z = znear`` to their part in
front (:mod:`torchcam3d.render.clip`; fragments refer to the original face, with its
barycentrics) and culls faces wholly behind it; :func:`rasterize_mesh_screen` culls every face
with a vertex at ``z <= znear``. Slivers whose doubled area is below ``16 eps`` times their
longest squared edge are culled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
)
from ._mesh_frag import PairFragments
from ._mesh_kernels import _face_tables, _select_faces
from .clip import clip_near_plane, unclip_fragments

__all__ = ["Fragments", "rasterize_mesh", "rasterize_mesh_screen", "sigma_from_ndc"]

# Faces whose probability sigmoid(-d^2 / sigma) is below this are not candidates (SoftRas).
_SOFT_CUTOFF_PROB = 1e-4
_CHUNK = 1 << 22  # default number of (face, pixel) pairs evaluated at once


@dataclass
class Fragments:
    """Per-pixel rasterisation result, ``K`` faces per pixel sorted front to back.

    Attributes:
        face_index: ``(N, H, W, K)`` int64 index into ``faces`` (``-1`` where empty).
        bary: ``(N, H, W, K, 3)`` perspective-correct barycentric coordinates (0 where empty;
            for pixels outside a face, in soft mode, those of the screen-space barycentrics
            clamped to >= 0 and renormalised).
        depth: ``(N, H, W, K)`` camera-frame z of the surface point (0 where empty).
        dist: ``(N, H, W, K)`` signed distance in pixels from the pixel centre to the face's
            boundary, negative inside (0 where empty).
        dist2: ``(N, H, W, K)`` ``dist * |dist|``, the signed squared distance (px^2) used by
            the soft shaders; free of the square root's infinite slope at the edge.
    """

    face_index: torch.Tensor
    bary: torch.Tensor
    depth: torch.Tensor
    dist: torch.Tensor
    dist2: torch.Tensor
    # the rasteriser's filled slots ``(face_index, bary, sel (M,), bary (M, 3), faces,
    # vertex ids (3, M))``: lets the shaders read the barycentrics (and, for the same
    # ``faces`` tensor, the vertex ids) of the filled slots without the dense round trip;
    # used only while ``face_index`` and ``bary`` are the very tensors it was made with
    _pairs: tuple | None = field(default=None, repr=False, compare=False)

    def filled(self):
        """``(sel, bary)``: flat indices of the filled slots of ``face_index`` and their
        barycentrics ``(M, 3)`` (differentiable like :attr:`bary`)."""
        p = self._own_pairs()
        if p is not None:
            return p[2], p[3]
        sel = torch.nonzero(self.face_index.reshape(-1) >= 0).squeeze(-1)
        return sel, self.bary.reshape(-1, 3).index_select(0, sel)

    def _own_pairs(self):
        p = self._pairs
        return p if p is not None and p[0] is self.face_index and p[1] is self.bary else None

    def _filled_vertex_ids(self, faces: torch.Tensor, sel: torch.Tensor) -> torch.Tensor:
        """``(3, M)`` vertex ids (rows of ``faces``) of the filled slots ``sel``."""
        p = self._own_pairs()
        if p is not None and p[4] is faces:
            return p[5]
        return _vertex_rows(faces, self.face_index.reshape(-1).index_select(0, sel))

    @property
    def mask(self) -> torch.Tensor:
        """``(N, H, W, K)`` bool, True where a face was found."""
        return self.face_index >= 0


def sigma_from_ndc(sigma_ndc2: float, height: int, width: int) -> float:
    """Convert a SoftRas/PyTorch3D blur sigma from squared NDC units to squared pixels.

    PyTorch3D's NDC spans 2 units across the image's shorter side, so one NDC unit is
    ``min(height, width) / 2`` pixels.

    Examples:
        >>> sigma_from_ndc(1e-4, 256, 256)
        1.6384
    """
    s = min(height, width) / 2.0
    return float(sigma_ndc2) * s * s


def _vertex_rows(faces: torch.Tensor, face_ids: torch.Tensor) -> torch.Tensor:
    """``(3, M)`` int64 vertex ids of the faces ``face_ids (M,)``, one row per corner, gathered
    from contiguous rows (faster than from ``faces.t()`` itself)."""
    return faces.long().t().contiguous().index_select(1, face_ids)


def _fragments_from_faces(pix, z, faces, face_g, height, width, perspective_correct):
    """Differentiable barycentrics, depth and distances of the selected (pixel, face) pairs.

    Evaluated on contiguous ``(M,)`` rows per vertex (structure of arrays) by
    :class:`~torchcam3d.render._mesh_frag.PairFragments`, whose backward is analytic.
    """
    N, V, _ = pix.shape
    F = faces.shape[0]
    k = face_g.shape[-1]
    shape = (N, height, width, k)
    flat_g = face_g.reshape(-1)
    sel = torch.nonzero(flat_g >= 0).squeeze(-1)
    fg = flat_g.index_select(0, sel)
    pix_id = torch.div(sel, k, rounding_mode="floor")
    row = torch.div(pix_id, width, rounding_mode="floor")
    px = (pix_id - row * width).to(pix.dtype) + 0.5
    if N > 1:  # global ids n * F + f and rows n * H + i
        n = torch.div(fg, F, rounding_mode="floor")
        fl = fg - n * F
        row = row - torch.div(row, height, rounding_mode="floor") * height
    else:
        fl = fg
    local = _vertex_rows(faces, fl)
    vid = (local + n * V).reshape(-1) if N > 1 else local.reshape(-1)
    py = row.to(pix.dtype) + 0.5
    M = sel.numel()
    vx = pix[..., 0].reshape(-1).index_select(0, vid).view(3, M)
    vy = pix[..., 1].reshape(-1).index_select(0, vid).view(3, M)
    vz = z.reshape(-1).index_select(0, vid).view(3, M)
    bary, depth, dist, dist2 = PairFragments.apply(vx, vy, vz, px, py, perspective_correct)
    total = N * height * width * k
    out = []
    for val, extra in ((bary, (3,)), (depth, ()), (dist, ()), (dist2, ())):
        buf = val.new_zeros((total, *extra))  # fresh: filled in place (no copy of it)
        out.append(buf.index_copy_(0, sel, val).reshape(*shape, *extra))
    face_local = face_g.reshape(shape)
    if N > 1:
        face_local = flat_g.new_full((total,), -1).index_put((sel,), fl).reshape(shape)
    return Fragments(face_local, *out, _pairs=(face_local, out[0], sel, bary, faces, local))


def rasterize_mesh_screen(
    pixels: torch.Tensor,
    depth: torch.Tensor,
    faces: torch.Tensor,
    *,
    height: int,
    width: int,
    faces_per_pixel: int = 1,
    blur_sigma: float = 0.0,
    znear: float = 1e-4,
    perspective_correct: bool = True,
    chunk_size: int = _CHUNK,
    valid_faces: torch.Tensor | None = None,
    order: str = "depth",
) -> Fragments:
    """Rasterise triangles given their projected vertices (the functional core).

    Args:
        pixels: ``(N, V, 2)`` projected vertices in pixels (torchcam3d convention).
        depth: ``(N, V)`` camera-frame z of the vertices.
        faces: ``(F, 3)`` int64 vertex indices.
        height, width: image size in pixels.
        faces_per_pixel: ``K``, the number of nearest faces kept per pixel.
        blur_sigma: SoftRas sigma in squared pixels; 0 gives the exact hard rasteriser.
        znear: faces with a vertex at ``z <= znear`` are culled.
        perspective_correct: interpolate in ``1/z`` (pinhole); False for orthographic cameras.
        chunk_size: (face, pixel) pairs evaluated at once; bounds the memory.
        valid_faces: optional ``(N, F)`` bool mask of faces to consider (e.g. backface culling).
        order: which ``K`` candidates a pixel keeps: ``"depth"`` (nearest first, for colour
            blending) or ``"distance"`` (soft mode only: those whose edge lines are farthest
            inside / nearest outside, i.e. the largest SoftRas probabilities, for silhouettes
            with a small ``K``); the kept faces are listed in that order.

    Returns:
        :class:`Fragments`.

    Examples:
        >>> pix = torch.tensor([[[1.0, 1.0], [7.0, 1.0], [1.0, 7.0]]])
        >>> frags = rasterize_mesh_screen(pix, torch.ones(1, 3), torch.tensor([[0, 1, 2]]),
        ...                               height=8, width=8)
        >>> int(frags.mask.sum())
        21
    """
    dims = check_shape(pixels, ("N", "V", 2), "pixels")
    try:
        check_shape(depth, (dims["N"], dims["V"]), "depth")
    except ShapeError as e:
        raise ShapeError(f"{e} (N, V of pixels {tuple(pixels.shape)})") from None
    if dims["N"] == 0:
        raise ShapeError(f"pixels has shape {tuple(pixels.shape)}: no camera (N = 0)")
    check_shape(faces, ("F", 3), "faces")
    check_floating(pixels, "pixels")
    check_floating(depth, "depth")
    check_same_device_dtype(("pixels", pixels), ("depth", depth))
    if faces.dtype not in (torch.int32, torch.int64):
        raise TypeError(f"faces must be an integer tensor, got {faces.dtype}")
    if faces.device != pixels.device:
        raise ValueError(f"faces is on {faces.device} but pixels is on {pixels.device}; move "
                         "them to one device")
    check_finite(pixels, "pixels")
    check_finite(depth, "depth")
    faces = faces.long()
    V = pixels.shape[1]
    if faces.numel():
        lo, hi = torch.aminmax(faces)
        if int(lo) < 0 or int(hi) >= V:
            raise ValueError(f"faces index vertices outside [0, {V}) of pixels / depth")
    if faces_per_pixel < 1:
        raise ValueError(f"faces_per_pixel must be >= 1, got {faces_per_pixel}")
    if not (blur_sigma >= 0 and math.isfinite(blur_sigma)):
        raise ValueError(f"blur_sigma must be finite and >= 0, got {blur_sigma}")
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be positive, got {height}x{width}")
    soft = blur_sigma > 0
    radius = math.sqrt(blur_sigma * math.log(1 / _SOFT_CUTOFF_PROB - 1)) if soft else 0.0
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if order not in ("depth", "distance"):
        raise ValueError(f"order must be 'depth' or 'distance', got {order!r}")
    N, F = pixels.shape[0], faces.shape[0]
    # every tensor the kernels create names its device (that of the inputs): no ambient
    # device context
    with torch.no_grad():
        table = _face_tables(
            pixels.detach(), depth.detach(), faces, znear=znear,
            perspective_correct=perspective_correct, radius=radius, height=height, width=width,
            valid_faces=valid_faces,
        )
        face_g = _select_faces(table, (N, F, height, width), faces_per_pixel, radius, soft,
                               chunk_size, order == "distance")
    return _fragments_from_faces(pixels, depth, faces, face_g, height, width, perspective_correct)


def _expand_verts(verts: torch.Tensor, n: int) -> torch.Tensor:
    """``(V, 3)`` or ``(n, V, 3)`` -> ``(n, V, 3)``, raising :class:`ShapeError` otherwise."""
    ok = isinstance(verts, torch.Tensor) and verts.shape[-1:] == (3,)
    ok = ok and (verts.dim() == 2 or (verts.dim() == 3 and verts.shape[0] == n))
    if not ok:
        got = tuple(verts.shape) if isinstance(verts, torch.Tensor) else type(verts).__name__
        raise ShapeError(f"verts must have shape (V, 3) or ({n}, V, 3), got {got}")
    return verts.expand(n, -1, -1) if verts.dim() == 2 else verts


def _check_faces(faces: torch.Tensor, V: int, device: torch.device) -> None:
    """``faces (F, 3)``: an integer tensor on ``device`` indexing ``V`` vertices."""
    check_shape(faces, ("F", 3), "faces")
    if faces.dtype not in (torch.int32, torch.int64):
        raise TypeError(f"faces must be an integer tensor (int64), got {faces.dtype}")
    if faces.device != device:
        raise ValueError(f"faces is on {faces.device} but verts is on {device}; move them to "
                         "one device")
    if faces.numel():
        lo, hi = torch.aminmax(faces)
        if int(lo) < 0 or int(hi) >= V:
            raise ValueError(
                f"faces index vertices {int(lo)}..{int(hi)}, outside the {V} rows of verts"
            )


def _is_orthographic(cameras) -> bool:
    from ..cameras import OrthographicCamera

    return isinstance(cameras, OrthographicCamera)


def rasterize_mesh(
    cameras,
    verts: torch.Tensor,
    faces: torch.Tensor,
    *,
    height: int | None = None,
    width: int | None = None,
    faces_per_pixel: int = 1,
    blur_sigma: float = 0.0,
    cull_backfaces: bool = False,
    znear: float = 1e-4,
    clip_near: bool = True,
    perspective_correct: bool | None = None,
    chunk_size: int = _CHUNK,
    order: str = "depth",
) -> Fragments:
    """Rasterise a triangle mesh seen by a batch of cameras.

    Args:
        cameras: a camera module (``PinholeCamera``, ...) with ``N`` cameras; its
            ``cam_from_world`` and ``project_cam`` are used, so gradients reach its learnable
            pose, intrinsics and distortion.
        verts: ``(V, 3)`` world-frame vertices shared by all cameras, or ``(N, V, 3)``.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from the outside.
        height, width: image size (default: the cameras' size).
        faces_per_pixel: ``K`` nearest faces kept per pixel.
        blur_sigma: SoftRas sigma in squared pixels (0: exact hard z-buffer). PyTorch3D's
            ``1e-4`` NDC^2 is ``sigma_from_ndc(1e-4, height, width)``.
        cull_backfaces: drop faces whose normal points away from the camera.
        znear: the near plane (camera z): faces wholly behind it are culled.
        clip_near: clip faces that cross the near plane to their part in front (else they
            are culled). Clipped vertices project far outside the image when ``znear`` is
            tiny: set ``znear`` on the scene's scale for float32 accuracy along such edges.
        perspective_correct: default True, False for orthographic cameras.
        chunk_size: (face, pixel) pairs evaluated at once; bounds the memory.
        order: ``"depth"`` or ``"distance"`` (see :func:`rasterize_mesh_screen`).

    Returns:
        :class:`Fragments` with ``(N, height, width, K)`` buffers; empty fragments (every
        ``face_index`` -1) for a mesh without faces (``F = 0``, e.g. ``V = 0``).

    Raises:
        ShapeError: ``verts`` / ``faces`` shapes. TypeError: float ``faces`` or integer
            ``verts``. ValueError: ``verts`` of another dtype / device than the cameras,
            ``faces`` outside ``verts``, non-finite ``verts``, bad options.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]])
        >>> T = torch.eye(4); T[2, 3] = 3.0
        >>> cam = PinholeCamera(K=K, cam_from_world=T, height=16, width=16)
        >>> verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]])
        >>> frags = rasterize_mesh(cam, verts, torch.tensor([[0, 1, 2]]))
        >>> frags.face_index.shape, float(frags.depth[0, 8, 8, 0])
        (torch.Size([1, 16, 16, 1]), 3.0)
    """
    T = cameras.cam_from_world  # (N, 4, 4)
    N = T.shape[0]
    verts = _expand_verts(verts, N)
    check_floating(verts, "verts")
    check_same_device_dtype(("cameras", T), ("verts", verts))
    _check_faces(faces, verts.shape[1], verts.device)
    check_finite(verts, "verts")
    height = cameras.height if height is None else height
    width = cameras.width if width is None else width
    verts_cam = verts @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3]  # (N, V, 3)
    if clip_near and not znear > 0:
        raise ValueError(f"clip_near needs znear > 0, got {znear}")
    # no face can cross the plane when every vertex is in front of it (clip_near_plane
    # would return None): skip its per-face pass
    crossing = (clip_near and faces.shape[0] > 0
                and not bool(verts_cam.detach()[..., 2].amin() > znear))
    clipped = clip_near_plane(verts_cam, faces.long(), znear) if crossing else None
    num_faces = faces.shape[0]
    if clipped is not None:  # sub-triangles lie on the plane: test them at znear / 2
        verts_cam, faces, znear = clipped.verts_cam, clipped.faces, 0.5 * znear
    pixels = cameras.project_cam(verts_cam)
    if perspective_correct is None:
        perspective_correct = not _is_orthographic(cameras)
    valid = None
    if cull_backfaces:
        with torch.no_grad():
            vc = verts_cam.detach()[:, faces.long()]
            normal = torch.linalg.cross(vc[:, :, 1] - vc[:, :, 0], vc[:, :, 2] - vc[:, :, 0])
            if perspective_correct:
                valid = (normal * vc[:, :, 0]).sum(-1) < 0
            else:
                valid = normal[..., 2] < 0
    if clipped is not None:
        valid = clipped.valid if valid is None else valid & clipped.valid
    frags = rasterize_mesh_screen(
        pixels, verts_cam[..., 2], faces, height=height, width=width,
        faces_per_pixel=faces_per_pixel, blur_sigma=blur_sigma, znear=znear,
        perspective_correct=perspective_correct, chunk_size=chunk_size, valid_faces=valid,
        order=order,
    )
    return frags if clipped is None else unclip_fragments(frags, num_faces, clipped)
