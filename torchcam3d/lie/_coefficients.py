"""Scalar coefficient functions of ``theta**2`` shared by SO(3) and SE(3).

Each coefficient is an even analytic function of the rotation angle ``t`` with a removable
singularity at ``t = 0``.  Near 0 a Taylor series in ``t^2`` is used, elsewhere the closed form
evaluated on a *safe* input (double ``where``), so no branch can produce NaN/inf values or
gradients.  Notation (Barfoot, "State Estimation for Robotics", 2017, sec. 7.1; Sola et al.,
"A micro Lie theory for state estimation in robotics", 2018, app. B):

* ``A = sin(t) / t``, ``B = (1 - cos t) / t^2``, ``Hc = cos(t / 2)``, ``Hs = sin(t / 2) / t``
* ``C = (t - sin t) / t^3``
* ``D = (1 - (t / 2) cot(t / 2)) / t^2`` (inverse Jacobians; singular at ``t = 2 pi``)
* ``dA = dA / d(t^2) = (C - B) / 2``, ``dB = (A - 2 B) / (2 t^2)``, ``dC = (B - 3 C) / (2 t^2)``
  (derivatives with respect to ``t^2``, used by the analytic backward passes)
* ``E = (t^2 + 2 cos t - 2) / (2 t^4) = (1 - 2 B) / (2 t^2)`` (SE(3) ``Q`` matrix).

Two switching rules:

* ``A, B, Hc, Hs``: their closed forms have no cancellation (``1 - cos t = 2 sin^2(t/2)``), so
  the per-dtype threshold of :mod:`torchcam3d._numerics` (``t^2 < 1e-4`` in float64, ``1e-2``
  in float32) with the series to ``t^6`` is exact to the dtype's resolution.
* ``C, D, E, dA, dB, dC``: their closed forms subtract O(1) numbers to obtain O(``t^2``) (or
  O(``t^4``)) results and lose ``log10(1 / t^4)`` digits, e.g. 8 digits of ``dC`` at
  ``t^2 = 1e-4``.  They use a 10-term series (to ``t^18``) below ``t^2 = 1``: there the first
  omitted term is below ``1e-20`` relative (``D``'s series converges like ``(t / 2 pi)^2``),
  and above it the closed form loses at most about one digit.
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction
from math import factorial

import torch

from .._numerics import safe_where_small, series_threshold

__all__ = ["coefficient", "coefficients", "closed_forms", "host_coefficients", "series"]

_LONG_THRESHOLD = 1.0  # on t^2, for the cancellation-prone coefficients
_LONG_TERMS = 10


def _bernoulli(n: int) -> list[Fraction]:
    """Bernoulli numbers ``B_0 .. B_n`` (``B_1 = -1/2``), exact."""
    b = [Fraction(1)]
    for m in range(1, n + 1):
        b.append(-sum(Fraction(factorial(m + 1), factorial(k) * factorial(m + 1 - k)) * b[k]
                      for k in range(m)) / (m + 1))
    return b


def _series_table(terms: int) -> dict[str, tuple[float, ...]]:
    """Exact Taylor coefficients (in powers of ``t^2``) of every coefficient function."""
    def a(k):
        return Fraction((-1) ** k, factorial(2 * k + 1))

    def b(k):
        return Fraction((-1) ** k, factorial(2 * k + 2))

    def c(k):
        return Fraction((-1) ** k, factorial(2 * k + 3))

    bern = _bernoulli(2 * terms + 2)
    rows = {
        "A": [a(k) for k in range(terms)],
        "B": [b(k) for k in range(terms)],
        "C": [c(k) for k in range(terms)],
        "D": [(-1) ** k * bern[2 * k + 2] / factorial(2 * k + 2) for k in range(terms)],
        "dA": [(k + 1) * a(k + 1) for k in range(terms)],
        "dB": [(k + 1) * b(k + 1) for k in range(terms)],
        "dC": [(k + 1) * c(k + 1) for k in range(terms)],
        "E": [-b(k + 1) for k in range(terms)],
        "Hc": [Fraction((-1) ** k, 4**k * factorial(2 * k)) for k in range(terms)],
        "Hs": [Fraction((-1) ** k, 2 * 4**k * factorial(2 * k + 1)) for k in range(terms)],
    }
    return {name: tuple(float(x) for x in coeffs) for name, coeffs in rows.items()}


_SERIES = _series_table(_LONG_TERMS)
_SHORT = {"A", "B", "Hc", "Hs"}  # no cancellation in the closed form: short series suffices


def _horner(x, coeffs: tuple[float, ...]):
    """``sum_k coeffs[k] x^k`` (a tensor, or a host float for a float ``x``)."""
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * x + c
    return acc


def series(name: str, theta2, short: bool = False):
    """The Taylor series of coefficient ``name`` in ``theta2`` (tensor or host float).

    ``short``: the 4 terms used below the per-dtype threshold (the 10-term series otherwise for
    the cancellation-prone coefficients, see the module docstring).
    """
    terms = _SERIES[name][:4] if short or name in _SHORT else _SERIES[name]
    return _horner(theta2, terms)


def _needs_cos(names) -> bool:
    return any(n not in ("B", "Hs", "E") for n in names)


def closed_forms(names: str, theta2, th, sh, ch=None) -> dict:
    """The closed forms of the coefficients ``names`` (space separated), the one recipe.

    From ``theta2 = t^2 > 0``, the half angle ``th = t / 2``, ``sh = sin(th)`` and
    ``ch = cos(th)`` (``None`` where only ``B``, ``E`` and ``Hs`` are wanted):
    ``sin t = 2 sh ch``, ``1 - cos t = 2 sh^2``.  Plain arithmetic, so the same code serves
    tensors (the safe-where :func:`coefficients`, the fused kernels of :mod:`._fast`) and host
    floats (:func:`host_coefficients`).  No series and no switching here: callers pass inputs
    at which the closed forms are wanted (or safe, finite substitutes).  The returned dict may
    hold more than ``names`` (intermediate coefficients).
    """
    B = 2 * sh * sh / theta2
    out = {"B": B}
    if names == "A B":  # the rotation (hot path: no more work than needed)
        out["A"] = sh * ch / th
        return out
    wanted = names.split()
    if ch is not None:
        shch = sh * ch  # sin(t) / 2
        if any(n in wanted for n in ("A", "D", "dB")):
            out["A"] = shch / th
        if any(n in wanted for n in ("C", "dA", "dC")):
            out["C"] = (th - shch) / (theta2 * th)
    for n in wanted:
        if n == "Hc":
            out[n] = ch
        elif n == "Hs":
            out[n] = 0.5 * sh / th
        elif n == "D":
            out[n] = (1 - out["A"] / (2 * B)) / theta2
        elif n == "dA":
            out[n] = 0.5 * (out["C"] - B)
        elif n == "dB":
            out[n] = (out["A"] - 2 * B) / (2 * theta2)
        elif n == "dC":
            out[n] = (B - 3 * out["C"]) / (2 * theta2)
        elif n == "E":
            out[n] = (1 - 2 * B) / (2 * theta2)
    return out


def coefficients(names: str, theta2: torch.Tensor) -> list[torch.Tensor]:
    """Several coefficients (space-separated ``names``) of ``theta2 (...)``, sharing trig calls.

    Returns:
        list of ``(...)`` tensors, finite with finite gradients for every ``theta2 >= 0``
        (``D`` only for ``theta < 2 pi``).

    Examples:
        >>> [c.item() for c in coefficients("A B", torch.tensor(0.0))]
        [1.0, 0.5]
    """
    wanted = names.split()
    short = [n for n in wanted if n in _SHORT]
    long = [n for n in wanted if n not in _SHORT]
    values = {}
    for group, (small, t2) in (
        (short, safe_where_small(theta2) if short else (None, None)),
        (long, _safe_long(theta2) if long else (None, None)),
    ):
        if not group:
            continue
        th = 0.5 * t2.sqrt()
        ch = torch.cos(th) if _needs_cos(group) else None
        closed = closed_forms(" ".join(group), t2, th, torch.sin(th), ch)
        for n in group:
            values[n] = torch.where(small, series(n, theta2), closed[n])
    return [values[n] for n in wanted]


def _safe_long(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    small = theta2 < _LONG_THRESHOLD
    return small, torch.where(small, torch.ones_like(theta2), theta2)


@functools.lru_cache(maxsize=64)
def _host_plan(names: str) -> tuple[tuple[str, ...], bool, tuple[str, ...]]:
    wanted = tuple(names.split())
    return wanted, _needs_cos(wanted), tuple(n for n in wanted if n not in _SHORT)


def host_coefficients(names: str, theta2: float) -> list[float]:
    """:func:`coefficients` of a host float (float64's switching rules), for host-side loops.

    Examples:
        >>> host_coefficients("A B", 0.0)
        [1.0, 0.5]
    """
    wanted, needs_cos, long = _host_plan(names)
    if theta2 < _HOST_SHORT_THRESHOLD:  # every coefficient by its series
        return [series(n, theta2) for n in wanted]
    th = 0.5 * math.sqrt(theta2)
    closed = closed_forms(names, theta2, th, math.sin(th), math.cos(th) if needs_cos else None)
    if long and theta2 < _LONG_THRESHOLD:
        return [series(n, theta2) if n in long else closed[n] for n in wanted]
    return [closed[n] for n in wanted]


_HOST_SHORT_THRESHOLD = series_threshold(torch.float64)


def coefficient(name: str, theta2: torch.Tensor) -> torch.Tensor:
    """One coefficient of the module docstring as a function of ``theta**2 (...)``.

    Examples:
        >>> coefficient("B", torch.zeros(2, dtype=torch.float64)).tolist()
        [0.5, 0.5]
    """
    return coefficients(name, theta2)[0]
