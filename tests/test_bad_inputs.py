"""The public API's error contract (docs/errors.md), one class of bad input per section.

* shape: a wrongly shaped tensor raises ``ShapeError`` naming the argument;
* dtype / device: tensors that disagree raise ``ValueError`` naming both arguments and their
  dtypes or devices (the ``meta`` device stands in for a second device);
* empty, non-finite, degenerate, out of range: ``ValueError`` (or a documented empty result),
  never silent garbage and never a bare error from inside torch.

Most cases are generated from one table of valid calls (``SPECS``): each tensor argument in
turn is given a wrong shape, another dtype, another device or a NaN, and the call must raise
the documented error naming that argument.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import pytest
import torch

import torchcam3d as tc
from tests._signatures import (  # the valid data both bad-input suites corrupt
    I3,
    I4,
    PTS2,
    PTS3,
    V3,
    V6,
    V8,
    Q,
    _data,
)
from torchcam3d import ShapeError
from torchcam3d import geometry as G
from torchcam3d import lie as L
from torchcam3d import optim as O
from torchcam3d import render as R

D64 = torch.float64

# ----------------------------------------------------------------------------- valid data


DATA = _data()


def _cam(dtype=D64, **kw):
    return tc.PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=40.0,
                                    height=16, width=16, dtype=dtype, **kw)


TRI_VERTS = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]], dtype=D64)
TRI_FACES = torch.tensor([[0, 1, 2]])


def _lm_fn(p):
    t = torch.linspace(0, 1, 20, dtype=p.dtype)
    return p[:, :1] * torch.exp(p[:, 1:] * t) - 2.0 * torch.exp(-1.5 * t)


# ----------------------------------------------------------------------------- the table


@dataclass
class Spec:
    """A valid call ``fn(**tensors, **options)``.

    ``tensors`` are the float tensor arguments (in signature order); ``finite`` those that the
    function checks for NaN / inf; ``no_shape`` those whose wrong-last-dimension variant is
    still valid (broadcasting scalars, variable-length coefficient vectors).
    """

    name: str
    fn: object
    tensors: dict
    options: dict = field(default_factory=dict)
    finite: tuple = ()
    no_shape: tuple = ()
    labels: dict = field(default_factory=dict)  # argument -> its name in the messages

    def call(self, **override):
        return self.fn(**{**self.tensors, **override}, **self.options)



_UNARY_LIE = {
    "so3_hat": V3, "so3_vee": L.so3_hat(V3), "so3_exp": V3, "so3_log": I3,
    "so3_left_jacobian": V3, "so3_right_jacobian": V3, "so3_left_jacobian_inverse": V3,
    "so3_right_jacobian_inverse": V3, "se3_hat": V6, "se3_vee": L.se3_hat(V6), "se3_exp": V6,
    "se3_log": I4, "se3_inverse": I4, "se3_to_rt": I4, "se3_adjoint": I4,
    "se3_left_jacobian": V6, "se3_right_jacobian": V6, "se3_left_jacobian_inverse": V6,
    "se3_right_jacobian_inverse": V6, "sl3_hat": V8, "sl3_vee": L.sl3_hat(V8), "sl3_exp": V8,
    "sl3_log": I3, "matrix_to_quaternion": I3, "quaternion_to_matrix": Q,
    "quaternion_conjugate": Q, "quaternion_to_rotvec": Q, "rotvec_to_quaternion": V3,
    "rotvec_to_matrix": V3, "matrix_to_rotvec": I3, "matrix_to_axis_angle": I3,
    "rotation_6d_to_matrix": torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=D64),
    "matrix_to_rotation_6d": I3, "rotation_angle": I3,
}


def _unary(name, x):
    import inspect

    fn = getattr(L, name)
    arg = next(iter(inspect.signature(fn).parameters))
    return Spec(name, fn, {arg: x})


d = DATA
SPECS = [_unary(n, x) for n, x in _UNARY_LIE.items()] + [
    Spec("euler_to_matrix", L.euler_to_matrix, {"angles": V3}, {"seq": "xyz"}),
    Spec("matrix_to_euler", L.matrix_to_euler, {"R": I3}, {"seq": "xyz"}),
    # lie, two tensors
    Spec("se3_compose", L.se3_compose, {"c_from_b": I4, "b_from_a": I4}),
    Spec("se3_apply", L.se3_apply, {"b_from_a": I4, "points_a": PTS3}),
    Spec("se3_from_rt", L.se3_from_rt, {"R": I3, "t": V3}),
    Spec("se3_interpolate", L.se3_interpolate, {"T0": I4, "T1": I4}, {"t": 0.5}),
    Spec("sl3_act", L.sl3_act, {"H": I3, "points": PTS2}),
    Spec("quaternion_multiply", L.quaternion_multiply, {"q1_wxyz": Q, "q2_wxyz": Q}),
    Spec("quaternion_apply", L.quaternion_apply, {"q_wxyz": Q, "points": PTS3}),
    Spec("quaternion_slerp", L.quaternion_slerp, {"q0_wxyz": Q, "q1_wxyz": Q}, {"t": 0.5}),
    Spec("axis_angle_to_matrix", L.axis_angle_to_matrix,
         {"axis": torch.tensor([0.0, 0, 1], dtype=D64), "angle": torch.tensor(0.3, dtype=D64)},
         no_shape=("angle",)),
    Spec("rotation_angle_between", L.rotation_angle_between, {"R1": I3, "R2": I3}),
    Spec("geodesic_distance", L.geodesic_distance, {"R1": I3, "R2": I3}),
    # geometry
    Spec("apply_homography", G.apply_homography, {"H": d["H"], "points": d["p1"]}),
    Spec("homography_transfer_error", G.homography_transfer_error,
         {"H": d["H"], "points1": d["p1"], "points2": d["p2"]}),
    Spec("homography_dlt", G.homography_dlt, {"points1": d["p1"], "points2": d["p2"]},
         finite=("points1", "points2")),
    Spec("find_homography", G.find_homography, {"points1": d["p1"], "points2": d["p2"]},
         finite=("points1", "points2")),
    Spec("find_homography_ransac", G.find_homography, {"points1": d["p1"], "points2": d["p2"]},
         {"method": "ransac", "generator": torch.Generator().manual_seed(0)},
         finite=("points1", "points2")),
    Spec("fundamental_8point", G.fundamental_8point, {"points1": d["x1"], "points2": d["x2"]},
         finite=("points1", "points2")),
    Spec("find_fundamental", G.find_fundamental, {"points1": d["x1"], "points2": d["x2"]},
         finite=("points1", "points2")),
    Spec("sampson_distance", G.sampson_distance,
         {"F": d["F"], "points1": d["x1"], "points2": d["x2"]}),
    Spec("symmetric_epipolar_distance", G.symmetric_epipolar_distance,
         {"F": d["F"], "points1": d["x1"], "points2": d["x2"]}),
    Spec("epipolar_lines", G.epipolar_lines, {"F": d["F"], "points": d["x1"]}),
    Spec("find_essential", G.find_essential, {"points1": d["x1"], "points2": d["x2"],
                                              "K1": d["K"]}, {"method": None},
         finite=("points1", "points2", "K1")),
    Spec("find_essential_K2", G.find_essential, {"points1": d["x1"], "points2": d["x2"],
                                                 "K1": d["K"], "K2": d["K"]},
         {"method": None}, finite=("K2",)),
    Spec("recover_pose", G.recover_pose, {"E": d["E"], "points1": d["x1"], "points2": d["x2"],
                                          "K1": d["K"]}, finite=("E", "points1", "points2", "K1")),
    Spec("decompose_essential", G.decompose_essential, {"E": d["E"]}, finite=("E",)),
    Spec("essential_from_fundamental", G.essential_from_fundamental, {"F": d["F"], "K1": d["K"]}),
    Spec("fundamental_from_essential", G.fundamental_from_essential, {"E": d["E"], "K1": d["K"]}),
    Spec("essential_from_cameras", G.essential_from_cameras,
         {"cam1_from_world": I4, "cam2_from_world": d["T2"]}),
    Spec("fundamental_from_cameras", G.fundamental_from_cameras,
         {"K1": d["K"], "cam1_from_world": I4, "K2": d["K"], "cam2_from_world": d["T2"]}),
    Spec("solve_pnp", G.solve_pnp, {"points_world": d["X"], "pixels": d["x2"], "K": d["K"]},
         finite=("points_world", "pixels", "K")),
    Spec("solve_pnp_ransac", G.solve_pnp, {"points_world": d["X"], "pixels": d["x2"],
                                           "K": d["K"]},
         {"method": "ransac", "generator": torch.Generator().manual_seed(0)},
         finite=("points_world", "pixels", "K")),
    Spec("epnp", G.epnp, {"points_world": d["X"], "pixels": d["x2"], "K": d["K"]}),
    Spec("reprojection_errors", G.reprojection_errors,
         {"K": d["K"], "cam_from_world": d["T2"], "points_world": d["X"], "pixels": d["x2"]}),
    Spec("camera_matrix", G.camera_matrix, {"K": d["K"], "cam_from_world": d["T2"]}),
    Spec("project_points", G.project_points, {"C": d["P"][1], "points_world": d["X"]}),
    Spec("estimate_camera_matrix", G.estimate_camera_matrix,
         {"points_world": d["X"], "pixels": d["x2"]}, finite=("points_world", "pixels")),
    Spec("decompose_camera_matrix", G.decompose_camera_matrix, {"C": d["P"][1]}),
    Spec("triangulate", G.triangulate, {"cameras": d["P"],
                                        "pixels": torch.stack([d["x1"], d["x2"]])},
         finite=("cameras", "pixels")),
    Spec("pose_from_homography", G.pose_from_homography, {"K": d["K"], "H": d["H"]}),
    Spec("homography_from_plane", G.homography_from_plane,
         {"K1": d["K"], "cam2_from_cam1": d["T2"], "normal": torch.tensor([0, 0, 1.0], dtype=D64)},
         {"distance": 5.0}),
    Spec("plucker_join", G.plucker_join, {"p": V3, "q": PTS3[0]}),
    Spec("plucker_from_point_direction", G.plucker_from_point_direction,
         {"point": V3, "direction": PTS3[0]}),
    Spec("project_line", G.project_line, {"K": d["K"], "cam_from_world": I4, "L": V6}),
    Spec("pixel_rays_plucker", G.pixel_rays_plucker,
         {"K": d["K"], "cam_from_world": I4, "pixels": PTS2}),
    Spec("visjac_p", G.visjac_p, {"K": d["K"], "pixels": PTS2}, {"depth": 2.0}),
    # cameras
    Spec("PinholeCamera", tc.PinholeCamera, {"K": d["K"], "cam_from_world": d["T2"]},
         {"height": 480, "width": 640}, finite=("K", "cam_from_world")),
    Spec("PinholeCamera_distortion", tc.PinholeCamera,
         {"K": d["K"], "distortion": torch.zeros(5, dtype=D64)},
         {"height": 480, "width": 640}, finite=("distortion",), no_shape=("distortion",)),
    Spec("project", lambda points_world: _cam().project(points_world), {"points_world": PTS3},
         finite=("points_world",)),
    Spec("project_cam", lambda points_cam: _cam().project_cam(points_cam), {"points_cam": PTS3},
         finite=("points_cam",)),
    Spec("unproject", lambda pixels, depth: _cam().unproject(pixels, depth),
         {"pixels": PTS2, "depth": torch.ones(5, dtype=D64)}, finite=("pixels", "depth"),
         no_shape=("depth",)),
    Spec("rays", lambda pixels: _cam().rays(pixels), {"pixels": PTS2}, finite=("pixels",)),
    Spec("look_at_cam_from_world", tc.cameras.transforms.look_at_cam_from_world,
         {"eye": torch.tensor([0.0, 0, -3], dtype=D64), "at": torch.zeros(3, dtype=D64),
          "up": torch.tensor([0.0, 1, 0], dtype=D64)}),
    Spec("PinholeCamera.look_at", tc.PinholeCamera.look_at,
         {"eye": torch.tensor([0.0, 0, -3], dtype=D64), "at": torch.zeros(3, dtype=D64),
          "up": torch.tensor([0.0, 1, 0], dtype=D64)},
         {"fov": 40.0, "height": 16, "width": 16}, finite=("eye", "at", "up")),
    # render
    Spec("render_points", lambda points, colors, opacities: R.render_points(
        _cam(), points, colors, radius=0.1, opacities=opacities),
        {"points": torch.zeros(2, 3, dtype=D64), "colors": torch.ones(2, 3, dtype=D64),
         "opacities": torch.full((2,), 0.5, dtype=D64)},
        finite=("points", "colors", "opacities"), no_shape=("colors",)),
    Spec("render_points_aniso", lambda points, scales, rotations: R.render_points(
        _cam(), points, torch.ones(2, 3, dtype=D64), scales=scales, rotations=rotations),
        {"points": torch.zeros(2, 3, dtype=D64), "scales": torch.full((2, 3), 0.1, dtype=D64),
         "rotations": Q.expand(2, 4)}, finite=("points",)),
    Spec("rasterize_mesh", lambda verts: R.rasterize_mesh(_cam(), verts, TRI_FACES),
         {"verts": TRI_VERTS}, finite=("verts",)),
    Spec("render_mesh", lambda verts, colors: R.render_mesh(_cam(), verts, TRI_FACES,
                                                            colors=colors),
         {"verts": TRI_VERTS, "colors": torch.ones(3, 3, dtype=D64)}, finite=("verts",),
         no_shape=("colors",)),
    # optim
    Spec("levenberg_marquardt", lambda x0: O.levenberg_marquardt(_lm_fn, [x0]),
         {"x0": torch.tensor([[1.0, 0.0]], dtype=D64)}, finite=("x0",), no_shape=("x0",),
         labels={"x0": "params[0]"}),
]
_BY_NAME = {s.name: s for s in SPECS}
assert len(_BY_NAME) == len(SPECS)


def _mentions(exc: BaseException, *words: str) -> None:
    msg = str(exc)
    for w in words:
        assert re.search(r"(?<![\w])" + re.escape(w) + r"(?![\w])", msg), (w, msg)


def _cases(kind):
    out = []
    for s in SPECS:
        names = list(s.tensors)
        for arg in names:
            if kind == "shape" and arg in s.no_shape:
                continue
            if kind in ("dtype", "device") and len(names) < 2 and s.name not in _ONE_TENSOR_OK:
                continue
            if kind == "finite" and arg not in s.finite:
                continue
            out.append(pytest.param(s.name, arg, id=f"{s.name}-{arg}"))
    return out


# functions with one tensor argument that still take a second dtype from elsewhere (cameras)
_ONE_TENSOR_OK = {"project", "project_cam", "rays", "rasterize_mesh"}


def test_every_spec_is_valid():
    """The table's calls succeed, so each generated case fails for its one bad argument."""
    for s in SPECS:
        s.call()


