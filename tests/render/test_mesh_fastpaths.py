"""The rasteriser's speed paths (hidden-face culling, candidate pruning, tie order) change nothing."""

from __future__ import annotations

import pytest
import torch

import torchcam3d.render._mesh_kernels as mesh_mod
from torchcam3d import set_backend
from torchcam3d.render import rasterize_mesh, rasterize_mesh_screen, sigma_from_ndc
from torchcam3d.render._reference import rasterize_reference

from ._scenes import bunny, bunny_camera

H, W = 7, 8


@pytest.fixture(autouse=True)
def _pytorch_selection():
    """These tests take the PyTorch face selection's speed paths apart; the native backend
    (the default) selects in C, compared with this one in test_mesh_native.py."""
    with set_backend("eager"):
        yield


def _layers(dtype, f=24, seed=0):
    """Random triangles of both orientations, many overlapping per pixel, at random depths."""
    g = torch.Generator().manual_seed(seed)
    centre = torch.rand(f, 1, 2, generator=g, dtype=dtype) * torch.tensor([W, H], dtype=dtype)
    pix = (centre + 2.5 * torch.randn(f, 3, 2, generator=g, dtype=dtype)).reshape(1, 3 * f, 2)
    z = (torch.rand(f, 1, generator=g, dtype=dtype) * 3 + 1 + 0.2 * torch.rand(f, 3, generator=g,
                                                                               dtype=dtype))
    return pix, z.reshape(1, 3 * f), torch.arange(3 * f).reshape(f, 3)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("k", [1, 4])
def test_hidden_face_culling_matches_reference(monkeypatch, dtype, k):
    pix, z, faces = _layers(dtype)
    kw = dict(height=H, width=W, faces_per_pixel=k, blur_sigma=0.8)
    ref = rasterize_reference(pix, z, faces, **kw)
    one_pass = rasterize_mesh_screen(pix, z, faces, **kw)
    monkeypatch.setattr(mesh_mod, "_TWO_PASS_MIN_FACES", 1)
    two_pass = rasterize_mesh_screen(pix, z, faces, **kw)
    small = rasterize_mesh_screen(pix, z, faces, chunk_size=5, **kw)
    assert int((ref.face_index >= 0).sum()) > H * W * k // 2
    for fr in (one_pass, two_pass, small):
        assert torch.equal(fr.face_index, ref.face_index)
        assert torch.allclose(fr.depth, ref.depth, atol=1e-5, rtol=1e-5)


def test_equal_depths_are_ordered_by_face_id():
    # a fan around one vertex, all at the same depth: outside the fan the clamped barycentrics
    # of every face give exactly that vertex's depth, so the keys tie exactly
    ang = torch.linspace(0, 2 * torch.pi, 9, dtype=torch.float64)[:-1]
    ring = torch.stack((5 + 2 * ang.cos(), 4.5 + 2 * ang.sin()), -1)
    pix = torch.cat((torch.tensor([[5.0, 4.5]], dtype=torch.float64), ring))[None]
    faces = torch.tensor([[0, 1 + i, 1 + (i + 1) % 8] for i in range(8)])
    z = torch.full((1, 9), 2.0, dtype=torch.float64)
    for chunk in (1 << 22, 3):
        fr = rasterize_mesh_screen(pix, z, faces, height=H, width=W, faces_per_pixel=3,
                                   blur_sigma=2.0, chunk_size=chunk)
        fi = fr.face_index
        tie = (fr.depth[..., 1:] == fr.depth[..., :-1]) & (fi[..., 1:] >= 0)
        assert int(tie.sum()) > 10
        assert bool((fi[..., 1:][tie] > fi[..., :-1][tie]).all())
        k1 = rasterize_mesh_screen(pix, z, faces, height=H, width=W, blur_sigma=2.0,
                                   chunk_size=chunk)
        assert torch.equal(k1.face_index[..., 0], fi[..., 0])


