"""Differentiable renderers: mesh rasterisation (hard and soft), shading, point splatting and
volume rendering along rays (:mod:`torchcam3d.render.volume`, NeRF's quadrature).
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
from .volume import VolumeRender, composite, render_rays, sample_along_rays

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
    "VolumeRender",
    "render_rays",
    "sample_along_rays",
    "composite",
]
