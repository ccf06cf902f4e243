"""OpenCV FileStorage XML / JSON, key spellings, stereo files and long distortion vectors.

Every format check is made against cv2.FileStorage: files cv2 writes must parse to what cv2
itself reads back, and files we write must read in cv2 as the values we wrote.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, PinholeCamera
from torchcam3d.io import opencv_yaml
from torchcam3d.io.opencv_yaml import (
    CALIBRATION_KEYS,
    read_opencv_calibration,
    read_opencv_stereo_calibration,
    read_opencv_storage,
    read_opencv_yaml,
    write_opencv_calibration,
    write_opencv_storage,
)

cv2 = pytest.importorskip("cv2")

CALIB = Path(__file__).resolve().parents[1] / "data" / "cameras" / "calibration" / "left_intrinsics.yml"
FORMATS = ("xml", "yml", "json")


def _cv2_tree(node):
    """What cv2 reads: dicts, lists, int / float / str, numpy arrays for matrices, None."""
    if node.isMap():
        keys = node.keys()
        if {"dt", "data"} <= set(keys) and ({"rows", "cols"} <= set(keys) or "sizes" in keys):
            m = node.mat()
            if m is None:  # cv2 gives None for an empty matrix
                assert node.getNode("dt").string() == "d"
                return np.zeros((int(node.getNode("rows").real()),
                                 int(node.getNode("cols").real())))
            return m
        return {k: _cv2_tree(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_cv2_tree(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return node.real()
    if node.isString():
        return node.string()
    assert node.isNone()
    return None


def _cv2_read(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return _cv2_tree(fs.root())
    finally:
        fs.release()


def _same(ours, ref, where=""):
    """Exact agreement (NaN == NaN, same dtype, same types: 1 is not 1.0)."""
    if isinstance(ref, np.ndarray):
        assert isinstance(ours, (torch.Tensor, np.ndarray)), where
        got = ours.numpy() if isinstance(ours, torch.Tensor) else ours
        assert got.dtype == ref.dtype, where
        if got.shape != ref.shape:  # cv2 reads a 1-D nd-matrix as a column
            assert got.ndim == 1 and ref.shape == (len(got), 1), where
            ref = ref[:, 0]
        np.testing.assert_array_equal(got, ref, err_msg=where)
    elif isinstance(ref, dict):
        assert isinstance(ours, dict) and list(ours) == list(ref), where
        for k in ref:
            _same(ours[k], ref[k], f"{where}.{k}")
    elif isinstance(ref, list):
        assert isinstance(ours, list) and len(ours) == len(ref), where
        for i, (a, b) in enumerate(zip(ours, ref, strict=True)):
            _same(a, b, f"{where}[{i}]")
    elif isinstance(ref, float) and math.isnan(ref):
        assert isinstance(ours, float) and math.isnan(ours), where
    else:
        assert type(ours) is type(ref) and ours == ref, (where, ours, ref)


def _write_cv2_rich(path):
    rng = np.random.default_rng(1)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_Time", "Mon Jan  1 10:00:00 2024")
    fs.write("nr_of_frames", 13)
    fs.write("square_Size", 0.025)
    fs.write("big", 1e20)
    fs.write("tiny", 5e-324)
    fs.write("neg", -3.5)
    fs.write("nan", float("nan"))
    fs.write("inf", float("-inf"))
    fs.write("word", "plain")
    fs.write("digits", "123")
    fs.write("quotes", "it's \"x\" <&> a\\b\nnext\ttab")
    fs.write("camera_matrix", np.array([[535.9157339616, 0, 342.28], [0, 535.9, 235.57],
                                        [0, 0, 1]]))
    fs.write("random", rng.normal(size=(4, 6)))
    fs.write("f32", rng.normal(size=(2, 3)).astype(np.float32))
    fs.write("u8", np.arange(5, dtype=np.uint8))
    fs.write("i32", np.array([[-5, 2**30]], dtype=np.int32))
    fs.write("s16", np.array([[-300, 7]], dtype=np.int16))
    fs.write("c3", rng.normal(size=(2, 2, 3)).astype(np.float32))
    fs.write("one", np.array([[2.5]]))
    fs.write("empty", np.zeros((0, 0)))
    fs.startWriteStruct("nest", cv2.FileNode_MAP)
    fs.write("a", 1)
    fs.write("s", "x y")
    fs.startWriteStruct("seq", cv2.FileNode_SEQ)
    for v in (1, 2.5, "x y", "w"):
        fs.write("", v)
    fs.startWriteStruct("", cv2.FileNode_MAP)
    fs.write("k", 3)
    fs.write("m", np.eye(2))
    fs.endWriteStruct()
    fs.startWriteStruct("", cv2.FileNode_SEQ)
    fs.write("", 4)
    fs.write("", 5)
    fs.endWriteStruct()
    fs.endWriteStruct()
    fs.endWriteStruct()
    fs.startWriteStruct("flow", cv2.FileNode_SEQ | cv2.FileNode_FLOW)
    for v in (1, 2, 3):
        fs.write("", v)
    fs.endWriteStruct()
    fs.release()


@pytest.mark.parametrize("ext", FORMATS)
def test_cv2_written_file_parses_as_cv2_reads_it(tmp_path, ext):
    p = tmp_path / f"rich.{ext}"
    _write_cv2_rich(p)
    _same(read_opencv_storage(p), _cv2_read(p))


def test_same_structure_in_every_format(tmp_path):
    results = []
    for ext in FORMATS:
        p = tmp_path / f"rich.{ext}"
        _write_cv2_rich(p)
        results.append(read_opencv_storage(p))
    ref = _to_numpy(results[1])  # YAML
    for got in results:
        _same(got, ref)
    assert ref["nest"]["seq"][4]["m"].dtype == np.float64


def _to_numpy(tree):
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_to_numpy(v) for v in tree]
    return tree


def test_xml_ambiguities_match_cv2(tmp_path):
    """XML has no empty sequence / mapping (None) nor a one-item sequence (its item)."""
    for ext in ("xml", "yml"):
        fs = cv2.FileStorage(str(tmp_path / f"a.{ext}"), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("emptyseq", cv2.FileNode_SEQ)
        fs.endWriteStruct()
        fs.startWriteStruct("emptymap", cv2.FileNode_MAP)
        fs.endWriteStruct()
        fs.startWriteStruct("single", cv2.FileNode_SEQ)
        fs.write("", 7)
        fs.endWriteStruct()
        fs.release()
    xml, yml = read_opencv_storage(tmp_path / "a.xml"), read_opencv_storage(tmp_path / "a.yml")
    _same(xml, _cv2_read(tmp_path / "a.xml"))
    _same(yml, _cv2_read(tmp_path / "a.yml"))
    assert xml == {"emptyseq": None, "emptymap": None, "single": 7}
    assert yml == {"emptyseq": [], "emptymap": {}, "single": [7]}


SCALARS = ["yes", "no", "null", "~", "0x1F", "-0x10", "010", "00", "+5", "-0", "-.5", "5.",
           ".5", "1.e5", "1E+5", "1e+20", "0.025000000000000001", "5e-324", "inf", ".inf",
           "-.Inf", ".NaN", ".NAN", "true", "false", "True", "abc_d", '"a b"', '"123"', '""',
           "a\\b"]


@pytest.mark.parametrize("token", SCALARS)
def test_scalar_tokens_agree_with_cv2(tmp_path, token):
    texts = {"yml": f"%YAML:1.0\n---\nk: {token}\n",
             "xml": f'<?xml version="1.0"?>\n<opencv_storage>\n<k>{token}</k>\n</opencv_storage>\n'}
    for ext, text in texts.items():
        p = tmp_path / f"s.{ext}"
        p.write_text(text)
        ref = _cv2_read(p)
        _same(read_opencv_storage(p), ref, f"{ext} {token}")


def _sample():
    return {
        "camera_matrix": torch.tensor([[535.9157339616, 0, 342.28], [0, 535.9, 235.57], [0, 0, 1]],
                                      dtype=torch.float64),
        "dist": torch.tensor([-0.266, -0.0385, 1.78e-3, -2.8e-4, 0.238], dtype=torch.float64),
        "errors": torch.tensor([[0.1, 1.0 / 3.0]], dtype=torch.float32),
        "mask": torch.tensor([[0, 255, 7]], dtype=torch.uint8),
        "ids": torch.tensor([[-5, 2**30]], dtype=torch.int32),
        "special": torch.tensor([[float("nan"), float("inf"), -float("inf"), 1e20]],
                                dtype=torch.float64),
        "one": torch.tensor([[2.5]], dtype=torch.float64),
        "nframes": 13,
        "flag": True,
        "square_size": 0.025,
        "tiny": 1e-300,
        "name": "left camera: 'A' #1 <&> \"q\"\nline two",
        "number_string": "42",
        "word": "plain",
        "stereo": {"baseline": 0.12, "R": torch.eye(3, dtype=torch.float64),
                   "inner": {"n": -1}},
    }


def _expected(data):
    out = {}
    for k, v in data.items():
        if isinstance(v, torch.Tensor):
            out[k] = (v if v.ndim == 2 else v[:, None]).numpy()
        elif isinstance(v, dict):
            out[k] = _expected(v)
        elif isinstance(v, bool):
            out[k] = int(v)
        else:
            out[k] = v
    return out


@pytest.mark.parametrize("ext", FORMATS)
def test_our_files_read_in_cv2_and_back_exactly(tmp_path, ext):
    p = tmp_path / f"out.{ext}"
    write_opencv_storage(p, _sample())
    _same(_cv2_read(p), _expected(_sample()))
    _same(_to_numpy(read_opencv_storage(p)), _expected(_sample()))


def test_suffix_picks_the_format(tmp_path):
    for name, start in (("a.xml", "<?xml"), ("a.json", "{"), ("a.yml", "%YAML:1.0"),
                        ("a.yaml", "%YAML:1.0"), ("a.txt", "%YAML:1.0")):
        write_opencv_storage(tmp_path / name, {"a": 1})
        assert (tmp_path / name).read_text().startswith(start), name
    write_opencv_storage(tmp_path / "forced.yml", {"a": 1}, format="xml")
    assert read_opencv_storage(tmp_path / "forced.yml") == {"a": 1}
    with pytest.raises(ValueError, match="read it with read_opencv_storage"):
        read_opencv_yaml(tmp_path / "forced.yml")


# ----------------------------------------------------------------------------- calibration


def _write_tutorial_xml(path, data, fisheye=False):
    """The keys of OpenCV's camera_calibration tutorial (out_camera_data.xml)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_Time", "Mon Jan  1 10:00:00 2024")
    fs.write("nr_of_frames", 13)
    fs.write("image_Width", 640)
    fs.write("image_Height", 480)
    fs.write("board_Width", 9)
    fs.write("board_Height", 6)
    fs.write("square_Size", 25.0)
    fs.write("fix_aspect_ratio", 1.0)
    fs.write("flags", 0)
    fs.write("fisheye_model", int(fisheye))
    fs.write("camera_matrix", data["camera_matrix"].numpy())
    fs.write("distortion_coefficients", data["distortion_coefficients"].numpy())
    fs.write("avg_reprojection_error", data["avg_reprojection_error"])
    fs.write("per_view_reprojection_errors", data["per_view_reprojection_errors"].numpy())
    fs.write("extrinsic_parameters", data["extrinsic_parameters"].numpy())
    fs.write("image_points", np.zeros((13, 54, 2), np.float32))
    fs.release()


