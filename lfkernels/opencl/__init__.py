"""OpenCL backend: host code for the kernels in kernels/*.cl (see :mod:`.backend`)."""

from .backend import OpenCLBackend, kernel_source, list_devices, pick_device

__all__ = ["OpenCLBackend", "kernel_source", "list_devices", "pick_device"]
