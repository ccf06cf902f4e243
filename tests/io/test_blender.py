"""NeRF / nerfstudio transforms.json: the real lego file, nerfstudio fields, round trips, errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, PinholeCamera, from_blender
from torchcam3d.io.blender import image_size, read_transforms_json, write_transforms_json

LEGO = Path(__file__).resolve().parents[1] / "data" / "cameras" / "lego"


def test_read_lego_transforms():
    scene = read_transforms_json(LEGO / "transforms_train.json")
    cams = scene.cameras
    assert isinstance(cams, PinholeCamera) and len(cams) == 100 == len(scene.image_paths)
    assert (cams.height, cams.width) == (100, 100)  # from r_0.png's header
    angle = json.loads((LEGO / "transforms_train.json").read_text())["camera_angle_x"]
    f = 50.0 / math.tan(angle / 2)
    torch.testing.assert_close(cams.fx, torch.full((100,), f, dtype=torch.float64))
    assert torch.all(cams.cx == 50.0) and torch.all(cams.cy == 50.0)
    assert scene.image_paths[0] == (LEGO / "train" / "r_0.png").resolve()
    assert scene.image_paths[99].name == "r_99.png"
    assert scene.meta["camera_angle_x"] == angle and "rotation" in scene.frames[0]


def test_lego_cameras_look_at_the_object():
    """Every NeRF-synthetic camera looks at the origin from about 4 units away."""
    cams = read_transforms_json(LEGO / "transforms_train.json").cameras
    pixels, depth = cams.project(torch.zeros(1, 3, dtype=torch.float64))
    assert torch.all((depth > 3.5) & (depth < 4.5))
    assert torch.all((pixels - 50.0).abs() < 2.0)
    torch.testing.assert_close(cams.centers.norm(dim=-1), depth[:, 0], rtol=1e-3, atol=0)


def test_matches_from_blender():
    doc = json.loads((LEGO / "transforms_train.json").read_text())
    T = torch.tensor([f["transform_matrix"] for f in doc["frames"]], dtype=torch.float64)
    ref = from_blender(T, camera_angle_x=doc["camera_angle_x"], height=100, width=100)
    cams = read_transforms_json(LEGO / "transforms_train.json").cameras
    assert torch.equal(cams.cam_from_world, ref.cam_from_world)
    torch.testing.assert_close(cams.K, ref.K, rtol=1e-15, atol=0)


def test_folder_and_split():
    scene = read_transforms_json(LEGO, split="train")
    assert len(scene.cameras) == 100


def test_explicit_size_scales_focal():
    scene = read_transforms_json(LEGO / "transforms_train.json", height=800, width=800,
                                 dtype=torch.float32)
    assert scene.cameras.dtype == torch.float32
    angle = scene.meta["camera_angle_x"]
    torch.testing.assert_close(scene.cameras.fx[0].item(), 400.0 / math.tan(angle / 2))


def test_png_header_size():
    assert image_size(LEGO / "train" / "r_0.png") == (100, 100)


def test_lego_round_trip(tmp_path):
    scene = read_transforms_json(LEGO / "transforms_train.json")
    out = tmp_path / "transforms.json"
    shutil.copytree(LEGO / "train", tmp_path / "train")
    paths = [tmp_path / "train" / p.name for p in scene.image_paths]
    write_transforms_json(out, scene.cameras, paths)
    doc = json.loads(out.read_text())
    assert doc["frames"][0]["file_path"] == "train/r_0.png"
    assert abs(doc["camera_angle_x"] - scene.meta["camera_angle_x"]) < 1e-15
    back = read_transforms_json(out)
    assert torch.equal(back.cameras.K, scene.cameras.K)
    torch.testing.assert_close(back.cameras.cam_from_world, scene.cameras.cam_from_world,
                               rtol=0, atol=1e-14)
    assert back.image_paths == [p.resolve() for p in paths]
    original = torch.tensor([f["transform_matrix"] for f in scene.frames], dtype=torch.float64)
    written = torch.tensor([f["transform_matrix"] for f in doc["frames"]], dtype=torch.float64)
    torch.testing.assert_close(written, original, rtol=0, atol=1e-14)


def _nerfstudio_doc():
    return {
        "camera_model": "OPENCV", "w": 64, "h": 48, "fl_x": 60.5, "fl_y": 61.25, "cx": 31.75,
        "cy": 24.5, "k1": -0.1, "k2": 0.02, "p1": 1e-3, "p2": -2e-3,
        "frames": [
            {"file_path": "images/frame_00001.jpg",
             "transform_matrix": [[1, 0, 0, 0.5], [0, 0, -1, -3], [0, 1, 0, 0.25], [0, 0, 0, 1]]},
            {"file_path": "images/frame_00002.jpg", "fl_x": 70.0, "fl_y": 70.0,
             "transform_matrix": [[0, 0, 1, 3], [1, 0, 0, 0], [0, 1, 0, 0.1], [0, 0, 0, 1]]},
        ],
    }


def test_nerfstudio_fields_and_per_frame_intrinsics(tmp_path):
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(_nerfstudio_doc()))
    cams = read_transforms_json(p).cameras
    assert (cams.height, cams.width) == (48, 64)
    assert cams.fx.tolist() == [60.5, 70.0] and cams.fy.tolist() == [61.25, 70.0]
    assert cams.cx.tolist() == [31.75, 31.75]  # nerfstudio cx is already corner-based
    torch.testing.assert_close(cams.distortion[0], torch.tensor([-0.1, 0.02, 1e-3, -2e-3, 0.0],
                                                                dtype=torch.float64))


def test_nerfstudio_round_trip_per_frame(tmp_path):
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(_nerfstudio_doc()))
    scene = read_transforms_json(p)
    out = tmp_path / "out" / "transforms.json"
    out.parent.mkdir()
    write_transforms_json(out, scene.cameras, scene.image_paths)
    doc = json.loads(out.read_text())
    assert "camera_angle_x" not in doc and "fl_x" in doc["frames"][0]
    # outside the json's folder: written absolute (a relative '..' path is warned about)
    assert doc["frames"][0]["file_path"] == (tmp_path / "images" / "frame_00001.jpg").as_posix()
    back = read_transforms_json(out)
    assert torch.equal(back.cameras.K, scene.cameras.K)
    assert torch.equal(back.cameras.distortion, scene.cameras.distortion)
    assert back.image_paths == scene.image_paths


def test_fisheye_model(tmp_path):
    doc = _nerfstudio_doc()
    doc.update(camera_model="OPENCV_FISHEYE", k3=0.003, k4=-0.001)
    del doc["p1"], doc["p2"]
    p = tmp_path / "transforms.json"
    p.write_text(json.dumps(doc))
    cams = read_transforms_json(p).cameras
    assert isinstance(cams, FisheyeCamera)
    assert cams.distortion[0].tolist() == [-0.1, 0.02, 0.003, -0.001]
    write_transforms_json(tmp_path / "w.json", cams, read_transforms_json(p).image_paths)
    back = read_transforms_json(tmp_path / "w.json").cameras
    assert isinstance(back, FisheyeCamera) and torch.equal(back.distortion, cams.distortion)


def _bad(tmp_path, doc_or_text):
    p = tmp_path / "transforms.json"
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else json.dumps(doc_or_text))
    return p


def test_invalid_json_names_line(tmp_path):
    with pytest.raises(ValueError, match=r"transforms\.json:3: invalid JSON"):
        read_transforms_json(_bad(tmp_path, '{\n "frames": [\n  {,}\n]}'))


def test_missing_frames(tmp_path):
    with pytest.raises(ValueError, match=r"transforms\.json: missing key 'frames'"):
        read_transforms_json(_bad(tmp_path, {"camera_angle_x": 0.5}))


def test_missing_transform_matrix(tmp_path):
    doc = _nerfstudio_doc()
    del doc["frames"][1]["transform_matrix"]
    with pytest.raises(ValueError, match=r"frames\[1\]: missing key 'transform_matrix'"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_numeric_matrix_entry(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][0]["transform_matrix"][1][2] = "x"
    with pytest.raises(ValueError, match=r"frames\[0\]\.transform_matrix\[1\]\[2\] must be a finite"):
        read_transforms_json(_bad(tmp_path, doc))


def test_wrong_matrix_shape(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][0]["transform_matrix"] = [[1, 0, 0], [0, 1, 0]]
    with pytest.raises(ValueError, match=r"frames\[0\]\.transform_matrix must be a 4 x 4"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_rigid_pose(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][1]["transform_matrix"][0][0] = 2.0
    with pytest.raises(ValueError, match=r"frames\[1\]\.transform_matrix: .*not a rigid"):
        read_transforms_json(_bad(tmp_path, doc))


def test_missing_focal(tmp_path):
    doc = _nerfstudio_doc()
    del doc["fl_x"]
    with pytest.raises(ValueError, match=r"frames\[0\]\.: missing key 'camera_angle_x'"):
        read_transforms_json(_bad(tmp_path, doc))


def test_non_numeric_focal(tmp_path):
    doc = _nerfstudio_doc()
    doc["fl_y"] = "sixty"
    with pytest.raises(ValueError, match=r"frames\[0\]\.fl_y must be a finite number"):
        read_transforms_json(_bad(tmp_path, doc))


def test_size_argument_contradicts_json(tmp_path):
    with pytest.raises(ValueError, match=r"height 48 differs from height=50"):
        read_transforms_json(_bad(tmp_path, _nerfstudio_doc()), height=50)


def test_unknown_camera_model(tmp_path):
    doc = _nerfstudio_doc()
    doc["camera_model"] = "EQUIRECTANGULAR"
    with pytest.raises(ValueError, match=r"frames\[0\]\.camera_model 'EQUIRECTANGULAR' is not "
                                         r"supported \(top-level key"):
        read_transforms_json(_bad(tmp_path, doc))


@pytest.mark.parametrize("model", ["OMNIDIRECTIONALSTEREO_L", "VR180_R", "ORTHOPHOTO", "FISHEYE624"])
def test_other_nerfstudio_models_refused_naming_the_frame(tmp_path, model):
    doc = _nerfstudio_doc()
    doc["frames"][1]["camera_model"] = model
    with pytest.raises(ValueError, match=rf"frames\[1\]\.camera_model '{model}' is not supported:"):
        read_transforms_json(_bad(tmp_path, doc))


def test_perspective_k4_rejected(tmp_path):
    doc = _nerfstudio_doc()
    doc["k4"] = 0.01
    with pytest.raises(ValueError, match=r"k4: nerfstudio's r\^8 term"):
        read_transforms_json(_bad(tmp_path, doc))


def test_no_size_anywhere(tmp_path):
    doc = _nerfstudio_doc()
    del doc["w"], doc["h"]
    with pytest.raises(ValueError, match=r"no 'w'/'h' keys"):
        read_transforms_json(_bad(tmp_path, doc))


def test_split_with_file_path_rejected():
    with pytest.raises(ValueError, match="needs a folder"):
        read_transforms_json(LEGO / "transforms_train.json", split="train")


# ----------------------------------------------------------------------------- nerfstudio variants


def _pose(tx: float) -> list[list[float]]:
    return [[1, 0, 0, tx], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]


@pytest.mark.parametrize("model", ["PINHOLE", "OPENCV", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"])
def test_perspective_camera_models(tmp_path, model):
    doc = {"camera_model": model, "w": 40, "h": 30, "fl_x": 50.0, "fl_y": 51.0, "cx": 20.5,
           "cy": 14.5, "frames": [{"file_path": "a.png", "transform_matrix": _pose(0)}]}
    cams = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert isinstance(cams, PinholeCamera) and cams.distortion is None
    assert cams.K[0].tolist() == [[50.0, 0, 20.5], [0, 51.0, 14.5], [0, 0, 1]]
    doc["k1"] = 0.05  # nerfstudio applies distortion for any perspective camera_model
    cams = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert cams.distortion[0].tolist() == [0.05, 0, 0, 0, 0]


def _mixed_size_doc():
    """Three frames, two image sizes, per-frame w/h/intrinsics (nerfstudio's multi-camera
    output from COLMAP), shared distortion."""
    frames = []
    for i, (w, h, f) in enumerate([(64, 48, 60.0), (128, 96, 120.0), (64, 48, 61.0)]):
        frames.append({"file_path": f"images/f{i}.jpg", "transform_matrix": _pose(0.5 * i),
                       "w": w, "h": h, "fl_x": f, "fl_y": f + 1, "cx": w / 2 + 0.25,
                       "cy": h / 2 - 0.25})
    return {"camera_model": "OPENCV", "k1": -0.05, "p2": 1e-3, "frames": frames}


def test_mixed_sizes_are_grouped(tmp_path):
    scene = read_transforms_json(_bad(tmp_path, _mixed_size_doc()))
    (i0, small), (i1, large) = scene.camera_groups
    assert i0 == [0, 2] and i1 == [1]
    assert (small.height, small.width, large.height, large.width) == (48, 64, 96, 128)
    assert small.fx.tolist() == [60.0, 61.0] and large.fx.tolist() == [120.0]
    assert large.cx.tolist() == [64.25] and small.cy.tolist() == [23.75, 23.75]
    torch.testing.assert_close(small.centers[:, 0], torch.tensor([0.0, 1.0], dtype=torch.float64))
    assert small.distortion[1].tolist() == [-0.05, 0, 0, 1e-3, 0]
    with pytest.raises(ValueError, match=r"2 camera batches .*2 PinholeCamera frames of 48x64; 1 "
                                         r"PinholeCamera frames of 96x128.*use \.camera_groups"):
        _ = scene.cameras


def test_mixed_sizes_round_trip_and_nerfstudio_key_rules(tmp_path):
    scene = read_transforms_json(_bad(tmp_path, _mixed_size_doc()))
    out = tmp_path / "out.json"
    write_transforms_json(out, scene.camera_groups, scene.image_paths)
    doc = json.loads(out.read_text())
    assert "w" not in doc and all("w" in f and "h" in f for f in doc["frames"])
    assert doc["k1"] == -0.05 and "k1" not in doc["frames"][0]  # shared distortion at the top
    ns = _nerfstudio_reads(doc)
    for idx, cams in scene.camera_groups:
        for r, i in enumerate(idx):
            assert ns[i]["h"] == cams.height and ns[i]["w"] == cams.width
            assert ns[i]["fl_x"] == cams.fx[r].item() and ns[i]["cx"] == cams.cx[r].item()
            assert ns[i]["dist"][:2] == [-0.05, 0.0] and ns[i]["dist"][5] == 1e-3
    back = read_transforms_json(out)
    for (ia, a), (ib, b) in zip(scene.camera_groups, back.camera_groups, strict=True):
        assert ia == ib and (a.height, a.width) == (b.height, b.width)
        assert torch.equal(a.K, b.K) and torch.equal(a.distortion, b.distortion)
        torch.testing.assert_close(a.cam_from_world, b.cam_from_world, rtol=0, atol=1e-14)


def _nerfstudio_reads(doc: dict) -> list[dict]:
    """The per-frame intrinsics nerfstudio's dataparser takes from a transforms.json: a key at
    the top level is used for every frame, otherwise every frame must have it; distortion comes
    from the top level as soon as one of its keys is there."""
    out = []
    dist_keys = ("k1", "k2", "k3", "k4", "p1", "p2")
    dist_top = any(k in doc for k in ("k1", "k2", "k3", "p1", "p2"))
    for frame in doc["frames"]:
        e = {}
        for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
            src = doc if key in doc else frame
            assert key in src, f"nerfstudio asserts: {key} not specified in frame"
            e[key] = src[key]
        src = doc if dist_top else frame
        e["dist"] = [float(src.get(k, 0.0)) for k in dist_keys]
        out.append(e)
    return out


def test_per_frame_distortion_round_trip_follows_nerfstudio_rules(tmp_path):
    """Distortion differing per frame goes into every frame (none at the top level, where
    nerfstudio would take it for all frames); cx per frame brings w/h into the frames."""
    K = torch.tensor([[60.0, 0, 32.5], [0, 61, 24.25], [0, 0, 1]], dtype=torch.float64)
    K = K.expand(3, 3, 3).clone()
    K[1, 0, 2] = 30.0
    dist = torch.tensor([[-0.1, 0.02, 1e-3, -2e-3, 0.003], [0.05, 0, 0, 0, 0], [0, 0, 0, 0, 0]],
                        dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64).expand(3, 4, 4).clone()
    T[:, 2, 3] = torch.tensor([4.0, 5.0, 6.0], dtype=torch.float64)
    cams = PinholeCamera(K=K, cam_from_world=T, height=48, width=64, distortion=dist)
    out = tmp_path / "transforms.json"
    write_transforms_json(out, cams, [tmp_path / f"{i}.png" for i in range(3)])
    doc = json.loads(out.read_text())
    assert not any(k in doc for k in ("k1", "k2", "k3", "p1", "p2"))
    assert all(f["w"] == 64 and f["h"] == 48 for f in doc["frames"])  # for instant-ngp's cx / w
    ns = _nerfstudio_reads(doc)
    for i in range(3):
        k1, k2, p1, p2, k3 = dist[i].tolist()
        assert ns[i]["dist"] == [k1, k2, k3, 0.0, p1, p2]
        assert ns[i]["cx"] == K[i, 0, 2].item()
    back = read_transforms_json(out).cameras
    assert torch.equal(back.distortion, dist) and torch.equal(back.K, K)


def test_distortion_params_list(tmp_path):
    doc = _nerfstudio_doc()
    for k in ("k1", "k2", "p1", "p2"):
        del doc[k]
    doc["distortion_params"] = [-0.1, 0.02, 0.003, 0.0, 1e-3, -2e-3]
    cams = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert cams.distortion[0].tolist() == [-0.1, 0.02, 1e-3, -2e-3, 0.003]
    doc["k1"] = 0.5
    with pytest.raises(ValueError, match=r"k1 = 0\.5 contradicts distortion_params\[0\]"):
        read_transforms_json(_bad(tmp_path, doc))


def test_mixed_camera_models_grouped_but_not_written(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][1].update(camera_model="OPENCV_FISHEYE", k1=0.1, k2=0.0, p1=0.0, p2=0.0)
    scene = read_transforms_json(_bad(tmp_path, doc))
    assert [type(c).__name__ for _, c in scene.camera_groups] == ["PinholeCamera", "FisheyeCamera"]
    assert scene.camera_groups[1][1].distortion[0].tolist() == [0.1, 0, 0, 0]
    with pytest.raises(ValueError, match="one camera_model per transforms.json"):
        write_transforms_json(tmp_path / "w.json", scene.camera_groups, scene.image_paths)


def _colmap_doc(generator):
    """A transforms.json as nerfstudio's colmap_to_json writes it from COLMAP poses:
    c2w = inverse(w2c), OpenCV -> OpenGL columns, then world rows (x, z, -y) recorded as
    applied_transform."""
    from torchcam3d.lie import se3_from_rt, so3_exp

    w2c = se3_from_rt(so3_exp(torch.randn(4, 3, generator=generator, dtype=torch.float64)),
                      torch.randn(4, 3, generator=generator, dtype=torch.float64))
    frames = []
    for i in range(4):
        c2w = torch.linalg.inv(w2c[i])
        c2w[0:3, 1:3] *= -1
        c2w = c2w[[0, 2, 1, 3], :]
        c2w[2, :] *= -1
        frames.append({"file_path": f"images/frame_{i:05d}.png", "transform_matrix": c2w.tolist(),
                       "mask_path": f"masks/frame_{i:05d}.png",
                       "depth_file_path": f"depths/frame_{i:05d}.png"})
    applied = torch.eye(4, dtype=torch.float64)[:3][[0, 2, 1], :]
    applied[2, :] *= -1
    doc = {"camera_model": "OPENCV", "w": 64, "h": 48, "fl_x": 60.0, "fl_y": 60.0, "cx": 32.0,
           "cy": 24.0, "frames": frames, "applied_transform": applied.tolist(),
           "ply_file_path": "sparse_pc.ply"}
    return doc, w2c


def test_applied_transform_undo_gives_colmap_poses(tmp_path, generator):
    doc, w2c = _colmap_doc(generator)
    p = _bad(tmp_path, doc)
    kept = read_transforms_json(p)
    assert kept.meta["applied_transform"] == doc["applied_transform"]
    assert kept.meta["ply_file_path"] == "sparse_pc.ply" and not kept.applied_transform_undone
    assert kept.applied_transform.shape == (4, 4)
    assert (kept.cameras.cam_from_world - w2c).abs().max() > 0.1  # still nerfstudio's world
    undone = read_transforms_json(p, undo_applied_transform=True)
    assert undone.applied_transform_undone
    torch.testing.assert_close(undone.cameras.cam_from_world, w2c, rtol=0, atol=1e-13)
    # the stored world is applied_transform @ COLMAP's: its cameras are w2c @ inverse(A)
    A = kept.applied_transform
    torch.testing.assert_close(kept.cameras.cam_from_world, w2c @ torch.linalg.inv(A),
                               rtol=0, atol=1e-13)
    assert kept.mask_paths == [(tmp_path / f"masks/frame_{i:05d}.png").resolve() for i in range(4)]
    assert kept.depth_paths[3] == (tmp_path / "depths/frame_00003.png").resolve()
    assert kept.frames[0]["mask_path"] == "masks/frame_00000.png"


def test_applied_transform_written_and_undone(tmp_path, generator):
    doc, w2c = _colmap_doc(generator)
    scene = read_transforms_json(_bad(tmp_path, doc), undo_applied_transform=True)
    out = tmp_path / "w.json"
    write_transforms_json(out, scene.cameras, scene.image_paths,
                          applied_transform=doc["applied_transform"],
                          frame_extra=[{"mask_path": f["mask_path"]} for f in scene.frames])
    written = json.loads(out.read_text())
    assert written["applied_transform"] == doc["applied_transform"]
    torch.testing.assert_close(torch.tensor([f["transform_matrix"] for f in written["frames"]]),
                               torch.tensor([f["transform_matrix"] for f in doc["frames"]]),
                               rtol=0, atol=1e-13)
    back = read_transforms_json(out, undo_applied_transform=True)
    torch.testing.assert_close(back.cameras.cam_from_world, w2c, rtol=0, atol=1e-13)
    assert back.mask_paths == scene.mask_paths


def test_applied_transform_errors(tmp_path, generator):
    doc, _ = _colmap_doc(generator)
    doc["applied_transform"][0][0] = 2.0
    p = _bad(tmp_path, doc)
    read_transforms_json(p)  # kept as it is without undo
    with pytest.raises(ValueError, match=r"applied_transform must be a rigid transform"):
        read_transforms_json(p, undo_applied_transform=True)
    doc["applied_transform"] = [[1, 0, 0]]
    with pytest.raises(ValueError, match=r"transforms\.json: applied_transform must be a 4 x 4"):
        read_transforms_json(_bad(tmp_path, doc))
    plain = read_transforms_json(_bad(tmp_path, _nerfstudio_doc()), undo_applied_transform=True)
    assert plain.applied_transform is None and not plain.applied_transform_undone


def test_mask_path_on_some_frames_only(tmp_path):
    doc = _nerfstudio_doc()
    doc["frames"][0]["mask_path"] = "masks/a.png"
    with pytest.raises(ValueError, match=r"frames\[1\] has no 'mask_path' but frames\[0\] has"):
        read_transforms_json(_bad(tmp_path, doc))


# ----------------------------------------------------------------------------- instant-ngp


def _ngp_doc(**lens):
    """instant-ngp's colmap2nerf.py layout (w, h as floats, fovs, aabb_scale)."""
    doc = {"camera_angle_x": 1.2, "camera_angle_y": 0.95, "fl_x": 60.0, "fl_y": 62.0,
           "cx": 32.0, "cy": 24.0, "w": 64.0, "h": 48.0, "aabb_scale": 16, "scale": 0.33,
           "offset": [0.5, 0.5, 0.5],
           "frames": [{"file_path": "./images/0001.jpg", "sharpness": 30.0,
                       "transform_matrix": _pose(0)}]}
    doc.update(lens)
    return doc


