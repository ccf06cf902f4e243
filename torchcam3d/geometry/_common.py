"""Helpers shared by the estimators: validation, homogeneous coordinates, Hartley
normalisation, and a vectorised RANSAC / LMedS engine."""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from .. import _native
from .._backend import get_backend
from .._checks import (
    ShapeError,
    check_finite,
    check_positive,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
)
from ..cpu import torch_threads
from ..lie._coefficients import host_coefficients
from ..lie._fast import _rot_entries
from ..optim._loop import DenseSystem, Trial, dense_trial, lm_loop

__all__ = [
    "to_homogeneous",
    "from_homogeneous",
    "hartley_normalisation",
    "check_correspondences",
    "check_intrinsics",
    "ransac",
    "RansacOutcome",
    "ROBUST_METHODS",
    "refine_on_host",
    "SPREAD_RATIO",
    "scatter_spectra",
    "well_spread",
    "HostSystem",
    "host_trial",
    "rodrigues_host",
    "without_autograd",
    "single_threaded",
    "SINGLE_THREAD_POINTS",
    "native_geometry",
    "native_errors",
    "native_gram",
]

ROBUST_METHODS = ("ransac", "lmeds")
_PRE = 100  # points of the bail-out pre-test


def native_geometry(*tensors: torch.Tensor) -> ctypes.CDLL | None:
    """The estimators' C kernels (``torchcam3d/_csrc/geometry.c``) when the backend is
    ``"native"``, every tensor is a float64 CPU tensor and the kernels are built; else ``None``
    and the PyTorch kernels run (float32 and other devices always take them)."""
    if get_backend() != "native":
        return None
    if any(t.dtype != torch.float64 or t.device.type != "cpu" for t in tensors):
        return None
    return _native.load("geometry")


#: The score modes of the C error kernels (``geometry.c``): the key of :func:`_score_all`.
_NATIVE_SCORES = {"msac": 1, "ransac": 2}


def native_errors(fn, models: torch.Tensor, cols: tuple, n: int, sel: torch.Tensor | None,
                  method: str | None = None, thr2: float = 0.0) -> torch.Tensor:
    """Squared errors ``(K, M)`` of ``models (K, ...)`` by the C kernel ``fn`` (the
    ``*_errors`` functions of ``geometry.c``) on the point columns ``cols`` (contiguous
    ``(d, n)`` tensors), at the indices ``sel`` or at all ``n`` points; with ``method``
    ("msac" or "ransac") the scores ``(K,)`` of :func:`_score_all` instead, without the error
    matrix."""
    models = models.contiguous()
    cols = [c.contiguous() for c in cols]
    k = models.shape[0]
    if sel is not None:
        sel = sel.contiguous()
    m = n if sel is None else sel.shape[0]
    out = torch.empty(k, m, dtype=torch.float64) if method is None else torch.empty(
        k, dtype=torch.float64)
    fn(k, models.data_ptr(), *(c.data_ptr() for c in cols), n,
       None if sel is None else sel.data_ptr(), m, out.data_ptr(),
       0 if method is None else _NATIVE_SCORES[method], thr2)
    return out


def native_gram(size: int):
    """``(buffer, read)``: a ctypes buffer for a ``(size, size)`` Gram matrix written by a C
    kernel, and ``read()`` that returns a copy of it as a NumPy array (the host-side
    refinements' normal equations)."""
    buf = (ctypes.c_double * (size * size))()
    view = np.ctypeslib.as_array(buf).reshape(size, size)

    def read() -> np.ndarray:
        return view.copy()

    return buf, read


def to_homogeneous(x: torch.Tensor) -> torch.Tensor:
    """Append a one: ``(..., D) -> (..., D + 1)``.

    Examples:
        >>> to_homogeneous(torch.tensor([2.0, 3.0])).tolist()
        [2.0, 3.0, 1.0]
    """
    return torch.cat([x, torch.ones_like(x[..., :1])], dim=-1)


def from_homogeneous(x: torch.Tensor) -> torch.Tensor:
    """Divide by the last coordinate: ``(..., D + 1) -> (..., D)``.

    Points at infinity (last coordinate exactly zero) give inf/NaN; callers that can meet them
    mask them first.

    Examples:
        >>> from_homogeneous(torch.tensor([4.0, 6.0, 2.0])).tolist()
        [2.0, 3.0]
    """
    return x[..., :-1] / x[..., -1:]


