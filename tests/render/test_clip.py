"""Near-plane clipping in rasterize_mesh against ray casting of the part in front."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import rasterize_mesh
from torchcam3d.render.clip import clip_near_plane

from ._scenes import _moller_trumbore

ZNEAR = 0.5
H = W = 24


def _camera(n=1):
    K = torch.tensor([[20.0, 0, 12.0], [0, 20.0, 12.0], [0, 0, 1]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64).expand(n, 4, 4).clone()
    return PinholeCamera(K=K, cam_from_world=T, height=H, width=W)


# world = camera frame; vertex z values straddle the near plane z = 0.5
ONE_BEHIND = torch.tensor([[-0.4, -0.3, 0.1], [0.5, -0.2, 1.5], [-0.1, 0.6, 1.2]],
                          dtype=torch.float64)
TWO_BEHIND = torch.tensor([[0.1, 0.05, 1.6], [0.8, -0.2, 0.2], [-0.5, 0.7, 0.3]],
                          dtype=torch.float64)
FACE = torch.tensor([[0, 1, 2]])


def _ray_cast(cam, verts):
    """Depth and world hit point per pixel centre of the triangle's part at z > ZNEAR."""
    o, d = cam.rays()
    o, d = o[0].reshape(-1, 3), d[0].reshape(-1, 3)
    v = verts[FACE[0]]
    t = _moller_trumbore(o, d, v[0].expand_as(o), v[1].expand_as(o), v[2].expand_as(o))
    hit = o + t.unsqueeze(-1) * d
    ok = torch.isfinite(t) & (hit[:, 2] > ZNEAR)
    return torch.where(ok, hit[:, 2], torch.inf).reshape(H, W), hit.reshape(H, W, 3)


@pytest.mark.parametrize("verts", [ONE_BEHIND, TWO_BEHIND], ids=["one_behind", "two_behind"])
def test_clipped_face_matches_ray_casting(verts):
    cam = _camera()
    frags = rasterize_mesh(cam, verts, FACE, znear=ZNEAR)
    z_ray, hit = _ray_cast(cam, verts)
    covered, rays = frags.mask[0, ..., 0], torch.isfinite(z_ray)
    assert int(rays.sum()) > 40 and int((covered != rays).sum()) <= 2  # edge pixels only
    both = covered & rays
    assert torch.allclose(frags.depth[0, ..., 0][both], z_ray[both], rtol=1e-9)
    assert int(frags.face_index[0, ..., 0][covered].abs().max()) == 0
    # barycentrics refer to the original face: they reproduce the hit point
    point = (frags.bary[0, ..., 0, :, None] * verts[FACE[0]]).sum(-2)
    assert torch.allclose(point[both], hit[both], atol=1e-9)
    ones = torch.ones(int(covered.sum()), dtype=torch.float64)
    assert torch.allclose(frags.bary[0, ..., 0, :][covered].sum(-1), ones)


def test_without_clipping_crossing_faces_are_culled():
    frags = rasterize_mesh(_camera(), ONE_BEHIND, FACE, znear=ZNEAR, clip_near=False)
    assert int(frags.mask.sum()) == 0


def test_faces_in_front_are_unchanged_and_other_cameras_unaffected():
    cam = _camera(2)
    shifted = torch.stack((ONE_BEHIND, ONE_BEHIND + torch.tensor([0.0, 0.0, 1.0],
                                                                 dtype=torch.float64)))
    clipped = rasterize_mesh(cam, shifted, FACE, znear=ZNEAR)
    plain = rasterize_mesh(cam, shifted, FACE, znear=ZNEAR, clip_near=False)
    assert int(clipped.mask[0].sum()) > 40  # camera 0: the face crosses the plane
    for name in ("face_index", "bary", "depth", "dist"):
        a, b = getattr(clipped, name), getattr(plain, name)
        assert torch.equal(a[1], b[1])  # camera 1: wholly in front, nothing clipped


def test_backface_culling_applies_to_clipped_faces():
    cam = _camera()
    front = rasterize_mesh(cam, ONE_BEHIND, FACE, znear=ZNEAR, cull_backfaces=True)
    back = rasterize_mesh(cam, ONE_BEHIND, FACE[:, [0, 2, 1]], znear=ZNEAR, cull_backfaces=True)
    assert (int(front.mask.sum()) == 0) != (int(back.mask.sum()) == 0)


def test_gradients_through_clipping():
    K = torch.tensor([[8.0, 0, 4.0], [0, 8.0, 4.0], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=torch.float64), height=8, width=8)
    verts = ONE_BEHIND.clone().requires_grad_()
    # values on the covered pixels only (coverage is locally constant under the eps steps)
    frags = rasterize_mesh(cam, verts, FACE, znear=ZNEAR)
    mask = frags.mask[0, ..., 0]
    assert int(mask.sum()) > 5

    def f(v):
        fr = rasterize_mesh(cam, v, FACE, znear=ZNEAR)
        return torch.where(mask, fr.depth[0, ..., 0], 0.0), fr.bary[0, ..., 0, :][mask]

    assert torch.autograd.gradcheck(f, (verts,), eps=1e-7, atol=1e-6)


def test_clip_validation_and_no_crossing():
    v = ONE_BEHIND + torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    assert clip_near_plane(v[None], FACE, ZNEAR) is None
    with pytest.raises(ValueError, match="znear > 0"):
        rasterize_mesh(_camera(), ONE_BEHIND, FACE, znear=0.0)