# ----------------------------------------------------------------------------- shape


def _wrong_last_dim(x: torch.Tensor) -> torch.Tensor:
    if x.dim() == 0:
        return x.reshape(1, 1).expand(2, 2).clone()
    return torch.cat([x, x[..., :1]], dim=-1)


@pytest.mark.parametrize(("name", "arg"), _cases("shape"))
def test_shape_last_dimension(name, arg):
    s = _BY_NAME[name]
    with pytest.raises(ShapeError) as info:
        s.call(**{arg: _wrong_last_dim(s.tensors[arg])})
    _mentions(info.value, arg)


@pytest.mark.parametrize(("name", "arg"), _cases("shape"))
def test_shape_not_a_tensor(name, arg):
    """A list where a tensor belongs is a ShapeError or TypeError naming the argument."""
    s = _BY_NAME[name]
    if name in ("PinholeCamera.look_at",):  # documented: sequences are accepted there
        pytest.skip("look_at takes sequences")
    with pytest.raises((ShapeError, TypeError)) as info:
        s.call(**{arg: "not a tensor"})
    if isinstance(info.value, ShapeError):
        _mentions(info.value, arg)


def test_shape_mismatched_points():
    with pytest.raises(ShapeError, match="points1 and points2"):
        G.find_homography(d["p1"], d["p2"][:-1])
    with pytest.raises(ShapeError, match="pixels"):
        G.solve_pnp(d["X"], d["x2"][:-1], d["K"])
    with pytest.raises(ShapeError, match="pixels"):
        G.triangulate(d["P"], d["x1"][None])


