"""The backend registry: name parsing, ``auto``, instances, and per backend the factories of every stage family.

A backend name (``"numpy"``, ``"opencl:gpu"``, ``"warp-cuda:1"``, ``"fixed:B,W"``...) is a base name and an
optional ``:option``. :func:`register_backend` records, for a base name, the factory of its light-field
stages (a :class:`~lfkernels.backend.Backend`) and, optionally, the factories of its ToF stages
(a :class:`~lfkernels.tof.stages.ToFStages`), of its Richardson–Lucy kernels and of its depth stage (the
index gradients of one light field, by default the light-field backend's own gradient stage,
:class:`~lfkernels.depth.GradientStage`); each family looks a name up here and never asks which backend it got.

The interface modules (:mod:`lfkernels.backend`, :mod:`lfkernels.tof.stages`) import no implementation;
this module imports the implementations only inside their factories (pyopencl and warp only when asked for),
so the package's import graph has no cycle (``tools/import_cycles.py`` checks it in CI).
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import Callable, Dict, Optional, Tuple

from .backend import Backend, DeviceArray

__all__ = ["BACKENDS", "FallbackWarning", "auto_name", "available_backends", "get_backend", "get_deconvolution",
           "get_tof_stages", "register_backend", "to_device"]

#: Light-field factories by base name: ``factory()`` for ``name``, ``factory(option)`` for ``name:option``.
BACKENDS: Dict[str, Callable[..., Backend]] = {}
#: ToF factories by base name: ``factory(be) -> ToFStages``, ``be`` the light-field backend of the same name
#: (its device context).
TOF_FACTORIES: Dict[str, Callable[[Backend], object]] = {}
#: Richardson–Lucy factories by base name: ``factory(be)`` returns ``run(planes, kernels, alpha, iterations, eps)``
#: (``planes`` (n, H, W) float64 of largest value 1; ``kernels`` the PSF's normalised kernels, ``alpha`` a
#: :class:`~lfkernels.tof.deconvolution.RadialPSF`'s blend weights or None) returning the n deconvolved
#: planes. None: the float64 FFT reference of :mod:`lfkernels.tof.deconvolution`.
DECONVOLUTION_FACTORIES: Dict[str, Optional[Callable[[Backend], Callable]]] = {}
#: Depth factories by base name: ``factory(be)`` returns the depth family's stage, ``stage(L, bank, border)``
#: -> the index gradients ``(L_i, L_j, L_k, L_l)`` of one light field (:class:`~lfkernels.depth.GradientStage`).
#: None (a name registered without one): the light-field backend's gradient stage.
DEPTH_FACTORIES: Dict[str, Optional[Callable[[Backend], Callable]]] = {}

_instances: Dict[str, Backend] = {}
_tof_instances: Dict[str, object] = {}
#: Base names whose start errors reach the ToF and RL callers as raised (a RuntimeError of the others is a
#: ValueError "does not start here" there, e.g. warp-cuda without a CUDA device).
_RAW_START_ERRORS = ("opencl",)


def register_backend(name: str, factory: Callable[..., Backend], *, tof: Optional[Callable] = None,
                     deconvolution: Optional[Callable] = None, depth: Optional[Callable] = None) -> None:
    """Make ``factory()`` available as ``backend=name`` (and ``factory(option)`` as ``name:option``).

    ``tof``: ``tof(be)`` returns the :class:`~lfkernels.tof.stages.ToFStages` of the light-field backend
    ``be = get_backend(name)``, so that ``name`` also runs the ToF odometry (``lfkernels.tof``);
    ``deconvolution``: ``deconvolution(be)`` returns ``run(planes, kernels, alpha, iterations, eps)``, the
    Richardson–Lucy iterations of :func:`lfkernels.tof.richardson_lucy` on ``planes`` (n, H, W) of largest
    value 1 (``kernels``: the PSF's normalised 2D kernels; ``alpha``: the (len(kernels), H, W) blend weights
    of a radial PSF, or None); ``depth``: ``depth(be)`` returns ``stage(L, bank, border)``, the index gradients
    of one light field for :func:`lfkernels.depth.disparity_from_gradients` (default: ``be``'s own gradient
    stage, :class:`~lfkernels.depth.GradientStage`). A ToF or RL family left out is not served by ``name``.
    Registering a name again replaces its factories and forgets its instances.
    """
    BACKENDS[name] = factory
    DEPTH_FACTORIES[name] = depth
    for table, fam in ((TOF_FACTORIES, tof), (DECONVOLUTION_FACTORIES, deconvolution)):
        table.pop(name, None)
        if fam is not None:
            table[name] = fam
    for cache in (_instances, _tof_instances):
        for key in [k for k in cache if k.partition(":")[0] == name]:
            del cache[key]


def available_backends(family: str = "lf") -> Tuple[str, ...]:
    """Names accepted by ``backend=`` besides ``"auto"``: of the light-field stages (``family="lf"``), the
    ToF stages (``"tof"``), Richardson–Lucy (``"deconvolution"``) or the depth stage (``"depth"``)."""
    tables = {"lf": BACKENDS, "tof": TOF_FACTORIES, "deconvolution": DECONVOLUTION_FACTORIES,
              "depth": DEPTH_FACTORIES}
    if family not in tables:
        raise ValueError(f"family: expected one of {', '.join(tables)}, got {family!r}")
    return tuple(tables[family])


def get_backend(backend) -> Backend:
    """Resolve ``backend`` (a name, ``"auto"`` or a :class:`Backend` instance) to an instance."""
    if isinstance(backend, Backend):
        return backend
    if not isinstance(backend, str):
        raise TypeError(f"backend: expected a backend name or a Backend, got {type(backend).__name__}")
    if backend == "auto":
        return _auto()
    name = backend
    base, _, option = name.partition(":")
    if base not in BACKENDS:
        raise ValueError(f"backend: unknown backend {backend!r}; "
                         f"available: {', '.join(('auto',) + available_backends())}"
                         " (opencl takes a device: 'opencl:<platform or device name>')")
    if name not in _instances:
        _instances[name] = BACKENDS[base](option) if option else BACKENDS[base]()
    return _instances[name]


class FallbackWarning(RuntimeWarning):
    """``backend="auto"`` found OpenCL installed but unable to run here, and chose a slower backend."""


def _auto() -> Backend:
    """The fastest backend that starts here: an OpenCL GPU, warp-cuda, OpenCL on the CPU, Warp on the CPU (1.3–4× the
    NumPy reference's speed where OpenCL cannot run: docs/results/2026-12-24-zen5.md), numpy. An OpenCL GPU comes
    before warp-cuda: on one H200 it ran every estimate 1.2–2.6 times as fast (docs/results/2026-12-24-late-h200.md)."""
    if "auto" not in _instances:
        import ctypes.util

        choice = "numpy"
        # Without an NVIDIA driver library, do not even initialise Warp (it would only say so).
        cuda = bool(ctypes.util.find_library("cuda"))
        names = ("opencl:gpu", "warp-cuda", "opencl", "warp-cpu") if cuda else ("opencl:gpu", "opencl", "warp-cpu")
        why = ""
        for name in names:
            try:
                be = get_backend(name)
            except Exception as exc:  # noqa: BLE001 - a backend that cannot start here is skipped
                why = str(exc) if name == "opencl" else why
                continue
            if name == "opencl:gpu" and cuda and "NVIDIA" not in be.device.vendor.upper():
                continue   # another vendor's GPU (an integrated one) beside a CUDA card: the card, through Warp
            choice = name
            break
        if choice in ("warp-cpu", "numpy") and why and "no OpenCL platform" not in why:
            # OpenCL is installed but cannot run here (a compiler that fails on this CPU): say so once, since
            # what runs instead is several times slower than what the user installed
            warnings.warn(f"backend 'auto': OpenCL cannot run here, so {choice} runs (several times slower); {why}",
                          FallbackWarning, stacklevel=3)
        _instances["auto"] = get_backend(choice)
        _auto_names["auto"] = choice
    return _instances["auto"]


#: The name ``auto`` chose (``"opencl:gpu"``, ``"numpy"``, ...), once it has.
_auto_names: Dict[str, str] = {}


def auto_name(family: str = "lf") -> str:
    """The backend name ``"auto"`` (and ``backend=None`` where no device array decides) means for ``family``:
    the light-field choice of :func:`get_backend` ``("auto")`` where that backend serves the family, else
    ``"numpy"``."""
    _auto()
    name = _auto_names["auto"]
    table = {"lf": BACKENDS, "tof": TOF_FACTORIES, "deconvolution": DECONVOLUTION_FACTORIES,
             "depth": DEPTH_FACTORIES}[family]
    return name if name.partition(":")[0] in table else "numpy"


def _started(name: str, base: str) -> Backend:
    """The light-field backend ``name`` for another stage family (its start errors as the families report them)."""
    if base in _RAW_START_ERRORS:
        return get_backend(name)
    try:
        return get_backend(name)
    except RuntimeError as exc:   # e.g. warp-cuda without a CUDA device: an unusable value here
        raise ValueError(f"backend: {name!r} does not start here: {exc}") from None


def get_tof_stages(backend):
    """The ToF stages of ``backend``: ``"auto"`` (default, None: :func:`auto_name`), ``"numpy"`` (the float64
    reference), ``"opencl[:device]"``, ``"warp-cpu"``, ``"warp-cuda[:N]"``, a registered name with ToF stages,
    or a :class:`~lfkernels.tof.stages.ToFStages`."""
    from .tof.stages import ToFStages

    if isinstance(backend, ToFStages):
        return backend
    name = auto_name("tof") if backend is None or backend == "auto" else backend
    if not isinstance(name, str):
        raise TypeError(f"backend: expected a backend name or ToFStages, got {type(backend).__name__}")
    base = name.partition(":")[0]
    if base not in TOF_FACTORIES:
        raise ValueError(f"backend: the ToF stages run on {available_backends('tof')} (opencl takes a device: "
                         f"'opencl:<name>', warp-cuda an ordinal: 'warp-cuda:1'), got {backend!r}")
    if name not in _tof_instances:
        factory = TOF_FACTORIES[base]
        # the NumPy stages need no light-field backend (any "numpy:..." name gives them, as before)
        _tof_instances[name] = factory(None if factory is _numpy_tof else _started(name, base))
    return _tof_instances[name]


def get_deconvolution(backend) -> Optional[Callable]:
    """The Richardson–Lucy ``run(planes, kernels, alpha, iterations, eps)`` of ``backend`` (``"auto"``, the
    default None: :func:`auto_name`; ``"numpy"``: None, the float64 FFT reference of
    :mod:`lfkernels.tof.deconvolution`)."""
    name = auto_name("deconvolution") if backend is None or backend == "auto" else backend
    base = name.partition(":")[0] if isinstance(name, str) else None
    if base not in DECONVOLUTION_FACTORIES:
        shown = {"opencl": "opencl[:device]", "warp-cuda": "warp-cuda[:N]"}
        names = [f"'{shown.get(n, n)}'" for n in available_backends("deconvolution")]
        listed = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"
        raise ValueError(f"backend: expected {listed}, got {backend!r}")
    factory = DECONVOLUTION_FACTORIES[base]
    if name == "numpy" and factory is None:
        return None
    be = _started(name, base)
    return None if factory is None else factory(be)


def to_device(L, backend="auto", name: str = "L") -> DeviceArray:
    """Validate a light field once and keep it in ``backend``'s memory, for repeated estimates.

    ``L``: a host array (4D or 5D, the rules of :func:`lfkernels.as_lightfield`), or the backend's
    own device array — a ``warp.array`` (4D, float32) on the backend's CUDA device, a
    ``pyopencl.array.Array`` (4D/5D, float32) of the backend's context — wrapped without a copy and
    checked for NaN/inf on the device.

    A kernel backend stores a host array as ``(L - offset) / scale`` in float32, the offset and the
    scale chosen from its range (:func:`lfkernels.device.normalisation`) and recorded in the
    :class:`DeviceArray`: a black level or raw sensor counts keep their texture, and ``L * 1e30``
    does not overflow float32. Results come back in the caller's units. A wrapped native array
    keeps offset 0 and scale 1 — its values are used as they are, so give it one without a large
    offset. Example::

        be = lfk.get_backend("warp-cuda")
        D0, D1 = lfk.to_device(L0, be), lfk.to_device(L1, be)
        est = lfk.estimate_motion(D0, D1, K, robust=False)   # runs on be, no upload
    """
    return get_backend(backend).to_device(L, name)


# ------------------------------------------------------------------------------------------- built-ins
# Each factory imports its implementation when called: pyopencl and warp only when asked for.
def _numpy(option=None):
    from .reference.backend import NumpyBackend

    return NumpyBackend() if option is None else NumpyBackend(option)


def _numpy_tof(be):
    from .tof.reference import NumpyToF

    return NumpyToF()


def _opencl(device=None):
    from .opencl.backend import OpenCLBackend

    return OpenCLBackend(device)


def _opencl_tof(be):
    from .opencl.tof import OpenCLToF

    return OpenCLToF(be)


def _opencl_rl(be):
    from .opencl.deconv import richardson_lucy_planes

    return partial(richardson_lucy_planes, be)


def _warp_cpu(option=None):
    from .warp.backend import warp_cpu

    return warp_cpu(option)


def _warp_cuda(option=None):
    from .warp.backend import warp_cuda

    return warp_cuda(option)


def _warp_tof(be):
    from .warp.tof import WarpToF

    return WarpToF(be)


def _warp_rl(be):
    from .warp.deconv import richardson_lucy_planes

    return partial(richardson_lucy_planes, be)


def _fixed(option=None):
    # the integer model: "fixed", "fixed:B", "fixed:B,W" or "fixed:name=value,..." (lfkernels.fixed.parse_option)
    from .fixed.backend import FixedBackend, parse_option

    return FixedBackend(**parse_option(option)) if option else FixedBackend()


def _register_builtin() -> None:
    register_backend("numpy", _numpy, tof=_numpy_tof)
    DECONVOLUTION_FACTORIES["numpy"] = None          # the float64 FFT reference
    register_backend("opencl", _opencl, tof=_opencl_tof, deconvolution=_opencl_rl)
    register_backend("warp-cpu", _warp_cpu, tof=_warp_tof, deconvolution=_warp_rl)
    register_backend("warp-cuda", _warp_cuda, tof=_warp_tof, deconvolution=_warp_rl)
    register_backend("fixed", _fixed)


_register_builtin()
