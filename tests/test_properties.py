"""Property-based tests of the public entry points, on every CPU backend that starts here.

Entry points: :func:`lfkernels.estimate_motion`, :func:`lfkernels.detect_change`,
:func:`lfkernels.tof.estimate_motion`, :func:`lfkernels.tof.scene_flow`,
:func:`lfkernels.tof.richardson_lucy` and :meth:`lfkernels.Intrinsics.rectified`. Inputs: small random
shapes, synthetic textures (:mod:`lfkernels.synth`, :func:`lfkernels.tof.make_rgbd_scene`) and smooth
random images, every input dtype, constant offsets, scales over sixty decades, NaN / inf samples, and
option values good and bad (zero, negative, NaN, inf, non-integers, strings, bools).

The property, for every call on every backend:

* it returns a finite result — a twist that is finite when ``ok`` and NaN when not, finite fields,
  weights, scores and images — or it raises ``ValueError`` / ``TypeError`` whose message names one of
  the call's arguments (``"tol: expected …"``);
* a value outside an option's documented domain (the rules of :mod:`lfkernels._options`: NaN is not a
  number of iterations, ``2.5`` is not an integer, ``True`` is not a count, a tolerance is positive)
  and a NaN or infinite sample of an image are refused that way, never computed with;
* no other exception escapes, and no ``RuntimeWarning`` leaks (the library's own
  :class:`~lfkernels.IllPosedWarning` is allowed where the result says ``ok=False``);
* the backends agree: all return or all refuse, and the results' ``ok`` is the same everywhere.

Examples are derandomised and few by default (the ``ci`` profile of ``tests/conftest.py``);
``pytest tests/test_properties.py --hypothesis-profile=long`` explores many more. warp-cpu joins only
some examples (it is the slowest CPU backend to start).
"""

from __future__ import annotations

import inspect
import math
import re
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import _backends
import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

import lfkernels as lfk
from lfkernels import synth, tof

# ------------------------------------------------------------------------------------------------
# Backends


def _starts(kind: str, name: str) -> Optional[str]:
    """None when backend ``name`` starts here for ``kind`` ("lf", "tof" or "rl"), else why not."""
    return _backends.why_not_started(name, kind)


def backends(kind: str, with_warp: bool, kwargs: Optional[dict] = None) -> List[str]:
    """The numpy reference and the backends of ``kind`` that ``pytest --backends`` selects and that start
    here (by default the CPU ones: opencl, fixed, warp-cpu); the Warp ones only when asked.

    ``form="lambertian"`` runs on numpy alone: the kernel backends implement the ray-space form only
    and say so (``form: backend … implements the ray-space form only``), as documented.
    """
    if kind == "lf" and (kwargs or {}).get("form") == "lambertian":
        return ["numpy"]
    names = [b for b in _backends.running(kind, ("kernel", "fixed")) if not b.startswith("warp")]
    if with_warp:
        names = names + [b for b in _backends.running(kind, "kernel") if b.startswith("warp")]
    return ["numpy"] + names


def test_cpu_backends_start():
    """Say which selected backends the properties below cannot compare (they skip those)."""
    missing = {b: _starts(k, b) for k in ("lf", "tof") for b in _backends.names(k, ("reference", "kernel", "fixed"),
                                                                                  selected_only=True)
               if _starts(k, b) is not None and b != "warp-cuda"}
    assert _starts("lf", "numpy") is None, _starts("lf", "numpy")
    if missing:
        pytest.skip(f"backends that do not start here, left out of the comparisons: {missing}")


#: How often warp-cpu joins an example: one draw in this many.
WARP_ONE_IN = 4


def _with_warp(data) -> bool:
    return data.draw(st.integers(0, WARP_ONE_IN - 1).map(lambda i: i == WARP_ONE_IN - 1), label="with warp-cpu")


# ------------------------------------------------------------------------------------------------
# Options: a value omitted, good, of either kind, or bad (outside the documented domain)

class _Omit:
    def __repr__(self):
        return "OMIT"


#: An option left out of the call.
OMIT = _Omit()
NAN, INF = float("nan"), float("inf")


@dataclass(frozen=True)
class Spec:
    """An option's values: ``good`` are valid, ``bad`` must be refused, ``either`` may go both ways."""

    good: tuple
    bad: tuple
    either: tuple = ()


@st.composite
def options(draw, specs: Dict[str, Spec]) -> Tuple[dict, set]:
    """Keyword arguments drawn from ``specs`` and the names given a bad value.

    Half the examples have only valid values (so that the numerics run); the others give a bad value
    to one or two options.
    """
    names = sorted(specs)
    bad_names = set() if draw(st.booleans()) else draw(st.sets(st.sampled_from(names), min_size=1, max_size=2))
    kwargs = {}
    for name in names:
        spec = specs[name]
        if name in bad_names:
            kwargs[name] = draw(st.sampled_from(spec.bad))
            continue
        pool = [OMIT, *spec.good, *spec.either]
        value = draw(st.sampled_from(pool))
        if value is not OMIT:
            kwargs[name] = value
    return kwargs, bad_names


