"""Camera benchmark: projection and undistortion vs kornia and OpenCV, ratios in one run.

Run from the repository root::

    .venv/bin/python benchmarks/bench_cameras.py               # eager kernels, 2 threads
    .venv/bin/python benchmarks/bench_cameras.py --compiled    # also torch.compile'd kernels

Every number is the minimum over ``--repeat`` timed calls after one warm-up call, measured in
this process next to its peers (the machine may be shared: compare ratios, not absolute
times).  The memory-bandwidth reference is the time to copy the inputs once.  Undistortion
accuracy is the maximum error in pixels against a float64 ground truth (inputs are float32).
At the end, ``benchmarks/bench_lie.py``'s ``run(n)`` is called when that file exists.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import torch

from torchcam3d.cameras import PinholeCamera, _kernels
from torchcam3d.cameras.distortion import brown_conrady_distort
from torchcam3d.cameras.projection import pinhole_project, undistort_pixels

K_LIST = [[500.0, 0.0, 320.5], [0.0, 500.0, 240.5], [0.0, 0.0, 1.0]]
DIST = [0.1, -0.05, 0.001, 0.002, 0.01]


def timeit(fn, repeat: int) -> float:
    """Minimum wall time in seconds over ``repeat`` calls after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _data(n: int):
    g = torch.Generator().manual_seed(0)
    z = 2 + 2 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    xy = (2 * torch.rand(n, 2, generator=g, dtype=torch.float64) - 1) * 0.6 * z
    points64 = torch.cat((xy, z), 1)
    return points64


def bench_projection(n: int, repeat: int, rows: list, label: str) -> None:
    from kornia.geometry.calibration import distort_points
    from kornia.geometry.camera import project_points

    points = _data(n).float()
    K = torch.tensor(K_LIST)
    d = torch.tensor(DIST)
    intr = torch.tensor([K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5])  # OpenCV/kornia -> ours
    copy = timeit(lambda: points.clone(), repeat)
    rows.append(("copy points (1x read+write, bandwidth reference)", copy, None, ""))

    kornia_fwd = timeit(lambda: distort_points(project_points(points, K), K, d), repeat)
    ours_fwd = timeit(lambda: pinhole_project(points, intr, d), repeat)
    cam = PinholeCamera(K=K, height=480, width=640, distortion=d)
    cam_fwd = timeit(lambda: cam.project(points), repeat)
    # agreement of the two (OpenCV pixel-centre shift of 0.5 px)
    ref = distort_points(project_points(points, K), K, d) + 0.5
    err = float((pinhole_project(points, intr, d)[0] - ref).abs().max())
    rows.append(("kornia project_points + distort_points (fwd)", kornia_fwd, 1.0, ""))
    rows.append((f"ours pinhole_project (fwd, camera-frame points; {label})", ours_fwd, kornia_fwd / ours_fwd, f"max |ours - kornia| = {err:.1e} px"))
    rows.append((f"ours PinholeCamera.project (fwd, world points + pose; {label})", cam_fwd, kornia_fwd / cam_fwd, ""))

    pts_g = points.clone().requires_grad_()
    k_g = K.clone().requires_grad_()
    d_g = d.clone().requires_grad_()

    def kornia_fb():
        distort_points(project_points(pts_g, k_g), k_g, d_g).sum().backward()

    cam.set_learnable(pose=True, intrinsics=True, distortion=True)

    def ours_fb():
        cam.project(pts_g)[0].sum().backward()

    kornia_fb_t = timeit(kornia_fb, repeat)
    ours_fb_t = timeit(ours_fb, repeat)
    rows.append(("kornia fwd+bwd (points, K, dist)", kornia_fb_t, kornia_fwd / kornia_fb_t, ""))
    rows.append((f"ours PinholeCamera.project fwd+bwd (pts, pose, K, dist; {label})", ours_fb_t, kornia_fwd / ours_fb_t, "ratio vs kornia *forward*"))


