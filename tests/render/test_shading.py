"""Shaders and blending: silhouette, softmax blend, Phong/Lambert, textures, render_mesh."""

from __future__ import annotations

import math

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import (
    DirectionalLights,
    Fragments,
    PointLights,
    face_normals,
    interpolate_face_attributes,
    phong_shading,
    rasterize_mesh,
    rasterize_mesh_screen,
    render_mesh,
    sample_texture,
    soft_silhouette,
    softmax_blend,
    vertex_normals,
)

DT = torch.float64


def _quad_cam(**kw):
    K = torch.tensor([[8.0, 0, 8], [0, 8.0, 8], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT)
    T[2, 3] = 2.0
    return PinholeCamera(K=K, cam_from_world=T, height=16, width=16, **kw)


QUAD = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=DT)
QUAD_FACES = torch.tensor([[0, 2, 1], [0, 3, 2]])  # normals towards -z (the camera)


def _frags(k=3, sigma=0.8):
    g = torch.Generator().manual_seed(0)
    pix = (torch.rand(1, 9, 2, generator=g, dtype=DT) * 10 - 1).requires_grad_()
    z = torch.rand(1, 9, generator=g, dtype=DT) + 1
    return rasterize_mesh_screen(pix, z, torch.arange(9).reshape(3, 3), height=8, width=8,
                                 faces_per_pixel=k, blur_sigma=sigma), pix


def test_soft_silhouette_formula():
    fr, _ = _frags()
    sil = soft_silhouette(fr, sigma=0.8)
    p = torch.sigmoid(-fr.dist2 / 0.8) * fr.mask
    expect = 1 - (1 - p[..., 0]) * (1 - p[..., 1]) * (1 - p[..., 2])
    assert torch.allclose(sil, expect)
    assert float(sil.detach().max()) > 0.7 and float(sil.detach().min()) < 0.01


def _mostly_empty():
    """One small triangle, K = 2 soft fragments on 16x16: under half of the pixels see it."""
    pix = torch.tensor([[[1.0, 1.0], [6.0, 1.5], [2.0, 5.0]]], dtype=DT, requires_grad=True)
    z = torch.tensor([[2.0, 2.5, 3.0]], dtype=DT)
    fr = rasterize_mesh_screen(pix, z, torch.tensor([[0, 1, 2]]), height=16, width=16,
                               faces_per_pixel=2, blur_sigma=0.5)
    live = fr.mask.any(-1)
    assert 0 < int(live.sum()) < live.numel() // 2
    return fr, pix, live


def test_soft_silhouette_of_mostly_empty_image_matches_formula_and_gradients():
    # under half of the pixels see a face: only those are evaluated, the rest are exactly 0
    fr, pix, live = _mostly_empty()
    sil = soft_silhouette(fr, sigma=0.5)
    p = torch.sigmoid(-fr.dist2 / 0.5) * fr.mask
    expect = 1 - (1 - p[..., 0]) * (1 - p[..., 1])
    assert sil.shape == (1, 16, 16)
    assert torch.allclose(sil, expect, atol=1e-14)
    assert torch.equal(sil.detach()[~live], torch.zeros(int((~live).sum()), dtype=DT))
    cot = torch.randn(1, 16, 16, generator=torch.Generator().manual_seed(2), dtype=DT)
    (g,) = torch.autograd.grad((sil * cot).sum(), pix, retain_graph=True)
    (e,) = torch.autograd.grad((expect * cot).sum(), pix)
    assert torch.allclose(g, e, atol=1e-12) and float(g.abs().max()) > 0


def _softras_formula(colors, fr, sigma, gamma, bg, znear, zfar):
    """Direct transcription of SoftRas eq. 6 (exponentials are safe at the gammas used)."""
    prob = torch.sigmoid(-fr.dist2 / sigma) * fr.mask
    zi = (zfar - fr.depth) / (zfar - znear)
    zmax = torch.where(fr.mask, zi, torch.zeros_like(zi)).amax(-1, keepdim=True).clamp(min=1e-10)
    w = prob * torch.exp((zi - zmax) / gamma) * fr.mask
    wb = torch.exp((1e-10 - zmax) / gamma)
    out = ((w[..., None] * colors).sum(-2) + wb * bg) / (w.sum(-1, keepdim=True) + wb)
    return out.permute(0, 3, 1, 2)