def _board():
    board = torch.zeros(54, 3, dtype=torch.float64)
    jj, ii = torch.meshgrid(torch.arange(9.0), torch.arange(6.0), indexing="xy")
    board[:, 0], board[:, 1] = jj.flatten() * 0.025, ii.flatten() * 0.025
    return board


def test_tutorial_xml_calibration(tmp_path):
    data = read_opencv_yaml(CALIB)
    p = tmp_path / "out_camera_data.xml"
    _write_tutorial_xml(p, data)
    assert read_opencv_storage(p)["image_points"].shape == (13, 54, 2)
    cam = read_opencv_calibration(p)
    ref = read_opencv_calibration(CALIB)
    assert isinstance(cam, PinholeCamera) and len(cam) == 13
    assert (cam.height, cam.width) == (480, 640)
    assert torch.equal(cam.K, ref.K) and torch.equal(cam.distortion, ref.distortion)
    assert torch.equal(cam.cam_from_world, ref.cam_from_world)
    pixels, _ = cam.project(_board())
    ext = data["extrinsic_parameters"].numpy()
    for i in (0, 12):
        pts, _ = cv2.projectPoints(_board().numpy(), ext[i, :3], ext[i, 3:],
                                   data["camera_matrix"].numpy(),
                                   data["distortion_coefficients"].numpy())
        np.testing.assert_allclose(pixels[i].numpy() - 0.5, pts[:, 0], rtol=0, atol=1e-9)


