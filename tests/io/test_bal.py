"""BAL reader/writer: round trips, the camera-model conversion, errors naming file and line."""

from __future__ import annotations

import bz2

import numpy as np
import pytest
import torch

from torchcam3d.io.bal import BALProblem, bal_to_opencv, opencv_to_bal, read_bal, write_bal


def _tiny_problem(generator, N=3, P=5) -> BALProblem:
    g = generator
    f64 = dict(dtype=torch.float64)
    params = torch.cat((0.3 * torch.randn(N, 3, generator=g, **f64),
                        torch.randn(N, 3, generator=g, **f64),
                        500 + 10 * torch.rand(N, 1, generator=g, **f64),
                        0.1 * torch.randn(N, 2, generator=g, **f64)), -1)
    points = torch.randn(P, 3, generator=g, **f64)
    ci = torch.arange(N).repeat_interleave(P)
    pi = torch.arange(P).repeat(N)
    obs = 100 * torch.randn(N * P, 2, generator=g, **f64)
    return BALProblem(params, points, ci, pi, obs)


def _bal_project(params: np.ndarray, X: np.ndarray) -> np.ndarray:
    """BAL's camera model written from its definition (numpy, Rodrigues by hand)."""
    w, t, f, k1, k2 = params[:3], params[3:6], params[6], params[7], params[8]
    theta = np.linalg.norm(w)
    k = w / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx
    P = R @ X + t
    p = -P[:2] / P[2]
    n2 = p @ p
    return f * (1 + k1 * n2 + k2 * n2 * n2) * p


@pytest.mark.parametrize("suffix", [".txt", ".bz2"])
def test_write_read_round_trip_is_exact(tmp_path, generator, suffix):
    prob = _tiny_problem(generator)
    path = tmp_path / f"problem{suffix}"
    write_bal(path, prob)
    back = read_bal(path)
    for name in ("camera_params", "points_world", "camera_index", "point_index", "observations"):
        assert torch.equal(getattr(back, name), getattr(prob, name)), name
    if suffix == ".bz2":
        assert bz2.open(path, "rt").readline().split() == ["3", "5", "15"]


def test_read_dtype(tmp_path, generator):
    write_bal(tmp_path / "p.txt", _tiny_problem(generator))
    back = read_bal(tmp_path / "p.txt", dtype=torch.float32)
    assert back.points_world.dtype == torch.float32 and back.camera_index.dtype == torch.int64


def test_converted_cameras_reproduce_the_bal_model(generator):
    prob = _tiny_problem(generator)
    # put the points in front of every camera (BAL: P.z < 0)
    K, T, dist = bal_to_opencv(prob.camera_params)
    centres = -(T[:, :3, :3].transpose(-1, -2) @ T[:, :3, 3:])[..., 0]
    fwd = T[:, 2, :3]  # OpenCV +z axis of each camera in world coordinates
    prob.points_world = centres[0] + 5 * fwd[0] + 0.2 * prob.points_world
    cams = prob.cameras()
    assert cams.K.shape == (3, 3, 3) and torch.all(cams.cx == 0) and torch.all(cams.cy == 0)
    pixels, depth = cams.project(prob.points_world)  # (N, P, 2)
    for i in range(3):
        for j in range(5):
            if depth[i, j] <= 0:
                continue
            x, y = _bal_project(prob.camera_params[i].numpy(), prob.points_world[j].numpy())
            torch.testing.assert_close(pixels[i, j], torch.tensor([x, -y], dtype=torch.float64),
                                       rtol=1e-12, atol=1e-9)
    assert bool((depth > 0).any())


def test_pixels_convert_exactly(generator):
    prob = _tiny_problem(generator)
    px = prob.pixels
    assert torch.equal(px[:, 0], prob.observations[:, 0])
    assert torch.equal(px[:, 1], -prob.observations[:, 1])
    back = BALProblem.from_cameras(prob.cameras(), prob.points_world, prob.camera_index,
                                   prob.point_index, px)
    assert torch.equal(back.observations, prob.observations)
    assert torch.equal(back.camera_params[:, 3:], prob.camera_params[:, 3:])  # t, f, k1, k2
    torch.testing.assert_close(back.camera_params[:, :3], prob.camera_params[:, :3], rtol=0,
                               atol=1e-14)


