"""torchcam3d.optim: robust losses and a batched Levenberg-Marquardt / Gauss-Newton solver."""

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
