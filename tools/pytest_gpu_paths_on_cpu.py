"""pytest plugin: run the GPU launch configuration of the OpenCL backend on the CPU's OpenCL device.

``PYTHONPATH=tools pytest -p pytest_gpu_paths_on_cpu --backends opencl:gpu tests/test_backends.py …``

The name ``opencl:gpu`` is bound to an :class:`~lfkernels.opencl.backend.OpenCLBackend` on the first OpenCL
device (PoCL here) built as on a GPU: kernels with ``INTERLEAVE=1`` (interleaved work-items), 16 work-groups
per compute unit, the ``cols`` space pass after ``view_cols``, private arrays as wide as the bands
(``tight_bands``), one lane (``vec`` 1), no staging, the one-ray-a-work-item resampling. It checks the GPU code
paths' logic where no GPU is at hand; it says nothing about a GPU driver's numerics (fast division, contraction) or
speed.
"""

import lfkernels.backends as _backends
import lfkernels.opencl.backend as _ocl
from lfkernels.opencl.context import OpenCLContext, pick_device

_device = pick_device(None)
_context = OpenCLContext(_device)      # a context of its own: the shared one keeps the CPU configuration
_context.is_cpu = False
_context.interleave = 1
_context.groups = 16 * _device.max_compute_units
_shared = _ocl.get_context
_ocl.get_context = lambda device=None: _context
try:
    _backends._instances["opencl:gpu"] = _ocl.OpenCLBackend()
finally:
    _ocl.get_context = _shared
