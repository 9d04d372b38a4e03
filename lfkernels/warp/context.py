"""The Warp device context: what every stage family (light field, ToF, Richardson–Lucy) needs, once per device.

A :class:`WarpContext` owns, for one Warp device (``"cpu"`` or ``"cuda:N"``):

* the ``warp.Device`` (Warp initialised once, quietly);
* the launch geometry of the reductions: ``threads`` (of the per-thread-partial reductions), ``block`` and
  ``blocks`` (of the tiled ones) and ``interleave`` (the kernels' ray distribution: ``1`` interleaved,
  coalesced, on CUDA; ``0`` one contiguous chunk per thread on the CPU, which Warp runs as a serial loop
  on one core, docs/design.md §6). They are fixed per device: the partials' order, hence their sums, never
  changes from run to run;
* the typed helpers every family's host code uses: :meth:`~WarpContext.array`, :meth:`~WarpContext.empty`,
  :meth:`~WarpContext.launch`, :meth:`~WarpContext.launch_tiled` (this device, float32 by default, the
  context's block size).

Why once per device: the geometry depends only on the device (its multiprocessor count), and the light-field
backend, its ToF stages and Richardson–Lucy must agree on it. There is no program cache here, unlike
:class:`lfkernels.opencl.context.OpenCLContext`: Warp itself compiles a module's kernels once per device (at
their first launch there, then kept loaded and in its kernel cache on disk).
:func:`get_context` hands out the one context of a device.

warp is imported only when a context is made.
"""

from __future__ import annotations

from typing import Dict

import numpy as np

__all__ = ["BLOCKS_PER_SM", "CUDA_BLOCK", "CUDA_THREADS", "WarpContext", "get_context"]

#: Reduction threads on CUDA (fixed: the partials' order, hence the sum, never changes).
CUDA_THREADS = 16384
#: Threads a block of the tiled normal-equation reductions (128 × 28 doubles = 28 KiB of shared memory
#: for the tile sum, under the 48 KiB static limit) and blocks per multiprocessor.
CUDA_BLOCK = 128
BLOCKS_PER_SM = 4


class WarpContext:
    """One Warp device and its launch geometry and helpers (module docstring).

    Made by :func:`get_context` (one per device); ``WarpContext(device)`` takes a Warp device name
    (``"cpu"``, ``"cuda:0"``, ...). Raises RuntimeError for a CUDA device when Warp sees none.
    """

    def __init__(self, device: str = "cpu") -> None:
        import warp as wp

        wp.config.quiet = True
        wp.init()
        if device.startswith("cuda") and not wp.is_cuda_available():
            raise RuntimeError("backend 'warp-cuda': no CUDA device is available to Warp")
        self.wp = wp
        self.device = wp.get_device(device)
        self.is_cuda = bool(self.device.is_cuda)
        self.label = f"warp {wp.__version__} {self.device.alias} ({self.device.name})"
        self.threads = CUDA_THREADS if self.is_cuda else 1
        self.interleave = 1 if self.is_cuda else 0
        if self.is_cuda:
            self.block, self.blocks = CUDA_BLOCK, BLOCKS_PER_SM * int(self.device.sm_count)
        else:
            self.block, self.blocks = 1, 1

    def array(self, arr, dtype=float):
        """A device copy of the host array ``arr`` (made contiguous) with Warp element type ``dtype``."""
        return self.wp.array(np.ascontiguousarray(arr), dtype=dtype, device=self.device)

    def empty(self, shape, dtype=float):
        """An uninitialised device array."""
        return self.wp.empty(shape, dtype=dtype, device=self.device)

    def launch(self, kernel, dim, inputs) -> None:
        """``kernel`` over the grid ``dim`` (an int or a tuple) on this device."""
        self.wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)

    def launch_tiled(self, kernel, dim, inputs) -> None:
        """A tiled ``kernel`` over ``dim`` blocks of :attr:`block` threads on this device."""
        self.wp.launch_tiled(kernel, dim=dim, inputs=inputs, block_dim=self.block, device=self.device)


_contexts: Dict[str, WarpContext] = {}


def get_context(device: str = "cpu") -> WarpContext:
    """The one :class:`WarpContext` of the Warp device named ``device`` (the backends name ``"cpu"`` or
    ``"cuda:N"``)."""
    if device not in _contexts:
        _contexts[device] = WarpContext(device)
    return _contexts[device]
