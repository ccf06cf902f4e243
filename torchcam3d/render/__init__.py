"""Differentiable renderers: mesh rasterisation (hard and soft), shading, point splatting.

Volume rendering along rays lives in :mod:`torchcam3d.render.volume`.
"""

from .mesh import Fragments, rasterize_mesh, rasterize_mesh_screen, sigma_from_ndc
from .points import PointsRender, ProjectedGaussians, project_gaussians, render_points
from .shading import (
    DirectionalLights,
    MeshRender,
    PointLights,
    face_normals,
    hard_blend,
    interpolate_face_attributes,
    phong_shading,
    render_mesh,
    sample_texture,
    soft_silhouette,
    softmax_blend,
    vertex_normals,
)

__all__ = [
    "Fragments",
    "rasterize_mesh",
    "rasterize_mesh_screen",
    "sigma_from_ndc",
    "PointsRender",
    "ProjectedGaussians",
    "project_gaussians",
    "render_points",
    "DirectionalLights",
    "MeshRender",
    "PointLights",
    "face_normals",
    "hard_blend",
    "interpolate_face_attributes",
    "phong_shading",
    "render_mesh",
    "sample_texture",
    "soft_silhouette",
    "softmax_blend",
    "vertex_normals",
]