def test_virtual_image_size(generator):
    prob = _tiny_problem(generator)
    h, w = prob.image_size()
    assert h % 2 == 0 and w % 2 == 0
    assert float(prob.observations[:, 0].abs().max()) <= w / 2
    assert float(prob.observations[:, 1].abs().max()) <= h / 2


def test_opencv_to_bal_rejects_other_models():
    p = torch.tensor([[0.1, 0.2, 0.3, 1, 2, 3, 500, 0.1, 0.01]], dtype=torch.float64)
    K, T, d = bal_to_opencv(p)
    K2 = K.clone()
    K2[0, 1, 1] = 501
    with pytest.raises(ValueError, match="one focal length"):
        opencv_to_bal(K2, T, d)
    K3 = K.clone()
    K3[0, 0, 2] = 320
    with pytest.raises(ValueError, match="principal point"):
        opencv_to_bal(K3, T, d)
    d2 = d.clone()
    d2[0, 2] = 1e-3
    with pytest.raises(ValueError, match="k1, k2 only"):
        opencv_to_bal(K, T, d2)


def _write(path, text):
    path.write_text(text)
    return path


_GOOD_TAIL = "0\n" * 6 + "500\n0\n0\n" + "1\n2\n3\n"


@pytest.mark.parametrize(
    "text,match",
    [
        ("1 1\n", r"bad\.txt:1: expected the header"),
        ("1 1 2\n0 0 1.0 2.0\n", r"expected 2 observation lines"),
        ("1 1 1\n0 0 1.0\n" + _GOOD_TAIL, r"bad\.txt:2: expected 'camera_index point_index x y'"),
        ("1 1 1\n0 0 1.0 abc\n" + _GOOD_TAIL, r"bad\.txt:2: non-numeric observation"),
        ("1 1 1\n1 0 1.0 2.0\n" + _GOOD_TAIL, r"bad\.txt:2: observation indices .* out of range"),
        ("1 1 1\n0 0 1.0 2.0\n" + "0\n" * 6 + "500\n0\n0\n1\n2\n", r"expected 12 numbers"),
        ("1 1 1\n0 0 1.0 2.0\n" + "0\n" * 6 + "500\nx\n0\n1\n2\n3\n", r"bad\.txt:10: 'x' is not"),
        ("1 1 1\n0 0 1.0 2.0\n" + "0\n" * 6 + "500\n0\n0\n1\nnan\n3\n", r"non-finite"),
    ],
)
def test_malformed_files_name_the_file_and_line(tmp_path, text, match):
    path = _write(tmp_path / "bad.txt", text)
    with pytest.raises(ValueError, match=match):
        read_bal(path)


def test_good_tiny_file(tmp_path):
    prob = read_bal(_write(tmp_path / "ok.txt", "1 1 1\n0 0 1.0 2.0\n" + _GOOD_TAIL))
    assert prob.camera_params.tolist() == [[0, 0, 0, 0, 0, 0, 500, 0, 0]]
    assert prob.points_world.tolist() == [[1, 2, 3]]


def test_write_validates(tmp_path, generator):
    prob = _tiny_problem(generator)
    prob.camera_index = prob.camera_index.clone()
    prob.camera_index[0] = 9
    with pytest.raises(ValueError, match="out of range"):
        write_bal(tmp_path / "x.txt", prob)
    prob = _tiny_problem(generator)
    prob.observations = prob.observations[:-1]
    with pytest.raises(ValueError, match="camera_index must have shape"):
        write_bal(tmp_path / "x.txt", prob)


def test_bz2_header_is_checked_before_the_body_is_decompressed(tmp_path):
    """A small .bz2 whose body would expand to 30 MB: only what the header declares
    is read (the header here is wrong, so nothing past it is read at all)."""
    import bz2
    import tracemalloc

    path = tmp_path / "bomb.bz2"
    with bz2.open(path, "wb") as f:
        f.write(b"not a header\n" + b"0" * (30 * 2**20))
    assert path.stat().st_size < 10_000
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"bomb\.bz2:1: expected the header"):
        read_bal(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * 2**20
    # a valid header, then far more content than it declares: refused after reading a bound
    with bz2.open(path, "wb") as f:
        f.write(b"1 1 1\n0 0 1.0 2.0\n" + b"0.5\n" * 12 + b"7 " * (8 * 2**20))
    tracemalloc.start()
    with pytest.raises(ValueError, match="content after the 12 numbers"):
        read_bal(path)
    assert tracemalloc.get_traced_memory()[1] < 8 * 2**20
    tracemalloc.stop()