def test_shape_colors_wrong_length():
    with pytest.raises(ShapeError, match="colors"):
        R.render_points(_cam(), torch.zeros(2, 3, dtype=D64), torch.ones(3, 3, dtype=D64),
                        radius=0.1)
    with pytest.raises(ShapeError, match="colors"):
        R.render_mesh(_cam(), TRI_VERTS, TRI_FACES, colors=torch.ones(2, 3, dtype=D64))
    with pytest.raises(ShapeError, match="colors"):
        R.render_mesh(_cam(), TRI_VERTS, TRI_FACES, colors=torch.ones(4, 3, dtype=D64))
    with pytest.raises(ShapeError, match="attributes"):
        frags = R.rasterize_mesh(_cam(), TRI_VERTS, TRI_FACES)
        R.interpolate_face_attributes(frags, TRI_FACES, torch.ones(2, 3, dtype=D64))


def test_shape_jacobian_fn_result():
    x0 = torch.tensor([[1.0, 0.0]], dtype=D64)
    bad = lambda p: [torch.zeros(1, 3, 2, dtype=D64)]  # (B, 3, 2), residuals are (1, 20)
    with pytest.raises(ShapeError, match=r"jacobian_fn\(\.\.\.\)\[0\].*\(1, 20, 2\)"):
        O.levenberg_marquardt(_lm_fn, [x0], jacobian_fn=bad)
    with pytest.raises(ValueError, match="jacobian_fn"):
        O.levenberg_marquardt(_lm_fn, [x0], jacobian_fn=lambda p: [])
    good = lambda p: [torch.zeros(1, 20, 2, dtype=torch.float32)]
    with pytest.raises(ValueError, match=r"jacobian_fn\(\.\.\.\)\[0\].*float32"):
        O.levenberg_marquardt(_lm_fn, [x0], jacobian_fn=good)


