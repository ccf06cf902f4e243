"""Native kernels: small C files of :mod:`torchcam3d` built on first use and cached on disk.

The ``"native"`` backend (the default, :mod:`torchcam3d._backend`) runs the operations that
have a C kernel through it: today the no-gradient :meth:`PinholeCamera.unproject
<torchcam3d.cameras.PinholeCamera.unproject>` (``torchcam3d/_csrc/unproject.c``), the mesh
rasteriser's face selection (``torchcam3d/_csrc/mesh_select.c``), the feature grids'
trilinear lookup and total variation with their gradients
(``torchcam3d/_csrc/feature_grid.c``) and the model
evaluations of the float64 homography and PnP estimators (``torchcam3d/_csrc/geometry.c``, called by
:mod:`torchcam3d.geometry`), and bundle adjustment's projection and reduced camera system
(``ba.c``, ``schur.c``, called by :mod:`torchcam3d.optim`).  The first call compiles
the file with the system C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``; a few
seconds) into the cache directory (``$TORCHCAM3D_CACHE_DIR``, else
``$XDG_CACHE_HOME/torchcam3d``, else ``~/.cache/torchcam3d``), named by a hash of the source
and the headers next to it, the compiler, its flags and the processor, so later processes
load it at once.  Without a compiler, on an unwritable cache or when the build fails, the
operation runs its PyTorch kernel instead, with the same results (to rounding for the
unprojection, the estimators and bundle adjustment, bit for bit for the face selection);
:func:`native_status` says which happened.  Nothing is built at install time, so installing
needs no compiler.

Each kernel is a plain C function of raw pointers (no PyTorch headers, so the build is fast),
called through :mod:`ctypes`, which releases the GIL: :func:`parallel_ranges` splits the
work over :func:`torch.get_num_threads` Python threads (no second OpenMP runtime, so no
spinning threads on a shared machine).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

__all__ = ["native_status", "load", "cache_dir", "thread_count", "parallel_ranges", "typed"]

#: The C sources (``torchcam3d/_csrc/<name>.c``): the ctypes signatures of their functions and
#: extra compiler flags (fused multiply-adds where results agree with the PyTorch kernel to
#: rounding; none, ``-ffp-contract=off``, where they must agree bit for bit).
_P, _I64, _INT, _F64 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int, ctypes.c_double
_SOURCES = {
    "unproject": (
        {f"torchcam3d_unproject_{t}": [_P, _I64, _I64, _I64, _I64, _P, _I64, _P, _I64, _P, _P,
                                       _INT, _INT, _F64, _F64] for t in ("float", "double")},
        ["-ffp-contract=fast"],
    ),
    "mesh_select": (
        {f"torchcam3d_select_faces_{t}": [_P, _I64, _P, _P, _P, _P, _P, _P, _I64, _I64, _I64,
                                          _INT, _INT, _INT, _F64, _P, _P, _P]
         for t in ("float", "double")},
        ["-ffp-contract=off"],
    ),
    "schur": (
        {"torchcam3d_schur_dense": [_I64, _I64, _I64, _I64, _I64, _P, _P, _P, _P, _P, _P, _P,
                                    _P, _P, _P, _P],
         "torchcam3d_camera_graph": [_I64, _P, _P, _P, _I64, _P]},
        ["-ffp-contract=fast"],
    ),
    "feature_grid": (
        {**{f"torchcam3d_grid3_forward_{t}": [_P, _I64, _I64, _I64, _I64, _P, _P, _I64, _I64,
                                              _P] for t in ("float", "double")},
         **{f"torchcam3d_grid3_backward_{t}": [_P, _I64, _I64, _I64, _I64, _P, _P, _I64, _I64,
                                               _P, _P, _P] for t in ("float", "double")},
         **{f"torchcam3d_grid3_tv_{t}": [_P, _I64, _I64, _I64, _I64, _P, _P, _P]
            for t in ("float", "double")}},
        ["-ffp-contract=fast"],
    ),
    "ba": (
        {"torchcam3d_ba_project": [_I64, _I64, _I64, _P, _P, _P, _P, _INT, _INT, _P, _P, _P, _P,
                                   _P]},
        ["-ffp-contract=fast"],
    ),
    "geometry": (
        {"torchcam3d_h_errors": [_I64, _P, _P, _P, _I64, _P, _I64, _P, _INT, _F64],
         "torchcam3d_pnp_errors": [_I64, _P, _P, _P, _I64, _P, _I64, _P, _INT, _F64],
         "torchcam3d_h_minimal": [_I64, _P, _P, _P, _P, _P, _P, _P],
         "torchcam3d_h_prepare": [_I64, _P, _P, _P, _P, _P, _P, _P, _P],
         "torchcam3d_scatter": [_I64, _I64, _P, _P],
         "torchcam3d_h_gram": [_P, _P, _P, _I64, _P, _P],
         "torchcam3d_dlt_gram": [_P, _P, _I64, _P, _P],
         "torchcam3d_pnp_gram": [_P, _P, _P, _I64, _P, _P, _P],
         "torchcam3d_p3p": [_I64, _P, _P, _P, _P, _P, _P]},
        ["-ffp-contract=fast"],
    ),
}

_LOCK = threading.Lock()
_LIBS: dict[str, ctypes.CDLL | None] = {}
_STATUS: dict[str, str] = {}


def cache_dir() -> Path:
    """Where built kernels are kept (``$TORCHCAM3D_CACHE_DIR``, ``$XDG_CACHE_HOME/torchcam3d``
    or ``~/.cache/torchcam3d``)."""
    if os.environ.get("TORCHCAM3D_CACHE_DIR"):
        return Path(os.environ["TORCHCAM3D_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "torchcam3d"


def _compiler() -> str | None:
    """The C compiler: ``$CC`` when set (``None`` if it is not found), else the first of
    ``cc``, ``gcc``, ``clang`` on the ``PATH``."""
    if os.environ.get("CC"):
        return shutil.which(os.environ["CC"])
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _cpu_tag() -> str:
    """The processor's feature list (``-march=native`` builds are specific to it)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line
    except OSError:
        pass
    return platform.processor()


