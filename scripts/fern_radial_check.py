"""How much radial distortion the bundled fern photos carry, from SIFT matches between them.

LLFF's ``poses_bounds.npy`` holds a pinhole focal length only, while the photos are not
undistorted. For each radial coefficient ``k1`` (OpenCV's / COLMAP's convention) of a grid,
the matched pixels of pairs of views up to four apart are undistorted, and the script reports
the RMS Sampson distance (pixels) of the matches that are inliers without distortion:

- against the essential matrices of COLMAP's poses from ``poses_bounds.npy``;
- against an essential matrix fitted to each pair (the photos only: a two-view
  self-calibration).

Usage: ``python scripts/fern_radial_check.py [FACTOR]`` (8 or 16, default 8; needs OpenCV).
"""

from __future__ import annotations

import itertools
import sys

import cv2
import numpy as np
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.geometry import find_essential
from torchcam3d.io import load_scene

K1_GRID = (-0.04, -0.02, 0.0, 0.01, 0.02, 0.03, 0.04, 0.06)


def matches(images: np.ndarray, max_gap: int = 4) -> list:
    """``(i, j, pixels_i (M, 2), pixels_j (M, 2))`` of SIFT matches (Lowe's ratio test 0.75)
    between views at most ``max_gap`` apart, in torchcam3d's pixels (centres at +0.5)."""
    sift = cv2.SIFT_create(4000)
    feats = [sift.detectAndCompute(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), None) for im in images]
    matcher = cv2.BFMatcher()
    out = []
    for i, j in itertools.combinations(range(len(images)), 2):
        if j - i > max_gap:
            continue
        good = [a for a, b in matcher.knnMatch(feats[i][1], feats[j][1], k=2)
                if a.distance < 0.75 * b.distance]
        if len(good) >= 30:
            p = np.array([feats[i][0][a.queryIdx].pt for a in good]) + 0.5
            q = np.array([feats[j][0][a.trainIdx].pt for a in good]) + 0.5
            out.append((i, j, torch.from_numpy(p), torch.from_numpy(q)))
    return out


def sampson_px(E: torch.Tensor, a: torch.Tensor, b: torch.Tensor, focal: float) -> torch.Tensor:
    """Sampson distances (pixels at ``focal``) of normalised homogeneous points ``a, b``."""
    Ea, Etb = a @ E.T, b @ E
    num = (b * Ea).sum(-1).square()
    return (num / (Ea[:, :2].square().sum(-1) + Etb[:, :2].square().sum(-1))).sqrt() * focal


def main(factor: int) -> None:
    scene = load_scene("torchcam3d/data/llff_fern", factor=factor)
    group = scene.groups[0]
    cams = group.cameras
    K = cams.K[0].double()
    T = cams.cam_from_world.detach().double()
    images = (group.images.permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    pairs = matches(images)
    print(f"{len(pairs)} pairs, {sum(len(p[2]) for p in pairs)} matches, "
          f"focal {float(K[0, 0]):.2f} px")

    def normalised(pix: torch.Tensor, k1: float) -> torch.Tensor:
        dist = torch.tensor([[k1, 0.0, 0.0, 0.0]], dtype=torch.float64)
        cam = PinholeCamera(K=K, height=cams.height, width=cams.width, distortion=dist)
        xyz = cam.unproject(pix[None], torch.ones(1, len(pix), dtype=torch.float64))[0]
        return xyz / xyz[:, 2:]

    def undistorted_pixels(pix, k1):
        return normalised(pix, k1)[:, :2] * K[0, 0] + K[:2, 2]

    inliers, known = [], []
    for i, j, p, q in pairs:
        rel = T[j] @ torch.linalg.inv(T[i])
        t = rel[:3, 3]
        tx = torch.tensor([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]],
                          dtype=torch.float64)
        known.append(tx @ rel[:3, :3])
        fit = find_essential(p, q, K, threshold=1.0, generator=torch.Generator().manual_seed(0))
        inliers.append(fit.inliers)
    focal = float(K[0, 0])
    print(f"{'k1':>7} {'RMS, COLMAP poses':>18} {'RMS, per-pair fit':>18}")
    for k1 in K1_GRID:
        with_poses, fitted = [], []
        for (_, _, p, q), inl, E in zip(pairs, inliers, known, strict=True):
            a, b = normalised(p[inl], k1), normalised(q[inl], k1)
            with_poses.append(sampson_px(E, a, b, focal))
            E_fit = find_essential(undistorted_pixels(p[inl], k1),
                                   undistorted_pixels(q[inl], k1), K, method=None).E
            fitted.append(sampson_px(E_fit, a, b, focal))
        rms = [float(torch.cat(d).square().mean().sqrt()) for d in (with_poses, fitted)]
        print(f"{k1:+7.3f} {rms[0]:18.4f} {rms[1]:18.4f}")
    print(f"({sum(int(m.sum()) for m in inliers)} inliers of the fits without distortion)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)