@pytest.mark.parametrize("size,k", [(32, 4), (64, 8)])
def test_bunny_two_pass_equals_one_pass(monkeypatch, size, k):
    # the multi-pass path (seed quarter, k-th best filters, hidden-face culling) is exact
    verts, faces = bunny(torch.float32)
    cam = bunny_camera(size, dtype=torch.float32)
    kw = dict(faces_per_pixel=k, blur_sigma=sigma_from_ndc(1e-4, size, size))
    two = rasterize_mesh(cam, verts, faces, **kw)
    monkeypatch.setattr(mesh_mod, "_TWO_PASS_MIN_FACES", 1 << 62)
    one = rasterize_mesh(cam, verts, faces, **kw)
    assert torch.equal(two.face_index, one.face_index)
    assert torch.equal(two.depth, one.depth)


@pytest.mark.parametrize("face_offset", [0, 1 << 40])
def test_topk_by_pixel_orders_ties_by_face_id(face_offset):
    # keys drawn from a few values (many exact ties) and from a wide range; face ids small
    # (the one packed sort) or so large that pixel, code and face need over 63 bits (the
    # sort of pixel and code, then of the tied runs): both give each pixel's k largest keys
    # in descending order, ties by ascending face id
    g = torch.Generator().manual_seed(3)
    npix, n, k = 40, 3000, 5
    pid = torch.randint(0, npix, (n,), generator=g)
    few = torch.randint(0, 4, (n,), generator=g).double() * 0.25
    key = torch.where(torch.rand(n, generator=g) < 0.5, few, torch.randn(n, generator=g,
                                                                         dtype=torch.float64))
    face = torch.randperm(1 << 12, generator=g)[:n] + face_offset
    best_key = torch.empty(npix, k, dtype=torch.float64)
    best_face = torch.empty(npix, k, dtype=torch.long)
    mesh_mod._topk_by_pixel(pid, key, face, k, best_key, best_face)
    k32 = key.float()
    for p in range(npix):
        m = pid == p
        order = sorted(range(int(m.sum())), key=lambda i: (-float(k32[m][i]), int(face[m][i])))
        top = order[:k]
        assert best_face[p, :len(top)].tolist() == [int(face[m][i]) for i in top]
        assert best_key[p, :len(top)].tolist() == [float(key[m][i]) for i in top]
        assert bool((best_face[p, len(top):] == -1).all())


@pytest.mark.parametrize("spread", [1 << 8, 1 << 20, 1 << 31])
def test_prune_keeps_every_pixels_top_k(spread):
    # codes clustered near each pixel's best (ties included) and far behind it: the radix
    # pre-selection keeps a superset of every pixel's k smallest codes, ties at the cut too
    g = torch.Generator().manual_seed(0)
    npix, n, k = 50, 20000, 8
    pid = torch.randint(0, npix, (n,), generator=g)
    code = torch.randint(0, spread, (n,), generator=g) + torch.randint(0, 2, (n,), generator=g) * (1 << 31)
    code = code.clamp(max=(1 << 32) - 1)
    keep = mesh_mod._prune_topk(pid, code, k, npix)
    assert keep.numel() < n or spread > 1 << 24  # wide spreads fall into the last bin
    for p in range(npix):
        c = code[pid == p]
        kth = c.sort().values[k - 1]
        kept = code[keep][pid[keep] == p]
        assert int((kept <= kth).sum()) == int((c <= kth).sum())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("k,sigma,order", [(1, 0.0, "depth"), (3, 0.0, "depth"),
                                           (3, 0.8, "depth"), (2, 0.8, "distance")])
