"""Generated bad inputs over the public signatures (docs/errors.md), one class per test.

``tests/_signatures.py`` holds a valid call of every public callable and the documented shape
of each tensor argument. Hypothesis strategies take such a call and corrupt one tensor
argument at a time:

* shape: a wrong trailing size, a wrong rank, or a named size that disagrees with another
  argument -> ``ShapeError`` naming the argument;
* low dtype: an integer, float16 or bfloat16 tensor where floats are needed (a float tensor
  where integer indices are) -> ``TypeError`` / ``ValueError`` naming the argument (the
  elementwise Lie maps may compute in half precision instead);
* dtype mismatch: float32 among float64 tensors -> ``ValueError`` naming both arguments and
  both dtypes;
* device mismatch: the ``meta`` device among CPU tensors -> ``ValueError`` naming the argument
  and the device;
* non-finite: NaN or inf where finiteness is documented -> ``ValueError`` naming the argument;
* empty: a zero-sized dimension -> an empty result, or a ``ValueError`` naming the argument;
  never an ``IndexError`` / ``RuntimeError`` from inside torch.

Families of cases that hit a known violation (``sig.KNOWN_VIOLATIONS``, each with the bug)
are left out of the draws and run once as strict xfails: a fix makes them XPASS, and the
entry goes. The draws are derandomised (the same cases on every run); set
``TORCHCAM3D_BAD_INPUTS_RANDOM=1`` for fresh draws and ``TORCHCAM3D_BAD_INPUTS_EXAMPLES=k`` to
multiply the number of examples per call.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import re

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests import _signatures as sig
from torchcam3d._checks import ShapeError

RANDOM = os.environ.get("TORCHCAM3D_BAD_INPUTS_RANDOM") == "1"
SCALE = int(os.environ.get("TORCHCAM3D_BAD_INPUTS_EXAMPLES", "1"))
CASES: collections.Counter = collections.Counter()  # generated examples run, per class


def _mentions(exc: BaseException, *words: str) -> None:
    msg = str(exc)
    for w in words:
        assert re.search(r"(?<![\w])" + re.escape(w) + r"(?![\w])", msg), (
            f"{type(exc).__name__} does not name {w!r}: {msg}")


def _mentions_any(exc: BaseException, words) -> None:
    msg = str(exc)
    assert any(re.search(r"(?<![\w])" + re.escape(w) + r"(?![\w])", msg) for w in words), (
        f"{type(exc).__name__} names none of {sorted(words)}: {msg}")


def _floats(spec):
    return [n for n, a in spec.args.items() if a.kind in ("float", "module") and a.agree]


# ----------------------------------------------------------------------------- inventory


def test_inventory_every_public_callable_has_a_spec_or_a_skip():
    """A new public function or class fails here until it has a row or a reasoned skip."""
    public = sig.public_callables()
    by_obj = collections.defaultdict(list)
    for name, obj in public.items():
        by_obj[id(obj)].append(name)
    targets = {id(s.target) for s in sig.SPECS if s.target is not None}
    missing, both = [], []
    for names in by_obj.values():
        obj = public[names[0]]
        skipped = any(n in sig.SKIP for n in names)
        if id(obj) in targets and skipped:
            both.append(names)
        elif id(obj) not in targets and not skipped:
            missing.append(names)
    assert not missing, f"public callables with neither a spec nor a skip: {missing}"
    assert not both, f"public callables both specified and skipped: {both}"
    stale = [n for n in sig.SKIP if n not in public]
    assert not stale, f"skip entries that are not public callables: {stale}"
    assert all(reason.strip() for reason in sig.SKIP.values())
    assert len(by_obj) >= 250  # the public surface counted once per object


def test_inventory_specs_name_real_parameters():
    """The argument names of a spec are the callable's own (or its method's) parameters."""
    import inspect

    for s in sig.SPECS:
        if s.call is not None or s.target is None:
            continue
        params = inspect.signature(s.target).parameters
        for n in s.tensors:
            assert n in params, (s.name, n)


@pytest.mark.parametrize("name", list(sig.BY_NAME))
def test_every_spec_is_a_valid_call(name):
    """The unmodified call succeeds, so a generated failure is due to its one bad argument."""
    out = sig.BY_NAME[name].run()
    assert out is not None


# ----------------------------------------------------------------------------- strategies


def _resize(x: torch.Tensor, dim: int, size: int) -> torch.Tensor:
    """``x`` with ``size`` entries along ``dim`` (truncated, or repeated cyclically)."""
    if size <= x.shape[dim]:
        return x.narrow(dim, 0, size).clone()
    idx = torch.arange(size, device=x.device) % x.shape[dim]
    return x.index_select(dim, idx)


def _shared_dims(spec, arg):
    """Named sizes of ``arg`` that another argument of the call also carries."""
    mine = {s for s in spec.args[arg].shape if isinstance(s, str) and s != "..."}
    out = set()
    for other, a in spec.args.items():
        if other != arg and a.shape is not None:
            out |= mine & {s for s in a.shape if isinstance(s, str)}
    return out


def _batch(spec, n):
    """The batch dimensions (those matched by ``...``) of argument ``n``'s valid tensor."""
    a = spec.args[n]
    if a.shape is None or not a.shape or a.shape[0] != "...":
        return None
    x = spec.tensors[n]
    return tuple(x.shape[: x.dim() - (len(a.shape) - 1)])


