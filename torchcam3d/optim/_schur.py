"""Sparse normal equations of bundle adjustment and their Schur complement on the point blocks.

Layout. The *camera side* holds every parameter that is not a point: the poses (6 per camera,
at ``[6 i, 6 i + 6)``) followed by the intrinsics of each group (``q`` per group). Observation
``k`` depends on the ``m = 6 + q`` camera-side parameters of its camera (their indices: that
camera's row of the ``(N, m)`` layout) and on the 3 coordinates of point ``point_index[k]``.
Fixed parameters keep their slots; their Jacobian columns are zero and the solvers return
exactly zero for them.

Storage is *component-major*: residuals ``(2, M)``, camera Jacobians ``(2, m, M)``, point
Jacobians ``(2, 3, M)``, point quantities ``(k, P)``, so that every per-observation product is
one vectorised pass over ``M`` contiguous values. The observations are sorted by camera (the
caller does it once), so each camera's observations are one contiguous slice.

With ``J = [Jc, Jp]`` and residuals ``r`` the damped normal equations are

    [U + lam Dc   W          ] [dc]     [gc]
    [W^T          V + lam Dp ] [dp] = - [gp]

with ``U = Jc^T Jc``, ``V = blockdiag(Jp^T Jp)`` (3x3 per point), ``W = Jc^T Jp``. With the
Cholesky factor ``V_p + lam Dp_p = L_p L_p^T`` of each point block and, per observation,
``Q = Jp L^-T`` (2x3) and ``Z = Jc^T Q`` (m x 3, i.e. ``W L^-T``), eliminating the points gives
the reduced camera system

    S dc = -gc + Z L^-1 gp,   S = U - sum_p Z_p Z_p^T,   dp = -L^-T L^-1 (gp + W^T dc),

solved densely (Cholesky) or by conjugate gradients with a block-Jacobi preconditioner and
matrix-free products (Triggs et al. 2000, "Bundle adjustment - a modern synthesis", section
6.1; Agarwal et al. 2010, "Bundle adjustment in the large"). ``S``'s camera-diagonal blocks are
one matrix product per camera over its slice of observations (no gather); its
off-diagonal blocks one batched product per group of camera pairs over the observation pairs of
their shared points (:class:`SchurPlan`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from .. import _native
from .._backend import get_backend

__all__ = ["Linearization", "SchurPlan", "camera_sum_matrix", "gather_columns",
           "observation_layout", "solve_damped"]

# Marquardt's scaling of the damping uses diag(J^T J), clamped like Ceres' LM strategy.
_MIN_DIAGONAL = 1e-6
_MAX_DIAGONAL = 1e32
# the envelope Cholesky replaces LAPACK's dense one when its work is below this fraction
_ENVELOPE_FRACTION = 0.25
# the native kernel keeps one m x m block per pair of cameras: at most this many doubles
# (256 MB; the dense S of that many cameras holds as many)
_NATIVE_MAX_BLOCKS = 1 << 25
# lower triangle of a symmetric 3x3 block, row-major: 00, 10, 11, 20, 21, 22
_TRI = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))


@dataclass
class Linearization:
    """Residuals and Jacobians at the current estimate, plus their point-side reductions.

    Attributes:
        r: ``(2, M)`` residuals (predicted minus observed, possibly robustified).
        Jc: ``(2, m, M)`` camera-side Jacobian (columns of fixed parameters zero).
        Jp: ``(2, 3, M)`` point Jacobian.
        camera_index: ``(M,)`` camera of each observation (sorted).
        layout: ``(N, m)`` camera-side index of each camera's ``m`` parameters.
        point_index: ``(M,)``.
        num_camera_params: size ``n`` of the camera side.
        num_points: ``P``.
        free: ``(n,)`` bool, False for fixed camera-side parameters.

    Derived: ``V`` ``(6, P)`` (lower triangles of ``Jp^T Jp`` per point), ``gp`` ``(3, P)``,
    ``gc`` ``(n,)``, ``Dc`` ``(n,)`` and ``Dp`` ``(3, P)`` (clamped diagonals).
    """

    r: torch.Tensor
    Jc: torch.Tensor
    Jp: torch.Tensor
    camera_index: torch.Tensor
    layout: torch.Tensor
    point_index: torch.Tensor
    num_camera_params: int
    num_points: int
    free: torch.Tensor

    obs_layout: torch.Tensor | None = None
    camera_sum: torch.Tensor | None = None
    point_flat: dict | None = None

    def __post_init__(self) -> None:
        Jc, Jp, r = self.Jc, self.Jp, self.r
        self._layout_t = self.layout.T.reshape(-1)  # (m N,) rows of (m, N) -> camera side
        if self.obs_layout is None:
            self.obs_layout = observation_layout(self.layout, self.camera_index)
        if self.camera_sum is None:
            self.camera_sum = camera_sum_matrix(self.camera_index, self.layout.shape[0],
                                                r.dtype)
        if self.point_flat is None:
            self.point_flat = {}
        V = torch.stack([torch.addcmul(Jp[0, i] * Jp[0, j], Jp[1, i], Jp[1, j]) for i, j in _TRI])
        self.V = self.scatter_points(V)
        self.gp = self.scatter_points(torch.addcmul(Jp[0] * r[0], Jp[1], r[1]))
        self.gc = self.scatter_cameras(torch.addcmul(Jc[0] * r[0], Jc[1], r[1]))
        diag_u = self.scatter_cameras(torch.addcmul(Jc[0] * Jc[0], Jc[1], Jc[1]))
        self.Dc = diag_u.clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)
        self.Dp = self.V[[0, 2, 5]].clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)

    def scatter_points(self, values: torch.Tensor) -> torch.Tensor:
        """``(k, M)`` per-observation values -> ``(k, P)`` summed per point."""
        out = values.new_zeros(values.shape[0], self.num_points)
        return out.index_add_(1, self.point_index, values)

    def scatter_cameras(self, values: torch.Tensor) -> torch.Tensor:
        """``(m, M)`` per-observation values -> ``(n,)`` summed into the camera side."""
        per_camera = values @ self.camera_sum  # (m, N)
        out = values.new_zeros(self.num_camera_params)
        out.index_add_(0, self._layout_t, per_camera.reshape(-1))
        return out * self.free

    def gather_points(self, values: torch.Tensor) -> torch.Tensor:
        """``(k, P)`` per-point values -> ``(k, M)`` per observation (one flat gather: a gather
        along the columns is several times slower)."""
        return gather_columns(values, self.point_index, self.point_flat)

    def gather_cameras(self, x: torch.Tensor) -> torch.Tensor:
        """``(n,)`` camera-side vector -> ``(m, M)`` per observation."""
        return x.index_select(0, self.obs_layout).reshape(self.layout.shape[1], -1)

    @property
    def gradient(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``J^T r`` as camera side ``(n,)`` and points ``(3, P)``."""
        return self.gc, self.gp

    def camera_products(self, dc: torch.Tensor) -> torch.Tensor:
        """``Jc dc`` ``(2, M)``."""
        return _columns_times(self.Jc, self.gather_cameras(dc))

    def point_products(self, dp: torch.Tensor) -> torch.Tensor:
        """``Jp dp`` ``(2, M)`` for ``dp`` ``(3, P)``."""
        d = self.gather_points(dp)
        Jp = self.Jp
        return torch.addcmul(torch.addcmul(Jp[:, 0] * d[0], Jp[:, 1], d[1]), Jp[:, 2], d[2])


