"""SL(3): homographies with unit determinant, 8-dof tangent vectors ``h (..., 8)``.

Generator basis (the order of BARF's official planar code, ``warp.py`` / ``lie.sl3_to_SL3`` of
Lin et al., "BARF: Bundle-Adjusting Neural Radiance Fields", ICCV 2021), so that
``sl3_hat(h)`` is::

    [[ h5,       h3, h1],
     [ h4, -h5 - h6, h2],
     [ h7,       h8, h6]]

with ``h = (h1, ..., h8)``: ``h1, h2`` translate x and y, ``h3, h4`` shear, ``h5, h6`` scale
(``diag(1, -1, 0)`` and ``diag(0, -1, 1)``), ``h7, h8`` are the projective terms.  The matrix is
traceless, so ``det(sl3_exp(h)) = exp(tr) = 1``.
"""

from __future__ import annotations

import torch

from .._checks import (
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
)

__all__ = ["sl3_hat", "sl3_vee", "sl3_exp", "sl3_log", "sl3_act"]


def sl3_hat(h: torch.Tensor) -> torch.Tensor:
    """``(..., 8) -> (..., 3, 3)`` traceless matrix in BARF's generator order (module docstring).

    Examples:
        >>> sl3_hat(torch.arange(1.0, 9.0))
        tensor([[  5.,   3.,   1.],
                [  4., -11.,   2.],
                [  7.,   8.,   6.]])
    """
    check_shape(h, ("...", 8), "h")
    h1, h2, h3, h4, h5, h6, h7, h8 = h.unbind(-1)
    return torch.stack((h5, h3, h1, h4, -h5 - h6, h2, h7, h8, h6), dim=-1).unflatten(-1, (3, 3))


