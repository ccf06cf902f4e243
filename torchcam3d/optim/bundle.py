"""Sparse bundle adjustment of torchcam3d cameras: Levenberg-Marquardt on the Schur complement.

:func:`bundle_adjust` refines camera poses, 3-D points and optionally intrinsics and distortion
(shared across groups of cameras) by minimising the reprojection error

    cost = sum_k rho(|| project(camera[c_k], point[p_k]) - pixels[k] ||^2)

over the observations ``k`` (``rho`` a robust loss of :mod:`torchcam3d.optim.robust` applied to
the squared norm of each observation's 2-D residual; ``rho(s) = s`` for ``loss="l2"``).

* Jacobians are analytic (:mod:`torchcam3d.optim._ba_model`), in the camera modules'
  parameterisation: pose ``cam_from_world <- se3_exp(delta) @ cam_from_world`` with
  ``delta = (rho, omega)``; log-focal; additive principal point and distortion.
* Each iteration solves the damped normal equations by eliminating the 3x3 point blocks
  (:mod:`torchcam3d.optim._schur`): the reduced camera system is factorised densely (Cholesky)
  when small, or solved by block-Jacobi preconditioned conjugate gradients with matrix-free
  products when large.
* Robust losses by iteratively reweighted least squares (each observation's rows of ``J`` and
  ``r`` scaled by ``sqrt(rho'(s))``; Triggs et al. 2000 section 6.8, which for losses with
  ``rho'' <= 0`` such as Huber, Cauchy and Tukey is also the Triggs/Ceres correction).
* Gauge: the poses in ``fix_cameras`` are never touched (bitwise fixed); ``fix_scale=True``
  also fixes one coordinate of the centre of another camera (the first camera not in
  ``fix_cameras``, its coordinate of largest baseline to the fixed camera), which removes the
  remaining scale freedom; that camera is then parameterised by its centre and a left rotation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch

from .. import _native
from .._backend import get_backend
from ..cpu import torch_threads
from ..lie import se3_exp, so3_exp
from ._ba_model import DISTORTION_NAMES, project_observations
from ._ba_setup import Layout, camera_tensors, make_layout, resolve_intrinsic_names, validate
from ._loop import Trial, lm_loop
from ._schur import (
    Linearization,
    SchurPlan,
    camera_sum_matrix,
    gather_columns,
    observation_layout,
    solve_damped,
)
from .robust import CauchyLoss, L2Loss, RobustLoss, get_loss

__all__ = ["BundleAdjustConfig", "BundleAdjustReport", "BundleAdjustResult", "bundle_adjust"]

# below this many observations bundle_adjust runs on one torch thread by default
_SINGLE_THREAD_OBSERVATIONS = 100_000


@dataclass(frozen=True)
class BundleAdjustConfig:
    """Solver settings of :func:`bundle_adjust` (the defaults suit most problems).

    Attributes:
        function_tolerance: stop when an accepted step lowers the cost by less than this
            fraction of the cost.
        gradient_tolerance: stop when ``max |J^T r|`` falls below this fraction of its
            initial value.
        parameter_tolerance: stop when ``|step| <= tol * (|x| + tol)``.
        initial_damping: initial Levenberg-Marquardt ``lambda`` (Marquardt scaling by the
            clamped diagonal of ``J^T J``).
        max_damping_decrease: the largest factor by which an accepted step divides ``lambda``
            (Nielsen's update, ``lambda *= max(1 / this, 1 - (2 rho - 1)^3)`` for a gain ratio
            ``rho``). None: 10 for ``loss="l2"`` (the Gauss-Newton model of a least-squares
            cost is trusted sooner: fewer iterations on BAL-like problems), 3 (Nielsen's
            value) for robust losses, whose reweighted model changes between steps.
        linear_solver: ``"auto"``, ``"dense"`` or ``"cg"`` for the reduced camera system.
        dense_max_size: ``"auto"`` factorises densely up to this many camera-side parameters.
        cg_tolerance: relative residual at which conjugate gradients stop.
        cg_max_iterations: conjugate-gradient iteration cap per LM iteration.
        cg_explicit: the conjugate-gradient solve multiplies by ``S`` assembled as a sparse
            matrix (its camera-pair blocks, as the dense solve builds them) instead of
            recomputing ``S x`` from the observations at every product.
        redescending_warm_start: for a redescending loss (``"tukey"``, whose weight is zero
            beyond its scale), first converge with the Cauchy loss of the same scale and then
            refine with the redescending loss (each stage up to ``max_iterations``). Without
            it, observations whose initial residuals exceed the scale are ignored from the
            start and never come back.
        num_threads: torch threads for the solve (the caller's count is restored after it).
            None: one thread for problems of fewer than 100,000 observations (their
            per-iteration passes over the observations are too small to gain from a second
            thread: on a 2-core CPU the 49-camera problems ran 1.07x faster single-threaded,
            and up to 1.7x when other work shared the cores), the caller's count otherwise.
        verbose: print one line per iteration.
    """

    function_tolerance: float = 1e-6
    gradient_tolerance: float = 1e-10
    parameter_tolerance: float = 1e-8
    initial_damping: float = 1e-4
    max_damping_decrease: float | None = None
    linear_solver: str = "auto"
    dense_max_size: int = 5000
    cg_tolerance: float = 1e-3
    cg_max_iterations: int = 200
    cg_explicit: bool = True
    redescending_warm_start: bool = True
    num_threads: int | None = None
    verbose: bool = False


@dataclass
class BundleAdjustReport:
    """How the solve went.

    Attributes:
        costs: cost after initialisation and after every iteration (a rejected step repeats
            the previous cost); robustified when ``loss`` is not ``"l2"``; of the final loss
            only (not of a warm start).
        iterations: LM iterations run (accepted and rejected steps), warm start included.
        successful_iterations: accepted steps.
        termination: ``"function_tolerance"``, ``"gradient_tolerance"``,
            ``"parameter_tolerance"``, ``"max_iterations"`` or ``"damping_exceeded"``.
        time_s: wall time of the solve in seconds.
        linear_solver: ``"dense"`` or ``"cg"``.
        cg_iterations: total conjugate-gradient iterations (0 for the dense solver).
        num_parameters: free parameters (camera side plus ``3 P``).
        loss: the loss name and scale.
        warm_start_loss: the loss of the warm-start stage (``""`` without one).
        warm_start_iterations: LM iterations of the warm-start stage.
    """

    costs: list[float] = field(default_factory=list)
    iterations: int = 0
    successful_iterations: int = 0
    termination: str = ""
    time_s: float = 0.0
    linear_solver: str = ""
    cg_iterations: int = 0
    num_parameters: int = 0
    loss: str = ""
    warm_start_loss: str = ""
    warm_start_iterations: int = 0


@dataclass
class BundleAdjustResult:
    """Refined cameras and points.

    Attributes:
        cameras: a new camera module of the input's class with the refined
            ``cam_from_world``, ``K`` and ``distortion`` as its initial values (zero residual
            parameters).
        points_world: ``(P, 3)`` refined points (world frame).
        cost: final ``sum_k rho(|r_k|^2)`` in squared pixels; the plain sum of squared
            residuals when ``loss="l2"``, robustified otherwise.
        squared_error: final plain ``sum_k |r_k|^2`` (never robustified), squared pixels.
        rms: ``sqrt(squared_error / (2 M))``, the RMS of the residual coordinates in pixels.
        residuals: ``(M, 2)`` final residuals ``projected - pixels`` in pixels.
        iterations: LM iterations run.
        report: :class:`BundleAdjustReport`.
    """

    cameras: object
    points_world: torch.Tensor
    cost: float
    squared_error: float
    rms: float
    residuals: torch.Tensor
    iterations: int
    report: BundleAdjustReport


@dataclass
class _State:
    T: torch.Tensor  # (N, 4, 4) cam_from_world
    points: torch.Tensor  # (P, 3)
    delta: torch.Tensor  # (G, q) intrinsic residuals
    centre: torch.Tensor | None  # (3,) centre of the scale camera


class _Problem:
    """Observations (sorted by camera), base intrinsics and the layout; evaluates residuals
    and Jacobians in the component-major storage of :mod:`torchcam3d.optim._schur`."""

    def __init__(self, K, dist, camera_index, point_index, pixels, layout: Layout, loss):
        self.fx0, self.fy0 = K[:, 0, 0], K[:, 1, 1]
        self.cx0, self.cy0 = K[:, 0, 2], K[:, 1, 2]
        self.dist0 = dist
        # distortion coefficients in the model: optimised or not zero for some camera
        self.active_distortion = [] if dist is None else [
            j for j, n in enumerate(DISTORTION_NAMES[: dist.shape[-1]])
            if n in layout.names or bool((dist[:, j] != 0).any())
        ]
        self.order = None  # observation order -> sorted by camera (None: already sorted)
        if bool((camera_index[1:] < camera_index[:-1]).any()):
            self.order = torch.argsort(camera_index, stable=True)
            camera_index, point_index = camera_index[self.order], point_index[self.order]
            pixels = pixels[self.order]
        self.camera_index, self.point_index = camera_index.contiguous(), point_index.contiguous()
        self.pixels = pixels.T.contiguous()  # (2, M)
        self.layout = layout
        self.loss: RobustLoss = loss
        self.camera_layout = layout.camera_layout()  # (N, m)
        self.obs_layout = observation_layout(self.camera_layout, camera_index)
        self.camera_sum = camera_sum_matrix(camera_index, layout.num_cameras, pixels.dtype)
        self._flat_index: dict = {}
        self._point_flat: dict = {}  # flat gather indices of the points, per (rows, P)
        ends = torch.cumsum(torch.bincount(camera_index, minlength=layout.num_cameras), 0)
        ends = ends.tolist()
        starts = [0, *ends[:-1]]
        # Jacobian columns that stay zero (fixed poses, the scale camera's fixed coordinate)
        self.zero_columns = [(starts[i], ends[i], slice(0, 6)) for i in layout.fixed_cameras]
        sc = layout.scale_camera
        self.scale_slice = None if sc is None else (starts[sc], ends[sc])
        if sc is not None:
            a = layout.scale_axis
            self.zero_columns.append((starts[sc], ends[sc], slice(a, a + 1)))

    def intrinsics(self, delta: torch.Tensor):
        """Current ``(N, 4)`` ``(fx, fy, cx, cy)`` and ``(N, D)`` distortion (or None)."""
        names = self.layout.names
        d = delta[self.layout.group]  # (N, q)
        col = {n: d[:, j] for j, n in enumerate(names)}
        zero = torch.zeros_like(self.fx0)
        fx = self.fx0 * torch.exp(col.get("focal", zero) + col.get("fx", zero))
        fy = self.fy0 * torch.exp(col.get("focal", zero) + col.get("fy", zero))
        cx = self.cx0 + col.get("cx", zero)
        cy = self.cy0 + col.get("cy", zero)
        dist = self.dist0
        if dist is not None and any(n in DISTORTION_NAMES for n in names):
            dist = dist.clone()
            for j, n in enumerate(DISTORTION_NAMES[: dist.shape[-1]]):
                if n in col:
                    dist[:, j] = dist[:, j] + col[n]
        return torch.stack((fx, fy, cx, cy), dim=-1), dist

    def project(self, state: _State, with_jacobians: bool) -> dict:
        """:func:`~torchcam3d.optim._ba_model.project_observations` of every observation at
        ``state``; by the C kernel ``torchcam3d/_csrc/ba.c`` on the native backend when the
        intrinsics are fixed and the problem is float64 on the CPU."""
        intr, dist = self.intrinsics(state.delta)
        N = state.T.shape[0]
        per_camera = [state.T[:, :3, :3].reshape(N, 9), state.T[:, :3, 3], intr]
        native = self._native_project(per_camera, dist, state.points, with_jacobians)
        if native is not None:
            return native
        if self.active_distortion:
            per_camera.append(dist[:, self.active_distortion])
        table = gather_columns(torch.cat(per_camera, dim=1).T.contiguous(), self.camera_index,
                               self._flat_index)
        R, t, intr_o = table[:9], table[9:12], table[12:16]
        rows = None
        if self.active_distortion:  # coefficients that are zero and stay zero are skipped
            rows = [None] * (max(self.active_distortion) + 1)
            for j, c in enumerate(self.active_distortion):
                rows[c] = table[16 + j]
        X = gather_columns(state.points.T.contiguous(), self.point_index, self._point_flat)
        return project_observations(R, t, X, intr_o, rows, self.layout.names, with_jacobians)

    def _native_project(self, per_camera, dist, points, with_jacobians) -> dict | None:
        """The C kernel's projection (``None`` where the PyTorch kernel runs)."""
        if (self.layout.names or get_backend() != "native" or points.dtype != torch.float64
                or points.device.type != "cpu"):
            return None
        lib = _native.load("ba")
        if lib is None:
            return None
        N, M = per_camera[0].shape[0], self.camera_index.numel()
        cams = points.new_zeros(N, 24)  # R, t, fx fy cx cy, k1 k2 p1 p2 k3 k4 k5 k6
        cams[:, :16] = torch.cat(per_camera, dim=1)
        rational = False
        if dist is not None:
            cams[:, 16:16 + dist.shape[1]] = dist
            rational = dist.shape[1] > 5 and bool((dist[:, 5:] != 0).any())
        points = points.contiguous()
        f64 = dict(dtype=torch.float64)
        pixels, depth, r2 = torch.empty(2, M, **f64), torch.empty(M, **f64), torch.empty(M, **f64)
        Jc = torch.empty(2, 6, M, **f64) if with_jacobians else pixels
        Jp = torch.empty(2, 3, M, **f64) if with_jacobians else pixels
        lib.torchcam3d_ba_project(
            0, M, M, self.camera_index.data_ptr(), self.point_index.data_ptr(), cams.data_ptr(),
            points.data_ptr(), int(rational), int(with_jacobians), pixels.data_ptr(),
            depth.data_ptr(), r2.data_ptr(), Jc.data_ptr(), Jp.data_ptr())
        out = {"pixels": pixels, "depth": depth, "r2": r2}
        if with_jacobians:
            out["camera"], out["point"] = Jc, Jp
        return out

    def evaluate(self, state: _State, with_jacobians: bool):
        """``(r (2, M), cost)`` or, with Jacobians, ``(r, cost, Linearization)``."""
        out = self.project(state, with_jacobians)
        r = out["pixels"] - self.pixels
        s = torch.addcmul(r[0] * r[0], r[1], r[1])
        cost = float(self.loss.rho(s).sum())
        if not with_jacobians:
            return r, cost
        Jc, Jp = out["camera"], out["point"]
        if self.scale_slice is not None:  # centre parameterisation: d pix / d centre = -Jp
            a, b = self.scale_slice
            Jc[:, :3, a:b] = -Jp[:, :, a:b]
        for a, b, cols in self.zero_columns:
            Jc[:, cols, a:b] = 0
        rw = r
        if not isinstance(self.loss, L2Loss):
            w = self.loss.weight(s).sqrt()  # IRLS: sqrt(rho'(s))
            rw, Jc, Jp = r * w, Jc.mul_(w), Jp.mul_(w)
        lin = Linearization(
            rw, Jc, Jp, self.camera_index, self.camera_layout, self.point_index, self.layout.size,
            state.points.shape[0], self.layout.free, self.obs_layout, self.camera_sum,
            self._point_flat,
        )
        return r, cost, lin

    def residuals_in_input_order(self, r: torch.Tensor) -> torch.Tensor:
        """``(2, M)`` sorted residuals -> ``(M, 2)`` in the caller's observation order."""
        r = r.T
        if self.order is None:
            return r.contiguous()
        out = torch.empty_like(r)
        out[self.order] = r
        return out

    def step(self, state: _State, dc: torch.Tensor, dp: torch.Tensor) -> _State:
        lay = self.layout
        N, q = lay.num_cameras, len(lay.names)
        xi = dc[: 6 * N].reshape(N, 6)
        T_new = se3_exp(xi) @ state.T
        centre = state.centre
        if lay.scale_camera is not None:
            s = lay.scale_camera
            R = so3_exp(xi[s, 3:]) @ state.T[s, :3, :3]
            centre = state.centre + xi[s, :3]
            T_new[s, :3, :3] = R
            T_new[s, :3, 3] = -(R @ centre)
        if lay.fixed_cameras:
            keep = torch.zeros(N, dtype=torch.bool, device=dc.device)
            keep[list(lay.fixed_cameras)] = True
            T_new = torch.where(keep[:, None, None], state.T, T_new)
        delta = state.delta + dc[6 * N :].reshape(lay.num_groups, q) if q else state.delta
        return _State(T_new, state.points + dp, delta, centre)


def bundle_adjust(
    cameras,
    points_world: torch.Tensor,
    camera_index: torch.Tensor,
    point_index: torch.Tensor,
    pixels: torch.Tensor,
    *,
    loss: str | RobustLoss = "l2",
    loss_scale: float = 1.0,
    optimize_intrinsics: bool | str | Sequence[str] = False,
    intrinsics_groups: torch.Tensor | str | None = None,
    fix_cameras: Sequence[int] = (0,),
    fix_scale: bool = False,
    max_iterations: int = 100,
    config: BundleAdjustConfig | None = None,
) -> BundleAdjustResult:
    """Sparse bundle adjustment of a batch of pinhole cameras and 3-D points.

    Args:
        cameras: a :class:`~torchcam3d.cameras.PinholeCamera` with ``N`` cameras (Brown-Conrady
            distortion with up to 8 coefficients, or none; zero skew). Its current
            ``cam_from_world``, ``K`` and ``distortion`` are the initial values.
        points_world: ``(P, 3)`` initial points, world frame.
        camera_index: ``(M,)`` integer, the camera of each observation, in ``[0, N)``.
        point_index: ``(M,)`` integer, the point of each observation, in ``[0, P)``.
        pixels: ``(M, 2)`` observed pixels (torchcam3d convention, origin at the image's
            top-left corner).
        loss: ``"l2"`` (alias ``"linear"``), ``"huber"``, ``"cauchy"``, ``"tukey"`` or a
            :class:`~torchcam3d.optim.robust.RobustLoss`, applied to each observation's squared
            residual norm.
        loss_scale: residual norm in pixels where the robust loss starts discounting.
        optimize_intrinsics: False, True (``"focal"``, ``"cx"``, ``"cy"`` and every distortion
            coefficient) or names among ``"focal"`` (one log scale for fx and fy), ``"fx"``,
            ``"fy"``, ``"cx"``, ``"cy"``, ``"principal_point"``, ``"distortion"``, ``"k1"`` ..
            ``"k6"``, ``"p1"``, ``"p2"`` (coefficients the cameras have).
        intrinsics_groups: None (each camera its own intrinsics), ``"all"`` (one set shared
            by all cameras) or ``(N,)`` integer group ids; a group shares one residual on top
            of each camera's initial values.
        fix_cameras: cameras whose pose stays fixed (bitwise); ``()`` leaves the gauge to the
            damping. Their intrinsics follow ``optimize_intrinsics``.
        fix_scale: also fix one centre coordinate of a second camera (needs exactly one camera
            in ``fix_cameras``), making the solution unique.
        max_iterations: LM iteration cap (accepted plus rejected steps).
        config: :class:`BundleAdjustConfig`.

    Returns:
        :class:`BundleAdjustResult`.

    Raises:
        ShapeError: inputs of the wrong shape or mismatched lengths.
        ValueError: indices out of range, non-finite input, a camera that is not fixed and has
            no observations, a point with fewer than 2 observations, bad gauge options.

    Examples:
        >>> from torchcam3d.optim.ba_problems import make_ba_problem, BAProblemConfig
        >>> prob = make_ba_problem(BAProblemConfig(num_cameras=4, num_points=60),
        ...                        generator=torch.Generator().manual_seed(0))
        >>> res = bundle_adjust(prob.initial_cameras(), prob.initial_points,
        ...     prob.camera_index, prob.point_index, prob.pixels, fix_scale=True)
        >>> res.report.termination in ("function_tolerance", "gradient_tolerance",
        ...     "parameter_tolerance")
        True
    """
    options = config or BundleAdjustConfig()
    threads = options.num_threads
    if threads is None:
        threads = 1 if camera_index.numel() < _SINGLE_THREAD_OBSERVATIONS else 0
    elif not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
        raise ValueError(f"num_threads must be None or an integer >= 1, got {threads!r}")
    with torch_threads(threads):
        return _bundle_adjust(cameras, points_world, camera_index, point_index, pixels, loss,
                              loss_scale, optimize_intrinsics, intrinsics_groups, fix_cameras,
                              fix_scale, max_iterations, options)


def _bundle_adjust(cameras, points_world, camera_index, point_index, pixels, loss, loss_scale,
                   optimize_intrinsics, intrinsics_groups, fix_cameras, fix_scale,
                   max_iterations, options):
    t0 = time.perf_counter()
    K, T, dist = camera_tensors(cameras)
    validate(K, T, dist, points_world, camera_index, point_index, pixels)
    if bool((K[:, 0, 1] != 0).any()):
        raise ValueError("bundle_adjust supports zero-skew K only (cameras.K[:, 0, 1] != 0)")
    loss_obj = get_loss("l2" if loss == "linear" else loss, loss_scale)
    names = resolve_intrinsic_names(optimize_intrinsics, 0 if dist is None else dist.shape[-1])
    camera_index, point_index = camera_index.long(), point_index.long()
    P = points_world.shape[0]
    layout = make_layout(
        T, camera_index, point_index, P, names, intrinsics_groups, fix_cameras, fix_scale
    )
    if max_iterations < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    solver = options.linear_solver
    if solver == "auto":
        solver = "dense" if int(layout.free.sum()) <= options.dense_max_size else "cg"
    if solver not in ("dense", "cg"):
        raise ValueError(f"linear_solver must be 'auto', 'dense' or 'cg', got {solver!r}")
    problem = _Problem(K, dist, camera_index, point_index, pixels, layout, loss_obj)
    centre = None
    if layout.scale_camera is not None:
        Ts = T[layout.scale_camera]
        centre = -(Ts[:3, :3].T @ Ts[:3, 3])
    state = _State(T.clone(), points_world.detach().clone(),
                   T.new_zeros(layout.num_groups, len(names)), centre)
    report = BundleAdjustReport(
        linear_solver=solver, num_parameters=int(layout.free.sum()) + 3 * P,
        loss=f"{type(loss_obj).__name__}(scale={loss_obj.scale})",
    )
    if loss_obj.redescending and options.redescending_warm_start:
        warm = BundleAdjustReport()
        problem.loss = CauchyLoss(loss_obj.scale)
        state, _, _ = _levenberg_marquardt(problem, state, solver, max_iterations, options, warm)
        problem.loss = loss_obj
        report.warm_start_loss = f"CauchyLoss(scale={loss_obj.scale})"
        report.warm_start_iterations = warm.iterations
        report.cg_iterations = warm.cg_iterations
    state, r, cost = _levenberg_marquardt(problem, state, solver, max_iterations, options, report)
    report.iterations += report.warm_start_iterations
    report.time_s = time.perf_counter() - t0
    return _result(cameras, problem, state, r, cost, report)


_TERMINATION = {"gradient": "gradient_tolerance", "step": "parameter_tolerance",
                "cost": "function_tolerance", "damping": "damping_exceeded",
                "max_iterations": "max_iterations"}


def _levenberg_marquardt(problem: _Problem, state: _State, solver: str, max_iterations: int,
                         options: BundleAdjustConfig, report: BundleAdjustReport):
    """:func:`~torchcam3d.optim._loop.lm_loop` with the Schur-complement solve as its step;
    returns ``(state, residuals (2, M), cost)``.

    A trial step is evaluated without Jacobians; the Jacobians are computed only at accepted
    points from which the solve goes on.
    """
    lay = problem.layout
    plan = SchurPlan(problem.camera_index, problem.point_index, lay.group,
                     num_points=state.points.shape[0], num_groups=lay.num_groups,
                     num_intrinsics=len(lay.names), dense=solver == "dense",
                     explicit=solver == "cg" and options.cg_explicit)
    r, cost, lin = problem.evaluate(state, True)
    if not math.isfinite(cost):
        raise ValueError(
            "initial residuals are not finite (a point lies in a camera's z = 0 plane?)"
        )
    report.costs.append(cost)

    def linearize(current):
        return problem.evaluate(current[0], True)[2]

    def trial(current, lin, lam):
        st = current[0]
        sol = solve_damped(lin, lam, solver=solver, plan=plan, cg_tolerance=options.cg_tolerance,
                           cg_max_iterations=options.cg_max_iterations)
        if sol is None:
            return None
        dc, dp, n_cg, Jdc = sol
        report.cg_iterations += n_cg
        sums = [(dc * dc).sum() + (dp * dp).sum(),
                (st.points * st.points).sum() + (st.T[:, :3, 3] ** 2).sum()]
        if solver == "dense":
            # an exact solve of (A + lam D) d = -g: the model's decrease |r|^2 - |r + J d|^2
            # is -g.d + lam d.D d (Madsen, Nielsen & Tingleff 2004, eq. 3.9b, for sum r^2)
            sums += [(lin.gc * dc).sum() + (lin.gp * dp).sum(),
                     (lin.Dc * dc * dc).sum() + (lin.Dp * dp * dp).sum()]
        values = torch.stack(sums).tolist()  # one synchronisation
        step_norm, x_norm = math.sqrt(values[0]), math.sqrt(values[1])
        if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance):
            return Trial(current, math.inf, 0.0, small=True)
        new_state = problem.step(st, dc, dp.T)
        new_r, new_cost = problem.evaluate(new_state, False)
        if solver == "dense":
            predicted = lam * values[3] - values[2]
        else:  # inexact (conjugate-gradient) steps: the model's decrease itself
            lin_r = lin.r + Jdc + lin.point_products(dp)
            predicted = float((lin.r * lin.r).sum() - (lin_r * lin_r).sum())
        return Trial((new_state, new_r), new_cost, predicted)

    def callback(it, c, lam, accepted):
        report.costs.append(c)
        if options.verbose:
            print(f"iter {it:3d}  cost {c:.6e}  lambda {lam:.2e}  "
                  f"{'accepted' if accepted else 'rejected'}")

    g0 = _max_abs_gradient(lin)
    out = lm_loop(
        (state, r), cost, linearize, trial, max_iterations=max_iterations,
        tau=options.initial_damping, ftol=options.function_tolerance,
        gtol=options.gradient_tolerance * g0, gradient=_max_abs_gradient,
        accept_ratio=1e-3, max_damping=1e16, callback=callback, lin=lin,
        min_damping_factor=1.0 / _damping_decrease(options, problem.loss),
    )
    report.iterations = out.iterations
    report.successful_iterations += out.accepted
    report.termination = _TERMINATION[out.reason]
    (state, r), cost = out.state, out.cost
    return state, r, cost


