"""Per-dtype series thresholds and "safe where" helpers.

Every closed-form Lie-group coefficient such as ``sin(t)/t`` has a removable singularity at
``t = 0``.  We evaluate a truncated Taylor series below a threshold on ``t**2`` and the closed
form above it.  Two rules:

* The threshold is chosen per dtype so that the truncation error of the series at the switch is
  below the dtype's resolution; it is *not* ``finfo.eps``.  With series kept to the ``t**4``
  term, the first omitted term is ``O(t**6)`` with a coefficient below ``1/5040``; we need
  ``t**6 / 5040 < eps``, i.e. ``t**2 < (5040 eps)**(1/3)``, and we take a safety factor of ~4
  below that.  For float64 this gives ``1e-4``, for float32 ``1e-2``, for float16/bfloat16
  ``1e-1``.
* "Double where": the branch that is *not* used is evaluated at a safe input, so that neither
  its value nor its gradient can be NaN/inf (``torch.where`` back-propagates ``0 * nan = nan``
  otherwise).
"""

from __future__ import annotations

import torch

__all__ = ["series_threshold", "safe_where_small", "near_zero_threshold"]

_SERIES_THETA2 = {
    torch.float64: 1e-4,
    torch.float32: 1e-2,
    torch.float16: 1e-1,
    torch.bfloat16: 1e-1,
}


def series_threshold(dtype: torch.dtype) -> float:
    """Threshold on ``theta**2`` below which Taylor series replace closed forms.

    Examples:
        >>> series_threshold(torch.float64)
        0.0001
    """
    try:
        return _SERIES_THETA2[dtype]
    except KeyError:
        raise TypeError(f"unsupported floating dtype {dtype}") from None


def near_zero_threshold(dtype: torch.dtype) -> float:
    """A tiny positive number for ``x > tiny`` tests, well above the dtype's underflow.

    Used to detect exactly-zero norms (for instance an exactly zero rotation axis), never as a
    denominator offset.
    """
    return float(torch.finfo(dtype).tiny) ** 0.5


def safe_where_small(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split ``theta2`` into a boolean ``small`` mask and a safe ``theta2`` for closed forms.

    Returns:
        ``(small, theta2_safe)``: ``small`` is ``theta2 < series_threshold``; ``theta2_safe``
        equals ``theta2`` where the closed form is used and 1 elsewhere, so the closed-form
        branch can be evaluated (and differentiated) everywhere without NaN.

    Examples:
        >>> small, safe = safe_where_small(torch.tensor([0.0, 4.0], dtype=torch.float64))
        >>> small.tolist(), safe.tolist()
        ([True, False], [1.0, 4.0])
    """
    small = theta2 < series_threshold(theta2.dtype)
    return small, torch.where(small, torch.ones_like(theta2), theta2)
