"""Shading and blending of mesh :class:`~torchcam3d.render.mesh.Fragments`.

Everything here is differentiable plain-tensor code. Per-pixel attributes are interpolated
with the fragments' perspective-correct barycentrics; images come out ``(N, C, H, W)``.

* :func:`soft_silhouette`: SoftRas silhouette ``1 - prod_k (1 - sigmoid(-dist2_k / sigma))``.
* :func:`hard_blend` (nearest face) and :func:`softmax_blend` (SoftRas depth-aware aggregation,
  as PyTorch3D's ``softmax_rgb_blend``) turn per-fragment colours into images.
* :func:`phong_shading` (Lambert when ``specular`` is zero) with :class:`PointLights` or
  :class:`DirectionalLights`; :func:`sample_texture` for UV textures; :func:`vertex_normals`.
* :func:`render_mesh`: rasterise + shade + blend in one call.

Lights, normals and points are in the **world** frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F

from .._checks import (
    ShapeError,
    broadcast_batch,
    check_finite,
    check_floating,
    check_positive,
    check_same_device_dtype,
    check_shape,
)
from .mesh import Fragments, _expand_verts, rasterize_mesh

__all__ = [
    "PointLights",
    "DirectionalLights",
    "MeshRender",
    "interpolate_face_attributes",
    "vertex_normals",
    "face_normals",
    "soft_silhouette",
    "hard_blend",
    "softmax_blend",
    "sample_texture",
    "phong_shading",
    "render_mesh",
]


def _check_light_vector(x: torch.Tensor, name: str) -> None:
    check_shape(x, ("...", 3), name)
    check_floating(x, name)
    if x.dim() > 2:
        raise ShapeError(f"{name} must have shape (3,) or (N, 3), got {tuple(x.shape)}")


def _check_faces(faces: torch.Tensor, name: str, like: torch.Tensor, like_name: str) -> int:
    """``faces (F, 3)`` integer indices on ``like``'s device; returns F."""
    check_shape(faces, ("F", 3), name)
    if faces.is_floating_point() or faces.dtype == torch.bool or faces.is_complex():
        raise TypeError(f"{name} must have an integer dtype, got {faces.dtype}")
    if faces.device != like.device:
        raise ValueError(f"{name} is on {faces.device} but {like_name} is on {like.device}; "
                         "move them to one device")
    return faces.shape[0]


def _check_vertex_range(faces: torch.Tensor, V: int, name: str, owner: str) -> None:
    if faces.numel() and faces.device.type != "meta":
        lo, hi = int(faces.min()), int(faces.max())
        if lo < 0 or hi >= V:
            raise ValueError(f"{name} index rows outside [0, {V}) of {owner}: got indices in "
                             f"[{lo}, {hi}]")


def _check_fragment_faces(fragments: Fragments, F: int, name: str) -> None:
    fi = fragments.face_index
    if fi.numel() and fi.device.type != "meta" and int(fi.max()) >= F:
        raise ValueError(f"fragments index face {int(fi.max())} but {name} has {F} rows; "
                         "pass the faces the fragments were rasterised with")


def _check_colors(colors: torch.Tensor, fragments: Fragments, name: str = "colors") -> None:
    """``colors (N, H, W, K, C)`` for ``fragments`` (same N, H, W, K, dtype and device)."""
    N, H, W, K = fragments.face_index.shape
    check_shape(colors, (N, H, W, K, None), name)
    check_floating(colors, name)
    check_same_device_dtype(("fragments.bary", fragments.bary), (name, colors))


@dataclass
class PointLights:
    """Point lights at world ``location`` ``(3,)`` or ``(N, 3)``; RGB ``(3,)`` intensities."""

    location: torch.Tensor
    ambient: tuple[float, float, float] | torch.Tensor = (0.5, 0.5, 0.5)
    diffuse: tuple[float, float, float] | torch.Tensor = (0.5, 0.5, 0.5)
    specular: tuple[float, float, float] | torch.Tensor = (0.2, 0.2, 0.2)

    def __post_init__(self):
        _check_light_vector(self.location, "location")

    def to_light(self, points: torch.Tensor) -> torch.Tensor:
        """Unit vectors from ``points (N, H, W, K, 3)`` towards the light."""
        loc = self.location.reshape(-1, 1, 1, 1, 3)
        return F.normalize(loc - points, dim=-1)


