"""Golden vectors: every stage of the float64 reference on one scene, as files a port diffs against.

``write_golden(DIR)`` renders a built-in scene (:func:`lfkernels.synth.make_scene`), rounds the pair
to float32 (what a port's input buffers hold), runs the float64 reference stage by stage on those
float32 values and writes every input and output twice — ``NAME.npy`` and ``NAME.bin`` (raw,
little-endian, C order: last axis fastest) — with ``manifest.json`` saying, per entry, the stage,
dtype, shape, tolerance and the rule it is compared by, and the sha256 of the ``.bin``.
``check_golden(DIR, backend)`` re-runs a backend on the stored inputs through the
:class:`lfkernels.Backend` interface only and compares every stage that interface produces.

The stages and their formulas (``docs/design.md`` §2–3, ``lfkernels/reference/``):

1. gradients — ``M = (L0 + L1)/2``, ``Δ = L1 − L0``; index gradients
   ``L_j = D_t P_s P_v P_u M``, ``L_i = P_t D_s P_v P_u M``, ``L_l = P_t P_s D_v P_u M``,
   ``L_k = P_t P_s P_v D_u M``, ``L_τ = P_t P_s P_v P_u Δ`` (correlation taps, ``border`` extension);
   ray gradients ``[L_s, L_t, L_u, L_v] = H4⁻ᵀ [L_i, L_j, L_k, L_l]``. The view pass alone
   (``Pt Ps M``, ``Dt Ps M``, ``Pt Ds M``, ``Pt Ps Δ``, the kernels' ``view_filter``) is stored too.
2. rows — for each used ray, with ``L_z = −(u L_s + v L_t)/D`` and ``Q = (u L_u + v L_v)/D``:
   ``a = [L_s, L_t, L_z, t L_z − D L_v − v Q, −s L_z + D L_u + u Q, s L_t − t L_s + u L_v − v L_u]``,
   ``b = L_τ``. Ray order (N rows): the used slab ``j ∈ [m_t, T−m_t)``, ``i ∈ [m_s, S−m_s)``,
   ``l ∈ [m_v, V−m_v)``, ``k ∈ [m_u, U−m_u)``, every ``c``, enumerated **c fastest, then k, l, i, j**
   — the kernels' slab order, which is also the C order of the ``[t, s, v, u, c]`` arrays.
3. normal equations — the 28 accumulators ``[M_00, M_01, …, M_55 (upper triangle, row-major),
   r_0..r_5, E]`` with ``M = Σ w a aᵀ``, ``r = Σ w a b``, ``E = Σ w b²`` (w = 1 here), whole and per
   tile of a ``n_v × n_u`` tiling of the used (v, u) slab (:func:`lfkernels.backend.tile_slices`:
   contiguous, the first tiles one sample longer); the tiles sum to the whole.
4. solve — equilibrated Cholesky of ``M ṽ = r`` (:func:`lfkernels.reference.normal.solve`).
5. residual — ``R = L_τ − a·ṽ`` on every ray at the solved twist; the power table
   ``P(x) = 10 log10(mean x²)`` over the used rays (``[P(L_τ), P(R), P(L_τ) − P(R)]`` dB); the change
   mask: score ``ρ(v, u) = median_{t,s} sqrt(mean_c R²)`` over the used views (0 outside the used
   pixels), threshold ``median(ρ) + k·1.4826·MAD(ρ)`` over the used pixels, mask ``ρ > threshold``.
6. one IRLS iteration from the solved twist — ``σ = 1.4826·median(|R − median(R)|)`` over the used
   rays; Cauchy weights ``w = 1/(1 + (R/(cσ))²)``, ``c = 2.3849``, 0 outside the used rays; the
   weighted 28 accumulators; the next twist (the pipeline's iteration step; its robust *start* is a
   candidate search over tiles, pipeline logic rather than a kernel stage, and is not reproduced).

Tolerances are those of ``tests/test_backends.py`` (kernels store float32 and accumulate float64),
with the derived ones (power table, mask score and threshold) bounded from them (:data:`DERIVED`).
Each manifest entry states its rule and tolerance for a port to read, but **a check never reads
them**: :data:`RULE_TABLE` (with :data:`CONSTANTS`, :data:`DERIVED`, :data:`RULES`) is the only
source. The manifest records those rules (``rules``, ``comparison``) and their sha256
(``rules_sha256``, :data:`RULES_SHA256`); ``check_golden`` refuses (:class:`GoldenError`) a manifest
whose recorded rules do not hash to its ``rules_sha256``, whose ``rules_sha256`` is not this library's
(other rules: regenerate), or any entry whose recorded tolerance is not the one the library derives
(an edited ``rtol`` never loosens a check). It also validates the schema first — every required
key and type, the complete set of entries of the scene with their roles, dtypes and shapes, the
options, ``.bin`` sizes and ``.npy`` copies — each problem as a one-line error.

**Bit-exact vectors of the fixed-point model.** ``write_golden(DIR, fixed=SPEC)`` (``golden --out DIR
--fixed [SPEC]``, SPEC as in ``backend="fixed:SPEC"``) writes, *in addition to* every float entry above
(same scene, same float32 input), the integer words of :mod:`lfkernels.fixed` for every stage it
models, in the stages ``fixed_input`` (codes q0, q1 and the range they span), ``fixed_taps``
(integer taps, band matrices), ``fixed_gradients`` (M2, Δ, every distinct 1D pass output over the
whole field, the five index gradients), ``fixed_geometry`` (G' rows, s, t, ũ, ṽ of the used rays),
``fixed_rows`` (ray gradients, Q̃, a, b of the used rays in the ray order above), ``fixed_normal``
(pre-shifts k_xy, the 28 integer sums whole and per tile, the dequantisation scales),
``fixed_solve`` (the dequantised twist) and ``fixed_irls`` (the quantised weights at that twist
and the weighted 28 sums). Integer entries have rule ``exact``, the narrowest (u)int8/16/32/64
holding their format and ``qformat`` (:func:`lfkernels.golden._fixed._qformat`; a list along ``qformat_axis`` where the
formats differ per column or per accumulator); ``manifest["fixed"]`` holds the whole
configuration. ``check_golden(DIR, "fixed")`` rebuilds that model, re-quantises the stored float32
input (compared with q0, q1), runs the integer path from the *stored* codes and compares every
integer word exactly (float backends check the float entries and report the integer ones n/a).

The package, by concern: :mod:`~lfkernels.golden._rules` (the comparison rules, :data:`RULE_TABLE`, the derived
bounds, the rules hash), :mod:`~lfkernels.golden._writer` (:func:`write_golden`, the float vectors),
:mod:`~lfkernels.golden._fixed` (the fixed model's integer words), :mod:`~lfkernels.golden._manifest` (the schema,
validation, loading), :mod:`~lfkernels.golden._compare` (the comparer, the re-run of a backend),
:mod:`~lfkernels.golden._results` (:class:`StageResult`, :class:`GoldenError`, :func:`format_results`),
:mod:`~lfkernels.golden._port` (the C reference of ``kernels/c``: its generated header, the flat index of a
folder, build and run — ``golden --port-check DIR``) and :mod:`~lfkernels.golden._cli` (``lfkernels golden``,
``python -m lfkernels.golden``).
"""

