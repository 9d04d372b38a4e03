"""Warp backends (CPU and CUDA): kernels in :mod:`.kernels`, host code in :mod:`.backend`, one device context
(launch geometry and helpers) per device in :mod:`.context`."""