def test_softmax_blend_matches_softras_formula():
    fr, pix = _frags()
    colors = torch.rand(*fr.face_index.shape, 3, dtype=DT)
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=DT)
    args = dict(sigma=0.8, gamma=0.05, znear=0.5, zfar=10.0)
    img = softmax_blend(colors, fr, background=bg, **args)
    assert torch.allclose(img, _softras_formula(colors, fr, bg=bg, **args), atol=1e-12)
    img.sum().backward()
    assert torch.isfinite(pix.grad).all()


def test_softmax_blend_of_mostly_empty_image_matches_formula_and_gradients():
    # under half of the pixels see a face: only those are blended, the rest take the
    # background exactly; values and gradients (colours, learnable background, vertices)
    # match the dense formula
    fr, pix, live = _mostly_empty()
    g = torch.Generator().manual_seed(1)
    colors = torch.rand(*fr.face_index.shape, 3, generator=g, dtype=DT, requires_grad=True)
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=DT, requires_grad=True)
    cot = torch.randn(1, 3, 16, 16, generator=g, dtype=DT)
    args = dict(sigma=0.5, gamma=0.05, znear=0.5, zfar=10.0)
    img = softmax_blend(colors, fr, background=bg, **args)
    expect = _softras_formula(colors, fr, bg=bg, **args)
    assert torch.allclose(img, expect, atol=1e-12)
    empty = img.detach()[0, :, ~live[0]]
    assert torch.equal(empty, bg.detach()[:, None].expand_as(empty))
    grads = torch.autograd.grad((img * cot).sum(), (colors, bg, pix), retain_graph=True)
    expect_grads = torch.autograd.grad((expect * cot).sum(), (colors, bg, pix))
    for a, b in zip(grads, expect_grads, strict=True):
        assert torch.allclose(a, b, atol=1e-10)


def test_softmax_blend_tiny_gamma_stays_finite():
    fr, pix = _frags()
    img = softmax_blend(torch.ones(*fr.face_index.shape, 1, dtype=DT), fr, sigma=0.8, gamma=1e-6)
    img.sum().backward()
    assert torch.isfinite(img).all() and torch.isfinite(pix.grad).all()


def test_interpolation_reproduces_linear_attributes():
    cam = _quad_cam()
    fr = rasterize_mesh(cam, QUAD, QUAD_FACES)
    pts = interpolate_face_attributes(fr, QUAD_FACES, QUAD)[0, ..., 0, :]  # world points
    _, d = cam.rays()
    hit = d[0] * (2.0 / d[0, ..., 2:3]) + torch.tensor([0, 0, -2.0], dtype=DT)
    m = fr.mask[0, ..., 0]
    assert torch.allclose(pts[m], hit[m], atol=1e-12)


def test_normals():
    n = face_normals(QUAD, QUAD_FACES)
    assert torch.allclose(n, torch.tensor([[0, 0, -1.0]] * 2, dtype=DT))
    assert torch.allclose(vertex_normals(QUAD, QUAD_FACES), torch.tensor([[0, 0, -1.0]] * 4, dtype=DT))


def test_lambert_and_phong_values():
    pts = torch.zeros(1, 1, 1, 1, 3, dtype=DT)
    normal = torch.tensor([0.0, 0, -1], dtype=DT).expand_as(pts)
    albedo = torch.full_like(pts, 0.5)
    centre = torch.tensor([[0.0, 0, -2]], dtype=DT)
    angle = math.radians(60)
    light = DirectionalLights(torch.tensor([math.sin(angle), 0, -math.cos(angle)], dtype=DT),
                              ambient=(0.1,) * 3, diffuse=(1.0,) * 3, specular=(0.0,) * 3)
    out = phong_shading(pts, normal, albedo, light, centre)
    assert torch.allclose(out, torch.full_like(out, 0.5 * (0.1 + math.cos(angle))))
    # specular: light straight along the normal, viewer on the normal: full highlight
    light = PointLights(torch.tensor([0.0, 0, -5], dtype=DT), ambient=(0.0,) * 3, diffuse=(0.0,) * 3,
                        specular=(0.7,) * 3)
    out = phong_shading(pts, normal, albedo, light, centre)
    assert torch.allclose(out, torch.full_like(out, 0.7))


