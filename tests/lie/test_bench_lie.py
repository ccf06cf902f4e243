"""Smoke test of benchmarks/bench_lie.py: it runs, and every peer computes the same matrices."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch


def _load():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_lie.py"
    spec = importlib.util.spec_from_file_location("bench_lie", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_lie_runs_and_peers_agree():
    threads = torch.get_num_threads()
    results = _load().run(n=500, repeats=1, verbose=False)
    assert torch.get_num_threads() == threads  # the benchmark restores the thread count
    ops = {r["op"] for r in results}
    assert ops == {"so3_exp", "se3_exp"}
    for r in results:
        assert r["seconds"] > 0
        assert r["max_abs_diff"] < 1e-5, r
