"""torchcam3d.cameras: learnable camera modules, distortion models, projection, placement.

See ``docs/cameras.md`` for the conventions (OpenCV camera frame, pixel origin at the image's
top-left corner) and the learnable parameters.
"""

from . import distortion, projection
from .base import CameraBase, concat_cameras
from .fisheye import FisheyeCamera
from .orthographic import OrthographicCamera
from .pinhole import K_from_fov, PinholeCamera
from .transforms import look_at_cam_from_world, look_at_view_transform

__all__ = [
    "CameraBase",
    "PinholeCamera",
    "FisheyeCamera",
    "OrthographicCamera",
    "concat_cameras",
    "K_from_fov",
    "look_at_cam_from_world",
    "look_at_view_transform",
    "distortion",
    "projection",
]
