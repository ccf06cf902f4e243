"""Bundle adjustment: torchcam3d.optim.bundle_adjust against pycolmap's Ceres bundle adjuster
(and, as a secondary row, scipy.optimize.least_squares).

Problems: synthetic problems the size of BAL's smallest Ladybug problem (49 cameras, 7,776
points, ~31,800 observations; ``--scales 1``) and ten times larger (``--scales 10``), in BAL's
camera model (per camera: rotation, translation, one focal, k1, k2; pixels relative to the
image centre), and real BAL files (``--bal problem-49-7776-pre.txt.bz2``, Ladybug-49 from
https://grail.cs.washington.edu/projects/bal/).

Against Ceres (pycolmap, the default peer). Both solvers start from the same BAL parameters and
refine poses and points with the intrinsics fixed (BAL's per-camera ``f``, ``k1``, ``k2``;
COLMAP's ``RADIAL`` camera model with the principal point at 0; the synthetic problems start
from their true intrinsics here). COLMAP's reprojection cost is zero for a point behind its
camera, BAL's is not: observations behind their camera at the start (31 of Ladybug-49's) are
dropped for both solvers, with the points left with fewer than two observations. Gauge: camera 0's pose is
fixed in both (``fix_cameras=(0,)``; ``BundleAdjustmentConfig.set_constant_rig_from_world_pose``),
the scale is left free in both. Ceres runs pycolmap's default bundle adjuster
(``create_default_bundle_adjuster``: Levenberg-Marquardt, ``DENSE_SCHUR`` up to 50 images,
``SPARSE_SCHUR`` beyond) with the same stopping rule as torchcam3d: relative function
tolerance ``--ftol``, gradient tolerance 1e-10 of the initial gradient's largest entry,
parameter tolerance 1e-8, at most 100 iterations, and ``num_threads = --threads`` for Ceres;
``bundle_adjust`` runs with its default thread choice (one torch thread below 100,000
observations, ``--threads`` above) unless ``--torch-threads`` sets its ``num_threads``. Both run in
one child process, alternately for ``--rounds`` rounds after one untimed solve each; the table
shows each solver's minimum. The time of Ceres is pycolmap's whole ``solve`` call (its problem
set-up included, as torchcam3d's ``bundle_adjust`` includes its own); building the
``pycolmap.Reconstruction`` is not timed. The final cost of both solutions is re-evaluated by one
numpy BAL model (sum of squared residuals).

Against SciPy (``--peer scipy``, secondary): the SciPy Cookbook "Large-scale bundle
adjustment" recipe, ``least_squares(fun, x0, jac_sparsity=A, x_scale="jac", method="trf",
ftol=...)`` with finite-difference Jacobians over the observation sparsity pattern ``A``
(written here from the recipe's description); both solvers also refine ``f``, ``k1``, ``k2``
per camera there, and each runs in its own child process.

Timings on a shared machine are noisy: compare the ratios of one run, and prefix the command
with ``OMP_WAIT_POLICY=PASSIVE`` (idle OpenMP threads otherwise spin on cores other processes
need).

Usage::

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_ba.py --threads 2
    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/bench_ba.py --scales 1 \\
        --bal problem-49-7776-pre.txt.bz2 --threads 2 --rounds 5
    .venv/bin/python benchmarks/bench_ba.py --peer scipy --scales 1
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


def make_problem(scale: int, seed: int, path: str, intrinsics_noise: bool = True) -> dict:
    """Synthetic Ladybug-like problem in BAL form, written to ``path`` (a .npz); without
    ``intrinsics_noise`` the initial focal lengths and distortion are the true ones."""
    import torch

    from torchcam3d.io.bal import BALProblem
    from torchcam3d.optim.ba_problems import ladybug_like_config, make_ba_problem

    noise = (0.02, 0.01) if intrinsics_noise else (0.0, 0.0)
    cfg = ladybug_like_config(scale, rotation_noise=0.01, translation_noise=0.1,
                              point_noise=0.2, focal_noise=noise[0], distortion_noise=noise[1])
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


_FLIP = np.diag([1.0, -1.0, -1.0])


def build_reconstruction(d: dict):
    """A ``pycolmap.Reconstruction`` of a BAL problem: one ``RADIAL`` camera per BAL camera
    (``f``, principal point 0, ``k1``, ``k2``), poses ``F R``, ``F t`` (``F = diag(1, -1,
    -1)``: COLMAP's camera looks down +z, y down), keypoints ``(x, -y)``. Returns
    ``(reconstruction, point ids)``."""
    import pycolmap
    from scipy.spatial.transform import Rotation

    cp, pts = d["camera_params"], d["points"]
    ci, pi, obs = d["camera_index"], d["point_index"], d["observations"]
    N = cp.shape[0]
    uv = np.stack([obs[:, 0], -obs[:, 1]], 1)
    order = np.argsort(ci, kind="stable")
    starts = np.searchsorted(ci[order], np.arange(N + 1))
    keypoint = np.empty(ci.size, dtype=np.int64)  # index of each observation in its image
    rec = pycolmap.Reconstruction()
    for c in range(N):
        sel = order[starts[c] : starts[c + 1]]
        keypoint[sel] = np.arange(sel.size)
        size = int(2 * np.abs(uv[sel]).max()) + 2 if sel.size else 2
        cam = pycolmap.Camera(model="RADIAL", width=size, height=size, camera_id=c + 1,
                              params=[cp[c, 6], 0.0, 0.0, cp[c, 7], cp[c, 8]])
        rec.add_camera_with_trivial_rig(cam)
        R = _FLIP @ Rotation.from_rotvec(cp[c, :3]).as_matrix()
        img = pycolmap.Image(name=str(c), keypoints=uv[sel], camera_id=c + 1, image_id=c + 1)
        rec.add_image_with_trivial_frame(
            img, pycolmap.Rigid3d(pycolmap.Rotation3d(R), _FLIP @ cp[c, 3:6]))
    by_point = np.argsort(pi, kind="stable")
    pstarts = np.searchsorted(pi[by_point], np.arange(pts.shape[0] + 1))
    ids = []
    for p in range(pts.shape[0]):
        track = pycolmap.Track()
        for k in by_point[pstarts[p] : pstarts[p + 1]]:
            track.add_element(int(ci[k]) + 1, int(keypoint[k]))
        ids.append(rec.add_point3D(pts[p], track))
    return rec, ids


def reconstruction_to_x(rec, ids, d: dict) -> np.ndarray:
    """The BAL parameter vector of a solved reconstruction (intrinsics as in ``d``)."""
    from scipy.spatial.transform import Rotation

    cp = d["camera_params"].copy()
    for c in range(cp.shape[0]):
        pose = rec.image(c + 1).cam_from_world
        pose = pose() if callable(pose) else pose
        cp[c, :3] = Rotation.from_matrix(_FLIP @ pose.rotation.matrix()).as_rotvec()
        cp[c, 3:6] = _FLIP @ pose.translation
    pts = np.stack([rec.points3D[i].xyz for i in ids])
    return np.concatenate((cp.ravel(), pts.ravel()))


def ceres_options(ftol: float, threads: int, linear_solver: str | None = None):
    """pycolmap's default bundle-adjustment options with the intrinsics fixed and the stopping
    rule of torchcam3d's ``BundleAdjustConfig`` defaults (``ftol`` for the function
    tolerance)."""
    import pycolmap

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = False
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    opts.print_summary = False
    so = opts.ceres.solver_options
    so.num_threads = threads
    so.function_tolerance = ftol
    so.gradient_tolerance = 1e-10
    so.parameter_tolerance = 1e-8
    so.max_num_iterations = 100
    if linear_solver is not None:
        opts.ceres.auto_select_solver_type = False
        so.linear_solver_type = getattr(pycolmap.LinearSolverType, linear_solver)
    return opts


def solve_ceres(d: dict, ftol: float, threads: int) -> dict:
    """One pycolmap/Ceres solve of the BAL problem ``d``; the reconstruction is built untimed."""
    import pycolmap

    rec, ids = build_reconstruction(d)
    cfg = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        cfg.add_image(image_id)
    cfg.set_constant_rig_from_world_pose(rec.image(1).frame_id)  # the gauge: camera 0
    opts = ceres_options(ftol, threads)
    t0, c0 = time.perf_counter(), time.process_time()
    summary = pycolmap.create_default_bundle_adjuster(opts, cfg, rec).solve()
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = summary.ceres_summary
    return {"time_s": elapsed, "cpu_s": cpu, "x": reconstruction_to_x(rec, ids, d),
            "iterations": s.num_successful_steps + s.num_unsuccessful_steps,
            "solver": str(s.linear_solver_type_used).split(".")[-1],
            "termination": s.message}


def solve_torchcam3d(d: dict, ftol: float, config_overrides: dict | None = None) -> dict:
    """One ``bundle_adjust`` of the BAL problem ``d`` (poses and points, intrinsics fixed)."""
    import torch

    from torchcam3d.io.bal import BALProblem
    from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust

    t = torch.from_numpy
    bal = BALProblem(t(d["camera_params"]), t(d["points"]), t(d["camera_index"]),
                     t(d["point_index"]), t(d["observations"]))
    cams = bal.cameras()
    config = BundleAdjustConfig(function_tolerance=ftol, **(config_overrides or {}))
    t0, c0 = time.perf_counter(), time.process_time()
    res = bundle_adjust(cams, bal.points_world, bal.camera_index, bal.point_index, bal.pixels,
                        config=config)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = BALProblem.from_cameras(res.cameras, res.points_world, bal.camera_index,
                                  bal.point_index, bal.pixels)
    x = np.concatenate((out.camera_params.numpy().ravel(), out.points_world.numpy().ravel()))
    return {"time_s": elapsed, "cpu_s": cpu, "x": x, "iterations": res.iterations,
            "solver": res.report.linear_solver, "termination": res.report.termination}


def run_versus_ceres(path: str, ftol: float, threads: int, rounds: int,
                     config_overrides: dict | None = None) -> dict:
    """Interleaved rounds of both solvers in this process, after one untimed solve each."""
    d = _load(path)
    args = (d["camera_params"].shape[0], d["points"].shape[0], d["camera_index"],
            d["point_index"], d["observations"])
    out = {}
    for kind in ("torchcam3d", "ceres"):
        out[kind] = {"times": [], "cpu_times": []}
    for r in range(rounds + 1):
        for kind in ("torchcam3d", "ceres"):
            res = (solve_torchcam3d(d, ftol, config_overrides) if kind == "torchcam3d"
                   else solve_ceres(d, ftol, threads))
            if r == 0:  # untimed first solve (one-off initialisation)
                x = res.pop("x")
                res["cost"] = float(np.sum(bal_residuals(x, *args) ** 2))
                out[kind].update(res)
            else:
                out[kind]["times"].append(res["time_s"])
                out[kind]["cpu_times"].append(res["cpu_s"])
    for kind in out:
        out[kind]["time_s"] = min(out[kind]["times"])
        out[kind]["cpu_s"] = min(out[kind]["cpu_times"])
    return out


def _child(args) -> dict:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(args.threads)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    cmd = [sys.executable, __file__, "--worker", args.worker_kind, "--data", args.data,
           "--threads", str(args.threads), "--ftol", str(args.ftol), "--seed", str(args.seed),
           "--scales", str(args.scale), "--rounds", str(args.rounds), "--peer", args.peer]
    if args.torch_threads:
        cmd += ["--torch-threads", str(args.torch_threads)]
    if args.cg:
        cmd += ["--cg", args.cg]
    timeout = args.scipy_timeout if args.worker_kind == "scipy" else None
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False,
                             timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        raise RuntimeError(f"{args.worker_kind} worker failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _prepare(args, scale, tmp) -> tuple[str, dict]:
    """Write problem ``scale`` (an int, or a BAL file name) to an .npz; return its label and
    the loaded arrays."""
    args.data = os.path.join(tmp, "problem.npz")
    if isinstance(scale, str):
        from torchcam3d.io.bal import read_bal

        b = read_bal(scale)
        np.savez(args.data, camera_params=b.camera_params.numpy(),
                 points=b.points_world.numpy(), camera_index=b.camera_index.numpy(),
                 point_index=b.point_index.numpy(), observations=b.observations.numpy())
        label = os.path.basename(scale)
        if args.peer == "ceres":
            label += drop_behind(args.data)
    else:
        args.scale, args.worker_kind = scale, "make"
        _child(args)  # generated in a child: this process stays small
        label = f"synthetic, scale {scale}"
    return label, _load(args.data)


def drop_behind(path: str) -> str:
    """Drop the observations whose point lies behind its camera at the start, then the points
    left with fewer than 2 observations (rewrites the .npz at ``path``; returns a note).

    COLMAP's reprojection cost is zero for a point behind its camera, torchcam3d's (and BAL's)
    is not: on these observations the two solvers would minimise different functions.
    """
    d = _load(path)
    nc = d["camera_params"].shape[0]
    cams, pts = d["camera_params"], d["points"]
    ci, pi = d["camera_index"], d["point_index"]
    depth = (_bal_rotate(pts[pi], cams[ci, :3]) + cams[ci, 3:6])[:, 2]
    keep = depth < 0  # BAL's camera looks down -z
    counts = np.bincount(pi[keep], minlength=pts.shape[0])
    keep &= counts[pi] >= 2
    used = np.unique(pi[keep])
    new_index = np.full(pts.shape[0], -1)
    new_index[used] = np.arange(used.size)
    dropped = ci.size - int(keep.sum())
    if not dropped:
        return ""
    np.savez(path, camera_params=cams, points=pts[used], camera_index=ci[keep],
             point_index=new_index[pi[keep]], observations=d["observations"][keep])
    assert np.unique(ci[keep]).size == nc
    return (f" (less {dropped} observations behind their camera at the start, "
            f"{pts.shape[0] - used.size} points)")


def _versus(a: dict, b: dict) -> tuple[float, float, float]:
    """Final cost of ``a`` relative to the peer ``b``'s, and the peer's wall and CPU time over
    ``a``'s (the speed-ups)."""
    return ((a["cost"] - b["cost"]) / b["cost"], b["time_s"] / a["time_s"],
            b["cpu_s"] / a["cpu_s"])


def _cost(x, d):
    args = (d["camera_params"].shape[0], d["points"].shape[0], d["camera_index"],
            d["point_index"], d["observations"])
    return float(np.sum(bal_residuals(x, *args) ** 2))


def main_ceres(args) -> None:
    print(f"bench_ba (against pycolmap/Ceres): {os.cpu_count()} CPUs visible, {args.threads} "
          f"thread(s) for Ceres, torch threads of bundle_adjust: "
          f"{args.torch_threads or 'its default'}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, "
          f"torchcam3d backend {os.environ.get('TORCHCAM3D_BACKEND') or 'native (default)'}, "
          f"load average {os.getloadavg()[0]:.1f}, ftol {args.ftol:g} for both, intrinsics "
          f"fixed, camera 0 fixed; minimum of {args.rounds} interleaved rounds")
    rows = []
    problems = [*args.scales, *args.bal]
    for scale in problems:
        with tempfile.TemporaryDirectory() as tmp:
            label, d = _prepare(args, scale, tmp)
            x0 = np.concatenate((d["camera_params"].ravel(), d["points"].ravel()))
            print(f"\n{label}: {d['camera_params'].shape[0]} cameras, {d['points'].shape[0]} "
                  f"points, {d['camera_index'].size} observations; initial sum of squares "
                  f"{_cost(x0, d):.10g}")
            args.worker_kind, args.scale = "versus", 0
            out = _child(args)
            for kind in ("torchcam3d", "ceres"):
                r = out[kind]
                times = ", ".join(f"{t:.3f}" for t in r["times"])
                print(f"  {kind:10s} {r['time_s']:8.3f} s (rounds: {times}; CPU {r['cpu_s']:.3f} s)"
                      "  sum of squares "
                      f"{r['cost']:.12g}  iterations {r['iterations']}  [{r['solver']}; "
                      f"{r['termination']}]")
            a, b = out["torchcam3d"], out["ceres"]
            rel, ratio, cpu_ratio = _versus(a, b)
            print(f"  final cost torchcam3d vs Ceres: {rel:+.3e} (relative); speed-up {ratio:.2f}x "
                  f"wall, {cpu_ratio:.2f}x CPU time")
            rows.append((label, a, b, ratio, cpu_ratio, rel))
    print(f"\nload average {os.getloadavg()[0]:.1f}")
    print("problem | torchcam3d s (iterations) | Ceres s (iterations) | speed-up wall | "
          "speed-up CPU | cost difference (relative)")
    for label, a, b, ratio, cpu_ratio, rel in rows:
        print(f"{label} | {a['time_s']:.3f} ({a['iterations']}) | {b['time_s']:.3f} "
              f"({b['iterations']}) | {ratio:.2f}x | {cpu_ratio:.2f}x | {rel:+.2e}")


def main_scipy(args) -> None:
    print(f"bench_ba (against SciPy): {os.cpu_count()} CPUs visible, {args.threads} thread(s) "
          f"per solver (OMP/BLAS/torch), load average {os.getloadavg()[0]:.1f}, ftol "
          f"{args.ftol:g} for both; peak RSS = ru_maxrss of each solver's own child process")
    rows = []
    for scale in [*args.scales, *args.bal]:
        with tempfile.TemporaryDirectory() as tmp:
            label, d = _prepare(args, scale, tmp)
            args.scale = scale if isinstance(scale, int) else 1
            x0 = np.concatenate((d["camera_params"].ravel(), d["points"].ravel()))
            print(f"\n{label}: {d['camera_params'].shape[0]} cameras, {d['points'].shape[0]} "
                  f"points, {d['camera_index'].size} observations; initial sum of squares "
                  f"{_cost(x0, d):.6g}")
            results = {}
            big = isinstance(scale, int) and scale > args.skip_scipy_above
            kinds = ["torchcam3d"] + ([] if big else ["scipy"])
            for kind in kinds:
                args.worker_kind = kind
                r = _child(args)
                if r is None:
                    print(f"  {kind:10s} stopped after {args.scipy_timeout:.0f} s wall "
                          "(--scipy-timeout): not converged; speed-up is a lower bound")
                    continue
                r["cost"] = _cost(np.asarray(r.pop("x")), d)
                results[kind] = r
                print(f"  {kind:10s} {r['time_s']:9.2f} s wall {r['cpu_s']:9.2f} s CPU  "
                      f"sum of squares {r['cost']:.8g}  "
                      f"iterations/evals {r['iterations']}  peak RSS {r['peak_rss_mb']:.0f} MB "
                      f"(before solve {r['rss_before_mb']:.0f} MB)  [{r['solver']}; "
                      f"{r['termination']}]  load average {os.getloadavg()[0]:.1f}")
            if "scipy" in results:
                a, b = results["torchcam3d"], results["scipy"]
                rel, ratio, cpu_ratio = _versus(a, b)
                print(f"  final cost torchcam3d vs scipy: {100 * rel:+.4f} %;  speed-up "
                      f"{ratio:.1f}x wall, {cpu_ratio:.1f}x CPU time")
                rows.append((label, a["time_s"], b["time_s"], ratio, cpu_ratio, rel))
            elif "scipy" in kinds:
                ta = results["torchcam3d"]["time_s"]
                print(f"  speed-up > {args.scipy_timeout / ta:.1f}x wall (SciPy stopped)")
                rows.append((label, ta, None, None, None, None))
            else:
                rows.append((label, results["torchcam3d"]["time_s"], None, None, None, None))
    print("\nproblem | torchcam3d s | scipy s | speed-up wall | speed-up CPU | cost difference")
    for label, ta, tb, ratio, cpu_ratio, rel in rows:
        if tb is None:
            print(f"{label} | {ta:.2f} | - | - | - | -")
        else:
            print(f"{label} | {ta:.2f} | {tb:.2f} | {ratio:.1f}x | {cpu_ratio:.1f}x | "
                  f"{100 * rel:+.4f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--peer", choices=["ceres", "scipy"], default="ceres",
                    help="pycolmap's Ceres bundle adjuster (default) or SciPy's least_squares")
    ap.add_argument("--scales", type=int, nargs="*", default=[1, 10],
                    help="synthetic Ladybug-like problems (1: 49 cameras, 10: 490 cameras)")
    ap.add_argument("--bal", nargs="*", default=[], help="real BAL files (.txt or .txt.bz2)")
    ap.add_argument("--threads", type=int, default=2,
                    help="Ceres' num_threads and the torch thread count of the process")
    ap.add_argument("--torch-threads", type=int, default=None,
                    help="bundle_adjust's num_threads (default: its own choice, one thread "
                    "below 100,000 observations)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="timed rounds per solver against Ceres (interleaved; minimum shown)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ftol", type=float, default=1e-6,
                    help="relative cost-decrease tolerance of both solvers (bundle_adjust's "
                    "function_tolerance; Ceres' function_tolerance; scipy's ftol)")
    ap.add_argument("--cg", choices=["dense", "cg"], default=None,
                    help="force torchcam3d's reduced-camera solver (default: 'auto')")
    ap.add_argument("--skip-scipy-above", type=int, default=100, help="skip scipy for larger scales")
    ap.add_argument("--scipy-timeout", type=float, default=None,
                    help="stop the SciPy solve after this many wall seconds (a lower bound)")
    ap.add_argument("--worker", choices=["make", "torchcam3d", "scipy", "versus"],
                    help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        import torch

        torch.set_num_threads(args.threads)
        if args.worker == "make":
            result = make_problem(args.scales[0], args.seed, args.data,
                                  intrinsics_noise=args.peer == "scipy")
        elif args.worker == "torchcam3d":
            result = run_torchcam3d(args.data, args.ftol)
        elif args.worker == "scipy":
            result = run_scipy(args.data, args.ftol)
        else:
            overrides = {"linear_solver": args.cg} if args.cg else {}
            if args.torch_threads:
                overrides["num_threads"] = args.torch_threads
            result = run_versus_ceres(args.data, args.ftol, args.threads, args.rounds, overrides)
        print(json.dumps(result))
        return
    if args.peer == "ceres":
        main_ceres(args)
    else:
        main_scipy(args)


if __name__ == "__main__":
    main()
