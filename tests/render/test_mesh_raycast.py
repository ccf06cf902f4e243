"""Hard rasterisation of the bundled Stanford bunny against Moller-Trumbore ray casting."""

from __future__ import annotations

import torch

from torchcam3d.render import rasterize_mesh

from ._scenes import bunny, bunny_camera, ray_cast


def test_bunny_matches_ray_casting():
    verts, faces = bunny(torch.float64)
    cam = bunny_camera(128)
    frags = rasterize_mesh(cam, verts, faces)
    z_ray, f_ray = ray_cast(cam, verts, faces)
    covered = frags.mask[0, ..., 0]
    hit = torch.isfinite(z_ray)
    assert int(hit.sum()) > 3000
    # coverage: identical except possibly on silhouette pixels
    agree = (covered == hit).sum() / covered.numel()
    both = covered & hit
    assert int(both.sum()) >= 0.995 * int((covered | hit).sum())
    assert float(agree) > 0.999
    rel = (frags.depth[0, ..., 0] - z_ray).abs() / z_ray
    assert float(rel[both].max()) < 1e-5
    # face index identical away from edges: pixels whose 3x3 neighbourhood is one face
    f = frags.face_index[0, ..., 0]
    pad = torch.nn.functional.pad(f[None, None].double(), (1, 1, 1, 1), value=-1.0)[0, 0]
    same = torch.ones_like(f, dtype=torch.bool)
    for dy in range(3):
        for dx in range(3):
            same &= pad[dy:dy + f.shape[0], dx:dx + f.shape[1]] == f
    interior = same & both
    assert torch.equal(f[interior], f_ray[interior])
    # and overall almost every covered pixel sees the same face
    assert float((f == f_ray)[both].double().mean()) > 0.99
