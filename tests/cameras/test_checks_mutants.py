"""Camera argument checks name the offending argument (mutation-testing survivors)."""

import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.cameras.transforms import as_vectors


def test_as_vectors_names_the_non_finite_argument():
    with pytest.raises(ValueError, match="eye"):
        as_vectors([float("nan"), 0.0, 3.0], "eye", None, "cpu")
    with pytest.raises(ValueError, match="up"):
        as_vectors(torch.tensor([0.0, float("inf"), 0.0]), "up", torch.float64, "cpu")
    assert as_vectors([1, 2, 3], "at", torch.float64, "cpu").dtype == torch.float64


def test_pinhole_camera_names_a_distortion_of_another_dtype():
    with pytest.raises(ValueError, match=r"distortion has dtype torch.float32 but K has dtype"):
        PinholeCamera(K=torch.eye(3, dtype=torch.float64),
                      cam_from_world=torch.eye(4, dtype=torch.float64),
                      distortion=torch.zeros(5), height=4, width=4)
