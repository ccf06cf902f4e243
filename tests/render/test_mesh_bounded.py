"""The soft rasteriser's bound-first grid evaluation, the pruned selection network and the
pair backward's layout handling give the same values as the paths they replace."""

from __future__ import annotations

import math

import pytest
import torch

import torchcam3d.render._mesh_kernels as mesh_mod
from torchcam3d import set_backend
from torchcam3d.render import _mesh_pair, rasterize_mesh, sigma_from_ndc

from ._scenes import bunny, bunny_camera


@pytest.fixture(autouse=True)
def _pytorch_selection():
    """These tests take the PyTorch face selection's speed paths apart; the native backend
    (the default) selects in C, compared with this one in test_mesh_native.py."""
    with set_backend("eager"):
        yield


def _layers(dtype, n_faces, height, width, seed):
    """Random triangles of both orientations and sizes (up to about half the image), many
    overlapping per pixel, at random depths; some cross the image border."""
    g = torch.Generator().manual_seed(seed)
    centre = torch.rand(n_faces, 1, 2, generator=g, dtype=dtype) * torch.tensor(
        [width, height], dtype=dtype)
    spread = torch.rand(n_faces, 1, 1, generator=g, dtype=dtype) * 6 + 0.3
    pix = (centre + spread * torch.randn(n_faces, 3, 2, generator=g, dtype=dtype))
    z = torch.rand(n_faces, 1, generator=g, dtype=dtype) * 3 + 1
    z = z + 0.3 * torch.rand(n_faces, 3, generator=g, dtype=dtype)
    return (pix.reshape(1, 3 * n_faces, 2), z.reshape(1, 3 * n_faces),
            torch.arange(3 * n_faces).reshape(n_faces, 3))


def _table(pix, z, faces, radius, height, width):
    return mesh_mod._face_tables(pix, z, faces, znear=1e-4, perspective_correct=True,
                                 radius=radius, height=height, width=width)


def _bounded_scene(dtype, n_faces, height, width, sigma, seed, bound_seed, above=0.0):
    """A random soup's face table at blur ``sigma``, random per-pixel lower bounds ``lb``
    spanning the keys (a fifth of them ``-inf``, a fraction ``above`` of them ``+inf``), the
    faces' upper key bounds and those bounds by global face id."""
    pix, z, faces = _layers(dtype, n_faces, height, width, seed=seed)
    radius = math.sqrt(sigma * math.log(1 / 1e-4 - 1))
    ft = _table(pix, z, faces, radius, height, width)
    lower, upper = mesh_mod._key_bounds(ft)
    g = torch.Generator().manual_seed(bound_seed)
    lb = (torch.rand(height * width, generator=g) * (float(upper.max()) - float(lower.min()))
          + float(lower.min()))
    lb[torch.rand(height * width, generator=g) < 0.2] = -math.inf
    if above:
        lb[torch.rand(height * width, generator=g) < above] = math.inf
    up_by_gid = torch.full((faces.shape[0],), math.nan)
    up_by_gid[ft.gid] = upper
    return ft, radius, lb, upper, up_by_gid


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("sigma", [0.4, 1.6, 4.0])
def test_bounded_grid_equals_the_grid_filtered_by_the_bound(dtype, sigma):
    # every pair the grid evaluation keeps whose pixel's bound is at most its face's upper
    # key bound, and no other, with bitwise the same keys, in the same order; on padded and
    # unpadded grids (faces of mixed box sizes) and with bounds of every kind (-inf, finite
    # near the keys, above every key)
    height, width = 23, 29
    ft, radius, lb, upper, up_by_gid = _bounded_scene(dtype, 70, height, width, sigma,
                                                      int(sigma * 10), 3, above=0.1)
    n = ft.nb
    same = torch.nonzero((n[0] == n[0, 0]) & (n[1] == n[1, 0])).squeeze(-1)
    kept = 0
    for sel in (torch.arange(ft.gid.numel()), same, torch.arange(ft.gid.numel()).flip(0)[:7]):
        pid, key, gid = mesh_mod._grid_candidates(ft, sel, radius, True, False, width)
        ok = lb.index_select(0, pid) <= up_by_gid.index_select(0, gid)
        got = mesh_mod._grid_candidates_bounded(ft, sel, radius, width, (lb, upper))
        assert torch.equal(got[0], pid[ok])
        assert torch.equal(got[1], key[ok])
        assert torch.equal(got[2], gid[ok])
        kept += int(ok.sum())
        assert 0 < int(ok.sum()) < pid.numel() or sel.numel() < 10
    assert kept > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("sigma", [0.2, 0.8])