def hartley_normalisation(points: torch.Tensor) -> torch.Tensor:
    """Similarity ``T (..., 3, 3)`` moving ``points (..., N, 2)`` to zero mean, mean norm sqrt(2).

    Hartley, "In defense of the eight-point algorithm", PAMI 1997.  The transform is
    differentiable in the points.

    Raises:
        ValueError: if all points coincide.
    """
    mean = points.mean(-2)  # (..., 2)
    dist = (points - mean.unsqueeze(-2)).norm(dim=-1).mean(-1)  # (...)
    if bool((dist <= 0).any()):
        raise ValueError("all points coincide; cannot normalise them")
    s = (math.sqrt(2.0) / dist)[..., None, None]
    eye, last = _similarity_template(points.dtype, points.device)
    batch = mean.shape[:-1]
    top = torch.cat([eye.expand(*batch, 2, 2), mean.neg().unsqueeze(-1)], -1) * s  # (..., 2, 3)
    return torch.cat([top, last.expand(*batch, 1, 3)], -2)


@functools.lru_cache(maxsize=8)
def _similarity_template(dtype: torch.dtype, device: torch.device):
    """The constant parts of :func:`hartley_normalisation`'s similarity: ``I_2`` and the last
    row ``(0, 0, 1)``."""
    return (torch.eye(2, dtype=dtype, device=device),
            torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device))


def _collinear(points: torch.Tensor, rtol: float) -> torch.Tensor:
    centred = points - points.mean(-2, keepdim=True)
    sv = torch.linalg.svdvals(centred)  # (..., 2)
    return sv[..., 1] <= rtol * sv[..., 0]


def check_correspondences(
    points1: torch.Tensor,
    points2: torch.Tensor,
    minimum: int,
    names: tuple[str, str] = ("points1", "points2"),
    *,
    check_collinear: bool = True,
    batched: bool = True,
) -> int:
    """Validate two ``(..., N, 2)`` point sets; return ``N``.

    Raises:
        ShapeError: wrong or mismatched shapes.
        ValueError: fewer than ``minimum`` points, non-finite values, all points collinear.
    """
    spec = ("...", "N", 2) if batched else ("N", 2)
    n1 = check_shape(points1, spec, names[0])["N"]
    n2 = check_shape(points2, spec, names[1])["N"]
    if points1.shape != points2.shape:
        raise ShapeError(
            f"{names[0]} and {names[1]} must have the same shape, got "
            f"{tuple(points1.shape)} and {tuple(points2.shape)}"
        )
    check_same_device_dtype((names[0], points1), (names[1], points2))
    check_supported_float(points1, names[0])
    if n1 < minimum or n2 < minimum:
        raise ValueError(f"{names[0]} and {names[1]}: need at least {minimum} correspondences, "
                         f"got {n1}")
    if points1.dim() == 2 and _spread_out(points1, points2):
        return n1
    check_finite(points1, names[0])
    check_finite(points2, names[1])
    if check_collinear:
        rtol = 1e3 * torch.finfo(points1.dtype).eps
        for p, nm in ((points1, names[0]), (points2, names[1])):
            if bool(_collinear(p, rtol).any()):
                raise ValueError(f"all points of {nm} are collinear (degenerate configuration)")
    return n1


#: The quick degeneracy test's bound: a scatter matrix is well spread when its smallest
#: eigenvalue exceeds this fraction of its largest (:func:`scatter_spectra`).
SPREAD_RATIO = 1e-6


def scatter_spectra(points: torch.Tensor) -> np.ndarray | None:
    """Eigenvalues ``(..., D)`` (ascending) of the float64 scatter matrices of point sets
    ``(..., N, D)``: one matmul and one read.  ``None`` when a scatter matrix is not finite
    (the points hold NaN or infinity, or overflow).  The quick pre-tests of the estimators'
    input checks: a smallest eigenvalue above ``SPREAD_RATIO = 1e-6`` of the largest puts the
    singular values of the centred points within a factor ``1e3`` of each other, far inside
    the exact collinearity / coplanarity tests whatever the scatter matrix's rounding."""
    lib = native_geometry(points) if points.dim() == 2 and points.shape[-1] <= 3 else None
    if lib is not None:  # the scatter matrix in one C call
        p = points.detach().contiguous()
        G = torch.empty(p.shape[1], p.shape[1], dtype=torch.float64)
        lib.torchcam3d_scatter(p.shape[0], p.shape[1], p.data_ptr(), G.data_ptr())
        G = G.numpy()
    else:
        p = points.detach().to(torch.float64)
        c = p - p.mean(-2, keepdim=True)
        G = (c.transpose(-1, -2) @ c).cpu().numpy()
    if not np.isfinite(G).all():
        return None
    return np.linalg.eigvalsh(G)