def sl3_vee(A: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`sl3_hat`; a trace is removed first (orthogonal projection onto sl(3)).

    Examples:
        >>> h = torch.arange(1.0, 9.0)
        >>> torch.equal(sl3_vee(sl3_hat(h)), h)
        True
    """
    check_shape(A, ("...", 3, 3), "A")
    third = A.diagonal(dim1=-2, dim2=-1).sum(-1) / 3
    return torch.stack(
        (
            A[..., 0, 2], A[..., 1, 2], A[..., 0, 1], A[..., 1, 0],
            A[..., 0, 0] - third, A[..., 2, 2] - third, A[..., 2, 0], A[..., 2, 1],
        ),
        dim=-1,
    )


def sl3_exp(h: torch.Tensor) -> torch.Tensor:
    """Exponential map sl(3) -> SL(3): ``matrix_exp(sl3_hat(h))``, determinant exactly 1.

    Differentiable through :func:`torch.linalg.matrix_exp` (exact Fréchet-derivative backward).

    Args:
        h: ``(..., 8)`` in BARF's generator order.

    Returns:
        ``(..., 3, 3)`` homographies.

    Examples:
        >>> H = sl3_exp(torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        >>> H[0, 2].item() == 0.10000000149011612, round(torch.linalg.det(H).item(), 6)
        (True, 1.0)
    """
    check_shape(h, ("...", 8), "h")
    check_floating(h, "h")
    return torch.linalg.matrix_exp(sl3_hat(h))


def _frechet_exp(X: torch.Tensor) -> torch.Tensor:
    """Fréchet derivative of ``expm`` at ``X (..., 3, 3)`` as a ``(..., 9, 9)`` matrix.

    Column ``k`` is ``vec(L(X, E_k))`` with ``exp([[X, E], [0, X]]) = [[e^X, L(X, E)], [0, e^X]]``
    (Higham, "Functions of Matrices", 2008, eq. 3.16).
    """
    n = X.shape[-1]
    eye9 = torch.eye(n * n, dtype=X.dtype, device=X.device).reshape(n * n, n, n)
    big = X.new_zeros(*X.shape[:-2], n * n, 2 * n, 2 * n)
    big[..., :n, :n] = X.unsqueeze(-3)
    big[..., n:, n:] = X.unsqueeze(-3)
    big[..., :n, n:] = eye9
    L = torch.linalg.matrix_exp(big)[..., :n, n:]  # (..., 9, 3, 3)
    return L.flatten(-2).transpose(-1, -2)


def _sqrtm(M: torch.Tensor, max_iters: int = 30) -> torch.Tensor:
    """Principal square root by the Denman-Beavers iteration (quadratic convergence)."""
    Y, Z = M, torch.eye(3, dtype=M.dtype, device=M.device).expand_as(M)
    tol = 4 * torch.finfo(M.dtype).eps
    for _ in range(max_iters):
        Y_next, Z = 0.5 * (Y + torch.linalg.inv(Z)), 0.5 * (Z + torch.linalg.inv(Y))
        done = bool(((Y_next - Y).abs().amax() <= tol * Y_next.abs().amax()).all())
        Y = Y_next
        if done:
            break
    return Y


def _logm_near(M: torch.Tensor) -> torch.Tensor:
    """Principal matrix log by inverse scaling and squaring (Higham 2008, sec. 11.5).

    Square roots until ``|M - I|_F < 0.25``, then ``log(M) = 2 atanh(Z)``,
    ``Z = (M - I)(M + I)^{-1}`` (``|Z| < 0.15``), summed to ``Z^27 / 27`` (remainder < 1e-22).
    """
    eye = torch.eye(3, dtype=M.dtype, device=M.device).expand_as(M)
    k = 0
    while k < 64 and bool((torch.linalg.matrix_norm(M - eye) >= 0.25).any()):
        M = _sqrtm(M)
        k += 1
    Zm = torch.linalg.solve(M + eye, M - eye)  # commutes with M: the order does not matter
    Z2 = Zm @ Zm
    acc = torch.zeros_like(Zm)
    term = Zm
    for j in range(14):
        acc = acc + term / (2 * j + 1)
        term = term @ Z2
    return 2 * acc * (2.0**k)


class _SL3Log(torch.autograd.Function):
    """Matrix log with the implicit-function backward ``dX = L_exp(X)^{-1}[dM]``."""

    @staticmethod
    def forward(M: torch.Tensor) -> torch.Tensor:
        return _logm_near(M)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad):
        (X,) = ctx.saved_tensors
        L = _frechet_exp(X)  # vec(dM) = L vec(dX)  =>  grad_M = L^{-T} grad_X
        g = torch.linalg.solve(L.transpose(-1, -2), grad.flatten(-2).unsqueeze(-1))
        return g.squeeze(-1).unflatten(-1, (3, 3))


def sl3_log(H: torch.Tensor) -> torch.Tensor:
    """Logarithm SL(3) -> sl(3) (principal branch), the inverse of :func:`sl3_exp`.

    ``H`` is first scaled to unit determinant (``H / det(H)^(1/3)``), so any homography with
    positive determinant is accepted (homographies are defined up to scale).  The principal log
    exists when ``H`` has no eigenvalue on the closed negative real axis.  Gradients use the
    implicit function theorem (inverse of the Fréchet derivative of ``expm``), not the
    unrolled iterations.  Internally computed in float64 and returned in ``H``'s dtype.

    Args:
        H: ``(..., 3, 3)`` with ``det(H) > 0``.

    Returns:
        ``(..., 8)`` in BARF's generator order.

    Raises:
        ValueError: if a determinant is not positive or ``H`` is not finite.

    Examples:
        >>> h = torch.tensor([0.1, -0.2, 0.05, 0.02, 0.1, -0.1, 0.01, 0.03], dtype=torch.float64)
        >>> torch.allclose(sl3_log(sl3_exp(h)), h, atol=1e-12)
        True
    """
    check_shape(H, ("...", 3, 3), "H")
    check_supported_float(H, "H")
    check_finite(H, "H")
    det = torch.linalg.det(H)
    if bool((det <= 0).any()):
        raise ValueError("H must have a positive determinant (scale it by -1 if it is negative)")
    M = H / det.pow(1.0 / 3)[..., None, None]
    # The iterations run in float64 (the result is cast back to H's dtype): in float32 the
    # square roots and the series lose about a decimal digit to rounding otherwise.
    X = _SL3Log.apply(M.to(torch.float64)).to(H.dtype)
    return sl3_vee(X)


def sl3_act(H: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Homography action on 2D points: ``H (..., 3, 3)``, ``points (..., N, 2) -> (..., N, 2)``.

    ``x' = (H [x, 1])[:2] / (H [x, 1])[2]``. ``H`` is any invertible 3x3 matrix (its scale does
    not matter, so it need not have unit determinant); its batch dimensions broadcast against
    those of ``points``. This is the one implementation that ``geometry.apply_homography`` and
    the planar experiment in ``refine`` share (both may import ``lie``). Points mapped to the
    line at infinity give ``inf``/``nan``, as the formula does.

    Examples:
        >>> H = torch.tensor([[2.0, 0, 1], [0, 2, 0], [0, 0, 1]])
        >>> sl3_act(H, torch.tensor([[1.0, 1.0]])).tolist()
        [[3.0, 2.0]]
    """
    check_shape(H, ("...", 3, 3), "H")
    check_shape(points, ("...", 2), "points")
    check_same_device_dtype(("H", H), ("points", points))
    xyw = points @ H[..., :2].transpose(-1, -2) + H[..., 2].unsqueeze(-2)
    return xyw[..., :2] / xyw[..., 2:]