def _flag_sets() -> list[list[str]]:
    """Compiler flags to try in order: tuned for this processor first, then portable."""
    base = ["-O3", "-shared", "-fPIC", "-std=c99"]
    tuned = ["-march=native"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        tuned.append("-mprefer-vector-width=256")
    return [base + tuned, base]


#: Libraries the kernels link (``sqrt`` from the C maths library).
_LIBS_FLAGS = ["-lm"]


def _build(name: str, source: Path, extra: list[str]) -> tuple[Path | None, str]:
    """Compile ``source`` into the cache (or find it there); ``(path, message)``."""
    if sys.platform == "win32":
        return None, "not built on Windows (uses the PyTorch kernel)"
    cc = _compiler()
    if cc is None:
        return None, "no C compiler found ($CC, cc, gcc, clang); uses the PyTorch kernel"
    try:
        directory = cache_dir()
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return None, f"cache directory unusable ({exc}); uses the PyTorch kernel"
    text = source.read_bytes() + b"".join(  # with the headers it may include
        h.read_bytes() for h in sorted(source.parent.glob("*.h")))
    errors = []
    for flags in _flag_sets():
        flags = flags + extra
        key = hashlib.sha256(
            b"\0".join([text, cc.encode(), " ".join(flags + _LIBS_FLAGS).encode(),
                        _cpu_tag().encode(),
                        sys.platform.encode(), platform.machine().encode()])
        ).hexdigest()[:16]
        target = directory / f"{name}-{key}.so"
        if target.exists():
            return target, f"loaded from {target}"
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=directory)
        os.close(fd)
        try:
            run = subprocess.run([cc, *flags, "-o", tmp, str(source), *_LIBS_FLAGS],
                                 capture_output=True, text=True, timeout=120)
            if run.returncode == 0:
                os.replace(tmp, target)
                return target, f"built {target}"
            errors.append(run.stderr.strip().splitlines()[-1:] or [f"exit {run.returncode}"])
        except (OSError, subprocess.SubprocessError) as exc:
            errors.append([str(exc)])
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return None, f"build failed ({'; '.join(e[0] for e in errors)}); uses the PyTorch kernel"


