"""Differentiable renderers: mesh rasterisation (hard and soft), shading, point splatting.

Volume rendering along rays lives in :mod:`torchcam3d.render.volume`.
"""

from .mesh import Fragments, rasterize_mesh, rasterize_mesh_screen, sigma_from_ndc

__all__ = ["Fragments", "rasterize_mesh", "rasterize_mesh_screen", "sigma_from_ndc"]
