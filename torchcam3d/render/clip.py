"""Near-plane clipping of triangles in the camera frame (used by :func:`rasterize_mesh`).

A face with some vertices at camera ``z <= znear`` and some in front is replaced, for the
cameras where it crosses the plane, by the part in front: one triangle when two vertices are
behind, two (a quad split along a diagonal) when one is. The new vertices lie on the face's
edges at ``z = znear``; each is a convex combination ``lambda`` of the face's vertices, so
fragments of the sub-triangles map back to the original face exactly: the perspective-correct
barycentrics of a sub-triangle are the 3D affine weights of the surface point, and
``bary_face = bary_sub @ lambda``. Orientation is preserved (so backface culling carries over).
Everything is differentiable: the clip points move with the vertices and the camera.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["ClippedMesh", "clip_near_plane", "unclip_fragments"]


class ClippedMesh(NamedTuple):
    """Output of :func:`clip_near_plane`: the mesh with sub-triangles appended."""

    verts_cam: torch.Tensor  #: ``(N, V + 6 Fc, 3)`` camera-frame vertices
    faces: torch.Tensor  #: ``(F + 2 Fc, 3)``: the original faces, then two per clipped face
    valid: torch.Tensor  #: ``(N, F + 2 Fc)`` faces to rasterise (originals wholly in front)
    source: torch.Tensor  #: ``(2 Fc,)`` original face of every sub-triangle
    weights: torch.Tensor  #: ``(N, 2 Fc, 3, 3)`` ``lambda[sub vertex, face vertex]``


def clip_near_plane(verts_cam: torch.Tensor, faces: torch.Tensor, znear: float):
    """Clip the faces of camera-frame meshes ``(N, V, 3)`` against the plane ``z = znear``.

    Args:
        verts_cam: ``(N, V, 3)`` camera-frame vertices (OpenCV frame, +z forward).
        faces: ``(F, 3)`` int64 vertex indices.
        znear: the near plane (> 0), in the units of ``verts_cam``.

    Returns:
        :class:`ClippedMesh`, or ``None`` when no face crosses the plane in any camera.

    Examples:
        >>> v = torch.tensor([[[0.0, 0, -1], [1, 0, 1], [0, 1, 1]]])
        >>> out = clip_near_plane(v, torch.tensor([[0, 1, 2]]), 0.5)
        >>> out.valid.tolist(), float(out.verts_cam[0, 3:, 2].min())
        ([[False, True, True]], 0.5)
    """
    N = verts_cam.shape[0]
    z = verts_cam[..., 2]
    front = z.detach()[:, faces] > znear  # (N, F, 3)
    nfront = front.sum(-1)
    crossing = (nfront > 0) & (nfront < 3)
    fc = torch.nonzero(crossing.any(0)).squeeze(1)
    if fc.numel() == 0:
        return None
    cross = crossing[:, fc]  # (N, Fc)
    one_behind = nfront[:, fc] == 2
    fr = front[:, fc]
    # i: the odd vertex (the one behind, or the one in front); j, k follow it cyclically
    i = torch.where(one_behind, (~fr).long().argmax(-1), fr.long().argmax(-1))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = z[:, faces[fc]] - znear  # (N, Fc, 3), signed distances to the plane
    si, sj, sk = (s.gather(-1, x.unsqueeze(-1)).squeeze(-1) for x in (i, j, k))

    def cut(a, b):  # edge parameter of the plane crossing, a + t (b - a); safe where unused
        d = torch.where(cross, a - b, torch.ones_like(a))
        return torch.where(cross, a / d, torch.zeros_like(a)).unsqueeze(-1)

    eye = torch.eye(3, dtype=verts_cam.dtype, device=verts_cam.device)
    Ei, Ej, Ek = eye[i], eye[j], eye[k]  # (N, Fc, 3) one-hot weights
    t_ij, t_ki = cut(si, sj), cut(sk, si)
    Pij = (1 - t_ij) * Ei + t_ij * Ej
    Pki = (1 - t_ki) * Ek + t_ki * Ei
    A = one_behind.unsqueeze(-1)
    # one behind (i): the quad (Pij, j, k, Pki) as (Pij, j, k) + (Pij, k, Pki);
    # two behind (i in front): the triangle (i, Pij, Pki); its second slot is unused
    tri1 = torch.stack((torch.where(A, Pij, Ei), torch.where(A, Ej, Pij),
                        torch.where(A, Ek, Pki)), -2)
    tri2 = torch.stack((Pij, Ek, Pki), -2)
    lam = torch.stack((tri1, tri2), 2)  # (N, Fc, 2, 3, 3)
    new = torch.einsum("nfsvw,nfwc->nfsvc", lam, verts_cam[:, faces[fc]])
    V = verts_cam.shape[1]
    sub_faces = V + torch.arange(fc.numel() * 6, device=faces.device).reshape(-1, 3)
    valid_new = torch.stack((cross, cross & one_behind), -1).reshape(N, -1)
    return ClippedMesh(
        torch.cat((verts_cam, new.reshape(N, -1, 3)), 1),
        torch.cat((faces, sub_faces)),
        torch.cat((front.all(-1), valid_new), 1),
        fc.repeat_interleave(2),
        lam.reshape(N, -1, 3, 3),
    )


def unclip_fragments(frags, num_faces: int, clipped: ClippedMesh):
    """Map :class:`~torchcam3d.render.mesh.Fragments` of sub-triangles (face index
    ``>= num_faces``) back to their original faces and barycentrics."""
    fi = frags.face_index
    sub = fi >= num_faces
    if not bool(sub.any()):
        return frags
    sel = torch.nonzero(sub.reshape(-1)).squeeze(1)
    K = fi.shape[-1]
    H, W = fi.shape[1:3]
    cam = torch.div(sel, H * W * K, rounding_mode="floor")
    sidx = fi.reshape(-1)[sel] - num_faces
    lam = clipped.weights[cam, sidx]  # (M, 3, 3)
    bary = frags.bary.reshape(-1, 3)
    mapped = (bary[sel].unsqueeze(-1) * lam).sum(-2)
    bary = bary.index_put((sel,), mapped).reshape(frags.bary.shape)
    face_index = fi.reshape(-1).index_put((sel,), clipped.source[sidx]).reshape(fi.shape)
    return type(frags)(face_index, bary, frags.depth, frags.dist, frags.dist2)