def test_shape_residual_fn_result():
    x0 = torch.tensor([[1.0, 0.0]], dtype=D64)
    with pytest.raises(ValueError, match="residual_fn"):
        O.levenberg_marquardt(lambda p: p[0], [x0])


# ----------------------------------------------------------------------------- dtype / device


def _other(s: Spec, arg: str, convert):
    return s.call(**{arg: convert(s.tensors[arg])})


@pytest.mark.parametrize(("name", "arg"), _cases("dtype"))
def test_dtype_mismatch(name, arg):
    s = _BY_NAME[name]
    with pytest.raises(ValueError) as info:
        _other(s, arg, lambda t: t.to(torch.float32))
    assert not isinstance(info.value, ShapeError)
    _mentions(info.value, arg, "torch.float32", "torch.float64")


@pytest.mark.parametrize(("name", "arg"), _cases("device"))
def test_device_mismatch(name, arg):
    s = _BY_NAME[name]
    with pytest.raises(ValueError) as info:
        _other(s, arg, lambda t: t.to("meta"))
    _mentions(info.value, arg, "meta")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_dtype_half_precision_cameras(dtype):
    with pytest.raises(TypeError, match=str(dtype)):
        tc.PinholeCamera.from_fov(60.0, height=16, width=16, dtype=dtype)
    with pytest.raises(TypeError, match=f"K has dtype {dtype}"):
        tc.PinholeCamera(K=d["K"].to(dtype), height=16, width=16)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_dtype_half_precision_geometry(dtype):
    with pytest.raises(TypeError, match=f"points_world has dtype {dtype}"):
        G.solve_pnp(d["X"].to(dtype), d["x2"].to(dtype), d["K"].to(dtype))
    with pytest.raises(TypeError, match=f"points1 has dtype {dtype}"):
        G.find_homography(d["p1"].to(dtype), d["p2"].to(dtype))
    with pytest.raises(TypeError, match=f"cameras has dtype {dtype}"):
        G.triangulate(d["P"].to(dtype), torch.stack([d["x1"], d["x2"]]).to(dtype))


