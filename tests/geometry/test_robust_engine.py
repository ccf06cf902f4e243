"""The shared robust-estimation engine: MSAC scoring, the first round's size, and the
inference-mode fast path of the estimators (ordinary tensors out, gradients kept)."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.geometry import find_fundamental, find_homography, solve_pnp
from torchcam3d.geometry._common import ransac

F64 = torch.float64


def _line_problem(seed=0, n=400):
    """Points on the line y = 2 x + 1 with 1 % noise, 40 % outliers; 2-point line models."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=F64)
    y = 2 * x + 1 + 0.01 * torch.randn(n, generator=g, dtype=F64)
    out = torch.rand(n, generator=g) < 0.4
    y[out] = 3 * torch.rand(int(out.sum()), generator=g, dtype=F64)

    def solver(idx):
        xs, ys = x[idx], y[idx]
        a = (ys[:, 1] - ys[:, 0]) / (xs[:, 1] - xs[:, 0])
        m = torch.stack([a, ys[:, 0] - a * xs[:, 0]], -1)
        return m, torch.isfinite(m).all(-1)

    def errors(m, sel=None):
        xx, yy = (x, y) if sel is None else (x[sel], y[sel])
        return (m[:, :1] * xx + m[:, 1:] - yy).square()

    return solver, errors, n, ~out


@pytest.mark.parametrize("score", ["count", "msac"])
def test_ransac_scores_find_the_line(score):
    solver, errors, n, inl = _line_problem()
    out = ransac(solver, errors, n, 2, method="ransac", threshold=0.03, confidence=0.999,
                 max_iterations=500, generator=torch.Generator().manual_seed(1), score=score)
    assert abs(float(out.model[0]) - 2) < 0.05 and abs(float(out.model[1]) - 1) < 0.05
    assert float((out.inliers & inl).sum()) >= 0.95 * float(inl.sum())
    assert int((out.inliers & ~inl).sum()) <= 0.05 * n


def test_ransac_first_chunk_sets_the_first_round():
    solver, errors, n, _ = _line_problem()
    # confidence so low that one round is enough: the first round's size is the count drawn
    out = ransac(solver, errors, n, 2, method="ransac", threshold=0.03, confidence=0.01,
                 max_iterations=500, generator=torch.Generator().manual_seed(1), first_chunk=40)
    assert out.iterations == 40
    out = ransac(solver, errors, n, 2, method="ransac", threshold=0.03, confidence=0.01,
                 max_iterations=500, generator=torch.Generator().manual_seed(1))
    assert out.iterations == 32  # default: half of chunk=64
    with pytest.raises(ValueError, match="score"):
        ransac(solver, errors, n, 2, method="ransac", threshold=0.03, confidence=0.5,
               max_iterations=5, generator=None, score="median")


def _h_scene():
    g = torch.Generator().manual_seed(3)
    x1 = torch.rand(300, 2, generator=g, dtype=F64) * 500
    H = torch.tensor([[1.1, 0.05, 20.0], [-0.03, 0.95, 10.0], [2e-4, 1e-4, 1.0]], dtype=F64)
    h = torch.cat([x1, torch.ones(300, 1, dtype=F64)], -1) @ H.T
    x2 = h[:, :2] / h[:, 2:] + 0.5 * torch.randn(300, 2, generator=g, dtype=F64)
    x2[:60] = torch.rand(60, 2, generator=g, dtype=F64) * 500
    return x1, x2


def test_estimators_return_ordinary_tensors():
    x1, x2 = _h_scene()
    res = find_homography(x1, x2, method="ransac", generator=torch.Generator().manual_seed(0))
    fres = find_fundamental(x1, x2, method="ransac", generator=torch.Generator().manual_seed(0))
    K = torch.tensor([[500.0, 0, 250], [0, 500, 250], [0, 0, 1]], dtype=F64)
    X = torch.cat([x1 / 500 - 0.5, torch.rand(300, 1, dtype=F64) + 4], -1)
    uv = X[:, :2] / X[:, 2:] * 500 + 250
    pres = solve_pnp(X, uv, K, method="ransac", generator=torch.Generator().manual_seed(0))
    for t in (res.H, res.inliers, res.errors, res.rms, fres.F, fres.inliers,
              pres.cam_from_world, pres.errors):
        assert not t.is_inference()
    H = res.H.requires_grad_()  # an inference tensor would refuse this
    (H * torch.ones(3, 3, dtype=F64, requires_grad=True)).sum().backward()
    assert int(res.inliers[60:].sum()) >= 235 and int(res.inliers[:60].sum()) <= 3
    # inside the caller's inference mode the results stay inference tensors
    with torch.inference_mode():
        r2 = find_homography(x1, x2, method="ransac", generator=torch.Generator().manual_seed(0))
    assert r2.H.is_inference() and torch.equal(r2.H, res.H.detach())


def test_gradients_still_flow_through_the_robust_homography():
    x1, x2 = _h_scene()
    x2 = x2.clone().requires_grad_(True)
    res = find_homography(x1, x2, method="ransac", generator=torch.Generator().manual_seed(0))
    assert res.H.requires_grad and not res.H.is_inference()
    res.H[0, 2].backward()
    assert x2.grad is not None and float(x2.grad[res.inliers].abs().sum()) > 0
    assert float(x2.grad[~res.inliers].abs().sum()) == 0


def test_local_optimisation_on_every_better_sample():
    solver, errors, n, inl = _line_problem(seed=2)
    truth = torch.tensor([2.0, 1.0], dtype=F64)
    calls = {"best": 0, "sample": 0}
    outs = {}
    for mode in ("best", "sample"):

        def fit(mask, mode=mode):  # a refit that returns the true line
            calls[mode] += 1
            return truth.clone()

        outs[mode] = ransac(solver, errors, n, 2, method="ransac", threshold=0.03,
                            confidence=0.999, max_iterations=400,
                            generator=torch.Generator().manual_seed(5), local_fit=fit,
                            score="msac", local_on=mode, chunk=2, first_chunk=2)
    # "sample" runs the local optimisation from every better minimal sample: more often than
    # "best" (which stops once the refit line is the best model), ending at the refit either way
    assert calls["sample"] > calls["best"] >= 1
    for out in outs.values():
        assert torch.equal(out.model, truth)
        assert float((out.inliers & inl).sum()) >= 0.95 * float(inl.sum())
    with pytest.raises(ValueError, match="local_on"):
        ransac(solver, errors, n, 2, method="ransac", threshold=0.03, confidence=0.5,
               max_iterations=5, generator=None, local_on="always")
