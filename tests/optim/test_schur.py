"""Internals of the reduced camera system: envelope Cholesky, camera ordering, solver paths."""

from __future__ import annotations

import pytest
import torch

import torchcam3d as tc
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


def _random_linearization(generator, N=5, P=12, q=2, G=2, dense=True, explicit=False):
    """Random Jacobians of a small problem: every point seen by 2-4 cameras, camera 1 seeing
    point 0 twice, intrinsics shared in ``G`` groups, camera 0's pose fixed."""
    g = generator
    ci, pi = [], []
    for p in range(P):
        cams = torch.randperm(N, generator=g)[: 2 + p % 3].tolist()
        ci += cams
        pi += [p] * len(cams)
    ci += [1, 1]
    pi += [0, 0]  # camera 1 observes point 0 twice (plus possibly once more above)
    ci, pi = torch.tensor(ci), torch.tensor(pi)
    order = torch.argsort(ci, stable=True)
    ci, pi = ci[order], pi[order]
    M, m = ci.numel(), 6 + q
    group = torch.arange(N) % G
    plan = schur.SchurPlan(ci, pi, group, num_points=P, num_groups=G, num_intrinsics=q,
                           dense=dense, explicit=explicit)
    free = torch.ones(plan.size, dtype=torch.bool)
    free[:6] = False
    Jc = torch.randn(2, m, M, generator=g, dtype=torch.float64)
    Jc[:, :6, ci == 0] = 0  # the fixed pose's columns
    lin = schur.Linearization(
        torch.randn(2, M, generator=g, dtype=torch.float64), Jc,
        torch.randn(2, 3, M, generator=g, dtype=torch.float64), ci, plan.layout, pi,
        plan.size, P, free)
    return lin, plan


def _explicit_step(lin, plan, lam):
    """The damped Gauss-Newton step from the explicit Jacobian ``(2 M, n + 3 P)``."""
    M, n, P = lin.r.shape[1], plan.size, lin.num_points
    J = torch.zeros(2 * M, n + 3 * P, dtype=torch.float64)
    for k in range(M):
        cols = plan.layout[lin.camera_index[k]]
        for c in range(2):
            J[2 * k + c, cols] += lin.Jc[c, :, k]
            J[2 * k + c, n + 3 * lin.point_index[k] + torch.arange(3)] = lin.Jp[c, :, k]
    r = lin.r.T.reshape(-1)
    free = torch.cat((lin.free, torch.ones(3 * P, dtype=torch.bool)))
    J = J[:, free]
    A = J.T @ J
    D = torch.diagonal(A).clamp(1e-6, 1e32)
    x = torch.linalg.solve(A + lam * torch.diag(D), -J.T @ r)
    full = torch.zeros(n + 3 * P, dtype=torch.float64)
    full[free] = x
    return full[:n], full[n:].reshape(P, 3).T


