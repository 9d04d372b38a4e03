"""The parity tolerances of the kernel backends against the NumPy float64 reference, in one place.

The kernels store float32 and accumulate float64; each bound below says which rounding it covers. The
parity tests (``tests/``) and the golden-vector checker (:mod:`lfkernels.golden`, through its rule table)
take their tolerances from here, so a port is held to the bounds the library's own backends are.
Measured errors beside these bounds: docs/kernels.md and the test modules' docstrings.
"""

from __future__ import annotations

__all__ = ["GRAD_RTOL", "ACC_RTOL", "RES_ATOL_OF_LTAU", "MAD_RTOL", "WEIGHT_ATOL", "WACC_RTOL", "TWIST_RTOL",
           "FIXED_TWIST_RTOL", "TOF_FIELD_REL", "TOF_FIELD_ABS", "TOF_SIGMA_RTOL", "TOF_SCALE_RTOL",
           "TOF_NORMAL_REL", "TOF_COST_REL", "TOF_WEIGHT_ATOL", "TOF_TWIST_ATOL", "RL_REL"]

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
#: Richardson–Lucy planes (relative).
RL_REL = 2e-5
