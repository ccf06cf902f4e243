"""Renderer speed on a CPU, against Open3D's Embree ray caster measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_render.py [--threads 2] [--quick] [--only mesh|points|all]
[--compiled]`` (``--compiled``: also the soft case through the opt-in ``torch.compile``'d kernels;
their compilation, tens of seconds on first use, is timed separately; so is the default path's
first soft call in the process). The default rows run the default backend (``"native"``: the
mesh rasteriser's face selection in C where a C compiler is found); the "eager" rows the
PyTorch kernels alone (``set_backend("eager")``, what runs without a compiler). The mesh rows
and Open3D
are timed in interleaved rounds (minima over 7), so a drift of the shared machine's speed
reaches the reference and ours alike.

Prints absolute times, the thread count, ratios to Open3D's ray casting of the same bunny view
(when ``open3d`` is installed) and times in units of one 2048^3 float32 matmul timed in this
run, so numbers compare across machines. Reference figures quoted from issue 3 (PyTorch3D
0.7.9 built from source for CPU on the project's machines; not run here): hard bunny
rasterisation 6.9 s at 128x128 and 22 s at 256x256; point rasteriser 1.1 s for 10k points and
12 s (~170 matmul units) for 100k points at 256x256.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchcam3d import set_backend  # noqa: E402
from torchcam3d.cameras import PinholeCamera  # noqa: E402
from torchcam3d.io.mesh import load_mesh  # noqa: E402
from torchcam3d.render import (  # noqa: E402
    interpolate_face_attributes,
    rasterize_mesh,
    render_points,
    sigma_from_ndc,
    soft_silhouette,
    softmax_blend,
)

LAST_CPU = [0.0]  # process CPU time of the best-CPU repeat of the last best_of call


def best_of(fn, repeats):
    """Shortest wall time of ``repeats`` calls; the shortest process CPU time goes to LAST_CPU
    (on a shared machine the CPU time of a 1-thread run is the less noisy of the two)."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    LAST_CPU[0] = min(cpu)
    return min(times)


def matmul_unit(repeats=3):
    a = torch.randn(2048, 2048)
    b = torch.randn(2048, 2048)
    a @ b
    return best_of(lambda: a @ b, repeats)


def bunny():
    mesh = load_mesh(ROOT / "torchcam3d" / "data" / "bunny.ply", dtype=torch.float32)
    v = mesh.verts
    return (v - v.mean(0)) / 0.16, mesh.faces


def camera(size):
    return PinholeCamera.look_at([0.0, 0.1, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov=40.0,
                                 height=size, width=size)


def decimate(verts, faces, cell):
    key = torch.floor(verts / cell).long()
    uniq, inv = torch.unique(key, dim=0, return_inverse=True)
    cnt = torch.bincount(inv, minlength=uniq.shape[0]).to(verts.dtype)
    nv = torch.zeros(uniq.shape[0], 3).index_add(0, inv, verts) / cnt[:, None]
    f = inv[faces]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return nv, f[ok]


def open3d_caster(verts, faces, cam, nthreads=0):
    """A callable casting the camera's rays at the bunny with Open3D's Embree (None without
    open3d)."""
    try:
        import open3d as o3d
    except ImportError:
        return None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.numpy()), o3d.core.Tensor(faces.numpy().astype(np.uint32)))
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        intrinsic_matrix=o3d.core.Tensor(cam.K[0].double().numpy()),
        extrinsic_matrix=o3d.core.Tensor(cam.cam_from_world[0].detach().double().numpy()),
        width_px=cam.width, height_px=cam.height)
    scene.cast_rays(rays, nthreads=nthreads)
    return lambda: scene.cast_rays(rays, nthreads=nthreads)["t_hit"].numpy()


def hard_fn(verts, faces, size):
    cam = camera(size)
    return lambda: rasterize_mesh(cam, verts, faces)


def soft_fn(verts, faces, size):
    cam = camera(size)
    sigma = sigma_from_ndc(1e-4, size, size)
    colors = torch.rand(verts.shape[0], 3)

    def run():
        v = verts.clone().requires_grad_()
        fr = rasterize_mesh(cam, v, faces, faces_per_pixel=8, blur_sigma=sigma)
        rgb = softmax_blend(interpolate_face_attributes(fr, faces, colors), fr, sigma=sigma)
        (rgb.sum() + soft_silhouette(fr, sigma=sigma).sum()).backward()

    return run


