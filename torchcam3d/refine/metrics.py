"""Pose alignment and error metrics used to evaluate joint pose refinement.

Evaluation protocol of BARF (``model/barf.py``, ``prealign_cameras`` /
``evaluate_camera_alignment``): a Sim(3) similarity is fitted from the estimated camera centres
to the true ones (Umeyama 1991), the estimated cameras are mapped into the true world frame,
then the geodesic rotation error (degrees) and the error of the ``cam_from_world`` translations
(scene units; papers print it x100) are averaged over the cameras.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
    validate_args,
)
from ..lie import se3_from_rt, se3_inverse

__all__ = [
    "Sim3",
    "umeyama_sim3",
    "apply_sim3_to_cameras",
    "align_cameras",
    "rotation_error_deg",
    "translation_error",
    "pose_errors",
    "common_rotation",
    "pose_error_summary",
    "psnr",
    "ssim",
]


class Sim3(NamedTuple):
    """Similarity ``x_dst = scale * R @ x_src + t``: ``scale ()``, ``R (3, 3)``, ``t (3,)``."""

    scale: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor

    def inverse(self) -> Sim3:
        """The inverse similarity ``x_src = R^T (x_dst - t) / scale``.

        Examples:
            >>> sim = Sim3(torch.tensor(2.0), torch.eye(3), torch.ones(3))
            >>> inv = sim.inverse()
            >>> float(inv.scale), inv.t
            (0.5, tensor([-0.5000, -0.5000, -0.5000]))
        """
        R_inv = self.R.transpose(-1, -2)
        return Sim3(1 / self.scale, R_inv, -(R_inv @ self.t) / self.scale)


def _check_floats(*named: tuple[str, torch.Tensor]) -> None:
    for name, x in named:
        check_floating(x, name)
    check_same_device_dtype(*named)


def umeyama_sim3(points_src: torch.Tensor, points_dst: torch.Tensor) -> Sim3:
    """Least-squares similarity mapping ``points_src`` onto ``points_dst`` (Umeyama 1991).

    Minimises ``sum_i |dst_i - (s R src_i + t)|^2`` over ``s > 0``, ``R`` in SO(3), ``t``;
    the reflection case is handled by the sign correction of Umeyama's eq. 39.

    Args:
        points_src: ``(N, 3)`` points, N >= 3, not all collinear.
        points_dst: ``(N, 3)`` corresponding points.

    Returns:
        :class:`Sim3`.

    Raises:
        ShapeError: for mismatched shapes.
        ValueError: for fewer than 3 points or (near-)collinear source points.

    Examples:
        >>> src = torch.tensor([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        >>> sim = umeyama_sim3(src, 2 * src + 1)
        >>> round(float(sim.scale), 4), sim.t.round(decimals=4)
        (2.0, tensor([1., 1., 1.]))
    """
    n = check_shape(points_src, ("N", 3), "points_src")["N"]
    try:
        check_shape(points_dst, (n, 3), "points_dst")
    except ShapeError as e:
        raise ShapeError(f"{e} (one row per point of points_src)") from None
    _check_floats(("points_src", points_src), ("points_dst", points_dst))
    check_finite(points_src, "points_src")
    check_finite(points_dst, "points_dst")
    if n < 3:
        raise ValueError(f"umeyama_sim3 needs at least 3 points in points_src / points_dst, "
                         f"got {n}")
    mu_s, mu_d = points_src.mean(0), points_dst.mean(0)
    xs, xd = points_src - mu_s, points_dst - mu_d
    var_s = xs.square().sum() / n
    cov = xd.t() @ xs / n  # (3, 3)
    U, S, Vh = torch.linalg.svd(cov)
    if S[1] <= S[0] * torch.finfo(S.dtype).eps * 100:
        raise ValueError("umeyama_sim3: the points are collinear or coincident")
    d = torch.ones(3, dtype=cov.dtype, device=cov.device)
    d[2] = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    R = U @ torch.diag(d) @ Vh
    scale = (S * d).sum() / var_s
    t = mu_d - scale * R @ mu_s
    return Sim3(scale, R, t)


def apply_sim3_to_cameras(cam_from_world: torch.Tensor, sim: Sim3) -> torch.Tensor:
    """Express cameras given in a source world frame in the frame ``x_dst = s R x_src + t``.

    Rotations become ``R_cam @ R^T``, centres ``s R c + t`` (BARF's ``prealign_cameras``).

    Args:
        cam_from_world: ``(N, 4, 4)`` cameras in the source frame.
        sim: the similarity from source to destination frame.

    Returns:
        ``(N, 4, 4)`` cameras in the destination frame.
    """
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    _check_floats(("sim.R", sim.R), ("cam_from_world", cam_from_world))
    centers = se3_inverse(cam_from_world)[..., :3, 3]
    R_new = cam_from_world[..., :3, :3] @ sim.R.t()
    c_new = sim.scale * centers @ sim.R.t() + sim.t
    t_new = -(R_new @ c_new.unsqueeze(-1)).squeeze(-1)
    return se3_from_rt(R_new, t_new)


@validate_args(cam_from_world_est=("N", 4, 4), cam_from_world_true=("N", 4, 4), floating=True)
def align_cameras(cam_from_world_est: torch.Tensor,
                  cam_from_world_true: torch.Tensor) -> tuple[torch.Tensor, Sim3]:
    """Align estimated cameras to the true ones by Sim(3) on their centres.

    Returns:
        ``(cam_from_world_aligned (N, 4, 4), sim)`` with ``sim`` mapping the estimated world
        frame to the true one.
    """
    if cam_from_world_est.shape[0] < 3:
        raise ValueError(f"cam_from_world_est / cam_from_world_true: aligning by Sim(3) needs "
                         f"at least 3 cameras, got {cam_from_world_est.shape[0]}")
    c_est = se3_inverse(cam_from_world_est)[..., :3, 3]
    c_true = se3_inverse(cam_from_world_true)[..., :3, 3]
    sim = umeyama_sim3(c_est, c_true)
    return apply_sim3_to_cameras(cam_from_world_est, sim), sim


@validate_args(R_a=("...", 3, 3), R_b=("...", 3, 3), floating=True, broadcast=True)
def rotation_error_deg(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between rotations, degrees, ``(..., 3, 3) -> (...)``.

    Uses ``atan2(|vee(D - D^T)| / 2, (tr D - 1) / 2)`` with ``D = R_a R_b^T``, accurate near 0
    and near 180 degrees (unlike ``acos``).

    Examples:
        >>> rotation_error_deg(torch.eye(3), torch.eye(3))
        tensor(0.)
    """
    D = R_a @ R_b.transpose(-1, -2)
    skew = torch.stack((D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0],
                        D[..., 1, 0] - D[..., 0, 1]), dim=-1)
    cos = (D.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.atan2(skew.norm(dim=-1) / 2, cos))


@validate_args(cam_from_world_a=("...", 4, 4), cam_from_world_b=("...", 4, 4), floating=True,
               broadcast=True)
def translation_error(cam_from_world_a: torch.Tensor, cam_from_world_b: torch.Tensor):
    """``|t_a - t_b|`` of the ``cam_from_world`` translations, scene units, ``(...)``."""
    return (cam_from_world_a[..., :3, 3] - cam_from_world_b[..., :3, 3]).norm(dim=-1)


@validate_args(cam_from_world_est=("...", 4, 4), cam_from_world_true=("...", 4, 4),
               floating=True)
def pose_errors(cam_from_world_est: torch.Tensor, cam_from_world_true: torch.Tensor,
                align: bool = True, undefined: str = "raise") -> dict[str, torch.Tensor]:
    """Per-camera rotation (degrees) and translation (scene units) errors after alignment.

    Args:
        cam_from_world_est, cam_from_world_true: ``(N, 4, 4)`` cameras.
        align: align the estimates to the truth by Sim(3) on the camera centres first.
        undefined: what to do when the alignment is undefined (estimated centres coincident,
            as for cameras that all start at the identity): ``"raise"`` a ValueError, or
            ``"nan"``: NaN errors and the estimates unaligned.

    Returns:
        dict with ``rotation_deg (N,)``, ``translation (N,)``, ``aligned (N, 4, 4)`` and
        ``sim``: the :class:`Sim3` from the estimated world to the true one (``None`` with
        ``align=False`` or where the alignment is undefined).

    Examples:
        >>> T = torch.eye(4).expand(4, 4, 4).clone(); T[:, :3, 3] = torch.randn(4, 3)
        >>> errs = pose_errors(T, T)
        >>> bool(errs["rotation_deg"].abs().max() < 1e-3)
        True
    """
    if cam_from_world_est.shape != cam_from_world_true.shape:
        raise ShapeError(f"cam_from_world_est {tuple(cam_from_world_est.shape)} and "
                         f"cam_from_world_true {tuple(cam_from_world_true.shape)} differ")
    if undefined not in ("raise", "nan"):
        raise ValueError(f"undefined must be 'raise' or 'nan', got {undefined!r}")
    try:
        aligned, sim = align_cameras(cam_from_world_est, cam_from_world_true) if align \
            else (cam_from_world_est, None)
    except ValueError:
        if undefined == "raise":
            raise
        nan = cam_from_world_est.new_full(cam_from_world_est.shape[:-2], float("nan"))
        return {"rotation_deg": nan, "translation": nan, "aligned": cam_from_world_est,
                "sim": None}
    return {
        "rotation_deg": rotation_error_deg(aligned[..., :3, :3], cam_from_world_true[..., :3, :3]),
        "translation": translation_error(aligned, cam_from_world_true),
        "aligned": aligned,
        "sim": sim,
    }


@validate_args(R_est=("N", 3, 3), R_true=("N", 3, 3), floating=True)
def common_rotation(R_est: torch.Tensor, R_true: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation error shared by all cameras, and what is left of each camera's.

    The error of camera ``i`` in its own frame is ``D_i = R_est_i R_true_i^T`` (``R``: the
    ``cam_from_world`` rotations, after :func:`align_cameras`). Their chordal mean ``C``
    (``sum_i D_i`` projected onto SO(3) by an SVD) is the common part, one rotation of every
    camera against the rig of camera centres that the alignment has fitted; the residual of
    camera ``i`` is the angle of ``C^T D_i``. On a forward-facing capture the alignment
    determines the rig's rotation from centres that span little depth, and most of the
    rotation error can sit in ``C``.

    Returns:
        ``(C (3, 3), residual_deg (N,))``.

    Examples:
        >>> from torchcam3d.lie import so3_exp
        >>> C = so3_exp(torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64))
        >>> R = so3_exp(torch.randn(5, 3, dtype=torch.float64))
        >>> C_est, residual = common_rotation(C @ R, R)
        >>> bool(torch.allclose(C_est, C)), bool(residual.max() < 1e-6)
        (True, True)
    """
    if R_est.shape != R_true.shape:
        raise ShapeError(f"R_est {tuple(R_est.shape)} and R_true {tuple(R_true.shape)} differ")
    D = R_est @ R_true.transpose(-1, -2)
    U, _, Vh = torch.linalg.svd(D.sum(0).double())
    sign = torch.ones(3, dtype=U.dtype, device=U.device)
    sign[2] = torch.sign(torch.linalg.det(U @ Vh))
    C = ((U * sign) @ Vh).to(D.dtype)
    return C, rotation_error_deg(D, C)


def pose_error_summary(errs: dict[str, torch.Tensor],
                       cam_from_world_true: torch.Tensor) -> dict:
    """The pose part of a refinement's ``metrics.json`` from :func:`pose_errors`' result:
    the mean rotation (degrees) and translation (x100) errors, the common rotation of
    :func:`common_rotation` (its angle, and the mean residual once it is removed) and the
    per-camera values (NaN where the alignment is undefined)."""
    rot, trans = errs["rotation_deg"], 100 * errs["translation"]
    if bool(rot.isnan().any()):
        common, residual = float("nan"), torch.full_like(rot, float("nan"))
    else:
        C, residual = common_rotation(errs["aligned"][..., :3, :3],
                                      cam_from_world_true[..., :3, :3])
        common = float(rotation_error_deg(C, torch.eye(3, dtype=C.dtype, device=C.device)))
    return {
        "rotation_error_deg": float(rot.mean()),
        "translation_error_x100": float(trans.mean()),
        "rotation_common_deg": common,
        "rotation_residual_deg": float(residual.mean()),
        "per_camera": {"rotation_deg": rot.tolist(), "translation_x100": trans.tolist(),
                       "rotation_residual_deg": residual.tolist()},
    }


def psnr(image: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB for images in ``[0, 1]`` over all elements.

    Examples:
        >>> round(float(psnr(torch.full((3, 4, 4), 0.5), torch.full((3, 4, 4), 0.6))), 3)
        20.0
    """
    if not isinstance(image, torch.Tensor) or not isinstance(reference, torch.Tensor):
        raise ShapeError("image and reference must be torch.Tensors")
    if image.shape != reference.shape:
        raise ShapeError(f"image {tuple(image.shape)} and reference {tuple(reference.shape)} "
                         "must have the same shape")
    _check_floats(("image", image), ("reference", reference))
    mse = (image - reference).square().mean()
    return -10 * torch.log10(mse)


def ssim(image: torch.Tensor, reference: torch.Tensor, window_size: int = 11) -> torch.Tensor:
    """Mean structural similarity of ``(B, C, H, W)`` images in ``[0, 1]`` (kornia's SSIM)."""
    import kornia

    check_shape(image, (None, None, None, None), "image")
    if not isinstance(reference, torch.Tensor) or image.shape != reference.shape:
        got = tuple(reference.shape) if isinstance(reference, torch.Tensor) else reference
        raise ShapeError(f"image {tuple(image.shape)} and reference {got} must have the same "
                         "shape")
    if 0 in image.shape:
        raise ShapeError(f"image and reference have shape {tuple(image.shape)}: no pixels")
    _check_floats(("image", image), ("reference", reference))
    return kornia.metrics.ssim(image, reference, window_size).mean()
