"""Reading a large COLMAP model: torchcam3d's readers against pycolmap's (COLMAP's C++ code).

A synthetic model of ``--images`` images with ``--points`` 3D points, each seen by
``--track`` images (``points * track`` observations, one million by default), is written once in
binary and text, then read by ``torchcam3d.io.read_colmap_model`` (files parsed and checked,
camera modules built) and by ``pycolmap.Reconstruction`` in the same process, interleaved; the
best of ``--repeats`` runs is reported.

Usage::

    python benchmarks/bench_io.py [--images 500] [--points 200000] [--track 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from torchcam3d.io.colmap import (
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    ColmapPoints,
    read_colmap_model,
)


def synthetic_model(images: int, points: int, track: int, seed: int = 0) -> ColmapModel:
    """A consistent model: every observation is a keypoint linked both ways."""
    rng = np.random.default_rng(seed)
    seen_by = np.stack([rng.choice(images, size=track, replace=False) for _ in range(points)])
    keypoints = [[] for _ in range(images)]
    tracks = np.empty((points, track, 2), dtype=np.int64)
    for p, views in enumerate(seen_by.tolist()):
        for t, view in enumerate(views):
            tracks[p, t] = (view + 1, len(keypoints[view]))
            keypoints[view].append(p + 1)
    ims = {}
    for i in range(images):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        ids = torch.tensor(keypoints[i], dtype=torch.int64)
        xy = torch.from_numpy(rng.uniform(0, 1000, (len(ids), 2)))
        ims[i + 1] = ColmapImage(i + 1, tuple(q.tolist()), tuple(rng.normal(size=3).tolist()), 1,
                                 f"image_{i:05d}.jpg", xy, ids)
    pts = ColmapPoints(torch.arange(1, points + 1), torch.from_numpy(rng.normal(size=(points, 3))),
                       torch.from_numpy(rng.integers(0, 256, (points, 3), dtype=np.uint8)),
                       torch.from_numpy(rng.uniform(0, 2, points)), list(torch.from_numpy(tracks)))
    cams = {1: ColmapCamera(1, "SIMPLE_RADIAL", 1000, 1000, (800.0, 500.0, 500.0, -0.01))}
    return ColmapModel({}, {}, {}, cams, ims, pts)


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=500)
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--track", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    try:
        import pycolmap
    except ImportError:
        pycolmap = None
    model = synthetic_model(args.images, args.points, args.track)
    print(f"{args.images} images, {args.points} points, {args.points * args.track} observations; "
          f"torch threads {torch.get_num_threads()}")
    print("| format | torchcam3d read_colmap_model | pycolmap.Reconstruction | ratio |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in ("bin", "txt"):
            folder = Path(tmp) / fmt
            model.write(folder, format=fmt)
            ours = _best(lambda folder=folder: read_colmap_model(folder), args.repeats)
            if pycolmap is not None:
                peer = _best(lambda folder=folder: pycolmap.Reconstruction(str(folder)),
                             args.repeats)
                print(f"| {fmt} | {ours:.2f} s | {peer:.2f} s | {ours / peer:.2f}x its time |")
            else:
                print(f"| {fmt} | {ours:.2f} s | (pycolmap not installed) | |")


if __name__ == "__main__":
    main()