def _batch_clashes(spec, arg):
    """Batch positions (from the right) where another argument has the same size > 1: resizing
    ``arg`` there makes the batch shapes fail to broadcast."""
    mine = _batch(spec, arg)
    if not mine:
        return []
    out = []
    for j in range(1, len(mine) + 1):
        for other in spec.args:
            b = _batch(spec, other)
            if other != arg and b and len(b) >= j and b[-j] == mine[-j] > 1:
                out.append(j)
                break
    return out


def _shape_options(spec, arg):
    pattern = spec.args[arg].shape
    if pattern is None:
        return []
    ell = bool(pattern) and pattern[0] == "..."
    tail = list(pattern[1:] if ell else pattern)
    opts = []
    if any(isinstance(s, int) for s in tail):
        opts.append("size")
    if tail:
        opts.append("rank_low")
    if not ell:
        opts.append("rank_high")
    if _shared_dims(spec, arg):
        opts.append("named")
    if _batch_clashes(spec, arg):
        opts.append("batch")
    return opts


def _shape_case(spec, arg, kind, draw=None):
    """``arg``'s tensor given a wrong shape of ``kind``; ``draw`` picks the sizes (hypothesis),
    without it the first choice is taken (the deterministic case of a known violation)."""
    pick = _picker(draw)
    x = spec.tensors[arg]
    pattern = spec.args[arg].shape
    ell = bool(pattern) and pattern[0] == "..."
    tail = list(pattern[1:] if ell else pattern)
    off = x.dim() - len(tail)
    if kind == "size":
        i = pick([i for i, s in enumerate(tail) if isinstance(s, int)])
        size = pick([v for v in range(1, 8) if v != tail[i]])
        return _resize(x, off + i, size)
    if kind == "named":
        shared = _shared_dims(spec, arg)
        i = pick([i for i, s in enumerate(tail) if s in shared])
        return _resize(x, off + i, x.shape[off + i] + pick([1, 2, 3]))
    if kind == "batch":
        j = pick(_batch_clashes(spec, arg))
        dim = x.dim() - len(tail) - j
        return _resize(x, dim, x.shape[dim] + pick([1, 2, 3]))
    if kind == "rank_high":
        k = pick([1, 2, 3])
        return x.unsqueeze(0).expand(k, *x.shape).clone()
    # rank_low: fewer dimensions than the pattern has
    r = pick(list(range(len(tail) - 1, -1, -1))) if ell else x.dim() - 1
    bad = x
    while bad.dim() > r:
        bad = bad.select(0, 0)
    return bad.clone()


def _picker(draw):
    """Choose among options: drawn by hypothesis, or the first one (deterministic cases)."""
    if draw is None:
        return lambda options: options[0]
    return lambda options: draw(st.sampled_from(options))


def _check_shape(spec, case):
    arg, kind, bad = case
    with pytest.raises(ShapeError) as info:
        spec.run(**{arg: bad})
    _mentions(info.value, spec.label(arg))


# ----------------------------------------------------------------------------- low dtypes

_LOW = (torch.int64, torch.int32, torch.float16, torch.bfloat16)


def _low_options(spec, arg):
    a = spec.args[arg]
    if a.kind == "index":
        return [torch.float64, torch.float32]
    if a.kind != "float":
        return []
    return list(_LOW[2:] if a.integer_ok else _LOW)


def _low_case(spec, arg, dtype):
    x = spec.tensors[arg]
    return x.round().to(dtype) if not dtype.is_floating_point else x.to(dtype)


def _check_low(spec, case):
    arg, dtype, bad = case
    a = spec.args[arg]
    alone = len(_floats(spec)) <= 1 and not spec.context
    if a.half == "convert" and dtype.is_floating_point:
        assert spec.run(**{arg: bad}) is not None
        return
    if a.half == "ok" and dtype.is_floating_point and alone:
        # documented: computes in that precision (no silent promotion)
        out = spec.run(**{arg: bad})
        floats = [t for t in _flatten(out) if t.is_floating_point()]
        assert all(t.dtype == dtype for t in floats), (spec.name, dtype)
        return
    with pytest.raises((TypeError, ValueError)) as info:
        spec.run(**{arg: bad})
    assert not isinstance(info.value, ShapeError), info.value
    _mentions(info.value, spec.label(arg))


