"""rasterize_mesh / rasterize_mesh_screen against the reference rasteriser, gradients, edge cases."""

from __future__ import annotations

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.cameras import OrthographicCamera, PinholeCamera
from torchcam3d.render import rasterize_mesh, rasterize_mesh_screen, sigma_from_ndc
from torchcam3d.render._reference import rasterize_reference

H, W = 6, 7


def _scene(dtype, n=1, f=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([W, H], dtype=dtype)
    centre = torch.rand(n, f, 1, 2, generator=g, dtype=dtype) * scale
    pix = (centre + 0.5 * W * torch.randn(n, f, 3, 2, generator=g, dtype=dtype)).reshape(n, 3 * f, 2)
    z = torch.rand(n, 3 * f, generator=g, dtype=dtype) * 2 + 1
    faces = torch.arange(3 * f).reshape(f, 3)
    return pix.requires_grad_(), z.requires_grad_(), faces


def _rel(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-30))


_F32, _F64 = torch.float32, torch.float64


@pytest.mark.parametrize("dtype,k,sigma,order", [
    (_F64, 1, 0.0, "depth"), (_F64, 3, 0.0, "depth"), (_F64, 1, 0.7, "depth"),
    (_F64, 3, 0.7, "depth"), (_F64, 2, 0.7, "distance"), (_F32, 3, 0.0, "depth"),
    (_F32, 3, 0.7, "depth"),
])
def test_matches_reference_values_and_vjp(dtype, k, sigma, order):
    pix, z, faces = _scene(dtype)
    kw = dict(height=H, width=W, faces_per_pixel=k, blur_sigma=sigma, order=order)
    fast = rasterize_mesh_screen(pix, z, faces, **kw)
    ref = rasterize_reference(pix, z, faces, **kw)
    assert torch.equal(fast.face_index, ref.face_index)
    assert int(fast.mask.sum()) > 10
    tol = 1e-5 if dtype == torch.float64 else 2e-4
    for name in ("bary", "depth", "dist", "dist2"):
        assert torch.allclose(getattr(fast, name), getattr(ref, name), atol=tol, rtol=tol), name
    g = torch.Generator().manual_seed(1)
    cot = [torch.randn(getattr(fast, n).shape, generator=g, dtype=dtype) for n in ("bary", "depth", "dist2")]

    def vjp(fr):
        out = sum((getattr(fr, n) * c).sum() for n, c in zip(("bary", "depth", "dist2"), cot, strict=True))
        return torch.autograd.grad(out, (pix, z))

    for a, b in zip(vjp(fast), vjp(ref), strict=True):
        assert _rel(a, b) < (1e-4 if dtype == torch.float64 else 1e-3)


def test_chunking_gives_identical_fragments():
    pix, z, faces = _scene(torch.float64, n=2, f=6)
    for k, sigma in ((1, 0.0), (3, 0.5)):
        big = rasterize_mesh_screen(pix, z, faces, height=H, width=W, faces_per_pixel=k, blur_sigma=sigma)
        small = rasterize_mesh_screen(pix, z, faces, height=H, width=W, faces_per_pixel=k,
                                      blur_sigma=sigma, chunk_size=7)
        assert torch.equal(big.face_index, small.face_index)
        assert torch.equal(big.depth, small.depth)


@pytest.mark.parametrize("sigma", [0.0, 0.6])
def test_gradcheck_float64(sigma):
    pix, z, faces = _scene(torch.float64, n=1, f=3, seed=3)
    pix, z = pix.detach(), z.detach()

    def f(p, zz):
        fr = rasterize_mesh_screen(p, zz, faces, height=6, width=7, faces_per_pixel=2, blur_sigma=sigma)
        return fr.bary, fr.depth, fr.dist2, fr.dist

    assert torch.autograd.gradcheck(f, (pix.requires_grad_(), z.requires_grad_()), eps=1e-6, atol=1e-5)


