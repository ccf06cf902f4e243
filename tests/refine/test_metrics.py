import math

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.lie import se3_exp, so3_exp
from torchcam3d.refine.metrics import (
    align_cameras,
    common_rotation,
    pose_error_summary,
    pose_errors,
    psnr,
    rotation_error_deg,
    ssim,
    umeyama_sim3,
)


def _random_cameras(n, generator, dtype=torch.float64):
    xi = torch.randn(n, 6, dtype=dtype, generator=generator)
    return se3_exp(xi)


def test_umeyama_recovers_known_sim3_exactly(generator):
    src = torch.randn(20, 3, dtype=torch.float64, generator=generator)
    R = so3_exp(torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64))
    s, t = 2.7, torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    sim = umeyama_sim3(src, s * src @ R.t() + t)
    torch.testing.assert_close(sim.R, R, atol=1e-12, rtol=0)
    torch.testing.assert_close(sim.scale, torch.tensor(s, dtype=torch.float64))
    torch.testing.assert_close(sim.t, t)


def test_umeyama_never_returns_a_reflection(generator):
    src = torch.randn(10, 3, dtype=torch.float64, generator=generator)
    dst = src * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)  # a mirror image
    sim = umeyama_sim3(src, dst)
    assert torch.linalg.det(sim.R) == pytest.approx(1.0)


