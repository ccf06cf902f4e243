"""Shading and render_points details (mutation-testing survivors)."""

import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import render_points
from torchcam3d.render.shading import DirectionalLights, phong_shading

DT = torch.float64


def test_lambert_shading_normalises_each_normal_on_its_own():
    # four pixels, unnormalised normals of different lengths; light straight down -z
    normals = torch.tensor([[0.0, 0, -2.0], [0, 0, -0.5], [0, 3.0, -3.0], [0, 0, 1e-3]],
                           dtype=DT).reshape(1, 2, 2, 1, 3)
    points = torch.zeros(1, 2, 2, 1, 3, dtype=DT)
    albedo = torch.ones(1, 2, 2, 1, 3, dtype=DT)
    lights = DirectionalLights(direction_to_light=torch.tensor([0.0, 0, -1], dtype=DT),
                               ambient=(0.1, 0.1, 0.1), diffuse=(0.9, 0.9, 0.9),
                               specular=(0.0, 0.0, 0.0))
    cam = torch.tensor([[0.0, 0, -5]], dtype=DT)
    out = phong_shading(points, normals, albedo, lights, cam).reshape(4, 3)[:, 0]
    # n.l per pixel: 1, 1, cos 45 deg, 1 (the last normal is flipped to face the camera)
    expect = 0.1 + 0.9 * torch.tensor([1.0, 1.0, 0.5 ** 0.5, 1.0], dtype=DT)
    assert torch.allclose(out, expect, rtol=1e-12)


def test_render_points_chunk_size_one_equals_the_default():
    K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT)
    T[2, 3] = 3.0
    cam = PinholeCamera(K=K, cam_from_world=T, height=16, width=16)
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(5, 3, generator=g, dtype=DT) - 0.5) * 1.5
    col = torch.rand(5, 3, generator=g, dtype=DT)
    a = render_points(cam, pts, col, radius=0.15)
    b = render_points(cam, pts, col, radius=0.15, chunk_size=1)
    assert float(a.alpha.max()) > 0.5
    assert torch.allclose(a.image, b.image, rtol=1e-12, atol=1e-14)
    assert torch.allclose(a.alpha, b.alpha, rtol=1e-12, atol=1e-14)
