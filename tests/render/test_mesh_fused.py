"""The soft rasteriser's opt-in torch.compile'd kernels agree with the eager ones (slow: they
compile, tens of seconds on first use)."""

from __future__ import annotations

import pytest
import torch

from tests.render._scenes import bunny, bunny_camera
from torchcam3d.render import (
    _mesh_fused,
    interpolate_face_attributes,
    rasterize_mesh,
    sigma_from_ndc,
    soft_silhouette,
    softmax_blend,
)
from torchcam3d.render._mesh_frag import _backward, _forward

pytestmark = pytest.mark.slow


def compiled(on=True):
    from torchcam3d import set_backend

    return set_backend("compiled" if on else "eager")


def _pairs(dtype, m, seed):
    g = torch.Generator().manual_seed(seed)
    vx, vy = (torch.rand(3, m, generator=g, dtype=dtype) * 6 for _ in range(2))
    vz = torch.rand(3, m, generator=g, dtype=dtype) * 2 + 1
    px, py = (torch.rand(m, generator=g, dtype=dtype) * 6 for _ in range(2))
    return vx, vy, vz, px, py


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 2e-3)])
@pytest.mark.parametrize("perspective", [True, False])
def test_pair_kernels_match_eager(dtype, tol, perspective):
    vx, vy, vz, px, py = pairs = _pairs(dtype, 3000, 0)
    (bary, depth, dist, dist2), saved = _forward(*pairs, perspective)
    with compiled():
        out = _mesh_fused.pair_forward(*pairs, perspective)
    for a, b in zip(out, (bary, depth, dist, dist2), strict=True):
        assert torch.allclose(a, b, rtol=1e-5 if dtype == torch.float32 else 1e-12, atol=1e-5)
    g = torch.Generator().manual_seed(1)
    cot = [torch.randn(t.shape, generator=g, dtype=dtype) for t in (bary, depth, dist, dist2)]
    for mask in ((0, 1, 2, 3), (0, 1), (3,)):  # None cotangents for the others
        c = [cot[i] if i in mask else None for i in range(4)]
        ref = _backward(*pairs, bary, depth, *saved, *c, perspective)
        with compiled():
            got = _mesh_fused.pair_backward(*pairs, *c, perspective)
        for a, b in zip(got, ref, strict=True):
            assert a.shape == b.shape and a.is_contiguous()
            # relative to the largest entry: products of large gradients round differently
            assert float((a - b).abs().max()) <= tol * float(b.abs().max())


def _render(verts, faces, cam, sigma, order, k):
    v = verts.clone().requires_grad_()
    fr = rasterize_mesh(cam, v, faces, faces_per_pixel=k, blur_sigma=sigma, order=order)
    colors = torch.linspace(0, 1, verts.shape[0] * 3, dtype=verts.dtype).view(-1, 3)
    img = softmax_blend(interpolate_face_attributes(fr, faces, colors), fr, sigma=sigma)
    sil = soft_silhouette(fr, sigma=sigma)
    g = torch.Generator().manual_seed(2)
    loss = (img * torch.randn(img.shape, generator=g, dtype=img.dtype)).sum() + (
        sil * torch.randn(sil.shape, generator=g, dtype=sil.dtype)).sum()
    loss.backward()
    return fr, v.grad


@pytest.mark.parametrize("order,k", [("depth", 8), ("distance", 4)])
def test_soft_rasteriser_compiled_matches_eager(order, k):
    # float64: the compiled kernels round differently only in the last bits, below the float32
    # resolution at which the kept faces are ranked, so the same faces are kept
    verts, faces = bunny(torch.float64)
    cam = bunny_camera(64, torch.float64)
    sigma = sigma_from_ndc(1e-4, 64, 64)
    fr0, g0 = _render(verts, faces, cam, sigma, order, k)
    with compiled():
        fr1, g1 = _render(verts, faces, cam, sigma, order, k)
    assert int(fr0.mask.sum()) > 3000
    same = fr0.face_index == fr1.face_index
    assert float(same.double().mean()) > 0.9995
    for name in ("bary", "depth", "dist"):
        a, b = getattr(fr0, name), getattr(fr1, name)
        sel = same if a.dim() == same.dim() else same[..., None]
        assert float((a - b).abs()[sel.expand_as(a)].max()) < 1e-9
    if bool(same.all()):
        assert torch.allclose(g1, g0, rtol=1e-7, atol=1e-9 * float(g0.abs().max()))