def test_flat_pairs_with_the_bound_equal_the_flat_pairs_filtered(dtype, sigma):
    # the flat (face, pixel) pair lists test the bound before gathering the faces' rows: the
    # same candidates, keys and order as the unbounded lists filtered by the bound
    height, width = 19, 17
    ft, radius, lb, upper, up_by_gid = _bounded_scene(dtype, 90, height, width, sigma,
                                                      int(sigma * 100), 5)
    sel = torch.arange(ft.gid.numel())
    cnt = ft.nb[0] * ft.nb[1]
    pid, key, gid = mesh_mod._flat_candidates(ft, sel, cnt, radius, True, False, width)
    ok = lb.index_select(0, pid) <= up_by_gid.index_select(0, gid)
    got = mesh_mod._flat_candidates(ft, sel, cnt, radius, True, False, width, (lb, upper))
    assert 0 < int(ok.sum()) < pid.numel()
    for a, b in zip(got, (pid[ok], key[ok], gid[ok]), strict=True):
        assert torch.equal(a, b)


def test_rest_pass_forms_few_keys_on_the_bunny(monkeypatch):
    # the faces of the orientation away from the camera are tested against the first pass's
    # k-th best keys before their keys are formed: on the bunny (64x64, K = 8, PyTorch3D's
    # sigma, every face on grids) few of their grid pairs get a key, and the fragments are
    # those of one pass over every face
    verts, faces = bunny(torch.float32)
    cam = bunny_camera(64, dtype=torch.float32)
    sigma = sigma_from_ndc(1e-4, 64, 64)
    counts = {True: [0, 0], False: [0, 0]}  # rest pass?: [grid pairs, keys formed]
    rest = [False]
    evaluate, bounded = mesh_mod._evaluate_faces, mesh_mod._grid_candidates_bounded

    def spy_evaluate(*args, **kwargs):
        rest[0] = kwargs.get("kth") is not None
        return evaluate(*args, **kwargs)

    def spy_bounded(ft, sel, radius, width, bound):
        out = bounded(ft, sel, radius, width, bound)
        n = ft.nb.index_select(1, sel)
        counts[rest[0]][0] += int((n[0] * n[1]).sum())
        counts[rest[0]][1] += out[0].numel()
        return out

    monkeypatch.setattr(mesh_mod, "_FLAT_MAX_PAIRS", 0)
    monkeypatch.setattr(mesh_mod, "_evaluate_faces", spy_evaluate)
    monkeypatch.setattr(mesh_mod, "_grid_candidates_bounded", spy_bounded)
    fr = rasterize_mesh(cam, verts, faces, faces_per_pixel=8, blur_sigma=sigma)
    pairs, keyed = counts[True]
    assert pairs > 10_000 and keyed < 0.05 * pairs  # 177 of 22,080
    monkeypatch.setattr(mesh_mod, "_TWO_PASS_MIN_FACES", 1 << 30)
    one = rasterize_mesh(cam, verts, faces, faces_per_pixel=8, blur_sigma=sigma)
    assert torch.equal(fr.face_index, one.face_index)
    assert torch.equal(fr.bary, one.bary)


def test_selection_network_needs_fewer_operations_and_selects_the_kth():
    # wire k - 1 of Batcher's network depends on 91 of the 126 max / min operations for 16
    # wires and k = 8; the pruned network still gives the k-th largest, ties and -inf included
    ops = sum(hi + lo for _, _, hi, lo in mesh_mod._selection_network(16, 8))
    assert ops == 91
    assert sum(hi + lo for _, _, hi, lo in mesh_mod._selection_network(16, 1)) == 15
    g = torch.Generator().manual_seed(0)
    for wires in (2, 4, 8, 16, 32):
        x = torch.randn(wires, 200, generator=g)
        x[:, :30] = 0.25
        x[-1, 50:70] = -math.inf
        desc = x.sort(0, descending=True).values
        for k in range(1, wires + 1):
            assert torch.equal(mesh_mod._network_kth(x, k), desc[k - 1])


@pytest.mark.parametrize("perspective", [True, False])
def test_pair_backward_is_the_same_for_any_cotangent_layout(perspective):
    # the bary cotangent arrives (M, 3) contiguous from the dense buffers, but any layout
    # gives bitwise the same vertex gradients (the rows are made contiguous first)
    g = torch.Generator().manual_seed(1)
    m = 500
    vx = torch.rand(3, m, generator=g) * 10
    vy = torch.rand(3, m, generator=g) * 10
    vz = torch.rand(3, m, generator=g) + 1
    px, py = torch.rand(m, generator=g) * 10, torch.rand(m, generator=g) * 10
    (bary, depth, _, _), saved = _mesh_pair._forward(vx, vy, vz, px, py, perspective)
    gb = torch.randn(m, 3, generator=g)
    gd, gdist, gd2 = (torch.randn(m, generator=g) for _ in range(3))
    base = _mesh_pair._backward(vx, vy, vz, px, py, bary, depth, *saved, gb, gd, gdist, gd2,
                                perspective)
    strided = torch.randn(3, m, generator=g).t()
    strided.copy_(gb)  # the same values, (M, 3) with strides (1, M)
    assert not strided.is_contiguous()
    other = _mesh_pair._backward(vx, vy, vz, px, py, bary, depth, *saved, strided, gd, gdist,
                                 gd2, perspective)
    for a, b in zip(base, other, strict=True):
        assert torch.equal(a, b)
        assert a.is_contiguous() and a.shape == (3, m)
    assert all(bool(t.abs().sum() > 0) for t in base)