def hard(verts, faces, size, repeats):
    return best_of(hard_fn(verts, faces, size), repeats)


def soft(verts, faces, size, repeats, warmup=1):
    run = soft_fn(verts, faces, size)
    for _ in range(warmup):
        run()
    return best_of(run, repeats)


def with_backend(name, fn):
    """``fn`` run under ``set_backend(name)``."""

    def run():
        with set_backend(name):
            return fn()

    return run


def with_compiled(fn):
    """``fn`` run with the opt-in compiled kernels switched on (and the switch restored)."""
    return with_backend("compiled", fn)


def interleaved(cases, rounds):
    """``{name: (min wall, min CPU time)}`` of one call of each case per round, the cases run
    one after another within each round, so a drift of the shared machine's speed (1.5x within
    a minute is common) reaches all of them alike and the ratios are taken over the same
    minutes."""
    times = {name: [] for name, _ in cases}
    for _ in range(rounds):
        for name, fn in cases:
            t, c = time.perf_counter(), time.process_time()
            fn()
            times[name].append((time.perf_counter() - t, time.process_time() - c))
    return {name: (min(w for w, _ in v), min(c for _, c in v)) for name, v in times.items()}


def gaussians(n, seed=0):
    """n Gaussians on the bunny's surface, ~1 px standard deviation at 256x256."""
    verts, faces = bunny()
    g = torch.Generator().manual_seed(seed)
    f = faces[torch.randint(0, faces.shape[0], (n,), generator=g)]
    w = torch.rand(n, 3, generator=g)
    w = w / w.sum(-1, keepdim=True)
    pts = (verts[f] * w[..., None]).sum(1)
    return dict(points=pts, colors=torch.rand(n, 3, generator=g),
                scales=torch.rand(n, 3, generator=g) * 0.006 + 0.002,
                rotations=torch.randn(n, 4, generator=g), opacities=torch.rand(n, generator=g) * 0.6 + 0.3)


