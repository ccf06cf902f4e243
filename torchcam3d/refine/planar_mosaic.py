"""Fast planar alignment: a dense mosaic field and coarse-to-fine Levenberg-Marquardt warps.

The CPU-fast method behind ``field: mosaic`` of :mod:`torchcam3d.refine.planar`. The image
field is a dense pixel grid over the image plane, estimated in closed form at every step as
the window-weighted mosaic of the patches warped back through the current warps: for patch
``j`` the weighted colours ``S_j = w_j T_j(H_j^-1 p)`` and weights ``C_j = w_j(H_j^-1 p)``,
with ``w_j`` a window that falls smoothly to 0 at the patch border. Patch ``i`` is compared
with the mosaic of the *other* patches (leave-one-out, so it cannot match its own copy)
through the linear residual ``r_i(x) = S(H_i x) - C(H_i x) T_i(x)``, which is 0 at the true
warps wherever the patches overlap and needs no division.

Coarse to fine (the role of BARF's schedule): the residual is low-passed with a Gaussian whose
width ``sigma`` falls geometrically from ``blur[0]`` to ``blur[1]`` pixels over the progress
range ``coarse_to_fine = (s, e)`` and is 0 after ``e``; the warp parameters are released as the
blur shrinks (translation first, then scale ``h5, h6``, shear ``h3, h4`` and the projective
``h7, h8``, at the blur widths ``dof_blur``), and the patches other than the fixed patch 0 are
faded into the mosaic over the progress range ``reference_ramp`` (before it every patch is
aligned to patch 0 alone). Each step is one damped Gauss-Newton (Levenberg-Marquardt) step per
patch on the blurred residual, accepted only if it lowers the residual energy per unit of
overlap (``|G * r|^2 / |G * C|^2``; a plain ``|G * r|^2`` would reward sliding off the
mosaic). Patch 0 stays at the identity. ``coarse_to_fine = None`` (the baseline) uses the full
resolution and all 8 parameters from the first step. No ground truth is used.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .._checks import ShapeError, check_shape
from ..lie.sl3 import sl3_act, sl3_hat

__all__ = ["gaussian_lowpass", "sl3_exp_jacobian", "homography_point_jacobian",
           "MosaicAligner"]


def gaussian_lowpass(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian low-pass of ``x (B, C, h, w)`` with width ``sigma`` pixels (zero padding).

    For ``sigma >= 3`` the map is first average-pooled by the largest power of two ``k`` with
    ``k <= sigma / 1.5`` (the result is then ``(B, C, h // k, w // k)``); then a separable
    Gaussian of ``sqrt(sigma^2 - k^2 / 12) / k`` cells (truncated at 3 of them) is applied, the
    ``k x k`` box (a pixel's own box when ``k = 1``) counting for ``k^2 / 12`` of the variance.
    ``sigma <= 0.3`` returns ``x``. Linear, so blurring a residual blurs both of its terms
    identically.

    Examples:
        >>> gaussian_lowpass(torch.ones(1, 1, 32, 32), 6.0).shape
        torch.Size([1, 1, 8, 8])
    """
    check_shape(x, ("B", "C", "h", "w"), "x")
    if sigma <= 0.3:
        return x
    k = 1
    while 2 * k <= sigma / 1.5:
        k *= 2
    if k > 1:
        x = F.avg_pool2d(x, k)
    s = math.sqrt(max(sigma**2 - k * k / 12, 1e-4)) / k
    rad = int(math.ceil(3 * s))
    t = torch.arange(-rad, rad + 1, dtype=x.dtype, device=x.device)
    g = torch.exp(-0.5 * (t / s) ** 2)
    g = g / g.sum()
    b, c, h, w = x.shape
    y = x.reshape(b * c, 1, h, w)
    y = F.conv2d(y, g.view(1, 1, 1, -1), padding=(0, rad))
    y = F.conv2d(y, g.view(1, 1, -1, 1), padding=(rad, 0))
    return y.reshape(b, c, h, w)


def sl3_exp_jacobian(h: torch.Tensor) -> torch.Tensor:
    """Exact derivative ``d expm(A(h)) / d h`` ``(N, 3, 3, 8)`` for ``h (N, 8)``.

    Uses the block identity ``expm([[A, E], [0, A]])[:3, 3:] = D expm(A)[E]``.

    Examples:
        >>> sl3_exp_jacobian(torch.zeros(1, 8))[0, 0, 2, 0]  # d H_13 / d h1 at 0
        tensor(1.)
    """
    n = check_shape(h, ("N", 8), "h")["N"]
    A = sl3_hat(h)  # (N, 3, 3)
    E = sl3_hat(torch.eye(8, dtype=h.dtype, device=h.device))  # (8, 3, 3)
    block = h.new_zeros(n, 8, 6, 6)
    block[..., :3, :3] = A[:, None]
    block[..., 3:, 3:] = A[:, None]
    block[..., :3, 3:] = E[None]
    return torch.linalg.matrix_exp(block)[..., :3, 3:].permute(0, 2, 3, 1)


