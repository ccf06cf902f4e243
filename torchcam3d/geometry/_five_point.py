"""Five-point relative pose (essential matrix) by the action-matrix method, batched.

Stewenius, Engels & Nister, "Recent developments on direct relative orientation", ISPRS J.
Photogrammetry 2006 (the Groebner-basis form of Nister's 2004 solver): with
``E = x X + y Y + z Z + W`` spanning the null space of the five epipolar constraints, the ten
cubic constraints ``det E = 0`` and ``2 E E^T E - tr(E E^T) E = 0`` are reduced by Gauss-Jordan
elimination of their 10 x 20 coefficient matrix, and the solutions are eigenvectors of the
10 x 10 action matrix of multiplication by ``x`` on the basis
``(x^2, xy, xz, y^2, yz, z^2, x, y, z, 1)``.
"""

from __future__ import annotations

import torch

__all__ = ["essential_five_point"]

_CUBIC = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
]
_BASIS = [
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
]
_MONOS = _CUBIC + _BASIS
_INDEX = {m: i for i, m in enumerate(_MONOS)}
_LINEAR = _BASIS[6:]  # x, y, z, 1: the coefficients of X, Y, Z, W
_TABLES: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}
_v = torch.tensor([1.0, -2.0, 3.0, 1.5], dtype=torch.float64)
_MIX = torch.eye(4, dtype=torch.float64) - 2 * torch.outer(_v, _v) / (_v @ _v)  # Householder