def test_flat_pairs_equal_grid_buckets(monkeypatch, dtype, k, sigma, order):
    # small faces go through one flat (face, pixel) list, large ones through per-size grids:
    # both give bitwise the same fragments, for two cameras and in small chunks too
    g = torch.Generator().manual_seed(3)
    pix0, z0, faces = _layers(dtype, f=30, seed=2)
    small = pix0.reshape(30, 3, 2).mean(1, keepdim=True)
    shrink = (small + 0.3 * (pix0.reshape(30, 3, 2) - small)).reshape(1, 90, 2)
    pix = torch.cat((pix0, shrink + 0.1 * torch.randn(shrink.shape, generator=g, dtype=dtype)))
    z = torch.cat((z0, z0.flip(-1)))
    kw = dict(height=H, width=W, faces_per_pixel=k, blur_sigma=sigma, order=order)
    runs = []
    for flat_max in (0, 1 << 30, mesh_mod._FLAT_MAX_PAIRS):
        monkeypatch.setattr(mesh_mod, "_FLAT_MAX_PAIRS", flat_max)
        runs += [rasterize_mesh_screen(pix, z, faces, **kw),
                 rasterize_mesh_screen(pix, z, faces, chunk_size=7, **kw)]
    assert int(runs[0].mask.sum()) > H * W // 2
    for fr in runs[1:]:
        assert torch.equal(fr.face_index, runs[0].face_index)
        for name in ("bary", "depth", "dist", "dist2"):
            assert torch.equal(getattr(fr, name), getattr(runs[0], name)), name


def test_merged_groups_joins_the_rare_box_sizes():
    # faces per box size (nx, ny): the rare sizes (groups 1, 2, 4) form one run on their
    # largest box, the large groups keep their own; every group is in exactly one run
    counts, nx, ny = [3000, 4, 2, 2000, 1], [9, 10, 11, 9, 12], [9, 9, 9, 10, 10]
    runs = mesh_mod._merged_groups(counts, nx, ny)
    assert runs == [([4, 2, 1], 12 * 10), ([3], 9 * 10), ([0], 9 * 9)]
    assert mesh_mod._merged_groups([5, 5], [8, 8], [8, 8]) == [([0, 1], 64)]
    assert mesh_mod._merged_groups([], [], []) == []


@pytest.mark.parametrize("k,sigma", [(1, 0.0), (3, 0.8)])
def test_merged_box_groups_give_the_same_fragments(monkeypatch, k, sigma):
    # every box-size group alone, the default merging, and one run padded to the largest box:
    # bitwise the same fragments (the kernels mask the pairs outside each face's true box)
    pix, z, faces = _layers(torch.float64, f=30, seed=4)
    monkeypatch.setattr(mesh_mod, "_FLAT_MAX_PAIRS", 0)  # every face on the grids
    kw = dict(height=H, width=W, faces_per_pixel=k, blur_sigma=sigma)
    runs = []
    for slack in (-1, mesh_mod._MERGE_SLACK, 1 << 40):
        monkeypatch.setattr(mesh_mod, "_MERGE_SLACK", slack)
        runs.append(rasterize_mesh_screen(pix, z, faces, **kw))
    assert int(runs[0].mask.sum()) > H * W // 2
    for fr in runs[1:]:
        assert torch.equal(fr.face_index, runs[0].face_index)
        for name in ("bary", "depth", "dist", "dist2"):
            assert torch.equal(getattr(fr, name), getattr(runs[0], name)), name


def test_group_threshold_keeps_ties(monkeypatch):
    # the fan's keys tie exactly outside it; the multi-pass path (face-group threshold,
    # window-minimum hidden-face test) must keep every tie at its cuts
    ang = torch.linspace(0, 2 * torch.pi, 13, dtype=torch.float64)[:-1]
    ring = torch.stack((5 + 2 * ang.cos(), 4.5 + 2 * ang.sin()), -1)
    pix = torch.cat((torch.tensor([[5.0, 4.5]], dtype=torch.float64), ring))[None]
    faces = torch.tensor([[0, 1 + i, 1 + (i + 1) % 12] for i in range(12)])
    faces = torch.cat((faces, faces.flip(-1)))  # both orientations: front and back passes
    z = torch.full((1, 13), 2.0, dtype=torch.float64)
    kw = dict(height=H, width=W, faces_per_pixel=4, blur_sigma=2.0)
    one = rasterize_mesh_screen(pix, z, faces, **kw)
    monkeypatch.setattr(mesh_mod, "_TWO_PASS_MIN_FACES", 1)
    for chunk in (1 << 22, 5):
        two = rasterize_mesh_screen(pix, z, faces, chunk_size=chunk, **kw)
        assert torch.equal(two.face_index, one.face_index)
        assert torch.equal(two.depth, one.depth)


