"""Euler angles against SciPy for every sequence, including gimbal lock; gradients."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcam3d import ShapeError
from torchcam3d.lie import euler_to_matrix, matrix_to_euler, random_rotation

F64 = torch.float64
TAIT_BRYAN = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"]
PROPER = ["xyx", "xzx", "yxy", "yzy", "zxz", "zyz"]
SEQUENCES = TAIT_BRYAN + PROPER + [s.upper() for s in TAIT_BRYAN + PROPER]


def _angles(seq, n, rng):
    a = rng.uniform(-math.pi, math.pi, (n, 3))
    if seq[0].lower() == seq[2].lower():
        a[:, 1] = np.abs(a[:, 1])
    else:
        a[:, 1] /= 2
    return a


@pytest.mark.parametrize("seq", SEQUENCES)
def test_euler_to_matrix_matches_scipy(seq):
    a = _angles(seq, 100, np.random.default_rng(0))
    ref = Rotation.from_euler(seq, a).as_matrix()
    assert np.abs(euler_to_matrix(torch.from_numpy(a), seq).numpy() - ref).max() < 1e-12


@pytest.mark.parametrize("seq", SEQUENCES)
def test_matrix_to_euler_matches_scipy(seq):
    R = Rotation.random(200, random_state=np.random.default_rng(1))
    ref = R.as_euler(seq)
    ours = matrix_to_euler(torch.from_numpy(R.as_matrix()), seq).numpy()
    assert np.abs(np.angle(np.exp(1j * (ours - ref)))).max() < 1e-12


@pytest.mark.parametrize("seq", SEQUENCES)
def test_gimbal_lock_matches_scipy_and_round_trips(seq):
    proper = seq[0].lower() == seq[2].lower()
    middles = [0.0, math.pi] if proper else [math.pi / 2, -math.pi / 2]
    a = np.array([[0.7, m, -0.4] for m in middles] + [[-2.0, m, 1.0] for m in middles])
    R = Rotation.from_euler(seq, a)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = R.as_euler(seq)
    ours = matrix_to_euler(torch.from_numpy(R.as_matrix()), seq)
    assert np.abs(np.angle(np.exp(1j * (ours.numpy() - ref)))).max() < 1e-9
    assert ours[:, 2].abs().max() == 0.0  # SciPy's choice: the third angle is set to zero
    back = euler_to_matrix(ours, seq).numpy()
    assert np.abs(back - R.as_matrix()).max() < 1e-12


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "YXY"])
def test_round_trip_and_float32(seq):
    R = random_rotation(300, generator=torch.Generator().manual_seed(2), dtype=F64)
    e = matrix_to_euler(R, seq)
    torch.testing.assert_close(euler_to_matrix(e, seq), R, atol=1e-13, rtol=0)
    e32 = matrix_to_euler(R.float(), seq).double()
    diff = torch.atan2(torch.sin(e32 - e), torch.cos(e32 - e))
    # well away from gimbal lock, float32 agrees to float32 resolution
    middle = e[:, 1] if seq[0].lower() == seq[2].lower() else e[:, 1] + math.pi / 2
    far = (torch.sin(middle).abs() > 0.1)
    assert diff[far].abs().max() < 1e-6
    assert (euler_to_matrix(e.float(), seq).double() - R).abs().max() < 1e-6


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "XZX"])
def test_gradcheck(seq):
    g = torch.Generator().manual_seed(3)
    a = (torch.rand(3, 3, generator=g, dtype=F64) - 0.5) * 2
    assert torch.autograd.gradcheck(lambda x: euler_to_matrix(x, seq), (a.requires_grad_(True),))
    R = euler_to_matrix(a.detach(), seq).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m: matrix_to_euler(m, seq), (R,))


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "XZX"])
def test_no_nan_gradient_at_gimbal_lock_and_identity(seq):
    proper = seq[0].lower() == seq[2].lower()
    mids = [0.0, math.pi] if proper else [math.pi / 2, -math.pi / 2]
    a = torch.tensor([[0.3, m, 0.2] for m in mids] + [[0.0, 0.0 if proper else 0.0, 0.0]], dtype=F64)
    R = euler_to_matrix(a, seq).requires_grad_(True)
    (gr,) = torch.autograd.grad(matrix_to_euler(R, seq).sum(), R)
    assert torch.isfinite(gr).all()


def test_roll_pitch_yaw_convention():
    """``"ZYX"`` with (yaw, pitch, roll) is R = Rz(yaw) Ry(pitch) Rx(roll)."""
    yaw, pitch, roll = 0.3, -0.2, 0.1
    R = euler_to_matrix(torch.tensor([yaw, pitch, roll], dtype=F64), "ZYX")
    ref = euler_to_matrix(torch.tensor([roll, pitch, yaw], dtype=F64), "xyz")
    torch.testing.assert_close(R, ref)
    cz, sz = math.cos(yaw), math.sin(yaw)
    Rz = torch.tensor([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]], dtype=F64)
    Rx_Ry = euler_to_matrix(torch.tensor([0.0, pitch, roll], dtype=F64), "ZYX")
    torch.testing.assert_close(R, Rz @ Rx_Ry)


@pytest.mark.parametrize("bad", ["xy", "xyzx", "xYz", "xxy", "abc", "XXZ", 3])
def test_invalid_sequence_raises(bad):
    with pytest.raises(ValueError, match="seq"):
        euler_to_matrix(torch.zeros(3), bad)
    with pytest.raises(ValueError, match="seq"):
        matrix_to_euler(torch.eye(3), bad)


def test_wrong_shapes_raise():
    with pytest.raises(ShapeError, match=r"angles must have shape \(\.\.\., 3\)"):
        euler_to_matrix(torch.zeros(2), "xyz")
    with pytest.raises(ShapeError, match=r"R must have shape \(\.\.\., 3, 3\)"):
        matrix_to_euler(torch.zeros(3), "xyz")