def load(name: str) -> ctypes.CDLL | None:
    """The built library of kernel ``name`` (building it on first use), ``None`` if it cannot
    be built or loaded; the reason is kept for :func:`native_status`."""
    lib = _LIBS.get(name, False)
    if lib is not False:
        return lib
    with _LOCK:
        if name in _LIBS:
            return _LIBS[name]
        source = Path(__file__).parent / "_csrc" / f"{name}.c"
        functions, extra = _SOURCES[name]
        path, message = _build(name, source, extra)
        lib = None
        if path is not None:
            try:
                lib = ctypes.CDLL(str(path))
                for fn_name, argtypes in functions.items():
                    fn = getattr(lib, fn_name)
                    fn.argtypes, fn.restype = argtypes, ctypes.c_int
            except (OSError, AttributeError) as exc:
                lib, message = None, f"could not load {path} ({exc}); uses the PyTorch kernel"
        _LIBS[name], _STATUS[name] = lib, message
        return lib


def native_status() -> dict[str, str]:
    """Per native kernel, whether it is in use: where it was built or loaded from, or why the
    PyTorch kernel runs instead (building the kernels that were not tried yet).

    Examples:
        >>> import torchcam3d as tc
        >>> sorted(tc.native_status())
        ['ba', 'feature_grid', 'geometry', 'mesh_select', 'schur', 'unproject']
    """
    for name in _SOURCES:
        load(name)
    return dict(_STATUS)


def typed(lib: ctypes.CDLL, stem: str, dtype) -> ctypes._CFuncPtr:
    """The ``float`` or ``double`` version of kernel ``stem`` (``<stem>_float`` for float32
    tensors, ``<stem>_double`` for float64) in ``lib``."""
    import torch

    return getattr(lib, f"{stem}_{'float' if dtype == torch.float32 else 'double'}")


#: Work items per thread below which a kernel runs on the calling thread alone.
MIN_PER_THREAD = 1 << 15


def thread_count(work: int) -> int:
    """Threads for ``work`` items: :func:`torch.get_num_threads`, fewer for small work
    (``MIN_PER_THREAD`` items each at least)."""
    import torch

    return max(1, min(torch.get_num_threads(), work // MIN_PER_THREAD))


def parallel_ranges(fn, total: int, threads: int, pieces: int | None = None) -> list:
    """Run ``fn(start, stop)`` over ``range(total)`` cut into ``pieces`` contiguous ranges
    (default: one per thread) on ``threads`` threads (the calling thread and new ones; ``fn``
    releases the GIL), each thread taking the next range when it finishes one, so that a
    thread the operating system holds back (a busy machine) delays only its own range; the
    results in range order."""
    threads = max(1, min(threads, total))
    pieces = max(threads, min(pieces or threads, total))
    bounds = [total * k // pieces for k in range(pieces + 1)]
    results: list = [None] * pieces
    errors: list[BaseException] = []
    queue = iter(range(pieces))
    lock = threading.Lock()

    def work() -> None:
        while not errors:
            with lock:
                k = next(queue, None)
            if k is None:
                return
            try:
                results[k] = fn(bounds[k], bounds[k + 1])
            except BaseException as exc:  # re-raised on the calling thread
                errors.append(exc)

    workers = [threading.Thread(target=work) for _ in range(1, threads)]
    for w in workers:
        w.start()
    try:
        work()
    finally:
        for w in workers:
            w.join()
    if errors:
        raise errors[0]
    return results