def test_soft_rasteriser_compiled_float32_bunny():
    # float32 at the benchmark's size: faces tied to float32 resolution may be ranked the
    # other way (the compiler may fuse multiply-adds); everything else agrees
    verts, faces = bunny(torch.float32)
    cam = bunny_camera(128, torch.float32)
    sigma = sigma_from_ndc(1e-4, 128, 128)
    fr0, g0 = _render(verts, faces, cam, sigma, "depth", 8)
    with compiled():
        fr1, g1 = _render(verts, faces, cam, sigma, "depth", 8)
    same = fr0.face_index == fr1.face_index
    assert float(same.float().mean()) > 0.999
    assert float((fr0.depth - fr1.depth).abs()[same].max()) < 1e-5
    assert torch.isfinite(g1).all()
    # the image-level gradient is dominated by the faces both keep
    cos = torch.nn.functional.cosine_similarity(g0.reshape(1, -1), g1.reshape(1, -1))
    assert float(cos) > 0.99


def test_single_face_and_tiny_meshes():
    # one face per grid group (padded to two inside) and a mesh of two faces, both orders
    pix = torch.tensor([[[2.0, 2.0], [30.0, 3.0], [4.0, 29.0], [40.0, 40.0], [60.0, 35.0],
                         [45.0, 60.0]]], dtype=torch.float64)
    z = torch.tensor([[2.0, 2.5, 3.0, 1.5, 1.6, 1.7]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    from torchcam3d.render import rasterize_mesh_screen

    for order in ("depth", "distance"):
        ref = rasterize_mesh_screen(pix, z, faces, height=64, width=64, faces_per_pixel=2,
                                    blur_sigma=2.0, order=order)
        with compiled():
            got = rasterize_mesh_screen(pix, z, faces, height=64, width=64, faces_per_pixel=2,
                                        blur_sigma=2.0, order=order)
            one = rasterize_mesh_screen(pix, z, faces[:1], height=64, width=64,
                                        faces_per_pixel=2, blur_sigma=2.0, order=order)
        assert torch.equal(got.face_index, ref.face_index)
        assert torch.allclose(got.dist, ref.dist, atol=1e-12)
        ref1 = rasterize_mesh_screen(pix, z, faces[:1], height=64, width=64, faces_per_pixel=2,
                                     blur_sigma=2.0, order=order)
        assert torch.equal(one.face_index, ref1.face_index) and int(one.mask.sum()) > 300


def test_two_cameras_compiled_matches_eager():
    # per-camera pixel ids and lower bounds (base offsets n H W) through the fused kernel
    from torchcam3d.cameras import PinholeCamera

    verts, faces = bunny(torch.float64)
    cams = PinholeCamera.look_at([[0.0, 0.1, 2.0], [0.6, 0.3, 1.8]], [0.0, 0.0, 0.0],
                                 [0.0, 1.0, 0.0], fov=40.0, height=48, width=48,
                                 dtype=torch.float64)
    sigma = sigma_from_ndc(1e-4, 48, 48)
    fr0, g0 = _render(verts, faces, cams, sigma, "depth", 8)
    with compiled():
        fr1, g1 = _render(verts, faces, cams, sigma, "depth", 8)
    assert fr0.face_index.shape[0] == 2 and bool(fr0.mask[1].any())
    assert torch.equal(fr0.face_index, fr1.face_index)
    assert torch.allclose(g1, g0, rtol=1e-7, atol=1e-9 * float(g0.abs().max()))


def test_compiled_shaders_allow_retain_graph():
    # AOTAutograd's donated buffers would forbid a second backward through the compiled blend
    verts, faces = bunny(torch.float64)
    cam = bunny_camera(32, torch.float64)
    sigma = sigma_from_ndc(1e-4, 32, 32)
    v = verts.clone().requires_grad_()
    with compiled():
        fr = rasterize_mesh(cam, v, faces, faces_per_pixel=4, blur_sigma=sigma)
        colors = torch.ones(verts.shape[0], 3, dtype=torch.float64)
        img = softmax_blend(interpolate_face_attributes(fr, faces, colors), fr, sigma=sigma)
        loss = img.sum() + soft_silhouette(fr, sigma=sigma).sum()
        (g1,) = torch.autograd.grad(loss, v, retain_graph=True)
        (g2,) = torch.autograd.grad(loss, v)
    assert torch.equal(g1, g2) and float(g1.abs().max()) > 0