from __future__ import annotations

from typing import List

from ._cli import main
from ._compare import _check_golden
from ._compare import _compare as _compare
from ._manifest import FIXED_STAGES
from ._results import GoldenError, StageResult, format_results
from ._rules import CONSTANTS, DERIVED, FORMAT, RULE_TABLE, RULES, RULES_SHA256
from ._rules import _library_tolerances as _library_tolerances
from ._rules import _rules_material as _rules_material
from ._rules import _sha256_json as _sha256_json
from ._writer import write_golden

__all__ = ["write_golden", "check_golden", "StageResult", "GoldenError", "RULES", "RULE_TABLE", "CONSTANTS", "DERIVED",
           "RULES_SHA256", "FORMAT", "FIXED_STAGES", "format_results", "main"]


def check_golden(directory, backend) -> List[StageResult]:
    """Re-run ``backend`` on the stored inputs and compare every stage it produces with the stored values.

    Only the :class:`lfkernels.Backend` interface is used (``prepare`` through
    :func:`lfkernels.pipeline.prepare_frames`, ``gradients``, ``normal_equations`` whole and tiled,
    ``residual``, ``robust_weights``, ``to_numpy``), plus host float64 steps every pipeline shares
    (the 6×6 solve, the power table, the change mask). Each stage is fed the *stored* inputs of that
    stage (the residual and the IRLS iteration use the stored twist), so an error shows where it
    arises instead of propagating.

    The manifest is first validated (module docstring: schema, complete entries, the library's rules
    and tolerances, else :class:`GoldenError`); the tolerances used are the library's
    (:data:`RULE_TABLE`), never the manifest's. Every ``.bin`` file is then checked against its size
    and sha256 in the manifest (and its ``.npy`` copy against it); if any was altered or is missing,
    only those failures are returned (stage ``"integrity"``) and nothing is run.

    A directory written with ``fixed=SPEC`` and a fixed backend (``"fixed"``: the stored
    configuration; ``"fixed:SPEC"`` or a FixedBackend must equal it, else :class:`GoldenError`):
    the bit-exact integer words are compared exactly, stage by stage (module docstring), and the
    float entries are reported ``n/a`` as one line. A float backend on such a directory checks the
    float entries and reports the integer ones ``n/a``.
    Index gradients are compared through ``[L_i, L_j, L_k, L_l] = H4ᵀ [L_s, L_t, L_u, L_v]`` of the
    backend's ray gradients (the interface returns ray gradients). Entries of role ``reference``
    (view-pass fields, rows) are not produced by the interface and are reported ``n/a``.

    Raises
    ------
    ValueError
        An unknown backend name (:func:`lfkernels.get_backend`'s message), or a directory that is
        not a golden directory of this library (:class:`GoldenError`: no or invalid manifest, an
        entry missing or of the wrong shape, other comparison rules, an edited tolerance).
    """
    # _compare is looked up here, in the package, at each call: lfkernels.golden._compare is the one comparer of
    # both checks (the float path and the fixed model's host floats), and where a test replaces it.
    return _check_golden(directory, backend, _compare)