def draw_options(data, specs: Dict[str, Spec]) -> Tuple[dict, set]:
    """One draw of :func:`options` (one line of a falsifying example), as copies the test may change."""
    kwargs, bad = data.draw(options(specs), label="options")
    return dict(kwargs), set(bad)


POSITIVE_BAD = (0, 0.0, -1.0, -1e-9, NAN, INF, -INF, "1e-3", True, False, None)
COUNT_BAD = (0, -1, 2.5, NAN, INF, "3", True, False, None)

LF_SOLVER = {
    "robust": Spec(good=(True, False, "cauchy", "huber", "tukey"),
                   bad=("welsch", "", "True", "yes", 1, 0, 2.5, NAN)),
    "max_iter": Spec(good=(1, 2, 5, np.int64(3)), bad=COUNT_BAD, either=(3.0,)),
    "tol": Spec(good=(1e-5, 1e-2, 0.5, 1e-12), bad=POSITIVE_BAD),
    "max_condition": Spec(good=(1e8, 1e12, 1.0, 10.0), bad=(0, 0.5, -1.0, NAN, -INF, "1e8", True, None),
                          either=(INF,)),
    "margin": Spec(good=(None, 0, 1, 2, (0, 0, 1, 1), [2, 2, 2, 2], np.int64(1)),
                   bad=(-1, 1.5, NAN, "1", True, (1, 2, 3), (0, 0, -1, 0), (0, 0, 1.5, 0))),
    "filters": Spec(good=("farid5", "central", {"t": "central", "s": "central", "v": "farid5", "u": "farid5"}),
                    bad=("sobel", 5, None, "")),
    "border": Spec(good=("odd", "reflect"), bad=("zero", "", None, 1)),
    "form": Spec(good=("ray", "lambertian"), bad=("rays", None, 0)),
}

DETECT_ONLY = {
    "k": Spec(good=(10.0, 3, 0.5, 0.0, np.float32(2.0)), bad=(NAN, INF, -INF, "10", True, None), either=(-1.0,)),
    "threshold": Spec(good=(None, 0.0, 1e-3, 1.0, 5), bad=(-1.0, NAN, INF, "0.1", True)),
    "twist": Spec(good=(None, (0.0,) * 6, (0.002, -0.001, 0.003, 0.002, -0.003, 0.002)),
                  bad=((0.0,) * 5, (NAN,) + (0.0,) * 5, (INF,) * 6, "twist", ((0.0,) * 6,) * 2)),
}


# ------------------------------------------------------------------------------------------------
# The property


#: Other names by which a message may name an argument (the light field is ``L`` in the docs).
ALIASES = {"L0": ("L",), "L1": ("L",)}


def _params(fn) -> Tuple[str, ...]:
    """The names of ``fn``'s parameters: an error message must name one of them."""
    return tuple(inspect.signature(fn).parameters)


def _names_argument(message: str, names: Sequence[str]) -> bool:
    for name in names:
        for n in (name, *ALIASES.get(name, ())):
            if re.search(rf"(?<![A-Za-z0-9_]){re.escape(n)}(?![A-Za-z0-9_])", message):
                return True
    return False


@dataclass
class Outcome:
    backend: str
    result: object = None
    error: Optional[BaseException] = None
    leaked: List[warnings.WarningMessage] = field(default_factory=list)
    ill_posed: bool = False


def attempt(backend: str, fn: Callable[[], object]) -> Outcome:
    """Call ``fn`` recording every warning; any ``Exception`` is kept, not raised."""
    out = Outcome(backend)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out.result = fn()
        except Exception as exc:  # noqa: BLE001 - the property judges every exception
            out.error = exc
    for w in caught:
        if issubclass(w.category, lfk.IllPosedWarning):
            out.ill_posed = True
        elif issubclass(w.category, RuntimeWarning):
            out.leaked.append(w)
    return out


def _fail(call: str, o: Outcome, what: str):
    raise AssertionError(f"{call} on {o.backend}: {what}") from o.error


def check(call: str, outcomes: List[Outcome], names: Sequence[str], bad: set,
          check_result: Callable[[object], Optional[str]], ok_of=lambda r: None) -> None:
    """Assert the property over one call's outcomes on every backend (module docstring)."""
    for o in outcomes:
        if o.leaked:
            w = o.leaked[0]
            _fail(call, o, f"leaked {w.category.__name__}: {w.message} ({w.filename}:{w.lineno})")
        if o.error is not None:
            e = o.error
            if not isinstance(e, (ValueError, TypeError)):
                _fail(call, o, f"raised {type(e).__module__}.{type(e).__name__}: {e}")
            if not _names_argument(str(e), names):
                _fail(call, o, f"{type(e).__name__} names no argument of the call: {e}")
            continue
        if bad:
            _fail(call, o, f"accepted invalid {sorted(bad)} and returned {type(o.result).__name__}")
        problem = check_result(o.result)
        if problem:
            _fail(call, o, problem)
        ok = ok_of(o.result)
        if o.ill_posed and ok is not False:
            _fail(call, o, f"IllPosedWarning with ok={ok}")
    raised = [o.backend for o in outcomes if o.error is not None]
    if raised and len(raised) != len(outcomes):
        errors = {o.backend: f"{type(o.error).__name__}: {o.error}" for o in outcomes if o.error is not None}
        _fail(call, outcomes[0], f"backends disagree: {raised} raised {errors}, the others returned")
    oks = {o.backend: ok_of(o.result) for o in outcomes if o.error is None}
    if len(set(oks.values())) > 1 and not _beyond_fixed_precision(outcomes):
        extra = {o.backend: getattr(o.result, "reason", "") or f"condition {getattr(o.result, 'condition', '?')}"
                 for o in outcomes}
        _fail(call, outcomes[0], f"backends disagree on ok: {oks} ({extra})")


