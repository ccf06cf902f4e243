"""Speed of ``so3_exp`` / ``se3_exp`` (tangent vectors -> matrices) against kornia and pypose.

All peers run in the same process, on the same inputs, interleaved, and the best of ``repeats``
runs is reported, so the ratios are meaningful on a shared machine; absolute times are printed
with the thread count.  The memory-bandwidth reference is the time to ``clone`` the input and to
``clone`` a tensor the size of the output (the hardware floor for writing the result).

Usage::

    python benchmarks/bench_lie.py [--n 1000000] [--threads 2] [--repeats 3]

``run(n=...)`` returns the results as a list of dicts (used by ``bench_cameras.py``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from torchcam3d.lie import se3_exp, so3_exp


def _peers() -> dict[str, dict[str, Callable[[torch.Tensor], torch.Tensor]]]:
    peers: dict[str, dict[str, Callable]] = {"so3_exp": {}, "se3_exp": {}}
    peers["so3_exp"]["torchcam3d"] = so3_exp
    peers["se3_exp"]["torchcam3d"] = se3_exp
    try:
        from kornia.geometry.conversions import axis_angle_to_rotation_matrix
        from kornia.geometry.liegroup import Se3, So3

        peers["so3_exp"]["kornia axis_angle_to_rotation_matrix"] = axis_angle_to_rotation_matrix
        peers["so3_exp"]["kornia So3.exp().matrix()"] = lambda w: So3.exp(w).matrix()
        peers["se3_exp"]["kornia Se3.exp().matrix()"] = lambda xi: Se3.exp(xi).matrix()
    except ImportError:  # pragma: no cover - kornia is a runtime dependency
        pass
    try:
        import pypose as pp

        peers["so3_exp"]["pypose so3().Exp().matrix()"] = lambda w: pp.so3(w).Exp().matrix()
        peers["se3_exp"]["pypose se3().Exp().matrix()"] = lambda xi: pp.se3(xi).Exp().matrix()
    except ImportError:
        pass
    return peers


def _time(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _forward(f, x):
    return lambda: f(x)


def _forward_backward(f, x, grad_out):
    def go():
        xx = x.detach().requires_grad_(True)
        f(xx).backward(grad_out)
    return go


def run(
    n: int = 1_000_000,
    *,
    threads: int | None = 2,
    repeats: int = 3,
    dtype: torch.dtype = torch.float32,
    verbose: bool = True,
) -> list[dict]:
    """Time the peers on ``n`` random tangent vectors; returns one dict per (op, impl, mode).

    Each dict has ``op``, ``impl``, ``mode`` (``"forward"`` / ``"forward+backward"``),
    ``seconds`` (best of ``repeats``), ``ratio`` (peer time / torchcam3d time, > 1 means
    torchcam3d is faster) and ``max_abs_diff`` (largest deviation from torchcam3d's matrices).
    """
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        results = _run(n, repeats, dtype)
    finally:
        torch.set_num_threads(previous_threads)
    if verbose:
        _print(results, n, dtype, threads or previous_threads)
    return results


def _run(n: int, repeats: int, dtype: torch.dtype) -> list[dict]:
    g = torch.Generator().manual_seed(0)
    inputs = {
        "so3_exp": torch.randn(n, 3, generator=g, dtype=dtype),
        "se3_exp": torch.randn(n, 6, generator=g, dtype=dtype),
    }
    results: list[dict] = []
    for op, impls in _peers().items():
        x = inputs[op]
        ours = impls["torchcam3d"](x)
        grad_out = torch.randn(ours.shape, generator=g, dtype=dtype)
        diffs = {name: float((f(x) - ours).detach().abs().max()) for name, f in impls.items()}
        best = {(name, mode): float("inf") for name in impls for mode in ("forward", "forward+backward")}
        best.update({("clone input", "reference"): float("inf"), ("clone output", "reference"): float("inf")})
        for _ in range(repeats):  # interleave the peers so load spikes hit all of them
            for name, f in impls.items():
                best[name, "forward"] = min(best[name, "forward"], _time(_forward(f, x)))
                fb = _forward_backward(f, x, grad_out)
                best[name, "forward+backward"] = min(best[name, "forward+backward"], _time(fb))
            best["clone input", "reference"] = min(best["clone input", "reference"], _time(x.clone))
            best["clone output", "reference"] = min(best["clone output", "reference"], _time(ours.clone))
        for (name, mode), sec in best.items():
            base = best["torchcam3d", mode] if mode != "reference" else best["torchcam3d", "forward"]
            results.append({
                "op": op, "impl": name, "mode": mode, "seconds": sec,
                "ratio": sec / base if mode != "reference" else base / sec,
                "max_abs_diff": diffs.get(name, 0.0),
            })
    return results


def _print(results: list[dict], n: int, dtype: torch.dtype, threads: int) -> None:
    print(f"bench_lie: n={n:,}, dtype={dtype}, torch {torch.__version__}, "
          f"threads={threads} (best of repeats; ratio = peer / torchcam3d)")
    for op in ("so3_exp", "se3_exp"):
        print(f"\n{op}")
        print(f"  {'implementation':<38} {'mode':<17} {'ms':>9} {'ratio':>8} {'max|diff|':>10}")
        for r in results:
            if r["op"] != op:
                continue
            if r["mode"] == "reference":
                note = f"{r['ratio']:7.1f}x  (torchcam3d forward / this)"
                print(f"  {r['impl']:<38} {'bandwidth ref':<17} {r['seconds'] * 1e3:9.2f} {note}")
            else:
                print(f"  {r['impl']:<38} {r['mode']:<17} {r['seconds'] * 1e3:9.2f} "
                      f"{r['ratio']:7.2f}x {r['max_abs_diff']:10.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    run(args.n, threads=args.threads, repeats=args.repeats)


if __name__ == "__main__":
    main()
