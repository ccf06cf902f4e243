"""undistort_image with ``alpha``: the output intrinsics come from the distortion
(mutation-testing survivor)."""

import torch

from torchcam3d.geometry.undistort import optimal_new_camera_matrix, undistort_image

DT = torch.float64


def test_alpha_uses_the_optimal_matrix_of_this_distortion():
    K = torch.tensor([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]], dtype=DT)
    dist = torch.tensor([-0.3, 0.09, 0.0, 0.0, 0.0], dtype=DT)
    g = torch.Generator().manual_seed(0)
    img = torch.rand(2, 24, 32, generator=g, dtype=DT)
    for alpha in (0.0, 1.0):
        new_K = optimal_new_camera_matrix(K, dist, height=24, width=32, alpha=alpha)
        assert not torch.allclose(new_K, K)  # the distortion moves the optimal matrix
        out = undistort_image(img, K, dist, alpha=alpha)
        ref = undistort_image(img, K, dist, new_K=new_K)
        assert torch.equal(out, ref)
        assert not torch.allclose(out, undistort_image(img, K, dist))
