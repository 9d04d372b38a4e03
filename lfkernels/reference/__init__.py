"""NumPy float64 golden model of every stage — the spec every kernel backend is checked against.

Stages, one module each:

=================  ==========================================================================
:mod:`.filters`    prefilter/derivative tap pairs (central, Farid–Simoncelli 5-tap, Gaussian)
:mod:`.gradients`  separable 4D gradient filtering, border handling, chain rule to ray gradients
:mod:`.constraint` per-ray constraint rows (division-free ray-space form, Lambertian form)
:mod:`.normal`     normal equations (28 accumulators) and the equilibrated 6×6 Cholesky solve
:mod:`.residual`   residual ``R = L_τ - a·ṽ``, power table in dB, change mask
:mod:`.robust`     MAD scale and Cauchy / Huber / Tukey IRLS weights
=================  ==========================================================================
"""

from .constraint import FORMS, TWIST_NAMES, constraint_columns, constraint_rows
from .filters import (
    AXES,
    FILTER_FAMILIES,
    FilterBank,
    FilterPair,
    central_difference,
    farid_simoncelli_5,
    gaussian_derivative,
    make_filter_bank,
)
from .gradients import BORDER_MODES, Gradients, filter_axis, gradients
from .normal import NormalEquations, Solution, normal_equations, pack, solve, unpack
from .residual import ChangeMask, change_mask, power_db, residual, view_median
from .robust import ROBUST_KINDS, TUNING, mad_scale, robust_weights

__all__ = [
    "AXES", "BORDER_MODES", "FILTER_FAMILIES", "FORMS", "ROBUST_KINDS", "TUNING", "TWIST_NAMES",
    "ChangeMask", "FilterBank", "FilterPair", "Gradients", "NormalEquations", "Solution",
    "central_difference", "change_mask", "constraint_columns", "constraint_rows", "farid_simoncelli_5",
    "filter_axis", "gaussian_derivative", "gradients", "mad_scale", "make_filter_bank", "normal_equations",
    "pack", "power_db", "residual", "robust_weights", "solve", "unpack", "view_median",
]
