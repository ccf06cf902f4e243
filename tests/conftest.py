"""Shared fixtures: ``dtype`` (float32, float64), ``device`` (cpu, plus cuda when present),
``generator``, ``compiled_eagerly`` and ``native_backend``."""

from __future__ import annotations

import os

import pytest
import torch

# Keep the suite predictable on the 2-core machines: tests do not need many threads.
torch.set_num_threads(int(os.environ.get("TORCHCAM3D_TEST_THREADS", "2")))

_DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture(params=_DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(0)


@pytest.fixture
def compiled_eagerly(monkeypatch):
    """The kernels of the ``"compiled"`` backend with :func:`torch.compile` replaced by the
    identity (no compiler needed): returns a function that enters the backend, e.g.
    ``with compiled_eagerly(): ...``."""
    import torchcam3d as tc
    from torchcam3d.cameras import _kernels

    monkeypatch.setattr(_kernels, "_COMPILED", {})
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: fn)
    return lambda: tc.set_backend("compiled")


@pytest.fixture
def native_backend():
    """The native backend for one test, whatever ``TORCHCAM3D_BACKEND`` says (the tests that
    compare the native kernels with the eager ones)."""
    import torchcam3d as tc

    with tc.set_backend("native"):
        yield