def test_instant_ngp_fisheye(tmp_path):
    k = [0.05, -0.01, 0.002, -0.0005]
    p = _bad(tmp_path, _ngp_doc(is_fisheye=True, k1=k[0], k2=k[1], k3=k[2], k4=k[3]))
    scene = read_transforms_json(p)
    cams = scene.cameras
    assert isinstance(cams, FisheyeCamera) and cams.distortion[0].tolist() == k
    assert (cams.height, cams.width) == (48, 64)
    assert scene.meta["aabb_scale"] == 16 and scene.meta["scale"] == 0.33
    assert scene.meta["offset"] == [0.5, 0.5, 0.5]
    # instant-ngp's opencv_fisheye_lens_distortion_delta, by hand, at 40 degrees off-axis
    x, y = math.tan(math.radians(40)) * 0.6, math.tan(math.radians(40)) * 0.8
    r = math.hypot(x, y)
    th = math.atan(r)
    thd = th * (1 + k[0] * th**2 + k[1] * th**4 + k[2] * th**6 + k[3] * th**8)
    u, v = 60.0 * x * thd / r + 32.0, 62.0 * y * thd / r + 24.0
    cam_point = torch.tensor([[x, y, 1.0]], dtype=torch.float64)
    pixels = cams.project_cam(cam_point)
    torch.testing.assert_close(pixels[0, 0], torch.tensor([u, v], dtype=torch.float64),
                               rtol=0, atol=1e-12)


