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

from fractions import Fraction
from math import factorial

import torch

from .._numerics import safe_where_small

__all__ = ["coefficient", "coefficients"]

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


def _horner(x: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
    acc = torch.full_like(x, coeffs[-1])
    for c in coeffs[-2::-1]:
        acc = acc * x + c
    return acc


def coefficients(names: str, theta2: torch.Tensor) -> list[torch.Tensor]:
    """Several coefficients (space-separated ``names``) of ``theta2 (...)``, sharing trig calls.

    Returns:
        list of ``(...)`` tensors, finite with finite gradients for every ``theta2 >= 0``
        (``D`` only for ``theta < 2 pi``).

    Example:
        >>> [c.item() for c in coefficients("A B", torch.tensor(0.0))]
        [1.0, 0.5]
    """
    small, t2 = safe_where_small(theta2)
    t = t2.sqrt()
    half = torch.sin(0.5 * t)
    wanted = names.split()
    out = []
    long_needed = any(n not in _SHORT for n in wanted)
    if long_needed:
        small_l = theta2 < _LONG_THRESHOLD
        t2_l = torch.where(small_l, torch.ones_like(theta2), theta2)
        t_l = t2_l.sqrt()
        s_l, half_l = torch.sin(t_l), torch.sin(0.5 * t_l)
        A_l, B_l = s_l / t_l, 2 * half_l * half_l / t2_l
        C_l = (t_l - s_l) / (t2_l * t_l)
    for n in wanted:
        if n in _SHORT:
            closed = {
                "A": lambda: torch.sin(t) / t,
                "B": lambda: 2 * half * half / t2,
                "Hc": lambda: torch.cos(0.5 * t),
                "Hs": lambda: half / t,
            }[n]()
            out.append(torch.where(small, _horner(theta2, _SERIES[n][:4]), closed))
            continue
        closed = {
            "C": lambda: C_l,
            "D": lambda: (1 - A_l / (2 * B_l)) / t2_l,
            "dA": lambda: 0.5 * (C_l - B_l),
            "dB": lambda: (A_l - 2 * B_l) / (2 * t2_l),
            "dC": lambda: (B_l - 3 * C_l) / (2 * t2_l),
            "E": lambda: (1 - 2 * B_l) / (2 * t2_l),
        }[n]()
        out.append(torch.where(small_l, _horner(theta2, _SERIES[n]), closed))
    return out


def coefficient(name: str, theta2: torch.Tensor) -> torch.Tensor:
    """One coefficient of the module docstring as a function of ``theta**2 (...)``.

    Example:
        >>> coefficient("B", torch.zeros(2, dtype=torch.float64)).tolist()
        [0.5, 0.5]
    """
    return coefficients(name, theta2)[0]