def well_spread(points: torch.Tensor) -> bool:
    """Sufficient test that point sets ``(..., N, D)`` are finite and far from degenerate
    (:func:`scatter_spectra`); ``False`` leaves the verdict to the exact checks.  One
    ``(N, 2)`` set with the native kernels: the C scatter matrix and its eigenvalues in closed
    form (a few microseconds instead of the tens that a NumPy eigensolver call costs)."""
    lib = native_geometry(points) if points.dim() == 2 and points.shape[-1] == 2 else None
    if lib is not None:
        p = points.detach().contiguous()
        G = (ctypes.c_double * 4)()
        lib.torchcam3d_scatter(p.shape[0], 2, p.data_ptr(), G)
        return _well_conditioned_2x2(G[0], G[1], G[3])
    ev = scatter_spectra(points)
    return ev is not None and bool((ev[..., 0] > SPREAD_RATIO * ev[..., -1]).all())


def _well_conditioned_2x2(a: float, b: float, c: float) -> bool:
    """:func:`well_spread`'s test on the symmetric ``[[a, b], [b, c]]``: finite, and its
    smallest eigenvalue above :data:`SPREAD_RATIO` of its largest (``lo = det / hi``, free of the
    cancellation of ``tr / 2 - disc``)."""
    half, det = 0.5 * (a + c), a * c - b * b
    if not (math.isfinite(half) and math.isfinite(det)):
        return False
    hi = half + math.sqrt(max(half * half - det, 0.0))
    return hi > 0 and det / hi > SPREAD_RATIO * hi


def _spread_out(points1: torch.Tensor, points2: torch.Tensor) -> bool:
    """:func:`well_spread` for two ``(N, 2)`` point sets at once (one set at a time with the
    native kernels)."""
    if native_geometry(points1) is not None:
        return well_spread(points1) and well_spread(points2)
    return well_spread(torch.stack([points1, points2]))


def check_intrinsics(K: torch.Tensor, name: str = "K", like: tuple[str, torch.Tensor] | None = None,
                     batch: bool = False) -> None:
    """Validate a ``(3, 3)`` (``(..., 3, 3)`` with ``batch``) intrinsic matrix.

    Raises:
        ShapeError: wrong shape. TypeError: not float32 / float64.
        ValueError: another dtype / device than ``like = (name, tensor)``, non-finite entries,
            a focal length ``K[0, 0]`` / ``K[1, 1]`` that is not positive, a singular ``K``.
    """
    check_shape(K, ("...", 3, 3) if batch else (3, 3), name)
    if like is not None:
        check_same_device_dtype(like, (name, K))
    check_supported_float(K, name)
    if K.dim() == 2:  # one read: finite, positive focal lengths, K[2, 2] != 0
        k = K.detach().tolist()
        if (all(math.isfinite(v) for row in k for v in row) and k[0][0] > 0 and k[1][1] > 0
                and k[2][2] != 0):
            return
    check_finite(K, name)
    check_positive(K[..., 0, 0].detach(), f"the focal length {name}[0, 0]")
    check_positive(K[..., 1, 1].detach(), f"the focal length {name}[1, 1]")
    if bool((K[..., 2, 2].detach() == 0).any()):
        raise ValueError(f"{name}[2, 2] is zero; {name} must be [[fx, s, cx], [0, fy, cy], "
                         "[0, 0, 1]]")


def _normal_tensors(out):
    """Clones (outside inference mode: ordinary tensors) of the tensors of a result dataclass,
    tuple or tensor."""
    if isinstance(out, torch.Tensor):
        return out.clone()
    if isinstance(out, tuple):
        return tuple(_normal_tensors(o) for o in out)
    if dataclasses.is_dataclass(out):
        return dataclasses.replace(out, **{
            f.name: _normal_tensors(getattr(out, f.name)) for f in dataclasses.fields(out)
            if isinstance(getattr(out, f.name), torch.Tensor | tuple)})
    return out


