"""The native kernels' build, cache and fallback (torchcam3d/_native.py) and the backend switch.

The kernels' results are tested against the PyTorch kernels where they are used
(tests/cameras/test_planar.py runs the unprojection tests on both backends); here: a build
lands in the cache and is reused, a missing compiler or an unusable cache falls back to the
PyTorch kernel with the same results, the threads split the work without changing it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

import torchcam3d as tc
from torchcam3d import _native
from torchcam3d.cameras import PinholeCamera

_PROBE = """
import json, torch, torchcam3d as tc
from torchcam3d.cameras import PinholeCamera
g = torch.Generator().manual_seed(0)
K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
cam = PinholeCamera(K=K, height=480, width=640, distortion=torch.tensor([0.1, -0.05, 1e-3, 2e-3, 0.01]))
pixels, depth = torch.rand(2000, 2, generator=g) * 600, torch.full((2000,), 2.0)
with torch.no_grad():
    world = cam.unproject(pixels, depth)
    with tc.set_backend("eager"):
        eager = cam.unproject(pixels, depth)
print(json.dumps({"status": tc.native_status()["unproject"], "backend": tc.get_backend(),
                  "diff": float((world - eager).abs().max())}))
"""


def _probe(env_extra: dict, tmp_path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "TORCHCAM3D_BACKEND")}
    env.setdefault("TORCHCAM3D_CACHE_DIR", str(tmp_path / "cache"))
    env.update(env_extra)
    run = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


needs_compiler = pytest.mark.skipif(_native._compiler() is None, reason="needs a C compiler")


@needs_compiler
def test_build_lands_in_the_cache_and_is_reused(tmp_path):
    first = _probe({}, tmp_path)
    assert first["status"].startswith("built ") and first["backend"] == "native"
    built = list((tmp_path / "cache").glob("unproject-*.so"))
    assert len(built) == 1 and str(built[0]) in first["status"]
    second = _probe({}, tmp_path)
    assert second["status"] == f"loaded from {built[0]}"
    assert first["diff"] < 1e-4 and second["diff"] < 1e-4  # pixels up to 600: float32 rounding
    # the status call builds the other kernels too: one library per source, no temporary files
    left = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert [n.split("-")[0] for n in left] == sorted(_native._SOURCES)
    assert all(re.fullmatch(r"[a-z_]+-[0-9a-f]{16}\.so", n) for n in left)


def test_without_a_compiler_the_pytorch_kernel_runs(tmp_path):
    out = _probe({"CC": str(tmp_path / "no-such-compiler")}, tmp_path)
    assert out["status"].startswith("no C compiler found") and out["diff"] == 0.0


def test_an_unusable_cache_falls_back(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    out = _probe({"TORCHCAM3D_CACHE_DIR": str(blocker / "cache")}, tmp_path)
    assert out["status"].startswith(("cache directory unusable", "no C compiler"))
    assert out["diff"] == 0.0


@needs_compiler
def test_a_failing_build_falls_back(tmp_path):
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fakecc: error: nothing works' >&2\nexit 1\n")
    fake.chmod(0o755)
    out = _probe({"CC": str(fake)}, tmp_path)
    assert out["status"].startswith("build failed") and "nothing works" in out["status"]
    assert out["diff"] == 0.0


def test_backend_from_the_environment(tmp_path):
    assert _probe({"TORCHCAM3D_BACKEND": "eager"}, tmp_path)["backend"] == "eager"
    env = {**os.environ, "TORCHCAM3D_BACKEND": "fast"}
    run = subprocess.run([sys.executable, "-c", "import torchcam3d as tc; tc.get_backend()"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode != 0 and "TORCHCAM3D_BACKEND must be one of" in run.stderr


def test_status_names_every_kernel():
    status = tc.native_status()
    assert set(status) == {"unproject", "mesh_select", "geometry", "schur", "ba", "feature_grid"}
    for message in status.values():
        assert message.startswith(("built ", "loaded from ", "no C compiler",
                                   "not built on Windows", "build failed",
                                   "cache directory unusable", "could not load"))


@pytest.mark.skipif(_native.load("unproject") is None, reason="native kernel unavailable")
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_threads_split_the_work_without_changing_it(generator, threads):
    n, p = 2, 3 * _native.MIN_PER_THREAD + 17
    K = torch.tensor([[300.0, 0, 160], [0, 310, 120], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K.expand(n, 3, 3), height=240, width=320,
                        distortion=torch.tensor([[-0.3, 0.1, 1e-3, -2e-3, 0.02]] * n,
                                                dtype=torch.float64))
    pixels = torch.rand(n, p, 2, generator=generator, dtype=torch.float64) * 400 - 40
    depth = 1 + torch.rand(n, p, generator=generator, dtype=torch.float64)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        with torch.no_grad():
            one = cam.unproject(pixels, depth, return_valid=True)
        torch.set_num_threads(threads)
        assert _native.thread_count(n * p) == min(threads, 6)
        with torch.no_grad():
            many = cam.unproject(pixels, depth, return_valid=True)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one[0], many[0]) and torch.equal(one[1], many[1])


def test_parallel_ranges_cover_the_range_and_reraise():
    seen = []
    out = _native.parallel_ranges(lambda s, e: seen.append((s, e)) or e - s, 10, 3)
    assert sorted(seen) == [(0, 3), (3, 6), (6, 10)] and out == [3, 3, 4]
    assert _native.parallel_ranges(lambda s, e: e - s, 2, 8) == [1, 1]  # at most one per item

    def boom(s, e):
        if s > 0:
            raise RuntimeError("worker failed")
        return 0

    with pytest.raises(RuntimeError, match="worker failed"):
        _native.parallel_ranges(boom, 10, 2)


def test_parallel_ranges_hand_out_pieces_to_free_threads():
    # piece 0 holds its thread; the other thread must take every other piece meanwhile
    ran = {}

    def fn(s, e):
        if s == 0:
            time.sleep(0.3)
        ran[s] = threading.get_ident()
        return (s, e)

    out = _native.parallel_ranges(fn, 12, 2, pieces=6)
    assert out == [(0, 2), (2, 4), (4, 6), (6, 8), (8, 10), (10, 12)]  # in range order
    held = ran[0]
    assert [s for s, t in ran.items() if t == held] == [0]
    assert _native.parallel_ranges(lambda s, e: e - s, 5, 2, pieces=50) == [1] * 5


def test_set_backend_refuses_unknown_names_and_scopes():
    before = tc.get_backend()
    with pytest.raises(ValueError, match="backend must be one of"):
        tc.set_backend("fast")
    assert tc.get_backend() == before  # a refused name changes nothing
    with tc.set_backend("eager"):
        assert tc.get_backend() == "eager"
        with tc.set_backend("native"):
            assert tc.get_backend() == "native"
        assert tc.get_backend() == "eager"
    assert tc.get_backend() == before


@needs_compiler
def test_a_changed_header_rebuilds(tmp_path, monkeypatch):
    """The cache key covers the headers next to a source (brown_conrady.h, shared by
    unproject.c and ba.c): editing one builds a new library."""
    src = tmp_path / "src"
    src.mkdir()
    csrc = Path(_native.__file__).parent / "_csrc"
    for name in ("ba.c", "brown_conrady.h"):
        shutil.copy(csrc / name, src / name)
    monkeypatch.setenv("TORCHCAM3D_CACHE_DIR", str(tmp_path / "cache"))
    first, message = _native._build("ba", src / "ba.c", [])
    assert first is not None and message.startswith("built ")
    again, message = _native._build("ba", src / "ba.c", [])
    assert again == first and message.startswith("loaded from ")
    with open(src / "brown_conrady.h", "a") as f:
        f.write("/* edited */\n")
    edited, message = _native._build("ba", src / "ba.c", [])
    assert edited is not None and edited != first and message.startswith("built ")
