"""Translating machinevisiontoolbox (MVTB) examples into torchcam3d conventions.

MVTB stores points as 3xN columns (we use (N, 3) rows), gives the camera pose as
camera-to-world (``world_from_cam``; we use ``cam_from_world``) and puts integer pixel
coordinates at pixel centres (we put them at the top-left corner: ``u_ours = u_mvtb + 0.5``,
so the principal point moves by +0.5 too).  Homogeneous 2D objects transform with
``S = [[1, 0, .5], [0, 1, .5], [0, 0, 1]]``: points ``x_ours = S x_mvtb``, homographies
``H_ours = S H_mvtb S^-1``, fundamental matrices ``F_ours = S^-T F_mvtb S^-1``, image lines
``l_ours = S^-T l_mvtb``, camera matrices ``C_ours = S C_mvtb``.
"""

from __future__ import annotations

import math

import torch

F64 = torch.float64
S = torch.tensor([[1.0, 0, 0.5], [0, 1, 0.5], [0, 0, 1]], dtype=F64)
S_INV = torch.linalg.inv(S)


def rotx(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=F64)


def roty(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=F64)


def rotz(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=F64)


def se3(R=None, t=(0.0, 0.0, 0.0)):
    T = torch.eye(4, dtype=F64)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = torch.tensor(t, dtype=F64)
    return T


def trans(x=0.0, y=0.0, z=0.0):
    return se3(None, (x, y, z))


def K_mvtb(f=1.0, rho=1.0, pp=(0.0, 0.0)):
    """Intrinsics of an MVTB camera (focal ``f`` metres, pixel size ``rho``) in OUR pixels."""
    fp = f / rho
    return torch.tensor([[fp, 0, pp[0] + 0.5], [0, fp, pp[1] + 0.5], [0, 0, 1]], dtype=F64)


def K_default():
    """``CentralCamera.Default()``: f = 8 mm, 10 um pixels, 1000x1000, principal point 500."""
    return K_mvtb(0.008, 10e-6, (500.0, 500.0))


def project(K, world_from_cam, points_world):
    """MVTB ``project_point`` in our conventions: returns OUR pixels (N, 2)."""
    cam_from_world = torch.linalg.inv(world_from_cam)
    pc = points_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    uv = pc @ K.T
    return uv[:, :2] / uv[:, 2:]


def normalise_last(M):
    return M / M[..., -1, -1]