def _damping_decrease(options: BundleAdjustConfig, loss: RobustLoss) -> float:
    """The largest factor by which an accepted step divides the damping."""
    if options.max_damping_decrease is not None:
        if not options.max_damping_decrease >= 1:
            raise ValueError("max_damping_decrease must be >= 1, got "
                             f"{options.max_damping_decrease}")
        return float(options.max_damping_decrease)
    return 10.0 if isinstance(loss, L2Loss) else 3.0


def _max_abs_gradient(lin: Linearization) -> float:
    gc, gp = lin.gradient
    return max(float(gc.abs().max()), float(gp.abs().max()))


def _result(cameras, problem: _Problem, state: _State, r, cost, report) -> BundleAdjustResult:
    K0, _, dist0 = camera_tensors(cameras)
    intr, dist = problem.intrinsics(state.delta)
    K = K0.clone()
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = intr.unbind(-1)
    new_cameras = type(cameras)(
        K=K, cam_from_world=state.T, height=cameras.height, width=cameras.width,
        distortion=dist, shared_focal=getattr(cameras, "shared_focal", False),
        pose_frame=getattr(cameras, "pose_frame", "camera"),
        pose_pivot=getattr(cameras, "pose_pivot", None),
    )
    squared_error = float((r * r).sum())
    M = r.shape[1]
    r = problem.residuals_in_input_order(r)
    return BundleAdjustResult(
        cameras=new_cameras, points_world=state.points, cost=cost, squared_error=squared_error,
        rms=math.sqrt(squared_error / (2 * M)), residuals=r.detach(),
        iterations=report.iterations, report=report,
    )
