"""Bundle adjustment's projection kernel (torchcam3d/_csrc/ba.c) against its PyTorch twin,
project_observations, and bundle_adjust on the native and eager backends."""

import pytest
import torch

import torchcam3d as tc
from torchcam3d import _native
from torchcam3d.lie import so3_exp
from torchcam3d.optim._ba_model import project_observations
from torchcam3d.optim.ba_problems import BAProblemConfig, make_ba_problem
from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust

F64 = torch.float64
LIB = _native.load("ba")
pytestmark = [pytest.mark.skipif(LIB is None, reason="native kernel unavailable"),
              pytest.mark.usefixtures("native_backend")]


def _scene(seed, N=4, P=50, M=300, D=8, rational=True):
    g = torch.Generator().manual_seed(seed)
    R = so3_exp(0.3 * torch.randn(N, 3, generator=g, dtype=F64))
    t = torch.randn(N, 3, generator=g, dtype=F64) * 0.2 + torch.tensor([0, 0, 5.0], dtype=F64)
    intr = torch.tensor([[500.0, 480, 320, 240]], dtype=F64) + torch.rand(N, 4, generator=g,
                                                                          dtype=F64)
    dist = None
    if D:
        dist = 0.05 * torch.randn(N, D, generator=g, dtype=F64)
        if D == 8 and not rational:
            dist[:, 5:] = 0
    X = torch.randn(P, 3, generator=g, dtype=F64)
    ci = torch.randint(0, N, (M,), generator=g).sort().values
    pi = torch.randint(0, P, (M,), generator=g)
    return R, t, intr, dist, X, ci, pi


def _native_project(R, t, intr, dist, X, ci, pi, jac):
    N, M = R.shape[0], ci.numel()
    cams = torch.zeros(N, 24, dtype=F64)
    cams[:, :9], cams[:, 9:12], cams[:, 12:16] = R.reshape(N, 9), t, intr
    rational = False
    if dist is not None:
        cams[:, 16:16 + dist.shape[1]] = dist
        rational = dist.shape[1] > 5 and bool((dist[:, 5:] != 0).any())
    out = [torch.empty(2, M, dtype=F64), torch.empty(M, dtype=F64), torch.empty(M, dtype=F64),
           torch.empty(2, 6, M, dtype=F64), torch.empty(2, 3, M, dtype=F64)]
    LIB.torchcam3d_ba_project(0, M, M, ci.data_ptr(), pi.data_ptr(), cams.data_ptr(),
                              X.contiguous().data_ptr(), int(rational), int(jac),
                              *(o.data_ptr() for o in out))
    return out


@pytest.mark.parametrize("D,rational", [(0, False), (4, False), (5, False), (8, False),
                                        (8, True)])
def test_projection_kernel_matches_project_observations(D, rational):
    R, t, intr, dist, X, ci, pi = _scene(D + rational, D=D, rational=rational)
    ref = project_observations(R.reshape(-1, 9)[ci].T, t[ci].T, X[pi].T, intr[ci].T,
                               None if dist is None else dist[ci].T)
    pixels, depth, r2, Jc, Jp = _native_project(R, t, intr, dist, X, ci, pi, True)
    torch.testing.assert_close(pixels, ref["pixels"], rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(depth, ref["depth"], rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(r2, ref["r2"], rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(Jc, ref["camera"], rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(Jp, ref["point"], rtol=1e-10, atol=1e-8)
    values = _native_project(R, t, intr, dist, X, ci, pi, False)  # (contracted differently)
    torch.testing.assert_close(values[0], pixels, rtol=1e-14, atol=1e-12)
    assert torch.equal(values[1], depth)


_RADIAL = (0.02, -0.01, 0.0, 0.0, 0.0)
_FULL = (0.02, -0.01, 1e-3, -1e-3, 1e-3)


@pytest.mark.parametrize("distortion,kw", [
    *((d, kw) for d in (None, _RADIAL, _FULL)
      for kw in ({"fix_scale": True}, {"fix_cameras": (0, 2)},
                 {"loss": "cauchy", "loss_scale": 2.0})),
    # intrinsics optimised: the PyTorch projection, the native reduced system with m = 8
    (_RADIAL, {"optimize_intrinsics": ("focal", "k1"), "loss": "huber", "loss_scale": 2.0,
               "fix_scale": True}),
])
def test_bundle_adjust_same_on_both_backends(distortion, kw):
    cfg = BAProblemConfig(num_cameras=6, num_points=90, distortion=distortion)
    p = make_ba_problem(cfg, generator=torch.Generator().manual_seed(8))
    cams = p.initial_cameras()

    def run():
        return bundle_adjust(cams, p.initial_points, p.camera_index, p.point_index, p.pixels,
                             config=BundleAdjustConfig(linear_solver="dense"), **kw)

    got = run()
    with tc.set_backend("eager"):
        ref = run()
    assert got.iterations == ref.iterations
    assert got.report.costs == pytest.approx(ref.report.costs, rel=1e-9)
    torch.testing.assert_close(got.points_world, ref.points_world, rtol=1e-8, atol=1e-8)
