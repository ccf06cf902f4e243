"""Plain pure-torch formulas the tests compare the fast Lie-group kernels against.

Written for reading, not speed: matrices built with ``so3_hat`` and matrix products, the
coefficients of :mod:`._coefficients` (tested on their own against mpmath), autograd for every
derivative.  The fused kernels of :mod:`._fast`, the composable paths of :mod:`.so3` and the
host-side Rodrigues of :func:`torchcam3d.geometry._common.rodrigues_host` must agree with these
to rounding.
"""

from __future__ import annotations

import torch

from ._coefficients import coefficients
from .so3 import so3_hat

__all__ = ["so3_exp"]


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula ``R = I + A K + B K^2``, ``K = hat(omega)``, ``(..., 3) -> (..., 3, 3)``.

    Examples:
        >>> so3_exp(torch.zeros(3))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    K = so3_hat(omega)
    A, B = coefficients("A B", (omega * omega).sum(-1))
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + A[..., None, None] * K + B[..., None, None] * (K @ K)