def camera_sum_matrix(camera_index: torch.Tensor, num_cameras: int,
                      dtype: torch.dtype) -> torch.Tensor:
    """``(M, N)`` sparse (CSC) indicator of each observation's camera: ``values @ it`` sums
    ``(k, M)`` per-observation values per camera. For observations sorted by camera this is
    several times faster than ``index_add_``, whose consecutive additions into one camera's
    total wait on each other."""
    M = camera_index.numel()
    if bool((camera_index[1:] >= camera_index[:-1]).all()):
        order = torch.arange(M, device=camera_index.device)
    else:
        order = torch.argsort(camera_index, stable=True)
    crow = camera_index.new_zeros(num_cameras + 1)
    crow[1:] = torch.cumsum(torch.bincount(camera_index, minlength=num_cameras), 0)
    with warnings.catch_warnings():  # "sparse CSR support is in beta state", checks disabled
        warnings.simplefilter("ignore", UserWarning)
        A = torch.sparse_csr_tensor(crow, order, torch.ones(M, dtype=dtype,
                                    device=camera_index.device), (num_cameras, M))
    return A.t()


def observation_layout(layout: torch.Tensor, camera_index: torch.Tensor) -> torch.Tensor:
    """``(m M,)``: the camera-side index of parameter ``j`` of observation ``k``'s camera at
    ``j M + k`` (one flat gather reads a camera-side vector per observation; ``index_select``
    along the columns of an ``(m, N)`` table is several times slower for few cameras)."""
    return layout.T.index_select(1, camera_index).reshape(-1)


def gather_columns(table: torch.Tensor, index: torch.Tensor, flat: dict) -> torch.Tensor:
    """``table[:, index]`` for a ``(C, N)`` table, by one flat gather; ``flat`` caches the flat
    index per ``(C, N)``."""
    C, N = table.shape
    key = (C, N)
    if key not in flat:
        rows = torch.arange(C, device=index.device).unsqueeze(1) * N
        flat[key] = (rows + index).reshape(-1)
    return table.reshape(-1).index_select(0, flat[key]).reshape(C, -1)


