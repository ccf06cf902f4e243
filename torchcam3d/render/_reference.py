"""Slow, obviously correct renderers used only by the tests (Python loops over pixels/faces).

They implement the definitions stated in :mod:`torchcam3d.render.mesh` and
:mod:`torchcam3d.render.points` directly, one pixel and one primitive at a time, and are
differentiable with ordinary autograd, so tests compare both values and vector-Jacobian
products with the fast vectorised code.
"""

from __future__ import annotations

import math

import torch

from .mesh import _SOFT_CUTOFF_PROB, Fragments


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _point_segment_d2(p, a, b):
    e = b - a
    t = torch.clamp(torch.dot(p - a, e) / torch.dot(e, e), 0.0, 1.0)
    q = a + t * e - p
    return torch.dot(q, q)


def _face_ok(v, z, znear):
    area2 = _cross(v[1] - v[0], v[2] - v[0]).detach()
    e = v.detach().roll(-1, 0) - v.detach()
    longest = float((e * e).sum(-1).max())
    tol = 16.0 * torch.finfo(v.dtype).eps
    return abs(float(area2)) > tol * longest and bool((z > znear).all())


def _fragment(p, v, z, perspective_correct):
    """Barycentrics, depth, signed distance of pixel centre p w.r.t. one face (v (3,2), z (3,))."""
    area2 = _cross(v[1] - v[0], v[2] - v[0])
    w = torch.stack([_cross(v[(i + 2) % 3] - v[(i + 1) % 3], p - v[(i + 1) % 3]) for i in range(3)])
    b = w / area2
    inside = bool((b >= 0).all())
    d2 = torch.stack([_point_segment_d2(p, v[(i + 1) % 3], v[(i + 2) % 3]) for i in range(3)]).min()
    d = torch.sqrt(d2) if float(d2.detach()) > 0 else d2 * 0
    bc = b.clamp(min=0)
    bc = bc / bc.sum()
    if perspective_correct:
        depth = 1.0 / (bc / z).sum()
        bary = bc / z * depth
    else:
        depth = (bc * z).sum()
        bary = bc
    # distance to the nearest edge *line*, positive outside (candidate test of soft mode)
    lengths = torch.stack([torch.linalg.norm(v[(i + 2) % 3] - v[(i + 1) % 3]) for i in range(3)])
    line = (-b * area2.abs() / lengths).max()
    box = torch.cat((v.min(0).values - p, p - v.max(0).values)).max()  # outside the bbox
    sign = -1.0 if inside else 1.0
    return inside, (float(line.detach()), float(box.detach())), bary, depth, sign * d, sign * d2


def rasterize_reference(pixels, depth, faces, *, height, width, faces_per_pixel=1,
                        blur_sigma=0.0, znear=1e-4, perspective_correct=True, order="depth"):
    """Reference for :func:`~torchcam3d.render.mesh.rasterize_mesh_screen` (same arguments)."""
    N = pixels.shape[0]
    K = faces_per_pixel
    radius = math.sqrt(blur_sigma * math.log(1 / _SOFT_CUTOFF_PROB - 1)) if blur_sigma > 0 else 0
    dt = pixels.dtype
    fi = torch.full((N, height, width, K), -1, dtype=torch.long)
    zero = pixels.sum() * 0
    bary = [[[[zero.expand(3)] * K for _ in range(width)] for _ in range(height)] for _ in range(N)]
    dep = [[[[zero] * K for _ in range(width)] for _ in range(height)] for _ in range(N)]
    dist = [[[[zero] * K for _ in range(width)] for _ in range(height)] for _ in range(N)]
    dist2 = [[[[zero] * K for _ in range(width)] for _ in range(height)] for _ in range(N)]
    for n in range(N):
        ok = [_face_ok(pixels[n, f], depth[n, f], znear) for f in faces.tolist()]
        for i in range(height):
            for j in range(width):
                p = torch.tensor([j + 0.5, i + 0.5], dtype=dt)
                cands = []
                for f, face in enumerate(faces.tolist()):
                    if not ok[f]:
                        continue
                    inside, line, b, z, d, d2 = _fragment(p, pixels[n, face], depth[n, face],
                                                          perspective_correct)
                    # soft candidates: within the blur radius of every edge line and of the
                    # face's bounding box (both lower bounds of the distance to the face)
                    if inside or (blur_sigma > 0 and line[0] < radius and line[1] <= radius):
                        key = line[0] if order == "distance" else float(z.detach())
                        cands.append((key, f, b, z, d, d2))
                cands.sort(key=lambda c: c[0])
                for k, (_, f, b, z, d, d2) in enumerate(cands[:K]):
                    fi[n, i, j, k] = f
                    bary[n][i][j][k], dep[n][i][j][k] = b, z
                    dist[n][i][j][k], dist2[n][i][j][k] = d, d2

    def stack(x):
        return torch.stack([torch.stack([torch.stack([torch.stack(k) for k in row])
                                         for row in img]) for img in x])

    return Fragments(fi, stack(bary), stack(dep), stack(dist), stack(dist2))


def composite_gaussians_reference(means2d, conics, depth, valid, colors, opacities, *, height,
                                  width, background=0.0, alpha_threshold=1 / 255,
                                  max_alpha=0.99, kernel="gaussian"):
    """Reference front-to-back compositing of projected splats (see render/points.py).

    Args are ``(N, P, ...)`` as in :class:`~torchcam3d.render.points.ProjectedGaussians`, plus
    colours ``(N, P, C)`` and opacities ``(N, P)``; ``kernel="disk"``: alpha = opacity inside
    the 1-sigma ellipse. Returns image ``(N, C, H, W)``, alpha and
    expected depth ``(N, H, W)``.
    """
    N, P, C = colors.shape
    bg = torch.as_tensor(background, dtype=colors.dtype).expand(C)
    imgs, alphas, depths = [], [], []
    for n in range(N):
        order = sorted((float(depth[n, s].detach()), s) for s in range(P) if bool(valid[n, s]))
        rows_i, rows_a, rows_d = [], [], []
        for i in range(height):
            ci, ca, cd = [], [], []
            for j in range(width):
                T = colors.new_ones(())
                c = colors.new_zeros(C)
                zsum = colors.new_zeros(())
                for _, s in order:
                    d = torch.stack((j + 0.5 - means2d[n, s, 0], i + 0.5 - means2d[n, s, 1]))
                    a, b, cc = conics[n, s]
                    maha = a * d[0] ** 2 + 2 * b * d[0] * d[1] + cc * d[1] ** 2
                    if kernel == "disk":
                        alpha = torch.clamp(opacities[n, s], max=max_alpha)
                        cutoff = 1.0
                    else:
                        alpha = torch.clamp(opacities[n, s] * torch.exp(-0.5 * maha),
                                            max=max_alpha)
                        cutoff = 9.0
                    if float(maha.detach()) > cutoff or float(alpha.detach()) < alpha_threshold:
                        continue
                    c = c + T * alpha * colors[n, s]
                    zsum = zsum + T * alpha * depth[n, s]
                    T = T * (1 - alpha)
                acc = 1 - T
                ci.append(c + T * bg)
                ca.append(acc)
                cd.append(zsum / acc if float(acc.detach()) > 0 else zsum * 0)
            rows_i.append(torch.stack(ci))
            rows_a.append(torch.stack(ca))
            rows_d.append(torch.stack(cd))
        imgs.append(torch.stack(rows_i).permute(2, 0, 1))
        alphas.append(torch.stack(rows_a))
        depths.append(torch.stack(rows_d))
    return torch.stack(imgs), torch.stack(alphas), torch.stack(depths)
