"""The native face selection (torchcam3d/_csrc/mesh_select.c) picks the PyTorch kernels' faces.

The rasteriser's default backend selects each pixel's K faces in C; the PyTorch selection
(``set_backend("eager")``) is the reference, face for face and in the same order, over hard
and soft modes, both orders, K = 1 and K > 1, float32 and float64, several cameras,
orthographic cameras, meshes partly off screen and behind the camera, and exact ties.
"""

from __future__ import annotations

import pytest
import torch

import torchcam3d as tc
from torchcam3d import _native
from torchcam3d.cameras import OrthographicCamera, PinholeCamera
from torchcam3d.lie import se3_exp
from torchcam3d.render import _mesh_kernels, rasterize_mesh, rasterize_mesh_screen

from ._scenes import bunny, bunny_camera

pytestmark = [pytest.mark.skipif(_native.load("mesh_select") is None,
                                reason="native kernel unavailable (no C compiler)"),
              pytest.mark.usefixtures("native_backend")]


def _both(fn):
    calls = []
    real = _mesh_kernels._select_faces_native
    with pytest.MonkeyPatch.context() as m:
        m.setattr(_mesh_kernels, "_select_faces_native",
                  lambda *a, **k: calls.append(1) or real(*a, **k))
        with torch.no_grad():
            native = fn()
    assert calls, "the native selection did not run"
    with torch.no_grad(), tc.set_backend("eager"):
        eager = fn()
    return native, eager


def _assert_same(native, eager):
    assert torch.equal(native.face_index, eager.face_index)
    for name in ("bary", "depth", "dist", "dist2"):
        assert torch.equal(getattr(native, name), getattr(eager, name)), name


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("k, sigma, order", [
    (1, 0.0, "depth"), (4, 0.0, "depth"), (1, 0.8, "depth"), (8, 1.64, "depth"),
    (3, 0.5, "distance"), (8, 2.0, "distance"),
])
def test_bunny_faces_match_the_pytorch_selection(dtype, k, sigma, order):
    verts, faces = bunny(dtype)
    cam = bunny_camera(96, dtype)
    native, eager = _both(lambda: rasterize_mesh(cam, verts, faces, faces_per_pixel=k,
                                                 blur_sigma=sigma, order=order))
    _assert_same(native, eager)
    assert bool((native.face_index[..., 0] >= 0).any())


def test_several_cameras_partly_off_screen_and_behind():
    verts, faces = bunny(torch.float32)
    g = torch.Generator().manual_seed(3)
    base = bunny_camera(64, torch.float32).cam_from_world.detach()
    T = se3_exp(torch.randn(3, 6, generator=g) * torch.tensor([0.6, 0.6, 0.8, 0.3, 0.3, 0.3])) @ base
    cam = PinholeCamera(K=bunny_camera(64, torch.float32).K.expand(3, 3, 3), cam_from_world=T,
                        height=64, width=80)
    for k, sigma in ((1, 0.0), (5, 1.0)):
        native, eager = _both(lambda k=k, sigma=sigma: rasterize_mesh(
            cam, verts, faces, faces_per_pixel=k, blur_sigma=sigma, clip_near=False))
        _assert_same(native, eager)


def test_orthographic_keys():
    verts, faces = bunny(torch.float64)
    T = bunny_camera(64, torch.float64).cam_from_world.detach()
    K = torch.tensor([[40.0, 0, 32], [0, 40.0, 32], [0, 0, 1]], dtype=torch.float64)  # px / unit
    cam = OrthographicCamera(K=K, cam_from_world=T, height=64, width=64)
    native, eager = _both(lambda: rasterize_mesh(cam, verts, faces, faces_per_pixel=4,
                                                 blur_sigma=0.7))
    _assert_same(native, eager)


@pytest.mark.parametrize("k, sigma, order", [(1, 0.0, "depth"), (3, 0.6, "depth"),
                                             (3, 0.6, "distance")])
def test_exact_ties_go_to_the_smaller_face(k, sigma, order):
    """Two copies of every face at the same depth, vertices on pixel centres: every key ties
    exactly, and the smaller face id must come first in both selections."""
    pix = torch.tensor([[[2.5, 2.5], [9.5, 2.5], [2.5, 9.5], [9.5, 9.5]]])
    depth = torch.full((1, 4), 2.0)
    faces = torch.tensor([[0, 1, 2], [1, 3, 2], [0, 1, 2], [1, 3, 2]])
    native, eager = _both(lambda: rasterize_mesh_screen(
        pix, depth, faces, height=12, width=12, faces_per_pixel=k, blur_sigma=sigma, order=order))
    _assert_same(native, eager)
    # pixel (4, 4) lies in faces 0 and 2 and within the blur radius of 1 and 3; equal depth
    # keys rank by face id, equal distances too
    expected = {(1, "depth"): [0], (3, "depth"): [0, 1, 2], (3, "distance"): [0, 2, 1]}
    assert native.face_index[0, 4, 4].tolist() == expected[k, order]


def test_random_soup_with_slivers_and_a_face_outside():
    g = torch.Generator().manual_seed(7)
    n = 300
    pix = torch.rand(1, 3 * n, 2, generator=g) * torch.tensor([70.0, 50.0]) - 5
    depth = 1 + 3 * torch.rand(1, 3 * n, generator=g)
    faces = torch.arange(3 * n).view(n, 3)
    pix[0, 3:6] = torch.tensor([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])  # zero area: culled
    pix[0, 6:9] += 1000  # off screen
    for k, sigma, order in ((1, 0.0, "depth"), (6, 1.5, "depth"), (6, 1.5, "distance")):
        native, eager = _both(lambda k=k, sigma=sigma, order=order: rasterize_mesh_screen(
            pix, depth, faces, height=48, width=64, faces_per_pixel=k, blur_sigma=sigma,
            order=order))
        _assert_same(native, eager)


def test_gradients_match_the_pytorch_selection():
    verts, faces = bunny(torch.float64)
    cam = bunny_camera(32, torch.float64)

    def grad():
        v = verts.clone().requires_grad_()
        frags = rasterize_mesh(cam, v, faces, faces_per_pixel=3, blur_sigma=0.5)
        (frags.dist2 * (frags.face_index >= 0) + frags.depth.nan_to_num(0)).sum().backward()
        return v.grad

    native = grad()
    with tc.set_backend("eager"):
        eager = grad()
    assert bool(native.abs().sum() > 0)
    assert torch.equal(native, eager)


@pytest.mark.parametrize("threads", [2, 3, 7])
def test_row_bands_over_threads_change_nothing(monkeypatch, threads):
    verts, faces = bunny(torch.float32)
    cam = bunny_camera(64, torch.float32)
    monkeypatch.setattr(_native, "MIN_PER_THREAD", 1)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for k, sigma in ((1, 0.0), (4, 0.9)):
            native, eager = _both(lambda k=k, sigma=sigma: rasterize_mesh(
                cam, verts, faces, faces_per_pixel=k, blur_sigma=sigma))
            _assert_same(native, eager)
    finally:
        torch.set_num_threads(before)