def homography_point_jacobian(xy: torch.Tensor, H: torch.Tensor,
                              dH: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Warped points ``(N, P, 2)`` and their Jacobian ``(N, P, 2, K)`` w.r.t. ``K`` parameters.

    Args:
        xy: ``(P, 2)`` points.
        H: ``(N, 3, 3)`` homographies.
        dH: ``(N, 3, 3, K)`` derivatives of ``H``.

    Examples:
        >>> H = torch.eye(3)[None]; dH = sl3_exp_jacobian(torch.zeros(1, 8))
        >>> homography_point_jacobian(torch.zeros(1, 2), H, dH)[1][0, 0, :, :2]
        tensor([[1., 0.],
                [0., 1.]])
    """
    check_shape(xy, ("P", 2), "xy")
    n = check_shape(H, ("N", 3, 3), "H")["N"]
    if check_shape(dH, ("N", 3, 3, "K"), "dH")["N"] != n:
        raise ShapeError(f"dH must have one derivative per homography: H has {n}, "
                         f"dH has {dH.shape[0]}")
    ph = torch.cat((xy, torch.ones_like(xy[:, :1])), -1)  # (P, 3)
    u = torch.einsum("nbc,pc->npb", H, ph)  # (N, P, 3)
    v = torch.einsum("nbck,pc->npbk", dH, ph)  # (N, P, 3, K)
    warped = u[..., :2] / u[..., 2:]
    jac = (v[..., :2, :] - warped[..., None] * v[..., 2:, :]) / u[..., 2:, None]
    return warped, jac


class MosaicAligner:
    """State of the mosaic method for one run (see the module docstring).

    Args:
        targets: ``(N, 3, c, c)`` patches.
        xy: ``(c * c, 2)`` normalised patch pixel centres (row-major), as ``planar._crop_grid``.
        height, width: image size in pixels (the mosaic covers the whole image).
        window_ramp: width in pixels of the window's fall-off at the patch border.
        damping: initial Levenberg-Marquardt damping (relative to the diagonal).
    """

    def __init__(self, targets: torch.Tensor, xy: torch.Tensor, height: int, width: int,
                 window_ramp: float = 8.0, damping: float = 1.0):
        c = check_shape(targets, ("N", 3, "c", "c"), "targets")["c"]
        if check_shape(xy, ("P", 2), "xy")["P"] != c * c:
            raise ShapeError(f"xy must hold the c * c = {c * c} patch pixel centres, "
                             f"got {xy.shape[0]}")
        self.targets = targets
        self.n, _, self.c, _ = targets.shape
        self.xy = xy
        self.height, self.width = height, width
        m = max(height, width)
        self.pixel = 2.0 / m  # one pixel in normalised units
        self.half = float(xy[:, 0].max()) + self.pixel / 2  # patch half-width (pixel edges)
        self.ramp = window_ramp
        ys = ((torch.arange(height, dtype=xy.dtype) + 0.5) / height * 2 - 1) * height / m
        xs = ((torch.arange(width, dtype=xy.dtype) + 0.5) / width * 2 - 1) * width / m
        Y, X = torch.meshgrid(ys, xs, indexing="ij")
        self.pix = torch.stack((X, Y), -1).reshape(-1, 2)
        self.scale = xy.new_tensor([m / width, m / height])
        self.tw = torch.cat((targets, torch.ones_like(targets[:, :1])), 1)  # colours + weight
        self.damping = torch.full((self.n,), float(damping), dtype=xy.dtype)

    def window(self, q: torch.Tensor) -> torch.Tensor:
        """Patch window ``(...,)`` at patch coordinates ``q (..., 2)``: 1 inside, 0 outside."""
        d = ((self.half - q.abs()) / (self.ramp * self.pixel)).clamp(0, 1)
        s = (1 - torch.cos(math.pi * d)) / 2
        return s[..., 0] * s[..., 1]

    def back_warp(self, H: torch.Tensor) -> torch.Tensor:
        """``(N, 4, height, width)``: each patch's weighted colours and weight on the image."""
        q = sl3_act(torch.linalg.inv(H), self.pix.expand(self.n, -1, -1))
        grid = (q / self.half).unsqueeze(1)
        s = F.grid_sample(self.tw, grid, mode="bilinear", padding_mode="border",
                          align_corners=False)[:, :, 0]
        return (s * self.window(q)[:, None]).reshape(self.n, 4, self.height, self.width)

    def mosaic(self, H: torch.Tensor, others: float = 1.0) -> torch.Tensor:
        """Normalised mosaic ``(3, height, width)`` of all patches (the fitted field)."""
        B = self.back_warp(H)
        B[1:] *= others
        S = B.sum(0)
        return S[:3] / S[3:].clamp_min(1e-6)

    def leave_one_out(self, H: torch.Tensor, others: float = 1.0) -> torch.Tensor:
        """``(N, 4, height, width)``: for each patch, the weighted mosaic of the other ones."""
        B = self.back_warp(H)
        B[1:] *= others
        return B.sum(0, keepdim=True) - B

    def residual_score(self, warp: torch.Tensor, sigma: float = 0.0,
                       others: float = 1.0) -> torch.Tensor:
        """``(N,)`` blurred residual energy per unit of overlap, ``|G * r|^2 / |G * C|^2``."""
        from ..lie import sl3_exp

        H = sl3_exp(warp)
        return self._score(self.leave_one_out(H, others), H, sigma)

    def _sample(self, maps: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        """``maps (N, C, h, w)`` at ``pts (N, P, 2)`` -> ``(N, C, c, c)``."""
        grid = (pts * self.scale).unsqueeze(1)
        out = F.grid_sample(maps, grid, mode="bilinear", align_corners=False)[:, :, 0]
        return out.reshape(maps.shape[0], maps.shape[1], self.c, self.c)

    def _score(self, M: torch.Tensor, H: torch.Tensor, sigma: float) -> torch.Tensor:
        sc = self._sample(M, sl3_act(H, self.xy.expand(self.n, -1, -1)))
        r = gaussian_lowpass(sc[:, :3] - sc[:, 3:] * self.targets, sigma)
        cover = gaussian_lowpass(sc[:, 3:], sigma)
        return r.square().flatten(1).sum(1) / cover.square().flatten(1).sum(1).clamp_min(1e-12)

    def step(self, warp: torch.Tensor, sigma: float, free: torch.Tensor,
             others: float) -> tuple[torch.Tensor, float]:
        """One LM step of patches ``1..N-1``; returns the new ``(N, 8)`` warps and the score.

        Args:
            warp: ``(N, 8)`` current sl(3) warps (row 0 stays 0).
            sigma: residual blur in pixels.
            free: ``(8,)`` bool, the parameters being estimated.
            others: weight of patches ``1..N-1`` in the mosaic (patch 0 has 1).
        """
        from ..lie import sl3_exp

        n, c = self.n, self.c
        H = sl3_exp(warp)
        M = self.leave_one_out(H, others)  # (N, 4, h, w)
        pts, jac = homography_point_jacobian(self.xy, H, sl3_exp_jacobian(warp))
        gx = F.pad((M[..., 2:] - M[..., :-2]) / 2, (1, 1))
        gy = F.pad((M[..., 2:, :] - M[..., :-2, :]) / 2, (0, 0, 1, 1))
        grads = torch.cat((gx, gy), 1) / self.pixel  # (N, 8, h, w): d/dx of (S, C), then d/dy
        sc = self._sample(torch.cat((M, grads), 1), pts)  # (N, 12, c, c)
        t = self.targets
        r = sc[:, :3] - sc[:, 3:4] * t
        gx = sc[:, 4:7] - sc[:, 7:8] * t
        gy = sc[:, 8:11] - sc[:, 11:12] * t
        jr = jac.reshape(n, c, c, 2, 8).permute(0, 3, 4, 1, 2)  # (N, 2, 8, c, c)
        J = gx[:, :, None] * jr[:, None, 0] + gy[:, :, None] * jr[:, None, 1]  # (N, 3, 8, c, c)
        Jb = gaussian_lowpass(J.reshape(n, 24, c, c), sigma).reshape(n, 3, 8, -1)
        Jb = Jb.permute(0, 2, 1, 3).reshape(n, 8, -1) * free[:, None]
        rb = gaussian_lowpass(r, sigma).reshape(n, -1)
        A = Jb @ Jb.transpose(1, 2) + torch.diag_embed((~free).to(r.dtype)).expand(n, 8, 8)
        b = (Jb @ rb[..., None])[..., 0]
        A[0], b[0] = torch.eye(8, dtype=r.dtype), 0.0
        best = self._score(M, H, sigma)
        for _ in range(8):
            diag = torch.diag_embed(A.diagonal(dim1=1, dim2=2))
            delta = -torch.linalg.solve(A + self.damping[:, None, None] * diag, b)
            delta[0] = 0.0
            trial = warp + delta
            score = self._score(M, sl3_exp(trial), sigma)
            ok = score < best
            ok[0] = True
            warp = torch.where(ok[:, None], trial, warp)
            best = torch.where(ok, score, best)
            self.damping = torch.where(ok, self.damping / 3, self.damping * 4).clamp(1e-4, 1e4)
            if ok.all():
                break
        return warp, float(best[1:].mean())
