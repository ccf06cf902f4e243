"""Shared sample points for the Lie-group tests: random, identity, tiny, thresholds, near pi."""

from __future__ import annotations

import math

import torch

from torchcam3d._numerics import series_threshold

BATCH_SHAPES = [(), (1,), (3, 1, 2, 1)]

# Series thresholds are on theta^2 (exp, Jacobians) and on s^2 = sin^2(theta / 2) (so3_log).
_T = math.sqrt(series_threshold(torch.float64))
_T_LOG = 2 * math.asin(_T)

#: (name, angle) pairs covering every special region of SO(3) in float64.
HARD_ANGLES = [
    ("zero", 0.0),
    ("1e-7", 1e-7),
    ("below_threshold", _T * 0.99),
    ("above_threshold", _T * 1.01),
    ("below_log_threshold", _T_LOG * 0.99),
    ("above_log_threshold", _T_LOG * 1.01),
    ("one", 1.0),
    ("pi_minus_1e-6", math.pi - 1e-6),
]


def unit_axis(generator: torch.Generator, shape=(), dtype=torch.float64) -> torch.Tensor:
    a = torch.randn(*shape, 3, generator=generator, dtype=dtype)
    return a / a.norm(dim=-1, keepdim=True)


def rotvec(angle: float, generator: torch.Generator, n: int = 2, dtype=torch.float64):
    """``n`` rotation vectors of the given angle about random axes."""
    return unit_axis(generator, (n,), dtype) * angle


def twist(angle: float, generator: torch.Generator, n: int = 2, dtype=torch.float64):
    """``n`` twists ``(rho, omega)`` with ``|omega| = angle``."""
    rho = torch.randn(n, 3, generator=generator, dtype=dtype)
    return torch.cat((rho, rotvec(angle, generator, n, dtype)), dim=-1)

#: The angles that matter for exp and the Jacobians (the log thresholds do not apply to them).
EXP_HARD_ANGLES = [(n, a) for n, a in HARD_ANGLES if "log" not in n]