def test_texture_sampling_orientation():
    cam = _quad_cam()
    fr = rasterize_mesh(cam, QUAD, QUAD_FACES)
    uv = torch.tensor([[0.0, 1], [1, 1], [1, 0], [0, 0]], dtype=DT)  # world y down = image down
    tex = torch.zeros(3, 2, 2, dtype=DT)
    tex[0, 0, :] = 1.0  # top row red
    tex[2, 1, :] = 1.0  # bottom row blue
    col = sample_texture(fr, QUAD_FACES, uv, tex)[0, ..., 0, :]
    assert torch.allclose(col[5, 8], torch.tensor([1.0, 0, 0], dtype=DT))  # upper image half
    assert torch.allclose(col[10, 8], torch.tensor([0.0, 0, 1], dtype=DT))


@pytest.mark.parametrize("sigma", [0.0, 0.5])
def test_render_mesh_gradients_reach_camera_and_colours(sigma):
    cam = _quad_cam(learn_pose=True, learn_intrinsics=True)
    colors = torch.rand(4, 3, dtype=DT, requires_grad=True)
    light = PointLights(torch.tensor([0.5, -0.5, -3.0], dtype=DT))
    out = render_mesh(cam, QUAD, QUAD_FACES, colors=colors, lights=light, background=(0.0, 0.5, 1.0),
                      blur_sigma=sigma, faces_per_pixel=2)
    assert out.image.shape == (1, 3, 16, 16) and out.alpha.shape == (1, 16, 16)
    assert torch.allclose(out.image[0, :, 0, 0], torch.tensor([0.0, 0.5, 1.0], dtype=DT), atol=1e-6)
    (out.image.sum() + out.alpha.sum()).backward()
    assert colors.grad.abs().sum() > 0
    if sigma > 0:  # only soft edges move with the camera
        assert cam.delta.grad.abs().sum() > 0 and torch.isfinite(cam.delta.grad).all()


def test_validation():
    fr, _ = _frags()
    with pytest.raises(ValueError, match="sigma"):
        soft_silhouette(fr, sigma=0.0)
    with pytest.raises(ShapeError, match="attributes"):
        interpolate_face_attributes(fr, torch.arange(9).reshape(3, 3), torch.zeros(2, 9, 3, 3))
    with pytest.raises(ShapeError, match="background"):
        softmax_blend(torch.zeros(*fr.face_index.shape, 3, dtype=DT), fr, sigma=1.0, background=(0.0, 1.0))
    assert isinstance(fr, Fragments)


def test_render_mesh_with_texture_and_soft_blend():
    cam = _quad_cam()
    uv = torch.tensor([[0.0, 1], [1, 1], [1, 0], [0, 0]], dtype=DT)
    tex = torch.zeros(3, 2, 2, dtype=DT)
    tex[1] = 1.0  # green
    tex = tex.requires_grad_()
    out = render_mesh(cam, QUAD, QUAD_FACES, texture=(QUAD_FACES, uv, tex), background=0.0,
                      blur_sigma=0.3, faces_per_pixel=2)
    # pixel (row 6, col 9) is 2 px inside one face; the diagonal is an internal SoftRas edge
    assert torch.allclose(out.image[0, :, 6, 9], torch.tensor([0.0, 1.0, 0.0], dtype=DT), atol=1e-4)
    assert float(out.alpha.detach()[0, 6, 9]) > 0.99 and float(out.alpha.detach()[0, 0, 0]) < 1e-3
    out.image.sum().backward()
    assert tex.grad[1].sum() > 0