@dataclass
class DirectionalLights:
    """Distant lights: ``direction_to_light`` ``(3,)`` or ``(N, 3)`` points towards the light."""

    direction_to_light: torch.Tensor
    ambient: tuple[float, float, float] | torch.Tensor = (0.5, 0.5, 0.5)
    diffuse: tuple[float, float, float] | torch.Tensor = (0.5, 0.5, 0.5)
    specular: tuple[float, float, float] | torch.Tensor = (0.2, 0.2, 0.2)

    def __post_init__(self):
        _check_light_vector(self.direction_to_light, "direction_to_light")

    def to_light(self, points: torch.Tensor) -> torch.Tensor:
        d = F.normalize(self.direction_to_light.reshape(-1, 1, 1, 1, 3), dim=-1)
        return d.expand_as(points)


class MeshRender(NamedTuple):
    """Result of :func:`render_mesh`."""

    image: torch.Tensor  #: ``(N, C, H, W)``
    alpha: torch.Tensor  #: ``(N, H, W)`` coverage (soft silhouette in soft mode)
    depth: torch.Tensor  #: ``(N, H, W)`` depth of the nearest face, 0 where empty
    fragments: Fragments


def interpolate_face_attributes(
    fragments: Fragments, faces: torch.Tensor, attributes: torch.Tensor
) -> torch.Tensor:
    """Interpolate per-vertex ``attributes`` ``(V, C)`` or ``(N, V, C)`` to ``(N, H, W, K, C)``.

    ``faces (F, 3)`` index the attribute rows (use the UV faces for UV coordinates). Empty
    fragments get zeros.

    Examples:
        >>> from torchcam3d.render import rasterize_mesh_screen
        >>> pix = torch.tensor([[[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]]])
        >>> faces = torch.tensor([[0, 1, 2]])
        >>> frags = rasterize_mesh_screen(pix, torch.ones(1, 3), faces, height=4, width=4)
        >>> interpolate_face_attributes(frags, faces, torch.eye(3))[0, 0, 0, 0]
        tensor([0.8750, 0.0625, 0.0625])
    """
    fi = fragments.face_index
    N = fi.shape[0]
    if not isinstance(attributes, torch.Tensor) or attributes.dim() not in (2, 3) or (
            attributes.dim() == 3 and attributes.shape[0] != N):
        got = tuple(attributes.shape) if isinstance(attributes, torch.Tensor) else attributes
        raise ShapeError(f"attributes must have shape (V, C) or ({N}, V, C), got {got}")
    check_floating(attributes, "attributes")
    check_same_device_dtype(("fragments.bary", fragments.bary), ("attributes", attributes))
    _check_fragment_faces(fragments, _check_faces(faces, "faces", attributes, "attributes"),
                          "faces")
    # only the filled fragments are interpolated (gathers of contiguous per-vertex rows),
    # then scattered into zeros
    V, C = attributes.shape[-2:]
    if faces.numel() and int(faces.max()) >= V:
        raise ShapeError(f"attributes has {V} rows but faces index row {int(faces.max())}; "
                         "attributes needs one row per vertex that faces index")
    sel, b = fragments.filled()
    vid = fragments._filled_vertex_ids(faces, sel)  # (3, M) rows
    if attributes.dim() == 3:
        cam = torch.div(sel, fi.numel() // N, rounding_mode="floor")
        vid = vid + cam * V
    vals = attributes.reshape(-1, C).index_select(0, vid.reshape(-1)).view(3, -1, C)
    out = b[:, 0:1] * vals[0] + b[:, 1:2] * vals[1] + b[:, 2:3] * vals[2]
    full = out.new_zeros((fi.numel(), C)).index_copy_(0, sel, out)  # fresh: in place
    return full.reshape(*fi.shape, C)


def _check_mesh(verts: torch.Tensor, faces: torch.Tensor) -> None:
    check_shape(verts, ("...", "V", 3), "verts")
    check_floating(verts, "verts")
    _check_faces(faces, "faces", verts, "verts")
    _check_vertex_range(faces, verts.shape[-2], "faces", "verts")


def face_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unit normals ``(..., F, 3)`` of counter-clockwise faces; verts ``(..., V, 3)``."""
    _check_mesh(verts, faces)
    v = verts[..., faces.long(), :]  # (..., F, 3, 3)
    n = torch.linalg.cross(v[..., 1, :] - v[..., 0, :], v[..., 2, :] - v[..., 0, :])
    return F.normalize(n, dim=-1)


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals ``(..., V, 3)`` (zero for unreferenced vertices).

    Examples:
        >>> v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
        >>> vertex_normals(v, torch.tensor([[0, 1, 2]]))[0]
        tensor([0., 0., 1.])
    """
    _check_mesh(verts, faces)
    v = verts[..., faces.long(), :]
    n = torch.linalg.cross(v[..., 1, :] - v[..., 0, :], v[..., 2, :] - v[..., 0, :])
    n = n.unsqueeze(-2).expand(*n.shape[:-1], 3, 3)
    idx = faces.long().reshape(-1)
    acc = torch.zeros_like(verts).index_add(-2, idx, n.reshape(*n.shape[:-3], idx.numel(), 3))
    return F.normalize(acc, dim=-1)


def soft_silhouette(fragments: Fragments, *, sigma: float) -> torch.Tensor:
    """SoftRas silhouette ``(N, H, W)``: ``1 - prod_k (1 - sigmoid(-dist2_k / sigma))``.

    ``sigma`` in squared pixels (as the rasteriser's ``blur_sigma``).

    Examples:
        >>> from torchcam3d.render import rasterize_mesh_screen
        >>> pix = torch.tensor([[[1.0, 1.0], [7.0, 1.0], [1.0, 7.0]]])
        >>> frags = rasterize_mesh_screen(pix, torch.ones(1, 3), torch.tensor([[0, 1, 2]]),
        ...                               height=8, width=8, blur_sigma=0.5)
        >>> a = soft_silhouette(frags, sigma=0.5)
        >>> bool(a[0, 2, 2] > 0.98), bool(a[0, 7, 7] < 0.01)
        (True, True)
    """
    check_positive(sigma, "sigma")
    mask, dist2 = fragments.mask, fragments.dist2
    rows = _live_rows(mask)
    if rows is not None:  # the others are exactly 0: evaluate the pixels that see a face
        K = mask.shape[-1]
        mask, dist2 = (t.reshape(-1, K).index_select(0, rows) for t in (mask, dist2))
    prob = torch.sigmoid(-dist2 / sigma) * mask
    alpha = 1 - torch.prod(1 - prob, dim=-1)
    if rows is None:
        return alpha
    return alpha.new_zeros(fragments.mask.shape[:-1]).view(-1).index_copy_(0, rows, alpha).view(
        fragments.mask.shape[:-1])


def _live_rows(mask):
    """Flat ids of the pixels of ``mask (N, H, W, K)`` that see a face, when they are fewer
    than half of them (so that gathering them pays off), else None."""
    live = mask.any(-1).reshape(-1)
    if int(live.sum()) * 2 >= live.numel():
        return None
    return torch.nonzero(live).squeeze(-1)


def _background(background, C, like):
    bg = torch.as_tensor(background, dtype=like.dtype, device=like.device)
    if bg.dim() == 0:
        bg = bg.expand(C)
    check_shape(bg, (C,), "background")
    return bg


def hard_blend(colors: torch.Tensor, fragments: Fragments, background=0.0) -> torch.Tensor:
    """Colour of the nearest face: ``colors (N, H, W, K, C) -> (N, C, H, W)``."""
    _check_colors(colors, fragments)
    C = colors.shape[-1]
    bg = _background(background, C, colors)
    m = fragments.mask[..., 0].unsqueeze(-1)
    img = torch.where(m, colors[..., 0, :], bg)
    return img.permute(0, 3, 1, 2)


def softmax_blend(
    colors: torch.Tensor,
    fragments: Fragments,
    *,
    sigma: float,
    gamma: float = 1e-4,
    background=0.0,
    znear: float = 1.0,
    zfar: float = 100.0,
) -> torch.Tensor:
    """SoftRas aggregation (Liu et al. 2019, eq. 6; PyTorch3D ``softmax_rgb_blend``).

    ``w_k = sigmoid(-dist2_k / sigma) exp((zi_k - zi_max) / gamma)`` with the normalised inverse
    depth ``zi = (zfar - z) / (zfar - znear)``; the background takes weight
    ``exp((1e-10 - zi_max) / gamma)``, where ``zi_max = max(max_k zi_k, 1e-10)``. Computed in log
    space, so no weight needs clamping.

    Args:
        colors: ``(N, H, W, K, C)`` per-fragment colours.
        fragments: the soft rasteriser's fragments.
        sigma: squared pixels; gamma: depth temperature (smaller is harder).
        background: scalar or ``(C,)``.
        znear, zfar: depth range for the normalised inverse depth.

    Returns:
        ``(N, C, H, W)`` image.
    """
    check_positive(sigma, "sigma")
    check_positive(gamma, "gamma")
    _check_colors(colors, fragments)
    C = colors.shape[-1]
    bg = _background(background, C, colors)
    mask, depth, dist2 = fragments.mask, fragments.depth, fragments.dist2
    N, H, W, K = mask.shape
    rows = _live_rows(mask)
    if rows is not None:
        # most pixels see no face (their colour is exactly the background): blend only the
        # others, with the same per-pixel arithmetic
        mask, depth, dist2 = (t.reshape(-1, K).index_select(0, rows)
                              for t in (mask, depth, dist2))
        colors = colors.reshape(-1, K, C).index_select(0, rows)
    zi = (zfar - depth) / (zfar - znear)
    zi = torch.where(mask, zi, torch.full_like(zi, -torch.inf))
    zmax = zi.amax(-1, keepdim=True).clamp(min=1e-10).detach()  # shift: value-invariant
    logw = F.logsigmoid(-dist2 / sigma) + (zi - zmax) / gamma
    logw = torch.where(mask, logw, torch.full_like(logw, -torch.inf))
    logb = (1e-10 - zmax) / gamma
    w = torch.softmax(torch.cat((logw, logb), dim=-1), dim=-1)  # (..., K+1)
    img = (w[..., :-1, None] * colors).sum(-2) + w[..., -1:] * bg
    if rows is not None:
        full = bg.to(img.dtype).expand(N * H * W, C)
        img = full.index_copy(0, rows, img).view(N, H, W, C)
    return img.permute(0, 3, 1, 2)


def sample_texture(
    fragments: Fragments, faces_uv: torch.Tensor, uv: torch.Tensor, texture: torch.Tensor
) -> torch.Tensor:
    """Bilinear texture lookup: ``(N, H, W, K, C)`` colours.

    Args:
        faces_uv: ``(F, 3)`` indices into ``uv``.
        uv: ``(T, 2)`` texture coordinates in [0, 1], OBJ convention (``v`` up: (0, 0) is the
            image's bottom-left corner).
        texture: ``(C, Ht, Wt)`` or ``(N, C, Ht, Wt)`` image.
    """
    N = fragments.face_index.shape[0]
    check_shape(uv, ("T", 2), "uv")
    check_floating(uv, "uv")
    check_same_device_dtype(("fragments.bary", fragments.bary), ("uv", uv))
    _check_fragment_faces(fragments, _check_faces(faces_uv, "faces_uv", uv, "uv"), "faces_uv")
    _check_vertex_range(faces_uv, uv.shape[0], "faces_uv", "uv")
    check_shape(texture, ("...", None, None, None), "texture")
    check_floating(texture, "texture")
    check_same_device_dtype(("uv", uv), ("texture", texture))
    if texture.dim() not in (3, 4) or (texture.dim() == 4 and texture.shape[0] != N):
        raise ShapeError(f"texture must have shape (C, Ht, Wt) or ({N}, C, Ht, Wt), got "
                         f"{tuple(texture.shape)}")
    tex = texture if texture.dim() == 4 else texture.unsqueeze(0).expand(N, -1, -1, -1)
    uvp = interpolate_face_attributes(fragments, faces_uv, uv)  # (N, H, W, K, 2)
    grid = torch.stack((2 * uvp[..., 0] - 1, 1 - 2 * uvp[..., 1]), dim=-1)
    _, H, W, K, _ = grid.shape
    out = F.grid_sample(tex, grid.reshape(N, H, W * K, 2), mode="bilinear",
                        padding_mode="border", align_corners=False)  # (N, C, H, W*K)
    return out.reshape(N, -1, H, W, K).permute(0, 2, 3, 4, 1) * fragments.mask.unsqueeze(-1)


def phong_shading(
    points: torch.Tensor,
    normals: torch.Tensor,
    albedo: torch.Tensor,
    lights: PointLights | DirectionalLights,
    camera_centers: torch.Tensor,
    *,
    shininess: float = 64.0,
) -> torch.Tensor:
    """Blinn-free Phong: ``ambient a + diffuse a max(0, n.l) + specular max(0, r.v)^shininess``.

    All inputs ``(N, H, W, K, 3)`` in the world frame except ``camera_centers (N, 3)``; set the
    lights' ``specular`` to zero for Lambert shading. Normals are flipped to face the camera
    (two-sided lighting).
    """
    named = (("points", points), ("normals", normals), ("albedo", albedo),
             ("camera_centers", camera_centers))
    for name, x in named:
        check_shape(x, ("...", 3), name)
        check_floating(x, name)
    light = getattr(lights, "location", getattr(lights, "direction_to_light", None))
    check_same_device_dtype(*named, ("lights", light))
    broadcast_batch(*((n, x.shape[:-1]) for n, x in named[:3]))
    if camera_centers.dim() > 2:
        raise ShapeError(f"camera_centers must have shape (3,) or (N, 3), got "
                         f"{tuple(camera_centers.shape)}")
    like = dict(dtype=points.dtype, device=points.device)
    amb = torch.as_tensor(lights.ambient, **like)
    dif = torch.as_tensor(lights.diffuse, **like)
    spe = torch.as_tensor(lights.specular, **like)
    to_cam = F.normalize(camera_centers.reshape(-1, 1, 1, 1, 3) - points, dim=-1)
    n = F.normalize(normals, dim=-1)
    n = torch.where((n * to_cam).sum(-1, keepdim=True) < 0, -n, n)
    to_light = lights.to_light(points)
    ndl = (n * to_light).sum(-1, keepdim=True)
    diffuse = dif * ndl.clamp(min=0)
    refl = 2 * ndl * n - to_light
    spec = (refl * to_cam).sum(-1, keepdim=True).clamp(min=0) ** shininess
    spec = torch.where(ndl > 0, spec, torch.zeros_like(spec))
    return albedo * (amb + diffuse) + spe * spec


def render_mesh(
    cameras,
    verts: torch.Tensor,
    faces: torch.Tensor,
    *,
    colors: torch.Tensor | None = None,
    texture: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    lights: PointLights | DirectionalLights | None = None,
    background=0.0,
    blur_sigma: float = 0.0,
    faces_per_pixel: int = 1,
    gamma: float = 1e-4,
    **raster_kwargs,
) -> MeshRender:
    """Rasterise, shade and blend a mesh in one call.

    Args:
        cameras: camera module with ``N`` cameras.
        verts: ``(V, 3)`` or ``(N, V, 3)`` world vertices; faces ``(F, 3)``.
        colors: per-vertex albedo ``(V, C)`` / ``(N, V, C)`` (default: white, C = 3).
        texture: ``(faces_uv (F, 3), uv (T, 2), image (C, Ht, Wt))`` instead of ``colors``.
        lights: :class:`PointLights` / :class:`DirectionalLights` for Phong shading with
            smooth vertex normals (3 channels), or None for unlit colours.
        background: scalar or ``(C,)``.
        blur_sigma: 0 for the hard rasteriser with nearest-face colours; > 0 (squared pixels)
            for SoftRas aggregation (:func:`softmax_blend`) and a soft silhouette alpha.
        faces_per_pixel, gamma, raster_kwargs: passed to the rasteriser / blend.

    Returns:
        :class:`MeshRender` ``(image (N, C, H, W), alpha (N, H, W), depth (N, H, W),
        fragments)``.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> cam = PinholeCamera.look_at([0.0, 0, 3], [0.0, 0, 0], [0.0, 1, 0], fov=40.0,
        ...                             height=16, width=16)
        >>> verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]])
        >>> out = render_mesh(cam, verts, torch.tensor([[0, 1, 2]]))
        >>> out.image.shape, float(out.alpha[0, 8, 8])
        (torch.Size([1, 3, 16, 16]), 1.0)
    """
    N = len(cameras)
    verts_n = _expand_verts(verts, N)
    frags = rasterize_mesh(cameras, verts_n, faces, faces_per_pixel=faces_per_pixel,
                           blur_sigma=blur_sigma, **raster_kwargs)
    if texture is not None:
        faces_uv, uv, image = texture
        albedo = sample_texture(frags, faces_uv, uv, image)
    else:
        if colors is None:
            colors = torch.ones_like(verts_n)
        V = verts_n.shape[1]
        if not isinstance(colors, torch.Tensor) or colors.dim() not in (2, 3) or (
            colors.shape[-2] != V or (colors.dim() == 3 and colors.shape[0] != N)
        ):
            got = tuple(colors.shape) if isinstance(colors, torch.Tensor) else type(colors)
            raise ShapeError(f"colors must have shape ({V}, C) or ({N}, {V}, C) (one row per "
                             f"vertex of verts), got {got}")
        check_same_device_dtype(("verts", verts_n), ("colors", colors))
        check_finite(colors, "colors")
        albedo = interpolate_face_attributes(frags, faces, colors)
    if lights is not None:
        points = interpolate_face_attributes(frags, faces, verts_n)
        normals = interpolate_face_attributes(frags, faces, vertex_normals(verts_n, faces))
        albedo = phong_shading(points, normals, albedo, lights, cameras.centers)
    if blur_sigma > 0:
        image = softmax_blend(albedo, frags, sigma=blur_sigma, gamma=gamma, background=background)
        alpha = soft_silhouette(frags, sigma=blur_sigma)
    else:
        image = hard_blend(albedo, frags, background)
        alpha = frags.mask[..., 0].to(verts.dtype)
    depth = frags.depth[..., 0]
    return MeshRender(image, alpha, depth, frags)
