"""Shared fixtures: ``dtype`` (float32, float64) and ``device`` (cpu, plus cuda when present)."""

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