@pytest.mark.parametrize("solver", ["dense", "cg", "cg-explicit"])
@pytest.mark.parametrize("G", [2, 5])
def test_schur_solve_matches_the_explicit_normal_equations(generator, solver, G):
    """Shared intrinsics (G=2) and each camera its own (G=5: the dense solve assembles only
    the lower triangle); the CG solve matrix-free and with the sparse S."""
    lin, plan = _random_linearization(generator, G=G, dense=solver != "cg-explicit",
                                      explicit=solver == "cg-explicit")
    assert plan.explicit == (solver == "cg-explicit")
    solver = solver.split("-")[0]
    assert len(plan.slices) == 5 and plan.buckets
    lam = 0.3
    dc, dp, n_cg, Jdc = schur.solve_damped(lin, lam, solver=solver, plan=plan,
                                           cg_tolerance=1e-13, cg_max_iterations=500)
    dc_ref, dp_ref = _explicit_step(lin, plan, lam)
    torch.testing.assert_close(dc, dc_ref, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(dp, dp_ref, rtol=1e-8, atol=1e-10)
    assert bool((dc[:6] == 0).all())
    assert (n_cg > 0) == (solver == "cg")
    torch.testing.assert_close(Jdc, lin.camera_products(dc))


def test_observation_pairs_are_each_unordered_pair_once():
    point_index = torch.tensor([0, 1, 0, 2, 1, 0, 2])
    a, b = schur._observation_pairs(point_index, 3)
    pairs = sorted(zip(a.tolist(), b.tolist(), strict=True))
    assert pairs == [(0, 2), (0, 5), (1, 4), (2, 5), (3, 6)]


def test_camera_sum_matrix_sums_per_camera():
    """values @ camera_sum_matrix: per-camera sums, sorted or not, cameras without
    observations zero (the sparse product that replaces index_add_)."""
    ci = torch.tensor([2, 0, 2, 3, 0, 2])
    values = torch.arange(12, dtype=torch.float64).reshape(2, 6) ** 2
    A = schur.camera_sum_matrix(ci, 5, torch.float64)
    expected = values.new_zeros(2, 5).index_add_(1, ci, values)
    assert torch.equal(values @ A, expected)
    assert torch.equal((values @ A)[:, [1, 4]], torch.zeros(2, 2, dtype=torch.float64))


def test_explicit_cg_matches_the_matrix_free_products():
    """The CG solve with S assembled as a sparse matrix reaches the same minimum as the
    matrix-free products and as the dense solve, with shared intrinsics (whose blocks two
    cameras share) and without."""
    p = make_ba_problem(BAProblemConfig(num_cameras=6, num_points=80),
                        generator=torch.Generator().manual_seed(5))
    for kw in ({}, {"optimize_intrinsics": ("focal",), "intrinsics_groups": "all"}):
        out = {}
        for name, cfg in (("dense", dict(linear_solver="dense")),
                          ("explicit", dict(linear_solver="cg", cg_tolerance=1e-10)),
                          ("free", dict(linear_solver="cg", cg_tolerance=1e-10,
                                        cg_explicit=False))):
            out[name] = bundle_adjust(
                p.initial_cameras(), p.initial_points, p.camera_index, p.point_index, p.pixels,
                fix_scale=True, config=BundleAdjustConfig(function_tolerance=1e-12, **cfg), **kw)
        assert out["explicit"].cost == pytest.approx(out["dense"].cost, rel=1e-9)
        assert out["explicit"].cost == pytest.approx(out["free"].cost, rel=1e-9)
        assert out["explicit"].report.cg_iterations > 0


@pytest.mark.parametrize("G", [2, 5])
def test_native_reduced_system_matches_the_pytorch_assembly(generator, G):
    """The C kernel (torchcam3d/_csrc/schur.c) gives the lower triangle of the PyTorch
    assembly's S and its right-hand side: shared intrinsics (G=2) or not, a camera seeing a
    point twice, a fixed pose."""
    lin, plan = _random_linearization(generator, G=G)
    lam = 0.7
    Li = schur._point_factor(lin, lam)
    with tc.set_backend("native"):
        native = schur._native_reduced_system(lin, Li, plan, lam)
    if native is None:
        pytest.skip("native kernel unavailable")
    S, rhs = native
    with tc.set_backend("eager"):
        assert schur._native_reduced_system(lin, Li, plan, lam) is None
        dc_ref, dp_ref, _, _ = schur.solve_damped(lin, lam, solver="dense", plan=plan,
                                                  cg_tolerance=1e-12, cg_max_iterations=10)
    # the PyTorch S, rebuilt as solve_damped builds it
    Lo = lin.gather_points(Li)
    j0, j1, j2 = lin.Jp[:, 0], lin.Jp[:, 1], lin.Jp[:, 2]
    i00, i10, i11, i20, i21, i22 = Lo.unbind(0)
    Q = torch.stack((j0 * i00, j0 * i10 + j1 * i11, j0 * i20 + j1 * i21 + j2 * i22), dim=1)
    Z = Q[0].unsqueeze(1) * lin.Jc[0] + Q[1].unsqueeze(1) * lin.Jc[1]
    Zt = schur._observation_major(Z)
    ref = schur._dense_reduced_system(lin, Zt, schur._camera_blocks(lin, Zt, plan), plan, lam)
    torch.testing.assert_close(torch.tril(S), torch.tril(ref), rtol=1e-12, atol=1e-12)
    w = lin.gather_points(schur._apply_lower(Li, lin.gp))
    Qw = (Q * w.unsqueeze(0)).sum(1)
    rhs_ref = lin.scatter_cameras(lin.Jc[0] * Qw[0] + lin.Jc[1] * Qw[1]) - lin.gc
    torch.testing.assert_close(rhs, rhs_ref, rtol=1e-12, atol=1e-12)
    with tc.set_backend("native"):
        dc, dp, _, _ = schur.solve_damped(lin, lam, solver="dense", plan=plan,
                                          cg_tolerance=1e-12, cg_max_iterations=10)
    torch.testing.assert_close(dc, dc_ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(dp, dp_ref, rtol=1e-10, atol=1e-12)


def test_native_reduced_system_falls_back_when_its_blocks_are_too_large(generator, monkeypatch):
    lin, plan = _random_linearization(generator)
    monkeypatch.setattr(schur, "_NATIVE_MAX_BLOCKS", 10)
    with tc.set_backend("native"):
        assert schur._native_reduced_system(lin, schur._point_factor(lin, 0.1), plan, 0.1) is None
    dc, _, _, _ = schur.solve_damped(lin, 0.1, solver="dense", plan=plan, cg_tolerance=1e-12,
                                     cg_max_iterations=10)
    torch.testing.assert_close(dc, _explicit_step(lin, plan, 0.1)[0], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("G", [2, 5])
@pytest.mark.parametrize("backend", ["native", "eager"])
def test_envelope_is_that_of_the_assembled_entries(generator, G, backend):
    """The envelope and factorisation order computed from the camera graph: each row's first
    column is the smallest column the assembly writes in that row (both triangles with shared
    intrinsics, G=2; the lower one otherwise, G=5), and the graph is the same on both
    backends."""
    with tc.set_backend(backend):
        lin, plan = _random_linearization(generator, G=G)
    n = plan.size
    flat = torch.cat([plan.diag_index] + [t for _, _, t, _, tt in plan.buckets for t in (t, tt)])
    first = torch.arange(n).scatter_reduce_(0, flat // n, flat % n, "amin")
    last = torch.full((n,), -1, dtype=torch.long)
    last.scatter_reduce_(0, first, torch.arange(n), "amax")
    assert plan.last_row == torch.cummax(last, 0).values.tolist()
    assert plan.envelope_work == float(((torch.arange(n) - first + 1.0) ** 2).sum())
    graphs = []
    for b in ("native", "eager"):
        with tc.set_backend(b):
            graphs.append(schur._camera_graph(plan.track_ptr, plan.track, lin.camera_index,
                                              plan._observation_pairs, plan.num_cameras))
    assert torch.equal(graphs[0], graphs[1])
    assert bool(graphs[0][1, 1]) and bool((graphs[0] == graphs[0].T).all())
