"""Regenerate ``opencv_reference.json``: OpenCV projections frozen for the core test suite.

Run from the repository root: ``.venv/bin/python tests/data/cameras/make_opencv_reference.py``.
Every case stores OpenCV's inputs (camera matrix in OpenCV's pixel-centre convention,
distortion, Rodrigues vector, translation, world points) and ``cv2.projectPoints`` /
``cv2.fisheye.projectPoints`` output, all float64 written with full precision.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

DIST = {
    "none": [],
    "brown_conrady_4": [-0.21, 0.05, 1e-3, -2e-3],
    "brown_conrady_5": [-0.21, 0.05, 1e-3, -2e-3, 0.01],
    "rational_8": [-0.21, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.003],
    "fisheye": [0.05, -0.01, 0.002, -5e-4],
}


def main() -> None:
    rng = np.random.default_rng(20261212)
    K = np.array([[520.0, 0.0, 319.5], [0.0, 515.0, 241.25], [0.0, 0.0, 1.0]])
    cases = []
    for name, dist in DIST.items():
        rvec = rng.normal(size=3) * 0.3
        tvec = np.array([0.1, -0.2, 4.0]) + rng.normal(size=3) * 0.1
        points = rng.uniform(-1.0, 1.0, size=(12, 3))
        d = np.array(dist, dtype=np.float64)
        if name == "fisheye":
            pixels = cv2.fisheye.projectPoints(points[None], rvec, tvec, K, d)[0][0]
        else:
            pixels = cv2.projectPoints(points, rvec, tvec, K, d)[0][:, 0]
        cases.append({"name": name, "fisheye": name == "fisheye", "K": K.tolist(), "dist": dist,
                      "rvec": rvec.tolist(), "tvec": tvec.tolist(), "points": points.tolist(),
                      "pixels": pixels.tolist()})
    out = {"generator": "tests/data/cameras/make_opencv_reference.py",
           "opencv_version": cv2.__version__, "height": 480, "width": 640, "cases": cases}
    path = Path(__file__).with_name("opencv_reference.json")
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
