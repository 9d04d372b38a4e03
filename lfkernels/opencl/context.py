"""The OpenCL device context: what every stage family (light field, ToF, Richardson–Lucy) needs, once per device.

An :class:`OpenCLContext` owns, for one OpenCL device:

* the device, its ``pyopencl.Context`` and one in-order command queue;
* a memory pool (``pyopencl.tools.MemoryPool``) for scratch buffers: a buffer goes back to the pool when its
  last reference dies, so a repeated estimate neither allocates nor page-faults fresh memory;
* the launch geometry the kernels are built for: ``is_cpu``, ``interleave`` (the kernels' ``INTERLEAVE``:
  a contiguous chunk per work-item on a CPU, interleaved items on a GPU) and ``groups`` (the fixed number of
  work-groups of a reduction);
* the programs built on it, memoised by (source files, build options): :meth:`OpenCLContext.program`.

Why once per device: a program is built per ``pyopencl.Context``, and buffers, arrays and kernels of one
context cannot be used with another. With one context per device, the light-field backend, its ToF stages
and Richardson–Lucy build each program once and pass buffers and pyopencl arrays to one another;
:func:`get_context` hands out that one context (two backend names that pick the same device share it).

Device choice (:func:`pick_device`): a case-insensitive substring of ``"<platform name>: <device name>"``,
``gpu`` or ``cpu`` (the first device of that type), or the environment variable ``LFKERNELS_OPENCL_DEVICE``
holding one of these; by default the first CPU device (PoCL from PyPI), else the first device. The device
must have ``cl_khr_fp64`` (the kernels accumulate in double).

pyopencl is imported only when a context is made (or devices are listed).
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

__all__ = ["ARG_INFO", "BANDS_DTYPE", "ENV", "OpenCLContext", "SLAB_DTYPE", "STRUCTS", "compiler_error", "get_context",
           "kernel_source", "list_devices", "pick_device", "typed_kernels"]

ENV = "LFKERNELS_OPENCL_DEVICE"
#: Build option that keeps the kernels' argument types (for :func:`typed_kernels`).
ARG_INFO = "-cl-kernel-arg-info"

_SLAB_FIELDS = ["T", "S", "V", "U", "C", "j0", "j1", "i0", "i1", "l0", "l1", "k0", "k1", "jo"]
#: ``slab_t`` of ``kernels/common.cl``: the light field's shape and the slab a launch covers.
SLAB_DTYPE = np.dtype([(f, np.int32) for f in _SLAB_FIELDS])
#: ``bands_t`` of ``kernels/gradients.cl``: the banded filter tables' sizes and offsets.
BANDS_DTYPE = np.dtype([(f, np.int32, (4,)) for f in ("n", "W", "offP", "offD", "offlo")])
#: The struct types the kernels of ``kernels/*.cl`` take by value, by their OpenCL name.
STRUCTS = {"slab_t": SLAB_DTYPE, "bands_t": BANDS_DTYPE}


# ---------------------------------------------------------------------- sources and typed kernels
def kernel_source(names: Sequence[str]) -> str:
    """The OpenCL C program: the files ``names`` of ``kernels/`` concatenated in dependency order.

    Installed, the sources are the package data ``lfkernels.kernels``; run from a checkout
    (``PYTHONPATH=.``), they are read from the repository's ``kernels/`` folder.
    """
    try:
        folder = resources.files("lfkernels.kernels")
    except ModuleNotFoundError:
        folder = Path(__file__).resolve().parents[2] / "kernels"
    return "\n".join(folder.joinpath(name).read_text() for name in names)


def typed_kernels(prg, names, structs=None) -> dict:
    """``{name: kernel}`` of ``prg`` with the types of their by-value arguments set
    (``set_scalar_arg_dtypes``, from the argument info of a program built with :data:`ARG_INFO`);
    ``structs``: the NumPy dtype of each struct type passed by value (by its OpenCL name).

    Why: pyopencl then packs a launch's scalars in one go; untyped, each by-value argument costs host
    time per launch (measured: docs/results/2026-12-14-host-costs.md).
    """
    import pyopencl as cl
    import pyopencl.cltypes as clt

    out = {}
    for n in names:
        k = getattr(prg, n)
        types = []
        try:
            info = [(k.get_arg_info(i, cl.kernel_arg_info.TYPE_NAME).strip(),
                     k.get_arg_info(i, cl.kernel_arg_info.ADDRESS_QUALIFIER)) for i in range(k.num_args)]
        except cl.Error:                # a driver without argument info: untyped (slower launches, same results)
            out[n] = k
            continue
        for name, qual in info:
            name = name.removeprefix("struct ").strip()
            if name.endswith("*") or qual != cl.kernel_arg_address_qualifier.PRIVATE:
                types.append(None)                       # a buffer or local memory
            elif name in (structs or {}):
                types.append(structs[name])
            elif name in _SCALARS:
                types.append(np.dtype(_SCALARS[name]))
            elif hasattr(clt, name):
                types.append(getattr(clt, name))         # float8, float16, ...
            else:                                        # a type this table lacks: untyped, as above
                break
        else:
            k.set_scalar_arg_dtypes(types)
        out[n] = k
    return out


_SCALARS = {"int": np.int32, "uint": np.uint32, "float": np.float32, "double": np.float64, "long": np.int64,
            "ulong": np.uint64, "char": np.int8, "uchar": np.uint8, "short": np.int16, "ushort": np.uint16}


# ---------------------------------------------------------------------- device choice
def list_devices():
    """``[(label, device)]`` for every OpenCL device; label = ``"<platform>: <device>"``."""
    import pyopencl as cl

    out = []
    for p in cl.get_platforms():
        for d in p.get_devices():
            out.append((f"{p.name.strip()}: {d.name.strip()}", d))
    return out


#: A kernel any OpenCL C compiler builds: a device whose compiler fails on it is not chosen by default.
_PROBE = "__kernel void lfk_probe(__global float *a) { a[get_global_id(0)] *= 2.0f; }"
_compiler_errors: Dict[object, Optional[str]] = {}


def compiler_error(device) -> Optional[str]:
    """None when ``device``'s OpenCL C compiler builds a trivial kernel, else what it said (checked once).

    pip's PoCL 3.0 (LLVM 14) starts on a CPU that LLVM 14 does not know (AMD Zen 5, for one) but compiles
    nothing there ("unknown target CPU 'generic'"); such a device is skipped, not chosen and failed later.
    """
    if device not in _compiler_errors:
        import pyopencl as cl

        try:
            ctx = cl.Context([device])
            cl.Program(ctx, _PROBE).build()
            _compiler_errors[device] = None
        except Exception as e:  # noqa: BLE001 - any failure to build means this device cannot run the kernels
            lines = [ln.strip() for ln in str(e).splitlines() if ln.strip().startswith("error")]
            _compiler_errors[device] = lines[0] if lines else str(e).strip().splitlines()[0]
    return _compiler_errors[device]


def _cannot_compile(label: str, error: str) -> str:
    hint = ""
    if "unknown target CPU" in error:
        hint = ("; this PoCL's LLVM does not know this CPU: install the system's PoCL (Debian / Ubuntu: "
                "apt install pocl-opencl-icd), which pyopencl finds in /etc/OpenCL/vendors, "
                f"or pick another device with ${ENV}")
    return f"backend 'opencl': {label} cannot compile OpenCL C ({error}){hint}"


def pick_device(device: Optional[str] = None):
    """The device matching ``device`` (or ``$LFKERNELS_OPENCL_DEVICE``), else the first CPU device whose
    compiler works (:func:`compiler_error`), else the first other device that works."""
    import pyopencl as cl

    devices = list_devices()
    if not devices:
        raise RuntimeError("backend 'opencl': no OpenCL platform found (pip install 'pyopencl[pocl]' provides PoCL)")
    want = device if device is not None else os.environ.get(ENV)
    if want and want.lower() in ("gpu", "cpu"):
        kind = cl.device_type.GPU if want.lower() == "gpu" else cl.device_type.CPU
        match = [d for _, d in devices if d.type & kind]
        if not match:
            raise ValueError(f"backend 'opencl': no OpenCL {want.upper()} device; available: "
                             + "; ".join(label for label, _ in devices))
        return next((d for d in match if compiler_error(d) is None), match[0])
    if want:
        match = [d for label, d in devices if want.lower() in label.lower()]
        if not match:
            raise ValueError(f"backend 'opencl': no OpenCL device matches {want!r}; available: "
                             + "; ".join(label for label, _ in devices))
        return next((d for d in match if compiler_error(d) is None), match[0])
    cpus = [d for _, d in devices if d.type & cl.device_type.CPU]
    ordered = cpus + [d for _, d in devices if not d.type & cl.device_type.CPU]
    for d in ordered:
        if compiler_error(d) is None:
            return d
    raise RuntimeError("; ".join(_cannot_compile(label, compiler_error(d)) for label, d in devices))


# ---------------------------------------------------------------------- the context
class OpenCLContext:
    """One OpenCL device's context, queue, memory pool, launch geometry and programs (module docstring).

    Made by :func:`get_context` (one per device); ``OpenCLContext(device)`` takes a ``pyopencl.Device``
    and makes a fresh one. Raises RuntimeError when the device lacks ``cl_khr_fp64``.
    """

    def __init__(self, device) -> None:
        import pyopencl as cl
        from pyopencl.tools import ImmediateAllocator, MemoryPool

        if "cl_khr_fp64" not in device.extensions:
            raise RuntimeError(f"backend 'opencl': device {device.name!r} lacks cl_khr_fp64 (double accumulators)")
        error = compiler_error(device)
        if error is not None:
            raise RuntimeError(_cannot_compile(f"{device.platform.name.strip()}: {device.name.strip()}", error))
        self.cl = cl
        self.device = device
        self.label = f"{device.platform.name.strip()}: {device.name.strip()}"
        self.ctx = cl.Context([device])
        self.queue = cl.CommandQueue(self.ctx)
        # Scratch buffers come from a pool and go back to it when their last reference dies: a repeated
        # estimate then neither allocates nor page-faults fresh memory (on a GPU the host side of an
        # estimate outweighed its kernels without it: docs/results/2026-12-14-h100.md).
        self.pool = MemoryPool(ImmediateAllocator(self.queue))
        self.is_cpu = bool(device.type & cl.device_type.CPU)
        #: The kernels' INTERLEAVE (kernels/common.cl): a contiguous chunk per work-item on a CPU (PoCL runs a
        #: work-group in a loop on one core), interleaved work-items on a GPU (coalesced).
        self.interleave = 0 if self.is_cpu else 1
        #: Reductions: a fixed number of work-groups, so partials (and their sum) never change order.
        self.groups = max(1, (4 if self.is_cpu else 16) * device.max_compute_units)
        self._programs: Dict[Tuple[Tuple[str, ...], Tuple[str, ...]], Dict[str, object]] = {}

    def program(self, sources: Sequence[str], options: Sequence[str] = ()) -> Dict[str, object]:
        """``{name: kernel}`` of every kernel of the files ``sources`` of ``kernels/`` built with ``options``
        (plus :data:`ARG_INFO`), typed by :func:`typed_kernels` (structs: :data:`STRUCTS`).

        Built once per (sources, options) on this context; later calls return the same dict, shared by
        every caller: treat it as read-only (copy it to swap a kernel).
        """
        opts = tuple(o for o in options if o != ARG_INFO) + (ARG_INFO,)
        key = (tuple(sources), opts)
        if key not in self._programs:
            prg = self.cl.Program(self.ctx, kernel_source(key[0])).build(options=list(opts))
            names = [k.function_name for k in prg.all_kernels()]
            self._programs[key] = typed_kernels(prg, names, STRUCTS)
        return self._programs[key]


_contexts: Dict[object, OpenCLContext] = {}


def get_context(device: Optional[str] = None) -> OpenCLContext:
    """The one :class:`OpenCLContext` of the device :func:`pick_device` picks for ``device``."""
    d = pick_device(device)
    if d not in _contexts:
        _contexts[d] = OpenCLContext(d)
    return _contexts[d]
