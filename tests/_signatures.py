"""Declarative signatures of the public API, for the generated bad-input suite.

One :class:`Spec` per public callable (or per public method / mode worth its own row): a valid
call, and for each tensor argument an :class:`Arg` giving its documented shape pattern (the
notation of ``torchcam3d._checks.check_shape``: ints, named sizes, one leading ``"..."``),
whether NaN / inf is documented to be refused, and how it takes low-precision dtypes.
``tests/test_bad_inputs_generated.py`` corrupts one argument of these calls at a time.

``SKIP`` lists, with a reason, the public callables that have no row: every public function or
class of the packages in ``MODULES`` is in one of the two (a test checks it).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

import torchcam3d as tc
from torchcam3d import geometry as G
from torchcam3d import lie as L
from torchcam3d import optim as O
from torchcam3d import refine as RF
from torchcam3d import render as R
from torchcam3d import scene as S

D64 = torch.float64

MODULES = ("torchcam3d", "torchcam3d.lie", "torchcam3d.cameras", "torchcam3d.geometry",
           "torchcam3d.optim", "torchcam3d.render", "torchcam3d.io", "torchcam3d.scene",
           "torchcam3d.refine")


@dataclass(frozen=True)
class Arg:
    """One tensor argument of a call.

    shape: documented pattern, or ``None`` where any shape is valid (no shape case).
    finite: NaN / inf are documented to raise ``ValueError``.
    half: ``"refuse"`` (float16 raises naming the argument), ``"ok"`` (float16 may also
        compute, in float16; the elementwise Lie maps do) or ``"convert"`` (converted to the
        call's dtype by design).
    kind: ``"float"``, ``"index"`` (integer indices: a float tensor must be refused),
        ``"mask"`` (bool) or ``"module"`` (builds a camera module another argument must agree
        with: only the dtype / device cases).
    label: the argument's name in the messages, when it is not the keyword.
    agree: takes part in the dtype agreement of the call's float tensors.
    """

    shape: tuple | None
    finite: bool = False
    half: str = "refuse"
    kind: str = "float"
    label: str | None = None
    agree: bool = True
    integer_ok: bool = False  # integer data is accepted (index arithmetic only, no float math)


def A(*shape, **kw) -> Arg:
    return Arg(tuple(shape), **kw)


@dataclass
class Spec:
    """A valid call ``call(**tensors)`` of the public callable ``target``.

    ``context`` names what else carries a dtype / device (a camera module): a one-tensor call
    with a context still has a dtype / device disagreement to test.  ``cost`` scales the number
    of generated examples down for the slow calls (1 = cheap).
    """

    name: str
    target: object
    tensors: dict
    args: dict
    call: Callable | None = None
    context: tuple = ()
    cost: int = 1
    options: dict = field(default_factory=dict)
    aliases: tuple = ()  # names of derived tensors that messages may use instead (empty cases)
    empty_ok: Callable | None = None  # the documented result of an empty input, if not empty

    def __post_init__(self):
        assert set(self.args) <= set(self.tensors), self.name

    def run(self, **override):
        kw = {**self.tensors, **override}
        if self.call is not None:
            return self.call(**kw)
        return self.target(**kw, **self.options)

    def label(self, arg: str) -> str:
        return self.args[arg].label or arg


# ----------------------------------------------------------------------------- valid data


def _data():
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=D64)
    X = torch.rand(12, 3, generator=g, dtype=D64) * 2 - 1 + torch.tensor([0, 0, 6.0], dtype=D64)
    T2 = torch.eye(4, dtype=D64)
    T2[:3, :3] = L.so3_exp(torch.tensor([0.05, 0.1, -0.02], dtype=D64))
    T2[:3, 3] = torch.tensor([-1.0, 0.1, 0.05], dtype=D64)

    def proj(T, P):
        uvw = (P @ T[:3, :3].T + T[:3, 3]) @ K.T
        return uvw[:, :2] / uvw[:, 2:]

    x1, x2 = proj(torch.eye(4, dtype=D64), X), proj(T2, X)
    E = L.so3_hat(T2[:3, 3]) @ T2[:3, :3]
    F = torch.linalg.inv(K).T @ E @ torch.linalg.inv(K)
    H = torch.tensor([[1.0, 0.1, 2], [0, 1.2, -1], [1e-3, 0, 1]], dtype=D64)
    p1 = torch.rand(10, 2, generator=g, dtype=D64) * 100
    P = torch.stack([K @ torch.eye(3, 4, dtype=D64), K @ T2[:3]])
    return dict(K=K, X=X, T2=T2, x1=x1, x2=x2, E=E, F=F, H=H, p1=p1,
                p2=G.apply_homography(H, p1), P=P)


d = _data()
K, X, T2, x1, x2, E, F, H, p1, p2, P = (d[k] for k in "K X T2 x1 x2 E F H p1 p2 P".split())
I3, I4 = torch.eye(3, dtype=D64), torch.eye(4, dtype=D64)
Q = torch.tensor([1.0, 0, 0, 0], dtype=D64)
V3 = torch.tensor([0.1, -0.2, 0.3], dtype=D64)
V6 = torch.tensor([0.1, -0.2, 0.3, 0.2, 0.1, -0.1], dtype=D64)
V8 = torch.full((8,), 0.01, dtype=D64)
PTS3 = torch.rand(5, 3, generator=torch.Generator().manual_seed(1), dtype=D64)
PTS2 = torch.rand(5, 2, generator=torch.Generator().manual_seed(2), dtype=D64)
TRI_VERTS = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]], dtype=D64)
TRI_FACES = torch.tensor([[0, 1, 2]])
LINE = G.plucker_join(torch.tensor([0.0, 0, 5], dtype=D64), torch.tensor([1.0, 0, 5], dtype=D64))
LINE2 = G.plucker_join(torch.tensor([0.0, 1, 4], dtype=D64), torch.tensor([0.0, 1, 6], dtype=D64))


def _cam(dtype=D64, n=1, size=16):
    cam = tc.PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=40.0,
                                   height=size, width=size, dtype=dtype)
    if n > 1:
        cam = tc.concat_cameras([cam] * n)
    return cam


def _lm_fn(p):
    t = torch.linspace(0, 1, 20, dtype=p.dtype)
    return p[:, :1] * torch.exp(p[:, 1:] * t) - 2.0 * torch.exp(-1.5 * t)


def _frags(soft=False):
    return R.rasterize_mesh(_cam(size=8), TRI_VERTS, TRI_FACES, blur_sigma=1.0 if soft else 0.0,
                            faces_per_pixel=2 if soft else 1)


FRAGS, SOFT_FRAGS = _frags(), _frags(True)


def _calib_views():
    board = G.chessboard_points(5, 4, 0.1)
    views = []
    for a in (0.1, -0.1, 0.2):
        T = torch.eye(4, dtype=D64)
        T[:3, :3] = L.so3_exp(torch.tensor([a, -a, 0.05], dtype=D64))
        T[:3, 3] = torch.tensor([-0.2, -0.15, 1.0], dtype=D64)
        views.append(G.project_points(K @ T[:3], board)[0])
    return board, views


BOARD, VIEWS = _calib_views()
HOMS = torch.stack([G.homography_dlt(BOARD[:, :2], v) for v in VIEWS])


def _ba_problem():
    cam = tc.PinholeCamera(K=K.expand(2, 3, 3), cam_from_world=torch.stack([I4, T2]),
                           height=480, width=640)
    pix, _ = cam.project(X)
    return cam, pix.reshape(-1, 2)


BA_CAM, BA_PIX = _ba_problem()
POSES = torch.stack([I4, T2, T2 @ T2])

# ----------------------------------------------------------------------------- the table

LIE_HALF = dict(half="ok")  # the Lie maps are elementwise and compute in half precision


# Exact rearrangements (hat / vee, transposes, slices): integer tensors give integer results.
_EXACT = {"so3_hat", "so3_vee", "se3_hat", "se3_vee", "se3_inverse", "se3_to_rt", "se3_adjoint",
          "sl3_hat", "sl3_vee", "matrix_to_rotation_6d"}


_LU = {"sl3_log"}  # needs LU: half precision refused by name


def _lie1(name, arg, x, *shape):
    fn = getattr(L, name)
    return Spec(f"lie.{name}", fn, {arg: x},
                {arg: A(*shape, integer_ok=name in _EXACT,
                        half="refuse" if name in _LU else "ok")})


_L = [
    ("so3_hat", "omega", V3, "...", 3), ("so3_vee", "Omega", L.so3_hat(V3), "...", 3, 3),
    ("so3_exp", "omega", V3, "...", 3), ("so3_log", "R", I3, "...", 3, 3),
    ("so3_left_jacobian", "omega", V3, "...", 3), ("so3_right_jacobian", "omega", V3, "...", 3),
    ("so3_left_jacobian_inverse", "omega", V3, "...", 3),
    ("so3_right_jacobian_inverse", "omega", V3, "...", 3),
    ("se3_hat", "xi", V6, "...", 6), ("se3_vee", "Xi", L.se3_hat(V6), "...", 4, 4),
    ("se3_exp", "xi", V6, "...", 6), ("se3_log", "T", I4, "...", 4, 4),
    ("se3_inverse", "T", I4, "...", 4, 4), ("se3_to_rt", "T", I4, "...", 4, 4),
    ("se3_adjoint", "T", I4, "...", 4, 4), ("se3_left_jacobian", "xi", V6, "...", 6),
    ("se3_right_jacobian", "xi", V6, "...", 6), ("se3_left_jacobian_inverse", "xi", V6, "...", 6),
    ("se3_right_jacobian_inverse", "xi", V6, "...", 6),
    ("sl3_hat", "h", V8, "...", 8), ("sl3_vee", "A", L.sl3_hat(V8), "...", 3, 3),
    ("sl3_exp", "h", V8, "...", 8), ("sl3_log", "H", I3, "...", 3, 3),
    ("matrix_to_quaternion", "R", I3, "...", 3, 3), ("quaternion_to_matrix", "q_wxyz", Q, "...", 4),
    ("quaternion_conjugate", "q_wxyz", Q, "...", 4), ("quaternion_to_rotvec", "q_wxyz", Q, "...", 4),
    ("rotvec_to_quaternion", "rotvec", V3, "...", 3), ("rotvec_to_matrix", "rotvec", V3, "...", 3),
    ("matrix_to_rotvec", "R", I3, "...", 3, 3), ("matrix_to_axis_angle", "R", I3, "...", 3, 3),
    ("rotation_6d_to_matrix", "d6", torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=D64), "...", 6),
    ("matrix_to_rotation_6d", "R", I3, "...", 3, 3), ("rotation_angle", "R", I3, "...", 3, 3),
]

_h = LIE_HALF
SPECS: list[Spec] = [_lie1(*row) for row in _L] + [
    Spec("lie.so3_coefficients", L.so3_coefficients, {"theta2": torch.tensor([0.01, 1.0], dtype=D64)},
         {"theta2": A("...", **_h)}),
    Spec("lie.euler_to_matrix", L.euler_to_matrix, {"angles": V3}, {"angles": A("...", 3, **_h)},
         options={"seq": "xyz"}),
    Spec("lie.matrix_to_euler", L.matrix_to_euler, {"R": I3}, {"R": A("...", 3, 3, **_h)},
         options={"seq": "xyz"}),
    Spec("lie.se3_compose", L.se3_compose, {"c_from_b": I4, "b_from_a": I4},
         {"c_from_b": A("...", 4, 4, **_h), "b_from_a": A("...", 4, 4, **_h)}),
    Spec("lie.se3_apply", L.se3_apply, {"b_from_a": I4, "points_a": PTS3},
         {"b_from_a": A("...", 4, 4, **_h), "points_a": A("...", 3, **_h)}),
    Spec("lie.se3_from_rt", L.se3_from_rt, {"R": I3, "t": V3},
         {"R": A("...", 3, 3, **_h), "t": A("...", 3, **_h)}),
    Spec("lie.se3_interpolate", L.se3_interpolate, {"T0": I4, "T1": I4},
         {"T0": A("...", 4, 4, **_h), "T1": A("...", 4, 4, **_h)}, options={"t": 0.5}),
    Spec("lie.sl3_act", L.sl3_act, {"H": I3, "points": PTS2},
         {"H": A("...", 3, 3, **_h), "points": A("...", 2, **_h)}),
    Spec("lie.quaternion_multiply", L.quaternion_multiply, {"q1_wxyz": Q, "q2_wxyz": Q},
         {"q1_wxyz": A("...", 4, **_h), "q2_wxyz": A("...", 4, **_h)}),
    Spec("lie.quaternion_apply", L.quaternion_apply, {"q_wxyz": Q, "points": PTS3},
         {"q_wxyz": A("...", 4, **_h), "points": A("...", 3, **_h)}),
    Spec("lie.quaternion_slerp", L.quaternion_slerp, {"q0_wxyz": Q, "q1_wxyz": Q},
         {"q0_wxyz": A("...", 4, **_h), "q1_wxyz": A("...", 4, **_h)}, options={"t": 0.5}),
    Spec("lie.axis_angle_to_matrix", L.axis_angle_to_matrix,
         {"axis": torch.tensor([0.0, 0, 1], dtype=D64), "angle": torch.tensor(0.3, dtype=D64)},
         {"axis": A("...", 3, **_h), "angle": Arg(None, **_h)}),
    Spec("lie.rotation_angle_between", L.rotation_angle_between, {"R1": I3, "R2": I3},
         {"R1": A("...", 3, 3, **_h), "R2": A("...", 3, 3, **_h)}),
    Spec("lie.geodesic_distance", L.geodesic_distance, {"R1": I3, "R2": I3},
         {"R1": A("...", 3, 3, **_h), "R2": A("...", 3, 3, **_h)}),
    # ------------------------------------------------------------------------- geometry
    Spec("geometry.adjugate", G.adjugate, {"M": I3 * 2}, {"M": A("...", 3, 3)}),
    Spec("geometry.apply_homography", G.apply_homography, {"H": H, "points": p1},
         {"H": A("...", 3, 3), "points": A("...", 2)}),
    Spec("geometry.homography_transfer_error", G.homography_transfer_error,
         {"H": H, "points1": p1, "points2": p2},
         {"H": A("...", 3, 3), "points1": A("...", 2), "points2": A("...", 2)}),
    Spec("geometry.homography_dlt", G.homography_dlt, {"points1": p1, "points2": p2},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True)}, cost=2),
    Spec("geometry.find_homography", G.find_homography, {"points1": p1, "points2": p2},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True)}, cost=2),
    Spec("geometry.find_homography[ransac]", G.find_homography, {"points1": p1, "points2": p2},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True)}, cost=4,
         call=lambda **kw: G.find_homography(**kw, method="ransac", max_iterations=50,
                                             generator=torch.Generator().manual_seed(0))),
    Spec("geometry.decompose_homography", G.decompose_homography, {"H": H, "K1": K},
         {"H": A("...", 3, 3), "K1": A("...", 3, 3)}),
    Spec("geometry.filter_homography_solutions", G.filter_homography_solutions,
         {"points1": p1, "K1": K}, {"points1": A("N", 2), "K1": A("...", 3, 3)},
         call=lambda **kw: G.filter_homography_solutions(G.decompose_homography(H, K), **kw),
         empty_ok=lambda out: bool(out.all())),  # no plane point: every solution is kept
    Spec("geometry.homography_from_plane", G.homography_from_plane,
         {"K1": K, "cam2_from_cam1": T2, "normal": torch.tensor([0, 0, 1.0], dtype=D64)},
         {"K1": A("...", 3, 3), "cam2_from_cam1": A("...", 4, 4), "normal": A("...", 3)},
         options={"distance": 5.0}),
    Spec("geometry.warp_image", G.warp_image, {"image": torch.rand(1, 3, 6, 6, dtype=D64),
                                               "H": I3[None]},
         {"image": A("B", "C", None, None), "H": A("B", 3, 3)},
         options={"height": 6, "width": 6}),
    Spec("geometry.fundamental_8point", G.fundamental_8point, {"points1": x1, "points2": x2},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True)}),
    Spec("geometry.fundamental_7point", G.fundamental_7point,
         {"points1": x1[:7], "points2": x2[:7]},
         {"points1": A("...", 7, 2, finite=True), "points2": A("...", 7, 2, finite=True)}),
    Spec("geometry.find_fundamental", G.find_fundamental, {"points1": x1, "points2": x2},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True)}, cost=2),
    Spec("geometry.sampson_distance", G.sampson_distance, {"F": F, "points1": x1, "points2": x2},
         {"F": A("...", 3, 3), "points1": A("...", 2), "points2": A("...", 2)}),
    Spec("geometry.symmetric_epipolar_distance", G.symmetric_epipolar_distance,
         {"F": F, "points1": x1, "points2": x2},
         {"F": A("...", 3, 3), "points1": A("...", 2), "points2": A("...", 2)}),
    Spec("geometry.epidist", G.epidist, {"F": F, "points1": x1, "points2": x2},
         {"F": A(3, 3), "points1": A("N", 2), "points2": A("M", 2)}),
    Spec("geometry.epipolar_lines", G.epipolar_lines, {"F": F, "points": x1},
         {"F": A("...", 3, 3), "points": A("...", 2)}),
    Spec("geometry.epipoles", G.epipoles, {"F": F}, {"F": A("...", 3, 3)}),
    Spec("geometry.find_essential", G.find_essential, {"points1": x1, "points2": x2, "K1": K},
         {"points1": A("N", 2, finite=True), "points2": A("N", 2, finite=True),
          "K1": A(3, 3, finite=True)}, options={"method": None}, cost=3),
    Spec("geometry.recover_pose", G.recover_pose, {"E": E, "points1": x1, "points2": x2, "K1": K},
         {"E": A(3, 3, finite=True), "points1": A("N", 2, finite=True),
          "points2": A("N", 2, finite=True), "K1": A(3, 3, finite=True)}, cost=2),
    Spec("geometry.decompose_essential", G.decompose_essential, {"E": E},
         {"E": A("...", 3, 3, finite=True)}),
    Spec("geometry.essential_from_fundamental", G.essential_from_fundamental, {"F": F, "K1": K},
         {"F": A("...", 3, 3), "K1": A("...", 3, 3)}),
    Spec("geometry.fundamental_from_essential", G.fundamental_from_essential, {"E": E, "K1": K},
         {"E": A("...", 3, 3), "K1": A("...", 3, 3)}),
    Spec("geometry.essential_from_cameras", G.essential_from_cameras,
         {"cam1_from_world": I4, "cam2_from_world": T2},
         {"cam1_from_world": A("...", 4, 4), "cam2_from_world": A("...", 4, 4)}),
    Spec("geometry.fundamental_from_cameras", G.fundamental_from_cameras,
         {"K1": K, "cam1_from_world": I4, "K2": K, "cam2_from_world": T2},
         {"K1": A("...", 3, 3), "cam1_from_world": A("...", 4, 4), "K2": A("...", 3, 3),
          "cam2_from_world": A("...", 4, 4)}),
    Spec("geometry.solve_pnp", G.solve_pnp, {"points_world": X, "pixels": x2, "K": K},
         {"points_world": A("N", 3, finite=True), "pixels": A("N", 2, finite=True),
          "K": A(3, 3, finite=True)}, cost=3),
    Spec("geometry.solve_pnp[ransac]", G.solve_pnp, {"points_world": X, "pixels": x2, "K": K},
         {"points_world": A("N", 3, finite=True), "pixels": A("N", 2, finite=True),
          "K": A(3, 3, finite=True)}, cost=4,
         call=lambda **kw: G.solve_pnp(**kw, method="ransac", max_iterations=20,
                                       generator=torch.Generator().manual_seed(0))),
    Spec("geometry.epnp", G.epnp, {"points_world": X, "pixels": x2, "K": K},
         {"points_world": A("...", "N", 3, finite=True), "pixels": A("...", "N", 2, finite=True),
          "K": A("...", 3, 3, finite=True)}),
    Spec("geometry.p3p", G.p3p, {"points_world": X[:3], "pixels": x2[:3], "K": K},
         {"points_world": A("...", 3, 3, finite=True, half="ok"),
          "pixels": A("...", 3, 2, finite=True, half="ok"), "K": A(3, 3, finite=True, half="ok")}),
    Spec("geometry.reprojection_errors", G.reprojection_errors,
         {"K": K, "cam_from_world": T2, "points_world": X, "pixels": x2},
         {"K": A("...", 3, 3), "cam_from_world": A("...", 4, 4), "points_world": A("...", 3),
          "pixels": A("...", 2)}),
    Spec("geometry.camera_matrix", G.camera_matrix, {"K": K, "cam_from_world": T2},
         {"K": A("...", 3, 3), "cam_from_world": A("...", 4, 4)}),
    Spec("geometry.project_points", G.project_points, {"C": P[1], "points_world": X},
         {"C": A("...", 3, 4), "points_world": A("...", 3)}),
    Spec("geometry.estimate_camera_matrix", G.estimate_camera_matrix,
         {"points_world": X, "pixels": x2},
         {"points_world": A("N", 3, finite=True), "pixels": A("N", 2, finite=True)}),
    Spec("geometry.decompose_camera_matrix", G.decompose_camera_matrix, {"C": P[1]},
         {"C": A("...", 3, 4)}),
    Spec("geometry.rq3", G.rq3, {"M": K @ T2[:3, :3]}, {"M": A("...", 3, 3)}),
    Spec("geometry.triangulate", G.triangulate, {"cameras": P, "pixels": torch.stack([x1, x2])},
         {"cameras": A("V", 3, 4, finite=True), "pixels": A("V", "N", 2, finite=True)}),
    Spec("geometry.projection_matrices", G.projection_matrices, {"cameras": P},
         {"cameras": A("V", 3, 4)}),
    Spec("geometry.calibrate_camera", G.calibrate_camera, {"K_init": K},
         {"K_init": A(3, 3, finite=True)}, cost=6,
         call=lambda **kw: G.calibrate_camera([BOARD] * 3, VIEWS, height=480, width=640,
                                              config=G.CalibrationConfig(), **kw),
         context=("image_points[0]", "object_points[0]")),
    Spec("geometry.init_intrinsics_zhang", G.init_intrinsics_zhang, {"homographies": HOMS},
         {"homographies": A("V", 3, 3, finite=True)}, options={"height": 480, "width": 640}),
    Spec("geometry.pose_from_homography", G.pose_from_homography, {"K": K, "H": H},
         {"K": A("...", 3, 3), "H": A("...", 3, 3)}),
    Spec("geometry.optimal_new_camera_matrix", G.optimal_new_camera_matrix,
         {"K": K, "distortion": torch.tensor([0.01, 0, 0, 0, 0], dtype=D64)},
         {"K": A(3, 3), "distortion": Arg(None)},
         options={"height": 8, "width": 8, "alpha": 0.5}),
    Spec("geometry.undistort_maps", G.undistort_maps,
         {"K": K, "distortion": torch.tensor([0.01, 0, 0, 0, 0], dtype=D64)},
         {"K": A(3, 3), "distortion": Arg(None)}, options={"height": 8, "width": 8}),
    Spec("geometry.undistort_image", G.undistort_image,
         {"image": torch.rand(3, 8, 8, dtype=D64), "K": K,
          "distortion": torch.tensor([0.01, 0, 0, 0, 0], dtype=D64)},
         {"image": A("...", None, None, None), "K": A(3, 3), "distortion": Arg(None)}),
    Spec("geometry.plucker_join", G.plucker_join, {"p": V3, "q": PTS3[0]},
         {"p": A("...", 3), "q": A("...", 3)}),
    Spec("geometry.plucker_from_point_direction", G.plucker_from_point_direction,
         {"point": V3, "direction": PTS3[0]}, {"point": A("...", 3), "direction": A("...", 3)}),
    Spec("geometry.plucker_closest_points", G.plucker_closest_points, {"L1": LINE, "L2": LINE2},
         {"L1": A("...", 6), "L2": A("...", 6)}),
    Spec("geometry.plucker_intersection", G.plucker_intersection,
         {"L1": LINE, "L2": G.plucker_join(torch.tensor([0.0, 0, 5], dtype=D64),
                                           torch.tensor([0.0, 1, 5], dtype=D64))},
         {"L1": A("...", 6), "L2": A("...", 6)}),
    Spec("geometry.plucker_matrix", G.plucker_matrix, {"L": LINE}, {"L": A("...", 6, **_h)}),
    Spec("geometry.plucker_point_nearest_origin", G.plucker_point_nearest_origin, {"L": LINE},
         {"L": A("...", 6, **_h)}),
    Spec("geometry.project_line", G.project_line, {"K": K, "cam_from_world": I4, "L": LINE},
         {"K": A("...", 3, 3), "cam_from_world": A("...", 4, 4), "L": A("...", 6)}),
    Spec("geometry.project_quadric", G.project_quadric,
         {"K": K, "cam_from_world": T2, "Q": torch.diag(torch.tensor([1.0, 1, 1, -1], dtype=D64))},
         {"K": A("...", 3, 3), "cam_from_world": A("...", 4, 4), "Q": A("...", 4, 4)}),
    Spec("geometry.pixel_rays_plucker", G.pixel_rays_plucker,
         {"K": K, "cam_from_world": I4, "pixels": PTS2},
         {"K": A("...", 3, 3), "cam_from_world": A("...", 4, 4), "pixels": A("...", 2)}),
    Spec("geometry.visjac_p", G.visjac_p, {"K": K, "pixels": PTS2},
         {"K": A(3, 3), "pixels": A("...", 2)}, options={"depth": 2.0}),
    Spec("geometry.visjac_p_normalised", G.visjac_p_normalised, {"xy": PTS2},
         {"xy": A("...", 2, **_h)}, options={"depth": 2.0}),
    Spec("geometry.visjac_p_polar", G.visjac_p_polar, {"phi_r": PTS2 + 0.5},
         {"phi_r": A("...", 2, **_h)}, options={"depth": 2.0}),
    Spec("geometry.visjac_l", G.visjac_l, {"theta_rho": PTS2[0],
                                           "plane": torch.tensor([0.0, 0, 1, -2], dtype=D64)},
         {"theta_rho": A("...", 2), "plane": A("...", 4)}),
    Spec("geometry.visjac_e", G.visjac_e, {"E": torch.tensor([1.0, 0, 0, 0, -0.01], dtype=D64),
                                           "plane": torch.tensor([0.0, 0, 1, -2], dtype=D64)},
         {"E": A(5), "plane": A(4)}),
    Spec("geometry.flowfield", G.flowfield, {"K": K, "velocity": V6},
         {"K": A(3, 3), "velocity": A(6)}, options={"height": 8, "width": 8, "step": 4}),
    Spec("geometry.mkcube", G.mkcube, {"world_from_object": T2},
         {"world_from_object": A(4, 4)}, context=("dtype",)),
    Spec("geometry.mkgrid", G.mkgrid, {"world_from_object": T2},
         {"world_from_object": A(4, 4)}, context=("dtype",)),
    # ------------------------------------------------------------------------- cameras
    Spec("cameras.PinholeCamera", tc.PinholeCamera, {"K": K, "cam_from_world": T2},
         {"K": A("...", 3, 3, finite=True), "cam_from_world": A("...", 4, 4, finite=True)},
         options={"height": 480, "width": 640}),
    Spec("cameras.PinholeCamera[distortion]", tc.PinholeCamera,
         {"K": K, "distortion": torch.zeros(5, dtype=D64)},
         {"K": A("...", 3, 3, finite=True), "distortion": Arg(None, finite=True)},
         options={"height": 480, "width": 640}),
    Spec("cameras.FisheyeCamera", tc.FisheyeCamera,
         {"K": K, "cam_from_world": T2, "distortion": torch.zeros(4, dtype=D64)},
         {"K": A("...", 3, 3, finite=True), "cam_from_world": A("...", 4, 4, finite=True),
          "distortion": Arg(None, finite=True)}, options={"height": 480, "width": 640}),
    Spec("cameras.OrthographicCamera", tc.OrthographicCamera,
         {"K": K * torch.tensor([0.01, 0.01, 1], dtype=D64)[:, None], "cam_from_world": T2},
         {"K": A("...", 3, 3, finite=True), "cam_from_world": A("...", 4, 4, finite=True)},
         options={"height": 480, "width": 640}),
    Spec("cameras.CameraBase.project", tc.CameraBase, {"points_world": PTS3},
         {"points_world": A("...", 3, finite=True)},
         call=lambda points_world: _cam().project(points_world), context=("camera", "cameras")),
    Spec("cameras.CameraBase.project_cam", None, {"points_cam": PTS3},
         {"points_cam": A("...", 3, finite=True)},
         call=lambda points_cam: _cam().project_cam(points_cam), context=("camera", "cameras")),
    Spec("cameras.CameraBase.project_jacobians", None, {"points_world": PTS3},
         {"points_world": A("...", 3, finite=True)},
         call=lambda points_world: _cam().project_jacobians(points_world),
         context=("camera", "cameras")),
    Spec("cameras.CameraBase.unproject", None, {"pixels": PTS2, "depth": torch.ones(5, dtype=D64)},
         {"pixels": A("...", 2, finite=True), "depth": Arg(None, finite=True)},
         call=lambda pixels, depth: _cam().unproject(pixels, depth), context=("camera", "cameras")),
    Spec("cameras.CameraBase.rays", None, {"pixels": PTS2}, {"pixels": A("...", 2, finite=True)},
         call=lambda pixels: _cam().rays(pixels), context=("camera", "cameras")),
    Spec("cameras.CameraBase.at_poses", None, {"cam_from_world": T2},
         {"cam_from_world": A("...", 4, 4, finite=True)},
         call=lambda cam_from_world: _cam().at_poses(cam_from_world),
         context=("camera", "cameras", "K")),
    Spec("cameras.PinholeCamera.look_at", tc.PinholeCamera.look_at,
         {"eye": torch.tensor([0.0, 0, -3], dtype=D64), "at": torch.zeros(3, dtype=D64),
          "up": torch.tensor([0.0, 1, 0], dtype=D64)},
         {"eye": A("...", 3, finite=True), "at": A("...", 3, finite=True),
          "up": A("...", 3, finite=True)}, options={"fov": 40.0, "height": 16, "width": 16},
         aliases=("cam_from_world",)),
    Spec("cameras.look_at_cam_from_world", tc.cameras.look_at_cam_from_world,
         {"eye": torch.tensor([0.0, 0, -3], dtype=D64), "at": torch.zeros(3, dtype=D64),
          "up": torch.tensor([0.0, 1, 0], dtype=D64)},
         {"eye": A("...", 3), "at": A("...", 3), "up": A("...", 3)}),
    Spec("cameras.look_at_view_transform", tc.look_at_view_transform,
         {"dist": torch.tensor([3.0], dtype=D64), "elev": torch.tensor([10.0], dtype=D64),
          "azim": torch.tensor([20.0], dtype=D64)},
         {"dist": Arg(None), "elev": Arg(None), "azim": Arg(None)}),
    Spec("cameras.K_from_fov", tc.cameras.K_from_fov, {"fov_y_deg": torch.tensor(50.0, dtype=D64)},
         {"fov_y_deg": Arg(None, finite=True, **_h)}, options={"height": 8, "width": 8}),
    Spec("cameras.compose_pose_delta", tc.cameras.compose_pose_delta,
         {"init_cam_from_world": T2, "delta": V6},
         {"init_cam_from_world": A("...", 4, 4), "delta": A("...", 6)}),
    Spec("cameras.from_opencv", tc.from_opencv,
         {"K": K, "dist_coeffs": torch.zeros(5, dtype=D64), "R": T2[:3, :3], "t": T2[:3, 3]},
         {"K": A("...", 3, 3, finite=True), "dist_coeffs": Arg(None),
          "R": Arg(None), "t": Arg(None)}, options={"height": 480, "width": 640}),
    Spec("cameras.from_blender", tc.from_blender, {"world_from_cam_blender": torch.linalg.inv(T2)},
         {"world_from_cam_blender": A("...", 4, 4, finite=True)},
         options={"camera_angle_x": 0.7, "height": 16, "width": 16}, aliases=("K",)),
    Spec("cameras.from_pytorch3d", tc.from_pytorch3d,
         {"R": I3[None], "T": torch.tensor([[0.0, 0, 3]], dtype=D64),
          "focal_length": torch.tensor([2.0], dtype=D64),
          "principal_point": torch.zeros(1, 2, dtype=D64)},
         # documented (N, 3, 3) / (N, 3) / (N, 2); unbatched inputs are accepted and broadcast
         {"R": Arg(None), "T": Arg(None), "focal_length": Arg(None),
          "principal_point": Arg(None)}, options={"image_size": (16, 16)},
         aliases=("K", "cam_from_world")),
    # the second camera is built from K (its shape is the constructor's row): the two
    # cameras then disagree in dtype / device
    Spec("cameras.concat_cameras", tc.concat_cameras, {"K": K},
         {"K": Arg(None, label="cameras[1]", kind="module")}, context=("cameras[0]", "cameras"),
         call=lambda K: tc.concat_cameras([_cam(), tc.PinholeCamera(K=K, height=16, width=16)])),
    # ------------------------------------------------------------------------- render
    Spec("render.rasterize_mesh", R.rasterize_mesh, {"verts": TRI_VERTS, "faces": TRI_FACES},
         {"verts": A("...", "V", 3, finite=True), "faces": A("F", 3, kind="index")},
         call=lambda **kw: R.rasterize_mesh(_cam(size=8), **kw), context=("cameras", "camera")),
    Spec("render.rasterize_mesh_screen", R.rasterize_mesh_screen,
         {"pixels": torch.tensor([[[1.0, 1], [7, 1], [4, 7]]], dtype=D64),
          "depth": torch.full((1, 3), 2.0, dtype=D64), "faces": TRI_FACES},
         {"pixels": A("N", "V", 2, finite=True), "depth": A("N", "V", finite=True),
          "faces": A("F", 3, kind="index")}, options={"height": 8, "width": 8}),
    Spec("render.render_mesh", R.render_mesh,
         {"verts": TRI_VERTS, "faces": TRI_FACES, "colors": torch.ones(3, 3, dtype=D64)},
         {"verts": A("...", "V", 3, finite=True), "faces": A("F", 3, kind="index"),
          "colors": A("...", "V", None, finite=True)},
         call=lambda **kw: R.render_mesh(_cam(size=8), **kw), context=("cameras", "camera")),
    Spec("render.render_points", R.render_points,
         {"points": torch.zeros(2, 3, dtype=D64), "colors": torch.ones(2, 3, dtype=D64),
          "opacities": torch.full((2,), 0.5, dtype=D64)},
         {"points": A("...", "P", 3, finite=True), "colors": A("...", "P", None, finite=True),
          "opacities": A("...", "P", finite=True)},
         call=lambda **kw: R.render_points(_cam(size=8), **kw, radius=0.1),
         context=("cameras", "camera"),
         empty_ok=lambda out: bool((out.image == 0).all() and (out.alpha == 0).all())),
    Spec("render.render_points[anisotropic]", R.render_points,
         {"points": torch.zeros(2, 3, dtype=D64), "scales": torch.full((2, 3), 0.1, dtype=D64),
          "rotations": Q.expand(2, 4)},
         {"points": A("...", "P", 3, finite=True), "scales": A("...", "P", 3, finite=True),
          "rotations": A("...", "P", 4, finite=True)},
         call=lambda **kw: R.render_points(_cam(size=8), colors=torch.ones(2, 3, dtype=D64),
                                           **kw), context=("cameras", "camera", "colors")),
    Spec("render.project_gaussians", R.project_gaussians,
         {"points_cam": torch.tensor([[[0.0, 0, 3]]], dtype=D64),
          "cov_cam": 0.01 * I3.expand(1, 1, 3, 3)},
         {"points_cam": A("N", "P", 3), "cov_cam": A("N", "P", 3, 3)},
         call=lambda **kw: R.project_gaussians(_cam(size=8), **kw, znear=0.01, dilation=0.3),
         context=("cameras", "camera")),
    Spec("render.face_normals", R.face_normals, {"verts": TRI_VERTS, "faces": TRI_FACES},
         {"verts": A("...", "V", 3, **_h), "faces": A("F", 3, kind="index")}),
    Spec("render.vertex_normals", R.vertex_normals, {"verts": TRI_VERTS, "faces": TRI_FACES},
         {"verts": A("...", "V", 3, **_h), "faces": A("F", 3, kind="index")},
         empty_ok=lambda out: bool((out == 0).all())),  # no faces: zero normals
    Spec("render.interpolate_face_attributes", R.interpolate_face_attributes,
         {"faces": TRI_FACES, "attributes": torch.ones(3, 2, dtype=D64)},
         {"faces": A("F", 3, kind="index"), "attributes": A("...", "V", None)},
         call=lambda **kw: R.interpolate_face_attributes(FRAGS, **kw),
         context=("fragments", "fragments.bary")),
    Spec("render.hard_blend", R.hard_blend, {"colors": torch.ones(1, 8, 8, 1, 3, dtype=D64)},
         {"colors": A("N", "H", "W", "K", None)}, call=lambda colors: R.hard_blend(colors, FRAGS),
         context=("fragments", "fragments.bary")),
    Spec("render.softmax_blend", R.softmax_blend, {"colors": torch.ones(1, 8, 8, 2, 3, dtype=D64)},
         {"colors": A("N", "H", "W", "K", None)},
         call=lambda colors: R.softmax_blend(colors, SOFT_FRAGS, sigma=1.0),
         context=("fragments", "fragments.bary", "fragments.dist2")),
    Spec("render.sample_texture", R.sample_texture,
         {"faces_uv": TRI_FACES, "uv": torch.tensor([[0.0, 0], [1, 0], [0.5, 1]], dtype=D64),
          "texture": torch.rand(3, 4, 4, dtype=D64)},
         {"faces_uv": A("F", 3, kind="index"), "uv": A("T", 2),
          "texture": A("...", None, None, None)},
         call=lambda **kw: R.sample_texture(FRAGS, **kw), context=("fragments", "fragments.bary")),
    Spec("render.phong_shading", R.phong_shading,
         {"points": torch.zeros(4, 3, dtype=D64),
          "normals": torch.tensor([0.0, 0, -1], dtype=D64).expand(4, 3),
          "albedo": torch.ones(4, 3, dtype=D64),
          "camera_centers": torch.tensor([0.0, 0, -3], dtype=D64)},
         {"points": A("...", 3), "normals": A("...", 3), "albedo": A("...", 3),
          "camera_centers": A("...", 3)},
         call=lambda **kw: R.phong_shading(
             **kw, lights=R.PointLights(torch.tensor([0.0, 0, -3], dtype=D64))),
         context=("lights", "lights.location")),
    Spec("render.PointLights", R.PointLights, {"location": torch.tensor([0.0, 0, -3], dtype=D64)},
         {"location": A("...", 3, **_h)}),
    Spec("render.DirectionalLights", R.DirectionalLights,
         {"direction_to_light": torch.tensor([0.0, 0, -1], dtype=D64)},
         {"direction_to_light": A("...", 3, **_h)}),
    Spec("render.soft_silhouette", R.soft_silhouette, {}, {},
         call=lambda: R.soft_silhouette(SOFT_FRAGS, sigma=1.0)),
    Spec("render.sigma_from_ndc", R.sigma_from_ndc, {}, {},
         call=lambda: R.sigma_from_ndc(1e-4, 8, 8)),
    Spec("render.composite", R.composite,
         {"rgb": torch.rand(4, 5, 3, dtype=D64), "density": torch.rand(4, 5, dtype=D64),
          "t": torch.linspace(1, 2, 5, dtype=D64).expand(4, 5)},
         {"rgb": A("...", "S", 3), "density": A("...", "S"), "t": A("...", "S")},
         options={"near": 1.0, "far": 2.0, "background": 1.0}),
    Spec("render.render_rays", R.render_rays,
         {"origins": torch.zeros(4, 3, dtype=D64),
          "directions": torch.tensor([0.0, 0, 1], dtype=D64).expand(4, 3)},
         {"origins": A("...", 3, finite=True), "directions": A("...", 3, finite=True)},
         call=lambda **kw: R.render_rays(
             lambda x, v: (torch.sigmoid(x), x.norm(dim=-1)), **kw, near=1.0, far=2.0,
             num_samples=4, stratified=False)),
    Spec("render.sample_along_rays", R.sample_along_rays,
         # the numbers are moved to dtype= / device= by design (drawn on the generator's
         # device, then sharded): no agreement case
         {"uniform": torch.rand(4, 5, dtype=D64)}, {"uniform": A(4, 5, half="convert", agree=False)},
         call=lambda uniform: R.sample_along_rays((4,), 1.0, 2.0, 5, stratified=True,
                                                  dtype=D64, device=torch.device("cpu"),
                                                  uniform=uniform)),
    # ------------------------------------------------------------------------- optim
    Spec("optim.levenberg_marquardt", O.levenberg_marquardt,
         {"x0": torch.tensor([[1.0, 0.0]], dtype=D64)},
         {"x0": A("B", None, finite=True, label="params[0]")},
         call=lambda x0: O.levenberg_marquardt(_lm_fn, [x0]), cost=2),
    Spec("optim.bundle_adjust", O.bundle_adjust,
         {"points_world": X, "camera_index": torch.arange(2).repeat_interleave(12),
          "point_index": torch.arange(12).repeat(2), "pixels": BA_PIX},
         {"points_world": A("P", 3, finite=True), "camera_index": A("M", kind="index"),
          "point_index": A("M", kind="index"), "pixels": A("M", 2, finite=True)},
         call=lambda **kw: O.bundle_adjust(BA_CAM, **kw, max_iterations=2),
         context=("cameras", "camera"), cost=4),
    # an se3 block is (B, ..., 4, 4): several poses per problem are a valid block
    Spec("optim.retract", O.retract, {"block": I4[None], "delta": V6[None]},
         {"block": A("...", 4, 4), "delta": A("B", 6)}, options={"manifold": "se3"}),
    # metadata only (no arithmetic on the values): any dtype, and an empty batch, are fine
    Spec("optim.tangent_dim", O.tangent_dim, {"block": I4[None]},
         {"block": A("...", 4, 4, integer_ok=True, half="convert")}, options={"manifold": "se3"},
         empty_ok=lambda out: out == 6),
    Spec("optim.robust_rho", O.robust_rho, {"residual_sq": torch.rand(6, dtype=D64)},
         {"residual_sq": A("...", **_h)}),
    Spec("optim.robust_weights", O.robust_weights, {"residual_sq": torch.rand(6, dtype=D64)},
         {"residual_sq": A("...", **_h)}),
    Spec("optim.get_loss", O.get_loss, {}, {}, call=lambda: O.get_loss("huber", 2.0)),
    # ------------------------------------------------------------------------- scene
    Spec("scene.positional_encoding", S.positional_encoding,
         {"x": PTS3, "weights": torch.ones(4, dtype=D64)},
         # weights (band weights of a module buffer) are converted to x's dtype by design
         {"x": A("...", None, **_h), "weights": A(4, agree=False, half="convert")},
         options={"num_freqs": 4}),
    Spec("scene.c2f_weights", S.c2f_weights, {"progress": torch.tensor(0.3, dtype=D64)},
         {"progress": Arg(None, **_h)}, options={"num_freqs": 4, "start": 0.1, "end": 0.5}),
    Spec("scene.GaussianCloud", S.GaussianCloud,
         {"means": PTS3, "scales": torch.full((5, 3), 0.1, dtype=D64),
          "colors": torch.full((5, 3), 0.5, dtype=D64),
          "opacities": torch.full((5,), 0.5, dtype=D64), "rotations": Q.expand(5, 4)},
         {"means": A("P", 3, finite=True), "scales": Arg(None, finite=True),
          "colors": A("P", 3, finite=True), "opacities": Arg(None, finite=True),
          "rotations": A("P", 4, finite=True)}),
    Spec("scene.foreground_masks", S.foreground_masks, {"images": torch.rand(2, 3, 4, 4, dtype=D64)},
         {"images": A("N", None, "H", "W", **_h)}),
    Spec("scene.carve_visual_hull", S.carve_visual_hull,
         {"masks": torch.ones(2, 8, 8, dtype=torch.bool),
          "images": torch.rand(2, 3, 8, 8, dtype=D64)},
         # the colours of images are converted to the cameras' dtype by design
         {"masks": A("N", "H", "W", kind="mask"),
          "images": A("N", 3, "H", "W", agree=False, half="convert")},
         call=lambda **kw: S.carve_visual_hull(_cam(n=2, size=8), **kw, bounds=(-1.0, 1.0),
                                               resolution=4),
         context=("cameras", "camera")),
    # ------------------------------------------------------------------------- refine
    Spec("refine.umeyama_sim3", RF.umeyama_sim3, {"points_src": X, "points_dst": X * 2 + 1},
         {"points_src": A("N", 3, finite=True), "points_dst": A("N", 3, finite=True)}),
    Spec("refine.align_cameras", RF.align_cameras,
         {"cam_from_world_est": POSES, "cam_from_world_true": POSES},
         {"cam_from_world_est": A("N", 4, 4), "cam_from_world_true": A("N", 4, 4)}),
    Spec("refine.apply_sim3_to_cameras", RF.apply_sim3_to_cameras, {"cam_from_world": POSES},
         {"cam_from_world": A("...", 4, 4)},
         call=lambda cam_from_world: RF.apply_sim3_to_cameras(
             cam_from_world, RF.umeyama_sim3(X, X * 2 + 1)), context=("sim", "sim.R")),
    Spec("refine.pose_errors", RF.pose_errors,
         {"cam_from_world_est": POSES, "cam_from_world_true": POSES},
         {"cam_from_world_est": A("...", 4, 4), "cam_from_world_true": A("...", 4, 4)}),
    Spec("refine.common_rotation", RF.common_rotation,
         {"R_est": POSES[:, :3, :3], "R_true": POSES[:, :3, :3]},
         {"R_est": A("N", 3, 3), "R_true": A("N", 3, 3)}),
    Spec("refine.rotation_error_deg", RF.rotation_error_deg, {"R_a": I3, "R_b": T2[:3, :3]},
         {"R_a": A("...", 3, 3), "R_b": A("...", 3, 3)}),
    Spec("refine.translation_error", RF.translation_error,
         {"cam_from_world_a": I4, "cam_from_world_b": T2},
         {"cam_from_world_a": A("...", 4, 4), "cam_from_world_b": A("...", 4, 4)}),
    Spec("refine.psnr", RF.psnr, {"image": torch.rand(3, 4, 4, dtype=D64),
                                  "reference": torch.rand(3, 4, 4, dtype=D64)},
         {"image": Arg(None), "reference": Arg(None)}),
    Spec("refine.ssim", RF.ssim, {"image": torch.rand(1, 3, 12, 12, dtype=D64),
                                  "reference": torch.rand(1, 3, 12, 12, dtype=D64)},
         {"image": A("B", "C", "H", "W"), "reference": A("B", "C", "H", "W")}),
    Spec("refine.perturb_se3", RF.perturb_se3, {"cam_from_world": POSES},
         {"cam_from_world": A("N", 4, 4, **_h)},
         call=lambda cam_from_world: RF.perturb_se3(cam_from_world, 0.1,
                                                    torch.Generator().manual_seed(0))),
    Spec("refine.perturb_rotation_translation", RF.perturb_rotation_translation,
         {"cam_from_world": POSES}, {"cam_from_world": A("N", 4, 4, **_h)},
         call=lambda cam_from_world: RF.perturb_rotation_translation(
             cam_from_world, 1.0, 0.1, torch.Generator().manual_seed(0))),
    Spec("refine.refinement_cameras", RF.refinement_cameras, {"init_cam_from_world": POSES},
         {"init_cam_from_world": A("N", 4, 4)},
         call=lambda init_cam_from_world: RF.refinement_cameras(_cam(n=3), init_cam_from_world),
         context=("true_cameras", "cameras", "camera", "K"), aliases=("cam_from_world",)),
    Spec("refine.current_poses", RF.current_poses, {}, {},
         call=lambda: RF.current_poses(_cam(n=2))),
]

BY_NAME = {s.name: s for s in SPECS}
assert len(BY_NAME) == len(SPECS), "duplicate spec names"

# ----------------------------------------------------------------------------- not generated

_RESULT = "a result record the library returns (fields only, no validation of its own)"
_CONFIG = ("an option record without tensor arguments; its range checks are in "
           "tests/test_bad_inputs.py (test_range_*) and the module's own tests")
_PATH = ("a reader / writer of files: the input is a path or a file, not a tensor; the hostile "
         "file cases are in tests/io/")
_NO_TENSOR = "takes no tensor argument (numbers, strings or a camera module only)"
_EXC = "an exception class"
_MODULE = ("an nn.Module whose tensors go to forward(); its construction takes sizes only, and "
           "the fields are exercised by tests/scene/")
_TRAIN = "a whole training run / trainer (minutes); its inputs are configs and datasets"

SKIP = {
    "torchcam3d.ShapeError": _EXC,
    "torchcam3d.refine.ConfigError": _EXC,
    "torchcam3d.refine.NonFiniteLossError": _EXC,
    "torchcam3d.set_backend": _NO_TENSOR, "torchcam3d.get_backend": _NO_TENSOR,
    "torchcam3d.native_status": _NO_TENSOR,
    "torchcam3d.from_kornia": "needs a kornia camera object (optional dependency, not installed "
                              "in the test environment)",
    "torchcam3d.cameras.to_opencv": _NO_TENSOR, "torchcam3d.cameras.to_blender": _NO_TENSOR,
    "torchcam3d.cameras.to_pytorch3d": _NO_TENSOR, "torchcam3d.cameras.to_kornia": _NO_TENSOR,
    "torchcam3d.cameras.CameraJacobians": _RESULT,
    "torchcam3d.lie.random_quaternion": _NO_TENSOR, "torchcam3d.lie.random_rotation": _NO_TENSOR,
    "torchcam3d.geometry.chessboard_points": _NO_TENSOR,
    "torchcam3d.geometry.cube_edges": _NO_TENSOR,
    "torchcam3d.geometry.find_chessboard_corners": "an OpenCV wrapper taking an image (numpy or "
                                                   "tensor); tested in tests/geometry/",
    "torchcam3d.optim.RobustLoss": _CONFIG, "torchcam3d.optim.L2Loss": _CONFIG,
    "torchcam3d.optim.HuberLoss": _CONFIG, "torchcam3d.optim.CauchyLoss": _CONFIG,
    "torchcam3d.optim.TukeyLoss": _CONFIG,
    "torchcam3d.geometry.CalibrationConfig": _CONFIG, "torchcam3d.optim.LMConfig": _CONFIG,
    "torchcam3d.optim.BundleAdjustConfig": _CONFIG,
    "torchcam3d.scene.CoarseToFineEncoding": _MODULE, "torchcam3d.scene.NeuralField": _MODULE,
    "torchcam3d.scene.ImageMLP": _MODULE, "torchcam3d.scene.FeatureGrid": _MODULE,
    "torchcam3d.scene.GridField": _MODULE, "torchcam3d.scene.NDCField": _MODULE,
    "torchcam3d.scene.ImageGridField": _MODULE,
    "torchcam3d.refine.load_config": _CONFIG, "torchcam3d.refine.replace_config": _CONFIG,
    "torchcam3d.refine.config_to_dict": _CONFIG, "torchcam3d.refine.pose_lr": _CONFIG,
    "torchcam3d.refine.focal_lr": _CONFIG, "torchcam3d.refine.OptimConfig": _CONFIG,
    "torchcam3d.refine.ProtocolConfig": _CONFIG, "torchcam3d.refine.DataConfig": _CONFIG,
    "torchcam3d.refine.EvalConfig": _CONFIG, "torchcam3d.refine.FieldConfig": _CONFIG,
    "torchcam3d.refine.GaussianConfig": _CONFIG, "torchcam3d.refine.RefineConfig": _CONFIG,
    "torchcam3d.refine.RunConfig": _CONFIG, "torchcam3d.refine.SplatConfig": _CONFIG,
    "torchcam3d.refine.SplatTrainConfig": _CONFIG, "torchcam3d.refine.TrainConfig": _CONFIG,
    "torchcam3d.refine.run_refinement": _TRAIN, "torchcam3d.refine.JointOptimizer": _TRAIN,
}
for _n in ("PnPResult TriangulationResult CalibrationResult CameraMatrixResult EssentialResult "
           "FundamentalResult RecoverPoseResult HomographyDecomposition HomographyResult").split():
    SKIP[f"torchcam3d.geometry.{_n}"] = _RESULT
for _n in "BundleAdjustReport BundleAdjustResult LMReport LMResult".split():
    SKIP[f"torchcam3d.optim.{_n}"] = _RESULT
for _n in "Fragments PointsRender ProjectedGaussians MeshRender VolumeRender".split():
    SKIP[f"torchcam3d.render.{_n}"] = _RESULT
for _n in "RefinementResult Sim3".split():
    SKIP[f"torchcam3d.refine.{_n}"] = _RESULT


def _io_names():
    import torchcam3d.io as io

    return [n for n in io.__all__ if inspect.isfunction(getattr(io, n))
            or inspect.isclass(getattr(io, n))]


for _n in _io_names():
    SKIP[f"torchcam3d.io.{_n}"] = _PATH


def public_callables() -> dict[str, object]:
    """``module.name`` -> object for every function or class in the ``__all__`` of MODULES."""
    out = {}
    for m in MODULES:
        mod = importlib.import_module(m)
        for n in getattr(mod, "__all__", ()):
            obj = getattr(mod, n)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                out[f"{m}.{n}"] = obj
    return out



# ----------------------------------------------------------------------------- known violations
#
# (class, spec, family) -> the bug, for a contract violation that cannot be fixed at once; each
# runs as a strict xfail (tests/test_bad_inputs_generated.py::test_known_violation), so fixing
# one makes it XPASS and the entry must then be removed.  None are left.
KNOWN_VIOLATIONS: dict[tuple[str, str, str], str] = {}
