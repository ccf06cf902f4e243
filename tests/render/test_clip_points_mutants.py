"""Near-plane clipping of several cameras at once, and render_points' argument checks
(mutation-testing survivors)."""

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import render_points
from torchcam3d.render.clip import clip_near_plane

DT = torch.float64


def _mesh():
    # three faces: one with a vertex behind z = 0.5, one with two behind, one wholly in front
    v = torch.tensor([[0.0, 0, 0.2], [1, 0, 1.5], [0, 1, 2.0],
                      [2, 0, 0.1], [3, 0, 0.3], [2, 1, 1.2],
                      [4, 0, 1.0], [5, 0, 1.1], [4, 1, 1.3]], dtype=DT)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    return v, faces


def test_clipping_two_cameras_at_once_equals_clipping_each():
    v, faces = _mesh()
    # the second camera sees the same mesh shifted and stretched in depth, same crossing faces
    v2 = v.clone()
    v2[:, 0] += 0.3
    v2[:, 2] = v2[:, 2] * 1.1 + 0.01
    both = clip_near_plane(torch.stack((v, v2)), faces, 0.5)
    for n, vn in enumerate((v, v2)):
        one = clip_near_plane(vn[None], faces, 0.5)
        assert torch.equal(both.faces, one.faces)
        assert torch.equal(both.source, one.source)
        assert torch.equal(both.valid[n], one.valid[0])
        assert torch.allclose(both.verts_cam[n], one.verts_cam[0], rtol=1e-14, atol=0)
        assert torch.allclose(both.weights[n], one.weights[0], rtol=1e-14, atol=0)


def test_clipped_sub_triangles_start_on_the_near_plane():
    v, faces = _mesh()
    out = clip_near_plane(torch.stack((v, v * 1.2)), faces, 0.5)
    assert out.source.tolist() == [0, 0, 1, 1]
    assert out.valid.tolist() == [[False, False, True, True, True, True, False]] * 2
    new = out.verts_cam[:, v.shape[0]:]  # (2, 12, 3): 2 sub-triangles x 3 vertices per face
    # face 0 (one vertex behind): quad split into two triangles, vertices on or in front
    z = new[..., 2]
    assert bool((z[:, :6] >= 0.5 - 1e-12).all())
    # face 1 (two behind): one triangle with two vertices on the plane
    tri = z[:, 6:9]
    assert torch.allclose(tri.sort(-1).values[:, :2], torch.full((2, 2), 0.5, dtype=DT))
    # the sub-vertices are the barycentric mixtures of the face vertices given by weights
    src = v[faces[out.source]]  # (4, 3, 3)
    w0 = out.weights[0]
    assert torch.allclose(torch.einsum("svw,swc->svc", w0, src).reshape(-1, 3), new[0])


def _cam():
    K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]], dtype=DT)
    T = torch.eye(4, dtype=DT)
    T[2, 3] = 3.0
    return PinholeCamera(K=K, cam_from_world=T, height=16, width=16)


def test_render_points_names_a_radius_of_another_dtype():
    pts = torch.zeros(2, 3, dtype=DT)
    col = torch.ones(2, 3, dtype=DT)
    with pytest.raises(ValueError, match="radius"):
        render_points(_cam(), pts, col, radius=torch.tensor([0.1, 0.2], dtype=torch.float32))


def test_render_points_names_non_finite_colors():
    pts = torch.zeros(2, 3, dtype=DT)
    col = torch.ones(2, 3, dtype=DT)
    col[1, 0] = float("nan")
    with pytest.raises(ValueError, match="colors"):
        render_points(_cam(), pts, col, radius=0.1)