#: Condition number beyond which the integer datapath (``fixed``, 10-bit input by default) may find the
#: quantised normal matrix singular where float32 still solves it (docs/reliability.md); the default
#: ``max_condition`` of the light-field entry points is this value, so default calls agree.
FIXED_CONDITION_LIMIT = 1e6


def _beyond_fixed_precision(outcomes: List[Outcome]) -> bool:
    """Only ``fixed`` disagrees, on a system conditioned beyond its precision (a documented difference)."""
    floats = [o for o in outcomes if o.backend != "fixed" and o.error is None]
    fixed = [o for o in outcomes if o.backend == "fixed" and o.error is None]
    if not fixed or not floats or len({bool(o.result.ok) for o in floats}) > 1:
        return False
    return all(getattr(o.result, "condition", 0.0) > FIXED_CONDITION_LIMIT for o in floats + fixed)


def _finite(name: str, x) -> Optional[str]:
    a = np.asarray(x)
    if not np.all(np.isfinite(a)):
        return f"{name} not finite ({int(np.size(a) - np.isfinite(a).sum())} of {a.size} samples)"
    return None


def _is_bool(x) -> bool:
    return isinstance(x, (bool, np.bool_))


def _twist_problem(res) -> Optional[str]:
    if not _is_bool(res.ok):
        return f"ok is {type(res.ok).__name__}, not a bool"
    tw = np.asarray(res.twist)
    if tw.shape != (6,):
        return f"twist of shape {tw.shape}"
    if res.ok and not np.all(np.isfinite(tw)):
        return f"ok=True with a non-finite twist {tw}"
    if not res.ok and not np.all(np.isnan(tw)):
        return f"ok=False ({res.reason}) with a twist that is not NaN {tw}"
    return None


def _call_repr(fn: str, args: str, kwargs: dict) -> str:
    return f"{fn}({', '.join([args] * bool(args) + [f'{k}={v!r}' for k, v in kwargs.items()])})"


# ------------------------------------------------------------------------------------------------
# Light fields


@dataclass(frozen=True)
class LFRecipe:
    """How :func:`make_lf` builds a light-field pair (printed by hypothesis as the reproducer)."""

    kind: str                      # "plane" (synth), "smooth", "constant", "same", "noise"
    shape: Tuple[int, int, int, int]
    channels: Optional[int]        # None: 4D arrays
    seed: int = 0
    dtype: str = "float64"
    scale: float = 1.0             # float dtypes: L·scale + offset·scale
    offset: float = 0.0            # relative to the scale (integer dtypes: added to the integer values)
    nonfinite: Optional[Tuple[str, int, int]] = None   # (value, frame, flat index)


@lru_cache(maxsize=32)
def _base_lf(kind: str, shape: Tuple[int, int, int, int], channels: int, seed: int):
    """Float64 (T, S, V, U, C) pair of values about [0, 1], and its intrinsics."""
    T, S = shape[:2]
    K = lfk.Intrinsics.rectified(0.01, 100.0, shape)
    if kind in ("plane", "same"):
        case = synth.make_scene("plane", shape=shape, channels=channels, seed=seed, supersample=1)
        L0 = case.L0.reshape(shape + (channels,))
        L1 = L0 if kind == "same" else case.L1.reshape(shape + (channels,))
        return L0, L1, case.intrinsics
    rng = np.random.default_rng(seed)
    if kind == "constant":
        L0 = np.full(shape + (channels,), 0.5)
        return L0, L0, K
    if kind == "noise":
        return rng.random(shape + (channels,)), rng.random(shape + (channels,)), K
    # "smooth": a random smooth image (wavelengths of a few pixels) on a fronto-parallel plane: each view
    # sees it shifted by a disparity, frame 1 by a further sub-pixel image motion.
    tex = synth.Texture.random(rng, 3.0, 12.0, channels)
    d = rng.uniform(-0.5, 0.5)
    m = rng.uniform(-0.3, 0.3, 2)
    t, s, v, u = np.meshgrid(*(np.arange(n, dtype=np.float64) for n in shape), indexing="ij")
    xy = np.stack([u + d * (s - (S - 1) / 2), v + d * (t - (T - 1) / 2)], axis=-1).reshape(-1, 2)
    L0 = tex(xy).reshape(shape + (channels,))
    L1 = tex(xy + m).reshape(shape + (channels,))
    return L0, L1, K


