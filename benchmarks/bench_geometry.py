"""Speed and accuracy of torchcam3d.geometry against OpenCV, measured in one run.

Cases: RANSAC homography and fundamental matrix on 2000 correspondences with 50 % outliers
(1 px noise), RANSAC PnP on 1000 points (30 % outliers), and the 14-image chessboard
calibration (corners detected once, then both calibrators).  Prints absolute median times,
the time ratio torchcam3d / OpenCV and the accuracy of each on the true inliers.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_geometry.py [--repeats 5] [--threads 1]

``--threads`` sets both torch's and OpenCV's thread count (default 1: same resources for
both).  Wall and process-CPU times are printed; their ratios are torchcam3d / OpenCV.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from torchcam3d.geometry import (
    apply_homography,
    calibrate_camera,
    chessboard_points,
    find_chessboard_corners,
    find_fundamental,
    find_homography,
    homography_transfer_error,
    reprojection_errors,
    sampson_distance,
    solve_pnp,
)
from torchcam3d.lie import so3_exp

F64 = torch.float64
DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "calibration"


CPU_TIMES: list[float] = []  # process CPU time of every timeit call, in call order


def timeit(fn, repeats):
    """Median wall time of ``repeats`` calls; the median process CPU time goes to CPU_TIMES
    (on a shared, loaded machine CPU time is the steadier measure: waiting for a core is not
    counted)."""
    out, times, cpu = None, [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU_TIMES.append(statistics.median(cpu))
    return out, statistics.median(times)


def outliers(x, frac, g, size=(640.0, 480.0)):
    out = torch.rand(x.shape[0], generator=g) < frac
    x = x.clone()
    x[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(size, dtype=F64)
    return x, ~out


def bench_homography(repeats):
    g = torch.Generator().manual_seed(0)
    x1 = torch.rand(2000, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    H = torch.tensor([[1.1, 0.05, 20.0], [-0.03, 0.95, 10.0], [2e-4, 1e-4, 1.0]], dtype=F64)
    x2, inl = outliers(
        apply_homography(H, x1) + torch.randn(2000, 2, generator=g, dtype=F64), 0.5, g
    )
    ours, t_ours = timeit(
        lambda: find_homography(
            x1, x2, method="ransac", threshold=4.0, generator=torch.Generator().manual_seed(1)
        ),
        repeats,
    )
    a1, a2 = x1.numpy(), x2.numpy()
    (Hcv, _), t_cv = timeit(lambda: cv2.findHomography(a1, a2, cv2.RANSAC, 4.0), repeats)
    e_ours = float(homography_transfer_error(ours.H, x1[inl], x2[inl]).mean().sqrt())
    e_cv = float(homography_transfer_error(torch.from_numpy(Hcv), x1[inl], x2[inl]).mean().sqrt())
    return "RANSAC homography (2000, 50% out)", t_ours, t_cv, e_ours, e_cv, "RMS transfer px"


def bench_fundamental(repeats):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(2000, 3, generator=g, dtype=F64) * torch.tensor([4.0, 3.0, 4.0], dtype=F64)
    X = X + torch.tensor([-2.0, -1.5, 4.0], dtype=F64)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T1, T2 = torch.eye(4, dtype=F64), torch.eye(4, dtype=F64)
    T2[:3, :3] = so3_exp(torch.tensor([0.05, -0.1, 0.02], dtype=F64))
    T2[:3, 3] = torch.tensor([-1.0, 0.2, 0.1], dtype=F64)

    def proj(T):
        pc = X @ T[:3, :3].T + T[:3, 3]
        uv = pc @ K.T
        return uv[:, :2] / uv[:, 2:] + torch.randn(2000, 2, generator=g, dtype=F64)

    x1 = proj(T1)
    x2, inl = outliers(proj(T2), 0.5, g)
    ours, t_ours = timeit(
        lambda: find_fundamental(
            x1, x2, method="ransac", threshold=3.0, generator=torch.Generator().manual_seed(1)
        ),
        repeats,
    )
    a1, a2 = x1.numpy(), x2.numpy()
    (Fcv, _), t_cv = timeit(
        lambda: cv2.findFundamentalMat(a1, a2, cv2.FM_RANSAC, 3.0, 0.99), repeats
    )
    e_ours = float(sampson_distance(ours.F, x1[inl], x2[inl]).pow(2).mean().sqrt())
    e_cv = float(sampson_distance(torch.from_numpy(Fcv), x1[inl], x2[inl]).pow(2).mean().sqrt())
    return "RANSAC fundamental (2000, 50% out)", t_ours, t_cv, e_ours, e_cv, "RMS Sampson px"


def bench_pnp(repeats):
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T = torch.eye(4, dtype=F64)
    T[:3, :3] = so3_exp(torch.tensor([0.2, -0.3, 0.1], dtype=F64))
    T[:3, 3] = torch.tensor([0.2, -0.1, 5.0], dtype=F64)
    X = torch.rand(1000, 3, generator=g, dtype=F64) * 2 - 1
    Xc = X @ T[:3, :3].T + T[:3, 3]
    x = Xc[:, :2] / Xc[:, 2:] * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    x, inl = outliers(x + torch.randn(1000, 2, generator=g, dtype=F64), 0.3, g)
    ours, t_ours = timeit(
        lambda: solve_pnp(
            X, x, K, method="ransac", threshold=4.0, generator=torch.Generator().manual_seed(1)
        ),
        repeats,
    )
    aX, ax, aK = X.numpy(), x.numpy(), K.numpy()
    res, t_cv = timeit(lambda: cv2.solvePnPRansac(aX, ax, aK, None, reprojectionError=4.0), repeats)
    R, _ = cv2.Rodrigues(res[1])
    Tcv = torch.eye(4, dtype=F64)
    Tcv[:3, :3], Tcv[:3, 3] = torch.from_numpy(R), torch.from_numpy(res[2]).flatten()
    e_ours = float(reprojection_errors(K, ours.cam_from_world, X[inl], x[inl]).mean().sqrt())
    e_cv = float(reprojection_errors(K, Tcv, X[inl], x[inl]).mean().sqrt())
    return "RANSAC PnP (1000, 30% out)", t_ours, t_cv, e_ours, e_cv, "RMS reproj. px"


def bench_calibration(repeats):
    board = chessboard_points(9, 6, 0.025)
    obj, pix, cvpix = [], [], []
    for p in sorted(DATA.glob("left*.jpg")):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        c = find_chessboard_corners(img, (9, 6))
        if c is not None:
            obj.append(board)
            pix.append(c)
            cvpix.append((c - 0.5).numpy().astype(np.float32)[:, None])
    H, W = img.shape
    ours, t_ours = timeit(lambda: calibrate_camera(obj, pix, height=H, width=W), repeats)
    o32 = [o.numpy().astype(np.float32) for o in obj]
    res, t_cv = timeit(lambda: cv2.calibrateCamera(o32, cvpix, (W, H), None, None), repeats)
    return (
        "calibration (14 images, 5 coeffs)",
        t_ours,
        t_cv,
        float(ours.rms),
        float(res[0]),
        "RMS reproj. px",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--only", default="HFPC", help="cases to run: H(omography) F(undamental) P(nP) C(alib.)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"torch {torch.__version__}, OpenCV {cv2.__version__}, torch threads {torch.get_num_threads()}, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, cv2 threads {cv2.getNumThreads()}"
    )
    cases = {
        "H": lambda: bench_homography(args.repeats),
        "F": lambda: bench_fundamental(args.repeats),
        "P": lambda: bench_pnp(args.repeats),
        "C": lambda: bench_calibration(max(1, args.repeats // 2)),
    }
    rows = [cases[c]() for c in args.only.upper() if c in cases]
    print(
        f"\n{'case':<36}{'ours ms':>9}{'cv2 ms':>9}{'ratio':>7}{'ours cpu':>10}{'cv2 cpu':>9}"
        f"{'ratio':>7}   accuracy (ours / cv2)"
    )
    cpu = iter(CPU_TIMES)
    for name, t_o, t_c, e_o, e_c, unit in rows:
        c_o, c_c = next(cpu), next(cpu)
        print(
            f"{name:<36}{1e3 * t_o:>9.1f}{1e3 * t_c:>9.1f}{t_o / t_c:>7.1f}{1e3 * c_o:>10.1f}"
            f"{1e3 * c_c:>9.1f}{c_o / c_c:>7.1f}   {e_o:.4f} / {e_c:.4f} {unit}"
        )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
