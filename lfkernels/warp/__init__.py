"""Warp backends (CPU and CUDA): kernels in :mod:`.kernels`, host code in :mod:`.backend`."""