@pytest.mark.parametrize("bad", ["K_init_dtype", "K_init_device", "image_points_dtype"])
def test_dtype_calibrate_camera(bad):
    board = G.chessboard_points(5, 4, 0.1)
    views = []
    for a in (0.1, -0.1, 0.2):
        T = torch.eye(4, dtype=D64)
        T[:3, :3] = L.so3_exp(torch.tensor([a, -a, 0.05], dtype=D64))
        T[:3, 3] = torch.tensor([-0.2, -0.15, 1.0], dtype=D64)
        views.append(G.project_points(d["K"] @ T[:3], board)[0])
    obj = [board] * 3
    K_init = d["K"]
    if bad == "K_init_dtype":
        K_init = K_init.float()
    elif bad == "K_init_device":
        K_init = K_init.to("meta")
    else:
        views[1] = views[1].float()
    with pytest.raises(ValueError) as info:
        G.calibrate_camera(obj, views, height=480, width=640, K_init=K_init)
    _mentions(info.value, "K_init" if bad.startswith("K_init") else "image_points[1]")


def test_dtype_camera_constructor_pose():
    with pytest.raises(ValueError, match="cam_from_world has dtype torch.float32"):
        tc.PinholeCamera(K=d["K"], cam_from_world=torch.eye(4), height=16, width=16)


def test_dtype_look_at_explicit_conversion():
    """An explicit dtype converts every argument; without one, tensors must agree."""
    cam = tc.PinholeCamera.look_at(torch.tensor([0.0, 0, -3]), torch.zeros(3, dtype=D64),
                                   [0.0, 1, 0], fov=40.0, height=8, width=8, dtype=D64)
    assert cam.dtype == D64
    with pytest.raises(ValueError, match="dist has dtype"):
        tc.look_at_view_transform(torch.tensor([2.0]), torch.tensor([0.0], dtype=D64))


def test_dtype_integer_points():
    with pytest.raises(TypeError, match="points1"):
        G.find_homography(d["p1"].long(), d["p2"].long())
    with pytest.raises(TypeError, match="faces"):
        R.rasterize_mesh(_cam(), TRI_VERTS, TRI_FACES.double())


# ----------------------------------------------------------------------------- empty


def test_empty_camera_batch_is_a_shape_error():
    with pytest.raises(ShapeError, match=r"K has shape \(0, 3, 3\)"):
        tc.PinholeCamera(K=d["K"].expand(0, 3, 3), height=4, width=4)
    with pytest.raises(ShapeError, match="cam_from_world"):
        tc.PinholeCamera(K=d["K"], cam_from_world=I4.expand(0, 4, 4), height=4, width=4)


@pytest.mark.parametrize("index", [[], slice(3, 3), torch.zeros(0, dtype=torch.long),
                                   torch.zeros(2, dtype=torch.bool)],
                         ids=["list", "slice", "long", "mask"])
def test_empty_camera_index_is_a_shape_error(index):
    cam = tc.PinholeCamera.from_fov(torch.tensor([50.0, 60.0], dtype=D64), height=4, width=4)
    with pytest.raises(ShapeError, match="selects no camera"):
        cam[index]


def test_empty_projection_is_empty():
    pixels, depth = _cam().project(torch.zeros(0, 3, dtype=D64))
    assert pixels.shape == (1, 0, 2) and depth.shape == (1, 0)


def test_empty_triangulate():
    res = G.triangulate(d["P"], torch.zeros(2, 0, 2, dtype=D64))
    assert res.points_world.shape == (0, 3) and res.errors.shape == (2, 0)
    assert res.valid.shape == (0,) and math.isnan(float(res.rms))


