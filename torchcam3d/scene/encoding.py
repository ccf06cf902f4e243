"""BARF's coarse-to-fine positional encoding.

Positional encoding (NeRF, BARF eq. 2): for every input coordinate ``x``,
``gamma_k(x) = [sin(2^k pi x), cos(2^k pi x)]`` for ``k < L``; the raw ``x`` is always kept.

Coarse-to-fine weights (BARF eq. 14): with ``alpha = L * (progress - start) / (end - start)``,
``w_k(alpha) = (1 - cos(pi * clamp(alpha - k, 0, 1))) / 2``. Band ``k`` fades in while
``alpha`` runs from ``k`` to ``k + 1``: at ``progress <= start`` every band is off, at
``progress >= end`` every band is on. BARF uses ``[start, end] = [0.1, 0.5]`` in 3D and
``[0, 0.4]`` for planar image alignment.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .._checks import ShapeError, check_floating, check_shape

__all__ = ["c2f_weights", "positional_encoding", "CoarseToFineEncoding"]


def c2f_weights(
    progress: float | torch.Tensor,
    num_freqs: int,
    start: float,
    end: float,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """BARF's coarse-to-fine band weights ``w_k``, ``k = 0 .. num_freqs - 1``.

    Args:
        progress: training progress ``iteration / max_iterations`` in ``[0, 1]``, a float or a
            0-dim tensor (its dtype and device are used).
        num_freqs: number of frequency bands ``L`` (>= 1).
        start: progress at which band 0 starts to fade in (``s``).
        end: progress at which every band is fully on (``e > s``).
        dtype: dtype of the result when ``progress`` is a float (default float32).
        device: device of the result when ``progress`` is a float.

    Returns:
        ``(num_freqs,)`` weights in ``[0, 1]``.

    Raises:
        ValueError: if ``num_freqs < 1`` or ``end <= start``.

    Examples:
        >>> c2f_weights(0.3, 4, 0.1, 0.5)  # alpha = 2: bands 0 and 1 on
        tensor([1., 1., 0., 0.])
    """
    if int(num_freqs) != num_freqs or num_freqs < 1:
        raise ValueError(f"num_freqs must be a positive integer, got {num_freqs}")
    if not end > start:
        raise ValueError(f"coarse-to-fine range needs end > start, got start={start}, end={end}")
    if isinstance(progress, torch.Tensor):
        check_floating(progress, "progress")
        progress_t = progress
    else:
        progress_t = torch.tensor(float(progress), dtype=dtype or torch.float32, device=device)
    alpha = num_freqs * (progress_t - start) / (end - start)
    k = torch.arange(num_freqs, dtype=progress_t.dtype, device=progress_t.device)
    return (1 - torch.cos(math.pi * (alpha - k).clamp(0, 1))) / 2


def positional_encoding(
    x: torch.Tensor, num_freqs: int, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """NeRF/BARF positional encoding with optional per-band weights; raw ``x`` included.

    Args:
        x: ``(..., D)`` coordinates.
        num_freqs: number of bands ``L`` (0 returns ``x`` unchanged).
        weights: ``(L,)`` band weights (e.g. :func:`c2f_weights`), or ``None`` for all ones.

    Returns:
        ``(..., D + 2 * D * L)``: ``[x, sin(2^k pi x_d), cos(2^k pi x_d)]`` laid out as ``x``,
        then all sines ``(d, k)`` d-major, then all cosines in the same order.

    Raises:
        ShapeError: if ``weights`` is not ``(L,)``.

    Examples:
        >>> positional_encoding(torch.zeros(2, 3), 4).shape
        torch.Size([2, 27])
    """
    check_shape(x, ("...", None), "x")
    check_floating(x, "x")
    if weights is not None:
        check_shape(weights, (num_freqs,), "weights")
        check_floating(weights, "weights")
        if weights.device != x.device:
            raise ValueError(f"weights is on {weights.device} but x is on {x.device}; move them "
                             "to one device")
    if num_freqs == 0:
        return x
    freqs = (2.0 ** torch.arange(num_freqs, dtype=x.dtype, device=x.device)) * math.pi  # (L,)
    spectrum = x.unsqueeze(-1) * freqs  # (..., D, L)
    sin, cos = torch.sin(spectrum), torch.cos(spectrum)
    if weights is not None:
        weights = weights.to(x.dtype)  # band weights of a module buffer follow x
        sin, cos = sin * weights, cos * weights
    return torch.cat((x, sin.flatten(-2), cos.flatten(-2)), dim=-1)


class CoarseToFineEncoding(nn.Module):
    """Positional encoding whose band weights follow BARF's schedule.

    The training progress lives in a buffer (saved in ``state_dict``), set with
    :meth:`set_progress`. ``coarse_to_fine=None`` disables the schedule (full encoding, the
    "full positional encoding" baseline of BARF).

    Args:
        in_dim: input dimension ``D``.
        num_freqs: number of bands ``L``.
        coarse_to_fine: ``(start, end)`` progress range of the schedule, or ``None``.

    Examples:
        >>> enc = CoarseToFineEncoding(2, 8, (0.0, 0.4))
        >>> enc.set_progress(0.0); enc(torch.zeros(5, 2)).shape
        torch.Size([5, 34])
    """

    def __init__(self, in_dim: int, num_freqs: int, coarse_to_fine: tuple[float, float] | None):
        super().__init__()
        if coarse_to_fine is not None:
            c2f_weights(0.0, max(num_freqs, 1), *coarse_to_fine)  # validates the range
        self.in_dim = in_dim
        self.num_freqs = num_freqs
        self.coarse_to_fine = None if coarse_to_fine is None else tuple(coarse_to_fine)
        self.register_buffer("progress", torch.tensor(1.0))

    @property
    def out_dim(self) -> int:
        """Size of the encoding's last dimension."""
        return self.in_dim * (1 + 2 * self.num_freqs)

    def set_progress(self, progress: float) -> None:
        """Set training progress ``iteration / max_iterations``."""
        self.progress.fill_(float(progress))

    def band_weights(self) -> torch.Tensor | None:
        """Current ``(L,)`` band weights, or ``None`` when the schedule is disabled."""
        if self.coarse_to_fine is None or self.num_freqs == 0:
            return None
        return c2f_weights(self.progress, self.num_freqs, *self.coarse_to_fine)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., D) -> (..., out_dim)``."""
        if x.shape[-1] != self.in_dim:
            raise ShapeError(f"x must have shape (..., {self.in_dim}), got {tuple(x.shape)}")
        return positional_encoding(x, self.num_freqs, self.band_weights())