@pytest.mark.parametrize("per_camera", [False, True])
def test_interpolate_face_attributes_matches_a_dense_gather(per_camera):
    # two cameras, K = 3 soft fragments (many empty entries), shared or per-camera attributes;
    # values and gradients (to the attributes and the barycentrics) against a plain gather
    g = torch.Generator().manual_seed(0)
    pix = torch.rand(2, 9, 2, generator=g, dtype=DT) * 6
    faces = torch.arange(9).reshape(3, 3)
    fr = rasterize_mesh_screen(pix.requires_grad_(), torch.ones(2, 9, dtype=DT), faces,
                               height=6, width=6, faces_per_pixel=3, blur_sigma=0.5)
    shape = (2, 9, 4) if per_camera else (9, 4)
    att = torch.randn(shape, generator=g, dtype=DT, requires_grad=True)
    out = interpolate_face_attributes(fr, faces, att)
    a = att if per_camera else att.expand(2, -1, -1)
    vid = faces[fr.face_index.clamp(min=0)]  # (N, H, W, K, 3)
    vals = torch.stack([a[n][vid[n]] for n in range(2)])  # (N, H, W, K, 3, C)
    ref = (fr.bary.unsqueeze(-1) * vals).sum(-2) * fr.mask.unsqueeze(-1)
    assert 0 < int(fr.mask.sum()) < fr.mask.numel()
    assert torch.allclose(out, ref, atol=1e-12)
    cot = torch.randn(out.shape, generator=g, dtype=DT)
    ga = torch.autograd.grad((out * cot).sum(), (att, pix), retain_graph=True)
    gb = torch.autograd.grad((ref * cot).sum(), (att, pix))
    for x, y in zip(ga, gb, strict=True):
        assert torch.allclose(x, y, atol=1e-10)


def test_interpolation_reads_the_fragments_it_is_given():
    # the rasteriser's compact copy of the filled slots is used only while face_index and bary
    # are its own tensors: a replaced bary (or a hand-made Fragments) takes the dense path
    import dataclasses

    fr, pix = _frags(k=2)
    faces = torch.arange(9).reshape(3, 3)
    att = torch.randn(9, 2, dtype=DT)
    sel, b = fr.filled()
    assert torch.equal(sel, torch.nonzero(fr.mask.reshape(-1)).squeeze(-1))
    assert torch.equal(b, fr.bary.reshape(-1, 3)[sel])
    flipped = dataclasses.replace(fr, bary=fr.bary.flip(-1))
    out = interpolate_face_attributes(flipped, faces, att)
    vid = faces[flipped.face_index.clamp(min=0)]
    ref = (flipped.bary.unsqueeze(-1) * att[vid]).sum(-2) * flipped.mask.unsqueeze(-1)
    assert torch.allclose(out, ref, atol=1e-12)
    assert not torch.allclose(out, interpolate_face_attributes(fr, faces, att))
    plain = Fragments(fr.face_index, fr.bary, fr.depth, fr.dist, fr.dist2)
    assert torch.allclose(interpolate_face_attributes(plain, faces, att),
                          interpolate_face_attributes(fr, faces, att), atol=0)
    # the vertex ids kept by the rasteriser serve only the faces tensor it was given; other
    # index faces (UV faces, say) are gathered afresh
    own = fr._pairs[4]
    assert own is not faces and torch.equal(own, faces)
    assert torch.equal(interpolate_face_attributes(fr, own, att),
                       interpolate_face_attributes(fr, faces, att))
    rotated = faces[:, [1, 2, 0]]
    vid = rotated[fr.face_index.clamp(min=0)]
    ref = (fr.bary.unsqueeze(-1) * att[vid]).sum(-2) * fr.mask.unsqueeze(-1)
    assert torch.allclose(interpolate_face_attributes(fr, rotated, att), ref, atol=1e-12)


def test_shader_sigma_may_be_a_tensor_with_a_gradient():
    fr, _ = _frags(k=3)
    sigma = torch.tensor(0.8, dtype=DT, requires_grad=True)
    colors = torch.rand(*fr.face_index.shape, 3, dtype=DT)
    loss = softmax_blend(colors, fr, sigma=sigma).sum() + soft_silhouette(fr, sigma=sigma).sum()
    (g,) = torch.autograd.grad(loss, sigma)
    assert torch.isfinite(g) and float(g.abs()) > 0
    assert torch.allclose(soft_silhouette(fr, sigma=sigma), soft_silhouette(fr, sigma=0.8))
