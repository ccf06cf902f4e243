"""Volume rendering quadrature and sampling against closed forms (mutation-testing survivors)."""

import math

import torch

from torchcam3d.render.volume import composite, render_rays, sample_along_rays

DT = torch.float64


def test_composite_matches_the_closed_form_with_uneven_intervals():
    # bins of widths 0.5, 1.5, 2.0 over [1, 5]; densities 0.4, 1.1, 0.7
    t = torch.tensor([[1.25, 2.25, 4.0]], dtype=DT)
    sigma = torch.tensor([[0.4, 1.1, 0.7]], dtype=DT)
    rgb = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]], dtype=DT)
    out = composite(rgb, sigma, t, 1.0, 5.0, 0.25)
    # intervals: midpoints 1.75 and 3.125 -> [1, 1.75], [1.75, 3.125], [3.125, 5]
    delta = [0.75, 1.375, 1.875]
    tau = [s * d for s, d in zip(sigma[0].tolist(), delta, strict=True)]
    alpha = [1 - math.exp(-x) for x in tau]
    trans = [1.0, math.exp(-tau[0]), math.exp(-tau[0] - tau[1])]
    w = [a * T for a, T in zip(alpha, trans, strict=True)]
    assert torch.allclose(out.weights[0], torch.tensor(w, dtype=DT), rtol=1e-13)
    op = sum(w)
    assert abs(float(out.opacity[0]) - op) < 1e-14
    expect_rgb = torch.tensor(w, dtype=DT) + 0.25 * (1 - op)
    assert torch.allclose(out.color[0], expect_rgb, rtol=1e-13)
    assert abs(float(out.depth[0]) - sum(wi * ti for wi, ti in zip(w, t[0].tolist(), strict=True))) < 1e-13


def test_disparity_spacing_returns_distances_not_disparities():
    near, far = 1.0, 8.0
    field = lambda p, d: (torch.ones_like(p), torch.full(p.shape[:-1], 0.5, dtype=p.dtype))
    o = torch.zeros(2, 3, dtype=DT)
    d = torch.tensor([[0.0, 0, 1], [0.6, 0, 0.8]], dtype=DT)
    out = render_rays(field, o, d, near=near, far=far, num_samples=4, stratified=False,
                      spacing="disparity")
    s = (torch.arange(4, dtype=DT) + 0.5) / 4
    t = 1.0 / (1.0 / near + s * (1.0 / far - 1.0 / near))
    assert torch.allclose(out.t, t.expand(2, 4), rtol=1e-13)
    assert torch.allclose(out.depth, (out.weights * t).sum(-1), rtol=1e-13)
    assert float(out.t.min()) >= near and float(out.t.max()) <= far


def test_importance_sampling_with_two_batch_dimensions():
    def field(p, d):
        dens = torch.where((p[..., 2] > 2.0) & (p[..., 2] < 3.0), 5.0, 0.0).to(p.dtype)
        return torch.ones_like(p), dens

    o = torch.zeros(2, 3, 3, dtype=DT)
    d = torch.tensor([0.0, 0, 1], dtype=DT).expand(2, 3, 3)
    g = torch.Generator().manual_seed(0)
    out = render_rays(field, o, d, near=1.0, far=5.0, num_samples=8, importance_samples=16,
                      generator=g)
    assert out.t.shape == (2, 3, 24)
    assert bool((out.t[..., 1:] >= out.t[..., :-1]).all())
    # most of the importance samples land where the density is
    inside = ((out.t > 2.0) & (out.t < 3.0)).sum(-1)
    assert int(inside.min()) >= 12


def test_stratified_uniform_is_cast_to_the_requested_dtype():
    u = torch.tensor([[0.0, 0.25, 0.5, 0.999]], dtype=torch.float64)
    t = sample_along_rays((1,), 2.0, 6.0, 4, stratified=True, dtype=torch.float32,
                          device=torch.device("cpu"), uniform=u)
    assert t.dtype == torch.float32
    assert torch.allclose(t, torch.tensor([[2.0, 3.25, 4.5, 5.999]]), atol=1e-6)
    t64 = sample_along_rays((1,), 2.0, 6.0, 4, stratified=True, dtype=torch.float64,
                            device=torch.device("cpu"), uniform=u.float())
    assert t64.dtype == torch.float64


def test_a_uniform_that_is_not_a_tensor_is_a_shape_error():
    import pytest

    from torchcam3d import ShapeError

    with pytest.raises(ShapeError, match="uniform has shape <class 'list'>"):
        sample_along_rays((1,), 2.0, 6.0, 2, stratified=True, dtype=torch.float64,
                          device=torch.device("cpu"), uniform=[[0.1, 0.2]])