INT_SCALE = {"uint8": 255, "uint16": 65535, "int16": 30000, "int32": 2 ** 30, "int64": 2 ** 40}


def make_lf(r: LFRecipe):
    """``(L0, L1, intrinsics)`` of a recipe."""
    L0, L1, K = _base_lf(r.kind, r.shape, r.channels or 1, r.seed)
    pair = []
    for L in (L0, L1):
        L = np.clip(L, 0.0, 1.0)
        if r.dtype in INT_SCALE:
            x = np.round(L * (INT_SCALE[r.dtype] * r.scale)) + r.offset
            x = x.astype(r.dtype)
        else:
            x = (L * r.scale + r.offset * r.scale).astype(r.dtype)
        if r.channels is None:
            x = x[..., 0]
        pair.append(np.ascontiguousarray(x))
    if r.nonfinite is not None:
        value, frame, index = r.nonfinite
        pair[frame].reshape(-1)[index % pair[frame].size] = float(value)
    return pair[0], pair[1], K


#: Scales of float light fields: sign and decade (1e-30 … 1e30).
SCALES = st.tuples(st.sampled_from([1.0, -1.0]), st.integers(-30, 30)).map(lambda p: p[0] * 10.0 ** p[1])
OFFSETS = st.sampled_from([0.0, 0.5, -3.0, 10.0, 1e3, -1e3, 1e6])