def test_fisheye_model_key(tmp_path):
    data = read_opencv_yaml(CALIB)
    data["distortion_coefficients"] = torch.tensor([[0.1], [-0.02], [0.003], [-0.0004]],
                                                   dtype=torch.float64)
    p = tmp_path / "fish.xml"
    _write_tutorial_xml(p, data, fisheye=True)
    cam = read_opencv_calibration(p)
    assert isinstance(cam, FisheyeCamera)
    back = tmp_path / "back.xml"
    write_opencv_calibration(back, cam)
    again = read_opencv_calibration(back)
    assert isinstance(again, FisheyeCamera) and torch.equal(again.distortion, cam.distortion)
    assert isinstance(read_opencv_calibration(p, fisheye=False), PinholeCamera)


K_CV = np.array([[500.0, 0, 319.5], [0, 510.0, 239.5], [0, 0, 1]])
DIST = np.array([[-0.2, 0.05, 1e-3, -2e-3, 0.01]])


def _calib_file(path, keys, *, size=(640, 480)):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write(keys[0], K_CV)
    fs.write(keys[1], DIST)
    if keys[2] in CALIBRATION_KEYS["size"]:
        fs.startWriteStruct(keys[2], cv2.FileNode_SEQ | cv2.FileNode_FLOW)
        fs.write("", size[0])
        fs.write("", size[1])
        fs.endWriteStruct()
    else:
        fs.write(keys[2], size[0])
        fs.write(keys[3], size[1])
    fs.release()