# ----------------------------------------------------------------------------- agreement


def _others(spec, arg):
    """Names that may appear as the other side of a disagreement with ``arg``."""
    return [spec.label(n) for n in spec.args if n != arg] + list(spec.context)


def _check_dtype_mismatch(spec, arg):
    with pytest.raises(ValueError) as info:
        spec.run(**{arg: spec.tensors[arg].to(torch.float32)})
    assert not isinstance(info.value, ShapeError), info.value
    _mentions(info.value, spec.label(arg), "torch.float32", "torch.float64")
    _mentions_any(info.value, _others(spec, arg))


def _check_device_mismatch(spec, arg):
    with pytest.raises(ValueError) as info:
        spec.run(**{arg: spec.tensors[arg].to("meta")})
    assert not isinstance(info.value, ShapeError), info.value
    _mentions(info.value, spec.label(arg), "meta")
    _mentions_any(info.value, _others(spec, arg))


def _dtype_args(spec):
    return _floats(spec) if len(_floats(spec)) + bool(spec.context) >= 2 else []


def _device_args(spec):
    return list(spec.args) if len(spec.args) + bool(spec.context) >= 2 else []


# ----------------------------------------------------------------------------- non-finite


def _finite_case(spec, arg, i, value):
    bad = spec.tensors[arg].clone(memory_format=torch.contiguous_format)
    bad.view(-1)[i] = value
    return bad


def _check_non_finite(spec, case):
    arg, _, bad = case
    with pytest.raises(ValueError) as info:
        spec.run(**{arg: bad})
    assert not isinstance(info.value, ShapeError), info.value
    _mentions(info.value, spec.label(arg))


# ----------------------------------------------------------------------------- empty


def _empty_options(spec):
    """('named', dim) for each named size, ('batch', arg) for each ``...`` argument."""
    out = []
    named = set()
    for n, a in spec.args.items():
        if a.shape is None:
            continue
        if a.shape and a.shape[0] == "...":
            out.append(("batch", n))
        named |= {s for s in a.shape if isinstance(s, str) and s != "..."}
    return out + [("named", dim) for dim in sorted(named)]


def _emptied(spec, option):
    """The call's tensors with one dimension made empty, and the arguments affected."""
    how, what = option
    if how == "batch":
        x = spec.tensors[what]
        return {what: x.unsqueeze(0)[:0].clone()}
    out = {}
    for n, a in spec.args.items():
        if a.shape is None or what not in a.shape:
            continue
        x = spec.tensors[n]
        ell = a.shape[0] == "..."
        tail = list(a.shape[1:] if ell else a.shape)
        out[n] = x.narrow(x.dim() - len(tail) + tail.index(what), 0, 0).clone()
    return out


def _flatten(out):
    if isinstance(out, torch.Tensor):
        yield out
    elif isinstance(out, (tuple, list)):
        for o in out:
            yield from _flatten(o)
    elif isinstance(out, dict):
        for o in out.values():
            yield from _flatten(o)
    elif dataclasses.is_dataclass(out):
        for f in dataclasses.fields(out):
            yield from _flatten(getattr(out, f.name))
    elif isinstance(out, torch.nn.Module):
        yield from out.parameters()
        yield from out.buffers()


def _check_empty(spec, option):
    bad = _emptied(spec, option)
    try:
        out = spec.run(**bad)
    except ValueError as exc:
        _mentions_any(exc, [spec.label(n) for n in bad] + list(spec.aliases))
        return
    if spec.empty_ok is not None:
        assert spec.empty_ok(out), (spec.name, option)
        return
    assert not isinstance(out, torch.nn.Module), (
        f"{spec.name} built a module from empty {sorted(bad)}: documented as a ShapeError")
    shapes = [tuple(t.shape) for t in _flatten(out)]
    assert any(0 in s for s in shapes), (spec.name, option, shapes)


# ----------------------------------------------------------------------------- the cases
#
# Every (class, spec, detail) below is one family of generated cases; ``detail`` names the
# corrupted argument and the kind of corruption. Families listed in sig.KNOWN_VIOLATIONS are
# left out of the generated draws and run once, deterministically, as strict xfails.

_NON_FINITE = {"nan": (math.nan,), "inf": (math.inf, -math.inf)}


