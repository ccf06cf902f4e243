"""torchcam3d.geometry: multi-view geometry on plain tensors.

Homographies, camera matrices, epipolar geometry, triangulation, PnP, calibration, Plücker
lines and quadrics, visual-servo Jacobians and point primitives.  Pixels use torchcam3d's
convention (origin at the image's top-left corner); see ``docs/geometry.md``.
"""

from .camera_matrix import (
    CameraMatrixResult,
    camera_matrix,
    decompose_camera_matrix,
    estimate_camera_matrix,
    project_points,
    rq3,
)
from .epipolar import (
    EssentialResult,
    FundamentalResult,
    RecoverPoseResult,
    decompose_essential,
    epidist,
    epipolar_lines,
    epipoles,
    essential_from_cameras,
    essential_from_fundamental,
    find_essential,
    find_fundamental,
    fundamental_7point,
    fundamental_8point,
    fundamental_from_cameras,
    fundamental_from_essential,
    recover_pose,
    sampson_distance,
    symmetric_epipolar_distance,
)
from .homography import (
    HomographyDecomposition,
    HomographyResult,
    apply_homography,
    decompose_homography,
    filter_homography_solutions,
    find_homography,
    homography_dlt,
    homography_from_plane,
    homography_transfer_error,
    warp_image,
)
from .primitives import chessboard_points, cube_edges, mkcube, mkgrid

__all__ = [
    "CameraMatrixResult",
    "camera_matrix",
    "decompose_camera_matrix",
    "estimate_camera_matrix",
    "project_points",
    "rq3",
    "EssentialResult",
    "FundamentalResult",
    "RecoverPoseResult",
    "decompose_essential",
    "epidist",
    "epipolar_lines",
    "epipoles",
    "essential_from_cameras",
    "essential_from_fundamental",
    "find_essential",
    "find_fundamental",
    "fundamental_7point",
    "fundamental_8point",
    "fundamental_from_cameras",
    "fundamental_from_essential",
    "recover_pose",
    "sampson_distance",
    "symmetric_epipolar_distance",
    "HomographyDecomposition",
    "HomographyResult",
    "apply_homography",
    "decompose_homography",
    "filter_homography_solutions",
    "find_homography",
    "homography_dlt",
    "homography_from_plane",
    "homography_transfer_error",
    "warp_image",
    "chessboard_points",
    "cube_edges",
    "mkcube",
    "mkgrid",
]