def test_umeyama_rejects_degenerate_points():
    with pytest.raises(ValueError, match="at least 3"):
        umeyama_sim3(torch.zeros(2, 3), torch.zeros(2, 3))
    line = torch.linspace(0, 1, 5)[:, None] * torch.tensor([[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="collinear"):
        umeyama_sim3(line, line)
    with pytest.raises(ShapeError, match="points_dst"):
        umeyama_sim3(torch.zeros(4, 3), torch.zeros(5, 3))


def test_pose_errors_are_zero_for_identical_cameras(generator):
    cams = _random_cameras(8, generator)
    errs = pose_errors(cams, cams)
    assert errs["rotation_deg"].abs().max() < 1e-5
    assert errs["translation"].abs().max() < 1e-10


def test_alignment_removes_a_global_similarity(generator):
    cams = _random_cameras(8, generator)
    # The same cameras seen in a world frame moved by a similarity x' = s R x + t.
    s, R = 0.5, so3_exp(torch.tensor([0.1, 0.7, -0.4], dtype=torch.float64))
    t = torch.tensor([3.0, 0.0, -1.0], dtype=torch.float64)
    world_from_new = torch.eye(4, dtype=torch.float64)
    world_from_new[:3, :3] = R.t() / s
    world_from_new[:3, 3] = -R.t() @ t / s
    moved = cams @ world_from_new  # maps new-frame points to camera (up to scale)
    moved[:, :3, :3] = moved[:, :3, :3] * s
    moved[:, :3, 3] = moved[:, :3, 3] * s
    errs = pose_errors(moved, cams)
    assert errs["rotation_deg"].max() < 1e-5 and errs["translation"].max() < 1e-9
    back = errs["sim"].inverse()  # the similarity from the true world to the moved one
    assert float(back.scale) == pytest.approx(s)
    torch.testing.assert_close(back.R, R)
    torch.testing.assert_close(back.t, t)
    unaligned = pose_errors(moved, cams, align=False)
    assert unaligned["rotation_deg"].min() > 1.0 and unaligned["sim"] is None
    at_identity = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    assert pose_errors(at_identity, cams, undefined="nan")["sim"] is None


def test_rotation_error_known_angle(dtype):
    R = so3_exp(torch.tensor([0.0, 0.0, math.radians(30.0)], dtype=dtype))
    err = rotation_error_deg(R, torch.eye(3, dtype=dtype))
    assert float(err) == pytest.approx(30.0, abs=1e-4)
    near_pi = so3_exp(torch.tensor([0.0, math.pi - 1e-6, 0.0], dtype=torch.float64))
    assert float(rotation_error_deg(near_pi, torch.eye(3, dtype=torch.float64))) == \
        pytest.approx(180.0, abs=1e-3)


def test_align_cameras_returns_the_similarity(generator):
    cams = _random_cameras(6, generator)
    aligned, sim = align_cameras(cams, cams)
    torch.testing.assert_close(aligned, cams)
    assert float(sim.scale) == pytest.approx(1.0)


def test_psnr_and_ssim():
    a = torch.full((1, 3, 16, 16), 0.5)
    assert float(psnr(a, a + 0.1)) == pytest.approx(20.0, abs=1e-4)
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(ShapeError, match="same shape"):
        psnr(a, a[0])


def test_sim3_inverse_undoes_the_similarity():
    g = torch.Generator().manual_seed(5)
    src = torch.randn(10, 3, generator=g, dtype=torch.float64)
    R = so3_exp(torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64))
    t = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    sim = umeyama_sim3(src, 2.5 * src @ R.t() + t)
    inv = sim.inverse()
    dst = sim.scale * src @ sim.R.t() + sim.t
    back = inv.scale * dst @ inv.R.t() + inv.t
    torch.testing.assert_close(back, src, rtol=0, atol=1e-12)
    torch.testing.assert_close(float(inv.scale), 1 / 2.5, rtol=1e-12, atol=0)


def test_common_rotation_is_scipys_chordal_mean(generator):
    """The common part is the chordal L2 mean of the per-camera errors (SciPy's
    ``Rotation.mean``), and each residual is the angle left once it is removed."""
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    R_true = so3_exp(torch.randn(12, 3, dtype=torch.float64, generator=generator))
    C = so3_exp(torch.tensor([0.012, -0.004, 0.006], dtype=torch.float64))
    noise = so3_exp(0.003 * torch.randn(12, 3, dtype=torch.float64, generator=generator))
    R_est = noise @ C @ R_true
    C_est, residual = common_rotation(R_est, R_true)
    ref = Rotation.from_matrix((R_est @ R_true.transpose(-1, -2)).numpy()).mean().as_matrix()
    torch.testing.assert_close(C_est, torch.from_numpy(ref), atol=1e-12, rtol=0)
    expected = rotation_error_deg(C_est.T @ R_est @ R_true.transpose(-1, -2), torch.eye(3,
                                  dtype=torch.float64))
    torch.testing.assert_close(residual, expected, atol=1e-9, rtol=0)
    assert float(rotation_error_deg(C_est, C)) < 0.1  # near the planted rotation (0.8 deg)
    assert float(residual.mean()) < float(rotation_error_deg(R_est, R_true).mean())


def test_common_rotation_rejects_mismatched_shapes():
    with pytest.raises(ShapeError):
        common_rotation(torch.eye(3).expand(4, 3, 3), torch.eye(3).expand(5, 3, 3))


def test_pose_error_summary_splits_the_rotation_error(generator):
    """A rotation shared by every camera about its own centre survives the alignment by the
    centres and shows as the common rotation; the residual is then zero."""
    T = _random_cameras(8, generator)
    C = so3_exp(torch.tensor([0.0, 0.0, 0.01], dtype=torch.float64))
    est = T.clone()
    est[:, :3, :3] = C @ T[:, :3, :3]
    est[:, :3, 3] = (C @ T[:, :3, 3:])[..., 0]  # the same centres, turned cameras
    out = pose_error_summary(pose_errors(est, T), T)
    assert out["rotation_common_deg"] == pytest.approx(math.degrees(0.01), abs=1e-9)
    assert out["rotation_error_deg"] == pytest.approx(math.degrees(0.01), abs=1e-9)
    assert out["rotation_residual_deg"] < 1e-6
    assert out["translation_error_x100"] == pytest.approx(
        100 * float((est[:, :3, 3] - T[:, :3, 3]).norm(dim=-1).mean()))
    assert len(out["per_camera"]["rotation_residual_deg"]) == 8
    undefined = pose_errors(torch.eye(4, dtype=torch.float64).expand(8, 4, 4), T,
                            undefined="nan")
    out = pose_error_summary(undefined, T)
    assert math.isnan(out["rotation_common_deg"]) and math.isnan(out["rotation_residual_deg"])


def test_pose_error_summary_rejects_other_true_cameras(generator):
    T = _random_cameras(6, generator)
    with pytest.raises(ShapeError, match="R_true must have shape"):
        pose_error_summary(pose_errors(T, T), T[:5])