def _columns_times(J: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``sum_j J[:, j] * x[j]`` ``(k, M)`` for ``J`` ``(k, m, M)`` and ``x`` ``(m, M)``."""
    out = J[:, 0] * x[0]
    for j in range(1, J.shape[1]):
        out.addcmul_(J[:, j], x[j])
    return out


def _observation_pairs(point_index: torch.Tensor, num_points: int):
    """The pairs ``(a, b)`` of distinct observations of one point with ``a`` before ``b`` in
    the point's track (observations sorted by camera: ``camera[a] <= camera[b]``)."""
    order = torch.argsort(point_index, stable=True)
    counts = torch.bincount(point_index, minlength=num_points)
    starts = torch.cumsum(counts, 0) - counts
    sorted_points = point_index[order]
    pos = torch.arange(order.numel(), device=order.device)
    after = starts[sorted_points] + counts[sorted_points] - 1 - pos  # later track entries
    a = torch.repeat_interleave(order, after)
    first = torch.cumsum(after, 0) - after
    j = torch.arange(a.numel(), device=a.device) - torch.repeat_interleave(first, after)
    return a, order[torch.repeat_interleave(pos + 1, after) + j]


def _camera_graph(track_ptr, track, camera_index, pairs, num_cameras) -> torch.Tensor:
    """``(N, N)`` bool: cameras that observe a common point (each camera with itself), from
    the tracks by the C kernel ``torchcam3d_camera_graph`` on the native backend, else from
    the observation pairs ``pairs()`` (:func:`_observation_pairs`)."""
    N = num_cameras
    native = get_backend() == "native" and track.device.type == "cpu"
    lib = _native.load("schur") if native else None
    if lib is not None:
        adj = torch.zeros(N, N, dtype=torch.bool)
        # (the contiguous copies are held by names while the kernel reads them)
        ptr, trk, cams = (t.contiguous() for t in (track_ptr, track, camera_index))
        lib.torchcam3d_camera_graph(ptr.numel() - 1, ptr.data_ptr(), trk.data_ptr(),
                                    cams.data_ptr(), N, adj.data_ptr())
    else:
        a, b = pairs()
        adj = torch.zeros(N * N, dtype=torch.bool, device=track.device)
        ca, cb = camera_index[a], camera_index[b]
        adj[ca * N + cb] = True
        adj = adj.reshape(N, N)
        adj = adj | adj.T
    return adj | torch.eye(N, dtype=torch.bool, device=adj.device)


def _padded_lengths(lengths: torch.Tensor) -> torch.Tensor:
    """Round up to 4 steps per octave (<= 25 % padding, few distinct batch shapes)."""
    step = (2 ** (torch.floor(torch.log2(lengths.double())).long() - 2)).clamp_min(1)
    return (lengths + step - 1) // step * step


class SchurPlan:
    """Observation structure of the reduced camera system, built once per solve.

    Observations must be sorted by camera. Holds each camera's slice of observations, the
    camera-side position of every camera's ``m`` parameters and, for the dense solver, the
    off-diagonal structure of ``S``: the block of cameras ``(i, j)`` sums, over the points both
    see, ``Z_a Z_b^T`` (``a``, ``b`` the observations of one point by ``i`` and ``j``). Those
    pairs (``i <= j``, ``a != b``) are sorted by camera pair here, once; each camera pair's
    block is then one matrix product ``(m, 3 L) @ (3 L, m)`` over its ``L`` pairs, batched
    over camera pairs of similar ``L`` (padded by at most 25 % with a zero observation).

    Examples:
        >>> plan = SchurPlan(torch.tensor([0, 0, 1, 1]), torch.tensor([0, 1, 0, 1]),
        ...                  torch.tensor([0, 0]), num_points=2, num_groups=1,
        ...                  num_intrinsics=0, dense=True)
        >>> plan.slices, [tuple(b[0].shape) for b in plan.buckets]
        ([(0, 2), (2, 4)], [(1, 2)])
    """

    _CHUNK = 1 << 17  # padded pairs per batched product (bounds the gathered memory)

    def __init__(self, camera_index, point_index, group, *, num_points, num_groups,
                 num_intrinsics, dense, explicit=False):
        N, q = group.numel(), num_intrinsics
        m = 6 + q
        self.num_cameras, self.num_groups, self.m = N, num_groups, m
        self.size = n = 6 * N + q * num_groups
        dev = camera_index.device
        counts = torch.bincount(camera_index, minlength=N)
        if bool((camera_index[1:] < camera_index[:-1]).any()):
            raise ValueError("SchurPlan: observations must be sorted by camera")
        ends = torch.cumsum(counts, 0).tolist()
        self.slices = [(e - c, e) for e, c in zip(ends, counts.tolist(), strict=True)]
        cams = torch.arange(N, device=dev)
        pose = 6 * cams[:, None] + torch.arange(6, device=dev)
        intr = 6 * N + q * group[:, None] + torch.arange(q, device=dev)
        self.layout = torch.cat((pose, intr), dim=1)  # (N, m) camera-side index per parameter
        self.group = group
        self._buckets: list | None = []
        self.perm = self.last_row = None
        self.explicit = False
        if dense or explicit:
            self._buckets = None
            self._dense_structure(camera_index, point_index, num_points, n, lower=dense)
        if explicit and not dense:
            self._sparse_structure(n)

    def _sparse_structure(self, n):
        """CSR pattern of the whole ``S`` (factorisation order) for the explicit CG solve: the
        flat targets of the blocks become slots of one value array."""
        dev = self.diag_index.device
        diagonal = torch.arange(n, device=dev) * (n + 1)
        parts = [self.diag_index, diagonal]
        for _, _, target, _, target_t in self.buckets:
            parts += [target, target_t]
        flat, slot = torch.unique(torch.cat(parts), return_inverse=True)  # row-major order
        sizes = [p.numel() for p in parts]
        slots = list(torch.split(slot, sizes))
        self.diag_slot, self.diagonal_slot = slots[0], slots[1]
        self._buckets = [(a, b, slots[2 + 2 * k], off, slots[3 + 2 * k])
                         for k, (a, b, _, off, _) in enumerate(self.buckets)]
        self.crow = torch.zeros(n + 1, dtype=torch.long, device=dev)
        self.crow[1:] = torch.cumsum(torch.bincount(flat // n, minlength=n), 0)
        self.col = flat % n
        self.nnz = flat.numel()
        self.explicit = True

    def _dense_structure(self, camera_index, point_index, num_points, n, lower=True):
        """The factorisation order of the camera side, the envelope of S and each point's
        observations; the pair buckets of the PyTorch assembly are built when first used
        (:attr:`buckets`)."""
        N, dev = self.num_cameras, camera_index.device
        # each point's observations (in camera order): the tracks
        self.track = torch.argsort(point_index, stable=True)
        self.track_ptr = torch.zeros(num_points + 1, dtype=torch.long, device=dev)
        self.track_ptr[1:] = torch.cumsum(torch.bincount(point_index, minlength=num_points), 0)
        self._pair_input = (point_index, num_points)
        self._pairs: tuple | None = None
        adj = _camera_graph(self.track_ptr, self.track, camera_index, self._observation_pairs, N)
        # S is factorised in an order of small envelope: cameras by reverse Cuthill-McKee on
        # the camera graph (or as given, whichever is smaller), each camera's pose followed by
        # its own intrinsics; intrinsics shared by several cameras last
        ki, kj = torch.nonzero(torch.triu(adj), as_tuple=True)  # camera pairs i <= j
        self.perm = self._solve_order(ki, kj)
        inv = torch.empty_like(self.perm)
        inv[self.perm] = torch.arange(n, device=dev)
        lay = inv[self.layout]  # (N, m) position of each parameter in the factorisation order
        self.lay = lay.contiguous()
        self.diag_index = (lay[:, :, None] * n + lay[:, None, :]).reshape(-1)
        # without camera-side parameters shared by several cameras the blocks of two cameras
        # have no entry in common, and only the lower triangle is assembled
        self._lower_only = lower and not bool(
            (torch.bincount(self.group, minlength=self.num_groups) > 1).any() and self.m > 6)
        self._camera_index = camera_index
        # envelope: the first structurally non-zero column of each row (the fill stays inside
        # it) is the smallest position of the cameras that share a point with the row's camera
        # (the camera itself included), in either triangle: the lower-triangle assembly has
        # the same first columns, the row's diagonal being always present
        cmin = lay.min(1).values  # (N,)
        near = torch.where(adj, cmin[None, :], n).min(1).values  # (N,)
        first = torch.arange(n, device=dev).scatter_reduce_(
            0, lay.reshape(-1), near[:, None].expand(N, self.m).reshape(-1), "amin")
        last = torch.full((n,), -1, dtype=torch.long, device=dev)
        last.scatter_reduce_(0, first, torch.arange(n, device=dev), "amax")
        self.last_row = torch.cummax(last, 0).values.tolist()  # max row reaching column c
        self.envelope_work = float(((torch.arange(n, device=dev) - first + 1.0) ** 2).sum())

    @property
    def buckets(self) -> list:
        """Camera-pair buckets of the PyTorch assembly (:func:`_assemble`): ``(a_idx, b_idx,
        target, off, target_t)`` per batch of camera pairs, built on first use."""
        if self._buckets is None:
            self._buckets = self._pair_buckets()
        return self._buckets

    def _observation_pairs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`_observation_pairs` of the plan's observations, computed once (the PyTorch
        camera graph and the pair buckets both read them)."""
        if self._pairs is None:
            self._pairs = _observation_pairs(*self._pair_input)
        return self._pairs

    def _pair_buckets(self) -> list:
        """The off-diagonal structure of S: the pairs ``(a, b)`` of observations of one point
        (``camera(a) <= camera(b)``) sorted by camera pair, and per bucket of pairs of similar
        count the flat targets of their blocks in S."""
        camera_index = self._camera_index
        M, N, n, dev = camera_index.numel(), self.num_cameras, self.size, camera_index.device
        # S is symmetric: only blocks (i, j), i <= j; (j, i) are their transposes
        a, b = self._observation_pairs()
        ca, cb = camera_index[a], camera_index[b]
        same = ca == cb  # a camera observing a point twice: its block needs both orders
        if bool(same.any()):
            a, b = torch.cat((a, b[same])), torch.cat((b, a[same]))
            ca, cb = camera_index[a], camera_index[b]
        key = ca * N + cb
        order = torch.argsort(key, stable=True)
        a, b, key = a[order], b[order], key[order]
        keys, lengths = torch.unique_consecutive(key, return_counts=True)
        ki_all, kj_all = torch.div(keys, N, rounding_mode="floor"), keys % N
        lay = self.lay
        buckets = []
        starts = torch.cumsum(lengths, 0) - lengths
        padded = _padded_lengths(lengths) if keys.numel() else lengths
        for L in torch.unique(padded).tolist():
            sel = torch.nonzero(padded == L).flatten()
            per_chunk = max(1, self._CHUNK // L)
            for c in range(0, sel.numel(), per_chunk):
                s = sel[c : c + per_chunk]
                slot = torch.arange(L, device=dev)
                valid = slot < lengths[s, None]
                idx = (starts[s, None] + slot).clamp_max(a.numel() - 1)
                a_idx = torch.where(valid, a[idx], M)  # M: the appended zero observation
                b_idx = torch.where(valid, b[idx], M)
                rows, cols = lay[ki_all[s]], lay[kj_all[s]]  # (K, m)
                r3, c3 = rows[:, :, None], cols[:, None, :]
                off = ki_all[s] != kj_all[s]  # i == j (a camera seeing a point twice): both
                if self._lower_only:  # orders of its pairs are listed, the block is whole
                    # each entry of block (i, j) at its place in the lower triangle (the
                    # Cholesky factorisations read no other)
                    flip = (r3 < c3) & off[:, None, None]
                    target = torch.where(flip, c3 * n + r3, r3 * n + c3).reshape(-1)
                    buckets.append((a_idx, b_idx, target, off[:0], target[:0]))
                    continue
                target = (r3 * n + c3).reshape(-1)
                # (j, i) gets the transpose
                target_t = (cols[off][:, None, :] * n + rows[off][:, :, None]).reshape(-1)
                buckets.append((a_idx, b_idx, target, torch.nonzero(off).flatten(), target_t))
        return buckets

    def _solve_order(self, ki: torch.Tensor, kj: torch.Tensor) -> torch.Tensor:
        """``(n,)`` layout index at each position of the factorisation order."""
        N, q, G = self.num_cameras, self.m - 6, self.num_groups
        off = ki != kj
        i, j = ki[off].tolist(), kj[off].tolist()
        neighbours: list[list[int]] = [[] for _ in range(N)]
        for u, v in zip(i, j, strict=True):
            neighbours[u].append(v)
            neighbours[v].append(u)
        given = list(range(N))
        rcm = _reverse_cuthill_mckee(neighbours)
        cameras = min((given, rcm), key=lambda o: _profile(o, neighbours))
        shared = torch.bincount(self.group, minlength=G) > 1
        own = (~shared[self.group]).tolist()
        lay = self.layout.tolist()
        perm = []
        for c in cameras:
            perm += lay[c][:6] + (lay[c][6:] if q and own[c] else [])
        for g in torch.nonzero(shared).flatten().tolist():
            perm += list(range(6 * N + q * g, 6 * N + q * g + q))
        return torch.tensor(perm, dtype=torch.long, device=self.layout.device)


def _reverse_cuthill_mckee(neighbours: list[list[int]]) -> list[int]:
    """Reverse Cuthill-McKee order of a graph given by adjacency lists (every component)."""
    N = len(neighbours)
    degree = [len(set(a)) for a in neighbours]
    seen = [False] * N
    order: list[int] = []
    for start in sorted(range(N), key=degree.__getitem__):
        if seen[start]:
            continue
        seen[start] = True
        queue, head = [start], 0
        while head < len(queue):
            u = queue[head]
            head += 1
            nxt = sorted({v for v in neighbours[u] if not seen[v]}, key=degree.__getitem__)
            for v in nxt:
                seen[v] = True
            queue += nxt
        order += queue
    return order[::-1]


def _profile(order: list[int], neighbours: list[list[int]]) -> int:
    """Sum over cameras of the squared distance to the earliest neighbour in ``order``."""
    pos = [0] * len(order)
    for k, c in enumerate(order):
        pos[c] = k
    total = 0
    for c in order:
        first = min([pos[v] for v in neighbours[c]] + [pos[c]])
        total += (pos[c] - first + 1) ** 2
    return total


def _envelope_cholesky(S: torch.Tensor, last_row: list[int], block: int = 128):
    """In-place blocked Cholesky ``S = L L^T`` of a symmetric matrix whose row ``i`` is zero
    left of its envelope; ``last_row[c]`` is the last row whose envelope reaches column
    ``c``. Only the lower triangle of the result is ``L``. Returns None if not positive
    definite."""
    n = S.shape[0]
    for k0 in range(0, n, block):
        k1 = min(k0 + block, n)
        L11, info = torch.linalg.cholesky_ex(S[k0:k1, k0:k1])
        if int(info) != 0:
            return None
        S[k0:k1, k0:k1] = L11
        r1 = max(last_row[k1 - 1] + 1, k1)
        if r1 > k1:
            L21 = torch.linalg.solve_triangular(L11.T, S[k1:r1, k0:k1], upper=True, left=False)
            S[k1:r1, k0:k1] = L21
            S[k1:r1, k1:r1].addmm_(L21, L21.T, alpha=-1)
    return S


def _point_factor(lin: Linearization, lam: float) -> torch.Tensor | None:
    """``L^-1`` ``(6, P)`` (lower triangles) of ``V + lam Dp = L L^T`` per point (closed-form
    3x3 Cholesky); None if a block is not positive definite."""
    a00, a10, a11, a20, a21, a22 = lin.V.unbind(0)
    d0, d1, d2 = (lin.Dp * lam).unbind(0)
    a00, a11, a22 = a00 + d0, a11 + d1, a22 + d2
    l00 = torch.sqrt(a00)
    l10, l20 = a10 / l00, a20 / l00
    e1 = a11 - l10 * l10
    l11 = torch.sqrt(e1)
    l21 = (a21 - l20 * l10) / l11
    e2 = a22 - l20 * l20 - l21 * l21
    if not bool(((a00 > 0) & (e1 > 0) & (e2 > 0)).all()):
        return None
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / torch.sqrt(e2)
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    return torch.stack((i00, i10, i11, i20, i21, i22))


def _apply_lower(Li: torch.Tensor, y: torch.Tensor, transpose: bool = False) -> torch.Tensor:
    """``Li @ y`` (or ``Li^T @ y``) per column; ``Li`` ``(6, K)`` lower triangles, ``y``
    ``(3, K)``."""
    i00, i10, i11, i20, i21, i22 = Li.unbind(0)
    y0, y1, y2 = y.unbind(0)
    if transpose:
        return torch.stack((i00 * y0 + i10 * y1 + i20 * y2, i11 * y1 + i21 * y2, i22 * y2))
    return torch.stack((i00 * y0, i10 * y0 + i11 * y1, i20 * y0 + i21 * y1 + i22 * y2))


def _camera_grams(rows: torch.Tensor, plan: SchurPlan) -> torch.Tensor:
    """``(N, m, m)``: per camera, ``sum over its observations of X^T X`` for observation-major
    ``rows`` ``(M + 1, k, m)``, one product per camera over its contiguous slice of rows (as
    fast as batched products over padded gathers at 49 cameras, faster at 490)."""
    m = rows.shape[2]
    out = rows.new_empty(plan.num_cameras, m, m)
    for i, (s, e) in enumerate(plan.slices):
        X = rows[s:e].reshape(-1, m)
        torch.mm(X.T, X, out=out[i])
    return out


def _observation_major(x: torch.Tensor) -> torch.Tensor:
    """``(k, m, M)`` -> ``(M + 1, k, m)`` with a zero last row (the padding of the buckets)."""
    k, m, M = x.shape
    out = x.new_empty(M + 1, k, m)
    out[:M] = x.permute(2, 0, 1)
    out[M] = 0
    return out


def _camera_blocks(lin: Linearization, Zt: torch.Tensor, plan: SchurPlan) -> torch.Tensor:
    """``(N, m, m)`` per camera: ``sum over its observations of Jc^T Jc - Z Z^T`` (``Zt``:
    :func:`_observation_major` ``Z``); ``sum Jc^T Jc`` is computed once per linearisation."""
    U = getattr(lin, "_camera_gram", None)
    if U is None:
        U = lin._camera_gram = _camera_grams(_observation_major(lin.Jc), plan)
    return U - _camera_grams(Zt, plan)


def _dense_reduced_system(lin, Zt, blocks, plan: SchurPlan, lam: float) -> torch.Tensor:
    """Dense ``S + lam Dc`` ``(n, n)`` in the factorisation order ``plan.perm``, with identity
    rows for the fixed parameters (``Zt``: :func:`_observation_major` ``Z``); only its lower
    triangle when no camera-side parameter is shared (the Cholesky factorisations read only
    that triangle)."""
    n = plan.size
    S = _assemble(Zt, blocks, plan, Zt.new_zeros(n * n), plan.diag_index).reshape(n, n)
    S.diagonal().add_(_damped_diagonal(lin, plan, lam))
    return S


def _native_reduced_system(lin: Linearization, Li: torch.Tensor, plan: SchurPlan, lam: float):
    """``(S + lam Dc, rhs)`` of the dense solve by the C kernel ``torchcam3d/_csrc/schur.c``
    (the lower triangle of ``S``, in the factorisation order; ``rhs`` in the camera-side
    order), or None where it does not run: another backend, not float64 on the CPU, or the
    kernel unavailable (the PyTorch assembly of :func:`solve_damped` then runs)."""
    if get_backend() != "native" or lin.Jc.dtype != torch.float64 or lin.Jc.device.type != "cpu":
        return None
    if plan.num_cameras**2 * plan.m**2 > _NATIVE_MAX_BLOCKS:  # its per-pair blocks: too large
        return None
    lib = _native.load("schur")
    if lib is None:
        return None
    Jc, Jp, Li, gp = (t.contiguous() for t in (lin.Jc, lin.Jp, Li, lin.gp))
    camera_index, layout = lin.camera_index.contiguous(), lin.layout.contiguous()
    n = plan.size
    S = Jc.new_zeros(n, n)
    rhs = Jc.new_zeros(lin.num_camera_params)
    status = lib.torchcam3d_schur_dense(
        Jc.shape[2], Jc.shape[1], lin.num_points, plan.num_cameras, n, Jc.data_ptr(),
        Jp.data_ptr(), Li.data_ptr(), gp.data_ptr(), plan.track_ptr.data_ptr(),
        plan.track.data_ptr(), camera_index.data_ptr(), plan.lay.data_ptr(), layout.data_ptr(),
        S.data_ptr(), rhs.data_ptr())
    if status != 0:
        return None
    S.diagonal().add_(_damped_diagonal(lin, plan, lam))
    return S, rhs * lin.free - lin.gc


def _damped_diagonal(lin, plan: SchurPlan, lam: float) -> torch.Tensor:
    """``lam Dc`` (1 for fixed parameters) in the factorisation order."""
    free, Dc = lin.free[plan.perm], lin.Dc[plan.perm]
    return torch.where(free, lam * Dc, torch.ones_like(Dc))


def _assemble(Zt, blocks, plan: SchurPlan, out: torch.Tensor, diag_target) -> torch.Tensor:
    """``out[targets] += S``'s camera blocks ``blocks`` and its pair blocks ``-Z_a^T Z_b``,
    one batched product per bucket of camera pairs."""
    m = plan.m
    out.index_add_(0, diag_target, blocks.reshape(-1))
    for a_idx, b_idx, target, off, target_t in plan.buckets:
        K, L = a_idx.shape
        Za = Zt.index_select(0, a_idx.reshape(-1)).reshape(K, 3 * L, m)
        Zb = Zt.index_select(0, b_idx.reshape(-1)).reshape(K, 3 * L, m)
        pair = torch.bmm(Za.transpose(1, 2), Zb)  # (K, m, m) blocks (i, j), i <= j
        out.index_add_(0, target, pair.reshape(-1), alpha=-1)
        if off.numel():
            out.index_add_(0, target_t, pair.index_select(0, off).reshape(-1), alpha=-1)
    return out


def _sparse_reduced_system(lin, Zt, blocks, plan: SchurPlan, lam: float) -> torch.Tensor:
    """``S + lam Dc`` as an ``(n, n)`` CSR matrix in the factorisation order (the pattern of
    :meth:`SchurPlan._sparse_structure`)."""
    n = plan.size
    values = _assemble(Zt, blocks, plan, Zt.new_zeros(plan.nnz), plan.diag_slot)
    values.index_add_(0, plan.diagonal_slot, _damped_diagonal(lin, plan, lam))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(plan.crow, plan.col, values, (n, n))


def _block_jacobi(lin: Linearization, blocks: torch.Tensor, plan: SchurPlan, lam: float):
    """Inverse diagonal blocks of ``S + lam Dc``: ``(N, 6, 6)`` poses and ``(G, q, q)`` groups.

    Uses the same-observation terms of ``Z Z^T`` (exact for the pose blocks when a camera
    sees each point once; an approximation for the intrinsics blocks of shared groups).
    """
    q = plan.m - 6
    parts = [blocks[:, :6, :6]]
    if q:
        intr = blocks.new_zeros(plan.num_groups, q, q)
        parts.append(intr.index_add_(0, plan.group, blocks[:, 6:, 6:]))
    inverses = []
    offset = 0
    for B in parts:
        k, s, _ = B.shape
        free = lin.free[offset : offset + k * s].reshape(k, s)
        diag = lin.Dc[offset : offset + k * s].reshape(k, s)
        mask = free.unsqueeze(-1) & free.unsqueeze(-2)
        B = B * mask + torch.diag_embed(torch.where(free, lam * diag, torch.ones_like(diag)))
        L, info = torch.linalg.cholesky_ex(B)
        bad = info != 0
        if bool(bad.any()):  # fall back to the diagonal for indefinite blocks
            diag_b = torch.diagonal(B, dim1=-2, dim2=-1).abs().clamp_min(_MIN_DIAGONAL)
            L = torch.where(bad[:, None, None], torch.diag_embed(diag_b.sqrt()), L)
        eye = torch.eye(s, dtype=B.dtype, device=B.device).expand_as(B)
        inverses.append(torch.cholesky_solve(eye, L))
        offset += k * s
    return inverses


def _apply_block_jacobi(inverses, x: torch.Tensor) -> torch.Tensor:
    parts, offset = [], 0
    for Binv in inverses:
        k, s, _ = Binv.shape
        parts.append((Binv @ x[offset : offset + k * s].reshape(k, s, 1)).reshape(-1))
        offset += k * s
    return torch.cat(parts)


def _reduced_matvec(lin: Linearization, Z: torch.Tensor, lam: float, x: torch.Tensor):
    """``(S + lam Dc) x`` without forming ``S`` (fixed entries of ``x`` are zero)."""
    xo = lin.gather_cameras(x)  # (m, M)
    Jx = _columns_times(lin.Jc, xo)  # (2, M)
    per_obs = torch.addcmul(lin.Jc[0] * Jx[0], lin.Jc[1], Jx[1])  # Jc^T Jc x
    s = lin.gather_points(lin.scatter_points(_columns_times(Z, xo)))  # sum Z^T x
    per_obs -= (Z * s.unsqueeze(1)).sum(0)
    return lin.scatter_cameras(per_obs) + lam * lin.Dc * x


def _pcg(matvec, precond, b: torch.Tensor, tol: float, max_iter: int):
    """Preconditioned conjugate gradients from zero; returns ``(x, iterations)``."""
    x = torch.zeros_like(b)
    r = b.clone()
    z = precond(r)
    p = z.clone()
    rz = torch.dot(r, z)
    b_norm = torch.linalg.vector_norm(b)
    if float(b_norm) == 0.0:
        return x, 0
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        Ap = matvec(p)
        pAp = torch.dot(p, Ap)
        if not float(pAp) > 0.0:
            break
        alpha = rz / pAp
        x = x + alpha * p
        r = r - alpha * Ap
        if float(torch.linalg.vector_norm(r)) <= tol * float(b_norm):
            break
        z = precond(r)
        rz_new = torch.dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, it


def solve_damped(
    lin: Linearization,
    lam: float,
    *,
    solver: str,
    plan: SchurPlan,
    cg_tolerance: float,
    cg_max_iterations: int,
):
    """Solve the damped normal equations by the Schur complement on the point blocks.

    Args:
        lin: the linearisation.
        lam: damping ``lambda`` (Marquardt scaling by the clamped diagonal).
        solver: ``"dense"`` (Cholesky of ``S``) or ``"cg"`` (block-Jacobi PCG).
        plan: :class:`SchurPlan` of the observations (built with ``dense=True`` for the dense
            solver).
        cg_tolerance: relative residual at which PCG stops.
        cg_max_iterations: PCG iteration cap.

    Returns:
        ``(dc (n,), dp (3, P), cg_iterations, Jc dc (2, M))``, or None when the damped system
        is not positive definite (the caller then increases the damping).
    """
    Li = _point_factor(lin, lam)
    if Li is None:
        return None
    native = _native_reduced_system(lin, Li, plan, lam) if solver == "dense" else None
    if native is not None:
        S, rhs = native
        dc = _dense_solve(S, rhs, plan)
        return None if dc is None else _back_substitute(lin, Li, dc, 0)
    Lo = lin.gather_points(Li)  # (6, M)
    j0, j1, j2 = lin.Jp[:, 0], lin.Jp[:, 1], lin.Jp[:, 2]  # (2, M) each
    i00, i10, i11, i20, i21, i22 = Lo.unbind(0)
    Q = torch.stack((j0 * i00, torch.addcmul(j0 * i10, j1, i11),
                     torch.addcmul(torch.addcmul(j0 * i20, j1, i21), j2, i22)), dim=1)  # (2,3,M)
    Z = torch.addcmul(Q[0].unsqueeze(1) * lin.Jc[0], Q[1].unsqueeze(1), lin.Jc[1])  # (3, m, M)
    w = lin.gather_points(_apply_lower(Li, lin.gp))  # L^-1 gp per observation
    Qw = torch.addcmul(torch.addcmul(Q[:, 0] * w[0], Q[:, 1], w[1]), Q[:, 2], w[2])  # (2, M)
    rhs = lin.scatter_cameras(torch.addcmul(lin.Jc[0] * Qw[0], lin.Jc[1], Qw[1])) - lin.gc
    Zt = _observation_major(Z)
    blocks = _camera_blocks(lin, Zt, plan)
    cg_iterations = 0
    if solver == "dense":
        dc = _dense_solve(_dense_reduced_system(lin, Zt, blocks, plan, lam), rhs, plan)
        if dc is None:
            return None
    else:
        inverses = _block_jacobi(lin, blocks, plan, lam)
        matvec = lambda v: _reduced_matvec(lin, Z, lam, v)  # noqa: E731
        if plan.explicit:  # products with the assembled sparse S
            S = _sparse_reduced_system(lin, Zt, blocks, plan, lam)
            perm = plan.perm

            def matvec(v):
                out = torch.empty_like(v)
                out[perm] = (S @ v[perm].unsqueeze(1)).squeeze(1)
                return out

        dc, cg_iterations = _pcg(
            lambda v: matvec(v) * lin.free,
            lambda v: _apply_block_jacobi(inverses, v) * lin.free,
            rhs,
            cg_tolerance,
            cg_max_iterations,
        )
    return _back_substitute(lin, Li, dc, cg_iterations)


def _dense_solve(S: torch.Tensor, rhs: torch.Tensor, plan: SchurPlan) -> torch.Tensor | None:
    """``dc`` of ``S dc = rhs`` (``S`` in the factorisation order, its lower triangle read;
    ``rhs`` in the camera-side order) by a Cholesky factorisation (the envelope one where it
    is cheaper), or None if ``S`` is not positive definite."""
    n = S.shape[0]
    if plan.envelope_work < _ENVELOPE_FRACTION * n**3 / 3:  # e.g. a camera sequence
        L = _envelope_cholesky(S, plan.last_row)
    else:
        L, info = torch.linalg.cholesky_ex(S)
        L = None if int(info) != 0 else L
    if L is None:
        return None
    # two triangular solves read L in place (cholesky_solve copies the whole matrix)
    y = torch.linalg.solve_triangular(L, rhs[plan.perm].unsqueeze(-1), upper=False)
    dc = torch.empty_like(rhs)
    dc[plan.perm] = torch.linalg.solve_triangular(L.T, y, upper=True)[..., 0]
    return dc


def _back_substitute(lin: Linearization, Li: torch.Tensor, dc: torch.Tensor, cg_iterations: int):
    """``(dc, dp, cg_iterations, Jc dc)`` from the camera step: the point step
    ``dp = -L^-T L^-1 (gp + W^T dc)``."""
    dc = dc * lin.free
    Jdc = lin.camera_products(dc)  # (2, M)
    Wtdc = lin.scatter_points(torch.addcmul(lin.Jp[0] * Jdc[0], lin.Jp[1], Jdc[1]))
    dp = -_apply_lower(Li, _apply_lower(Li, lin.gp + Wtdc), transpose=True)
    return dc, dp, cg_iterations, Jdc
