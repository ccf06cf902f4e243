"""The Levenberg-Marquardt iteration shared by every least-squares solver of the library.

:func:`lm_loop` is the one loop: the single-problem path of
:func:`~torchcam3d.optim.levenberg_marquardt`, :func:`~torchcam3d.optim.bundle_adjust` (with
its Schur-complement solve as the step) and the dedicated refinements of
:mod:`torchcam3d.geometry` (PnP pose, homography, fundamental matrix, whose steps come from a
Gram matrix of per-point rows) all run it.  A caller supplies only the problem: how to
linearise at a point and how to take a damped trial step from it.  The loop owns the rest:
Nielsen's damping update, the acceptance test, the stopping tests and the iteration count.

The batched loop of :func:`~torchcam3d.optim.levenberg_marquardt` (``B > 1`` problems, all
bookkeeping in ``(B,)`` tensors) applies the same rules through the same functions,
:func:`nielsen_damping` and :func:`accepts`, on tensors.

Damping follows Nielsen (1999) / Madsen, Nielsen & Tingleff, "Methods for non-linear least
squares problems" (2004), eq. 2.21: after an accepted step with gain ratio ``rho`` (actual over
predicted decrease) ``mu *= max(1/3, 1 - (2 rho - 1)^3)`` and ``nu = 2``; after a rejected
step ``mu *= nu`` and ``nu *= 2``.  The damping term is Marquardt's ``mu * diag(A)``
(:func:`damping_scale`), so ``mu`` is dimensionless.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["DenseSystem", "LoopOutcome", "Trial", "accepts", "damped_solve", "damping_scale",
           "dense_trial", "lm_loop", "model_decrease", "nielsen_damping", "solve_damped_dense"]


def nielsen_damping(mu, nu, accept, gain, active=None, min_factor: float = 1.0 / 3.0):
    """Nielsen's damping update (Madsen, Nielsen & Tingleff 2004, eq. 2.21), the one rule of
    every Levenberg-Marquardt loop of the library.

    After an accepted step with gain ratio ``gain`` (actual over predicted decrease):
    ``mu *= max(1/3, 1 - (2 gain - 1)^3)`` and ``nu = 2``; after a rejected one ``mu *= nu``
    and ``nu *= 2``.  Host floats, or ``(B,)`` tensors with the ``accept`` and ``active``
    masks (entries neither accepted nor active keep their ``mu`` and ``nu``).

    Returns:
        ``(mu, nu)``.

    Examples:
        >>> nielsen_damping(1.0, 2.0, True, 1.0)  # a perfect model: damping divided by 3
        (0.3333333333333333, 2.0)
        >>> nielsen_damping(1.0, 2.0, False, 0.0)
        (2.0, 4.0)
    """
    if isinstance(mu, torch.Tensor):
        factor = torch.clamp(1.0 - (2.0 * gain - 1.0) ** 3, min=1.0 / 3.0)
        mu = torch.where(accept, mu * factor, torch.where(active, mu * nu, mu))
        nu = torch.where(accept, torch.full_like(nu, 2.0), torch.where(active, nu * 2.0, nu))
        return mu, nu
    if accept:
        return mu * max(min_factor, 1.0 - (2.0 * gain - 1.0) ** 3), 2.0
    return mu * nu, nu * 2.0


def accepts(decrease, predicted, finite, ratio: float | None):
    """The acceptance test of a trial step, on host floats or ``(B,)`` tensors.

    A step is accepted when its cost is finite, it does not raise the cost, it achieves at
    least ``ratio`` of the decrease its model predicted, and either the model or the cost says
    it descends.  ``ratio=None`` is Gauss-Newton: every finite step is accepted.

    Examples:
        >>> accepts(1.0, 2.0, True, 1e-3), accepts(-1e-9, 2.0, True, 0.0)
        (True, False)
        >>> accepts(1e-4, 1.0, True, 1e-3)  # less than 1e-3 of the predicted decrease
        False
    """
    if ratio is None:
        return finite
    return finite & (decrease >= 0) & (decrease >= ratio * predicted) & (
        (predicted > 0) | (decrease > 0)
    )


def damping_scale(A: torch.Tensor) -> torch.Tensor:
    """Marquardt's ``diag(A)`` of normal equations ``A (..., D, D)``, floored at ``1e-9`` of
    its largest entry for parameters the data do not constrain."""
    diag = torch.diagonal(A, dim1=-2, dim2=-1)
    floor = diag.amax(-1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny) * 1e-9
    return torch.maximum(diag, floor)


def damped_solve(A: torch.Tensor, minus_g: torch.Tensor, mu, scale: torch.Tensor):
    """``(s, info, Ad)``: the solution of ``Ad s = -g`` with ``Ad = A + mu diag(scale)`` for
    dense normal equations ``A (..., D, D)``, ``minus_g = -g (..., D, 1)`` (``mu`` a float or a
    ``(...,)`` tensor), the solver's ``info`` (nonzero where ``Ad`` is singular and ``s`` is not
    a solution) and ``Ad``.  One LU solve (``Ad`` is symmetric positive definite for ``mu > 0``;
    partial pivoting costs less than Cholesky's checks at these sizes); no synchronisation."""
    Ad = A.clone()
    if isinstance(mu, float):
        Ad.diagonal(dim1=-2, dim2=-1).add_(scale, alpha=mu)
    else:
        Ad.diagonal(dim1=-2, dim2=-1).add_(scale * mu.unsqueeze(-1))
    s, info = torch.linalg.solve_ex(Ad, minus_g)
    return s.squeeze(-1), info, Ad


def solve_damped_dense(A: torch.Tensor, g: torch.Tensor, mu, scale: torch.Tensor) -> torch.Tensor:
    """The step ``s`` of ``(A + mu diag(scale)) s = -g`` (:func:`damped_solve`), with a
    least-squares solve where the damped matrix is singular (Gauss-Newton, ``mu = 0``, on
    parameters the data do not constrain)."""
    minus_g = g.neg().unsqueeze(-1)
    step, info, Ad = damped_solve(A, minus_g, mu, scale)
    if bool(info.any()):
        alt = torch.linalg.lstsq(Ad, minus_g).solution.squeeze(-1)
        step = torch.where((info == 0).unsqueeze(-1), step, alt)
    return step


def model_decrease(A: torch.Tensor, g: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """The decrease of the quadratic model ``0.5 ||r + J s||^2`` for a step ``s (..., D)``:
    ``-(g . s + s . A s / 2)`` with ``A = J^T J``, ``g = J^T r`` (``(...)``)."""
    return -(s * (g + 0.5 * (A @ s.unsqueeze(-1)).squeeze(-1))).sum(-1)


@dataclass
class Trial:
    """A damped trial step taken by a problem for :func:`lm_loop`.

    Attributes:
        state: the problem's state at the trial point.
        cost: its cost (``inf`` or NaN when not finite: never accepted).
        predicted: the decrease of the cost the local model predicts for the step.
        small: the step met the problem's step tolerance (the loop stops without taking it).
    """

    state: Any
    cost: float
    predicted: float
    small: bool = False


@dataclass
class LoopOutcome:
    """What :func:`lm_loop` returns.

    Attributes:
        state, cost: the final (last accepted) state and its cost.
        reason: ``"gradient"``, ``"step"``, ``"cost"``, ``"damping"`` or ``"max_iterations"``.
        iterations: trial steps taken (accepted and rejected).
        accepted: accepted steps.
        costs: the cost after every iteration (a rejected step repeats the previous cost).
    """

    state: Any
    cost: float
    reason: str
    iterations: int
    accepted: int
    costs: list


def lm_loop(
    state: Any,
    cost: float,
    linearize: Callable[[Any], Any],
    trial: Callable[[Any, Any, float], Trial | None],
    *,
    max_iterations: int,
    tau: float,
    ftol: float,
    gtol: float | None = None,
    gradient: Callable[[Any], float] | None = None,
    accept_ratio: float | None = 0.0,
    max_damping: float = math.inf,
    rounding: float | None = None,
    callback: Callable[[int, float, float, bool], None] | None = None,
    lin: Any = None,
    min_damping_factor: float = 1.0 / 3.0,
) -> LoopOutcome:
    """Levenberg-Marquardt iterations on a problem given by two functions.

    Args:
        state, cost: the starting point (any object the problem understands) and its cost.
        linearize: ``linearize(state) -> lin``, the local model (normal equations, a
            linearisation) at an accepted point; called once per accepted point.
        trial: ``trial(state, lin, mu) -> Trial``: the step of the model damped by ``mu``,
            evaluated; ``None`` when no finite step exists at this damping (it grows).
        max_iterations: trial steps at most.
        tau: the initial damping ``mu`` (0 with ``accept_ratio=None``: Gauss-Newton).
        ftol: stop when an accepted step changes the cost by at most ``ftol`` of it.
        gtol, gradient: stop when ``gradient(lin)`` (the largest gradient entry) is at most
            ``gtol``, tested at every new linearisation.
        accept_ratio: the least fraction of the predicted decrease a step must achieve
            (:func:`accepts`).
        max_damping: stop when ``mu`` exceeds this (no damped step lowers the cost).
        rounding: stop when a rejected step raises the cost by at most ``rounding`` of it (the
            minimum, up to rounding; saves the rejected steps of a loop that has converged).
        callback: ``callback(iteration, cost, mu, accepted)`` after every iteration.
        lin: the linearisation at ``state`` when the caller has made it already (else the loop
            calls ``linearize`` first).

    Returns:
        :class:`LoopOutcome`.

    Examples:
        >>> def linearize(x):  # f(x) = 0.5 (x^2 - 2)^2: J = 2x, r = x^2 - 2
        ...     return 2 * x, x * x - 2
        >>> def trial(x, lin, mu):
        ...     J, r = lin
        ...     s = -J * r / (J * J * (1 + mu))
        ...     x1 = x + s
        ...     return Trial(x1, 0.5 * (x1 * x1 - 2) ** 2, 0.5 * r * r - 0.5 * (r + J * s) ** 2)
        >>> out = lm_loop(1.0, 0.5, linearize, trial, max_iterations=50, tau=1e-4, ftol=1e-15)
        >>> round(out.state, 12), out.reason
        (1.414213562373, 'cost')
    """
    mu, nu = tau, 2.0
    tiny = torch.finfo(torch.float64).tiny
    it, accepted_steps, reason = 0, 0, "max_iterations"
    costs: list = []
    while it < max_iterations:
        if lin is None:
            lin = linearize(state)
            if gtol is not None and gradient(lin) <= gtol:
                reason = "gradient"
                break
        it += 1
        t = trial(state, lin, mu)
        accepted, at_minimum = False, False
        if t is not None:
            if t.small:
                reason = "step"
                costs.append(cost)
                if callback is not None:
                    callback(it, cost, mu, False)
                break
            finite = math.isfinite(t.cost)
            decrease = cost - t.cost if finite else -math.inf
            accepted = bool(accepts(decrease, t.predicted, finite, accept_ratio))
            at_minimum = (rounding is not None and finite and not accepted
                          and -decrease <= rounding * cost)
        if accepted:
            gain = decrease / t.predicted if t.predicted > 0 else 1.0
            mu, nu = nielsen_damping(mu, nu, True, gain, min_factor=min_damping_factor)
            previous = cost
            state, cost, lin = t.state, t.cost, None
            accepted_steps += 1
        else:
            mu, nu = nielsen_damping(mu, nu, False, 0.0)
        costs.append(cost)
        if callback is not None:
            callback(it, cost, mu, accepted)
        if (accepted and abs(previous - cost) <= ftol * previous) or at_minimum or cost <= tiny:
            reason = "cost"
            break
        if mu > max_damping:
            reason = "damping"
            break
    return LoopOutcome(state, cost, reason, it, accepted_steps, costs)


@dataclass
class DenseSystem:
    """Normal equations ``A s = -g`` of a small dense problem (cost ``0.5 ||r||^2``, ``A = J^T
    J``, ``g = J^T r``) for :func:`dense_trial`: the tensors, Marquardt's
    :func:`damping_scale`, and ``g`` and the scale on the host (read once per linearisation)."""

    A: torch.Tensor
    minus_g: torch.Tensor  # (D, 1)
    scale: torch.Tensor
    g_host: list
    scale_host: list

    @classmethod
    def of(cls, A: torch.Tensor, g: torch.Tensor) -> DenseSystem:
        scale = damping_scale(A)
        host = torch.cat([g, scale]).tolist()
        D = g.shape[0]
        return cls(A, g.neg().unsqueeze(-1), scale, host[:D], host[D:])


def dense_trial(state: Any, lin: DenseSystem, mu: float,
                retract: Callable[[Any, list, torch.Tensor], Any],
                step_tolerance: float | None = None) -> Trial | None:
    """The trial step of a small dense problem (:class:`DenseSystem`) for :func:`lm_loop`.

    Solves the damped system (:func:`damped_solve`) and reads the step and its status to the host
    in one synchronisation; the predicted decrease follows on the host from the damped
    equations, ``0.5 s . (mu diag(scale) s - g)`` (Madsen, Nielsen & Tingleff 2004, eq.
    3.9b).  Calls ``retract(state, step_list, step_tensor) -> (new_state, new_cost)``.
    ``None`` when the damped matrix is singular or the step not finite;
    ``small`` when the step's largest entry is at most ``step_tolerance``.
    """
    s, info, _ = damped_solve(lin.A, lin.minus_g, mu, lin.scale)
    values = torch.cat([info.reshape(1).to(s.dtype), s]).tolist()
    if values[0] != 0 or not all(math.isfinite(v) for v in values):
        return None
    d = values[1:]
    predicted = 0.5 * sum(v * (mu * c * v - gv) for v, c, gv in zip(d, lin.scale_host,
                                                                       lin.g_host, strict=True))
    if step_tolerance is not None and max(abs(v) for v in d) <= step_tolerance:
        return Trial(state, math.inf, predicted, small=True)
    new_state, new_cost = retract(state, d, s)
    return Trial(new_state, new_cost, predicted)
