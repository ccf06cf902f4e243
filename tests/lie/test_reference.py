"""Every SO(3) exponential code path agrees with the plain formula of lie/_reference.py, and
the host-float coefficients with the tensor ones (one recipe, lie/_coefficients.py)."""

from __future__ import annotations

import math

import pytest
import torch

from torchcam3d.geometry._common import rodrigues_host
from torchcam3d.lie import _reference as ref
from torchcam3d.lie._coefficients import coefficients, host_coefficients
from torchcam3d.lie.so3 import _so3_exp_composable, so3_exp

F64 = torch.float64
ANGLES = [0.0, 1e-9, 1e-4, 9.99e-3, 1.001e-2, 0.3, 0.999, 1.001, 2.0, math.pi - 1e-6, math.pi]
NAMES = "A B C D dA dB dC E Hc Hs"


def _rotvecs(dtype=F64):
    g = torch.Generator().manual_seed(5)
    axes = torch.nn.functional.normalize(torch.randn(len(ANGLES), 3, generator=g, dtype=F64), dim=-1)
    return (axes * torch.tensor(ANGLES, dtype=F64)[:, None]).to(dtype)


@pytest.mark.parametrize("dtype", [torch.float32, F64], ids=["float32", "float64"])
def test_fused_and_composable_exp_match_reference(dtype):
    w = _rotvecs(dtype)
    atol = 4e-15 if dtype == F64 else 4e-7
    torch.testing.assert_close(so3_exp(w), ref.so3_exp(w), rtol=0, atol=atol)
    torch.testing.assert_close(_so3_exp_composable(w), ref.so3_exp(w), rtol=0, atol=atol)


def test_host_rodrigues_matches_reference():
    w = _rotvecs()
    host = torch.tensor([rodrigues_host(v) for v in w.tolist()], dtype=F64)
    torch.testing.assert_close(host, ref.so3_exp(w), rtol=0, atol=4e-15)


def test_host_coefficients_match_tensor_coefficients():
    theta2 = [a * a for a in ANGLES] + [0.5e-4, 1.5e-4, 0.99, 1.01, 4.0]
    tensor = torch.stack(coefficients(NAMES, torch.tensor(theta2, dtype=F64)), -1)
    host = torch.tensor([host_coefficients(NAMES, t) for t in theta2], dtype=F64)
    torch.testing.assert_close(host, tensor, rtol=1e-15, atol=0)
