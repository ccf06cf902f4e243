"""Triangle meshes from OBJ / PLY / GLB / glTF / OFF / STL files, through trimesh.

:func:`load_mesh` returns plain tensors ready for :func:`torchcam3d.render.render_mesh`:
vertices ``(V, 3)``, faces ``(F, 3)`` int64, optional per-vertex RGB colours ``(V, 3)`` in
[0, 1], optional per-vertex UV coordinates ``(V, 2)`` (OBJ convention, ``v`` up; trimesh
duplicates vertices on UV seams, so ``faces`` index the UVs too) and the texture image
``(C, H, W)`` in [0, 1]. Nothing is downloaded or evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

__all__ = ["Mesh", "load_mesh", "SUPPORTED_MESH_FORMATS"]

SUPPORTED_MESH_FORMATS = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


@dataclass
class Mesh:
    """A triangle mesh as tensors (frames and units are those of the file).

    Attributes:
        verts: ``(V, 3)`` vertex positions.
        faces: ``(F, 3)`` int64 vertex indices (counter-clockwise seen from outside).
        vertex_colors: ``(V, 3)`` RGB in [0, 1], or None.
        uv: ``(V, 2)`` texture coordinates (``v`` up: (0, 0) is the image's bottom-left), or None.
        texture: ``(C, H, W)`` image in [0, 1] (C = 3 or 4), or None.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    vertex_colors: torch.Tensor | None = None
    uv: torch.Tensor | None = None
    texture: torch.Tensor | None = None

    def render_texture(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """``(faces_uv, uv, image)`` for :func:`~torchcam3d.render.render_mesh`'s ``texture=``."""
        if self.uv is None or self.texture is None:
            return None
        return self.faces, self.uv, self.texture[:3]


def _image_of(material):
    for name in ("image", "baseColorTexture"):
        img = getattr(material, name, None)
        if img is not None:
            return img
    return None


def load_mesh(path: str | Path, *, dtype: torch.dtype = torch.float32, device=None) -> Mesh:
    """Load a triangle mesh (scenes are merged into one mesh).

    Args:
        path: ``.obj``, ``.ply``, ``.glb``, ``.gltf``, ``.off`` or ``.stl`` file.
        dtype: floating dtype of the returned vertices, colours, UVs and texture.
        device: device of the returned tensors.

    Returns:
        :class:`Mesh`.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: unsupported extension, or a file without triangles.

    Examples:
        >>> from pathlib import Path
        >>> import torchcam3d
        >>> mesh = load_mesh(Path(torchcam3d.__file__).parent / "data" / "bunny.ply")
        >>> mesh.verts.shape, mesh.faces.shape, mesh.faces.dtype
        (torch.Size([35947, 3]), torch.Size([69451, 3]), torch.int64)
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_MESH_FORMATS:
        raise ValueError(
            f"unsupported mesh format {suffix!r} for {path}; supported: "
            f"{', '.join(SUPPORTED_MESH_FORMATS)}"
        )
    try:
        loaded = trimesh.load(path, process=False)
    except (IndexError, KeyError) as err:  # faces naming vertices the file does not have
        raise ValueError(f"{path}: a face refers to a vertex the file does not define "
                         f"({type(err).__name__}: {err})") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a readable {suffix} mesh ({err})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms) if geoms else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path} contains no triangles")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    face_index = np.asarray(loaded.faces, dtype=np.int64)
    if not np.isfinite(vertices).all():
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(-1))[0])
        raise ValueError(f"{path}: vertex {bad} is not finite ({vertices[bad].tolist()})")
    if face_index.min() < 0 or face_index.max() >= len(vertices):
        raise ValueError(f"{path}: a face refers to vertex {int(face_index.max())} of "
                         f"{len(vertices)}")
    like = dict(dtype=dtype, device=device)
    verts = torch.as_tensor(vertices).to(**like)
    faces = torch.as_tensor(face_index, device=device)
    mesh = Mesh(verts, faces)
    visual = loaded.visual
    if getattr(visual, "kind", None) == "vertex":
        rgb = np.asarray(visual.vertex_colors)[:, :3].astype(np.float64) / 255.0
        mesh.vertex_colors = torch.as_tensor(rgb).to(**like)
    elif getattr(visual, "kind", None) == "texture" and getattr(visual, "uv", None) is not None:
        mesh.uv = torch.as_tensor(np.asarray(visual.uv, dtype=np.float64)).to(**like)
        image = _image_of(visual.material)
        if image is not None:
            arr = np.asarray(image.convert("RGBA" if image.mode in ("RGBA", "LA") else "RGB"))
            mesh.texture = torch.as_tensor(arr.astype(np.float64) / 255.0).permute(2, 0, 1)
            mesh.texture = mesh.texture.to(**like)
    return mesh