def without_autograd(fn):
    """Run the estimator ``fn`` under :func:`torch.inference_mode` when no gradient can be
    recorded (grad mode off, or no tensor argument that requires grad): the robust
    estimators are bound by the number of small tensor operations, and inference mode makes
    each one cheaper (no version counters or autograd metadata).  The tensors of the result
    are cloned outside inference mode, so callers get ordinary tensors."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if torch.is_inference_mode_enabled() or (torch.is_grad_enabled() and any(
                isinstance(a, torch.Tensor) and a.requires_grad
                for a in (*args, *kwargs.values()))):
            return fn(*args, **kwargs)
        with torch.inference_mode():
            out = fn(*args, **kwargs)
        return _normal_tensors(out)

    return wrapper


SINGLE_THREAD_POINTS = 20000


def single_threaded(fn):
    """Run the estimator ``fn`` with one torch thread (restored afterwards) when its first
    argument is a CPU tensor of at most :data:`SINGLE_THREAD_POINTS` rows (points): the
    robust estimators issue hundreds of small tensor operations whose parallel regions cost
    more in thread wake-ups than they save (measured: 20-25 % less CPU and wall time on 2,000
    correspondences with two threads).  Larger problems keep the caller's thread count."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        x = args[0] if args else None
        if (torch.get_num_threads() == 1 or not isinstance(x, torch.Tensor) or x.dim() < 2
                or x.device.type != "cpu" or x.shape[-2] > SINGLE_THREAD_POINTS):
            return fn(*args, **kwargs)
        with torch_threads(1):
            return fn(*args, **kwargs)

    return wrapper


@dataclass
class RansacOutcome:
    """Best model of a robust search, its inlier mask ``(N,)`` and the number of hypotheses."""

    model: torch.Tensor
    inliers: torch.Tensor
    errors: torch.Tensor
    iterations: int


