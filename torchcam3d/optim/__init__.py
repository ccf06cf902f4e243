"""torchcam3d.optim: robust losses, a batched Levenberg-Marquardt / Gauss-Newton solver and
sparse bundle adjustment (Schur complement on the point blocks).

Synthetic bundle-adjustment problems for tests and benchmarks are in
:mod:`torchcam3d.optim.ba_problems` (not part of this package's names).
"""

from .bundle import BundleAdjustConfig, BundleAdjustReport, BundleAdjustResult, bundle_adjust
from .lm import LMConfig, LMReport, LMResult, levenberg_marquardt, retract, tangent_dim
from .robust import (
    ROBUST_KINDS,
    CauchyLoss,
    HuberLoss,
    L2Loss,
    RobustLoss,
    TukeyLoss,
    get_loss,
    robust_rho,
    robust_weights,
)

__all__ = [
    "bundle_adjust",
    "BundleAdjustConfig",
    "BundleAdjustReport",
    "BundleAdjustResult",
    "LMConfig",
    "LMReport",
    "LMResult",
    "levenberg_marquardt",
    "retract",
    "tangent_dim",
    "RobustLoss",
    "L2Loss",
    "HuberLoss",
    "CauchyLoss",
    "TukeyLoss",
    "ROBUST_KINDS",
    "get_loss",
    "robust_rho",
    "robust_weights",
]
