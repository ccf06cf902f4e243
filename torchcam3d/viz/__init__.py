"""torchcam3d.viz: matplotlib figures (camera frustums, virtual image planes, epipolar lines,
flow fields, reprojection errors).  matplotlib is imported lazily by each function."""

from .plots import (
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

__all__ = [
    "plot_camera",
    "plot_epiline",
    "plot_flowfield",
    "plot_image_plane",
    "plot_line2",
    "plot_line3",
    "plot_point",
    "plot_reprojection_errors",
    "plot_wireframe",
]