SPELLINGS = (
    [(k, "distortion_coefficients", "image_width", "image_height")
     for k in CALIBRATION_KEYS["camera_matrix"]]
    + [("camera_matrix", d, "image_width", "image_height") for d in CALIBRATION_KEYS["distortion"]]
    + [("K", "D", w, h) for w, h in zip(CALIBRATION_KEYS["width"], CALIBRATION_KEYS["height"],
                                        strict=True)]
    + [("cameraMatrix", "dist_coeffs", s, None) for s in CALIBRATION_KEYS["size"]]
)


@pytest.mark.parametrize("ext", ["yml", "xml"])
@pytest.mark.parametrize("keys", SPELLINGS, ids=lambda k: "-".join(filter(None, k)))
def test_key_spellings(tmp_path, keys, ext):
    p = tmp_path / f"c.{ext}"
    _calib_file(p, keys)
    cam = read_opencv_calibration(p)
    assert (cam.height, cam.width) == (480, 640)
    assert cam.cx.item() == 320.0 and cam.fy.item() == 510.0
    assert cam.distortion[0].tolist() == DIST[0].tolist()


def test_two_spellings_refused(tmp_path):
    p = tmp_path / "c.yml"
    write_opencv_storage(p, {"K": torch.eye(3, dtype=torch.float64),
                             "camera_matrix": torch.eye(3, dtype=torch.float64),
                             "image_width": 4, "image_height": 3})
    with pytest.raises(ValueError, match=r"c\.yml: both 'camera_matrix' and 'K' are present"):
        read_opencv_calibration(p)
    assert read_opencv_calibration(p, K_key="K").K.shape == (1, 3, 3)


def test_missing_key_lists_the_spellings(tmp_path):
    p = tmp_path / "c.xml"
    write_opencv_storage(p, {"image_width": 4, "image_height": 3})
    with pytest.raises(ValueError, match=r"c\.xml: missing key 'camera_matrix' \(nor "
                                         r"'cameraMatrix', 'K', 'M'\)"):
        read_opencv_calibration(p)
    write_opencv_storage(p, {"M1": torch.eye(3, dtype=torch.float64)})
    with pytest.raises(ValueError, match="use read_opencv_stereo_calibration"):
        read_opencv_calibration(p)


def test_image_size_arguments(tmp_path):
    p = tmp_path / "c.yml"
    write_opencv_storage(p, {"K": torch.tensor(K_CV)})
    with pytest.raises(ValueError, match=r"c\.yml: missing key 'image_height'.*pass height="):
        read_opencv_calibration(p)
    cam = read_opencv_calibration(p, height=480, width=640)
    assert (cam.height, cam.width) == (480, 640) and cam.distortion is None
    write_opencv_storage(p, {"K": torch.tensor(K_CV), "image_width": 640, "image_height": 480})
    with pytest.raises(ValueError, match="the file's image width is 640, the width argument 600"):
        read_opencv_calibration(p, width=600)