@st.composite
def lf_recipes(draw) -> LFRecipe:
    # five views along t and s fit the default filters' support; three or four need others (or are refused)
    views = st.sampled_from([5, 3, 5, 4])
    shape = (draw(views), draw(views), draw(st.integers(8, 20)), draw(st.integers(8, 20)))
    kind = draw(st.sampled_from(["plane", "smooth", "plane", "smooth", "noise", "same", "constant"]))
    channels = draw(st.sampled_from([None, 1, 3]))
    seed = draw(st.integers(0, 3))
    dtype = draw(st.sampled_from(["float64", "float32", "uint8", "uint16", "int16", "int32", "int64"]))
    if dtype in INT_SCALE:
        # integer values: the full scale of the dtype or less; signed dtypes may sit below zero
        scale = draw(st.sampled_from([1.0, 0.01, 1.0 / INT_SCALE[dtype]]))
        signed = dtype.startswith("int")
        offset = float(draw(st.sampled_from([0, -(INT_SCALE[dtype] // 2)] if signed else [0])))
        nonfinite = None
    else:
        scale = draw(SCALES)
        offset = draw(OFFSETS)
        nonfinite = None
        if draw(st.integers(0, 4)) == 0:
            nonfinite = (draw(st.sampled_from(["nan", "inf", "-inf"])), draw(st.integers(0, 1)),
                         draw(st.integers(0, 10 ** 6)))
    return LFRecipe(kind, shape, channels, seed, dtype, scale, offset, nonfinite)


def _lf_result_problem(est) -> Optional[str]:
    p = _twist_problem(est)
    if p:
        return p
    if est.weights is not None:
        return _finite("weights", est.weights) or (None if np.all(est.weights >= 0) else "negative weights")
    return None


def _detect_result_problem(chg, L0) -> Optional[str]:
    for name in ("twist", "residual", "L_tau", "score"):
        p = _finite(name, getattr(chg, name))
        if p:
            return p
    if chg.residual.shape != np.shape(L0):
        return f"residual of shape {chg.residual.shape} for L0 of shape {np.shape(L0)}"
    if not math.isfinite(chg.threshold):
        return f"threshold {chg.threshold}"
    if chg.mask.dtype != bool or chg.mask.shape != np.shape(L0)[2:4]:
        return f"mask {chg.mask.dtype} {chg.mask.shape}"
    if any(math.isnan(v) for v in chg.power_db.values()):
        return f"NaN in power_db {chg.power_db}"
    if chg.estimate is not None and not chg.estimate.ok:
        return "returned with a refused motion estimate"
    return None


@pytest.mark.slow
@given(recipe=lf_recipes(), data=st.data())
def test_estimate_motion_property(recipe, data):
    L0, L1, K = make_lf(recipe)
    specs = dict(LF_SOLVER)
    specs["weights"] = Spec(good=(None, "ones", "halves"), bad=("negative", "nan", "shape"))
    kwargs, bad = draw_options(data, specs)
    call = _call_repr("estimate_motion", "L0, L1, K", kwargs)
    if "weights" in kwargs:
        kwargs["weights"] = _weights(kwargs["weights"], L0)
    if recipe.nonfinite is not None:
        bad.add(("L0", "L1")[recipe.nonfinite[1]])
    bes = backends("lf", _with_warp(data), kwargs)
    note(call)
    outs = [attempt(b, lambda b=b: lfk.estimate_motion(L0, L1, K, backend=b, **kwargs)) for b in bes]
    check(call, outs, _params(lfk.estimate_motion), bad, _lf_result_problem, ok_of=lambda r: bool(r.ok))


def _weights(kind, L0):
    if kind is None:
        return None
    shape = np.shape(L0)
    w = np.ones(shape[:4])
    if kind == "halves":
        w[..., : shape[3] // 2] = 0.0
    elif kind == "negative":
        w[0, 0, 0, 0] = -1.0
    elif kind == "nan":
        w[0, 0, 0, 0] = NAN
    elif kind == "shape":
        w = np.ones(shape[:3])
    return w


@pytest.mark.slow
@given(recipe=lf_recipes(), data=st.data())
def test_detect_change_property(recipe, data):
    L0, L1, K = make_lf(recipe)
    kwargs, bad = draw_options(data, {**LF_SOLVER, **DETECT_ONLY})
    if kwargs.get("twist") is not None and "twist" not in bad:
        bad -= {"robust", "max_iter", "tol", "max_condition"}     # no estimate: the solver's options go unused
    if recipe.nonfinite is not None:
        bad.add(("L0", "L1")[recipe.nonfinite[1]])
    bes = backends("lf", _with_warp(data), kwargs)
    call = _call_repr("detect_change", "L0, L1, K", kwargs)
    note(call)
    outs = [attempt(b, lambda b=b: lfk.detect_change(L0, L1, K, backend=b, **kwargs)) for b in bes]
    check(call, outs, _params(lfk.detect_change), bad, lambda r: _detect_result_problem(r, L0),
          ok_of=lambda r: None if r.estimate is None else bool(r.estimate.ok))


# ------------------------------------------------------------------------------------------------
# ToF / RGB-D frames


@dataclass(frozen=True)
class ToFRecipe:
    """How :func:`make_rgbd` builds an RGB-D pair from :func:`lfkernels.tof.make_rgbd_scene`."""

    shape: Tuple[int, int]
    seed: int = 0
    step: float = 1.0                 # the camera motion, in units of a small default twist
    object_fraction: float = 0.0
    intensity: str = "float64"        # dtype of I0, I1
    scale: float = 1.0                # float intensities: I·scale + offset·scale
    offset: float = 0.0
    depth: str = "float64"            # "uint16": millimetres (needs depth_scale=1000)
    depth_factor: float = 1.0         # float depth times this
    nonfinite: Optional[Tuple[str, str, int]] = None   # (value, "I0"/"I1"/"Z0"/"Z1", flat index)


TOF_TWIST = np.array([0.004, -0.002, 0.003, 0.0008, -0.0012, 0.0006])


@lru_cache(maxsize=32)
def _base_rgbd(shape, seed, step, object_fraction):
    focal = 130.0 * shape[1] / 160.0     # the default field of view at this width
    return tof.make_rgbd_scene(tuple(TOF_TWIST * step), shape=shape, focal=focal, object_fraction=object_fraction,
                               seed=seed)


def make_rgbd(r: ToFRecipe):
    """``(I0, Z0, I1, Z1, K, A0)`` of a recipe."""
    c = _base_rgbd(r.shape, r.seed, r.step, r.object_fraction)
    out = {}
    for name, I in (("I0", c.I0), ("I1", c.I1)):
        I = np.clip(I, 0.0, 1.0)
        if r.intensity in INT_SCALE:
            out[name] = np.round(I * INT_SCALE[r.intensity] * min(r.scale, 1.0)).astype(r.intensity)
        else:
            out[name] = (I * r.scale + r.offset * r.scale).astype(r.intensity)
    for name, Z in (("Z0", c.Z0), ("Z1", c.Z1)):
        if r.depth == "uint16":
            out[name] = np.round(np.nan_to_num(Z) * 1000.0).astype(np.uint16)
        else:
            out[name] = (Z * r.depth_factor).astype(r.depth)
    if r.nonfinite is not None:
        value, name, index = r.nonfinite
        a = out[name]
        if a.dtype.kind == "f":
            a.reshape(-1)[index % a.size] = float(value)
    return out["I0"], out["Z0"], out["I1"], out["Z1"], c.K, c.A0


@st.composite
def rgbd_recipes(draw) -> ToFRecipe:
    shape = (draw(st.integers(20, 36)), draw(st.integers(24, 44)))
    intensity = draw(st.sampled_from(["float64", "float32", "uint8", "uint16", "float64", "float32", "int32"]))
    scale, offset = 1.0, 0.0
    if intensity in ("float64", "float32"):
        scale, offset = draw(SCALES.map(abs)), draw(st.sampled_from([0.0, 0.5, 10.0, 1e3, 1e6]))
    elif intensity != "int32":
        scale = draw(st.sampled_from([1.0, 0.01]))
    depth = draw(st.sampled_from(["float64", "float32", "uint16"]))
    depth_factor = 1.0 if depth == "uint16" else draw(st.sampled_from([1.0, 1e-3, 0.1, 10.0, 1e-30]))
    nonfinite = None
    if draw(st.integers(0, 5)) == 0:
        nonfinite = (draw(st.sampled_from(["nan", "inf", "-inf"])), draw(st.sampled_from(["Z0", "Z1", "I0", "I1"])),
                     draw(st.integers(0, 10 ** 6)))
    return ToFRecipe(shape, draw(st.integers(0, 2)), draw(st.sampled_from([1.0, 0.0, 3.0])),
                     draw(st.sampled_from([0.0, 0.15])), intensity, scale, offset, depth, depth_factor, nonfinite)


def _depth_scale_spec(r: ToFRecipe) -> Spec:
    """``depth_scale``: millimetre depth needs it (left out now and then: that must be refused)."""
    if r.depth == "uint16":
        return Spec(good=(1000.0, 1000, np.float32(1000.0)) * 2 + (OMIT,), bad=(0, -1000.0, NAN, INF, "1000", True))
    return Spec(good=(None,), bad=(0, -1000.0, NAN, INF, "1000", True))


def _rgbd_bad(r: ToFRecipe, kwargs: dict) -> set:
    """Data that must be refused: non-finite intensity samples, integer intensity without a full scale,
    integer depth without ``depth_scale`` (NaN / inf depth is an invalid sample, not an error)."""
    bad = set()
    if r.nonfinite is not None and r.nonfinite[1].startswith("I") and r.intensity in ("float64", "float32"):
        bad.add(r.nonfinite[1])
    if r.intensity == "int32":
        bad.add("I0")
    if r.depth == "uint16" and "depth_scale" not in kwargs:
        bad.add("Z0")
    return bad


TOF_FRAME = {
    "noise": Spec(good=("kinect", "tof", "uniform"), bad=("gauss", "", None, 1)),
    "max_depth_jump": Spec(good=(0.1, 0.5, 0.02), bad=(0, -0.1, NAN, INF, "0.1", True, None)),
    "filters": Spec(good=("farid5", "central"), bad=("sobel", None, 3)),
}

TOF_MOTION = {
    **TOF_FRAME,
    "robust": Spec(good=(True, False, "tukey", "cauchy", "huber"), bad=("welsch", "", 1, 0, 2.5, NAN)),
    "levels": Spec(good=(None, 1, 2), bad=(0, -1, 2.5, NAN, INF, "2", True), either=(2.0, 12)),
    "iterations": Spec(good=(1, 5, 20, (5, 3), np.int64(4)), bad=(0, -1, 2.5, NAN, INF, "5", True, (5, 0), (5, 2.5)),
                       either=(5.0, (5, 3, 2, 1, 1, 1, 1))),
    "tol": Spec(good=(1e-3, 1e-6, 0.5), bad=POSITIVE_BAD),
    "one_shot": Spec(good=(True, False), bad=(1, 0, "no", None, NAN)),
    "channels": Spec(good=("both", "intensity", "range"), bad=("depth", "", None)),
    "max_condition": Spec(good=(1e8, 1e12, 1.0), bad=(0, 0.5, -1.0, NAN, -INF, "1e8", True, None), either=(INF,)),
    "min_overlap": Spec(good=(0.2, 0.0, 0.9, 1.0), bad=(-0.1, 1.5, NAN, INF, "0.2", True, None)),
    "init": Spec(good=(None, (0.0,) * 6, tuple(TOF_TWIST)), bad=((0.0,) * 5, (NAN,) * 6, (INF,) + (0.0,) * 5, "x")),
    "finest_level": Spec(good=(0, 1), bad=(-1, 1.5, NAN, "0", True, None)),
}


def _odometry_problem(o) -> Optional[str]:
    p = _twist_problem(o)
    if p:
        return p
    if o.weights is not None:
        return _finite("weights", o.weights) or (None if np.all(o.weights >= 0) else "negative weights")
    return None


@given(recipe=rgbd_recipes(), data=st.data())
def test_tof_estimate_motion_property(recipe, data):
    I0, Z0, I1, Z1, K, A0 = make_rgbd(recipe)
    specs = dict(TOF_MOTION)
    specs["depth_scale"] = _depth_scale_spec(recipe)
    specs["amplitude"] = Spec(good=(None, "A0"), bad=("shape",))
    kwargs, bad = draw_options(data, specs)
    call = _call_repr("tof.estimate_motion", "I0, Z0, I1, Z1, K", kwargs)
    if "amplitude" in kwargs:
        kwargs["amplitude"] = {None: None, "A0": A0, "shape": A0[:-1]}[kwargs["amplitude"]]
        if kwargs.get("noise") != "tof":
            bad.discard("amplitude")       # only noise="tof" reads it
    if kwargs.get("one_shot") is True:
        bad -= {"levels", "iterations"}    # one_shot builds no pyramid and does not iterate
    bad |= _rgbd_bad(recipe, kwargs)
    bes = backends("tof", _with_warp(data))
    note(call)
    outs = [attempt(b, lambda b=b: tof.estimate_motion(I0, Z0, I1, Z1, K, backend=b, **kwargs)) for b in bes]
    check(call, outs, _params(tof.estimate_motion), bad, _odometry_problem, ok_of=lambda r: bool(r.ok))


SCENE_FLOW = {
    **TOF_FRAME,
    "window": Spec(good=(9, 3, 5, 7, np.int64(5)), bad=(1, 2, 4, 0, -3, 2.5, NAN, INF, "9", True, None), either=(9.0,)),
    "intensity_sigma": Spec(good=(0.01, 1.0, 1e-4), bad=POSITIVE_BAD),
    "range_noise": Spec(good=(None, 0.005, 1e-3), bad=(0, -1.0, NAN, INF, "0.005", True)),
    "max_condition": Spec(good=(1e4, 1e8, 1.0), bad=(0, 0.5, -1.0, NAN, -INF, "1e4", True, None), either=(INF,)),
    "min_fraction": Spec(good=(0.5, 0.0, 1.0, 0.25), bad=(-0.1, 1.5, NAN, INF, "0.5", True, None)),
}


def _scene_flow_problem(sf, shape) -> Optional[str]:
    if sf.flow.shape != tuple(shape) + (3,):
        return f"flow of shape {sf.flow.shape}"
    if sf.valid.dtype != bool:
        return f"valid of dtype {sf.valid.dtype}"
    p = _finite("flow[valid]", sf.flow[sf.valid])
    if p:
        return p
    if not np.all(np.isnan(sf.flow[~sf.valid])):
        return "flow outside valid is not NaN"
    if np.any(np.isnan(sf.condition)):
        return "NaN in condition"
    if np.any(sf.count < 0):
        return "negative count"
    return None


@given(recipe=rgbd_recipes(), data=st.data())
def test_scene_flow_property(recipe, data):
    I0, Z0, I1, Z1, K, _ = make_rgbd(recipe)
    specs = dict(SCENE_FLOW)
    specs["depth_scale"] = _depth_scale_spec(recipe)
    kwargs, bad = draw_options(data, specs)
    bad |= _rgbd_bad(recipe, kwargs)
    call = _call_repr("tof.scene_flow", "I0, Z0, I1, Z1, K", kwargs)
    note(call)
    outs = [attempt("numpy", lambda: tof.scene_flow(I0, Z0, I1, Z1, K, **kwargs))]
    check(call, outs, _params(tof.scene_flow), bad, lambda r: _scene_flow_problem(r, np.shape(I0)))


# ------------------------------------------------------------------------------------------------
# Richardson–Lucy


@dataclass(frozen=True)
class RLRecipe:
    shape: Tuple[int, int]
    kind: str = "smooth"            # "smooth", "zeros", "spikes", "complex"
    dtype: str = "float64"
    scale: float = 1.0
    psf: str = "gauss"              # "gauss", "box", "random", "delta", and bad ones
    seed: int = 0
    nonfinite: Optional[Tuple[str, int]] = None


PSF_BAD = ("even", "zero", "negative", "nan", "1d")


def make_rl(r: RLRecipe):
    """``(g, psf)`` of a recipe."""
    rng = np.random.default_rng(r.seed)
    H, W = r.shape
    y, x = np.mgrid[0:H, 0:W]
    base = 0.5 + 0.4 * np.sin(x / 2.3 + r.seed) * np.cos(y / 3.1)
    if r.kind == "zeros":
        base = np.zeros((H, W))
    elif r.kind == "spikes":
        base = np.zeros((H, W))
        base.reshape(-1)[rng.integers(0, H * W, 3)] = 1.0
    if r.kind == "complex":
        g = (base * r.scale) * np.exp(1j * (x + y) / 5.0)
        g = g.astype(np.complex64 if r.dtype == "float32" else np.complex128)
    elif r.dtype in INT_SCALE:
        g = np.round(base * INT_SCALE[r.dtype] * min(r.scale, 1.0)).astype(r.dtype)
    else:
        g = (base * r.scale).astype(r.dtype)
    if r.nonfinite is not None and g.dtype.kind in "fc":
        g.reshape(-1)[r.nonfinite[1] % g.size] = (complex(r.nonfinite[0]) if g.dtype.kind == "c"
                                                  else float(r.nonfinite[0]))
    psf = {"gauss": lambda: np.exp(-(np.mgrid[-2:3, -2:3] ** 2).sum(0) / 2.0),
           "box": lambda: np.ones((3, 3)),
           "random": lambda: rng.random((5, 3)),
           "delta": lambda: np.ones((1, 1)),
           "even": lambda: np.ones((2, 2)),
           "zero": lambda: np.zeros((3, 3)),
           "negative": lambda: np.array([[0.0, -1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 0.0]]),
           "nan": lambda: np.full((3, 3), NAN),
           "1d": lambda: np.ones(3)}[r.psf]()
    return g, psf


@st.composite
def rl_recipes(draw) -> RLRecipe:
    shape = (draw(st.integers(6, 20)), draw(st.integers(6, 20)))
    kind = draw(st.sampled_from(["smooth", "zeros", "spikes", "complex"]))
    dtype = draw(st.sampled_from(["float64", "float32"] if kind == "complex" else
                                 ["float64", "float32", "uint8", "uint16", "int32"]))
    scale = draw(SCALES.map(abs)) if dtype in ("float64", "float32") else draw(st.sampled_from([1.0, 0.01]))
    psf = draw(st.sampled_from(["gauss", "box", "random", "delta", *PSF_BAD]))
    nonfinite = None
    if dtype in ("float64", "float32") and draw(st.integers(0, 4)) == 0:
        nonfinite = (draw(st.sampled_from(["nan", "inf", "-inf"])), draw(st.integers(0, 10 ** 6)))
    return RLRecipe(shape, kind, dtype, scale, psf, draw(st.integers(0, 3)), nonfinite)


RL_OPTIONS = {
    "iterations": Spec(good=(0, 1, 5, 12, np.int64(3)), bad=(-1, 2.5, NAN, INF, "5", True, None), either=(5.0,)),
    "eps": Spec(good=(1e-12, 1e-6, 1e-3), bad=(-1e-12, NAN, INF, "1e-12", True, None), either=(0.0,)),
}


def _rl_problem(f, g) -> Optional[str]:
    if np.shape(f) != np.shape(g):
        return f"result of shape {np.shape(f)} for g of shape {np.shape(g)}"
    p = _finite("result", f)
    if p:
        return p
    if not np.iscomplexobj(g) and np.any(np.asarray(f) < 0):
        return "negative values from non-negative data"
    return None


@given(recipe=rl_recipes(), data=st.data())
def test_richardson_lucy_property(recipe, data):
    g, psf = make_rl(recipe)
    specs = dict(RL_OPTIONS)
    if recipe.kind == "complex":
        specs["offset"] = Spec(good=(None, "2max"), bad=("half", NAN, INF, "1", True))
    kwargs, bad = draw_options(data, specs)
    call = _call_repr("tof.richardson_lucy", "g, psf", kwargs)
    if "offset" in kwargs and isinstance(kwargs["offset"], str) and kwargs["offset"] in ("2max", "half"):
        m = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else 1.0
        kwargs["offset"] = 2.0 * m if kwargs["offset"] == "2max" else 0.5 * m
        if m == 0.0 and "offset" in bad:
            bad.discard("offset")         # half of a zero maximum is still at least max|g|
    if recipe.psf in PSF_BAD:
        bad.add("psf")
    if recipe.nonfinite is not None:
        bad.add("g")
    bes = backends("rl", _with_warp(data))
    note(call)
    outs = [attempt(b, lambda b=b: tof.richardson_lucy(g, psf, backend=b, **kwargs)) for b in bes]
    check(call, outs, _params(tof.richardson_lucy), bad, lambda f: _rl_problem(f, g))


# ------------------------------------------------------------------------------------------------
# Intrinsics.rectified


POSITIVE_PAIRS = Spec(good=(0.01, 1.0, 100.0, (0.01, 0.02), [1.0, 2.0], np.float32(0.5), 3),
                      bad=(0, 0.0, -1.0, NAN, INF, "0.01", (1.0, 2.0, 3.0), (1.0, NAN), (1.0, -1.0), None, True, ()),
                      either=(1e-300, 1e300, (1e-300, 1e300)))

RECTIFIED = {
    "baseline": POSITIVE_PAIRS,
    "focal_px": POSITIVE_PAIRS,
    "shape": Spec(good=((9, 9, 64, 64), (1, 1, 1, 1), (3, 5, 8, 12, 3), [5, 5, 10, 10], (np.int64(5),) * 4),
                  bad=((9, 9, 0, 5), (9, 9, 5), (9, 9, 5, 5, 1, 1), (9, 9, 5.5, 5), (9, 9, -5, 5), (9, 9, NAN, 5),
                       "abcd", 5, None, (True, 9, 5, 5), (9, 9, "5", 5)),
                  either=((9.0, 9.0, 5.0, 5.0),)),
    "D": Spec(good=(1.0, 2, 1e-3, 100.0), bad=(0, 0.0, -1.0, NAN, INF, "1", True, None), either=(1e-300, 1e300)),
}


def _intrinsics_problem(K) -> Optional[str]:
    if not isinstance(K, lfk.Intrinsics):
        return f"returned {type(K).__name__}"
    H = np.asarray(K.H)
    if H.shape != (5, 5):
        return f"H of shape {H.shape}"
    return _finite("H", H) or _finite("D", K.D)


@given(data=st.data())
def test_intrinsics_rectified_property(data):
    specs = dict(RECTIFIED)
    kwargs, bad = draw_options(data, specs)
    for name in ("baseline", "focal_px", "shape"):        # required arguments
        if name not in kwargs and name not in bad:
            kwargs[name] = specs[name].good[0]
    call = _call_repr("Intrinsics.rectified", "", kwargs)
    note(call)
    outs = [attempt("numpy", lambda: lfk.Intrinsics.rectified(**kwargs))]
    check(call, outs, _params(lfk.Intrinsics.rectified), bad, _intrinsics_problem)
