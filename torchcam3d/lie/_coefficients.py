"""Scalar coefficient functions of ``theta**2`` shared by SO(3) and SE(3).

Each coefficient is an even analytic function of the rotation angle ``theta`` with a removable
singularity at ``theta = 0``.  Below the per-dtype threshold of :mod:`torchcam3d._numerics` the
Taylor series (kept to the ``theta**6`` term, so the first omitted term is ``O(theta**8)``, far
below the dtype's resolution at the switch) is used; above it the closed form, evaluated on a
*safe* input so that neither branch can produce NaN/inf values or gradients (double ``where``).

Notation (Barfoot, "State Estimation for Robotics", 2017, sec. 7.1; Sola et al., "A micro Lie
theory for state estimation in robotics", 2018, app. B):

* ``A = sin(t) / t``
* ``B = (1 - cos t) / t^2``
* ``C = (t - sin t) / t^3``
* ``D = (1 - (t / 2) cot(t / 2)) / t^2 = (1 - A / (2 B)) / t^2`` (inverse Jacobians; singular at
  ``t = 2 pi``)
* ``dA = dA / d(t^2) = (C - B) / 2``, ``dB = dB / d(t^2) = (A - 2 B) / (2 t^2)``,
  ``dC = dC / d(t^2) = (B - 3 C) / (2 t^2)`` (analytic backward passes)
* ``E = (1 - 2 B) / (2 t^2)`` (SE(3) ``Q`` matrix; Sola eq. 180's third coefficient).
* ``Hc = cos(t / 2)``, ``Hs = sin(t / 2) / t`` (rotation vector -> unit quaternion).
"""

from __future__ import annotations

import torch

from .._numerics import safe_where_small

__all__ = ["coefficient", "coefficients"]


def _horner(x: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
    acc = torch.full_like(x, coeffs[-1])
    for c in coeffs[-2::-1]:
        acc = acc * x + c
    return acc


# Taylor coefficients in powers of t^2: c0 + c1 t^2 + c2 t^4 + c3 t^6.
_SERIES: dict[str, tuple[float, ...]] = {
    "A": (1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040),
    "B": (0.5, -1.0 / 24, 1.0 / 720, -1.0 / 40320),
    "C": (1.0 / 6, -1.0 / 120, 1.0 / 5040, -1.0 / 362880),
    "D": (1.0 / 12, 1.0 / 720, 1.0 / 30240, 1.0 / 1209600),
    "dA": (-1.0 / 6, 1.0 / 60, -1.0 / 1680, 1.0 / 90720),
    "dB": (-1.0 / 24, 1.0 / 360, -1.0 / 13440, 1.0 / 907200),
    "dC": (-1.0 / 120, 1.0 / 2520, -1.0 / 120960, 1.0 / 9979200),
    "E": (1.0 / 24, -1.0 / 720, 1.0 / 40320, -1.0 / 3628800),
    "Hc": (1.0, -1.0 / 8, 1.0 / 384, -1.0 / 46080),
    "Hs": (0.5, -1.0 / 48, 1.0 / 3840, -1.0 / 645120),
}


def coefficient(name: str, theta2: torch.Tensor) -> torch.Tensor:
    """One of the coefficients listed in the module docstring, as a function of ``theta**2``.

    Args:
        name: ``"A"``, ``"B"``, ``"C"``, ``"D"``, ``"dA"``, ``"dB"``, ``"dC"`` or ``"E"``.
        theta2: squared angles ``(...)``, ``>= 0``.

    Returns:
        ``(...)``, finite with finite gradients for every ``theta2 >= 0`` (``D`` only for
        ``theta < 2 pi``).

    Example:
        >>> coefficient("B", torch.zeros(2, dtype=torch.float64)).tolist()
        [0.5, 0.5]
    """
    return coefficients(name, theta2)[0]


def coefficients(names: str, theta2: torch.Tensor) -> list[torch.Tensor]:
    """Several coefficients at once, sharing the trigonometric evaluations.

    Example:
        >>> [c.item() for c in coefficients("A B", torch.tensor(0.0))]
        [1.0, 0.5]
    """
    small, t2 = safe_where_small(theta2)
    t = t2.sqrt()
    s = torch.sin(t)
    half = torch.sin(0.5 * t)
    # 1 - cos t = 2 sin^2(t/2) has no cancellation.
    base = {"A": s / t, "B": 2 * half * half / t2, "C": (t - s) / (t2 * t)}
    closed = {
        "A": lambda: base["A"],
        "B": lambda: base["B"],
        "C": lambda: base["C"],
        "D": lambda: (1 - base["A"] / (2 * base["B"])) / t2,
        "dA": lambda: 0.5 * (base["C"] - base["B"]),
        "dB": lambda: (base["A"] - 2 * base["B"]) / (2 * t2),
        "dC": lambda: (base["B"] - 3 * base["C"]) / (2 * t2),
        "E": lambda: (1 - 2 * base["B"]) / (2 * t2),
        "Hc": lambda: torch.cos(0.5 * t),
        "Hs": lambda: half / t,
    }
    return [torch.where(small, _horner(theta2, _SERIES[n]), closed[n]()) for n in names.split()]