def _table(pix, z, faces, radius, height, width):
    return mesh_mod._face_tables(pix, z, faces, znear=1e-4, perspective_correct=True,
                                 radius=radius, height=height, width=width)


def _final_kth(ft, dims, k, radius):
    best = (torch.full((dims[0] * dims[2] * dims[3], k), -torch.inf, dtype=ft.x.dtype),
            torch.full((dims[0] * dims[2] * dims[3], k), -1, dtype=torch.long))
    mesh_mod._evaluate_faces(ft, torch.arange(ft.gid.numel()), best, dims, radius, True,
                             1 << 22, False)
    return best[0][:, -1].to(torch.float32)


@pytest.mark.parametrize("k,groups", [(4, 4), (4, 8), (8, 16)])
@pytest.mark.parametrize("sigma", [0.3, 0.8, 3.0])
def test_kth_lower_bound_is_below_every_pixels_kth(k, groups, sigma):
    # two cameras of overlapping layers: the bound never exceeds a pixel's final k-th best key
    # (so the pair prefilter drops nothing that belongs to a top k) and is finite somewhere
    # (it can prune); below a radius of half a pixel diagonal there is none
    import math

    pa, za, faces = _layers(torch.float32, f=60, seed=4)
    pb, zb, _ = _layers(torch.float32, f=60, seed=5)
    pix, z = torch.cat((pa, pb)), torch.cat((za, zb))
    radius = math.sqrt(sigma * math.log(1 / 1e-4 - 1))
    ft = _table(pix, z, faces, radius, H, W)
    dims = (2, faces.shape[0], H, W)
    cols, lower = torch.arange(ft.gid.numel()), mesh_mod._key_bounds(ft)[0]
    lb = mesh_mod._kth_lower_bound(ft, cols, lower, k, radius, dims, groups)
    kth = _final_kth(ft, dims, k, radius)
    assert bool((lb <= kth).all())
    assert int(torch.isfinite(lb).sum()) >= (1 if sigma < 0.5 else H * W // 4)
    assert mesh_mod._kth_lower_bound(ft, cols, lower, k, 0.7, dims, groups) is None


def test_kth_lower_bound_prunes_most_bunny_pairs():
    # on the dense bunny (K = 8, PyTorch3D's sigma; 64x64 here, where faces are larger in
    # pixels than at 256x256) the bound proves over 45 % of the front faces' (face, pixel)
    # pairs out of every top 8 before their keys are formed
    import math

    verts, faces = bunny(torch.float32)
    cam = bunny_camera(64, dtype=torch.float32)
    vc = verts @ cam.cam_from_world[0, :3, :3].T + cam.cam_from_world[0, :3, 3]
    pix = cam.project_cam(vc[None]).detach()
    radius = math.sqrt(sigma_from_ndc(1e-4, 64, 64) * math.log(1 / 1e-4 - 1))
    ft = _table(pix, vc[None, :, 2].detach(), faces, radius, 64, 64)
    dims = (1, faces.shape[0], 64, 64)
    cols = torch.nonzero(ft.area2 > 0).squeeze(-1)  # the front orientation (faces away: < 0)
    if float(ft.kz[:, cols].amax(0).mean()) < float(ft.kz[:, ft.area2 < 0].amax(0).mean()):
        cols = torch.nonzero(ft.area2 < 0).squeeze(-1)
    lower, upper = mesh_mod._key_bounds(ft)
    lb = mesh_mod._kth_lower_bound(ft, cols, lower, 8, radius, dims, 16)
    kth = _final_kth(ft, dims, 8, radius)
    assert bool((lb <= kth).all())
    upper = upper.index_select(0, cols)
    dropped = total = 0
    for c, u in zip(cols.tolist(), upper.tolist(), strict=True):
        (x0, y0), (nx, ny) = ft.j0[:, c].tolist(), ft.nb[:, c].tolist()
        box = lb.view(64, 64)[y0:y0 + ny, x0:x0 + nx]
        dropped += int((box > u).sum())
        total += nx * ny
    assert dropped > 0.45 * total  # 49.8 %; 39.7 % when the bound used the centroids alone


@pytest.mark.parametrize("k,sigma", [(3, 0.8), (4, 2.0), (2, 0.2)])
def test_two_pass_with_prefilter_matches_reference_two_cameras(monkeypatch, k, sigma):
    pa, za, faces = _layers(torch.float64, f=40, seed=6)
    pb, zb, _ = _layers(torch.float64, f=40, seed=7)
    pix, z = torch.cat((pa, pb)), torch.cat((za, zb))
    kw = dict(height=H, width=W, faces_per_pixel=k, blur_sigma=sigma)
    ref = rasterize_reference(pix, z, faces, **kw)
    monkeypatch.setattr(mesh_mod, "_TWO_PASS_MIN_FACES", 1)
    for flat_max in (0, 1 << 30):  # every face on grids, every face on flat pair lists
        monkeypatch.setattr(mesh_mod, "_FLAT_MAX_PAIRS", flat_max)
        for chunk in (1 << 22, 9):
            fr = rasterize_mesh_screen(pix, z, faces, chunk_size=chunk, **kw)
            assert torch.equal(fr.face_index, ref.face_index)
            assert torch.allclose(fr.depth, ref.depth, atol=1e-9, rtol=1e-9)


@pytest.mark.parametrize("groups", [1, 2, 4, 8, 16, 32])
def test_kth_largest_network_equals_sort(groups):
    g = torch.Generator().manual_seed(groups)
    x = torch.randn(groups, 300, generator=g)
    x[:, :20] = 0.5  # ties
    x[0, 40:60] = -torch.inf
    desc = x.sort(0, descending=True).values
    for k in range(1, groups + 1):
        assert torch.equal(mesh_mod._kth_largest(x, k), desc[k - 1])


@pytest.mark.parametrize("a", [0, 1, 2, 3, 5])
def test_window_max_equals_max_pool(a):
    x = torch.randn(2, 3, 11, 13, generator=torch.Generator().manual_seed(a))
    pool = torch.nn.functional.max_pool2d
    win = mesh_mod._window_max
    assert torch.equal(win(x, a, a, 3), pool(x, (1, 2 * a + 1), 1, (0, a)))
    assert torch.equal(win(x, a, a, 2), pool(x, (2 * a + 1, 1), 1, (a, 0)))
    # one-sided windows [i, i + n) as the hidden-face test uses them
    n = 2 * a + 1
    padded = torch.nn.functional.pad(x, (0, n - 1, 0, n - 1), value=-torch.inf)
    assert torch.equal(win(win(x, 0, n - 1, 3), 0, n - 1, 2), pool(pool(padded, (1, n), 1), (n, 1), 1))


def test_index_tensors_follow_the_inputs_not_the_default_device():
    # under another default device (here "meta") the rasteriser still builds its index
    # tensors on the inputs' device and gives the same fragments
    pix, z, faces = _layers(torch.float64)
    kw = dict(height=H, width=W, faces_per_pixel=2, blur_sigma=0.8)
    ref = rasterize_mesh_screen(pix, z, faces, **kw)
    with torch.device("meta"):
        fr = rasterize_mesh_screen(pix, z, faces, **kw)
    assert fr.face_index.device.type == "cpu"
    assert torch.equal(fr.face_index, ref.face_index) and torch.equal(fr.depth, ref.depth)
