"""Smoke and content tests of the torchcam3d.viz plot_* family (Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from torchcam3d.cameras import PinholeCamera  # noqa: E402
from torchcam3d.geometry import (
    cube_edges,
    flowfield,
    fundamental_from_cameras,
    mkcube,
    plucker_join,
)  # noqa: E402
from torchcam3d.viz import (  # noqa: E402
    plot_camera,
    plot_epiline,
    plot_flowfield,
    plot_image_plane,
    plot_line2,
    plot_line3,
    plot_point,
    plot_reprojection_errors,
    plot_wireframe,
)

from ._mvtb import F64, K_default, trans  # noqa: E402


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_plot_point_projects_mvtb_example():
    # MVTB camera.plot_point([0.2, 0.3, 2]) on the Default camera: pixel (580, 620) + 0.5
    ax, pix = plot_point(
        torch.tensor([[0.2, 0.3, 2.0]], dtype=F64), K=K_default(), height=1000, width=1000
    )
    torch.testing.assert_close(pix, torch.tensor([[580.5, 620.5]], dtype=F64))
    x, y = ax.lines[-1].get_data()
    assert float(x[0]) == 580.5 and float(y[0]) == 620.5
    assert ax.get_ylim() == (1000.0, 0.0)  # v points down


def test_lines_wireframe_epilines_and_cameras():
    K = K_default()
    cam = PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=F64), height=1000, width=1000)
    ax = plot_image_plane(cam)
    plot_line2(torch.tensor([1.0, 0.2, -500], dtype=F64), cam, ax=ax)  # MVTB plot_line2 example
    seg = ax.lines[-1].get_data()
    assert len(seg[0]) == 2
    L = plucker_join(torch.tensor([-1.0, 0, 5], dtype=F64), torch.tensor([1.0, 0.5, 5], dtype=F64))
    plot_line3(L[None], cam, ax=ax)
    n = len(ax.lines)
    plot_wireframe(mkcube(0.2, world_from_object=trans(z=1.0)), cube_edges(), cam, ax=ax, fmt="k--")
    assert len(ax.lines) == n + 12
    F = fundamental_from_cameras(
        K, torch.eye(4, dtype=F64), K, torch.linalg.inv(trans(0.1, 0.05, 0))
    )
    plot_epiline(F, torch.tensor([[468.5, 548.5]], dtype=F64), cam, ax=ax)
    cams = PinholeCamera(
        K=K.expand(2, 3, 3),
        cam_from_world=torch.stack([torch.eye(4, dtype=F64), trans(1.0)]),
        height=1000,
        width=1000,
    )
    ax3 = plot_camera(cams, scale=0.5, label="cam")
    assert len(ax3.lines) == 16


def test_flowfield_and_reprojection_plot(tmp_path):
    pix, flow = flowfield(
        K_default(), torch.tensor([0.0, 0, 0, 0, 1, 0], dtype=F64), height=1000, width=1000
    )
    ax = plot_flowfield(pix, flow, height=1000, width=1000)
    assert len(ax.collections) == 1
    errs = [torch.randn(10, 2, dtype=F64), torch.randn(12, 2, dtype=F64)]
    out = tmp_path / "err.png"
    assert plot_reprojection_errors(errs, path=out) is None and out.stat().st_size > 1000
    assert plot_reprojection_errors(errs) is not None


def test_missing_size_raises():
    with pytest.raises(ValueError, match="height= and width="):
        plot_image_plane(K=K_default())
    with pytest.raises(ValueError, match="camera module or K"):
        plot_point(torch.zeros(1, 3))
