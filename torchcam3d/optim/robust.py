"""Robust loss functions on *squared* residuals, for IRLS inside least-squares solvers.

Every loss is a function ``rho(s)`` of the squared residual norm ``s = ||r||^2 >= 0`` (the
convention of Ceres Solver and Triggs et al., "Bundle Adjustment: A Modern Synthesis", 2000,
section 6.8).  All losses are normalised so that ``rho(s) ~ s`` for small ``s``: the robust
cost ``0.5 * sum_i rho(s_i)`` coincides with the ordinary least-squares cost ``0.5 * sum_i s_i``
on inliers.  ``scale`` (``c``, in the units of the residual, e.g. pixels) is the residual norm
where the loss starts to discount a residual.

Iteratively reweighted least squares (IRLS): the gradient of ``0.5 * rho(||r||^2)`` is
``rho'(s) * J^T r``, so one Gauss-Newton step on the robust cost is a weighted least-squares
step with per-residual-block weight ``w = rho'(s)`` (returned by :meth:`RobustLoss.weight`).
Multiply each residual block's rows of ``J`` and ``r`` by ``sqrt(w)``, or form
``J^T W J`` and ``J^T W r``.

=========  ==============================================  ==============================
kind       rho(s)                                          weight rho'(s)
=========  ==============================================  ==============================
"l2"       s                                               1
"huber"    s if s <= c^2 else 2 c sqrt(s) - c^2            1 if s <= c^2 else c / sqrt(s)
"cauchy"   c^2 log(1 + s / c^2)                            1 / (1 + s / c^2)
"tukey"    c^2/3 (1 - (1 - s/c^2)^3) if s <= c^2 else c^2/3  (1 - s/c^2)^2 if s <= c^2 else 0
=========  ==============================================  ==============================

Public API:

* :func:`robust_weights` ``(residual_sq, kind, scale) -> weights`` (same shape),
* :func:`robust_rho` ``(residual_sq, kind, scale) -> rho`` (same shape),
* :func:`get_loss` ``(kind, scale) -> RobustLoss``; classes :class:`L2Loss`,
  :class:`HuberLoss`, :class:`CauchyLoss`, :class:`TukeyLoss`, each with ``rho(s)`` and
  ``weight(s)``.

All functions are elementwise, keep dtype and device, and are differentiable (the square
root in Huber is guarded with a double ``where``: its unused branch sees a safe input).

Examples:
    >>> import torch
    >>> s = torch.tensor([0.25, 4.0, 100.0], dtype=torch.float64)
    >>> robust_weights(s, "huber", 1.0).tolist()
    [1.0, 0.5, 0.1]
    >>> HuberLoss(1.0).rho(s).tolist()
    [0.25, 3.0, 19.0]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch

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


def _check_scale(scale: float) -> float:
    scale = float(scale)
    if not (scale > 0.0) or scale == float("inf"):
        raise ValueError(f"robust loss scale must be positive and finite, got {scale}")
    return scale


def _check_s(s: torch.Tensor) -> torch.Tensor:
    if not isinstance(s, torch.Tensor):
        raise TypeError(f"residual_sq must be a torch.Tensor, got {type(s).__name__}")
    if not s.is_floating_point():
        raise TypeError(f"residual_sq must have a floating-point dtype, got {s.dtype}")
    return s


@dataclass(frozen=True)
class RobustLoss:
    """Base class: ``rho(s)`` and ``weight(s) = rho'(s)`` of the squared residual ``s``.

    Attributes:
        scale: residual norm ``c`` (units of the residual, e.g. pixels) where the loss starts
            discounting; ignored by :class:`L2Loss`.
        redescending: class attribute, True when the weight falls to zero for large residuals
            (the loss is then not convex and needs a start near the solution).
    """

    scale: float = 1.0
    redescending: ClassVar[bool] = False

    def __post_init__(self) -> None:
        _check_scale(self.scale)

    def rho(self, s: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        """Loss value for squared residuals ``s`` (any shape) -> same shape."""
        raise NotImplementedError

    def weight(self, s: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        """IRLS weight ``rho'(s)`` for squared residuals ``s`` (any shape) -> same shape."""
        raise NotImplementedError


@dataclass(frozen=True)
class L2Loss(RobustLoss):
    """Plain least squares: ``rho(s) = s``, ``weight = 1``.

    Examples:
        >>> L2Loss().weight(torch.tensor([9.0])).tolist()
        [1.0]
    """

    def rho(self, s: torch.Tensor) -> torch.Tensor:
        return _check_s(s).clone()

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        return torch.ones_like(_check_s(s))


