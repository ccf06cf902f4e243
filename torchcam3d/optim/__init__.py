"""torchcam3d.optim: robust losses and a batched Levenberg-Marquardt / Gauss-Newton solver."""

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
