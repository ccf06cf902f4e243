"""The z-buffer keeps the nearest face, under orthographic and pinhole cameras alike.

Two overlapping faces at different depths, listed in both orders: the nearer one must win in
the rasteriser's fragments and in ``render_mesh``'s image and depth (an inverted depth key,
e.g. ``+z`` instead of ``-z`` for orthographic cameras, keeps the farthest face).
"""

import pytest
import torch

from torchcam3d.cameras import OrthographicCamera, PinholeCamera
from torchcam3d.render import rasterize_mesh, render_mesh

DT = torch.float64


def _ortho():
    K = torch.tensor([[4.0, 0, 8], [0, 4.0, 8], [0, 0, 1]], dtype=DT)
    return OrthographicCamera(K=K, cam_from_world=torch.eye(4, dtype=DT), height=16, width=16)


def _pinhole():
    K = torch.tensor([[8.0, 0, 8], [0, 8.0, 8], [0, 0, 1]], dtype=DT)
    return PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=DT), height=16, width=16)


def _two_squares(z_near, z_far, size=5.0):
    """Two camera-facing squares (2 triangles each) covering the whole image; their diagonal
    passes through no pixel centre, so every pixel sees exactly one face of each square."""
    s, o = size, 0.7
    quad = torch.tensor([[-s, -s + o], [s, -s + o], [s, s + o], [-s, s + o]], dtype=DT)
    near = torch.cat((quad, torch.full((4, 1), z_near, dtype=DT)), 1)
    far = torch.cat((quad, torch.full((4, 1), z_far, dtype=DT)), 1)
    verts = torch.cat((near, far))
    near_faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    return verts, near_faces, near_faces + 4


@pytest.mark.parametrize("camera", [_ortho, _pinhole])
@pytest.mark.parametrize("near_first", [True, False])
def test_nearest_face_wins(camera, near_first):
    cam = camera()
    verts, nf, ff = _two_squares(1.5, 3.0)
    faces = torch.cat((nf, ff)) if near_first else torch.cat((ff, nf))
    near_ids = {0, 1} if near_first else {2, 3}
    fr = rasterize_mesh(cam, verts, faces)
    m = fr.mask[0, ..., 0]
    assert bool(m.all())
    ids = set(fr.face_index[0, ..., 0][m].unique().tolist())
    assert ids <= near_ids and ids
    assert torch.allclose(fr.depth[0, ..., 0], torch.full((16, 16), 1.5, dtype=DT), atol=1e-12)


@pytest.mark.parametrize("camera", [_ortho, _pinhole])
def test_two_faces_per_pixel_are_sorted_near_to_far(camera):
    cam = camera()
    verts, nf, ff = _two_squares(1.5, 3.0)
    fr = rasterize_mesh(cam, verts, torch.cat((ff, nf)), faces_per_pixel=2)
    assert bool(fr.mask[0].all())
    assert torch.allclose(fr.depth[0, ..., 0], torch.full((16, 16), 1.5, dtype=DT), atol=1e-12)
    assert torch.allclose(fr.depth[0, ..., 1], torch.full((16, 16), 3.0, dtype=DT), atol=1e-12)
    assert set(fr.face_index[0, ..., 0].unique().tolist()) <= {2, 3}
    assert set(fr.face_index[0, ..., 1].unique().tolist()) <= {0, 1}


@pytest.mark.parametrize("camera", [_ortho, _pinhole])
@pytest.mark.parametrize("near_first", [True, False])
def test_render_mesh_shows_the_nearer_colour(camera, near_first):
    cam = camera()
    verts, nf, ff = _two_squares(1.5, 3.0)
    faces = torch.cat((nf, ff)) if near_first else torch.cat((ff, nf))
    colors = torch.zeros(8, 3, dtype=DT)
    colors[:4, 0] = 1.0  # the near square is red
    colors[4:, 2] = 1.0  # the far one blue
    out = render_mesh(cam, verts, faces, colors=colors)
    red = torch.tensor([1.0, 0.0, 0.0], dtype=DT)[:, None, None].expand(3, 16, 16)
    assert torch.allclose(out.image[0], red, atol=1e-12)
    assert torch.allclose(out.depth[0], torch.full((16, 16), 1.5, dtype=DT), atol=1e-12)
    assert torch.allclose(out.alpha[0], torch.ones(16, 16, dtype=DT))


def test_orthographic_crossing_faces_switch_at_the_intersection():
    # a tilted square z = 2 + 0.5 x crosses the plane z = 2 at x = 0: the tilted face is in
    # front for x < 0 and behind for x > 0 (orthographic: pixel column u = 4 x + 8)
    cam = _ortho()
    s = 5.0
    quad = torch.tensor([[-s, -s], [s, -s], [s, s], [-s, s]], dtype=DT)
    flat = torch.cat((quad, torch.full((4, 1), 2.0, dtype=DT)), 1)
    tilt = torch.cat((quad, (2.0 + 0.5 * quad[:, :1])), 1)
    verts = torch.cat((flat, tilt))
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    fr = rasterize_mesh(cam, verts, faces)
    u = torch.arange(16, dtype=DT) + 0.5
    x = (u - 8) / 4
    expect = torch.minimum(torch.full_like(x, 2.0), 2.0 + 0.5 * x).expand(16, 16)
    assert torch.allclose(fr.depth[0, ..., 0], expect, atol=1e-12)
    left = fr.face_index[0, :, :8, 0]
    right = fr.face_index[0, :, 8:, 0]
    assert set(left.unique().tolist()) <= {2, 3}
    assert set(right.unique().tolist()) <= {0, 1}