def test_instant_ngp_perspective_and_fovs(tmp_path):
    doc = _ngp_doc(is_fisheye=False, k1=-0.1, k2=0.01, p1=1e-3, p2=-1e-3, k3=0, k4=0)
    del doc["fl_x"], doc["fl_y"]
    cams = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert isinstance(cams, PinholeCamera)
    assert cams.distortion[0].tolist() == [-0.1, 0.01, 1e-3, -1e-3, 0.0]
    torch.testing.assert_close(cams.fx[0].item(), 32.0 / math.tan(0.6))
    torch.testing.assert_close(cams.fy[0].item(), 24.0 / math.tan(0.475))


@pytest.mark.parametrize("lens, message", [
    (dict(is_fisheye=True, k1=0.1, k2=0.0, k3=0.01, k4=0.0, p1=0.0, p2=0.0),
     r"frames\[0\]\.k3: with the p1 key present \(even 0\) instant-ngp overwrites k3"),
    (dict(is_fisheye=True, k1=0.1, p1=0.01),
     r"frames\[0\]\.p1: instant-ngp reads p1 into the k3 slot"),
    (dict(is_fisheye=True, k1=0.0),
     r"is_fisheye: instant-ngp treats a fisheye lens with k1\.\.k4 all zero as a perspective"),
    (dict(is_fisheye=False, k1=0.1, k3=0.01),
     r"frames\[0\]\.k3: instant-ngp's perspective lens has k1, k2, p1, p2 only"),
    (dict(is_fisheye="yes"), r"is_fisheye must be true or false"),
    (dict(is_fisheye=True, camera_model="OPENCV", k1=0.1), r"is_fisheye true contradicts camera_model 'OPENCV'"),
])
def test_instant_ngp_lens_readings_that_differ_are_refused(tmp_path, lens, message):
    with pytest.raises(ValueError, match=message):
        read_transforms_json(_bad(tmp_path, _ngp_doc(**lens)))


