"""The analytic backward of the per-pair fragments (render._mesh_frag.PairFragments)."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.render._mesh_frag import PairFragments, _forward


def _pairs(dtype, m=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    vx = torch.rand(3, m, generator=g, dtype=dtype) * 6
    vy = torch.rand(3, m, generator=g, dtype=dtype) * 6
    vz = torch.rand(3, m, generator=g, dtype=dtype) * 2 + 1
    px = torch.rand(m, generator=g, dtype=dtype) * 6
    py = torch.rand(m, generator=g, dtype=dtype) * 6
    return vx, vy, vz, px, py


@pytest.mark.parametrize("perspective", [True, False])
def test_gradcheck_float64(perspective):
    vx, vy, vz, px, py = _pairs(torch.float64, m=30, seed=1)
    inputs = tuple(t.requires_grad_() for t in (vx, vy, vz))
    b0 = _forward(vx, vy, vz, px, py, perspective)[1][1]
    assert bool(((b0 >= 0).all(0)).any()) and bool(((b0 < 0).any(0)).any())  # inside and out

    def f(a, b, c):
        return PairFragments.apply(a, b, c, px, py, perspective)

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-4)])
@pytest.mark.parametrize("perspective", [True, False])
def test_vjp_matches_autograd_of_the_same_forward(dtype, tol, perspective):
    vx, vy, vz, px, py = _pairs(dtype, m=200, seed=2)
    g = torch.Generator().manual_seed(3)
    outs = {}
    for name, fn in (("analytic", PairFragments.apply),
                     ("autograd", lambda *a: _forward(*a)[0])):
        leaves = [t.clone().requires_grad_() for t in (vx, vy, vz)]
        out = fn(*leaves, px, py, perspective)
        outs[name] = (out, leaves)
    g = torch.Generator().manual_seed(3)
    cot = [torch.randn(t.shape, generator=g, dtype=dtype) for t in outs["autograd"][0]]
    grads = {}
    for name, (out, leaves) in outs.items():
        loss = sum((o * c).sum() for o, c in zip(out, cot, strict=True))
        grads[name] = torch.autograd.grad(loss, leaves)
    for o_a, o_b in zip(outs["analytic"][0], outs["autograd"][0], strict=True):
        assert torch.equal(o_a, o_b)  # the same forward, bitwise
    for a, b in zip(grads["analytic"], grads["autograd"], strict=True):
        assert float((a - b).abs().max() / b.abs().max()) < tol


def test_pixel_on_vertex_and_edge_has_finite_gradients():
    # pixel centre on a vertex (d2 = 0, sqrt's infinite slope) and on an edge
    vx = torch.tensor([[1.0, 0.0], [5.0, 4.0], [1.0, 0.0]], dtype=torch.float64)
    vy = torch.tensor([[1.0, 0.0], [1.0, 0.0], [5.0, 4.0]], dtype=torch.float64)
    vz = torch.full((3, 2), 2.0, dtype=torch.float64)
    px = torch.tensor([1.0, 2.0], dtype=torch.float64)
    py = torch.tensor([1.0, 0.0], dtype=torch.float64)
    leaves = [t.clone().requires_grad_() for t in (vx, vy, vz)]
    bary, depth, dist, dist2 = PairFragments.apply(*leaves, px, py, True)
    assert float(dist.detach().abs().max()) == 0.0
    (bary.sum() + depth.sum() + dist.sum() + dist2.sum()).backward()
    assert all(torch.isfinite(t.grad).all() for t in leaves)
