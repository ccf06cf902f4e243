"""torchcam3d.cameras: learnable camera modules, distortion models, projection, placement.

See ``docs/cameras.md`` for the conventions (OpenCV camera frame, pixel origin at the image's
top-left corner) and the learnable parameters.
"""

from . import conventions, distortion, interop, jacobians, projection
from .base import CameraBase, CameraJacobians, compose_pose_delta
from .batching import concat_cameras
from .fisheye import FisheyeCamera
from .interop import (
    from_blender,
    from_kornia,
    from_opencv,
    from_pytorch3d,
    to_blender,
    to_kornia,
    to_opencv,
    to_pytorch3d,
)
from .orthographic import OrthographicCamera
from .pinhole import K_from_fov, PinholeCamera
from .transforms import look_at_cam_from_world, look_at_view_transform

__all__ = [
    "CameraBase",
    "CameraJacobians",
    "compose_pose_delta",
    "PinholeCamera",
    "FisheyeCamera",
    "OrthographicCamera",
    "concat_cameras",
    "K_from_fov",
    "look_at_cam_from_world",
    "look_at_view_transform",
    "distortion",
    "projection",
    "jacobians",
    "conventions",
    "interop",
    "from_opencv",
    "to_opencv",
    "from_blender",
    "to_blender",
    "from_pytorch3d",
    "to_pytorch3d",
    "from_kornia",
    "to_kornia",
]
