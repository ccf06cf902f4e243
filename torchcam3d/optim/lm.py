"""Batched Levenberg-Marquardt / Gauss-Newton for many small dense least-squares problems.

The solver minimises, independently for every problem ``b`` of a batch of ``B``,

    cost_b(x) = 0.5 * sum_k rho(||r_bk(x)||^2)

where the residual vector ``r_b (M,)`` is split into ``M / block`` residual blocks ``r_bk``
(for instance ``block=2`` for pixel reprojection errors) and ``rho`` is a robust loss of
:mod:`torchcam3d.optim.robust` (plain least squares by default).  Robust losses are handled
by iteratively reweighted least squares: each step weights block ``k`` with ``rho'(s_k)``.

Parameters are a sequence of *blocks*, each a tensor with the batch as its first dimension.
Every block lives on a manifold:

* ``"euclidean"``: any shape ``(B, *shape)``, update ``x <- x + delta``;
* ``"so3"``: rotations ``(B, ..., 3, 3)``, left-multiplicative update
  ``R <- so3_exp(delta) @ R`` (tangent coordinates in the block's row-major order);
* ``"se3"``: transforms ``(B, ..., 4, 4)``, update ``T <- se3_exp(delta) @ T`` with
  ``delta = (rho, omega)`` per transform.

Jacobians are taken with respect to the tangent increments ``delta`` at zero: either supplied
analytically (``jacobian_fn``) or computed by forward-mode autodiff (:func:`torch.func.jvp`,
vectorised with :func:`torch.func.vmap` over the tangent basis; the batch is not vmapped, so
``residual_fn`` may close over batched data tensors).

Damping follows Nielsen (1999) / Madsen, Nielsen & Tingleff, "Methods for non-linear least
squares problems" (2004), eq. 3.16 and algorithm 3.16, except that the damping term is
Marquardt's ``mu * diag(A)`` so that ``mu_0 = tau`` is dimensionless; on an
accepted step ``mu *= max(1/3, 1 - (2 rho - 1)^3)``, ``nu = 2``; on a rejected step
``mu *= nu``, ``nu *= 2``.  ``diag(A)`` is floored for parameters the data do not constrain.
One problem (``B = 1``) runs the library's one host-side loop,
:func:`torchcam3d.optim._loop.lm_loop`; a batch runs the same rules on ``(B,)`` tensors.

Gradients: with ``implicit_grad=True`` (default), the returned parameters carry gradients
with respect to whatever ``residual_fn`` closes over, through one Gauss-Newton step taken at
the (detached) solution: ``x* = x - (J^T W J)^{-1} J^T W r(x)``.  This is the implicit-function
gradient under the Gauss-Newton approximation of the Hessian (exact for zero-residual
problems); no gradient flows through the unrolled iterations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import torch
from torch.func import jvp, vmap

from .._checks import (
    ShapeError,
    check_range_param,
    check_same_device_dtype,
    check_supported_float,
)
from ..lie import se3_exp, so3_exp
from ._loop import (
    Trial,
    accepts,
    damping_scale,
    lm_loop,
    model_decrease,
    nielsen_damping,
    solve_damped_dense,
)
from .robust import L2Loss, RobustLoss, get_loss

__all__ = ["LMConfig", "LMReport", "LMResult", "levenberg_marquardt", "retract", "tangent_dim"]

MANIFOLDS = ("euclidean", "so3", "se3")


@dataclass(frozen=True)
class LMConfig:
    """Options of :func:`levenberg_marquardt`.

    Attributes:
        method: ``"lm"`` (damped, step acceptance) or ``"gn"`` (undamped Gauss-Newton, every
            step accepted).
        max_iterations: maximum number of accepted + rejected steps.
        ftol: stop when the relative cost decrease of an accepted step is below ``ftol``.
        xtol: stop when ``||delta|| <= xtol * (||x|| + xtol)`` (tangent norm).
        gtol: stop when ``max |J^T W r| <= gtol``.
        tau: initial damping ``mu_0`` (relative to Marquardt's ``diag(J^T W J)`` scaling).

    Every field is range-checked: ``max_iterations >= 0`` and ``block >= 1`` integers,
    ``ftol, xtol, gtol >= 0``, ``tau > 0`` and ``loss_scale > 0`` finite; otherwise a
    ``ValueError`` names the field.
        loss: robust loss name ("l2", "huber", "cauchy", "tukey") or a ``RobustLoss``.
        loss_scale: robust loss scale (residual units, e.g. pixels).
        block: size of a residual block (the robust loss acts on ``||r_k||^2`` per block).
        implicit_grad: attach implicit-function gradients to the solution (see module doc).
    """

    method: Literal["lm", "gn"] = "lm"
    max_iterations: int = 100
    ftol: float = 1e-12
    xtol: float = 1e-12
    gtol: float = 1e-12
    tau: float = 1e-4
    loss: str | RobustLoss | None = None
    loss_scale: float = 1.0
    block: int = 1
    implicit_grad: bool = True

    def __post_init__(self) -> None:
        if self.method not in ("lm", "gn"):
            raise ValueError(f"method must be 'lm' or 'gn', got {self.method!r}")
        check_range_param(self.max_iterations, "LMConfig.max_iterations", 0, integer=True)
        check_range_param(self.block, "LMConfig.block", 1, integer=True)
        for name in ("ftol", "xtol", "gtol"):
            check_range_param(getattr(self, name), f"LMConfig.{name}", 0.0)
        check_range_param(self.tau, "LMConfig.tau", 0.0, low_open=True)
        check_range_param(self.loss_scale, "LMConfig.loss_scale", 0.0, low_open=True)
        get_loss(self.loss, self.loss_scale)


@dataclass
class LMReport:
    """Convergence report.

    Attributes:
        cost_history: list of ``(B,)`` tensors, the robust cost after initialisation and after
            every iteration (rejected steps repeat the previous cost).
        iterations: number of iterations run.
        reason: why the loop stopped, for the whole batch (``"gradient"``, ``"step"``,
            ``"cost"``, ``"max_iterations"``, ``"no_parameters"``).
        converged: ``(B,)`` bool, which problems met a convergence test.
        reasons: per-problem stop reason (list of ``B`` strings).
        initial_cost, final_cost: ``(B,)``.
    """

    cost_history: list[torch.Tensor] = field(default_factory=list)
    iterations: int = 0
    reason: str = ""
    converged: torch.Tensor | None = None
    reasons: list[str] = field(default_factory=list)
    initial_cost: torch.Tensor | None = None
    final_cost: torch.Tensor | None = None


@dataclass
class LMResult:
    """Result of :func:`levenberg_marquardt`: ``params`` (list of blocks) first, then ``report``."""

    params: list[torch.Tensor]
    report: LMReport


def tangent_dim(block: torch.Tensor, manifold: str) -> int:
    """Tangent dimension of one parameter block ``(B, *shape)`` on ``manifold``.

    ``so3`` blocks ``(B, *, 3, 3)`` have ``3 * prod(*)`` tangent coordinates, ``se3`` blocks
    ``(B, *, 4, 4)`` have ``6 * prod(*)`` (several rotations / poses in one block).

    Raises:
        ValueError: an unknown manifold. ShapeError: a block of the wrong shape for it.
    """
    _check_block(block, manifold, "block")
    if manifold == "so3":
        return 3 * int(math.prod(block.shape[1:-2]))
    if manifold == "se3":
        return 6 * int(math.prod(block.shape[1:-2]))
    return int(math.prod(block.shape[1:]))


def retract(block: torch.Tensor, delta: torch.Tensor, manifold: str) -> torch.Tensor:
    """Apply a tangent increment ``delta (B, d)`` to a block ``(B, *shape)``.

    Examples:
        >>> R = torch.eye(3, dtype=torch.float64)[None]
        >>> retract(R, torch.tensor([[0.0, 0.0, 0.1]], dtype=torch.float64), "so3").shape
        torch.Size([1, 3, 3])

    Raises:
        ValueError: an unknown manifold; block and delta of other dtypes or devices.
        ShapeError: a block of the wrong shape for the manifold, or ``delta`` not ``(B, d)``.
        TypeError: a block or delta that is not float32 / float64.
    """
    d = tangent_dim(block, manifold)
    check_same_device_dtype(("block", block), ("delta", delta))
    check_supported_float(block, "block")
    check_supported_float(delta, "delta")
    if tuple(delta.shape) != (block.shape[0], d):
        raise ShapeError(
            f"delta must have shape (B, d) = ({block.shape[0]}, {d}) for block "
            f"{tuple(block.shape)} on {manifold!r}, got {tuple(delta.shape)}"
        )
    return _retract(block, delta, manifold)


def _retract(block: torch.Tensor, delta: torch.Tensor, manifold: str) -> torch.Tensor:
    """:func:`retract` without the argument checks: the update of the solver's blocks, which
    :func:`levenberg_marquardt` checked once."""
    if manifold == "so3":
        return so3_exp(delta.reshape(block.shape[:-2] + (3,))) @ block
    if manifold == "se3":
        return se3_exp(delta.reshape(block.shape[:-2] + (6,))) @ block
    return block + delta.reshape(block.shape)


def _check_block(block: torch.Tensor, manifold: str, name: str) -> None:
    """A parameter block ``(B, *shape)`` on ``manifold``: ``(B, ..., 3, 3)`` for ``so3``,
    ``(B, ..., 4, 4)`` for ``se3``."""
    if manifold not in MANIFOLDS:
        raise ValueError(f"manifold must be one of {MANIFOLDS}, got {manifold!r}")
    if not isinstance(block, torch.Tensor) or block.dim() < 1:
        got = tuple(block.shape) if isinstance(block, torch.Tensor) else type(block).__name__
        raise ShapeError(f"{name} must be a tensor (B, ...), got {got}")
    end = {"so3": (3, 3), "se3": (4, 4)}.get(manifold)
    if end is not None and (block.dim() < 3 or tuple(block.shape[-2:]) != end):
        raise ShapeError(f"{name} on {manifold!r} must have shape (B, ..., {end[0]}, {end[1]}), "
                         f"got {tuple(block.shape)}")


_GENERATORS: dict = {}


def _hat_basis(n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(n, n*n)`` matrix mapping tangent coordinates to flattened hat matrices
    (``n = 3``: so(3) with ``omega``; ``n = 6``: se(3) with ``(rho, omega)``, 4x4)."""
    key = (n, dtype, device)
    G = _GENERATORS.get(key)
    if G is None:
        m = 3 if n == 3 else 4
        G = torch.zeros(n, m, m, dtype=dtype, device=device)
        w0 = 0 if n == 3 else 3
        for k, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):  # [w]_x entries (+) and (-)
            G[w0 + k, i, j], G[w0 + k, j, i] = 1.0, -1.0
        if n == 6:
            G[0, 0, 3] = G[1, 1, 3] = G[2, 2, 3] = 1.0
        G = G.reshape(n, m * m)
        _GENERATORS[key] = G
    return G