def families(cls, spec):
    """The details of class ``cls`` that apply to ``spec``."""
    if cls == "shape":
        return [f"{n}:{k}" for n in spec.args for k in _shape_options(spec, n)]
    if cls == "low_dtype":
        return [f"{n}:{d}" for n in spec.args for d in _low_options(spec, n)]
    if cls == "dtype_mismatch":
        return _dtype_args(spec)
    if cls == "device_mismatch":
        return _device_args(spec)
    if cls == "non_finite":
        return [f"{n}:{v}" for n, a in spec.args.items() if a.finite for v in _NON_FINITE]
    if cls == "empty":
        return [f"{how}:{what}" for how, what in _empty_options(spec)]
    raise ValueError(cls)


def _dtype_named(name):
    return getattr(torch, name.removeprefix("torch."))


def build(cls, spec, detail, draw=None):
    """The bad call's case for one family; ``draw`` (hypothesis) picks its free choices."""
    pick = _picker(draw)
    if cls == "shape":
        arg, kind = detail.split(":")
        return arg, kind, _shape_case(spec, arg, kind, draw)
    if cls == "low_dtype":
        arg, dtype = detail.split(":")
        return arg, _dtype_named(dtype), _low_case(spec, arg, _dtype_named(dtype))
    if cls in ("dtype_mismatch", "device_mismatch"):
        return detail
    if cls == "non_finite":
        arg, v = detail.split(":")
        i = pick(list(range(spec.tensors[arg].numel())))
        value = pick(list(_NON_FINITE[v]))
        return arg, (i, value), _finite_case(spec, arg, i, value)
    how, what = detail.split(":")
    return how, what


CHECKS = {"shape": _check_shape, "low_dtype": _check_low,
          "dtype_mismatch": _check_dtype_mismatch, "device_mismatch": _check_device_mismatch,
          "non_finite": _check_non_finite,
          "empty": lambda spec, case: _check_empty(spec, case)}
PER_FAMILY = {"shape": 2, "low_dtype": 1, "dtype_mismatch": 1, "device_mismatch": 1,
              "non_finite": 2, "empty": 1}


def _generated(cls, spec):
    return [f for f in families(cls, spec) if (cls, spec.name, f) not in sig.KNOWN_VIOLATIONS]


@st.composite
def _cases(draw, cls, spec, details):
    detail = draw(st.sampled_from(details))
    return build(cls, spec, detail, draw)


def _run_class(cls, spec):
    details = _generated(cls, spec)
    n = max(2, PER_FAMILY[cls] * len(details) // spec.cost) * SCALE

    @settings(max_examples=n, deadline=None, derandomize=not RANDOM, database=None,
              suppress_health_check=list(HealthCheck))
    @given(_cases(cls, spec, details))
    def inner(case):
        CASES[cls] += 1
        CHECKS[cls](spec, case)

    inner()


def _specs_for(cls):
    return [s.name for s in sig.SPECS if _generated(cls, s)]


@pytest.mark.parametrize("name", _specs_for("shape"))
def test_shape(name):
    _run_class("shape", sig.BY_NAME[name])


@pytest.mark.parametrize("name", _specs_for("low_dtype"))
def test_low_dtype(name):
    _run_class("low_dtype", sig.BY_NAME[name])


@pytest.mark.parametrize("name", _specs_for("dtype_mismatch"))
def test_dtype_mismatch(name):
    _run_class("dtype_mismatch", sig.BY_NAME[name])


@pytest.mark.parametrize("name", _specs_for("device_mismatch"))
def test_device_mismatch(name):
    _run_class("device_mismatch", sig.BY_NAME[name])


@pytest.mark.parametrize("name", _specs_for("non_finite"))
def test_non_finite(name):
    _run_class("non_finite", sig.BY_NAME[name])


@pytest.mark.parametrize("name", _specs_for("empty"))
def test_empty(name):
    _run_class("empty", sig.BY_NAME[name])


def test_known_violations_are_families_of_the_table():
    """Every listed violation names a spec and a family that the table generates."""
    for cls, name, detail in sig.KNOWN_VIOLATIONS:
        assert detail in families(cls, sig.BY_NAME[name]), (cls, name, detail)


@pytest.mark.parametrize(("cls", "name", "detail"), [
    pytest.param(*key, id="-".join(key), marks=pytest.mark.xfail(strict=True, reason=reason))
    for key, reason in sig.KNOWN_VIOLATIONS.items()
])
def test_known_violation(cls, name, detail):
    """The contract violations left in files not edited here: each must still fail."""
    spec = sig.BY_NAME[name]
    CASES["known"] += 1
    CHECKS[cls](spec, build(cls, spec, detail))


# ----------------------------------------------------------------------------- bookkeeping


@pytest.fixture(scope="module", autouse=True)
def _report_case_count():
    yield
    if os.environ.get("TORCHCAM3D_BAD_INPUTS_COUNT"):
        total = sum(CASES.values())
        print(f"\ngenerated bad-input cases: {total} {dict(CASES)}")
