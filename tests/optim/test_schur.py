"""Internals of the reduced camera system: envelope Cholesky, camera ordering, solver paths."""

from __future__ import annotations

import pytest
import torch

import torchcam3d.optim._schur as schur
from torchcam3d.optim.ba_problems import BAProblemConfig, make_ba_problem
from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust


def _banded_spd(n, band, generator, dtype=torch.float64):
    A = torch.randn(n, n, generator=generator, dtype=dtype)
    i = torch.arange(n)
    A = A * ((i[:, None] - i[None, :]).abs() <= band)
    return A @ A.T + n * torch.eye(n, dtype=dtype)  # bandwidth 2 band


@pytest.mark.parametrize("n, band, block", [(50, 3, 8), (300, 20, 64), (129, 128, 32)])
def test_envelope_cholesky_matches_lapack(generator, n, band, block):
    S = _banded_spd(n, band, generator)
    i = torch.arange(n)
    first = torch.clamp(i - 2 * band, min=0)
    last = torch.full((n,), -1).scatter_reduce_(0, first, i, "amax")
    last_row = torch.cummax(last, 0).values.tolist()
    L = schur._envelope_cholesky(S.clone(), last_row, block=block)
    torch.testing.assert_close(torch.tril(L), torch.linalg.cholesky(S), rtol=1e-12, atol=1e-12)


def test_envelope_cholesky_detects_indefinite(generator):
    S = _banded_spd(40, 2, generator)
    S[30, 30] = -1.0
    last_row = list(range(4, 44))
    last_row = [min(r, 39) for r in last_row]
    assert schur._envelope_cholesky(S, last_row, block=8) is None


def test_reverse_cuthill_mckee_shrinks_the_profile_of_a_shuffled_chain(generator):
    N = 60
    shuffle = torch.randperm(N, generator=generator).tolist()
    neighbours = [[] for _ in range(N)]
    for k in range(N - 1):  # a chain 0-1-2-... seen through a random relabelling
        for d in (1, 2):
            if k + d < N:
                u, v = shuffle[k], shuffle[k + d]
                neighbours[u].append(v)
                neighbours[v].append(u)
    order = schur._reverse_cuthill_mckee(neighbours)
    assert sorted(order) == list(range(N))
    assert schur._profile(order, neighbours) <= 9 * N  # each within 2 of its first neighbour
    assert schur._profile(list(range(N)), neighbours) > 50 * N


def test_dense_solve_in_envelope_order_matches_lapack(monkeypatch):
    """A camera sequence: the envelope Cholesky in reverse Cuthill-McKee order gives the
    solution of the plain dense factorisation."""
    p = make_ba_problem(BAProblemConfig(num_cameras=24, num_points=150, layout="along",
                                        distortion=(0.0,) * 5),
                        generator=torch.Generator().manual_seed(11))

    def solve(fraction):
        monkeypatch.setattr(schur, "_ENVELOPE_FRACTION", fraction)
        return bundle_adjust(p.initial_cameras(), p.initial_points, p.camera_index,
                             p.point_index, p.pixels, optimize_intrinsics=("focal", "k1"),
                             max_iterations=3, config=BundleAdjustConfig(linear_solver="dense"))

    envelope, lapack = solve(2.0), solve(0.0)  # this envelope is not sparse: forced
    assert envelope.report.costs == pytest.approx(lapack.report.costs, rel=1e-9)
    torch.testing.assert_close(envelope.points_world, lapack.points_world, atol=1e-8, rtol=0)