def _product_tables(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """``I2 (16,)``: the index in ``_BASIS`` (the monomials of degree <= 2) of the product
    ``l_a l_b`` of two linear monomials (flattened ``(a, b)``); ``I3 (40,)``: the index in
    ``_MONOS`` of the product of a monomial of degree <= 2 and a linear one (flattened
    ``(p, a)``).  Coefficients of products are collected by ``index_add`` on these (small
    matmuls with 0/1 tables cost more on CPU, most of all on busy cores)."""
    key = (dtype, device)
    if key not in _TABLES:
        I2 = [_BASIS.index(tuple(u + v for u, v in zip(a, b, strict=True)))
              for a in _LINEAR for b in _LINEAR]
        I3 = [_INDEX[tuple(u + v for u, v in zip(q, a, strict=True))]
              for q in _BASIS for a in _LINEAR]
        _TABLES[key] = (torch.tensor(I2, device=device), torch.tensor(I3, device=device))
    return _TABLES[key]


def _collect(x: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """Sum the last axis of ``x`` into ``size`` monomials by ``index``."""
    return x.new_zeros(*x.shape[:-1], size).index_add_(-1, index, x)


def _bmm3(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a (K, m, 3) @ b (K, 3, n)`` as three broadcast products (batched matmuls of such
    small matrices cost far more than their arithmetic on CPU)."""
    return (a[:, :, 0, None] * b[:, None, 0] + a[:, :, 1, None] * b[:, None, 1]
            + a[:, :, 2, None] * b[:, None, 2])


def essential_five_point(m1: torch.Tensor, m2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ten essential matrices per sample of five calibrated correspondences.

    Args:
        m1, m2: ``(K, 5, 2)`` normalised image coordinates (``K^-1`` applied) in views 1, 2.

    Returns:
        ``E (K, 10, 3, 3)`` (unit Frobenius norm) and a ``(K, 10)`` mask of the real solutions.
    """
    K = m1.shape[0]
    dt, dev = m1.dtype, m1.device
    h1 = torch.cat([m1, torch.ones_like(m1[..., :1])], -1)
    h2 = torch.cat([m2, torch.ones_like(m2[..., :1])], -1)
    Q = (h2.unsqueeze(-1) * h1.unsqueeze(-2)).flatten(-2)  # (K, 5, 9)
    # An orthonormal basis of the null space: the last four columns of the complete QR
    # factorisation of Q^T (a fraction of the cost of an SVD).  Mix it with a fixed orthogonal
    # matrix: the parametrisation E = xX + yY + zZ + W misses solutions with a zero W
    # coefficient, which happens with a raw basis for coplanar points.
    Qf = torch.linalg.qr(Q.transpose(-1, -2), mode="complete").Q  # (K, 9, 9)
    N = _MIX.to(dt).to(dev) @ Qf[:, :, 5:9].transpose(-1, -2)  # (K, 4, 9)
    X, Y, Z, W = N[:, 0], N[:, 1], N[:, 2], N[:, 3]  # (K, 9)
    # The ten constraints as polynomials in (x, y, z): every entry of E is a linear form with
    # coefficients L (K, 3, 3, 4) on (x, y, z, 1); products of forms are outer products of
    # their coefficients collected into monomials by I2 / I3, sums over an index are three
    # broadcast products.
    I2, I3 = _product_tables(dt, dev)
    L = torch.stack([X, Y, Z, W], -1).reshape(K, 3, 3, 4)  # L[k, i, j, p]
    # E E^T: sum_a L[i, a, p] L[j, a, q] -> (K, 3, 3, 10), degree 2
    A1 = L.permute(0, 1, 3, 2).reshape(K, 12, 3)  # (i p, a)
    A2 = L.permute(0, 2, 1, 3).reshape(K, 3, 12)  # (a, j q)
    EEt = _bmm3(A1, A2).reshape(K, 3, 4, 3, 4).permute(0, 1, 3, 2, 4).reshape(K, 3, 3, 16)
    EEt = _collect(EEt, I2, 10)
    # E E^T E: sum_a EEt[i, a, p] L[a, j, q] -> (K, 3, 3, 10 x 4)
    B1 = EEt.permute(0, 1, 3, 2).reshape(K, 30, 3)  # (i p, a)
    EEtE = _bmm3(B1, L.reshape(K, 3, 12)).reshape(K, 3, 10, 3, 4)
    EEtE = EEtE.permute(0, 1, 3, 2, 4).reshape(K, 9, 40)
    tr = EEt[:, 0, 0] + EEt[:, 1, 1] + EEt[:, 2, 2]  # (K, 10)
    trE = (tr[:, None, :, None] * L.reshape(K, 9, 1, 4)).reshape(K, 9, 40)
    C = _collect(2 * EEtE - trE, I3, 20)  # (K, 9, 20): 2 E E^T E - tr(E E^T) E = 0
    # det E along the first row: cofactors of degree 2, then times the first row's forms
    r1, r2 = L[:, 1], L[:, 2]  # (K, 3, 4)

    def quad(u, v):  # product of two forms (K, 4) -> (K, 10)
        return _collect((u[:, :, None] * v[:, None, :]).reshape(K, 16), I2, 10)

    cof = [
        quad(r1[:, 1], r2[:, 2]) - quad(r1[:, 2], r2[:, 1]),
        quad(r1[:, 2], r2[:, 0]) - quad(r1[:, 0], r2[:, 2]),
        quad(r1[:, 0], r2[:, 1]) - quad(r1[:, 1], r2[:, 0]),
    ]
    cof = torch.stack(cof, 1)  # (K, 3, 10)
    det = _collect((cof[:, :, :, None] * L[:, 0, :, None, :]).sum(1).reshape(K, 40), I3, 20)
    A = torch.cat([det.unsqueeze(1), C], 1)  # (K, 10, 20)
    B, info = torch.linalg.solve_ex(A[..., :10], A[..., 10:])
    ok = (info == 0) & torch.isfinite(B).flatten(1).all(-1)
    B = torch.where(ok[:, None, None], B, torch.zeros_like(B))
    At = torch.zeros(K, 10, 10, dtype=dt, device=dev)
    At[:, :6] = -B[:, :6]  # x * (x^2, xy, xz, y^2, yz, z^2) are the first six cubic monomials
    At[:, 6, 0] = 1  # x * x = x^2
    At[:, 7, 1] = 1  # x * y = xy
    At[:, 8, 2] = 1  # x * z = xz
    At[:, 9, 6] = 1  # x * 1 = x
    evals, evecs = torch.linalg.eig(At)  # right eigenvectors: At b = x b
    v = evecs  # (K, 10, 10) columns
    real = evals.imag.abs() <= 1e-8 * (1 + evals.real.abs())
    vr = v.real
    w = vr[:, 9, :]
    good = real & (w.abs() > 1e-12 * vr.abs().amax(1)) & ok[:, None]
    wsafe = torch.where(good, w, torch.ones_like(w))
    x, y, z = vr[:, 6] / wsafe, vr[:, 7] / wsafe, vr[:, 8] / wsafe  # (K, 10)
    E = (
        x[..., None] * X[:, None]
        + y[..., None] * Y[:, None]
        + z[..., None] * Z[:, None]
        + W[:, None]
    )
    E = E.unflatten(-1, (3, 3))
    E = E / E.flatten(-2).norm(dim=-1).clamp_min(torch.finfo(dt).tiny)[..., None, None]
    return E, good
