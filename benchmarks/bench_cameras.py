"""Camera benchmark: ``cam.project`` / ``cam.unproject`` against kornia and OpenCV, one run.

Run from the repository root::

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_cameras.py
    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_cameras.py --compiled

Everything goes through the API a user calls, float32, no gradient, 2 threads
(``torch.set_num_threads``, ``cv2.setNumThreads``): a ``PinholeCamera`` with a pose and five
Brown-Conrady coefficients, ``cam.project(points_world)`` against kornia's
``transform_points`` + ``project_points`` + ``distort_points``, and
``cam.unproject(pixels, depth)`` (undistortion, back-projection and the inverse pose) against
kornia's ``undistort_points`` and ``cv2.undistortPoints(..., P=K)`` (which only undistort).
Each row is the minimum over ``--rounds`` rounds in which ours and the peers run one after
the other (interleaved, so that load from other processes hits every contender alike);
ratios are peer time / our time.  The "checking path" rows time the same calls through the
camera's autograd path, the default before the no-grad planar kernels.  Accuracy: the largest error in pixels against a float64
ground truth (pixels of the ideal camera).  First call: ``cam.project`` / ``cam.unproject``
timed on their first call in a fresh Python process (after import and camera construction).
``--compiled`` adds the rows of ``torchcam3d.set_backend("compiled")`` (torch.compile; the
compilation itself is excluded from those rows and printed).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import torch

import torchcam3d as tc
from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import se3_exp

K_LIST = [[500.0, 0.0, 320.5], [0.0, 500.0, 240.5], [0.0, 0.0, 1.0]]  # OpenCV convention
DIST = [0.1, -0.05, 0.001, 0.002, 0.01]
WIDTH, HEIGHT = 640, 480


def _setup(n: int, dtype=torch.float32):
    """A posed camera (torchcam3d convention: principal point + 0.5), world points, pixels."""
    g = torch.Generator().manual_seed(0)
    T = se3_exp(torch.tensor([0.1, -0.2, 0.3, 0.05, -0.1, 0.2], dtype=torch.float64))
    K = torch.tensor(K_LIST, dtype=torch.float64)
    K_ours = K.clone()
    K_ours[:2, 2] += 0.5
    d = torch.tensor(DIST, dtype=torch.float64)
    # camera-frame points filling the image: pixels of the ideal camera, depth in [2, 4]
    ideal = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([float(WIDTH), float(HEIGHT)])
    xy = (ideal - K_ours[:2, 2]) / K_ours.diagonal()[:2]
    z = 2 + 2 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    points_cam = torch.cat((xy * z, z), 1)
    points_world = (points_cam - T[:3, 3]) @ T[:3, :3]
    cam64 = PinholeCamera(K=K_ours, cam_from_world=T, height=HEIGHT, width=WIDTH, distortion=d)
    with torch.no_grad():
        pixels64, depth64 = cam64.project(points_world)
    kw = dict(K=K_ours.to(dtype), height=HEIGHT, width=WIDTH, distortion=d.to(dtype))
    cam = PinholeCamera(cam_from_world=T.to(dtype), **kw)
    cam_eye = PinholeCamera(**kw)  # accuracy: no float32 rounding of a rigid motion
    return dict(cam=cam, cam_eye=cam_eye, T=T, K=K, d=d, ideal=ideal,
                points_world=points_world.to(dtype), pixels=pixels64[0].to(dtype),
                depth=depth64[0].to(dtype), dtype=dtype)


def _ideal_from_cam(s, points_cam: torch.Tensor) -> torch.Tensor:
    """Pixels of the ideal camera (torchcam3d convention) of camera-frame points, float64."""
    K, p = s["K"], points_cam.double()
    return p[..., :2] / p[..., 2:] * K.diagonal()[:2] + K[:2, 2] + 0.5


def _time_interleaved(contenders: dict, rounds: int) -> dict:
    """Minimum wall time per contender over ``rounds`` interleaved rounds (one warm-up)."""
    best = {name: float("inf") for name in contenders}
    for fn in contenders.values():
        fn()
    for _ in range(rounds):
        for name, fn in contenders.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def projection_contenders(s) -> dict:
    from kornia.geometry.calibration import distort_points
    from kornia.geometry.camera import project_points
    from kornia.geometry.linalg import transform_points

    cam, pts = s["cam"], s["points_world"]
    T, K, d = s["T"].to(s["dtype"]), s["K"].to(s["dtype"]), s["d"].to(s["dtype"])

    def kornia():
        return distort_points(project_points(transform_points(T, pts), K), K, d)

    return {"ours": lambda: cam.project(pts), "kornia": kornia,
            "checking": _checking_path(cam, lambda: cam.project(pts))}


def _checking_path(cam, fn):
    """``fn`` through the camera's checking (autograd) path: the default before the planar
    no-grad kernels (a private switch, for this comparison only)."""

    def run():
        cam._has_planar = False
        try:
            return fn()
        finally:
            del cam._has_planar

    return run


def gradient_contenders(s) -> dict:
    """Forward + backward w.r.t. points, pose / K and distortion (the autograd path)."""
    from kornia.geometry.calibration import distort_points
    from kornia.geometry.camera import project_points
    from kornia.geometry.linalg import transform_points

    dtype = s["dtype"]
    cam = PinholeCamera(K=s["cam"].K[0].detach(), cam_from_world=s["cam"].cam_from_world[0].detach(),
                        height=HEIGHT, width=WIDTH, distortion=s["cam"].distortion[0].detach(),
                        learn_pose=True, learn_intrinsics=True, learn_distortion=True)
    pts = s["points_world"].clone().requires_grad_()
    T, K, d = (s[k].to(dtype).clone().requires_grad_() for k in ("T", "K", "d"))

    def kornia():
        distort_points(project_points(transform_points(T, pts), K), K, d).sum().backward()

    def ours():
        cam.project(pts)[0].sum().backward()

    return {"ours": ours, "kornia": kornia}


def unprojection_contenders(s) -> dict:
    import cv2
    from kornia.geometry.calibration import undistort_points

    cam, uv, depth = s["cam"], s["pixels"], s["depth"]
    K, d = s["K"].to(s["dtype"]), s["d"].to(s["dtype"])
    uv_cv = (uv - 0.5).numpy().reshape(-1, 1, 2)  # OpenCV pixel convention
    K_np, d_np = s["K"].numpy(), s["d"].numpy()

    def opencv():
        return torch.from_numpy(cv2.undistortPoints(uv_cv, K_np, d_np, P=K_np).reshape(-1, 2))

    def eager():
        with tc.set_backend("eager"):
            return cam.unproject(uv, depth)

    return {
        "ours": lambda: cam.unproject(uv, depth),
        "eager": eager,
        "checking": _checking_path(cam, lambda: cam.unproject(uv, depth)),
        "kornia": lambda: undistort_points(uv - 0.5, K, d),
        "OpenCV": opencv,
    }


def accuracy(s, contenders) -> dict:
    """Largest pixel error of each unprojection contender against the float64 truth.

    Ours: ``cam.unproject`` of a camera with the same intrinsics and distortion at the
    identity pose (the float32 rounding of a rigid motion of the points is not part of the
    undistortion's error), pixels recomputed from the returned points in float64.
    """
    ideal = s["ideal"]
    eye = s["cam_eye"]
    with tc.set_backend("eager"):
        eager = _ideal_from_cam(s, eye.unproject(s["pixels"], s["depth"])[0])
    out = {"ours": _ideal_from_cam(s, eye.unproject(s["pixels"], s["depth"])[0]), "eager": eager,
           "checking": _ideal_from_cam(
               s, _checking_path(eye, lambda: eye.unproject(s["pixels"], s["depth"]))()[0])}
    out["kornia"] = contenders["kornia"]().double() + 0.5
    out["OpenCV"] = contenders["OpenCV"]().double() + 0.5
    return {k: float((v - ideal).abs().max()) for k, v in out.items()}


_FIRST_CALL = """
import json, sys, time
t0 = time.perf_counter()
import torch
torch.set_num_threads({threads})
sys.path.insert(0, {here!r})
import bench_cameras as b
import torchcam3d as tc
t1 = time.perf_counter()
tc.set_backend({backend!r})
s = b._setup({n})
cam = s["cam"]
with torch.no_grad():
    t2 = time.perf_counter()
    cam.{op}
    t3 = time.perf_counter()
    cam.{op}
    t4 = time.perf_counter()
print(json.dumps(dict(import_s=t1 - t0, first_s=t3 - t2, second_s=t4 - t3)))
"""


def first_call(op: str, n: int, threads: int, backend: str, cache: str | None = None) -> dict:
    """First and second call of ``cam.<op>`` in a fresh process (seconds); ``cache``: the
    native kernels' cache directory (an empty one times the build)."""
    import os
    from pathlib import Path

    code = _FIRST_CALL.format(threads=threads, here=str(Path(__file__).parent), n=n, op=op,
                              backend=backend)
    env = dict(os.environ, **({"TORCHCAM3D_CACHE_DIR": cache} if cache else {}))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="points / pixels")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compiled", action="store_true",
                        help="also time set_backend('compiled') (torch.compile)")
    parser.add_argument("--skip-first-call", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, n = {args.n}, float32, "
          f"no grad, minimum of {args.rounds} interleaved rounds")
    s = _setup(args.n)
    print(f"native kernels: {tc.native_status()}")
    backends = ["native"] + (["compiled"] if args.compiled else [])
    rows = []
    with torch.no_grad():
        for backend in backends:
            with tc.set_backend(backend):
                if backend == "compiled":
                    start = time.perf_counter()
                    s["cam"].project(s["points_world"][:64])
                    s["cam"].unproject(s["pixels"][:64], s["depth"][:64])
                    print(f"(compiled backend: first calls incl. compilation "
                          f"{time.perf_counter() - start:.1f} s, excluded)")
                proj = _time_interleaved(projection_contenders(s), args.rounds)
                with torch.enable_grad():
                    grad = _time_interleaved(gradient_contenders(s), max(3, args.rounds // 2))
                con = unprojection_contenders(s)
                unproj = _time_interleaved(con, args.rounds)
                err = accuracy(s, con)
            label = "default" if backend == "native" else "compiled"
            rows.append((f"cam.project ({label})", proj["ours"], f"{proj['kornia'] / proj['ours']:.2f}x kornia", ""))
            if backend == "native":
                rows.append(("cam.project (checking path, the previous default)",
                             proj["checking"], f"{proj['kornia'] / proj['checking']:.2f}x kornia", ""))
            rows.append((f"cam.project fwd+bwd ({label})", grad["ours"],
                         f"{grad['kornia'] / grad['ours']:.2f}x kornia fwd+bwd", ""))
            rows.append((f"cam.unproject ({label})", unproj["ours"],
                         f"{unproj['kornia'] / unproj['ours']:.2f}x kornia, "
                         f"{unproj['OpenCV'] / unproj['ours']:.2f}x OpenCV", f"{err['ours']:.1e}"))
            if backend == "native":
                rows.append(("cam.unproject (eager: PyTorch kernel, no C compiler)",
                             unproj["eager"],
                             f"{unproj['kornia'] / unproj['eager']:.2f}x kornia, "
                             f"{unproj['OpenCV'] / unproj['eager']:.2f}x OpenCV",
                             f"{err['eager']:.1e}"))
                rows.append(("cam.unproject (checking path, the autograd path)",
                             unproj["checking"],
                             f"{unproj['kornia'] / unproj['checking']:.2f}x kornia, "
                             f"{unproj['OpenCV'] / unproj['checking']:.2f}x OpenCV",
                             f"{err['checking']:.1e}"))
        rows.append(("kornia transform + project_points + distort_points", proj["kornia"], "", ""))
        rows.append(("kornia fwd+bwd (points, pose, K, distortion)", grad["kornia"], "", ""))
        rows.append(("kornia undistort_points", unproj["kornia"], "", f"{err['kornia']:.1e}"))
        rows.append(("cv2.undistortPoints", unproj["OpenCV"], "", f"{err['OpenCV']:.1e}"))
    print(f"\n{'what':<52} {'ms':>8}  {'ours faster by':<30} max error [px]")
    for name, t, ratio, e in rows:
        print(f"{name:<52} {1e3 * t:>8.1f}  {ratio:<30} {e}")
    if not args.skip_first_call:
        print("\nfirst call in a fresh process (after import and camera construction):")
        import tempfile

        with tempfile.TemporaryDirectory() as cache:
            for backend in backends:
                for op in ("project(s['points_world'])", "unproject(s['pixels'], s['depth'])"):
                    runs = [("", None)]
                    if backend == "native" and op.startswith("unproject"):
                        runs = [(", empty kernel cache: includes the C build", cache),
                                (", kernel cache filled", cache)]
                    for note, where in runs:
                        r = first_call(op, args.n, args.threads, backend, where)
                        name = op.split("(")[0]
                        print(f"  cam.{name} ({'default' if backend == 'native' else backend}"
                              f"{note}): first {1e3 * r['first_s']:.0f} ms, second "
                              f"{1e3 * r['second_s']:.0f} ms (import {r['import_s']:.1f} s)")


if __name__ == "__main__":
    main()