@pytest.mark.parametrize("blur", [0.0, 1.0])
def test_empty_mesh(blur):
    for verts, faces in ((torch.zeros(0, 3, dtype=D64), torch.zeros(0, 3, dtype=torch.long)),
                         (TRI_VERTS, torch.zeros(0, 3, dtype=torch.long))):
        frags = R.rasterize_mesh(_cam(), verts, faces, blur_sigma=blur)
        assert frags.face_index.shape == (1, 16, 16, 1)
        assert bool((frags.face_index == -1).all())


def test_empty_points_render_background():
    out = R.render_points(_cam(), torch.zeros(0, 3, dtype=D64), torch.zeros(0, 3, dtype=D64),
                          radius=0.1, background=0.5)
    assert out.image.shape == (1, 3, 16, 16) and bool((out.image == 0.5).all())


@pytest.mark.parametrize("n", [0, 3])
def test_empty_or_too_few_correspondences(n):
    with pytest.raises(ValueError, match="at least"):
        G.find_homography(d["p1"][:n], d["p2"][:n])
    with pytest.raises(ValueError, match="at least"):
        G.solve_pnp(d["X"][:n], d["x2"][:n], d["K"])
    with pytest.raises(ValueError, match="at least"):
        G.find_essential(d["x1"][:n], d["x2"][:n], d["K"])


def test_empty_faces_out_of_range():
    with pytest.raises(ValueError, match="faces"):
        R.rasterize_mesh(_cam(), TRI_VERTS, torch.tensor([[0, 1, 3]]))
    with pytest.raises(ValueError, match="faces"):
        R.rasterize_mesh(_cam(), torch.zeros(0, 3, dtype=D64), TRI_FACES)


# ----------------------------------------------------------------------------- non-finite


@pytest.mark.parametrize("value", [math.nan, math.inf])
@pytest.mark.parametrize(("name", "arg"), _cases("finite"))
def test_non_finite(name, arg, value):
    s = _BY_NAME[name]
    bad = s.tensors[arg].clone()
    bad.view(-1)[0] = value
    with pytest.raises(ValueError) as info:
        s.call(**{arg: bad})
    assert not isinstance(info.value, ShapeError)
    _mentions(info.value, s.labels.get(arg, arg))


def test_non_finite_lm_residuals():
    with pytest.raises(ValueError, match="non-finite residuals"):
        O.levenberg_marquardt(lambda p: p / 0.0, [torch.zeros(1, 2, dtype=D64)])


# ----------------------------------------------------------------------------- degenerate


def test_degenerate_zero_essential():
    with pytest.raises(ValueError, match=r"E is degenerate: rank 0 < 2"):
        G.recover_pose(torch.zeros(3, 3, dtype=D64), d["x1"], d["x2"], d["K"])


def test_degenerate_rank_one_essential():
    E1 = torch.outer(V3, V3)
    with pytest.raises(ValueError, match=r"E is degenerate: rank 1 < 2"):
        G.recover_pose(E1, d["x1"], d["x2"], d["K"])


@pytest.mark.parametrize("method", [None, "ransac"])
def test_degenerate_pnp_collinear_pixels(method):
    t = torch.linspace(0, 100, 12, dtype=D64)
    pix = torch.stack([t + 100, 2 * t + 50], -1)
    with pytest.raises(ValueError, match="pixels are collinear"):
        G.solve_pnp(d["X"], pix, d["K"], method=method)


@pytest.mark.parametrize("method", [None, "ransac"])
def test_degenerate_pnp_collinear_points(method):
    t = torch.linspace(0, 1, 12, dtype=D64)[:, None]
    X = torch.tensor([0.0, 0, 5], dtype=D64) + t * torch.tensor([1.0, 0.5, 0.2], dtype=D64)
    with pytest.raises(ValueError, match="collinear"):
        G.solve_pnp(X, d["x2"], d["K"], method=method)


@pytest.mark.parametrize("entry", [(0, 0), (1, 1)])
@pytest.mark.parametrize("value", [0.0, -500.0])
@pytest.mark.parametrize("fn", ["solve_pnp", "find_essential", "recover_pose"])
def test_degenerate_focal(entry, value, fn):
    K = d["K"].clone()
    K[entry] = value
    name = "K" if fn == "solve_pnp" else "K1"
    with pytest.raises(ValueError, match=re.escape(f"{name}[{entry[0]}, {entry[1]}]")):
        if fn == "solve_pnp":
            G.solve_pnp(d["X"], d["x2"], K)
        elif fn == "find_essential":
            G.find_essential(d["x1"], d["x2"], K, method=None)
        else:
            G.recover_pose(d["E"], d["x1"], d["x2"], K)


