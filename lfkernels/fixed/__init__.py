"""Bit-exact fixed-point (Q-format) model of the kernels a hardware port builds: ``backend="fixed"``.

Integer gradients (quantised input, quantised 5-tap filters with the border extension folded in,
mid and difference, the chain rule), integer rows ``a``, ``b`` and the 28 accumulators with a
derived pre-accumulation shift per accumulator; the 6×6 solve, the residual and the IRLS weights
stay float64 on the host. The formats, rounding rules and bit-growth bounds are in
``kernels/README.md`` ("Fixed-point model"); :meth:`FixedBackend.formats` lists them for a frame pair.

    est = lfk.estimate_motion(L0, L1, K, backend="fixed:10,48")           # input bits, accumulator bits
    est = lfk.estimate_motion(L0, L1, K, backend=FixedBackend(input_bits=12, acc_bits=40, row_bits=16))
"""

from .backend import DEFAULTS, PARAMS, FixedBackend, parse_option

__all__ = ["FixedBackend", "parse_option", "PARAMS", "DEFAULTS"]
