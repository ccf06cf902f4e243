"""Property tests (hypothesis): round trips and invariants of the geometric primitives."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchcam3d.geometry import (
    apply_homography,
    camera_matrix,
    decompose_camera_matrix,
    homography_dlt,
    plucker_closest_points,
    plucker_join,
    plucker_point_nearest_origin,
)
from torchcam3d.lie import se3_exp

F64 = torch.float64
finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(finite, min_size=6, max_size=6),
    st.floats(300, 2000),
    st.floats(0.5, 2.0),
    st.floats(-200, 200),
    st.floats(-200, 200),
    st.floats(0.1, 10.0),
    st.booleans(),
)
def test_decompose_camera_matrix_round_trip(xi, f, aspect, cx, cy, scale, negate):
    K = torch.tensor([[f, 0, 320 + cx], [0, f * aspect, 240 + cy], [0, 0, 1]], dtype=F64)
    T = se3_exp(torch.tensor(xi, dtype=F64) * 2)
    C = camera_matrix(K, T) * (-scale if negate else scale)
    K2, T2 = decompose_camera_matrix(C)
    torch.testing.assert_close(K2, K, rtol=1e-9, atol=1e-7)
    torch.testing.assert_close(T2, T, rtol=1e-9, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.2, 0.2, allow_nan=False), min_size=8, max_size=8),
    st.integers(0, 2**31 - 1),
)
def test_homography_dlt_recovers_random_homographies(h, seed):
    H = torch.eye(3, dtype=F64)
    H.view(-1)[:8] += torch.tensor(h, dtype=F64) * torch.tensor(
        [1, 1, 100, 1, 1, 100, 1e-3, 1e-3], dtype=F64
    )
    g = torch.Generator().manual_seed(seed)
    x1 = torch.rand(12, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    torch.testing.assert_close(
        homography_dlt(x1, apply_homography(H, x1)), H / H[2, 2], rtol=1e-7, atol=1e-7
    )


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=12, max_size=12))
def test_plucker_invariants(c):
    p, q, a, b = (torch.tensor(c[i : i + 3], dtype=F64) * 5 for i in range(0, 12, 3))
    if float((p - q).norm()) < 1e-3 or float((a - b).norm()) < 1e-3:
        return
    L1, L2 = plucker_join(p, q), plucker_join(a, b)
    assert abs(float(L1[:3] @ L1[3:])) <= 1e-9 * (1 + float(L1.norm()) ** 2)  # Klein quadric
    foot = plucker_point_nearest_origin(L1)
    assert abs(float(foot @ L1[3:])) <= 1e-9 * (1 + float(foot.norm() * L1[3:].norm()))
    n = torch.linalg.cross(L1[3:], L2[3:])
    if float(n.norm()) < 1e-3 * float(L1[3:].norm() * L2[3:].norm()):
        return
    p1, p2, d = plucker_closest_points(L1, L2)
    # the connecting segment is perpendicular to both lines
    assert abs(float((p2 - p1) @ L1[3:])) <= 1e-7 * (1 + float(L1[3:].norm()) * float(d + 1))
    assert abs(float((p2 - p1) @ L2[3:])) <= 1e-7 * (1 + float(L2[3:].norm()) * float(d + 1))
    q1, q2, d2 = plucker_closest_points(L2, L1)
    torch.testing.assert_close(d, d2, rtol=1e-7, atol=1e-9)
