"""The parity tolerances of the kernel backends against the NumPy float64 reference, in one place.

The kernels store float32 and accumulate float64; each bound below says which rounding it covers. The
parity tests (``tests/``) and the golden-vector checker (:mod:`lfkernels.golden`, through its rule table)
take their tolerances from here, so a port is held to the bounds the library's own backends are.
Measured errors beside these bounds: docs/kernels.md and the test modules' docstrings.
"""

from __future__ import annotations

__all__ = ["GRAD_RTOL", "ACC_RTOL", "RES_ATOL_OF_LTAU", "MAD_RTOL", "WEIGHT_ATOL", "WACC_RTOL", "TWIST_RTOL",
           "FIXED_TWIST_RTOL", "TOF_FIELD_REL", "TOF_FIELD_ABS", "TOF_SIGMA_RTOL", "TOF_SCALE_RTOL",
           "TOF_NORMAL_REL", "TOF_COST_REL", "TOF_WEIGHT_ATOL", "TOF_TWIST_ATOL", "RL_REL",
           "COST_RTOL", "WEIGHT_KERNEL_ATOL", "CHANGE_RES_RTOL", "CHANGE_RES_ATOL", "CHANGE_MASK_FRACTION",
           "CHANGE_POWER_DB_ATOL", "RENDER_RTOL", "RENDER_ATOL", "BAND_TAPS_RTOL", "TOF_PLAIN_TWIST_ATOL",
           "TOF_FLIP_FRACTION", "TOF_ESTIMATE_WEIGHT_ATOL", "RL_IDENTITY_RTOL"]

# ------------------------------------------------------------------------------------------- light field
#: Gradients: four float32 filter passes of up to 9 taps, relative to max|ref|.
GRAD_RTOL = 3e-6
#: Normal equations: rows formed in float32, summed in float64; M and r relative to their max.
ACC_RTOL = 1e-6
#: The residual cancels (the terms of a·ṽ can each exceed L_τ): its error is stated against max|L_τ|.
RES_ATOL_OF_LTAU = 5e-6
#: MAD scale: float32 cancellation near zero dominates (histogram selection resolves 2⁻³⁰ of the range).
MAD_RTOL = 1e-4
#: Robust weights inherit the float32 residual error divided by σ (absolute).
WEIGHT_ATOL = 1e-3
#: Weighted accumulators, through the weights (relative to their max).
WACC_RTOL = 1e-4
#: The twist, end to end (relative norm).
TWIST_RTOL = 1e-4
#: Fixed-point vectors: the float64 host solve of exact integer sums (LAPACK rounding only).
FIXED_TWIST_RTOL = 1e-9
#: Robust cost: a sum of ρ(R/σ) over the float32 residuals (relative).
COST_RTOL = 1e-4
#: The weight kernel on the device's own residual and scale: float32 evaluation of w(R/σ) alone (absolute).
WEIGHT_KERNEL_ATOL = 1e-6
#: Change detection's residual: float32 residuals, relative to its largest value plus an absolute floor.
CHANGE_RES_RTOL, CHANGE_RES_ATOL = 1e-5, 1e-6
#: Change mask: the fraction of rays whose threshold test may flip on float32 residuals.
CHANGE_MASK_FRACTION = 0.002
#: Change detection's power ratio, in dB (absolute).
CHANGE_POWER_DB_ATOL = 1e-3
#: Additive renders: float32 rounding relative to the largest rendered change, plus an absolute floor.
RENDER_RTOL, RENDER_ATOL = 5e-6, 1e-7
#: The kernels' banded filter tables against ``filter_axis``: float32 rounding of the taps (relative).
BAND_TAPS_RTOL = 1e-6

# ------------------------------------------------------------------------------------------------- ToF
#: Pyramid fields relative to their largest value, plus an absolute floor.
TOF_FIELD_REL, TOF_FIELD_ABS = 2e-6, 1e-7
#: Range noise σ_Z (relative).
TOF_SIGMA_RTOL = 1e-6
#: Per-channel MAD scales: float32 residuals, histogram / host selection (relative).
TOF_SCALE_RTOL = 2e-4
#: Normal equations relative to their largest accumulator.
TOF_NORMAL_REL = 1e-4
#: Robust cost (relative).
TOF_COST_REL = 1e-5
#: Float32 weights (absolute).
TOF_WEIGHT_ATOL = 1e-4
#: An estimate converged by both to the same fixed point, m and rad (far below either's own error).
TOF_TWIST_ATOL = 5e-6
#: Plain least squares on the moving-object scene has no fixed point near where its tolerance stops it (the
#: object drags it on each step), so float32 rounding along the path shows in the twist (m and rad).
TOF_PLAIN_TWIST_ATOL = 4 * TOF_TWIST_ATOL
#: End-to-end estimates: the fraction of pixels whose validity, or robust weight beyond
#: TOF_ESTIMATE_WEIGHT_ATOL, may differ (a pixel on a bilinear-support edge may flip).
TOF_FLIP_FRACTION = 1e-3
#: Robust weights of two end-to-end estimates (absolute; see TOF_FLIP_FRACTION).
TOF_ESTIMATE_WEIGHT_ATOL = 1e-3
#: Richardson–Lucy planes (relative).
RL_REL = 2e-5
#: Richardson–Lucy with the identity PSF returns its float32-stored input (relative).
RL_IDENTITY_RTOL = 1e-6
