"""Bundle adjustment: torchcam3d.optim.bundle_adjust against scipy.optimize.least_squares.

Problems: synthetic problems the size of BAL's smallest Ladybug problem (49 cameras, 7,776
points, ~31,800 observations; ``--scales 1``) and ten times larger (``--scales 10``), in BAL's
camera model (per camera: rotation, translation, one focal, k1, k2; pixels relative to the
image centre). Both solvers start from the same perturbed BAL parameters and optimise the same
9 parameters per camera and 3 per point:

* torchcam3d: ``bundle_adjust(..., optimize_intrinsics=("focal", "k1", "k2"))`` on the
  PinholeCamera converted by :mod:`torchcam3d.io.bal` (camera 0's pose fixed: the gauge; the
  minimum cost is the same);
* SciPy: the SciPy Cookbook "Large-scale bundle adjustment" recipe, ``least_squares(fun, x0,
  jac_sparsity=A, x_scale="jac", method="trf", ftol=...)`` with finite-difference Jacobians over the
  observation sparsity pattern ``A`` (written here from the recipe's description).

Each solve runs in its own child process (so its peak memory, ``ru_maxrss``, is its own) with
the same thread count, after one tiny warm-up solve of the same solver. The final costs are re-evaluated for both solutions by one numpy BAL
model. Timings on a shared machine are noisy: compare the ratios of one run.

Usage::

    .venv/bin/python benchmarks/bench_ba.py                  # both sizes, 1 thread
    .venv/bin/python benchmarks/bench_ba.py --scales 1 --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from types import SimpleNamespace

import numpy as np


def _bal_rotate(points: np.ndarray, rot_vecs: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(rot_vecs, axis=1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(theta > 0, rot_vecs / theta, 0.0)
    dot = np.sum(points * v, axis=1)[:, None]
    c, s = np.cos(theta), np.sin(theta)
    return c * points + s * np.cross(v, points) + dot * (1 - c) * v


def bal_residuals(params, n_cameras, n_points, camera_index, point_index, observations):
    """BAL model residuals ``(2 M,)`` (predicted minus observed)."""
    cams = params[: n_cameras * 9].reshape(n_cameras, 9)
    pts = params[n_cameras * 9 :].reshape(n_points, 3)
    c = cams[camera_index]
    P = _bal_rotate(pts[point_index], c[:, :3]) + c[:, 3:6]
    p = -P[:, :2] / P[:, 2:3]
    n2 = np.sum(p * p, axis=1)
    r = 1 + c[:, 7] * n2 + c[:, 8] * n2 * n2
    return (p * (r * c[:, 6])[:, None] - observations).ravel()


def bal_sparsity(n_cameras, n_points, camera_index, point_index):
    from scipy.sparse import lil_matrix

    m = camera_index.size * 2
    A = lil_matrix((m, n_cameras * 9 + n_points * 3), dtype=int)
    i = np.arange(camera_index.size)
    for s in range(9):
        A[2 * i, camera_index * 9 + s] = 1
        A[2 * i + 1, camera_index * 9 + s] = 1
    for s in range(3):
        A[2 * i, n_cameras * 9 + point_index * 3 + s] = 1
        A[2 * i + 1, n_cameras * 9 + point_index * 3 + s] = 1
    return A


def make_problem(scale: int, seed: int, path: str) -> dict:
    """Synthetic Ladybug-like problem in BAL form, written to ``path`` (a .npz)."""
    import torch

    from torchcam3d.io.bal import BALProblem
    from torchcam3d.optim.ba_problems import ladybug_like_config, make_ba_problem

    cfg = ladybug_like_config(scale, rotation_noise=0.01, translation_noise=0.1,
                              point_noise=0.2, focal_noise=0.02, distortion_noise=0.01)
    p = make_ba_problem(cfg, generator=torch.Generator().manual_seed(seed))

    K = p.K_initial.clone()  # BAL's model: principal point at (0, 0), pixels centred
    K[:, 0, 2] = 0
    K[:, 1, 2] = 0
    cams = SimpleNamespace(K=K, cam_from_world=p.cam_from_world_initial,
                           distortion=p.distortion_initial)
    centre = p.K_initial[p.camera_index, :2, 2]
    bal = BALProblem.from_cameras(cams, p.initial_points, p.camera_index, p.point_index,
                                  p.pixels - centre)
    np.savez(path, camera_params=bal.camera_params.numpy(), points=bal.points_world.numpy(),
             camera_index=bal.camera_index.numpy(), point_index=bal.point_index.numpy(),
             observations=bal.observations.numpy(), sigma=p.noise_sigma)
    return {"cameras": int(bal.camera_params.shape[0]), "points": int(bal.points_world.shape[0]),
            "observations": int(bal.observations.shape[0])}


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process: robust to a shared, loaded machine."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _load(path):
    d = np.load(path)
    return {k: d[k] for k in d.files}


def run_torchcam3d(path: str, ftol: float) -> dict:
    import torch

    from torchcam3d.io.bal import BALProblem
    from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust

    d = _load(path)
    t = lambda a: torch.from_numpy(a)  # noqa: E731
    bal = BALProblem(t(d["camera_params"]), t(d["points"]), t(d["camera_index"]),
                     t(d["point_index"]), t(d["observations"]))
    cams = bal.cameras()
    _warm_up_torchcam3d()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    c0 = _cpu_s()
    t0 = time.perf_counter()
    res = bundle_adjust(cams, bal.points_world, bal.camera_index, bal.point_index, bal.pixels,
                        optimize_intrinsics=("focal", "k1", "k2"),
                        config=BundleAdjustConfig(function_tolerance=ftol))
    elapsed, cpu = time.perf_counter() - t0, _cpu_s() - c0
    out = BALProblem.from_cameras(res.cameras, res.points_world, bal.camera_index,
                                  bal.point_index, bal.pixels)
    x = np.concatenate((out.camera_params.numpy().ravel(), out.points_world.numpy().ravel()))
    return {"time_s": elapsed, "cpu_s": cpu, "x": x.tolist(), "iterations": res.iterations,
            "termination": res.report.termination, "solver": res.report.linear_solver,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_before_mb": rss0 / 1024, "threads": torch.get_num_threads()}


def _warm_up_torchcam3d() -> None:
    """One tiny solve first, so that one-off library initialisation is not timed."""
    import torch

    from torchcam3d.optim.ba_problems import BAProblemConfig, make_ba_problem
    from torchcam3d.optim.bundle import bundle_adjust

    p = make_ba_problem(BAProblemConfig(num_cameras=4, num_points=40, distortion=(0.0,) * 5),
                        generator=torch.Generator().manual_seed(0))
    bundle_adjust(p.initial_cameras(), p.initial_points, p.camera_index, p.point_index,
                  p.pixels, optimize_intrinsics=("focal", "k1", "k2"))


def _warm_up_scipy(d: dict) -> None:
    """One tiny solve first (the first 50 observations), as for torchcam3d."""
    from scipy.optimize import least_squares

    ci, pi = d["camera_index"][:50], d["point_index"][:50]
    cams, ci = np.unique(ci, return_inverse=True)
    pts, pi = np.unique(pi, return_inverse=True)
    x0 = np.concatenate((d["camera_params"][cams].ravel(), d["points"][pts].ravel()))
    args = (cams.size, pts.size, ci, pi, d["observations"][:50])
    least_squares(bal_residuals, x0, jac_sparsity=bal_sparsity(*args[:4]), x_scale="jac",
                  method="trf", args=args, max_nfev=3)


def run_scipy(path: str, ftol: float) -> dict:
    from scipy.optimize import least_squares

    d = _load(path)
    nc, npts = d["camera_params"].shape[0], d["points"].shape[0]
    x0 = np.concatenate((d["camera_params"].ravel(), d["points"].ravel()))
    args = (nc, npts, d["camera_index"], d["point_index"], d["observations"])
    _warm_up_scipy(d)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    c0 = _cpu_s()
    t0 = time.perf_counter()
    A = bal_sparsity(nc, npts, d["camera_index"], d["point_index"])
    res = least_squares(bal_residuals, x0, jac_sparsity=A, x_scale="jac", ftol=ftol,
                        method="trf", args=args)
    elapsed, cpu = time.perf_counter() - t0, _cpu_s() - c0
    return {"time_s": elapsed, "cpu_s": cpu, "x": res.x.tolist(), "iterations": int(res.nfev),
            "termination": res.message, "solver": "trf/lsmr",
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_before_mb": rss0 / 1024, "threads": os.environ.get("OMP_NUM_THREADS", "?")}


def _child(args) -> dict:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(args.threads)
    cmd = [sys.executable, __file__, "--worker", args.worker_kind, "--data", args.data,
           "--threads", str(args.threads), "--ftol", str(args.ftol), "--seed", str(args.seed),
           "--scales", str(args.scale)]
    timeout = args.scipy_timeout if args.worker_kind == "scipy" else None
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False,
                             timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        raise RuntimeError(f"{args.worker_kind} worker failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scales", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ftol", type=float, default=1e-6,
                    help="relative cost-decrease tolerance of both solvers (scipy's ftol, "
                    "bundle_adjust's function_tolerance; the SciPy cookbook uses 1e-4)")
    ap.add_argument("--skip-scipy-above", type=int, default=100, help="skip scipy for larger scales")
    ap.add_argument("--scipy-timeout", type=float, default=None,
                    help="stop the SciPy solve after this many wall seconds (a lower bound)")
    ap.add_argument("--worker", choices=["make", "torchcam3d", "scipy"], help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        import torch

        torch.set_num_threads(args.threads)
        if args.worker == "make":
            result = make_problem(args.scales[0], args.seed, args.data)
        elif args.worker == "torchcam3d":
            result = run_torchcam3d(args.data, args.ftol)
        else:
            result = run_scipy(args.data, args.ftol)
        print(json.dumps(result))
        return
    print(f"bench_ba: {os.cpu_count()} CPUs visible, {args.threads} thread(s) per solver "
          f"(OMP/BLAS/torch), load average {os.getloadavg()[0]:.1f}, ftol {args.ftol:g} for both; "
          "peak RSS = ru_maxrss of each solver's own child process")
    rows = []
    for scale in args.scales:
        with tempfile.TemporaryDirectory() as tmp:
            args.data = os.path.join(tmp, "problem.npz")
            args.scale, args.worker_kind = scale, "make"
            size = _child(args)  # generated in a child: this process stays small
            d = _load(args.data)
            nc, npts = size["cameras"], size["points"]
            resid_args = (nc, npts, d["camera_index"], d["point_index"], d["observations"])
            x0 = np.concatenate((d["camera_params"].ravel(), d["points"].ravel()))
            cost0 = float(np.sum(bal_residuals(x0, *resid_args) ** 2))
            print(f"\nscale {scale}: {nc} cameras, {npts} points, {size['observations']} "
                  f"observations; initial sum of squares {cost0:.6g}")
            results = {}
            kinds = ["torchcam3d"] + (["scipy"] if scale <= args.skip_scipy_above else [])
            for kind in kinds:
                args.worker_kind = kind
                r = _child(args)
                if r is None:
                    print(f"  {kind:10s} stopped after {args.scipy_timeout:.0f} s wall "
                          "(--scipy-timeout): not converged; speed-up is a lower bound")
                    continue
                x = np.asarray(r.pop("x"))
                r["cost"] = float(np.sum(bal_residuals(x, *resid_args) ** 2))
                results[kind] = r
                print(f"  {kind:10s} {r['time_s']:9.2f} s wall {r['cpu_s']:9.2f} s CPU  "
                      f"sum of squares {r['cost']:.8g}  "
                      f"iterations/evals {r['iterations']}  peak RSS {r['peak_rss_mb']:.0f} MB "
                      f"(before solve {r['rss_before_mb']:.0f} MB)  [{r['solver']}; "
                      f"{r['termination']}]  load average {os.getloadavg()[0]:.1f}")
            if "scipy" in results:
                a, b = results["torchcam3d"], results["scipy"]
                rel = (a["cost"] - b["cost"]) / b["cost"]
                ratio = b["time_s"] / a["time_s"]
                cpu_ratio = b["cpu_s"] / a["cpu_s"]
                print(f"  final cost torchcam3d vs scipy: {100 * rel:+.4f} %;  speed-up "
                      f"{ratio:.1f}x wall, {cpu_ratio:.1f}x CPU time")
                rows.append((scale, a["time_s"], b["time_s"], ratio, cpu_ratio, rel))
            elif "scipy" in kinds:
                ta = results["torchcam3d"]["time_s"]
                print(f"  speed-up > {args.scipy_timeout / ta:.1f}x wall (SciPy stopped)")
                rows.append((scale, ta, None, None, None, None))
            else:
                rows.append((scale, results["torchcam3d"]["time_s"], None, None, None, None))
    print("\nscale | torchcam3d s | scipy s | speed-up wall | speed-up CPU | cost difference")
    for scale, ta, tb, ratio, cpu_ratio, rel in rows:
        if tb is None:
            print(f"{scale:5d} | {ta:12.2f} |       - |             - |            - |"
                  "               -")
        else:
            print(f"{scale:5d} | {ta:12.2f} | {tb:7.2f} | {ratio:12.1f}x | {cpu_ratio:11.1f}x |"
                  f" {100 * rel:+13.4f} %")


if __name__ == "__main__":
    main()