def test_write_calibration_xml_reads_in_cv2(tmp_path):
    cam = read_opencv_calibration(CALIB)
    p = tmp_path / "calib.xml"
    write_opencv_calibration(p, cam, avg_reprojection_error=0.39)
    assert p.read_text().startswith('<?xml version="1.0"?>\n<opencv_storage>')
    ref = read_opencv_yaml(CALIB)
    got = _cv2_read(p)
    for key in ("camera_matrix", "extrinsic_parameters"):
        np.testing.assert_allclose(got[key], ref[key].numpy(), rtol=0, atol=1e-14)
    assert got["image_width"] == 640 and got["avg_reprojection_error"] == 0.39
    back = read_opencv_calibration(p)
    assert torch.equal(back.K, cam.K) and torch.equal(back.distortion, cam.distortion)
    torch.testing.assert_close(back.cam_from_world, cam.cam_from_world, rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- distortion

DIST14 = [-0.2, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.003, 0, 0, 0, 0, 0, 0]


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_distortion_lengths(tmp_path, n):
    p = tmp_path / "c.xml"
    dist = np.array([DIST14[:n]])
    write_opencv_storage(p, {"camera_matrix": torch.tensor(K_CV), "image_width": 640,
                             "image_height": 480, "distortion_coefficients": torch.tensor(dist)})
    cam = read_opencv_calibration(p)
    assert cam.distortion.shape == (1, min(n, 8))
    pts = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 1.5], [0.0, 0.0, 3.0]])
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_CV, dist)
    pixels, _ = cam.project(torch.tensor(pts))
    np.testing.assert_allclose(pixels[0].numpy() - 0.5, ref[:, 0], rtol=0, atol=1e-9)


def test_nonzero_prism_and_tilt_terms_refused(tmp_path):
    p = tmp_path / "c.yml"
    dist = list(DIST14)
    dist[9], dist[12] = 1e-4, -0.01  # s2, tauX
    write_opencv_storage(p, {"camera_matrix": torch.tensor(K_CV), "image_width": 640,
                             "image_height": 480,
                             "distortion_coefficients": torch.tensor([dist], dtype=torch.float64)})
    with pytest.raises(ValueError, match=r"c\.yml: distortion_coefficients: nonzero s2 = "
                                         r"0\.0001, tauX = -0\.01; .*thin-prism"):
        read_opencv_calibration(p)


@pytest.mark.parametrize("n, fisheye, message", [
    (6, False, "OpenCV distortion vectors have 4, 5, 8, 12, 14 coefficients, got 6"),
    (5, True, r"a fisheye camera has 4 coefficients \(k1, k2, k3, k4\), got 5"),
])
def test_bad_distortion_length(tmp_path, n, fisheye, message):
    p = tmp_path / "c.yml"
    write_opencv_storage(p, {"camera_matrix": torch.tensor(K_CV), "image_width": 640,
                             "image_height": 480,
                             "distortion_coefficients": torch.tensor([DIST14[:n]],
                                                                     dtype=torch.float64)})
    with pytest.raises(ValueError, match=r"c\.yml: distortion_coefficients: " + message):
        read_opencv_calibration(p, fisheye=fisheye)


# ----------------------------------------------------------------------------- stereo


def _stereo_rig():
    M1 = np.array([[700.0, 0, 330.2], [0, 702.0, 245.1], [0, 0, 1]])
    M2 = np.array([[690.0, 0, 318.7], [0, 691.5, 236.4], [0, 0, 1]])
    D1 = np.array([[-0.25, 0.08, 1e-3, -5e-4, 0.02]])
    D2 = np.array([[-0.2, 0.05, -2e-3, 1e-3, 0.01, 0.01, -0.005, 0.002, 0, 0, 0, 0, 0, 0]])
    R, _ = cv2.Rodrigues(np.array([0.02, -0.15, 0.01]))
    T = np.array([[-0.12], [0.004], [0.01]])
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(M1, D1, M2, D2, (640, 480), R, T)
    return dict(M1=M1, D1=D1, M2=M2, D2=D2, R=R, T=T, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)


