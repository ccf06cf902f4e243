"""The opt-in torch.compile'd kernels agree with the eager ones (slow: compiles)."""

from __future__ import annotations

import shutil

import pytest
import torch

from torchcam3d import set_backend
from torchcam3d.cameras import _kernels
from torchcam3d.cameras.distortion import brown_conrady_distort, brown_conrady_undistort

from ._helpers import BC8


def test_set_backend_is_public_and_scoped():
    import torchcam3d as tc

    before = tc.get_backend()
    with tc.set_backend("compiled"):
        assert _kernels.compiled_kernels_enabled() and tc.get_backend() == "compiled"
        with tc.set_backend("eager"):
            assert not _kernels.compiled_kernels_enabled()
        assert tc.get_backend() == "compiled"
    assert tc.get_backend() == before
    tc.set_backend("eager")  # without `with` it simply stays
    assert tc.get_backend() == "eager"
    tc.set_backend(before)
    with pytest.raises(ValueError, match="backend must be one of"):
        tc.set_backend("cuda")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="needs a C++ compiler")
def test_compiled_undistortion_matches_eager(generator):
    k = torch.tensor(BC8, dtype=torch.float32)
    xy = 0.7 * (2 * torch.rand(500, 2, generator=generator) - 1)
    xy_d = brown_conrady_distort(xy, k)
    eager, v_eager = brown_conrady_undistort(xy_d, k)
    with set_backend("compiled"):
        fast, v_fast = brown_conrady_undistort(xy_d, k)
    assert torch.equal(v_fast, v_eager)
    torch.testing.assert_close(fast[v_fast], eager[v_eager], atol=2e-7, rtol=0)
    torch.testing.assert_close(fast, xy, atol=2e-7, rtol=0)
    # past the fold of the radial profile: flagged in both paths, input returned
    k_fold = torch.tensor([-0.5, 0.0, 0.0, 0.0])
    past = torch.tensor([[0.6, 0.0], [0.1, 0.1]])
    with set_backend("compiled"):
        out, valid = brown_conrady_undistort(past, k_fold)
    assert valid.tolist() == [False, True] and torch.equal(out[0], past[0])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="needs a C++ compiler")
def test_compiled_undistort_pixels_matches_eager(generator):
    from torchcam3d.cameras.projection import undistort_pixels

    intr = torch.tensor([500.0, 480.0, 320.0, 240.0])
    k = torch.tensor(BC8)
    uv = torch.rand(300, 2, generator=generator) * torch.tensor([640.0, 480.0])
    eager, v_eager = undistort_pixels(uv, intr, k)
    with set_backend("compiled"):
        fast, v_fast = undistort_pixels(uv, intr, k)
    assert torch.equal(v_fast, v_eager)
    torch.testing.assert_close(fast, eager, atol=1e-4, rtol=0)
