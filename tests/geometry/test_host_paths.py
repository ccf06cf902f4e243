"""The host-side and Gram-matrix fast paths of the robust estimators against the tensor
formulas they stand for."""

import math

import numpy as np
import pytest
import torch

from torchcam3d._checks import check_rank
from torchcam3d.geometry._common import (
    HostSystem,
    _spread_out,
    check_correspondences,
    host_trial,
)
from torchcam3d.geometry.homography import (
    _check_invertible,
    _dlt_features,
    _dlt_normal_matrix,
    _dlt_normalised,
    _dlt_rows,
)
from torchcam3d.optim._loop import DenseSystem, dense_trial

F64 = torch.float64


def _system(seed, d=8):
    g = torch.Generator().manual_seed(seed)
    J = torch.randn(40, d, generator=g, dtype=F64)
    r = torch.randn(40, generator=g, dtype=F64)
    J[:, -1] *= 1e-6  # a badly scaled parameter: the damping floor and scale matter
    return J.T @ J, J.T @ r


@pytest.mark.parametrize("mu", [0.0, 1e-4, 0.3, 1e3])
def test_host_trial_matches_dense_trial(mu):
    A, g = _system(0)
    got = {}

    def retract(state, d, _):
        got["step"] = list(d)
        return state, 1.0

    ref = dense_trial(None, DenseSystem.of(A, g), mu, retract)
    ref_step = got["step"]
    lin = HostSystem.of(A.tolist(), g.tolist())
    np.testing.assert_allclose(lin.scale, DenseSystem.of(A, g).scale_host, rtol=0, atol=0)
    out = host_trial(None, lin, mu, retract)
    np.testing.assert_allclose(got["step"], ref_step, rtol=1e-9, atol=1e-12)
    assert out.predicted == pytest.approx(ref.predicted, rel=1e-9)
    assert out.cost == 1.0 and not out.small


def test_host_trial_singular_and_small_steps():
    A = torch.zeros(3, 3, dtype=F64)
    A[0, 0] = 1.0
    lin = HostSystem.of(A.tolist(), [1.0, 1.0, 1.0])
    assert host_trial(None, lin, 0.0, lambda *a: (None, 0.0)) is None  # singular, undamped
    lin = HostSystem.of(torch.eye(3, dtype=F64).tolist(), [1e-20, 0.0, 0.0])
    out = host_trial("s", lin, 0.0, lambda *a: ("moved", 0.0), step_tolerance=1e-15)
    assert out.small and out.state == "s" and math.isinf(out.cost)


def test_dlt_normal_matrix_equals_rows_gram():
    g = torch.Generator().manual_seed(1)
    x1 = torch.randn(50, 2, generator=g, dtype=F64)
    x2 = torch.randn(50, 2, generator=g, dtype=F64)
    mask = torch.rand(50, generator=g) < 0.6
    rows = _dlt_rows(x1, x2)
    A = rows[mask].reshape(-1, 9)
    got = _dlt_normal_matrix(_dlt_features(x1, x2), mask)
    torch.testing.assert_close(got, A.T @ A, rtol=1e-12, atol=1e-12)
    A = rows.reshape(-1, 9)
    torch.testing.assert_close(_dlt_normal_matrix(_dlt_features(x1, x2)), A.T @ A,
                               rtol=1e-12, atol=1e-12)
    # batched: the fast DLT of two problems at once equals each alone
    xb1, xb2 = torch.stack([x1, x2]), torch.stack([x2, x1])
    Hb = _dlt_normalised(xb1, xb2, fast=True)
    for i in range(2):
        Hi = _dlt_normalised(xb1[i], xb2[i], fast=True)
        assert float((Hb[i] * Hi).sum().abs()) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("H", [
    [[1.0, 0.1, 2.0], [0.0, 1.2, -1.0], [1e-3, 0.0, 1.0]],
    [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]],  # rank 2
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-11]],  # s3 / s1 = 1e-11 < 1e-10
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2e-10]],  # just regular
])
def test_check_invertible_agrees_with_check_rank(H):
    H = torch.tensor(H, dtype=F64)
    try:
        check_rank(H, "H", 3, rtol=1e-10)
        singular = False
    except ValueError:
        singular = True
    if singular:
        with pytest.raises(ValueError, match="degenerate"):
            _check_invertible(H)
    else:
        _check_invertible(H)


def test_spread_out_is_only_sufficient():
    g = torch.Generator().manual_seed(2)
    p = torch.rand(30, 2, generator=g, dtype=F64)
    assert _spread_out(p, p)
    line = torch.stack([torch.arange(30.0, dtype=F64), 2 * torch.arange(30.0, dtype=F64)], -1)
    assert not _spread_out(p, line)
    thin = p.clone()
    thin[:, 1] *= 1e-5  # far from collinear for the exact test, too thin for the quick one
    assert not _spread_out(thin, p)
    assert check_correspondences(thin, p, 4) == 30
    bad = p.clone()
    bad[3, 0] = float("nan")
    assert not _spread_out(p, bad)
    with pytest.raises(ValueError, match="non-finite"):
        check_correspondences(p, bad, 4)
    with pytest.raises(ValueError, match="collinear"):
        check_correspondences(line, p, 4)


def test_single_threaded_scope():
    from torchcam3d.geometry._common import SINGLE_THREAD_POINTS, single_threaded

    seen = []
    probe = single_threaded(lambda x: seen.append(torch.get_num_threads()))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        probe(torch.zeros(10, 2))
        probe(torch.zeros(SINGLE_THREAD_POINTS + 1, 2))  # large problems keep the threads
        assert seen == [1, 2]
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