@dataclass(frozen=True)
class HuberLoss(RobustLoss):
    """Huber loss: quadratic up to ``|r| = scale``, linear beyond.

    Examples:
        >>> HuberLoss(2.0).weight(torch.tensor([1.0, 16.0])).tolist()
        [1.0, 0.5]
    """

    def _split(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c2 = self.scale * self.scale
        inlier = s <= c2
        # Double where: sqrt is evaluated only where s > c^2 > 0 (safe input elsewhere).
        root = torch.sqrt(torch.where(inlier, torch.full_like(s, c2), s))
        return inlier, root

    def rho(self, s: torch.Tensor) -> torch.Tensor:
        s = _check_s(s)
        inlier, root = self._split(s)
        c = self.scale
        return torch.where(inlier, s, 2.0 * c * root - c * c)

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        s = _check_s(s)
        inlier, root = self._split(s)
        return torch.where(inlier, torch.ones_like(s), self.scale / root)


@dataclass(frozen=True)
class CauchyLoss(RobustLoss):
    """Cauchy (Lorentzian) loss ``c^2 log(1 + s / c^2)``.

    Examples:
        >>> CauchyLoss(1.0).weight(torch.tensor([0.0, 1.0, 3.0])).tolist()
        [1.0, 0.5, 0.25]
    """

    def rho(self, s: torch.Tensor) -> torch.Tensor:
        c2 = self.scale * self.scale
        return c2 * torch.log1p(_check_s(s) / c2)

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        c2 = self.scale * self.scale
        return 1.0 / (1.0 + _check_s(s) / c2)


@dataclass(frozen=True)
class TukeyLoss(RobustLoss):
    """Tukey's biweight: redescending, residuals beyond ``scale`` get zero weight.

    Examples:
        >>> TukeyLoss(2.0).weight(torch.tensor([0.0, 2.0, 5.0])).tolist()
        [1.0, 0.25, 0.0]
    """

    redescending: ClassVar[bool] = True

    def rho(self, s: torch.Tensor) -> torch.Tensor:
        s = _check_s(s)
        c2 = self.scale * self.scale
        u = torch.clamp(1.0 - s / c2, min=0.0)
        return (c2 / 3.0) * (1.0 - u * u * u)

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        s = _check_s(s)
        c2 = self.scale * self.scale
        u = torch.clamp(1.0 - s / c2, min=0.0)
        return u * u


_LOSSES: dict[str, type[RobustLoss]] = {
    "l2": L2Loss,
    "huber": HuberLoss,
    "cauchy": CauchyLoss,
    "tukey": TukeyLoss,
}
ROBUST_KINDS: tuple[str, ...] = tuple(_LOSSES)
"""Names accepted by :func:`get_loss`, :func:`robust_rho` and :func:`robust_weights`."""


def get_loss(kind: str | RobustLoss | None, scale: float = 1.0) -> RobustLoss:
    """Return the loss object for ``kind`` ("l2", "huber", "cauchy", "tukey"; ``None`` = "l2").

    A :class:`RobustLoss` instance is returned unchanged (its own scale wins).

    Raises:
        ValueError: unknown ``kind`` or non-positive ``scale``.

    Examples:
        >>> get_loss("cauchy", 2.0)
        CauchyLoss(scale=2.0)
    """
    if isinstance(kind, RobustLoss):
        return kind
    if kind is None:
        kind = "l2"
    key = str(kind).lower()
    if key not in _LOSSES:
        raise ValueError(f"unknown robust loss {kind!r}; expected one of {ROBUST_KINDS}")
    return _LOSSES[key](scale=_check_scale(scale))


def robust_weights(
    residual_sq: torch.Tensor, kind: str | RobustLoss | None = "huber", scale: float = 1.0
) -> torch.Tensor:
    """IRLS weights ``rho'(s)`` for squared residual norms.

    Args:
        residual_sq: ``(...)`` squared residual norms ``s = ||r||^2`` (e.g. squared pixel
            reprojection errors), non-negative.
        kind: "l2", "huber", "cauchy", "tukey" or a :class:`RobustLoss`.
        scale: residual norm ``c`` (same unit as ``r``) where down-weighting starts.

    Returns:
        ``(...)`` weights in ``[0, 1]``, same dtype and device.

    Examples:
        >>> robust_weights(torch.tensor([0.0, 3.0]), "cauchy", 1.0).tolist()
        [1.0, 0.25]
    """
    return get_loss(kind, scale).weight(residual_sq)


def robust_rho(
    residual_sq: torch.Tensor, kind: str | RobustLoss | None = "huber", scale: float = 1.0
) -> torch.Tensor:
    """Robust loss values ``rho(s)`` for squared residual norms (see :func:`robust_weights`).

    Examples:
        >>> robust_rho(torch.tensor([4.0]), "tukey", 1.0).tolist()
        [0.3333333432674408]
    """
    return get_loss(kind, scale).rho(residual_sq)