def _sample(
    n: int, s: int, k: int, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    if n <= 256:
        idx = torch.rand(k, n, generator=generator).argsort(-1)[:, :s]
        return idx, torch.ones(k, dtype=torch.bool)
    idx = torch.randint(0, n, (k, s), generator=generator)
    srt = idx.sort(-1).values
    ok = (srt[:, 1:] != srt[:, :-1]).all(-1)
    return idx, ok


def _required_iterations(inlier_ratio: float, s: int, confidence: float, cap: int) -> int:
    # Fischler & Bolles 1981: k = log(1 - p) / log(1 - w^s).
    w_s = inlier_ratio**s
    if w_s <= 0.0:
        return cap
    if w_s >= 1.0:
        return 1
    return min(cap, max(1, math.ceil(math.log(1.0 - confidence) / math.log1p(-w_s))))


def _score(err: torch.Tensor, method: str, thr2: float, n: int) -> float:
    """The score of :func:`_score_all` for one model's errors ``(N,)``, in float64 (one
    read)."""
    return float(_score_all(err[None].to(torch.float64), lambda m, _: m, method, thr2, n)[0])


def _finite_errors(err: torch.Tensor) -> torch.Tensor:
    """NaN and -inf errors (points a model cannot map) as ``inf``: never inliers."""
    inf = float("inf")
    return torch.nan_to_num(err, nan=inf, posinf=inf, neginf=inf)


def _score_all(models, error_fn, method, thr2, n, budget=1 << 16, errors=None):
    """Scores ``(K,)`` (higher is better) of all models on all points, in groups of models
    whose ``(k, N)`` error matrices stay cache-sized (the large temporaries of one
    ``(K, N)`` evaluation cost more in memory traffic than in arithmetic).  ``errors``: a
    list that receives the ``(k, N)`` error matrix of each group."""
    step = max(1, budget // max(n, 1))
    keys = []
    for i in range(0, models.shape[0], step):
        err = error_fn(models[i : i + step], None)
        if errors is not None:
            errors.append(err)
        if method == "msac":  # truncated quadratic cost (Torr & Zisserman 2000); NaN -> thr2
            keys.append(-err.clamp(max=thr2).nan_to_num_(thr2).sum(-1))
        elif method == "ransac":  # lexicographic: inlier count, then the inliers' total error
            inl = err <= thr2  # NaN and inf are never inliers
            tie = torch.where(inl, err, torch.zeros_like(err)).sum(-1)
            keys.append(inl.sum(-1).to(err.dtype) * (1 + thr2 * n) - tie)
        else:
            keys.append(-_finite_errors(err).median(-1).values)
    return torch.cat(keys)


def _pretest(models, error_fn, n, thr2, ratio, generator):
    """Bail-out pre-test (Capel, BMVC 2005): score the models on a random subset of the
    points and keep those whose subset inlier count is within 3 sigma of the expected count of
    the best model so far (inlier ratio ``ratio``), or, before any best model exists, of the
    best subset count among these models."""
    sub = torch.randint(0, n, (_PRE,), generator=generator).to(models.device)
    cnt = (error_fn(models, sub) <= thr2).sum(-1).to(torch.float64)
    w = float(cnt.max()) / _PRE if ratio is None else ratio
    keep = cnt >= w * _PRE - 3.0 * math.sqrt(_PRE * w * (1 - w)) - 1
    return models[keep]


def _local_optimisation(best, local_fit, error_fn, method, thr2, n, min_inliers, steps=4,
                        score_fn=None):
    score, model, err = best
    for _ in range(steps):
        if method != "lmeds":
            mask = err <= thr2
        else:
            med = float(err.median())
            sigma = 2.5 * 1.4826 * (1 + 5.0 / max(n - min_inliers + 1, 1)) * math.sqrt(med)
            mask = err <= sigma * sigma
        if int(mask.count_nonzero()) < min_inliers:
            break
        cand = local_fit(mask)
        if not bool(torch.isfinite(cand).all()):
            break
        cerr = _finite_errors(error_fn(cand[None], None)[0])
        if score_fn is not None and method != "lmeds":
            cscore = float(score_fn(cand[None], method, thr2)[0])
        else:
            cscore = _score(cerr, method, thr2, n)
        if cscore <= score:
            break
        score, model, err = cscore, cand, cerr
    return score, model, err


def ransac(
    solver: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    error_fn: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor],
    n: int,
    sample_size: int,
    *,
    method: str,
    threshold: float,
    confidence: float,
    max_iterations: int,
    generator: torch.Generator | None,
    local_fit: Callable[[torch.Tensor], torch.Tensor] | None = None,
    min_inliers: int | None = None,
    chunk: int = 64,
    score: str = "count",
    first_chunk: int | None = None,
    local_steps: int = 4,
    local_on: str = "best",
    score_fn: Callable[[torch.Tensor, str, float], torch.Tensor] | None = None,
) -> RansacOutcome:
    """Vectorised hypothesise-and-verify.

    Args:
        solver: ``solver(idx (K, s)) -> (models (K', ...), valid (K',))``; may return several
            models per sample (the solver flattens them).
        error_fn: ``error_fn(models (K', ...), sel) -> (K', N')`` squared errors (pixels^2) on
            the points indexed by ``sel`` (an index tensor, or ``None`` for all ``N``).
        n: number of correspondences; sample_size: minimal sample size ``s``.
        method: "ransac" (maximise the inlier count, ties broken by the inlier error) or
            "lmeds" (minimise the median squared error).
        threshold: inlier threshold in pixels (RANSAC).
        confidence: probability that one all-inlier sample is drawn (adaptive stop).
        max_iterations: cap on the number of samples.
        generator: CPU ``torch.Generator`` for reproducible samples.
        local_fit: optional ``local_fit(inlier_mask (N,)) -> model``, a non-minimal fit run
            whenever a new best hypothesis appears (LO-RANSAC, Chum, Matas & Kittler 2003):
            the refit model replaces the hypothesis when it scores better, repeatedly.
        min_inliers: smallest inlier set ``local_fit`` accepts (default: ``sample_size + 1``).
        score: RANSAC's model score: "count" (the inlier count, ties broken by the inliers'
            total error) or "msac" (the truncated quadratic cost ``sum min(e, threshold^2)``
            of all points, lower is better; Torr & Zisserman 2000, as COLMAP's LO-RANSAC).
        chunk: samples per round after the first; first_chunk: samples of the first round
            (default ``max(chunk // 2, 16)``).  Each round costs the solver's fixed number of
            tensor operations: a first round that covers the usual adaptive count saves one.
        local_steps: most refits of one local optimisation (each kept only if it scores
            better).
        local_on: when the local optimisation runs: "best" (a hypothesis beats the best
            model so far, local optimisations included) or "sample" (it beats the best
            minimal-sample hypothesis so far: more local optimisations, each from a better
            sample; the pre-test then compares with that hypothesis' inlier ratio).
        score_fn: optional ``score_fn(models (K', ...), method, thr2) -> (K',)``, the scores
            of :func:`_score_all` for ``method`` "msac" or "ransac" computed without the
            error matrix (a fused kernel); the best model's errors are then computed again.

    Returns:
        :class:`RansacOutcome`.  LMedS inliers use OpenCV's robust threshold
        ``2.5 * 1.4826 * (1 + 5 / (N - s)) * sqrt(median)``.
    """
    if method not in ROBUST_METHODS:
        raise ValueError(f"robust method must be one of {ROBUST_METHODS}, got {method!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    if method == "ransac" and not threshold > 0:
        raise ValueError(f"threshold must be positive (pixels), got {threshold}")
    if local_on not in ("best", "sample"):
        raise ValueError(f"local_on must be 'best' or 'sample', got {local_on!r}")
    if score not in ("count", "msac"):
        raise ValueError(f"score must be 'count' or 'msac', got {score!r}")
    thr2 = float(threshold) ** 2
    key_method = "msac" if method == "ransac" and score == "msac" else method
    first = max(chunk // 2, 16) if first_chunk is None else max(1, int(first_chunk))
    required = max_iterations
    if method == "lmeds":  # OpenCV assumes at most 50 % outliers for LMedS
        required = _required_iterations(0.5, sample_size, confidence, max_iterations)
    best = None  # (score, model, errors)
    best_ratio = 0.0
    raw_best = -math.inf  # best score of a minimal-sample hypothesis (local_on="sample")
    raw_ratio = None
    done = 0
    while done < required:
        k = min(chunk if done else first, required - done)
        idx, ok = _sample(n, sample_size, k, generator)
        models, valid = solver(idx)
        per = models.shape[0] // k
        valid = valid & ok.to(valid.device).repeat_interleave(per)
        done += k
        if not bool(valid.any()):
            continue
        models = models[valid]
        if method == "ransac" and n >= 4 * _PRE and models.shape[0] > 1:
            ref = raw_ratio if local_on == "sample" else (best_ratio if best else None)
            models = _pretest(models, error_fn, n, thr2, ref, generator)
            if models.shape[0] == 0:
                continue
        groups: list = []
        if score_fn is not None and key_method != "lmeds":
            key = score_fn(models, key_method, thr2)
        else:
            key = _score_all(models, error_fn, key_method, thr2, n, errors=groups)
        j = int(key.argmax())
        score = float(key[j])
        new_raw = local_on == "sample" and score > raw_best
        if best is None or score > best[0] or new_raw:
            if groups:
                size = groups[0].shape[0]
                err = _finite_errors(groups[j // size][j % size])
            else:
                err = _finite_errors(error_fn(models[j:j + 1], None)[0])
            cand = (score, models[j], err)
            if new_raw:
                raw_best = score
                if method == "ransac":
                    raw_ratio = float((err <= thr2).count_nonzero()) / n
            if local_fit is not None:
                cand = _local_optimisation(
                    cand, local_fit, error_fn, key_method, thr2, n, min_inliers or sample_size + 1,
                    local_steps, score_fn,
                )
            if best is not None and not cand[0] > best[0]:
                continue
            best = cand
            if method == "ransac":
                ratio = float((best[2] <= thr2).count_nonzero()) / n
                best_ratio = ratio
                required = min(
                    required, _required_iterations(ratio, sample_size, confidence, max_iterations)
                )
    if best is None:
        raise ValueError("every minimal sample was degenerate; the data do not determine a model")
    _, model, err = best
    if method == "ransac":
        inliers = err <= thr2
    else:
        med = float(err.median())
        sigma = 2.5 * 1.4826 * (1 + 5.0 / max(n - sample_size, 1)) * math.sqrt(med)
        inliers = err <= sigma * sigma
    return RansacOutcome(model=model, inliers=inliers, errors=err, iterations=done)


def rodrigues_host(w: list) -> list:
    """Rodrigues' ``exp(hat(w))`` of a rotation vector given as a list, as nested lists (host
    floats): the update of the dedicated refinements (:func:`refine_on_host`), whose
    3-vectors are on the host already (one ``tolist`` per step).  The formula and coefficients
    of :func:`so3_exp`'s kernels (:mod:`torchcam3d.lie._fast`,
    :mod:`torchcam3d.lie._coefficients`) on floats."""
    x, y, z = w
    t2 = x * x + y * y + z * z
    a, b = host_coefficients("A B", t2)
    r = _rot_entries(x, y, z, a, b, t2)
    return [list(r[0:3]), list(r[3:6]), list(r[6:9])]


@dataclass
class HostSystem:
    """Normal equations ``A s = -g`` of a small dense problem held on the host (NumPy), the
    host counterpart of :class:`torchcam3d.optim._loop.DenseSystem` for the one-model
    refinements, whose 6x6 / 8x8 systems cost more in tensor operations than in arithmetic:
    Marquardt's scale ``diag(A)`` floored at ``1e-9`` of its largest entry, as
    :func:`torchcam3d.optim._loop.damping_scale` (the test suite compares the two)."""

    A: np.ndarray
    g: np.ndarray
    scale: np.ndarray

    @classmethod
    def of(cls, A, g) -> HostSystem:
        A, g = np.asarray(A, dtype=np.float64), np.asarray(g, dtype=np.float64)
        diag = A.diagonal()
        floor = max(float(diag.max()), np.finfo(np.float64).tiny) * 1e-9
        return cls(A, g, np.maximum(diag, floor))


def host_trial(state, lin: HostSystem, mu: float, retract, step_tolerance: float | None = None):
    """:func:`torchcam3d.optim._loop.dense_trial` for a :class:`HostSystem`: the damped step
    ``(A + mu diag(scale)) s = -g`` solved on the host, the predicted decrease ``0.5 s . (mu
    diag(scale) s - g)``; ``retract(state, step_list, None) -> (new_state, new_cost)``.
    ``None`` when the damped matrix is singular or the step not finite."""
    Ad = lin.A + np.diag(mu * lin.scale)
    try:
        s = np.linalg.solve(Ad, -lin.g)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(s).all():
        return None
    predicted = 0.5 * float(s @ (mu * lin.scale * s - lin.g))
    d = s.tolist()
    if step_tolerance is not None and max(abs(v) for v in d) <= step_tolerance:
        return Trial(state, math.inf, predicted, small=True)
    new_state, new_cost = retract(state, d, None)
    return Trial(new_state, new_cost, predicted)


def refine_on_host(state, cost: float, linearize, retract, max_iterations: int, ftol: float,
                   step_tolerance: float | None = None, tau: float = 1e-4):
    """The dedicated refinements of this package (PnP pose, homography, fundamental matrix) on
    the library's one Levenberg-Marquardt loop, :func:`torchcam3d.optim._loop.lm_loop`, with
    dense steps (:func:`torchcam3d.optim._loop.dense_trial`).

    ``linearize(state) -> (A, g)``, the normal equations of the cost ``0.5 ||r||^2`` (``g = J^T
    r``), as tensors, or as host arrays / nested lists (then the damped steps are solved on
    the host, :func:`host_trial`, and ``retract`` gets ``None`` for the step tensor);
    ``retract(state, step_list, step_tensor) -> (state, cost)``.  Starts nearly undamped
    (``mu = tau = 1e-4`` times Marquardt's diagonal; ill-conditioned problems pass a smaller
    ``tau``, whose first steps the damping would otherwise shorten); stops when an accepted
    step lowers the cost by less than ``ftol`` (relative), when a rejected one raises it by no
    more than that (converged up to rounding), when no damped step lowers it (``mu > 1e8``),
    when a step's largest entry is at most ``step_tolerance``, or after ``max_iterations``
    steps.  Returns the final state and the number of steps tried.
    """
    def system(st):
        A, g = linearize(st)
        return DenseSystem.of(A, g) if isinstance(A, torch.Tensor) else HostSystem.of(A, g)

    def trial(st, lin, mu):
        if isinstance(lin, HostSystem):
            return host_trial(st, lin, mu, retract, step_tolerance)
        return dense_trial(st, lin, mu, retract, step_tolerance)

    out = lm_loop(
        state, cost, system, trial,
        max_iterations=max_iterations, tau=tau, ftol=ftol, accept_ratio=0.0, max_damping=1e8,
        rounding=ftol,
    )
    return out.state, out.iterations
