"""Speed and accuracy of torchcam3d.geometry against OpenCV and pycolmap, measured in one run.

Cases: RANSAC homography, fundamental matrix and PnP on 2000 correspondences with 50 %
outliers (1 px noise, 3 px threshold), and the 14-image chessboard calibration (corners
detected once, then both calibrators).  The robust estimators run interleaved (one call of
each per round) with the same threshold, confidence and iteration cap: torchcam3d's
defaults, passed to pycolmap's LO-RANSAC (``RANSACOptions``: ``max_error``, ``confidence``,
``max_num_trials``, ``min_num_trials=0``, its default ``dyn_num_trials_multiplier``) and to
OpenCV.  Prints median wall and process-CPU times, the ratios torchcam3d / peer and the
accuracy of each against the ground truth:

- homography: mean transfer distance ``||H x1 - H_true x1||`` over the true inliers, px;
- fundamental: RMS Sampson distance of the noise-free true inlier correspondences, px;
- PnP: rotation error (degrees) and translation error (scene units) of the pose.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_geometry.py [--repeats 11]
        [--threads 2] [--seed 0] [--scenes 20] [--only HFPC] [--block 8]

``--threads`` sets torch's, OpenCV's and pycolmap's thread count.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

import torchcam3d as tc
from torchcam3d.geometry import (
    apply_homography,
    calibrate_camera,
    chessboard_points,
    find_chessboard_corners,
    find_essential,
    find_fundamental,
    find_homography,
    recover_pose,
    sampson_distance,
    solve_pnp,
)
from torchcam3d.lie import so3_exp

try:
    import pycolmap
except ImportError:  # the pycolmap rows are skipped
    pycolmap = None

F64 = torch.float64
DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "calibration"
N, OUTLIERS, THRESHOLD = 2000, 0.5, 3.0
THREADS = 1


BLOCK = 1
SHUFFLE = False


def interleaved(fns: dict, repeats: int) -> dict:
    """Run each callable ``BLOCK`` times in a row per round (one call by default; ``--block``),
    ``repeats`` rounds after one untimed warm-up round; return ``name -> (last output, median
    wall s, median CPU s)`` per call (on a shared machine CPU time is the steadier measure).
    With one call per round each library runs right after another one, whose worker threads
    may still be busy (pycolmap's OpenMP threads spin on after a call with 2 threads, OpenMP's
    default wait policy): they slow the next library's call. In the fixed order that penalty
    always lands on the same library (the one after pycolmap); ``--shuffle`` draws the order
    of each round at random (seeded), so every library follows each of the others about
    equally often. With blocks the spinning threads slow mostly the library's own calls, as
    when a program calls one estimator in a loop."""
    for fn in fns.values():
        fn()
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    out = {}
    order, rng = list(fns), random.Random(0)
    for _ in range(repeats):
        if SHUFFLE:
            rng.shuffle(order)
        for k in order:
            fn = fns[k]
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(BLOCK):
                out[k] = fn()
            wall[k].append((time.perf_counter() - t0) / BLOCK)
            cpu[k].append((time.process_time() - c0) / BLOCK)
    return {k: (out[k], statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


def colmap_options(confidence, max_iterations, seed):
    return pycolmap.RANSACOptions(
        max_error=THRESHOLD, confidence=confidence, min_num_trials=0,
        max_num_trials=max_iterations, random_seed=seed, num_threads=THREADS,
    )


def outliers(x, frac, g, size=(640.0, 480.0)):
    out = torch.rand(x.shape[0], generator=g) < frac
    x = x.clone()
    x[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(size, dtype=F64)
    return x, ~out


def homography_data(seed):
    g = torch.Generator().manual_seed(seed)
    x1 = torch.rand(N, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    H = torch.tensor([[1.1, 0.05, 20.0], [-0.03, 0.95, 10.0], [2e-4, 1e-4, 1.0]], dtype=F64)
    x2, inl = outliers(apply_homography(H, x1) + torch.randn(N, 2, generator=g, dtype=F64),
                       OUTLIERS, g)
    return x1, x2, H, inl


def homography_accuracy(H_est, H, x1, inl):
    return float((apply_homography(H_est, x1[inl]) - apply_homography(H, x1[inl]))
                 .norm(dim=-1).mean())


def two_view_data(seed):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(N, 3, generator=g, dtype=F64) * torch.tensor([4.0, 3.0, 4.0], dtype=F64)
    X = X + torch.tensor([-2.0, -1.5, 4.0], dtype=F64)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T1, T2 = torch.eye(4, dtype=F64), torch.eye(4, dtype=F64)
    T2[:3, :3] = so3_exp(torch.tensor([0.05, -0.1, 0.02], dtype=F64))
    T2[:3, 3] = torch.tensor([-1.0, 0.2, 0.1], dtype=F64)

    def proj(T):
        uv = (X @ T[:3, :3].T + T[:3, 3]) @ K.T
        return uv[:, :2] / uv[:, 2:]

    c1, c2 = proj(T1), proj(T2)
    x1 = c1 + torch.randn(N, 2, generator=g, dtype=F64)
    x2, inl = outliers(c2 + torch.randn(N, 2, generator=g, dtype=F64), OUTLIERS, g)
    return x1, x2, c1, c2, inl, K, T1, T2


def fundamental_accuracy(F_est, c1, c2, inl):
    return float(sampson_distance(F_est, c1[inl], c2[inl]).pow(2).mean().sqrt())


def pnp_data(seed):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T = torch.eye(4, dtype=F64)
    T[:3, :3] = so3_exp(torch.tensor([0.2, -0.3, 0.1], dtype=F64))
    T[:3, 3] = torch.tensor([0.2, -0.1, 5.0], dtype=F64)
    X = torch.rand(N, 3, generator=g, dtype=F64) * 2 - 1
    Xc = X @ T[:3, :3].T + T[:3, 3]
    x = Xc[:, :2] / Xc[:, 2:] * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    x, inl = outliers(x + torch.randn(N, 2, generator=g, dtype=F64), OUTLIERS, g)
    return X, x, K, T, inl


def pose_accuracy(T_est, T):
    dR = T_est[:3, :3] @ T[:3, :3].T
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(dR.trace()) - 1) / 2))))
    return ang, float((T_est[:3, 3] - T[:3, 3]).norm())


def bench_homography(repeats, seed):
    x1, x2, H, inl = homography_data(seed)
    conf, cap = 0.995, 2000  # find_homography's defaults
    a1, a2 = x1.numpy(), x2.numpy()
    fns = {
        "ours": lambda: find_homography(x1, x2, method="ransac", threshold=THRESHOLD,
                                        confidence=conf, max_iterations=cap,
                                        generator=torch.Generator().manual_seed(1)).H,
        "cv2": lambda: torch.from_numpy(cv2.findHomography(a1, a2, cv2.RANSAC, THRESHOLD,
                                                           maxIters=cap, confidence=conf)[0]),
    }
    if pycolmap is not None:
        opt = colmap_options(conf, cap, seed + 1)
        fns["colmap"] = lambda: torch.from_numpy(
            pycolmap.estimate_homography_matrix(a1, a2, opt)["H"])
    res = interleaved(fns, repeats)
    return [("RANSAC homography", k, t, c, (homography_accuracy(o, H, x1, inl),))
            for k, (o, t, c) in res.items()], "mean transfer px to the true H, true inliers"


def bench_fundamental(repeats, seed):
    x1, x2, c1, c2, inl, *_ = two_view_data(seed)
    conf, cap = 0.99, 2000  # find_fundamental's defaults
    a1, a2 = x1.numpy(), x2.numpy()
    fns = {
        "ours": lambda: find_fundamental(x1, x2, method="ransac", threshold=THRESHOLD,
                                         confidence=conf, max_iterations=cap,
                                         generator=torch.Generator().manual_seed(1)).F,
        "cv2": lambda: torch.from_numpy(cv2.findFundamentalMat(
            a1, a2, cv2.FM_RANSAC, THRESHOLD, conf, cap)[0]),
    }
    if pycolmap is not None:
        opt = colmap_options(conf, cap, seed + 1)
        fns["colmap"] = lambda: torch.from_numpy(
            pycolmap.estimate_fundamental_matrix(a1, a2, opt)["F"])
    res = interleaved(fns, repeats)
    return [("RANSAC fundamental", k, t, c, (fundamental_accuracy(o, c1, c2, inl),))
            for k, (o, t, c) in res.items()], "RMS Sampson px of the noise-free true inliers"


def bench_pnp(repeats, seed):
    X, x, K, T, inl = pnp_data(seed)
    conf, cap = 0.99, 1000  # solve_pnp's defaults
    aX, ax, aK = X.numpy(), x.numpy(), K.numpy()

    def cv():
        res = cv2.solvePnPRansac(aX, ax, aK, None, reprojectionError=THRESHOLD,
                                 iterationsCount=cap, confidence=conf)
        Tcv = torch.eye(4, dtype=F64)
        Tcv[:3, :3] = torch.from_numpy(cv2.Rodrigues(res[1])[0])
        Tcv[:3, 3] = torch.from_numpy(res[2]).flatten()
        return Tcv

    fns = {
        "ours": lambda: solve_pnp(X, x, K, method="ransac", threshold=THRESHOLD,
                                  confidence=conf, max_iterations=cap,
                                  generator=torch.Generator().manual_seed(1)).cam_from_world,
        "cv2": cv,
    }
    if pycolmap is not None:
        cam = pycolmap.Camera(model="PINHOLE", width=640, height=480,
                              params=[800.0, 780.0, 320.0, 240.0])
        opt = pycolmap.AbsolutePoseEstimationOptions()
        opt.ransac = colmap_options(conf, cap, seed + 1)

        def colmap():
            m = pycolmap.estimate_absolute_pose(ax, aX, cam, opt)["cam_from_world"].matrix()
            Tc = torch.eye(4, dtype=F64)
            Tc[:3] = torch.from_numpy(m)
            return Tc

        fns["colmap"] = colmap
    res = interleaved(fns, repeats)
    rows = []
    for k, (o, t, c) in res.items():
        rows.append(("RANSAC PnP", k, t, c, pose_accuracy(o, T)))
    return rows, "pose error to the ground truth: rotation deg, translation"


def bench_essential(repeats, seed):
    """Essential matrix and relative pose: find_essential + recover_pose against OpenCV's
    findEssentialMat + recoverPose and pycolmap's estimate_essential_matrix (LO-RANSAC, then
    its cheirality test); rotation error and translation direction error, degrees."""
    x1, x2, _, _, _, K, _, T2 = two_view_data(seed)
    conf, cap = 0.999, 2000  # find_essential's defaults
    a1, a2, aK = x1.numpy(), x2.numpy(), K.numpy()

    def pose(R, t):
        T = torch.eye(4, dtype=F64)
        T[:3, :3], T[:3, 3] = R, t.flatten()
        return T

    def ours():
        E = find_essential(x1, x2, K, method="ransac", threshold=THRESHOLD, confidence=conf,
                           max_iterations=cap, generator=torch.Generator().manual_seed(1))
        return recover_pose(E.E, x1, x2, K, mask=E.inliers).cam2_from_cam1

    def cv():
        E, m = cv2.findEssentialMat(a1, a2, aK, cv2.RANSAC, conf, THRESHOLD, cap)
        _, R, t, _ = cv2.recoverPose(E[:3], a1, a2, aK, mask=m)
        return pose(torch.from_numpy(R), torch.from_numpy(t))

    fns = {"ours": ours, "cv2": cv}
    if pycolmap is not None:
        cam = pycolmap.Camera(model="PINHOLE", width=640, height=480,
                              params=[float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                                      float(K[1, 2])])
        opt = colmap_options(conf, cap, seed + 1)

        def colmap():
            m = pycolmap.estimate_essential_matrix(a1, a2, cam, cam, opt)["cam2_from_cam1"]
            m = torch.from_numpy(m.matrix())
            return pose(m[:, :3], m[:, 3])

        fns["colmap"] = colmap
    res = interleaved(fns, repeats)
    t_true = T2[:3, 3] / T2[:3, 3].norm()
    rows = []
    for k, (o, t, c) in res.items():
        ang, _ = pose_accuracy(o, T2)
        cos = float(o[:3, 3] @ t_true / o[:3, 3].norm())
        rows.append(("RANSAC essential+pose", k, t, c,
                     (ang, math.degrees(math.acos(max(-1.0, min(1.0, cos)))))))
    return rows, "error to the ground truth: rotation deg, translation direction deg"


def bench_calibration(repeats, seed):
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
    o32 = [o.numpy().astype(np.float32) for o in obj]
    res = interleaved({
        "ours": lambda: float(calibrate_camera(obj, pix, height=H, width=W).rms),
        "cv2": lambda: float(cv2.calibrateCamera(o32, cvpix, (W, H), None, None)[0]),
    }, repeats)
    return [("calibration, 14 images", k, t, c, (o,)) for k, (o, t, c) in res.items()], (
        "RMS reprojection px")


def main() -> None:
    global THREADS, BLOCK, SHUFFLE
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--block", type=int, default=1,
                    help="calls of each library in a row per round (timed as their mean)")
    ap.add_argument("--shuffle", action="store_true",
                    help="draw the libraries' order of each round at random (seeded)")
    ap.add_argument(
        "--only", default="HFEPC",
        help="cases to run: H(omography) F(undamental) E(ssential + pose) P(nP) C(alib.)"
    )
    ap.add_argument("--threads", type=int, default=2, help="torch, OpenCV and pycolmap threads")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic data")
    ap.add_argument("--scenes", type=int, default=0,
                    help="also report the accuracy over this many scenes (seeds seed+1, ...; "
                         "one call each, mean and median)")
    args = ap.parse_args()
    THREADS, BLOCK, SHUFFLE = args.threads, max(1, args.block), args.shuffle
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print(
        f"torch {torch.__version__}, OpenCV {cv2.__version__}, pycolmap "
        f"{getattr(pycolmap, '__version__', 'missing')}, threads {args.threads}, block {BLOCK}, "
        f"{'shuffled' if SHUFFLE else 'fixed'} order, "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, torchcam3d backend "
        f"{tc.get_backend()} (geometry kernels: {tc.native_status()['geometry']})"
    )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    cases = {"H": bench_homography, "F": bench_fundamental, "P": bench_pnp,
             "C": bench_calibration, "E": bench_essential}
    print(f"\n{'case':<22}{'who':<8}{'ms':>9}{'cpu ms':>9}{'ours/it':>9}   accuracy")
    for c in args.only.upper():
        if c not in cases:
            continue
        rows, unit = cases[c](args.repeats if c != "C" else max(1, args.repeats // 4), args.seed)
        ours = rows[0][2]
        for name, who, t, cpu, acc in rows:
            print(f"{name:<22}{who:<8}{1e3 * t:>9.2f}{1e3 * cpu:>9.2f}{ours / t:>9.2f}   "
                  + " / ".join(f"{a:.5f}" for a in acc))
        print(f"{'':<22}({unit})")
        if args.scenes and c != "C":
            accs: dict = {}
            for sd in range(args.seed + 1, args.seed + 1 + args.scenes):
                for _, who, _, _, acc in cases[c](1, sd)[0]:
                    accs.setdefault(who, []).append(acc[0])
            print(f"{'':<22}over {args.scenes} more scenes (first accuracy figure), mean / median: "
                  + ", ".join(f"{w} {statistics.mean(a):.4f} / {statistics.median(a):.4f}"
                              for w, a in accs.items()))
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
