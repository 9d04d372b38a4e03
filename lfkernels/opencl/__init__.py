"""OpenCL backend: host code for the kernels in kernels/*.cl (see :mod:`.backend`), on one context per device
(:mod:`.context`)."""

from .backend import OpenCLBackend, kernel_source, list_devices, pick_device
from .context import OpenCLContext, get_context

__all__ = ["OpenCLBackend", "OpenCLContext", "get_context", "kernel_source", "list_devices", "pick_device"]
