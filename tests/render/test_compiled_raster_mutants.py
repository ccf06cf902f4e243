"""The soft rasteriser's "compiled"-backend kernels, run eagerly, against the eager backend.

``set_backend("compiled")`` sends the soft rasteriser through fused kernels of its own (grid
candidates, per-pair barycentrics and their backward, a k-th-nearest lower bound).  The tests
replace :func:`torch.compile` by the identity, so the same code runs uncompiled, and compare
fragments and gradients with the default path.
"""

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import rasterize_mesh

DT = torch.float64


def _cam(n=2):
    K = torch.tensor([[14.0, 0, 9], [0, 13.0, 8], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT).repeat(n, 1, 1)
    T[:, 2, 3] = 3.0
    T[:, 0, 3] = torch.linspace(0, 0.4, n, dtype=DT)
    return PinholeCamera(K=K.expand(n, 3, 3), cam_from_world=T, height=16, width=18)


def _mesh():
    verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0.2], [0, 1, -0.1], [1.2, 0.9, 0.4],
                          [-0.8, 0.6, 0.5], [0.3, -0.2, -0.6]], dtype=DT)
    faces = torch.tensor([[0, 1, 2], [1, 3, 2], [0, 2, 4], [5, 1, 3]])
    return verts, faces


def _raster(cam, verts, faces, **kw):
    v = verts.clone().requires_grad_(True)
    fr = rasterize_mesh(cam, v, faces, **kw)
    loss = (fr.depth.nan_to_num(0) * torch.linspace(0.5, 1.5, fr.depth.numel(), dtype=DT)
            .reshape(fr.depth.shape)).sum() + (fr.bary.nan_to_num(0) ** 2).sum()
    if fr.dist is not None:
        loss = loss + fr.dist.nan_to_num(0).clamp(-50, 50).sum() * 1e-3
    loss.backward()
    return fr, v.grad


@pytest.mark.parametrize("perspective_correct", [True, False])
@pytest.mark.parametrize("order", ["depth", "distance"])
def test_soft_rasteriser_compiled_path_agrees_with_eager(compiled_eagerly, perspective_correct,
                                                         order):
    cam = _cam()
    verts, faces = _mesh()
    kw = dict(blur_sigma=0.5, faces_per_pixel=3, perspective_correct=perspective_correct,
              order=order)
    eager, g_eager = _raster(cam, verts, faces, **kw)
    with compiled_eagerly():
        comp, g_comp = _raster(cam, verts, faces, **kw)
    assert bool(eager.mask.any())
    assert torch.equal(comp.face_index, eager.face_index)
    m = eager.mask
    assert torch.allclose(comp.depth[m], eager.depth[m], rtol=1e-10, atol=1e-12)
    assert torch.allclose(comp.bary[m], eager.bary[m], rtol=1e-10, atol=1e-12)
    assert torch.allclose(comp.dist[m], eager.dist[m], rtol=1e-9, atol=1e-9)
    assert torch.allclose(g_comp, g_eager, rtol=1e-8, atol=1e-10)


def test_soft_rasteriser_compiled_path_with_vertices_outside_the_image(compiled_eagerly):
    # one big triangle whose vertices and centroid all lie outside the image, covering it
    cam = _cam(1)
    verts = torch.tensor([[-30.0, -30, 0], [90, -30, 0], [-30, 90, 0],
                          [-40.0, -40, 0.5], [100, -40, 0.5], [-40, 100, 0.5]], dtype=DT)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])  # centroids (10, 10): outside the image
    kw = dict(blur_sigma=0.5, faces_per_pixel=2)
    eager, g_eager = _raster(cam, verts, faces, **kw)
    with compiled_eagerly():
        comp, g_comp = _raster(cam, verts, faces, **kw)
    assert bool(eager.mask[..., 0].all())
    assert torch.equal(comp.face_index, eager.face_index)
    m = eager.mask
    assert torch.allclose(comp.depth[m], eager.depth[m], rtol=1e-10)
    assert torch.allclose(g_comp, g_eager, rtol=1e-8, atol=1e-10)


def test_soft_depth_order_with_many_faces_none_with_a_vertex_in_the_image():
    # 4096 faces (the two-pass threshold): large parallel triangles whose vertices and
    # centroids all lie outside the image; each pixel keeps the two nearest
    F = 4096
    g = torch.Generator().manual_seed(0)
    z = torch.randperm(F, generator=g).to(DT) * 1e-3  # distinct depths, world z in [0, 4.1)
    base = torch.tensor([[-30.0, -30, 0], [90, -30, 0], [-30, 90, 0]], dtype=DT)
    verts = base.repeat(F, 1)
    verts[:, 2] = -z.repeat_interleave(3)  # the camera looks along +z from z = -3
    faces = torch.arange(3 * F).reshape(F, 3)
    cam = _cam(1)
    T = cam.cam_from_world.detach().clone()
    T[:, 2, 3] = 5.0  # world z = -z_i at camera depth 5 - z_i: the largest z_i is nearest
    cam = PinholeCamera(K=cam.K.detach(), cam_from_world=T, height=16, width=18)
    fr = rasterize_mesh(cam, verts, faces, blur_sigma=1.0, faces_per_pixel=2)
    order = torch.argsort(z, descending=True)
    assert bool((fr.face_index[0, ..., 0] == order[0]).all())
    assert bool((fr.face_index[0, ..., 1] == order[1]).all())
    assert torch.allclose(fr.depth[0, ..., 0], torch.full((16, 18), 5.0 - float(z[order[0]]),
                                                          dtype=DT), atol=1e-12)