def test_perspective_correct_depth_matches_plane():
    # a tilted plane z = 2 + 0.5 x seen by a pinhole: rasterised depth equals the ray-plane hit
    K = torch.tensor([[10.0, 0, 8], [0, 10.0, 8], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=torch.float64), height=16, width=16)
    verts = torch.tensor([[-2.0, -2, 1], [2, -2, 3], [2, 2, 3], [-2, 2, 1]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    fr = rasterize_mesh(cam, verts, faces)
    _, d = cam.rays()
    t = 2.0 / (d[..., 2] - 0.5 * d[..., 0])  # ray x = t d hits z - 0.5 x = 2
    z = t * d[..., 2]
    m = fr.mask[..., 0]
    assert int(m.sum()) > 100
    assert torch.allclose(fr.depth[..., 0][m], z[m], rtol=1e-12)
    # and the barycentrics interpolate the world points to the hit point
    pts = (fr.bary[..., 0, :, None] * verts[faces[fr.face_index[..., 0].clamp(min=0)]]).sum(-2)
    assert torch.allclose(pts[m], (t[..., None] * d)[m], atol=1e-12)


def test_orthographic_camera_uses_affine_interpolation():
    K = torch.tensor([[4.0, 0, 8], [0, 4.0, 8], [0, 0, 1]], dtype=torch.float64)
    cam = OrthographicCamera(K=K, cam_from_world=torch.eye(4, dtype=torch.float64), height=16, width=16)
    verts = torch.tensor([[-2.0, -2, 1], [2, -2, 3], [2, 2, 3], [-2, 2, 1]], dtype=torch.float64)
    fr = rasterize_mesh(cam, verts, torch.tensor([[0, 1, 2], [0, 2, 3]]))
    x = (torch.arange(16, dtype=torch.float64) + 0.5 - 8) / 4
    m = fr.mask[0, ..., 0]
    expect = (2 + 0.5 * x).expand(16, 16)
    assert torch.allclose(fr.depth[0, ..., 0][m], expect[m], rtol=1e-12)


def _cam(n=1, dtype=torch.float64, **kw):
    K = torch.tensor([[12.0, 0, 8], [0, 12.0, 8], [0, 0, 1]], dtype=dtype)
    T = torch.eye(4, dtype=dtype).repeat(n, 1, 1)
    T[:, 2, 3] = 3.0
    T[:, 0, 3] = torch.linspace(0, 0.3, n, dtype=dtype)
    return PinholeCamera(K=K.expand(n, 3, 3), cam_from_world=T, height=16, width=16, **kw)


def test_per_camera_vertices_equal_separate_renders():
    cam = _cam(2)
    tri = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0.5]], dtype=torch.float64)
    verts = torch.stack((tri, tri * 0.5))
    faces = torch.tensor([[0, 1, 2]])
    both = rasterize_mesh(cam, verts, faces)
    for i in range(2):
        one = rasterize_mesh(cam[i], verts[i], faces)
        assert torch.equal(both.face_index[i], one.face_index[0])
        assert torch.allclose(both.depth[i], one.depth[0])


def test_backface_culling():
    cam = _cam()
    ccw_seen_from_camera = torch.tensor([[-1.0, -1, 0], [0, 1, 0], [1, -1, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    # the camera is at z = -3 looking along +z; the face normal (v1-v0)x(v2-v0) points to -z
    assert int(rasterize_mesh(cam, ccw_seen_from_camera, faces, cull_backfaces=True).mask.sum()) > 0
    assert int(rasterize_mesh(cam, ccw_seen_from_camera, faces.flip(-1), cull_backfaces=True).mask.sum()) == 0
    assert int(rasterize_mesh(cam, ccw_seen_from_camera, faces.flip(-1)).mask.sum()) > 0


@pytest.mark.parametrize("clip", [False, True])
def test_faces_crossing_near_plane_without_nan_gradients(clip):
    cam = _cam(learn_pose=True)
    verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, -3.5],  # crosses z_cam = 0
                          [-1.0, -1, 1], [1, -1, 1], [0, 1, 1]], dtype=torch.float64, requires_grad=True)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    fr = rasterize_mesh(cam, verts, faces, blur_sigma=0.5, faces_per_pixel=2, clip_near=clip,
                        znear=0.05)
    # culled without clipping; clipped to its visible part (and still face 0) with it
    assert set(fr.face_index.unique().tolist()) == ({-1, 0, 1} if clip else {-1, 1})
    (fr.dist2.sum() + fr.depth.sum() + fr.bary.sum()).backward()
    assert torch.isfinite(verts.grad).all() and torch.isfinite(cam.delta.grad).all()
    assert (verts.grad[:3].abs().sum() > 0) == clip