def _write_cv2(path, entries):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in entries.items():
        fs.write(k, v)
    fs.release()


@pytest.mark.parametrize("ext", FORMATS)
def test_stereo_calibration_matches_cv2(tmp_path, ext):
    rig = _stereo_rig()
    intr, extr = tmp_path / f"intrinsics.{ext}", tmp_path / f"extrinsics.{ext}"
    _write_cv2(intr, {k: rig[k] for k in ("M1", "D1", "M2", "D2")})
    _write_cv2(extr, {k: rig[k] for k in ("R", "T", "R1", "R2", "P1", "P2", "Q")})
    out = read_opencv_stereo_calibration(intr, extr, height=480, width=640)
    assert torch.equal(out.cam1.cam_from_world[0], torch.eye(4, dtype=torch.float64))
    assert out.cam2.distortion.shape == (1, 8)
    for k in ("R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_array_equal(getattr(out, k).numpy(), rig[k])
    assert out.E is None and math.isclose(out.baseline.item(), float(np.linalg.norm(rig["T"])))
    pts = np.random.default_rng(3).uniform([-1, -1, 2], [1, 1, 5], size=(20, 3))
    ref1, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), rig["M1"], rig["D1"])
    ref2, _ = cv2.projectPoints(pts, cv2.Rodrigues(rig["R"])[0], rig["T"], rig["M2"], rig["D2"])
    pix1, _ = out.cam1.project(torch.tensor(pts))
    pix2, _ = out.cam2.project(torch.tensor(pts))
    np.testing.assert_allclose(pix1[0].numpy() - 0.5, ref1[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pix2[0].numpy() - 0.5, ref2[:, 0], rtol=0, atol=1e-9)
    # The pose convention: camera 2's centre is -R^T T in camera-1 (world) coordinates.
    centre = -rig["R"].T @ rig["T"][:, 0]
    np.testing.assert_allclose(out.cam2.world_from_cam[0, :3, 3].numpy(), centre, atol=1e-15)


def test_stereo_single_file_and_errors(tmp_path):
    rig = _stereo_rig()
    one = tmp_path / "stereo.yml"
    _write_cv2(one, {**{k: rig[k] for k in ("M1", "D1", "M2", "D2", "R", "T")},
                     "image_width": 640, "image_height": 480})
    out = read_opencv_stereo_calibration(one)
    assert (out.cam2.height, out.cam2.width) == (480, 640) and out.P1 is None
    intr = tmp_path / "intrinsics.yml"
    _write_cv2(intr, {k: rig[k] for k in ("M1", "D1", "M2", "D2")})
    with pytest.raises(ValueError, match=r"intrinsics\.yml: missing key 'R'; pass the "
                                         "extrinsics file"):
        read_opencv_stereo_calibration(intr, height=480, width=640)
    with pytest.raises(ValueError, match=r"extrinsics\.yml: missing key 'image_height'.*pass "
                                         "height="):
        extr = tmp_path / "extrinsics.yml"
        _write_cv2(extr, {"R": rig["R"], "T": rig["T"]})
        read_opencv_stereo_calibration(intr, extr)
    with pytest.raises(ValueError, match=r"stereo\.yml: key 'M1' is also in .*intrinsics\.yml"):
        read_opencv_stereo_calibration(intr, one)


# ----------------------------------------------------------------------------- hostile files


def _write(tmp_path, text, name="bad.xml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<opencv_storage><name>"&lol9;"</name></opencv_storage>
"""


def test_entity_expansion_refused(tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"bad\.xml:2: DOCTYPE declarations are refused"):
        read_opencv_storage(_write(tmp_path, BILLION_LAUGHS))
    assert time.perf_counter() - t0 < 1.0


def test_external_entity_refused(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("top secret")
    text = (f'<?xml version="1.0"?>\n<!DOCTYPE x [ <!ENTITY s SYSTEM "file://{secret}"> ]>\n'
            '<opencv_storage><name>&s;</name></opencv_storage>\n')
    with pytest.raises(ValueError, match=r"bad\.xml:2: DOCTYPE declarations are refused"):
        read_opencv_storage(_write(tmp_path, text))
    text = ('<?xml version="1.0"?>\n<opencv_storage>\n<name>&s;</name></opencv_storage>\n')
    with pytest.raises(ValueError, match=r"bad\.xml:3: XML syntax error: undefined entity"):
        read_opencv_storage(_write(tmp_path, text))


def test_size_and_depth_limits(tmp_path, monkeypatch):
    p = _write(tmp_path, '<?xml version="1.0"?>\n<opencv_storage><a>1</a></opencv_storage>\n')
    monkeypatch.setattr(opencv_yaml, "MAX_FILE_BYTES", 20)
    with pytest.raises(ValueError, match=r"bad\.xml: \d+ bytes is more than the 20-byte limit"):
        read_opencv_storage(p)
    monkeypatch.undo()
    deep = "<a>" * 100 + "1" + "</a>" * 100
    p = _write(tmp_path, f'<?xml version="1.0"?>\n<opencv_storage>{deep}</opencv_storage>\n')
    with pytest.raises(ValueError, match=r"bad\.xml:2: nested deeper than 64"):
        read_opencv_storage(p)
    yml = _write(tmp_path, "%YAML:1.0\n---\na: " + "[" * 100 + "]" * 100 + "\n", "deep.yml")
    with pytest.raises(ValueError, match=r"deep\.yml: .*nested deeper than 64"):
        read_opencv_storage(yml)


HEAD = '<?xml version="1.0"?>\n<opencv_storage>\n'


@pytest.mark.parametrize("body, message", [
    ("<a>1</a>\n<b>2\n</opencv_storage>\n", r"bad\.xml:5: XML syntax error: mismatched tag"),
    ("<a>1</a>\n<b>2</b>\n", r"bad\.xml:5: XML syntax error: no element found"),
    ("<a>1</a>\n<a>2</a>\n</opencv_storage>\n", r"bad\.xml:4: duplicate key 'a' \(first on line 3\)"),
    ('<K type_id="opencv-matrix">\n  <rows>2</rows><cols>2</cols><dt>d</dt>\n'
     "  <data>1 2 3</data></K>\n</opencv_storage>\n",
     r"bad\.xml:3: K: 2 x 2 matrix needs 4 values, data has 3"),
    ('<s>\n  <K type_id="opencv-matrix"><rows>1</rows><cols>2</cols><dt>d</dt>\n'
     "  <data>1 abc</data></K></s>\n</opencv_storage>\n",
     r"bad\.xml:4: s\.K: data\[1\] must be a number, got 'abc'"),
    ('<K type_id="opencv-matrix"><rows>1</rows><dt>d</dt><data>1</data></K>\n</opencv_storage>\n',
     r"bad\.xml:3: K: matrix is missing cols"),
    ('<K type_id="python-object">1</K>\n</opencv_storage>\n', r"bad\.xml:3: K: unknown type_id"),
    ('<K kind="x">1</K>\n</opencv_storage>\n', r"bad\.xml:3: K: unexpected attribute kind"),
    ("<s>\n1 2 <b>3</b></s>\n</opencv_storage>\n", r"bad\.xml:4: s\.b: a named element beside text"),
    ('<s>"unterminated\n</s>\n</opencv_storage>\n', r"bad\.xml:3: s: unterminated string"),
    ("<_>1</_>\n</opencv_storage>\n", r"bad\.xml:2: <opencv_storage> must hold named elements"),
])
def test_malformed_xml_names_file_and_line(tmp_path, body, message):
    with pytest.raises(ValueError, match=message):
        read_opencv_storage(_write(tmp_path, HEAD + body))


def test_xml_root_must_be_opencv_storage(tmp_path):
    with pytest.raises(ValueError, match=r"bad\.xml:2: the root element must be <opencv_storage>"):
        read_opencv_storage(_write(tmp_path, '<?xml version="1.0"?>\n<root><a>1</a></root>\n'))


def test_malformed_json(tmp_path):
    p = _write(tmp_path, '{\n    "a": 1,\n    "b": [1, 2\n}\n', "bad.json")
    with pytest.raises(ValueError, match=r"bad\.json:4: JSON syntax error"):
        read_opencv_storage(p)
    p = _write(tmp_path, '{\n "m": {"type_id": "opencv-matrix", "rows": 1, "cols": 2, "dt": "d",'
               ' "data": [1]}\n}\n', "bad.json")
    with pytest.raises(ValueError, match=r"bad\.json: m: 1 x 2 matrix needs 2 values"):
        read_opencv_storage(p)