@pytest.mark.parametrize("triple", [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)])
@pytest.mark.parametrize("image", ["points1", "points2"])
@pytest.mark.parametrize("method", [None, "ransac"])
def test_degenerate_homography_three_collinear(triple, image, method):
    good = torch.tensor([[0.0, 0], [10, 1], [11, 12], [-1, 9]], dtype=D64)
    bad = good.clone()
    i, j, k = triple
    bad[k] = bad[i] + 0.5 * (bad[j] - bad[i])  # k on the line through i and j
    p1, p2 = (bad, good * 1.5 + 2) if image == "points1" else (good, bad * 1.5 + 2)
    with pytest.raises(ValueError) as info:
        G.find_homography(p1, p2, method=method, generator=torch.Generator().manual_seed(0))
    if method is None:
        _mentions(info.value, image)


def test_degenerate_homography_all_collinear():
    t = torch.linspace(0, 1, 8, dtype=D64)[:, None]
    line = t * torch.tensor([3.0, 1.0], dtype=D64)
    with pytest.raises(ValueError, match="points1 are collinear"):
        G.find_homography(line, d["p2"][:8])


@pytest.mark.parametrize("cams", ["zero", "rank2", "same_centre"])
def test_degenerate_triangulation_cameras(cams):
    P = d["P"].clone()
    if cams == "zero":
        P.zero_()
        match = "cameras is degenerate: rank 0"
    elif cams == "rank2":
        P[1, 2] = 0
        match = "cameras is degenerate"
    else:
        P[1] = P[0] @ torch.block_diag(d["T2"][:3, :3].T, torch.ones(1, 1, dtype=D64))
        match = "no baseline"
    with pytest.raises(ValueError, match=match):
        G.triangulate(P, torch.stack([d["x1"], d["x2"]]))


def test_degenerate_look_at():
    with pytest.raises(ValueError, match="eye and at coincide"):
        tc.PinholeCamera.look_at([0.0, 0, 0], [0.0, 0, 0], [0.0, 1, 0], fov=40.0, height=8,
                                 width=8)
    with pytest.raises(ValueError, match="up is zero or parallel"):
        tc.PinholeCamera.look_at([0.0, 0, -1], [0.0, 0, 0], [0.0, 0, 1], fov=40.0, height=8,
                                 width=8)


def test_degenerate_camera_pose_not_rotation():
    T = I4.clone()
    T[0, 0] = 2.0
    with pytest.raises(ValueError, match="cam_from_world"):
        tc.PinholeCamera(K=d["K"], cam_from_world=T, height=8, width=8)


def test_degenerate_coincident_points():
    same = torch.ones(10, 2, dtype=D64)
    with pytest.raises(ValueError, match="points1"):
        G.find_homography(same, d["p2"])
    with pytest.raises(ValueError, match="points1"):
        G.find_fundamental(same, d["x2"][:10])


# ----------------------------------------------------------------------------- out of range


@pytest.mark.parametrize(("field_", "value"), [
    ("max_iterations", -1), ("max_iterations", 1.5), ("block", 0), ("block", -2),
    ("ftol", -1.0), ("ftol", math.nan), ("xtol", -1e-3), ("xtol", math.inf), ("gtol", -1.0),
    ("gtol", math.nan), ("tau", -1.0), ("tau", 0.0), ("tau", math.nan), ("tau", math.inf),
    ("loss_scale", 0.0), ("loss_scale", -1.0), ("loss_scale", math.nan),
])
def test_range_lm_config(field_, value):
    with pytest.raises(ValueError, match=f"LMConfig.{field_}"):
        O.LMConfig(**{field_: value})


@pytest.mark.parametrize(("field_", "value"), [("tau", "big"), ("ftol", None), ("block", True)])
def test_range_lm_config_not_a_number(field_, value):
    with pytest.raises(TypeError, match=f"LMConfig.{field_}"):
        O.LMConfig(**{field_: value})


def test_range_lm_config_negative_tau_never_reports_convergence():
    """The reported bug: tau=-1 used to report converged=True with the cost unchanged."""
    with pytest.raises(ValueError, match="LMConfig.tau"):
        O.levenberg_marquardt(_lm_fn, [torch.tensor([[1.0, 0.0]], dtype=D64)],
                              config=O.LMConfig(tau=-1))


@pytest.mark.parametrize("value", [-0.5, 1.5, 1.0 + 1e-9, math.nan, math.inf])
def test_range_opacities(value):
    op = torch.tensor([0.5, value], dtype=D64)
    with pytest.raises(ValueError, match=r"opacities (must be finite and in \[0, 1\]|contains)"):
        R.render_points(_cam(), torch.zeros(2, 3, dtype=D64), torch.ones(2, 3, dtype=D64),
                        radius=0.1, opacities=op)


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_range_opacities_bounds_are_valid(value):
    out = R.render_points(_cam(), torch.zeros(1, 3, dtype=D64), torch.ones(1, 3, dtype=D64),
                          radius=0.1, opacities=torch.tensor([value], dtype=D64))
    assert bool(torch.isfinite(out.image).all())


