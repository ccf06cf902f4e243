"""load_scene: one entry point for transforms.json, LLFF and COLMAP folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

import torchcam3d
from torchcam3d.io import (
    load_scene,
    read_colmap_model,
    read_llff,
    scene_kind,
    write_transforms_json,
)
from torchcam3d.refine.metrics import pose_errors

FERN = Path(torchcam3d.__file__).resolve().parent / "data" / "llff_fern"
FERN_COLMAP = Path(__file__).resolve().parents[1] / "data" / "colmap_fern"


@pytest.fixture(scope="module")
def colmap_scene(tmp_path_factory):
    """A COLMAP project folder: images/ and sparse/0/, as COLMAP's GUI writes it."""
    root = tmp_path_factory.mktemp("fern_colmap")
    shutil.copytree(FERN / "images_8", root / "images")
    shutil.copytree(FERN_COLMAP, root / "sparse" / "0")
    return root


def test_llff_scene():
    scene = load_scene(FERN, factor=16)
    assert scene.kind == "llff" and scene_kind(FERN) == "llff"
    assert len(scene) == 20 and len(scene.groups) == 1
    assert scene.images.shape == (20, 3, 189, 252) and scene.images.dtype == torch.float32
    assert scene.cameras.height == 189 and scene.bounds.shape == (20, 2)
    assert bool((scene.bounds[:, 0] < scene.bounds[:, 1]).all())
    ll = read_llff(FERN, factor=16)
    assert torch.equal(scene.cameras.cam_from_world, ll.cameras.cam_from_world)
    assert scene.points_world is None


def test_colmap_scene(colmap_scene):
    scene = load_scene(colmap_scene)
    assert scene.kind == "colmap" and scene.path == (colmap_scene / "sparse" / "0").resolve()
    assert len(scene) == 20 and scene.images.shape == (20, 3, 378, 504)
    assert [p.parent.name for p in scene.image_paths] == ["images"] * 20
    model = read_colmap_model(colmap_scene / "sparse" / "0")
    assert [p.name for p in scene.image_paths] == model.image_names[1]
    torch.testing.assert_close(scene.cameras.cam_from_world, model.cameras[1].cam_from_world)
    assert scene.cameras.distortion is not None  # SIMPLE_RADIAL's k
    assert scene.points_world.shape == (1867, 3) and scene.point_colors.dtype == torch.uint8
    near, far = scene.bounds.unbind(-1)
    assert bool((0 < near).all() and (near < far).all())


def test_colmap_and_llff_poses_of_fern_agree(colmap_scene):
    """COLMAP's reconstruction of the bundled photos and LLFF's poses are one scene up to a
    similarity: checks both readers' conventions on real data."""
    ours = load_scene(colmap_scene, images=False)
    llff = load_scene(FERN, factor=8, images=False)
    assert [p.name for p in ours.image_paths] == [p.name for p in llff.image_paths]
    errors = pose_errors(ours.cameras.cam_from_world, llff.cameras.cam_from_world)
    assert errors["rotation_deg"].max() < 1.0, errors["rotation_deg"]
    # near / far agree with LLFF's (same recipe, different reconstruction and scale)
    ratio = (ours.bounds / llff.bounds).median(dim=0).values
    assert 0.5 < float(ratio[1] / ratio[0]) < 2.0


def test_colmap_model_folder_itself_and_factor(colmap_scene, tmp_path):
    scene = load_scene(colmap_scene / "sparse" / "0", images=False)
    assert scene.kind == "colmap" and len(scene) == 20
    # images_2 beside sparse: cameras scaled down to them
    shutil.copytree(colmap_scene / "sparse", tmp_path / "sparse")
    (tmp_path / "images_2").mkdir()
    from PIL import Image

    for p in sorted((colmap_scene / "images").iterdir()):
        Image.open(p).resize((252, 189)).save(tmp_path / "images_2" / p.name)
    half = load_scene(tmp_path, factor=2)
    assert half.images.shape == (20, 3, 189, 252)
    assert half.cameras.K[0, 0, 0] == pytest.approx(scene.cameras.K[0, 0, 0].item() / 2)
    with pytest.raises(FileNotFoundError, match="images are missing"):
        load_scene(tmp_path)  # no images/ folder


def test_transforms_scene_and_groups(tmp_path):
    ll = read_llff(FERN, factor=16)
    write_transforms_json(tmp_path / "transforms.json", ll.cameras, ll.image_paths)
    scene = load_scene(tmp_path)
    assert scene.kind == "transforms" and scene.images.shape == (20, 3, 189, 252)
    torch.testing.assert_close(scene.cameras.cam_from_world, ll.cameras.cam_from_world)
    # two image sizes: two groups, and .cameras says so
    doc = json.loads((tmp_path / "transforms.json").read_text())
    big = read_llff(FERN, factor=8)
    for i in range(10, 20):
        doc["frames"][i]["file_path"] = str(big.image_paths[i])
        doc["frames"][i].update(w=504, h=378)
    for k in ("w", "h"):
        for f in doc["frames"][:10]:
            f[k] = doc[k]
        del doc[k]
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    mixed = load_scene(tmp_path)
    assert [len(g.indices) for g in mixed.groups] == [10, 10]
    assert mixed.groups[1].images.shape == (10, 3, 378, 504)
    with pytest.raises(ValueError, match="need 2 camera batches"):
        _ = mixed.cameras
    with pytest.raises(ValueError, match="factor= does not apply"):
        load_scene(tmp_path, factor=2)


def test_recognition_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no transforms.json, no poses_bounds.npy and no "
                                                "COLMAP model"):
        load_scene(tmp_path)
    with pytest.raises(FileNotFoundError, match="no file or folder"):
        load_scene(tmp_path / "missing")
    with pytest.raises(ValueError, match="kind must be"):
        load_scene(FERN, kind="nerf")


def test_images_of_another_size_than_their_cameras(tmp_path):
    from PIL import Image

    (tmp_path / "images").mkdir()
    for p in sorted((FERN / "images_8").iterdir()):
        Image.open(p).resize((252, 189)).save(tmp_path / "images" / p.name)
    shutil.copytree(FERN_COLMAP, tmp_path / "sparse" / "0")
    with pytest.raises(ValueError, match="image is 189x252 but its camera is 378x504"):
        load_scene(tmp_path)