def _retract_values(block: torch.Tensor, delta: torch.Tensor, manifold: str) -> torch.Tensor:
    """:func:`retract` for values only (no autograd): one batched ``matrix_exp`` of the hat
    matrices instead of the per-entry closed form, whose dozens of tiny kernels dominate the
    iteration time of small problems.  Equal to :func:`retract` to rounding."""
    if manifold == "euclidean":
        return block + delta.reshape(block.shape)
    n, m = (3, 3) if manifold == "so3" else (6, 4)
    hat = (delta.reshape(-1, n) @ _hat_basis(n, delta.dtype, delta.device)).reshape(-1, m, m)
    return (torch.linalg.matrix_exp(hat).reshape(block.shape)) @ block


def _check_inputs(params, manifolds, fixed):
    if isinstance(params, torch.Tensor):
        raise TypeError("params must be a sequence of tensors (parameter blocks), e.g. [x]")
    params = list(params)
    if not params:
        raise ValueError("params must contain at least one parameter block")
    B = params[0].shape[0] if params[0].dim() > 0 else None
    for i, p in enumerate(params):
        if not isinstance(p, torch.Tensor) or not p.is_floating_point():
            raise TypeError(f"params[{i}] must be a floating-point tensor")
        check_supported_float(p, f"params[{i}]")
        if p.dim() < 1 or p.shape[0] != B:
            raise ValueError(
                f"params[{i}] must have the batch size {B} as first dimension, got {tuple(p.shape)}"
            )
        if p.dtype != params[0].dtype or p.device != params[0].device:
            raise ValueError(
                f"params[{i}] has dtype/device {p.dtype}/{p.device}, expected "
                f"{params[0].dtype}/{params[0].device}"
            )
        if not bool(torch.isfinite(p).all()):
            raise ValueError(f"params[{i}] contains non-finite values")
    manifolds = ["euclidean"] * len(params) if manifolds is None else list(manifolds)
    if len(manifolds) != len(params):
        raise ValueError(
            f"manifolds has {len(manifolds)} entries for {len(params)} parameter blocks"
        )
    for i, (p, m) in enumerate(zip(params, manifolds, strict=True)):
        if m not in MANIFOLDS:
            raise ValueError(f"manifolds[{i}] = {m!r}; expected one of {MANIFOLDS}")
        _check_block(p, m, f"params[{i}]")
    fixed = set(int(i) for i in fixed)
    bad = [i for i in fixed if not 0 <= i < len(params)]
    if bad:
        raise ValueError(f"fixed block indices {bad} out of range for {len(params)} blocks")
    return params, manifolds, fixed


