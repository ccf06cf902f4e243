import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.lie import se3_exp
from torchcam3d.refine.plots import frustum_segments, plot_cameras


def test_frustum_segments_of_the_identity_camera():
    seg = frustum_segments(torch.eye(4)[None], size=0.3)
    assert seg.shape == (8, 2, 3)
    h = 0.3 / 1.5
    corners = torch.tensor([[-h, -h, 0.3], [h, -h, 0.3], [h, h, 0.3], [-h, h, 0.3]],
                           dtype=torch.float64)
    torch.testing.assert_close(seg[:4, 0], torch.zeros(4, 3, dtype=torch.float64))  # centre
    torch.testing.assert_close(seg[:4, 1], corners)
    torch.testing.assert_close(seg[4:, 0], corners)  # the rim: corner j to corner j + 1
    torch.testing.assert_close(seg[4:, 1], corners.roll(-1, dims=0))


def test_frustum_segments_sit_at_each_camera_and_point_along_its_axis():
    g = torch.Generator().manual_seed(0)
    cams = se3_exp(torch.randn(5, 6, dtype=torch.float64, generator=g))
    seg = frustum_segments(cams, size=0.5).reshape(5, 8, 2, 3)
    centre = -(cams[:, :3, :3].transpose(-1, -2) @ cams[:, :3, 3:]).squeeze(-1)
    torch.testing.assert_close(seg[:, :4, 0], centre[:, None].expand(5, 4, 3))
    # every corner lies at depth `size` in its camera, on the ray through an image corner
    far = seg[:, :4, 1]
    in_cam = far @ cams[:, :3, :3].transpose(-1, -2) + cams[:, None, :3, 3]
    torch.testing.assert_close(in_cam[..., 2], torch.full((5, 4), 0.5, dtype=torch.float64))
    torch.testing.assert_close(in_cam[..., :2].abs(),
                               torch.full((5, 4, 2), 0.5 / 1.5, dtype=torch.float64))


def test_frustum_segments_reject_bad_input():
    with pytest.raises(ShapeError, match="cam_from_world"):
        frustum_segments(torch.eye(4), size=0.3)  # one camera needs its batch dimension
    with pytest.raises(ShapeError, match="cam_from_world"):
        frustum_segments(torch.zeros(2, 3, 4), size=0.3)
    with pytest.raises(ValueError, match="size must be positive"):
        frustum_segments(torch.eye(4)[None], size=0.0)


def test_plot_cameras_writes_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    g = torch.Generator().manual_seed(1)
    true = se3_exp(torch.randn(20, 6, dtype=torch.float64, generator=g))
    est = se3_exp(0.05 * torch.randn(20, 6, dtype=torch.float64, generator=g)) @ true
    plot_cameras(true, est, true, tmp_path / "cameras.png")
    from PIL import Image

    with Image.open(tmp_path / "cameras.png") as im:
        assert im.size == (1000, 500)