@pytest.mark.parametrize("radius", [0.0, -0.1, math.nan])
def test_range_radius(radius):
    with pytest.raises(ValueError, match="radius"):
        R.render_points(_cam(), torch.zeros(1, 3, dtype=D64), torch.ones(1, 3, dtype=D64),
                        radius=radius)


@pytest.mark.parametrize("fov", [0.0, 180.0, -10.0, math.nan])
def test_range_fov(fov):
    with pytest.raises(ValueError, match="fov"):
        tc.PinholeCamera.from_fov(fov, height=8, width=8)


@pytest.mark.parametrize("size", [0, -1, 2.5, True])
@pytest.mark.parametrize("which", ["height", "width"])
def test_range_image_size(size, which):
    kw = {"height": 8, "width": 8, which: size}
    with pytest.raises(ValueError, match=which):
        tc.PinholeCamera(K=d["K"], **kw)


@pytest.mark.parametrize(("option", "value"), [
    ("threshold", 0.0), ("threshold", -1.0), ("confidence", 0.0), ("confidence", 1.0),
    ("max_iterations", 0),
])
@pytest.mark.parametrize("fn", ["find_homography", "solve_pnp"])
def test_range_robust_options(fn, option, value):
    with pytest.raises(ValueError, match=option):
        if fn == "find_homography":
            G.find_homography(d["p1"], d["p2"], method="ransac", **{option: value})
        else:
            G.solve_pnp(d["X"], d["x2"], d["K"], method="ransac", **{option: value})


@pytest.mark.parametrize(("option", "value"), [
    ("faces_per_pixel", 0), ("blur_sigma", -1.0), ("blur_sigma", math.inf), ("chunk_size", 0),
])
def test_range_rasterize_options(option, value):
    with pytest.raises(ValueError, match=option):
        R.rasterize_mesh(_cam(), TRI_VERTS, TRI_FACES, **{option: value})


@pytest.mark.parametrize(("option", "value"), [
    ("min_transmittance", 1.0), ("min_transmittance", -0.1), ("chunk_size", 0),
    ("kernel", "box"),
])
def test_range_render_points_options(option, value):
    with pytest.raises(ValueError, match=option):
        R.render_points(_cam(), torch.zeros(1, 3, dtype=D64), torch.ones(1, 3, dtype=D64),
                        radius=0.1, **{option: value})


def test_range_unknown_methods():
    with pytest.raises(ValueError, match="method"):
        G.find_homography(d["p1"], d["p2"], method="magic")
    with pytest.raises(ValueError, match="method"):
        G.triangulate(d["P"], torch.stack([d["x1"], d["x2"]]), method="magic")
    with pytest.raises(ValueError, match="method"):
        O.LMConfig(method="magic")
    with pytest.raises(ValueError, match="pose_frame"):
        tc.PinholeCamera(K=d["K"], height=8, width=8, pose_frame="body")


# ----------------------------------------------------------------------------- helpers


def test_check_same_device_dtype_names_both():
    from torchcam3d._checks import check_same_device_dtype

    with pytest.raises(ValueError, match="b has dtype torch.float32 but a has dtype torch.float64"):
        check_same_device_dtype(("a", torch.zeros(1, dtype=D64)), ("b", torch.zeros(1)))
    with pytest.raises(ValueError, match="b is on meta but a is on cpu"):
        check_same_device_dtype(("a", torch.zeros(1)), ("b", torch.zeros(1, device="meta")))
    check_same_device_dtype(("a", torch.zeros(1)), ("b", None), ("c", 1.0))


def test_check_rank_collinear_baseline():
    from torchcam3d._checks import check_baseline, check_not_collinear, check_rank

    check_rank(torch.eye(3), "M", 3)
    with pytest.raises(ValueError, match="M is degenerate: rank 2 < 3"):
        check_rank(torch.diag(torch.tensor([1.0, 1.0, 0.0])), "M", 3)
    with pytest.raises(ValueError, match="points"):
        check_not_collinear(torch.tensor([[0.0, 0], [1, 1], [2, 2]]), "points")
    with pytest.raises(ValueError, match="points"):
        check_not_collinear(torch.zeros(2, 2), "points")
    with pytest.raises(ValueError, match="cams have no baseline"):
        check_baseline(torch.tensor([[0.0, 0, 0, 1], [0, 0, 0, 2]]), "cams")


def test_broadcast_batch_matches_torch_and_names_the_arguments():
    from torchcam3d._checks import ShapeError, broadcast_batch

    for shapes in [((4, 1), (3,)), ((), (2, 5)), ((0,), (1,)), ((2, 1, 3), (4, 1))]:
        named = [(f"a{i}", s) for i, s in enumerate(shapes)]
        assert broadcast_batch(*named) == torch.broadcast_shapes(*shapes)
    with pytest.raises(ShapeError, match=r"R \(4, 2\), t \(3,\)"):
        broadcast_batch(("R", (4, 2)), ("t", (3,)))