class _Problem:
    """Holds the free blocks and evaluates residuals / Jacobians in tangent coordinates."""

    def __init__(self, residual_fn, jacobian_fn, params, manifolds, fixed, normal_fn=None):
        self.residual_fn, self.jacobian_fn, self.normal_fn = residual_fn, jacobian_fn, normal_fn
        self.manifolds = manifolds
        self.free = [i for i in range(len(params)) if i not in fixed]
        self.dims = [tangent_dim(params[i], manifolds[i]) for i in self.free]
        self.D = sum(self.dims)

    def apply(self, params, delta, values_only=False):
        out = list(params)
        off = 0
        fn = _retract_values if values_only else _retract
        for i, d in zip(self.free, self.dims, strict=True):
            out[i] = fn(params[i], delta[:, off : off + d], self.manifolds[i])
            off += d
        return out

    def normal_equations(self, params, r, w):
        """``(A, g)`` of the weighted normal equations at ``params``."""
        if self.normal_fn is not None:
            A, g = self.normal_fn(*params, r, w)
            B, D = r.shape[0], self.D
            if tuple(A.shape) != (B, D, D) or tuple(g.shape) != (B, D):
                raise ShapeError(
                    f"normal_equations_fn must return A ({B}, {D}, {D}) and g ({B}, {D}), got "
                    f"{tuple(A.shape)} and {tuple(g.shape)}"
                )
            return A, g
        return _normal_equations(self.jacobian(params, r).detach(), r, w)

    def residuals(self, params):
        r = self.residual_fn(*params)
        if r.dim() != 2 or r.shape[0] != params[0].shape[0]:
            raise ValueError(
                f"residual_fn must return (B, M) with B = {params[0].shape[0]}, "
                f"got {tuple(r.shape)}"
            )
        return r

    def jacobian(self, params, r):
        B = params[0].shape[0]
        if self.jacobian_fn is not None:
            jac = self.jacobian_fn(*params)
            if isinstance(jac, torch.Tensor) or len(jac) != len(params):
                got = "a tensor" if isinstance(jac, torch.Tensor) else f"{len(jac)} entries"
                raise ValueError(
                    f"jacobian_fn must return a list of {len(params)} Jacobians (one per "
                    f"parameter block), got {got}"
                )
            M = r.shape[-1]
            for i, d in zip(self.free, self.dims, strict=True):
                Ji = jac[i]
                if not isinstance(Ji, torch.Tensor) or tuple(Ji.shape) != (B, M, d):
                    got = tuple(Ji.shape) if isinstance(Ji, torch.Tensor) else type(Ji).__name__
                    raise ShapeError(
                        f"jacobian_fn(...)[{i}] must have shape (B, M, d) = ({B}, {M}, {d}) "
                        f"(residuals x tangent parameters of block {i}), got {got}"
                    )
                check_same_device_dtype(("residuals", r), (f"jacobian_fn(...)[{i}]", Ji))
            cols = [jac[i] for i in self.free]
            return torch.cat(cols, dim=-1)
        zero = torch.zeros(B, self.D, dtype=r.dtype, device=r.device)
        eye = torch.eye(self.D, dtype=r.dtype, device=r.device)

        def g(delta):
            return self.residual_fn(*self.apply(params, delta))

        def column(e):
            return jvp(g, (zero,), (e.expand(B, self.D),))[1]

        cols = vmap(column)(eye)  # (D, B, M)
        return cols.permute(1, 2, 0)