def test_nerfstudio_fisheye_ignores_is_fisheye_agreement(tmp_path):
    """camera_model present: nerfstudio's by-name reading (k3, k4 beside p1 = p2 = 0 kept)."""
    doc = _ngp_doc(camera_model="OPENCV_FISHEYE", is_fisheye=True, k1=0.1, k2=0.0, k3=0.01,
                   k4=0.002, p1=0.0, p2=0.0)
    cams = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert cams.distortion[0].tolist() == [0.1, 0.0, 0.01, 0.002]


def test_fisheye_written_for_instant_ngp_too(tmp_path):
    """The writer's fisheye file has is_fisheye and no p1/p2 keys, so instant-ngp's slot reading
    (camera_model dropped) gives the same k1..k4."""
    K = torch.tensor([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]], dtype=torch.float64)
    dist = torch.tensor([0.05, -0.01, 0.002, -0.0005], dtype=torch.float64)
    cams = FisheyeCamera(K=K, height=48, width=64, distortion=dist)
    out = tmp_path / "transforms.json"
    write_transforms_json(out, cams, [tmp_path / "a.png"])
    doc = json.loads(out.read_text())
    assert doc["is_fisheye"] is True and "p1" not in doc and "p2" not in doc
    del doc["camera_model"]
    back = read_transforms_json(_bad(tmp_path, doc)).cameras
    assert isinstance(back, FisheyeCamera) and torch.equal(back.distortion[0], dist)


def test_hostile_transforms_files(tmp_path):
    import warnings

    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="nested too deeply"):
        read_transforms_json(deep)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b'{"frames": "\xff"}')
    with pytest.raises(ValueError, match="not UTF-8"):
        read_transforms_json(binary)
    eye = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]
    leaving = tmp_path / "scene" / "transforms.json"
    leaving.parent.mkdir()
    leaving.write_text(json.dumps({"camera_angle_x": 1.0, "w": 8, "h": 8, "frames": [
        {"file_path": "../../etc/passwd.png", "transform_matrix": eye}]}))
    with pytest.warns(UserWarning, match=r"lie outside the file's folder"):
        read_transforms_json(leaving)
    inside = tmp_path / "scene" / "ok.json"
    inside.write_text(json.dumps({"camera_angle_x": 1.0, "w": 8, "h": 8, "frames": [
        {"file_path": "images/a.png", "transform_matrix": eye}]}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_transforms_json(inside)
