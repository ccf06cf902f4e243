"""torchcam3d.io.mesh.load_mesh: PLY (bundled bunny), OBJ with UVs + texture, GLB, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import torchcam3d
from torchcam3d.io.mesh import load_mesh

BUNNY = Path(torchcam3d.__file__).parent / "data" / "bunny.ply"


def _textured_quad(tmp_path):
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    img = np.zeros((4, 4, 3), dtype=np.uint8)
    img[:2, :, 0] = 255  # top half red, bottom half blue
    img[2:, :, 2] = 255
    material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(img))
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return trimesh.Trimesh(verts, faces, visual=visual, process=False)


def test_bunny_ply():
    mesh = load_mesh(BUNNY, dtype=torch.float64)
    assert mesh.verts.shape == (35947, 3) and mesh.verts.dtype == torch.float64  # as stored, unreferenced kept
    assert mesh.faces.shape == (69451, 3) and mesh.faces.dtype == torch.int64
    assert int(mesh.faces.max()) < 35947
    ref = trimesh.load(BUNNY, process=False)
    assert np.allclose(mesh.verts.numpy(), ref.vertices)
    assert mesh.uv is None and mesh.texture is None


def test_ply_with_vertex_colors(tmp_path):
    colors = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255]], dtype=np.uint8)
    m = trimesh.Trimesh([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], vertex_colors=colors, process=False)
    path = tmp_path / "tri.ply"
    m.export(path)
    mesh = load_mesh(path)
    assert torch.allclose(mesh.vertex_colors, torch.eye(3))


def test_obj_with_uv_and_texture(tmp_path):
    path = tmp_path / "quad.obj"
    _textured_quad(tmp_path).export(path)
    mesh = load_mesh(path)
    assert mesh.faces.shape[1] == 3 and mesh.uv.shape == (mesh.verts.shape[0], 2)
    assert mesh.texture.shape == (3, 4, 4)
    assert torch.allclose(mesh.texture[:, 0, 0], torch.tensor([1.0, 0, 0]))
    # vertex at uv (0, 1) is the image's top-left corner: red
    top = int(torch.nonzero((mesh.uv - torch.tensor([0.0, 1.0])).abs().sum(-1) < 1e-6)[0])
    assert torch.allclose(mesh.verts[top], torch.tensor([0.0, 1.0, 0.0]))
    faces_uv, uv, image = mesh.render_texture()
    assert image.shape[0] == 3 and uv is mesh.uv


def test_glb_generated_with_trimesh(tmp_path):
    path = tmp_path / "quad.glb"
    _textured_quad(tmp_path).export(path)
    mesh = load_mesh(path, dtype=torch.float64)
    assert mesh.verts.shape == (4, 3) and mesh.faces.shape == (2, 3)
    assert mesh.uv is not None and mesh.texture is not None and mesh.texture.shape[1:] == (4, 4)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_mesh(tmp_path / "nope.obj")


def test_unsupported_format(tmp_path):
    path = tmp_path / "mesh.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(ValueError, match="unsupported mesh format"):
        load_mesh(path)


def test_file_without_triangles(tmp_path):
    path = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((5, 3))).export(path)
    with pytest.raises(ValueError, match="no triangles"):
        load_mesh(path)


@pytest.mark.parametrize("text, match", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 5\n", "refers to a vertex"),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "vertex 1 is not finite"),
])
def test_bad_meshes_are_value_errors_naming_the_file(tmp_path, text, match):
    from torchcam3d.io import load_mesh

    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"bad\.obj: .*{match}"):
        load_mesh(path)