def test_degenerate_triangles_and_pixel_centre_vertices_have_finite_gradients():
    # zero-area face, a face with coincident vertices, and a face whose vertices and edges lie
    # exactly on pixel centres
    pix = torch.tensor([[[1.0, 1], [3, 3], [5, 5],  # collinear
                         [2.0, 2], [2, 2], [6, 1],  # two equal vertices
                         [0.5, 0.5], [6.5, 0.5], [0.5, 6.5]]], dtype=torch.float64, requires_grad=True)
    z = torch.ones(1, 9, dtype=torch.float64, requires_grad=True)
    faces = torch.arange(9).reshape(3, 3)
    for sigma in (0.0, 0.5):
        fr = rasterize_mesh_screen(pix, z, faces, height=8, width=8, faces_per_pixel=3, blur_sigma=sigma)
        assert set(fr.face_index.unique().tolist()) <= {-1, 2}
        assert bool(fr.mask[0, 0, 0, 0])  # vertex exactly on the pixel centre (0.5, 0.5)
        g = torch.autograd.grad(fr.dist.sum() + fr.dist2.sum() + fr.depth.sum() + fr.bary.sum(), (pix, z))
        assert all(torch.isfinite(x).all() for x in g)


def test_gradients_reach_camera_pose_intrinsics_and_distortion():
    cam = _cam(learn_pose=True, learn_intrinsics=True, learn_distortion=True,
               distortion=torch.zeros(5, dtype=torch.float64))
    verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0.5]], dtype=torch.float64)
    fr = rasterize_mesh(cam, verts, torch.tensor([[0, 1, 2]]), blur_sigma=1.0, faces_per_pixel=1)
    (torch.sigmoid(-fr.dist2) * fr.mask).sum().backward()
    for p in cam.parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all()
    assert cam.delta.grad.abs().sum() > 0


def test_sigma_from_ndc():
    assert sigma_from_ndc(1e-4, 256, 512) == pytest.approx(1e-4 * 128**2)


def test_validation_errors():
    pix, z, faces = _scene(torch.float64, n=2)
    with pytest.raises(ShapeError, match="pixels"):
        rasterize_mesh_screen(pix[0], z, faces, height=H, width=W)
    with pytest.raises(ShapeError, match="depth"):
        rasterize_mesh_screen(pix, z[:, :3], faces, height=H, width=W)
    with pytest.raises(ShapeError, match="faces"):
        rasterize_mesh_screen(pix, z, faces[:, :2], height=H, width=W)
    with pytest.raises(TypeError, match="integer"):
        rasterize_mesh_screen(pix, z, faces.double(), height=H, width=W)
    with pytest.raises(ValueError, match="outside"):
        rasterize_mesh_screen(pix, z, faces + 100, height=H, width=W)
    with pytest.raises(ValueError, match="faces_per_pixel"):
        rasterize_mesh_screen(pix, z, faces, height=H, width=W, faces_per_pixel=0)
    with pytest.raises(ValueError, match="blur_sigma"):
        rasterize_mesh_screen(pix, z, faces, height=H, width=W, blur_sigma=-1.0)
    with pytest.raises(ValueError, match="height and width"):
        rasterize_mesh_screen(pix, z, faces, height=0, width=W)
    with pytest.raises(ValueError, match="chunk_size"):
        rasterize_mesh_screen(pix, z, faces, height=H, width=W, chunk_size=0)
    with pytest.raises(ValueError, match="order"):
        rasterize_mesh_screen(pix, z, faces, height=H, width=W, order="random")
    cam = _cam(2)
    with pytest.raises(ShapeError, match="verts"):
        rasterize_mesh(cam, torch.zeros(3, 3, 3, dtype=torch.float64), faces[:1])
    with pytest.raises(ValueError, match="non-finite"):
        rasterize_mesh(cam, torch.full((3, 3), float("nan"), dtype=torch.float64), faces[:1])


@pytest.mark.parametrize("kw", [{}, {"faces_per_pixel": 4, "blur_sigma": 1.0},
                                {"faces_per_pixel": 4, "blur_sigma": 1.0, "order": "distance"}])
def test_rasteriser_names_the_device_of_every_tensor_it_makes(kw):
    """With torch's default device set elsewhere ('meta'), rasterising CPU inputs still runs
    on the CPU: no tensor is created on an ambient default device."""
    from torchcam3d.cameras import PinholeCamera

    cam = PinholeCamera.look_at([0.0, 0.1, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov=40.0,
                                height=24, width=24)
    verts = torch.tensor([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.0, 0.5, 0.0],
                          [0.0, 0.0, -0.3]])
    faces = torch.tensor([[0, 1, 2], [0, 1, 3], [1, 2, 3]])
    reference = rasterize_mesh(cam, verts, faces, **kw)
    previous = torch.get_default_device()
    torch.set_default_device("meta")
    try:
        frags = rasterize_mesh(cam, verts, faces, **kw)
    finally:
        torch.set_default_device(previous)
    for name in ("face_index", "bary", "depth", "dist"):
        assert getattr(frags, name).device.type == "cpu"
        assert torch.equal(getattr(frags, name), getattr(reference, name))
