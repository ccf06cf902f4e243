"""Shared test scenes for the renderer tests: the bundled bunny, tiny meshes, cameras."""

from __future__ import annotations

import functools
from pathlib import Path

import torch

from torchcam3d.cameras import PinholeCamera

BUNNY = Path(__file__).resolve().parents[2] / "torchcam3d" / "data" / "bunny.ply"


@functools.lru_cache(maxsize=1)
def _bunny_numpy():
    import trimesh

    mesh = trimesh.load(BUNNY, process=False)
    return mesh.vertices.copy(), mesh.faces.copy()


def bunny(dtype=torch.float64):
    """Bunny vertices centred at the origin, scaled to about unit size, (V,3) and faces (F,3)."""
    v, f = _bunny_numpy()
    verts = torch.as_tensor(v, dtype=torch.float64)
    verts = (verts - verts.mean(0)) / 0.16
    return verts.to(dtype), torch.as_tensor(f, dtype=torch.long)


def bunny_camera(size: int, dtype=torch.float64, **kwargs) -> PinholeCamera:
    """A camera 2 units in front of the bunny (world +z towards the camera, +y up)."""
    return PinholeCamera.look_at(
        [0.0, 0.1, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov=40.0, height=size, width=size,
        dtype=dtype, **kwargs,
    )


def _moller_trumbore(o, d, v0, v1, v2):
    """Ray parameter t of the hits of rays (M,3) with triangles (M,3) x 3, inf where none."""
    e1, e2 = v1 - v0, v2 - v0
    p = torch.linalg.cross(d, e2)
    det = (e1 * p).sum(-1)
    ok = det.abs() > 1e-14
    inv = 1.0 / torch.where(ok, det, torch.ones_like(det))
    s = o - v0
    u = (s * p).sum(-1) * inv
    q = torch.linalg.cross(s, e1)
    v = (d * q).sum(-1) * inv
    t = (e2 * q).sum(-1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return torch.where(hit, t, torch.full_like(t, float("inf")))


def ray_cast(camera, verts, faces):
    """Ray-cast depth (camera z) and face index per pixel centre, (H,W) each (inf / -1 empty).

    Plain Moller-Trumbore on the camera's rays. Each triangle is only tested against the rays
    of the pixels inside the bounding box (plus one pixel) of its vertices' projections, which
    is conservative for triangles in front of the camera (all bunny faces are).
    """
    H, W = camera.height, camera.width
    origins, directions = camera.rays()
    origins, directions = origins[0].reshape(-1, 3), directions[0].reshape(-1, 3)
    R = camera.cam_from_world[0, :3, :3]
    pixels, _ = camera.project(verts)
    pt = pixels[0][faces]  # (F, 3, 2)
    lo = (pt.amin(1).floor() - 1).clamp(min=0).long()
    hi = torch.minimum(pt.amax(1).floor().long() + 1, torch.tensor([W - 1, H - 1]))
    n = (hi - lo + 1).clamp(min=0)
    counts = n[:, 0] * n[:, 1]
    face = torch.repeat_interleave(torch.arange(faces.shape[0]), counts)
    local = torch.arange(face.numel()) - (torch.cumsum(counts, 0) - counts)[face]
    x = lo[face, 0] + local % n[face, 0]
    y = lo[face, 1] + local // n[face, 0]
    ray = y * W + x
    tri = verts[faces[face]]  # (M, 3, 3)
    t = _moller_trumbore(origins[ray], directions[ray], tri[:, 0], tri[:, 1], tri[:, 2])
    z = t * (directions[ray] @ R.T)[:, 2]
    depth = torch.full((H * W,), float("inf"), dtype=verts.dtype)
    depth = depth.scatter_reduce(0, ray, z, "amin")
    win = torch.isfinite(z) & (z == depth[ray])
    best = torch.full((H * W,), faces.shape[0], dtype=torch.long)
    best = best.scatter_reduce(0, ray[win], face[win], "amin")
    best = torch.where(best == faces.shape[0], -1, best)
    return depth.reshape(H, W), best.reshape(H, W)


def decimate(verts, faces, cell):
    """Vertex-clustering decimation: merge vertices in cubes of side ``cell`` (mean position),
    drop faces that collapse and duplicates. Deterministic; for fast optimisation tests."""
    key = torch.floor(verts / cell).long()
    uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
    counts = torch.bincount(inverse, minlength=uniq.shape[0]).to(verts.dtype)
    new_verts = torch.zeros(uniq.shape[0], 3, dtype=verts.dtype).index_add(0, inverse, verts)
    new_verts = new_verts / counts[:, None]
    f = inverse[faces]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    canon = torch.sort(f, dim=1).values
    _, first = torch.unique(canon, dim=0, return_inverse=True)
    keep = torch.zeros(f.shape[0], dtype=torch.bool)
    seen = torch.full((int(first.max()) + 1,), f.shape[0], dtype=torch.long)
    seen = seen.scatter_reduce(0, first, torch.arange(f.shape[0]), "amin")
    keep[seen] = True
    return new_verts, f[keep]