def bench_undistortion(n: int, repeat: int, rows: list, label: str) -> None:
    import cv2
    from kornia.geometry.calibration import undistort_points

    K64 = torch.tensor(K_LIST, dtype=torch.float64)
    d64 = torch.tensor(DIST, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    # ground truth: undistorted normalised points covering the 640x480 image
    xy = (torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([640.0, 480.0], dtype=torch.float64) - K64[:2, 2]) / K64.diagonal()[:2]
    truth_px = xy * K64.diagonal()[:2] + K64[:2, 2]  # OpenCV pixel convention
    distorted_px = brown_conrady_distort(xy, d64) * K64.diagonal()[:2] + K64[:2, 2]
    uv = distorted_px.float()
    K, d = K64.float(), d64.float()
    f, c = K.diagonal()[:2], K[:2, 2]

    intr = torch.stack((f[0], f[1], c[0], c[1]))  # the 0.5 px shift cancels in undistortion

    def ours():
        return undistort_pixels(uv, intr, d)[0]

    def kornia():
        return undistort_points(uv, K, d)

    uv_np = uv.numpy().reshape(-1, 1, 2)
    K_np, d_np = K64.numpy(), d64.numpy()

    def opencv():
        return torch.from_numpy(cv2.undistortPoints(uv_np, K_np, d_np, P=K_np).reshape(-1, 2))

    def error(out):
        return float((out.double() - truth_px).abs().max())

    t_cv = timeit(opencv, repeat)
    t_k = timeit(kornia, max(1, repeat // 2))
    t_o = timeit(ours, repeat)
    rows.append(("cv2.undistortPoints (default: 5 fixed-point iterations)", t_cv, 1.0, f"max err {error(opencv()):.1e} px"))
    rows.append(("kornia undistort_points (5 iterations)", t_k, t_cv / t_k, f"max err {error(kornia()):.1e} px"))
    rows.append((f"ours undistort_pixels ({label})", t_o, t_cv / t_o, f"max err {error(ours()):.1e} px; {t_k / t_o:.2f}x kornia"))


def print_rows(title: str, rows: list) -> None:
    print(f"\n{title}")
    print(f"{'what':<76} {'time [ms]':>10} {'ratio':>7}  note")
    for name, t, ratio, note in rows:
        r = "" if ratio is None else f"{ratio:.2f}x"
        print(f"{name:<76} {1e3 * t:>10.2f} {r:>7}  {note}")


def run_lie_benchmark(n: int) -> None:
    path = Path(__file__).with_name("bench_lie.py")
    if not path.exists():
        print("\n(benchmarks/bench_lie.py not found: Lie-group benchmark skipped)")
        return
    spec = importlib.util.spec_from_file_location("bench_lie", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    print("\nLie groups (benchmarks/bench_lie.py run(n)):")
    module.run(n)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="points / pixels")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compiled", action="store_true", help="also time the torch.compile'd kernels")
    parser.add_argument("--skip-lie", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        import cv2

        cv2.setNumThreads(args.threads)
    except ImportError:  # pragma: no cover
        pass
    print(f"torch {torch.__version__}, threads={torch.get_num_threads()}, n={args.n}, float32, repeat={args.repeat} (min)")
    _kernels.use_compiled_kernels(False)
    rows: list = []
    bench_projection(args.n, args.repeat, rows, "eager")
    if args.compiled:
        _kernels.use_compiled_kernels(True)
        start = time.perf_counter()
        warm = PinholeCamera(K=torch.tensor(K_LIST), height=480, width=640, distortion=torch.tensor(DIST), learn_pose=True, learn_intrinsics=True, learn_distortion=True)
        pts = torch.rand(16, 3).add_(torch.tensor([0.0, 0.0, 1.0])).requires_grad_()
        warm.project(pts)[0].sum().backward()
        pinhole_project(pts.detach(), torch.tensor([500.0, 500, 320, 240]), torch.tensor(DIST))
        print(f"(torch.compile of the projection kernels took {time.perf_counter() - start:.1f} s, excluded)")
        bench_projection(args.n, args.repeat, rows, "torch.compile'd")
        _kernels.use_compiled_kernels(False)
    print_rows("Projection, 5-coefficient Brown-Conrady (ratio = kornia forward time / this)", rows)
    rows = []
    bench_undistortion(args.n, args.repeat, rows, "eager, Newton to convergence")
    if args.compiled:
        _kernels.use_compiled_kernels(True)
        start = time.perf_counter()
        undistort_pixels(torch.zeros(8, 2), torch.tensor([500.0, 500, 320, 240]), torch.tensor(DIST))
        print(f"(torch.compile of the undistortion kernel took {time.perf_counter() - start:.1f} s, excluded)")
        steps = _kernels.COMPILED_NEWTON_STEPS
        bench_undistortion(args.n, args.repeat, rows, f"torch.compile'd, 1 fixed-point + {steps} Newton")
        _kernels.use_compiled_kernels(False)
    print_rows("Undistortion of pixels (ratio = cv2 time / this)", rows)
    if not args.skip_lie:
        run_lie_benchmark(args.n)


if __name__ == "__main__":
    main()
