"""torchcam3d.io: camera files of other tools, parsed without evaluating anything.

* :mod:`~torchcam3d.io.blender`: NeRF / nerfstudio ``transforms.json``
  (:func:`read_transforms_json`, :func:`write_transforms_json`);
* :mod:`~torchcam3d.io.colmap`: COLMAP models, binary and text (``cameras``, ``images``,
  ``points3D``; :func:`read_colmap_model`, :func:`write_colmap_model` and per-file
  readers/writers), every COLMAP camera model;
* :mod:`~torchcam3d.io.opencv_yaml`: OpenCV ``FileStorage`` files, YAML / XML / JSON
  (:func:`read_opencv_storage`, :func:`write_opencv_storage`, :func:`read_opencv_yaml`,
  :func:`write_opencv_yaml`), calibration results (:func:`read_opencv_calibration`,
  :func:`write_opencv_calibration`) and stereo calibrations
  (:func:`read_opencv_stereo_calibration`);
* :mod:`~torchcam3d.io.bal`: Bundle Adjustment in the Large problems (:func:`read_bal`,
  :func:`write_bal`);
* :mod:`~torchcam3d.io.mesh`: meshes through trimesh (:func:`load_mesh`);
* :mod:`~torchcam3d.io.llff`: LLFF ``poses_bounds.npy`` folders (:func:`read_llff`,
  :func:`write_llff`);
* :mod:`~torchcam3d.io.scene`: :func:`load_scene`, one entry point that recognises a
  transforms.json, LLFF or COLMAP folder and returns images, cameras, points and bounds;
* :mod:`~torchcam3d.io.images`: image files with alpha composited over a background
  (:func:`read_image`, :func:`read_images`).

Axis flips and pixel-origin shifts all live in :mod:`torchcam3d.cameras.conventions`; see
``docs/conventions.md``. Malformed files raise ``ValueError`` naming the file and the line or key.
"""

from . import bal, blender, colmap, images, llff, mesh, opencv_yaml, scene
from .bal import BALProblem, read_bal, write_bal
from .blender import TransformsJson, read_transforms_json, write_transforms_json
from .colmap import (
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    ColmapPoints,
    camera_to_colmap,
    colmap_to_camera,
    read_cameras_bin,
    read_cameras_txt,
    read_colmap_model,
    read_images_bin,
    read_images_txt,
    read_points3d_bin,
    read_points3d_txt,
    write_cameras_bin,
    write_cameras_txt,
    write_colmap_model,
    write_images_bin,
    write_images_txt,
    write_points3d_bin,
    write_points3d_txt,
)
from .images import read_image, read_images
from .llff import LLFFScene, read_llff, write_llff
from .mesh import Mesh, load_mesh
from .opencv_yaml import (
    OpenCVStereoCalibration,
    read_opencv_calibration,
    read_opencv_stereo_calibration,
    read_opencv_storage,
    read_opencv_yaml,
    write_opencv_calibration,
    write_opencv_storage,
    write_opencv_yaml,
)
from .scene import Scene, SceneGroup, load_scene, scene_kind

__all__ = [
    "bal",
    "blender",
    "colmap",
    "images",
    "mesh",
    "opencv_yaml",
    "llff",
    "scene",
    "load_scene",
    "scene_kind",
    "Scene",
    "SceneGroup",
    "LLFFScene",
    "read_llff",
    "write_llff",
    "read_image",
    "read_images",
    "BALProblem",
    "read_bal",
    "write_bal",
    "Mesh",
    "load_mesh",
    "TransformsJson",
    "read_transforms_json",
    "write_transforms_json",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoints",
    "camera_to_colmap",
    "colmap_to_camera",
    "read_cameras_txt",
    "read_images_txt",
    "read_points3d_txt",
    "read_cameras_bin",
    "read_images_bin",
    "read_points3d_bin",
    "read_colmap_model",
    "write_cameras_txt",
    "write_images_txt",
    "write_points3d_txt",
    "write_cameras_bin",
    "write_images_bin",
    "write_points3d_bin",
    "write_colmap_model",
    "read_opencv_storage",
    "write_opencv_storage",
    "read_opencv_stereo_calibration",
    "OpenCVStereoCalibration",
    "read_opencv_yaml",
    "write_opencv_yaml",
    "read_opencv_calibration",
    "write_opencv_calibration",
]