def _robust_cost_weights(r, loss, block):
    B, M = r.shape
    if M % block:
        raise ValueError(
            f"residual length {M} is not a multiple of the residual block size {block}"
        )
    if isinstance(loss, L2Loss):  # plain least squares: unit weights, kept as a (B, 1) column
        return 0.5 * (r * r).sum(-1), torch.ones(B, 1, dtype=r.dtype, device=r.device)
    s = (r * r).reshape(B, M // block, block).sum(-1)
    cost = 0.5 * loss.rho(s).sum(-1)
    w = loss.weight(s).repeat_interleave(block, dim=-1)  # (B, M)
    return cost, w


def _normal_equations(J, r, w):
    Jw = J if w.shape[-1] == 1 else J * w.unsqueeze(-1)
    A = Jw.transpose(-1, -2) @ J  # (B, D, D)
    g = (Jw.transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)  # (B, D)
    return A, g


def _tangent_norm(params, prob):
    total = 0.0
    for i in prob.free:
        total = total + params[i].reshape(params[i].shape[0], -1).pow(2).sum(-1)
    return torch.sqrt(total)


def levenberg_marquardt(
    residual_fn: Callable[..., torch.Tensor],
    params: Sequence[torch.Tensor],
    *,
    manifolds: Sequence[str] | None = None,
    fixed: Sequence[int] = (),
    jacobian_fn: Callable[..., Sequence[torch.Tensor]] | None = None,
    normal_equations_fn: Callable[..., tuple[torch.Tensor, torch.Tensor]] | None = None,
    config: LMConfig | None = None,
) -> LMResult:
    """Minimise ``0.5 * sum rho(||r||^2)`` for a batch of small problems.

    Args:
        residual_fn: ``residual_fn(*blocks) -> (B, M)`` residuals for blocks shaped like
            ``params``.  Must be built from torch operations (it is differentiated with
            forward-mode autodiff unless ``jacobian_fn`` is given); it may close over batched
            data tensors.
        params: initial parameter blocks, each ``(B, *shape)``.
        manifolds: per-block manifold ("euclidean", "so3", "se3"); default all euclidean.
        fixed: indices of blocks held fixed.
        jacobian_fn: optional analytic Jacobian ``jacobian_fn(*blocks) -> list`` with one
            ``(B, M, d_i)`` tensor per block (tangent coordinates, left perturbation for
            so3/se3); entries of fixed blocks are ignored (may be ``None``).
        normal_equations_fn: optional ``normal_equations_fn(*blocks, r, w) -> (A, g)``, the
            weighted normal equations ``A = J^T W J (B, D, D)`` and ``g = J^T W r (B, D)`` over
            the free blocks' tangent coordinates, given the residuals ``r (B, M)`` and the
            robust weights ``w`` (``(B, M)``, or ``(B, 1)`` of ones for plain least squares).
            For problems whose Jacobian is sparse with a known structure (e.g. per-view pose
            blocks) this avoids the dense ``J^T J``; the iterations use it instead of the
            Jacobian, which is still needed (``jacobian_fn`` or autodiff) for the implicit
            gradients.
        config: :class:`LMConfig` (defaults if ``None``).

    Returns:
        :class:`LMResult` with the optimised ``params`` and a :class:`LMReport`.

    Raises:
        ValueError / TypeError: inconsistent blocks, manifolds or residual shapes; float16.
        ShapeError: blocks of shapes ``residual_fn`` fails on (an ``IndexError`` or
            ``RuntimeError`` of its first call, chained).

    Examples:
        >>> t = torch.linspace(0, 1, 20, dtype=torch.float64)
        >>> y = 2.0 * torch.exp(-1.5 * t)
        >>> fn = lambda p: p[:, :1] * torch.exp(p[:, 1:] * t) - y
        >>> res = levenberg_marquardt(fn, [torch.tensor([[1.0, 0.0]], dtype=torch.float64)])
        >>> [round(v, 6) for v in res.params[0][0].tolist()], bool(res.report.converged.all())
        ([2.0, -1.5], True)
    """
    cfg = config or LMConfig()
    params, manifolds, fixed = _check_inputs(params, manifolds, fixed)
    params = [p.detach() for p in params]
    prob = _Problem(residual_fn, jacobian_fn, params, manifolds, fixed, normal_equations_fn)
    loss = get_loss(cfg.loss, cfg.loss_scale)
    B = params[0].shape[0]
    dev = params[0].device
    report = LMReport()
    with torch.no_grad():
        try:
            r = prob.residuals(params)
        except (IndexError, RuntimeError) as e:  # the blocks do not fit the residual function
            shapes = ", ".join(f"params[{i}] {tuple(p.shape)}" for i, p in enumerate(params))
            raise ShapeError(f"residual_fn failed on the initial parameters ({shapes}): "
                             f"{type(e).__name__}: {e}") from e
        if not bool(torch.isfinite(r).all()):
            raise ValueError("residual_fn returned non-finite residuals at the initial parameters")
        cost, w = _robust_cost_weights(r, loss, cfg.block)
    report.initial_cost = cost.clone()
    report.cost_history.append(cost.clone())
    if prob.D == 0:
        report.reason, report.converged = (
            "no_parameters",
            torch.ones(B, dtype=torch.bool, device=dev),
        )
        report.reasons, report.final_cost = ["no_parameters"] * B, cost
        return LMResult(params, report)
    iterate = _iterate_single if B == 1 else _iterate_batched
    params, cost, code, it = iterate(prob, params, r, w, cost, loss, cfg, report)
    reasons = [_REASONS[c] for c in code.tolist()]
    report.iterations = it
    report.converged = code != 0
    report.reasons = reasons
    report.reason = _summary(reasons)
    if cfg.implicit_grad:
        params, cost = _attach_gradients(prob, params, loss, cfg.block, cost)
    report.final_cost = cost.detach()
    return LMResult(params, report)


def _iterate_batched(prob, params, r, w, cost, loss, cfg, report):
    """The LM loop for ``B > 1`` problems, all bookkeeping in ``(B,)`` tensors."""
    B, dev, dt = r.shape[0], r.device, r.dtype
    # per-problem stop codes (index into _REASONS; 0 = still running), kept on the device so
    # that an iteration synchronises with the host once
    code = torch.zeros(B, dtype=torch.int8, device=dev)
    nu = torch.full((B,), 2.0, dtype=dt, device=dev)
    mu = torch.full((B,), cfg.tau, dtype=dt, device=dev)  # Marquardt scaling: mu_0 = tau
    tiny = torch.finfo(dt).tiny
    need_jac = True
    it = 0
    for it in range(1, cfg.max_iterations + 1):  # noqa: B007 - ``it`` is reported
        with torch.no_grad():
            if need_jac:
                A, g = prob.normal_equations(params, r, w)
                scale = damping_scale(A)
                code = _stop(code, g.abs().amax(-1) <= cfg.gtol, 1)
                if not bool((code == 0).any()):
                    it -= 1
                    break
            active = code == 0
            lam = mu if cfg.method == "lm" else torch.zeros_like(mu)
            step = solve_damped_dense(A, g, lam, scale)
            step = torch.where(active.unsqueeze(-1), step, torch.zeros_like(step))
            new_params = prob.apply(params, step, values_only=True)
            r_new = prob.residuals(new_params)
            finite = torch.isfinite(r_new).all(-1)
            r_new = torch.where(finite.unsqueeze(-1), r_new, r)
            cost_new, w_new = _robust_cost_weights(r_new, loss, cfg.block)
            predicted = model_decrease(A, g, step)
            decrease = cost - cost_new
            gain = decrease / torch.where(predicted > 0, predicted, torch.ones_like(predicted))
            # a step within the step tolerance stops its problem without being taken
            small = step.norm(dim=-1) <= cfg.xtol * (_tangent_norm(params, prob) + cfg.xtol)
            accept = active & ~small & accepts(decrease, predicted, finite,
                                               0.0 if cfg.method == "lm" else None)
            mu, nu = nielsen_damping(mu, nu, accept, gain, active)
            params = [
                torch.where(_bmask(accept, p), np_, p)
                for p, np_ in zip(params, new_params, strict=True)
            ]
            rel_dec = decrease / cost.clamp_min(tiny)
            acc = accept.unsqueeze(-1)
            r = torch.where(acc, r_new, r)
            w = w_new if w_new.shape[-1] == 1 else torch.where(acc, w_new, w)
            cost = torch.where(accept, cost_new, cost)
            report.cost_history.append(cost)
            code = _stop(code, small, 2)
            code = _stop(code, accept & (rel_dec.abs() <= cfg.ftol) | (cost <= tiny), 3)
            running, need_jac = torch.stack([(code == 0).any(), accept.any()]).tolist()
            if not running:
                break
    return params, cost, code, it


def _iterate_single(prob, params, r, w, cost, loss, cfg, report):
    """One problem: :func:`~torchcam3d.optim._loop.lm_loop` on host scalars, one ``tolist()``
    per trial step, so an iteration costs a few tensor operations besides the residual and
    Jacobian."""
    dt, dev = r.dtype, r.device

    def linearize(state):  # and the tangent norm of the point, for the step test
        params, r, w, _ = state
        A, g = prob.normal_equations(params, r, w)
        return A, g, damping_scale(A), _tangent_norm(params, prob)[0]

    def trial(state, lin, mu):
        params = state[0]
        A, g, scale, xnorm = lin
        step = solve_damped_dense(A, g, mu, scale)
        new_params = prob.apply(params, step, values_only=True)
        r_new = prob.residuals(new_params)
        cost_new, w_new = _robust_cost_weights(r_new, loss, cfg.block)
        predicted = model_decrease(A, g, step)[0]
        cn, pred, finite, step_norm, xn = torch.stack([
            cost_new[0], predicted, torch.isfinite(r_new).all().to(dt),
            step.norm(), xnorm,
        ]).tolist()
        return Trial((new_params, r_new, w_new, cost_new), cn if finite > 0 else math.inf, pred,
                     small=step_norm <= cfg.xtol * (xn + cfg.xtol))

    with torch.no_grad():
        out = lm_loop(
            (params, r, w, cost), float(cost[0]), linearize, trial,
            max_iterations=cfg.max_iterations, tau=cfg.tau if cfg.method == "lm" else 0.0,
            ftol=cfg.ftol, gtol=cfg.gtol, gradient=lambda lin: float(lin[1].abs().amax()),
            accept_ratio=0.0 if cfg.method == "lm" else None,
        )
    params, _, _, cost = out.state
    report.cost_history.extend(
        torch.tensor([c], dtype=dt, device=dev) for c in out.costs
    )
    code = _REASONS.index(out.reason)
    return params, cost, torch.tensor([code], dtype=torch.int8, device=dev), out.iterations


_REASONS = ("max_iterations", "gradient", "step", "cost")


def _stop(code, mask, value):
    """Set stop code ``value`` where ``mask`` holds for a problem that is still running."""
    return torch.where((code == 0) & mask, torch.full_like(code, value), code)


def _bmask(mask, p):
    return mask.reshape((-1,) + (1,) * (p.dim() - 1))


def _summary(reasons):
    uniq = sorted(set(reasons))
    if len(uniq) == 1:
        return uniq[0]
    if "max_iterations" in uniq:
        return "max_iterations"
    return "+".join(uniq)


def _attach_gradients(prob, params, loss, block, cost):
    """One differentiable Gauss-Newton step at the detached solution (implicit gradients)."""
    if not torch.is_grad_enabled():
        return params, cost
    with torch.enable_grad():
        r = prob.residuals(params)
        if not r.requires_grad:
            return params, cost
        with torch.no_grad():
            J = prob.jacobian(params, r.detach())
            _, w = _robust_cost_weights(r.detach(), loss, block)
        A, _ = _normal_equations(J, r.detach(), w)
        g = ((J * w.unsqueeze(-1)).transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)
        # Jacobi-scaled solve: parameters of very different scales (pixels vs radians) make
        # A badly scaled; an absolute ridge would bias the weakly constrained directions.
        diag = torch.diagonal(A, dim1=-2, dim2=-1)
        floor = diag.amax(-1, keepdim=True) * torch.finfo(A.dtype).eps
        d = torch.maximum(diag, floor).rsqrt()  # (B, D)
        As = A * d.unsqueeze(-1) * d.unsqueeze(-2)
        step = -d * torch.linalg.solve(As, d * g)
        step = step - step.detach()  # value zero, gradient of the implicit step
        out = prob.apply(params, step)
        out = [o if i in prob.free else params[i] for i, o in enumerate(out)]
    return out, cost