def splat(n, size, repeats, **options):
    cam = camera(size)
    params = gaussians(n)

    def run():
        leaves = {k: v.clone().requires_grad_() for k, v in params.items()}
        out = render_points(cam, leaves.pop("points"), leaves.pop("colors"), **leaves, **options)
        (out.image.sum() + out.alpha.sum()).backward()

    return best_of(run, repeats)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="skip the scaling tables")
    ap.add_argument("--only", choices=("mesh", "points", "all"), default="all",
                    help="run only the mesh rows (with Open3D) or only the Gaussian rows")
    ap.add_argument("--compiled", action="store_true",
                    help="also time the soft case with the torch.compile'd kernels")
    args = ap.parse_args()
    do_mesh = args.only in ("mesh", "all")
    do_points = args.only in ("points", "all")
    torch.set_num_threads(args.threads)
    set_backend("native")  # the default rows: the default backend even with TORCHCAM3D_COMPILE=1
    from torchcam3d import native_status

    print(f"native kernels: {native_status()}")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, load average {load} "
          "(shared CPU: absolute times are noisy, ratios are taken in this run)")
    unit = matmul_unit()
    print(f"unit: one 2048^3 float32 matmul = {unit * 1e3:.1f} ms")
    verts, faces = bunny()
    # Open3D with the same number of threads as torch (the fair same-run reference), and with
    # its automatic thread count (all cores) for information
    o3d = o3d_auto = None
    rows = []
    if do_mesh:
        cast = open3d_caster(verts, faces, camera(256), args.threads)
        cast_auto = open3d_caster(verts, faces, camera(256))
        cases = [("hard", hard_fn(verts, faces, 256)), ("soft", soft_fn(verts, faces, 256)),
                 ("hard eager", with_backend("eager", hard_fn(verts, faces, 256))),
                 ("soft eager", with_backend("eager", soft_fn(verts, faces, 256)))]
        t0 = time.perf_counter()
        cases[1][1]()
        print(f"default path: first soft fwd+bwd call in this process {time.perf_counter() - t0:.2f} s")
        if args.compiled:
            t0 = time.perf_counter()
            with_compiled(soft_fn(verts, faces, 256))()
            print(f"compiled kernels: first call (compilation or disk cache) "
                  f"{time.perf_counter() - t0:.1f} s")
            cases.append(("soft compiled", with_compiled(soft_fn(verts, faces, 256))))
        for _, fn in cases:  # warm-up
            fn()
        if cast:
            # Open3D's call takes a few ms: three per round, so its minimum is as settled
            cases += [(f"o3d{i}", cast) for i in range(3)] + [("o3d auto", cast_auto)]
        t = interleaved(cases, 7)
        if cast:
            o3d = min(t[f"o3d{i}"][0] for i in range(3))
            o3d_cpu = min(t[f"o3d{i}"][1] for i in range(3))
            o3d_auto = t["o3d auto"][0]
        rows.append(("bunny 256 hard K=1 forward", *t["hard"], "<= 10x Open3D"))
        rows.append(("bunny 256 soft K=8 sigma=1e-4 NDC^2 fwd+bwd", *t["soft"], "<= 50x Open3D"))
        rows.append(("  hard, eager (PyTorch kernels only)", *t["hard eager"], "<= 10x Open3D"))
        rows.append(("  soft, eager (PyTorch kernels only)", *t["soft eager"], "<= 50x Open3D"))
        if args.compiled:
            rows.append(("  same, compiled kernels", *t["soft compiled"], "<= 50x Open3D"))
        ref = (f"{o3d * 1e3:.1f} ms with {args.threads} thread(s) (CPU time {o3d_cpu * 1e3:.1f} ms), "
               f"{o3d_auto * 1e3:.1f} ms with automatic threads" if o3d else "open3d not installed")
        print(f"\nOpen3D Embree ray casting, bunny 256x256: {ref}")
        print("(7 rounds, each running every case once and Open3D three times; minima shown)")
    if do_points:
        rows.append(("100k Gaussians 256 fwd+bwd", splat(100_000, 256, 5), LAST_CPU[0], "<= 0.6 s"))
        t = splat(100_000, 256, 5, min_transmittance=1e-4)  # 3DGS's early termination
        rows.append(("  same, min_transmittance=1e-4 (3DGS)", t, LAST_CPU[0], "<= 0.6 s"))
    for name, t, cpu, target in rows:
        ratio = (f"{t / o3d:6.1f}x Open3D ({t / o3d_auto:.1f}x auto-threaded; CPU time "
                 f"{cpu * 1e3:.1f} ms = {cpu / o3d_cpu:.1f}x Open3D's)"
                 if o3d and ("bunny" in name or "compiled" in name or "eager" in name)
                 else f"(CPU time {cpu * 1e3:.1f} ms)")
        print(f"{name:46s} {t * 1e3:9.1f} ms  {t / unit:7.1f} matmuls  {ratio}  (target {target})")
    print("PyTorch3D CPU (issue 3, not run): hard 256 = 22 s; 100k points = 12 s = ~170 matmuls")
    if args.quick:
        return
    if do_mesh:
        print("\nimage size (bunny, 69,451 faces):")
        print(f"{'size':>6s} {'hard fwd ms':>12s} {'soft fwd+bwd ms':>16s}")
        for size in (128, 256, 512):
            print(f"{size:6d} {hard(verts, faces, size, 2) * 1e3:12.1f} "
                  f"{soft(verts, faces, size, 1) * 1e3:16.1f}")
        print("\nface count (256x256, vertex-clustering decimation of the bunny):")
        print(f"{'faces':>8s} {'hard fwd ms':>12s} {'soft fwd+bwd ms':>16s}")
        for cell in (0.08, 0.04, 0.02, None):
            v, f = (verts, faces) if cell is None else decimate(verts, faces, cell)
            print(f"{f.shape[0]:8d} {hard(v, f, 256, 2) * 1e3:12.1f} {soft(v, f, 256, 1) * 1e3:16.1f}")
    if do_points:
        print("\nimage size (100k Gaussians, fwd+bwd):")
        for size in (128, 256, 512):
            print(f"{size:6d} {splat(100_000, size, 1) * 1e3:10.1f} ms")
        print("\nGaussian count (256x256, fwd+bwd):")
        for n in (10_000, 30_000, 100_000, 300_000):
            t = splat(n, 256, 1)
            print(f"{n:8d} {t * 1e3:10.1f} ms {t / unit:7.1f} matmuls")
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
