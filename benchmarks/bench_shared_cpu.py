"""Shared CPUs: each operation's time with another process busy on every core, against its
time on a quiet machine, for OpenMP's default wait policy and for torchcam3d's choice.

Configurations (each in its own child process, because OpenMP reads its wait policy when torch
is loaded):

* ``default-2``: OpenMP's default wait policy (idle threads spin), torch on 2 threads;
* ``passive-2``: ``OMP_WAIT_POLICY=PASSIVE`` (what the ``torchcam3d`` command sets);
* ``passive-1``: passive, one torch thread;
* ``spin20k-2``: OpenMP's default policy with a short spin
  (``GOMP_SPINCOUNT=20000``), 2 threads.

For every configuration the rounds alternate a quiet run and a loaded run (one busy Python
process per core, started before the child and stopped after it), so a drift of the machine
reaches both. Each child times every operation ``--repeats`` times after one warm-up call and
reports the median; a row shows the medians over rounds, the ratio loaded / quiet of the same
configuration, and loaded / the best quiet time of any configuration shown. The quiet runs
need a quiet machine: run nothing else meanwhile.

Operations: bundle adjustment of the 49-camera synthetic Ladybug-size problem (intrinsics
fixed), ``cam.project`` and ``cam.unproject`` of 1M points with 5 Brown-Conrady coefficients
(float32, no grad), the soft mesh rasteriser's forward + backward on the bunny at 256x256
(K=8), ``find_homography`` and ``find_essential`` on 2000 correspondences with 50 % outliers.

Usage::

    .venv/bin/python benchmarks/bench_shared_cpu.py                 # every operation, 3 rounds
    .venv/bin/python benchmarks/bench_shared_cpu.py --ops ba,project --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OPS = ("ba", "project", "unproject", "soft", "homography", "essential")
CONFIGS = {  # name -> (extra environment, torch threads)
    "default-2": ({}, 2),
    "passive-2": ({"OMP_WAIT_POLICY": "PASSIVE"}, 2),
    "passive-1": ({"OMP_WAIT_POLICY": "PASSIVE"}, 1),
    "spin20k-2": ({"GOMP_SPINCOUNT": "20000"}, 2),
}
DEFAULT_CONFIGS = ("default-2", "spin20k-2", "passive-2", "passive-1")


def _median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _ops(names):
    """``name -> zero-argument callable`` for the requested operations (built once)."""
    import torch

    import torchcam3d as tc

    out = {}
    if "ba" in names:
        from torchcam3d.optim import bundle_adjust
        from torchcam3d.optim.ba_problems import ladybug_like_config, make_ba_problem

        p = make_ba_problem(ladybug_like_config(1, rotation_noise=0.01, translation_noise=0.1,
                                                point_noise=0.2),
                            generator=torch.Generator().manual_seed(0))
        out["ba"] = lambda: bundle_adjust(p.initial_cameras(), p.initial_points,
                                          p.camera_index, p.point_index, p.pixels)
    if "project" in names or "unproject" in names:
        g = torch.Generator().manual_seed(0)
        cam = tc.PinholeCamera.from_fov(60.0, height=480, width=640, distortion=torch.tensor(
            [[0.1, -0.05, 0.001, 0.002, 0.01]]))
        points = torch.randn(1_000_000, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 3.0])
        with torch.no_grad():
            pixels, depth = cam.project(points)

        def project():
            with torch.no_grad():
                cam.project(points)

        def unproject():
            with torch.no_grad():
                cam.unproject(pixels, depth)

        out["project"], out["unproject"] = project, unproject
    if "soft" in names:
        from torchcam3d.io.mesh import load_mesh
        from torchcam3d.render import (
            interpolate_face_attributes,
            rasterize_mesh,
            sigma_from_ndc,
            soft_silhouette,
            softmax_blend,
        )

        mesh = load_mesh(ROOT / "torchcam3d" / "data" / "bunny.ply", dtype=torch.float32)
        verts, faces = (mesh.verts - mesh.verts.mean(0)) / 0.16, mesh.faces
        cam = tc.PinholeCamera.look_at([0.0, 0.1, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                                       fov=40.0, height=256, width=256)
        sigma = sigma_from_ndc(1e-4, 256, 256)
        colors = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(0))

        def soft():
            v = verts.clone().requires_grad_()
            fr = rasterize_mesh(cam, v, faces, faces_per_pixel=8, blur_sigma=sigma)
            rgb = softmax_blend(interpolate_face_attributes(fr, faces, colors), fr, sigma=sigma)
            (rgb.sum() + soft_silhouette(fr, sigma=sigma).sum()).backward()

        out["soft"] = soft
    if "homography" in names or "essential" in names:
        from torchcam3d.geometry import find_essential, find_homography

        g = torch.Generator().manual_seed(0)
        d = torch.float64
        n, half = 2000, 1000
        x1 = torch.rand(n, 2, generator=g, dtype=d) * torch.tensor([640.0, 480.0], dtype=d)
        H = torch.tensor([[1.0, 0.05, 10.0], [0.02, 0.95, -5.0], [1e-4, 2e-5, 1.0]], dtype=d)
        x2 = tc.geometry.apply_homography(H, x1) + torch.randn(n, 2, generator=g, dtype=d)
        x2[:half] = torch.rand(half, 2, generator=g, dtype=d) * 600
        out["homography"] = lambda: find_homography(
            x1, x2, threshold=3.0, generator=torch.Generator().manual_seed(1))
        K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=d)
        X = torch.rand(n, 3, generator=g, dtype=d) * 4 - 2 + torch.tensor([0, 0, 6.0], dtype=d)
        R = tc.lie.so3_exp(torch.tensor([0.02, -0.1, 0.03], dtype=d))
        t = torch.tensor([0.5, 0.05, 0.02], dtype=d)
        y1 = X[:, :2] / X[:, 2:] * 500 + torch.tensor([320.0, 240.0], dtype=d)
        Y = X @ R.T + t
        y2 = Y[:, :2] / Y[:, 2:] * 500 + torch.tensor([320.0, 240.0], dtype=d)
        y1 = y1 + torch.randn(n, 2, generator=g, dtype=d)
        y2 = y2 + torch.randn(n, 2, generator=g, dtype=d)
        y2[:half] = torch.rand(half, 2, generator=g, dtype=d) * torch.tensor([640.0, 480.0],
                                                                             dtype=d)
        out["essential"] = lambda: find_essential(
            y1, y2, K, threshold=3.0, generator=torch.Generator().manual_seed(1))
    return out


def worker(names, threads, repeats) -> dict:
    import torch

    torch.set_num_threads(threads)
    n = torch.get_num_threads()
    fns = _ops(names)
    return {"threads": n,
            **{name: _median_time(fns[name], repeats) for name in names}}


def _busy(count: int) -> list[subprocess.Popen]:
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
             for _ in range(count)]
    time.sleep(0.5)
    return procs


def _child(names, policy, threads, repeats, busy) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(policy)
    load = _busy(busy)
    try:
        out = subprocess.run([sys.executable, __file__, "--worker", ",".join(names),
                              "--threads", str(threads), "--repeats", str(repeats)],
                             env=env, capture_output=True, text=True, check=False, cwd=ROOT)
    finally:
        for p in load:
            p.kill()
            p.wait()
    if out.returncode != 0:
        raise RuntimeError(f"worker failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ops", default=",".join(OPS), help=f"comma-separated, from {OPS}")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--busy", type=int, default=os.cpu_count() or 2,
                        help="busy processes in the loaded runs (default: one per core)")
    parser.add_argument("--configs", default=",".join(DEFAULT_CONFIGS),
                        help=f"comma-separated, from {tuple(CONFIGS)}")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--threads", default="2", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(args.worker.split(","), int(args.threads), args.repeats)))
        return
    names = [n for n in args.ops.split(",") if n]
    unknown = set(names) - set(OPS)
    if unknown:
        parser.error(f"unknown operations {sorted(unknown)}; choose from {OPS}")
    configs = [c.strip() for c in args.configs.split(",")]
    results = {c: {"quiet": [], "loaded": []} for c in configs}
    for r in range(args.rounds):
        for c in configs:
            policy, threads = CONFIGS[c]
            for mode, busy in (("quiet", 0), ("loaded", args.busy)):
                res = _child(names, policy, threads, args.repeats, busy)
                results[c][mode].append(res)
                print(f"round {r + 1} {c:>12s} {mode:>6s} threads={res['threads']} " + " ".join(
                    f"{n}={res[n] * 1e3:.1f}ms" for n in names), flush=True)
    print(f"\n{args.busy} busy processes on {os.cpu_count()} cores in the loaded runs; medians "
          f"over {args.rounds} rounds of the per-run medians ({args.repeats} calls).\n")
    print("| operation | configuration | quiet ms | loaded ms | loaded / quiet | "
          "loaded / best quiet |")
    print("| --- | --- | --- | --- | --- | --- |")
    for n in names:
        quiet = {c: statistics.median(x[n] for x in results[c]["quiet"]) * 1e3 for c in configs}
        best = min(quiet.values())
        for c in configs:
            lo = statistics.median(x[n] for x in results[c]["loaded"]) * 1e3
            print(f"| {n} | {c} | {quiet[c]:.1f} | {lo:.1f} | {lo / quiet[c]:.2f} | "
                  f"{lo / best:.2f} |")

if __name__ == "__main__":
    main()
