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
holding their format and ``qformat`` (:func:`_qformat`; a list along ``qformat_axis`` where the
formats differ per column or per accumulator); ``manifest["fixed"]`` holds the whole
configuration. ``check_golden(DIR, "fixed")`` rebuilds that model, re-quantises the stored float32
input (compared with q0, q1), runs the integer path from the *stored* codes and compares every
integer word exactly (float backends check the float entries and report the integer ones n/a).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from . import _options as _opt
from .backend import GRADIENTS, tile_slices
from .backends import get_backend
from .device import band_tables, geometry_tables
from .lightfield import Intrinsics
from .reference.constraint import constraint_columns
from .reference.filters import AXES, FilterBank, FilterPair, make_filter_bank
from .reference.gradients import _AXIS_INDEX, _apply, check_filter_support, filter_axis, gradients
from .reference.normal import normal_equations, pack, solve
from .reference.residual import DEFAULT_MASK_K, change_mask, power_db, residual
from .reference.robust import TUNING, mad_scale, robust_weights
from .synth import SCENES, make_scene
from .tolerances import (
    ACC_RTOL,
    FIXED_TWIST_RTOL,
    GRAD_RTOL,
    MAD_RTOL,
    RES_ATOL_OF_LTAU,
    TWIST_RTOL,
    WACC_RTOL,
    WEIGHT_ATOL,
)

__all__ = ["write_golden", "check_golden", "StageResult", "GoldenError", "RULES", "RULE_TABLE", "CONSTANTS", "DERIVED",
           "RULES_SHA256", "FORMAT", "FIXED_STAGES", "main"]

#: Version of the directory layout and manifest schema.
FORMAT = 1
#: Tiling of the used (v, u) slab for the per-tile partial sums (the pipeline's robust start uses 4×4).
TILES = (4, 4)
#: The robust weight function of the IRLS iteration.
ROBUST = "cauchy"

#: How a stored array is compared; ``x`` is the port's / backend's value, ``ref`` the stored one.
RULES = {
    "exact": "x == ref element by element",
    "abs": "max|x - ref| <= atol (atol may be one value or one per element)",
    "rel_max": "max|x - ref| <= rtol * max|ref|, the max taken over the whole array, or per group of the "
               "last axis where 'groups' is given ([name, start, stop) slices)",
    "rel_norm": "||x - ref||_2 <= rtol * ||ref||_2",
    "mask": "x and ref may differ only at pixels whose reference score is within atol of the reference "
            "threshold (|score - threshold| <= atol): the float32 error of the score can flip those",
    "none": "reference only: not compared by check_golden (the Backend interface does not expose it)",
}

#: Stages of the fixed model's bit-exact words (``write_golden(..., fixed=SPEC)``), in manifest order.
FIXED_STAGES = ("fixed_input", "fixed_taps", "fixed_gradients", "fixed_geometry", "fixed_rows", "fixed_normal",
                "fixed_solve", "fixed_irls")


class GoldenError(ValueError):
    """A golden directory that cannot be used: missing files, a wrong format, altered files."""


# ---------------------------------------------------------------------------------------- comparison rules
# M, r and E have different units (M ~ a², r ~ a·b, E ~ b²): each is compared against its own max.
_ACC_GROUPS = [["M", 0, 21], ["r", 21, 27], ["E", 27, 28]]
_ROW_GROUPS = [[f"a{k}", k, k + 1] for k in range(6)]

#: The comparison rule of every entry: ``"stage.name"`` (or ``"stage.*"``, or ``"fixed_*.*"`` for every
#: fixed-model stage) -> ``(rule, parameters)``. A string parameter names a bound derived from the stored
#: reference values (:data:`DERIVED`). The checker takes every tolerance from here, never from the manifest.
RULE_TABLE = {
    "input.*": ("exact", {}),
    "filters.*": ("exact", {}),
    "tables.*": ("exact", {}),
    "gradients.*": ("rel_max", {"rtol": GRAD_RTOL}),
    "rows.index": ("exact", {}),
    "rows.rays": ("exact", {}),
    "rows.a": ("rel_max", {"rtol": GRAD_RTOL, "groups": _ROW_GROUPS}),
    "rows.b": ("rel_max", {"rtol": GRAD_RTOL}),
    "normal.tile_bounds": ("exact", {}),
    "normal.tiles": ("rel_max", {"rtol": ACC_RTOL, "groups": _ACC_GROUPS}),
    "normal.tiles_n": ("exact", {}),
    "normal.acc": ("rel_max", {"rtol": ACC_RTOL, "groups": _ACC_GROUPS}),
    "normal.n": ("exact", {}),
    "solve.twist": ("rel_norm", {"rtol": TWIST_RTOL}),
    "residual.R": ("abs", {"atol": "eps_R"}),
    "residual.power_db": ("abs", {"atol": "power_db"}),
    "mask.score": ("abs", {"atol": "eps_R"}),
    "mask.threshold": ("abs", {"atol": "threshold"}),
    "mask.mask": ("mask", {"atol": "mask"}),
    "irls.median": ("none", {}),
    "irls.scale": ("rel_max", {"rtol": MAD_RTOL}),
    "irls.weights": ("abs", {"atol": WEIGHT_ATOL}),
    "irls.acc": ("rel_max", {"rtol": WACC_RTOL, "groups": _ACC_GROUPS}),
    "irls.twist": ("rel_norm", {"rtol": TWIST_RTOL}),
    "fixed_solve.twist": ("rel_norm", {"rtol": FIXED_TWIST_RTOL}),
    "fixed_irls.twist": ("rel_norm", {"rtol": FIXED_TWIST_RTOL}),
    "fixed_*.*": ("exact", {}),
}
#: Bounds derived from the stored reference values (over the used rays where a mean is taken).
DERIVED = {
    "eps_R": "RES_ATOL_OF_LTAU * max|gradients.L_tau|",
    "power_db": "[b(L_tau, GRAD_RTOL * max|L_tau|), b(R, eps_R), their sum], b(x, e) = 10 log10(1 + (2 e rms(x) "
                "+ e^2) / mean(x^2)) over the used rays: |mean((x+e)^2) - mean(x^2)| <= 2 e rms(x) + e^2",
    "threshold": "(1 + 2 DEFAULT_MASK_K 1.4826) eps_R: the score is a median of sqrt(mean_c R^2), both "
                 "1-Lipschitz in the max norm, and med + k 1.4826 MAD moves by at most that factor",
    "mask": "eps_R + threshold",
}
#: Bumped whenever a derived bound's formula changes (the formulas are code; their text is in DERIVED).
RULES_VERSION = 1
CONSTANTS = {"GRAD_RTOL": GRAD_RTOL, "ACC_RTOL": ACC_RTOL, "RES_ATOL_OF_LTAU": RES_ATOL_OF_LTAU,
             "MAD_RTOL": MAD_RTOL, "WEIGHT_ATOL": WEIGHT_ATOL, "WACC_RTOL": WACC_RTOL, "TWIST_RTOL": TWIST_RTOL,
             "FIXED_TWIST_RTOL": FIXED_TWIST_RTOL, "DEFAULT_MASK_K": DEFAULT_MASK_K, "TILES": list(TILES)}


def _rules_material(rules, comparison) -> dict:
    """What the rules hash covers: the rule texts, the rule table, the constants, the derived bounds."""
    return {"format": FORMAT, "rules": rules, "version": comparison.get("version"),
            "constants": comparison.get("constants"), "table": comparison.get("table"),
            "derived": comparison.get("derived")}


def _sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _comparison() -> dict:
    """The manifest's ``comparison`` section: this library's rules (JSON types only)."""
    return json.loads(json.dumps({"version": RULES_VERSION, "constants": CONSTANTS,
                                  "table": {k: list(v) for k, v in RULE_TABLE.items()}, "derived": DERIVED}))


#: sha256 of this library's comparison rules (:func:`_rules_material`); a manifest recording another is refused.
RULES_SHA256 = _sha256_json(_rules_material(RULES, _comparison()))


def _rule_of(key: str) -> tuple:
    stage = key.split(".", 1)[0]
    for k in (key, f"{stage}.*", "fixed_*.*" if stage.startswith("fixed_") else None):
        if k in RULE_TABLE:
            return RULE_TABLE[k]
    raise GoldenError(f"{key}: no comparison rule for this entry")


def _derived_bounds(arr: Dict[str, np.ndarray]) -> dict:
    """The :data:`DERIVED` bounds from the stored ``gradients.L_tau``, ``residual.R`` and ``input.margin``."""
    L_tau = np.asarray(arr["gradients.L_tau"], np.float64)
    R = np.asarray(arr["residual.R"], np.float64)
    mt, ms, mv, mu = (int(m) for m in arr["input.margin"])
    T, S, V, U = L_tau.shape[:4]
    use = np.zeros(L_tau.shape, dtype=bool)
    use[mt:T - mt, ms:S - ms, mv:V - mv, mu:U - mu] = True
    peak = float(np.abs(L_tau).max())
    eps_r = RES_ATOL_OF_LTAU * peak

    def db_bound(x, e):
        ms_ = float(np.mean(x[use] ** 2))
        return float(10.0 * np.log10(1.0 + (2.0 * e * np.sqrt(ms_) + e * e) / ms_))

    p_tol = [db_bound(L_tau, GRAD_RTOL * peak), db_bound(R, eps_r)]
    p_tol.append(p_tol[0] + p_tol[1])
    thr_tol = (1.0 + 2.0 * DEFAULT_MASK_K * 1.4826) * eps_r
    return {"eps_R": eps_r, "power_db": p_tol, "threshold": thr_tol, "mask": eps_r + thr_tol}


def _library_tolerances(keys, arr: Dict[str, np.ndarray]) -> Dict[str, dict]:
    """The tolerance of each entry of ``keys``, from :data:`RULE_TABLE` (and the stored values ``arr``)."""
    bounds = None
    out = {}
    for key in keys:
        rule, params = _rule_of(key)
        kw = {}
        for name, v in params.items():
            if isinstance(v, str):
                bounds = bounds if bounds is not None else _derived_bounds(arr)
                v = bounds[v]
            kw[name] = v
        out[key] = json.loads(json.dumps(_tol(rule, **kw)))  # JSON types, as a manifest holds them
    return out


# ---------------------------------------------------------------------------------------- writing
class _Writer:
    def __init__(self, out: Path):
        self.out = out
        self.entries: List[dict] = []
        self.arrays: Dict[str, np.ndarray] = {}

    def add(self, stage: str, name: str, arr, dtype: str, description: str, role: str = "expected",
            **extra) -> np.ndarray:
        """Write one entry; its tolerance is filled in by :meth:`finish` (the library's, from the stored values)."""
        dt = np.dtype(dtype).newbyteorder("<")
        a = np.ascontiguousarray(np.asarray(arr).astype(dt, copy=False))
        base = f"{stage}.{name}"
        raw = a.tobytes(order="C")
        np.save(self.out / f"{base}.npy", a)
        (self.out / f"{base}.bin").write_bytes(raw)
        entry = {"stage": stage, "name": name, "role": role,
                 "files": {"npy": f"{base}.npy", "bin": f"{base}.bin"},
                 "dtype": dt.str, "shape": list(a.shape), "byte_order": "little", "order": "C",
                 "nbytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest(),
                 "tolerance": None, "description": description}
        entry.update(extra)
        self.entries.append(entry)
        self.arrays[base] = a
        return a

    def finish(self) -> None:
        tols = _library_tolerances([f"{e['stage']}.{e['name']}" for e in self.entries], self.arrays)
        for e in self.entries:
            e["tolerance"] = tols[f"{e['stage']}.{e['name']}"]


def _tol(rule: str, **kw) -> dict:
    t = {"rule": rule}
    t.update({k: v for k, v in kw.items() if v is not None})
    t["text"] = RULES[rule]
    return t


def _default_margin(bank: FilterBank, shape) -> tuple:
    # The pipeline's default (lfkernels.pipeline._margin): each axis' filter radius, 0 on a singleton axis.
    return tuple(bank[a].radius if shape[i] > 1 else 0 for i, a in enumerate(AXES))


def _geometry(scene: dict) -> tuple:
    """``(field shape, margin, N used rays, tiles)`` of a manifest's ``scene`` (the writer's choices)."""
    T, S, V, U = scene["shape"]
    C = scene["channels"]
    margin = _default_margin(make_filter_bank("farid5"), (T, S, V, U, C))
    mt, ms, mv, mu = margin
    n = max(T - 2 * mt, 0) * max(S - 2 * ms, 0) * max(V - 2 * mv, 0) * max(U - 2 * mu, 0) * C
    return [T, S, V, U, C], list(margin), n, [min(TILES[0], V - 2 * mv), min(TILES[1], U - 2 * mu)]


def _library_options(scene: dict) -> dict:
    """The ``options`` :func:`write_golden` records for ``scene`` (a checked manifest must hold them)."""
    _, margin, _, tiles = _geometry(scene)
    return {"filters": "farid5", "border": "odd", "margin": margin, "form": "ray", "robust": ROBUST,
            "tuning": TUNING[ROBUST], "mask_k": DEFAULT_MASK_K, "tiles": tiles}


def _float_schema(scene: dict) -> Dict[str, tuple]:
    """``{"stage.name": (role, dtype, shape)}`` of every entry of the float64 reference, in manifest order."""
    F, margin, n, (nv, nu) = _geometry(scene)
    T, S, V, U, C = F
    bank = make_filter_bank("farid5")
    bands = band_tables(bank, tuple(F), "odd")
    sch: Dict[str, tuple] = {}

    def put(key, dtype, shape, role="expected"):
        sch[key] = (role, dtype, list(shape))

    for k in ("L0", "L1"):
        put(f"input.{k}", "<f4", F, "input")
    put("input.H", "<f8", (5, 5), "input")
    put("input.D", "<f8", (1,), "input")
    put("input.margin", "<i4", (4,), "input")
    for a in AXES:
        put(f"filters.P_{a}", "<f8", bank[a].prefilter.shape, "input")
        put(f"filters.D_{a}", "<f8", bank[a].derivative.shape, "input")
    put("tables.band_taps", "<f4", np.shape(bands.taps), "input")
    put("tables.band_lo", "<i4", np.shape(bands.los), "input")
    put("tables.band_struct", "<i4", np.shape(bands.struct), "input")
    put("tables.G", "<f4", (16,), "input")
    put("tables.hray", "<f4", (20,), "input")
    for k in ("A_PtPsM", "B_DtPsM", "C_PtDsM", "E_PtPsDelta"):
        put(f"gradients.view_{k}", "<f8", F, "reference")
    for k in ("L_i", "L_j", "L_k", "L_l", "L_tau", "L_s", "L_t", "L_u", "L_v"):
        put(f"gradients.{k}", "<f8", F)
    put("rows.index", "<i4", (n, 5), "reference")
    put("rows.rays", "<f8", (n, 4), "reference")
    put("rows.a", "<f8", (n, 6), "reference")
    put("rows.b", "<f8", (n,), "reference")
    put("normal.tile_bounds", "<i4", (nv, nu, 4), "reference")
    put("normal.tiles", "<f8", (nv, nu, 28))
    put("normal.tiles_n", "<i8", (nv, nu))
    put("normal.acc", "<f8", (28,))
    put("normal.n", "<i8", (1,))
    put("solve.twist", "<f8", (6,))
    put("residual.R", "<f8", F)
    put("residual.power_db", "<f8", (3,))
    put("mask.score", "<f8", (V, U))
    put("mask.threshold", "<f8", (1,))
    put("mask.mask", "|u1", (V, U))
    put("irls.median", "<f8", (1,), "reference")
    put("irls.scale", "<f8", (1,))
    put("irls.weights", "<f8", F)
    put("irls.acc", "<f8", (28,))
    put("irls.twist", "<f8", (6,))
    return sch


def _fixed_schema(scene: dict) -> Dict[str, tuple]:
    """``{"stage.name": (role, dtype kind(s), shape)}`` of the fixed entries ``check_golden`` reads before it runs
    the model (the rest must be exactly the words the model produces, checked after the run)."""
    F, _, n, _ = _geometry(scene)
    return {"fixed_input.q0": ("input", "iu", F), "fixed_input.q1": ("input", "iu", F),
            "fixed_input.range": ("expected", "f", [2]), "fixed_irls.w_q": ("input", "iu", [n]),
            "fixed_irls.w_exp": ("input", "iu", [1]), "fixed_solve.twist": ("expected", "f", [6]),
            "fixed_irls.twist": ("expected", "f", [6]), "fixed_normal.scale": ("expected", "f", [28]),
            "fixed_irls.scale": ("expected", "f", [28])}


def _view_pass(x: np.ndarray, bank: FilterBank, derivative_axis: Optional[str], border: str) -> np.ndarray:
    """The (t, s) half of :func:`lfkernels.reference.gradients._apply`, in the same order (t, then s)."""
    for a in ("t", "s"):
        ax = _AXIS_INDEX[a]
        if x.shape[ax] == 1:  # no derivative along a singleton axis, identity prefilter (as _apply)
            if a == derivative_axis:
                return np.zeros(x.shape)
            continue
        x = filter_axis(x, bank[a].derivative if a == derivative_axis else bank[a].prefilter, ax, border)
    return x


def write_golden(out_dir, *, scene: str = "moving-object", shape: Sequence[int] = (9, 9, 32, 32), channels: int = 1,
                 seed: int = 0, fixed=None) -> dict:
    """Render ``scene`` and write the golden vectors of every stage into ``out_dir``; returns the manifest.

    Parameters
    ----------
    out_dir : path
        Created if absent; existing golden files in it are overwritten.
    scene : {"plane", "two-planes", "moving-object"}
        The built-in scene (its default camera motion and object velocity).
    shape : (T, S, V, U)
        Views and pixels; ``T, S ≥ 5`` and ``V, U ≥ 4 + 4`` so the 5-tap filters leave used rays and a
        4×4 tiling (fewer tiles along an axis shorter than 4 used samples).
    channels : 1 or 3
    seed : int
        Texture seed of the scene.
    fixed : None, str, dict or FixedBackend
        Also write the bit-exact integer words of the fixed-point model (module docstring): an option
        string as in ``backend="fixed:<option>"`` (``""`` or ``"fixed"``: the defaults, ``"10,48"``,
        ``"10,acc_bits=40"``), a dict of its parameters, or a :class:`lfkernels.fixed.FixedBackend`
        (for an ``input_range`` other than ``"pair"``). None (default): float entries only.
    """
    from . import __version__

    fixed_be = None if fixed is None else _fixed_backend(fixed)  # a bad option fails before any rendering
    if scene not in SCENES:
        raise ValueError(f"scene: unknown scene {scene!r}; expected one of {SCENES}")
    try:
        shape = tuple(shape)
    except TypeError:
        raise TypeError(f"shape: expected (T, S, V, U), got {shape!r}") from None
    if len(shape) != 4:
        raise ValueError(f"shape: expected (T, S, V, U), got {shape}")
    shape = tuple(_opt.integer(f"shape[{k}]", n, 1) for k, n in enumerate(shape))
    channels = _opt.integer("channels", channels, 1)
    if channels not in (1, 3):
        raise ValueError(f"channels: expected 1 or 3, got {channels}")
    seed = _opt.integer("seed", seed, 0)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir: {out} exists and is not a folder")
    case = make_scene(scene, shape=shape, channels=channels, seed=seed)
    K = case.intrinsics
    bank = make_filter_bank("farid5")
    border = "odd"
    # A port receives float32 frames: the reference runs on exactly those values (upcast), so the
    # stored expectations contain no rounding of the input that the port never saw.
    L0 = case.L0.astype(np.float32)
    L1 = case.L1.astype(np.float32)
    T, S, V, U, C = L0.shape
    check_filter_support(L0.shape, bank)
    margin = _default_margin(bank, L0.shape)
    mt, ms, mv, mu = margin
    if min(T - 2 * mt, S - 2 * ms, V - 2 * mv, U - 2 * mu) < 1:
        raise ValueError(f"shape: {shape} leaves no ray with full filter support (margin {margin})")
    slab = (slice(mt, T - mt), slice(ms, S - ms), slice(mv, V - mv), slice(mu, U - mu))
    use = np.zeros(L0.shape, dtype=bool)
    use[slab] = True
    out.mkdir(parents=True, exist_ok=True)
    w = _Writer(out)

    # ---- inputs
    w.add("input", "L0", L0, "<f4", "frame at tau0, L[t, s, v, u, c] (float32: the port's input)", role="input")
    w.add("input", "L1", L1, "<f4", "frame at tau1, L[t, s, v, u, c]", role="input")
    w.add("input", "H", K.H, "<f8", "5x5 intrinsics, [s, t, u, v, 1] = H [i, j, k, l, 1], 0-based indices",
          role="input")
    w.add("input", "D", [K.D], "<f8", "plane separation D: a ray leaves (s, t, 0) in direction (u, v, D)", role="input")
    w.add("input", "margin", margin, "<i4", "samples without full filter support at each end of (t, s, v, u)",
          role="input")
    for a in AXES:
        w.add("filters", f"P_{a}", bank[a].prefilter, "<f8",
              f"prefilter taps of axis {a} (correlation: y[n] = sum_m h[m] x[n + m - r]; sum h = 1)", role="input")
        w.add("filters", f"D_{a}", bank[a].derivative, "<f8",
              f"derivative taps of axis {a} (correlation; sum_m h[m] (m - r) = 1)", role="input")
    bands = band_tables(bank, L0.shape, border)
    w.add("tables", "band_taps", bands.taps, "<f4",
          "every 1D filter as a banded matrix, border folded in: for t, s, v, u in turn P_a then D_a, each "
          "n_a x W_a row-major; y[n] = sum_w band[n, w] x[lo[n] + w] (lfkernels.device.band_tables)", role="input")
    w.add("tables", "band_lo", bands.los, "<i4", "lo[n] of each axis (t, s, v, u concatenated)", role="input")
    w.add("tables", "band_struct", np.array(bands.struct), "<i4",
          "rows n[4], W[4], offP[4], offD[4], offlo[4] (the kernels' bands_t; offsets into band_taps / band_lo)",
          role="input")
    G, hray, _, _ = geometry_tables(K)
    w.add("tables", "G", G, "<f4", "chain-rule matrix H4^-T (4x4 row-major, float32)", role="input")
    w.add("tables", "hray", hray, "<f4", "rows 0-3 of H (4x5 row-major, float32): ray coordinates of a sample",
          role="input")

    # ---- stage 1: gradients
    L0d, L1d = L0.astype(np.float64), L1.astype(np.float64)
    mid, diff = 0.5 * (L0d + L1d), L1d - L0d
    view = {"A_PtPsM": _view_pass(mid, bank, None, border), "B_DtPsM": _view_pass(mid, bank, "t", border),
            "C_PtDsM": _view_pass(mid, bank, "s", border), "E_PtPsDelta": _view_pass(diff, bank, None, border)}
    for n, x in view.items():
        w.add("gradients", f"view_{n}", x, "<f8",
              f"view pass (the kernels' view_filter) {n.split('_')[1]}, M = (L0+L1)/2, Delta = L1-L0; the pixel "
              "pass (v, u) of these gives the index gradients", role="reference")
    idx = {"L_i": _apply(mid, bank, "s", border), "L_j": _apply(mid, bank, "t", border),
           "L_k": _apply(mid, bank, "u", border), "L_l": _apply(mid, bank, "v", border)}
    g = gradients(L0d, L1d, K, bank, border)
    ray = dict(zip(("L_s", "L_t", "L_u", "L_v"), K.chain_rule(idx["L_i"], idx["L_j"], idx["L_k"], idx["L_l"])))
    for n in ray:  # the stored index gradients and the reference's ray gradients are one computation
        assert np.array_equal(ray[n], getattr(g, n)), n
    formula = {"L_i": "P_t D_s P_v P_u M", "L_j": "D_t P_s P_v P_u M", "L_k": "P_t P_s P_v D_u M",
               "L_l": "P_t P_s D_v P_u M", "L_tau": "P_t P_s P_v P_u (L1 - L0)"}
    for n in ("L_i", "L_j", "L_k", "L_l"):
        w.add("gradients", n, idx[n], "<f8", f"index gradient {n} = {formula[n]} (T, S, V, U, C)")
    w.add("gradients", "L_tau", g.L_tau, "<f8", f"temporal derivative L_tau = {formula['L_tau']}")
    for n in ("L_s", "L_t", "L_u", "L_v"):
        w.add("gradients", n, ray[n], "<f8", f"ray gradient {n}: [L_s, L_t, L_u, L_v] = H4^-T [L_i, L_j, L_k, L_l]")

    # ---- stage 2: rows of the used rays, in the kernels' slab order (c, k, l, i, j fastest first)
    rays = K.rays(L0.shape)
    cols, _ = constraint_columns(g, rays, "ray")
    A = np.stack([c[slab] for c in cols], axis=-1).reshape(-1, 6)
    b = g.L_tau[slab].reshape(-1)
    jj, ii, ll, kk, cc = np.meshgrid(*(np.arange(s_.start, s_.stop) for s_ in slab), np.arange(C), indexing="ij")
    index = np.stack([jj, ii, ll, kk, cc], axis=-1).reshape(-1, 5)
    coords = np.stack([np.broadcast_to(getattr(rays, n), (T, S, V, U))[slab] for n in ("s", "t", "u", "v")], axis=-1)
    coords = np.repeat(coords.reshape(-1, 1, 4), C, axis=1).reshape(-1, 4)
    order = "c fastest, then k (u), l (v), i (s), j (t): the C order of the used slab of L[t, s, v, u, c]"
    w.add("rows", "index", index, "<i4", f"(j, i, l, k, c) of each used ray; N rows, {order}",
          role="reference")
    w.add("rows", "rays", coords, "<f8", "(s, t, u, v) of each used ray, same order", role="reference")
    w.add("rows", "a", A, "<f8",
          "constraint rows a (N x 6): [L_s, L_t, L_z, t L_z - D L_v - v Q, -s L_z + D L_u + u Q, "
          "s L_t - t L_s + u L_v - v L_u], L_z = -(u L_s + v L_t)/D, Q = (u L_u + v L_v)/D; not exposed by the "
          "Backend interface (rows live in registers): for a port's own diff", role="reference")
    w.add("rows", "b", b, "<f8", "right-hand sides b = L_tau of the used rays, same order", role="reference")

    # ---- stage 3: normal equations, per tile and whole
    ne = normal_equations(A, b)
    nv, nu = min(TILES[0], V - 2 * mv), min(TILES[1], U - 2 * mu)
    Ab = A.reshape(T - 2 * mt, S - 2 * ms, V - 2 * mv, U - 2 * mu, C, 6)
    bb = b.reshape(Ab.shape[:-1])
    tiles = np.zeros((nv, nu, 28))
    tiles_n = np.zeros((nv, nu), dtype=np.int64)
    bounds = np.zeros((nv, nu, 4), dtype=np.int64)
    for p, vs in enumerate(tile_slices(V - 2 * mv, nv)):
        for q, us in enumerate(tile_slices(U - 2 * mu, nu)):
            sub = (slice(None), slice(None), vs, us)
            tne = normal_equations(Ab[sub], bb[sub])
            tiles[p, q], tiles_n[p, q] = pack(tne), tne.n
            bounds[p, q] = (mv + vs.start, mv + vs.stop, mu + us.start, mu + us.stop)
    w.add("normal", "tile_bounds", bounds, "<i4",
          f"[l0, l1, k0, k1) of each tile of the {nv}x{nu} tiling of the used (v, u) slab (all used views)",
          role="reference")
    w.add("normal", "tiles", tiles, "<f8",
          f"28 accumulators of each tile ({nv} x {nu} x 28; tile_slices: contiguous, the first ones longer)")
    w.add("normal", "tiles_n", tiles_n, "<i8", "rays folded into each tile")
    w.add("normal", "acc", pack(ne), "<f8",
          "the 28 accumulators [M_00..M_55 upper row-major (21), r_0..r_5, E], M = sum a a^T, r = sum a b, "
          "E = sum b^2")
    w.add("normal", "n", [ne.n], "<i8", "rays folded in (N)")

    # ---- stage 4: solve
    sol = solve(ne)
    if not sol.ok:
        raise ValueError(f"scene {scene!r} at {shape}: the normal equations are refused ({sol.reason}); "
                         "choose a larger size")
    twist = w.add("solve", "twist", sol.twist, "<f8",
                  f"(q_x, q_y, q_z, w_x, w_y, w_z) solving M v = r (equilibrated Cholesky; cond {sol.condition:.3g})")

    # ---- stage 5: residual, power table, change mask
    R = residual(g, rays, twist, "ray")
    w.add("residual", "R", R, "<f8", "R = L_tau - a . v at solve.twist, every ray (T, S, V, U, C)",
          atol_rule=DERIVED["eps_R"])
    pw = power_db(g.L_tau, R, use)
    w.add("residual", "power_db", [pw["L_tau"], pw["R"], pw["ratio"]], "<f8",
          "power table over the used rays, dB: [P(L_tau), P(R), P(L_tau) - P(R)], P(x) = 10 log10(mean x^2)",
          atol_rule=DERIVED["power_db"])
    cm = change_mask(R, margin)
    w.add("mask", "score", cm.score, "<f8",
          "rho(v, u) = median over the used views of sqrt(mean_c R^2); 0 outside the used pixels")
    w.add("mask", "threshold", [cm.threshold], "<f8",
          f"median(rho) + {DEFAULT_MASK_K:g} * 1.4826 * MAD(rho) over the used pixels")
    w.add("mask", "mask", cm.mask, "u1", "change mask rho > threshold (V, U), 1 = changed")

    # ---- stage 6: one IRLS iteration from solve.twist
    used_R = R[use]
    med = float(np.median(used_R))
    sigma = mad_scale(R, use)
    wts = robust_weights(R, sigma, ROBUST) * use
    wne = normal_equations(A, b, wts[slab].reshape(-1))
    wsol = solve(wne)
    if not wsol.ok:
        raise ValueError(f"scene {scene!r} at {shape}: the weighted normal equations are refused ({wsol.reason})")
    w.add("irls", "median", [med], "<f8", "median(R) over the used rays (the centre of the MAD)", role="reference")
    w.add("irls", "scale", [sigma], "<f8", "sigma = 1.4826 * median(|R - median(R)|) over the used rays")
    w.add("irls", "weights", wts, "<f8",
          f"{ROBUST} weights w = 1/(1 + (R/(c sigma))^2), c = {TUNING[ROBUST]}, 0 outside the used rays")
    w.add("irls", "acc", pack(wne), "<f8", "weighted 28 accumulators (M = sum w a a^T, r = sum w a b, E = sum w b^2)")
    w.add("irls", "twist", wsol.twist, "<f8", f"next twist: solve of the weighted system (cond {wsol.condition:.3g})")

    manifest = {
        "format": FORMAT,
        "generator": "lfkernels.golden.write_golden",
        "lfkernels_version": __version__,
        "scene": {"name": scene, "shape": list(shape), "channels": int(channels), "seed": int(seed),
                  "true_twist": [float(x) for x in case.twist]},
        "options": {"filters": "farid5", "border": border, "margin": list(margin), "form": "ray",
                    "robust": ROBUST, "tuning": TUNING[ROBUST], "mask_k": DEFAULT_MASK_K, "tiles": [nv, nu]},
        "conventions": {
            "layout": "L[t, s, v, u, c], C order (c fastest, then u, v, s, t); sample (j, i, l, k, c) at "
                      "((((j*S + i)*V + l)*U + k)*C + c)",
            "indices": "0-based: i -> s (axis 1), j -> t (axis 0), k -> u (axis 3), l -> v (axis 2)",
            "intrinsics": "[s, t, u, v, 1]^T = H [i, j, k, l, 1]^T with 0-based indices (LFToolbox's H is "
                          "1-based); a ray leaves (s, t, 0) in direction (u, v, D)",
            "twist": "(q_x, q_y, q_z, w_x, w_y, w_z): pose of the camera at tau1 in the frame of tau0, "
                     "X0 = exp([w]x) X1 + q",
            "ray_order": "rows of the used rays: c fastest, then k, l, i, j (the kernels' slab order)",
            "accumulators": "[M_00, M_01, ..., M_55 (upper triangle, row-major: 21), r_0..r_5, E]",
            "files": "NAME.npy and NAME.bin: the same array; .bin is raw little-endian, C order, no header; "
                     "sha256 is of the .bin",
            "precision": "inputs float32, every expected value float64 (the reference); kernels store float32 "
                         "and accumulate float64",
            "roles": "input: fed to the backend; expected: compared by check_golden; reference: for a port's "
                     "own diff, not produced by the Backend interface",
        },
        "rules": RULES,
        "comparison": _comparison(),
        "rules_sha256": RULES_SHA256,
        "entries": w.entries,
    }
    schema = _float_schema(manifest["scene"])
    written = {f"{e['stage']}.{e['name']}": (e["role"], e["dtype"], e["shape"]) for e in w.entries}
    assert written == schema, "the writer and _float_schema disagree"
    assert manifest["options"] == _library_options(manifest["scene"])
    if fixed_be is not None:
        manifest["fixed"] = _write_fixed(w, fixed_be, L0, L1, K, bank, border, margin, (nv, nu))
        manifest["conventions"]["roles"] += ("; fixed_input.q0/q1: fed to the fixed model's integer path, and "
                                             "compared with the fixed model's quantisation of input.L0/L1")
    w.finish()
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


# ---------------------------------------------------------------------------------------- fixed-point vectors
def _fixed_backend(fixed, input_range=None):
    """A :class:`lfkernels.fixed.FixedBackend` from ``write_golden``'s ``fixed`` argument."""
    from .fixed.backend import FixedBackend, parse_option

    if isinstance(fixed, FixedBackend):
        if input_range is not None:
            raise ValueError("input_range: give it to the FixedBackend itself")
        return fixed
    if isinstance(fixed, dict):
        params = dict(fixed)
    elif isinstance(fixed, str):
        spec = fixed.strip()
        spec = "" if spec == "fixed" else spec[len("fixed:"):] if spec.startswith("fixed:") else spec
        params = parse_option(spec)
    else:
        raise TypeError(f"fixed: expected an option string, a dict or a FixedBackend, got {type(fixed).__name__}")
    return FixedBackend(**params, **({} if input_range is None else {"input_range": tuple(input_range)}))


def _qformat(f) -> dict:
    """A word's format for the manifest: value = integer · 2^-frac, |integer| <= bound."""
    return {"name": f.name, "q": f.qformat, "signed": bool(f.signed), "int_bits": int(f.int_bits),
            "frac": int(f.frac), "bits": int(f.bits), "bound": int(f.bound), "max_value": float(f.max_value)}


def _int_dtype(fmts) -> str:
    """The narrowest of (u)int8/16/32/64 that holds every format of ``fmts`` exactly."""
    signed = any(f.signed for f in fmts)
    need = max(f.bits + (1 if signed and not f.signed else 0) for f in fmts)
    for width in (8, 16, 32, 64):
        if need <= width:
            return ("<i" if signed else "<u") + str(width // 8)
    raise ValueError(f"a word of {need} bits does not fit 64")  # impossible: the model refuses > 62-bit bounds


def _pass_key(prefix: tuple) -> str:
    """File-safe name of a gradient-stage word: ``M2``, ``Delta``, ``PsDt_M``, ..., the index gradients ``L_*``."""
    from .fixed.gradients import CHAINS

    src = {"M": "M", "Δ": "Delta"}[prefix[0]]
    if len(prefix) == 1:
        return {"M": "M2", "Δ": "Delta"}[prefix[0]]
    for g, chain in CHAINS.items():
        if chain == prefix:
            return g
    return "".join(f"{kind}{a}" for a, kind in reversed(prefix[1:])) + "_" + src


def _fixed_words(dp: dict) -> List[tuple]:
    """``(stage, name, array, formats, axis, role, description, extra)`` of every integer word of ``dp``
    (:meth:`lfkernels.fixed.FixedBackend.datapath`), in manifest order: what ``write_golden`` stores and
    ``check_golden`` compares. ``formats`` is one Fmt, or one per index along ``axis``."""
    from .fixed.gradients import CHAINS, INDEX_GRADIENTS, pass_name
    from .fixed.normal import PAIRS
    from .fixed.qformat import Fmt

    rows = dp["rows"]
    shp = rows[6].x.shape

    def flat(x):  # a used-slab word in the kernels' ray order (c fastest, then k, l, i, j)
        return np.broadcast_to(x, shp).reshape(-1)

    out: List[tuple] = []

    def add(stage, name, x, fmts, desc, axis=None, role="expected", **extra):
        out.append((stage, name, x, fmts, axis, role, desc, extra))

    code = "ADC code q = floor((x - lo)(2^B - 1)/(hi - lo) + 1/2) of"
    add("fixed_input", "q0", dp["q0"].x, dp["q0"].fmt, f"{code} input.L0 (T, S, V, U, C)", role="input")
    add("fixed_input", "q1", dp["q1"].x, dp["q1"].fmt, f"{code} input.L1 (T, S, V, U, C)", role="input")
    for a in AXES:
        P, D = dp["taps"][a]
        add("fixed_taps", f"P_{a}", P.x, P.fmt, f"integer prefilter taps of axis {a} (correlation; sum P = 2^F)")
        add("fixed_taps", f"D_{a}", D.x, D.fmt, f"integer derivative taps of axis {a} (sum m D_m = 2^F)")
    F = P.fmt.frac
    for a in AXES:
        for kind in ("P", "D"):
            band = dp["bands"][(a, kind)]
            add("fixed_taps", f"band_{kind}_{a}", band.band, Fmt(f"band {kind}{a}", F, int(np.abs(band.band).max())),
                f"{kind}_{a} on the {band.band.shape[0]} samples of axis {a}, border folded in: y[n] = "
                f"rshift(sum_w band[n, w] x[lo[n] + w], F + f_in - G)")
            add("fixed_taps", f"lo_{kind}_{a}", band.lo, Fmt(f"lo {kind}{a}", 0, int(band.lo.max()), False),
                f"lo[n] of band_{kind}_{a} (first input sample of output n)")
    for prefix, wd in dp["passes"].items():
        name = _pass_key(prefix)
        if len(prefix) == 1:
            desc = {"M": "M2 = q0 + q1 (M = M2/2, exact)", "Δ": "Delta = q1 - q0 (exact)"}[prefix[0]]
        else:
            desc = (f"{pass_name(prefix)}: 1D pass along {prefix[-1][0]} of "
                    f"{_pass_key(prefix[:-1])}, whole field (T, S, V, U, C)")
        extra = {}
        if name in INDEX_GRADIENTS:
            desc = f"index gradient {name} = {pass_name(CHAINS[name])}, whole field (T, S, V, U, C)"
            extra["qformat_used_slab"] = _qformat(dp["slab_fmts"][name])
        add("fixed_gradients", name, wd.x, wd.fmt, desc, **extra)
    G = dp["chain"]
    add("fixed_geometry", "chain", np.stack([g.x for g in G]), [g.fmt for g in G],
        "G' = diag(1, 1, D, D) H4^-T (4 x 4, one format per row): (L_s, L_t, D L_u, D L_v) = G' (L_i, L_j, L_k, L_l)",
        axis=0)
    geo = dp["geometry"]
    add("fixed_geometry", "rays", np.stack([flat(geo[k].x) for k in ("s", "t", "ũ", "ṽ")], axis=-1),
        [geo[k].fmt for k in ("s", "t", "ũ", "ṽ")],
        "(s, t, u~ = u/D, v~ = v/D) of each used ray (N x 4, one format per column), ray order", axis=1)
    ray = dp["ray"]
    add("fixed_rows", "ray_grad", np.stack([flat(ray[k].x) for k in ("L_s", "L_t", "L_ũ", "L_ṽ")], axis=-1),
        [ray[k].fmt for k in ("L_s", "L_t", "L_ũ", "L_ṽ")],
        "(L_s, L_t, L_u~ = D L_u, L_v~ = D L_v) = G' (L_i, L_j, L_k, L_l) of each used ray (N x 4)", axis=1)
    add("fixed_rows", "Q", flat(dp["Q"].x), dp["Q"].fmt, "Q~ = u~ L_u~ + v~ L_v~ (= D Q) of each used ray")
    add("fixed_rows", "a", np.stack([flat(r.x) for r in rows[:6]], axis=-1), [r.fmt for r in rows[:6]],
        "row words a (N x 6, one format per column): [L_s, L_t, L_z = -(u~ L_s + v~ L_t), t L_z - L_v~ - v~ Q~, "
        "-s L_z + L_u~ + u~ Q~, s L_t - t L_s + u~ L_v~ - v~ L_u~], ray order", axis=1)
    add("fixed_rows", "b", flat(rows[6].x), rows[6].fmt, "b = L_tau re-rounded to the row word, ray order")
    acc = dp["acc"]
    add("fixed_normal", "shifts", np.array(acc.shifts, np.int64), Fmt("k_xy", 0, max(acc.shifts), False),
        "pre-accumulation shift k_xy of each accumulator: S_xy = sum_rays rshift(x y, k_xy)")
    add("fixed_normal", "acc", dp["sums"], list(acc.fmts),
        "the 28 integer sums S_xy [M upper row-major (21), r (6), E], pairs of row words " +
        " ".join(f"{x}{y}" for x, y in PAIRS) + " (a0..a5 = 0..5, b = 6); value = S * scale", axis=0)
    add("fixed_normal", "n", [dp["n"]], Fmt("n", 0, dp["n"], False), "rays folded in (N)")
    if "tiles" in dp:
        add("fixed_normal", "tiles", dp["tiles"], list(acc.fmts),
            "28 integer sums of each tile (n_v x n_u x 28; the whole slab's shifts: the tiles sum to acc exactly; "
            "bounds in normal.tile_bounds)", axis=2)
        add("fixed_normal", "tiles_n", dp["tiles_n"], Fmt("n", 0, int(dp["tiles_n"].max()), False),
            "rays folded into each tile")
    if "weighted" in dp:
        wt = dp["weighted"]
        wb = dp["weight_bits"]
        e = wt["e"]
        add("fixed_irls", "w_q", flat(wt["w_q"]), Fmt("w_q", wb - e, 1 << wb, False),
            f"quantised {ROBUST} weights of the used rays at fixed_solve.twist (host float64 residual, MAD and "
            "weights of the fixed model, w_q = rha(w 2^(weight_bits - e))), ray order; fed to the weighted sums",
            role="input")
        add("fixed_irls", "w_exp", [e], Fmt("e", 0, abs(e), e < 0), "block exponent e of the weights", role="input")
        add("fixed_irls", "acc", wt["sums"], [replace(f, name=f"Sw{f.name[1:]}", frac=f.frac - e) for f in acc.fmts],
            "weighted 28 integer sums: sum_rays rshift(rshift(w_q x, weight_bits) y, k_xy); value = S * scale",
            axis=0)
    return out


def _fixed_float(dp: dict) -> List[tuple]:
    """``(stage, name, value, description)`` of the float64 words of the fixed vectors."""
    from .reference.normal import unpack

    def twist(S, scale, n, sum_w):  # as FixedBackend.normal_equations, then the host's solve
        return solve(unpack(np.array([float(s) for s in S]) * scale, n, sum_w))

    out = [("fixed_input", "range", list(dp["range"]),
            "(lo, hi) the codes 0 .. 2^B - 1 span; LSB = (hi - lo)/(2^B - 1)"),
           ("fixed_normal", "scale", dp["scale"],
            "dequantisation of acc: value = S * 2^(k_xy - f_x - f_y) * LSB^2 (float64, what the host solves)"),
           ("fixed_solve", "twist", twist(dp["sums"], dp["scale"], dp["n"], float(dp["n"])),
            "dequantised twist: host float64 solve of acc * scale")]
    if "weighted" in dp:
        wt = dp["weighted"]
        out += [("fixed_irls", "scale", wt["scale"], "dequantisation of the weighted sums (scale 2^e)"),
                ("fixed_irls", "twist", twist(wt["sums"], wt["scale"], dp["n"], wt["sum_w"]),
                 "next twist: host float64 solve of the weighted sums")]
    return out


def _fixed_run(be, frames, tiles, weight_words=None) -> dict:
    dp = be.datapath(frames, tiles=tiles, weight_words=weight_words)
    dp["weight_bits"] = be.params["weight_bits"]
    return dp


def _write_fixed(w: "_Writer", be, L0, L1, K, bank, border, margin, tiles) -> dict:
    """Write the fixed model's words (:func:`_fixed_words`) and return the manifest's ``fixed`` section."""
    from .fixed.normal import PAIRS
    from .pipeline import prepare_frames

    frames = prepare_frames(L0, L1, K, backend=be, filters=bank, border=border, margin=margin, form="ray")
    ne = be.normal_equations(frames)
    sol = solve(ne)
    if not sol.ok:
        raise ValueError(f"fixed: the {be.name} normal equations are refused ({sol.reason}); choose a larger size "
                         "or wider words")
    R_h = be.residual(frames, sol.twist)
    w_h, _ = be.robust_weights(frames, R_h, ROBUST)
    dp = _fixed_run(be, frames, tiles, be.weight_words(frames, w_h))
    # the words are the model's: its own float outputs follow from them bit for bit
    tl = be.normal_equations(frames, tiles=tiles)
    wne = be.normal_equations(frames, w_h)
    assert np.array_equal(dp["sums"].astype(np.float64) * dp["scale"], pack(ne))
    assert np.array_equal(dp["tiles"].astype(np.float64) * dp["scale"], np.array([[pack(t) for t in r] for r in tl]))
    assert np.array_equal(dp["tiles"].sum(axis=(0, 1)), dp["sums"])
    assert np.array_equal(dp["weighted"]["sums"].astype(np.float64) * dp["weighted"]["scale"], pack(wne))
    floats = {(st, nm): (v, desc) for st, nm, v, desc in _fixed_float(dp)}
    assert np.array_equal(floats[("fixed_solve", "twist")][0].twist, sol.twist)
    if not floats[("fixed_irls", "twist")][0].ok:
        raise ValueError(f"fixed: the {be.name} weighted normal equations are refused")

    def put_float(stage, name):
        v, desc = floats.pop((stage, name))
        w.add(stage, name, v.twist if hasattr(v, "twist") else v, "<f8", desc, model="fixed")

    n_int = 0
    for stage in FIXED_STAGES:  # stage by stage, float words where they belong
        if (stage, "range") in floats:
            put_float(stage, "range")
        for st, name, x, fmts, axis, role, desc, extra in _fixed_words(dp):
            if st != stage:
                continue
            fl = [fmts] if axis is None else list(fmts)
            arr = np.asarray(x, dtype=np.int64)
            _assert_within(arr, fl, axis, f"{st}.{name}")
            qf = _qformat(fmts) if axis is None else [_qformat(f) for f in fl]
            more = {} if axis is None else {"qformat_axis": axis}
            w.add(st, name, arr, _int_dtype(fl), desc, role=role, model="fixed", qformat=qf,
                  **more, **extra)
            n_int += 1
        for st, nm in [k for k in floats if k[0] == stage]:
            put_float(st, nm)
    lo, hi = dp["range"]
    return {
        "model": "lfkernels.fixed (bit-exact integer Q-format model, backend='fixed')",
        "spec": be.name,
        "params": dict(be.params),
        "input_range": be.input_range if be.input_range == "pair" else list(be.input_range),
        "range": [float(lo), float(hi)],
        "lsb": float(dp["lsb"]),
        "filters": "farid5", "border": border, "margin": list(margin), "form": "ray", "tiles": list(tiles),
        "robust": ROBUST,
        "stages": list(FIXED_STAGES),
        "integer_entries": n_int,
        "rounding": "round half away from zero: rshift(X, k) = sign(X) floor((|X| + 2^(k-1)) / 2^k); k <= 0 an "
                    "exact left shift; nothing saturates or clamps",
        "conventions": {
            "qformat": "value = integer * 2^-frac (gradient words in input LSBs); q = sQi.f / uQi.f: signed / "
                       "unsigned, i integer bits (sign excluded), f fraction bits; bits = word width (sign "
                       "included); |integer| <= bound by construction",
            "qformat_axis": "where present, qformat is a list: one format per index along that axis",
            "dtype": "the narrowest of (u)int8/16/32/64 holding the format (compare integers, not bytes, across "
                     "dtypes); rule 'exact': max |x - ref| must be 0",
            "ray_order": "fixed_geometry.rays, fixed_rows.*, fixed_irls.w_q: the used rays in the order of rows.index",
            "accumulators": "fixed_normal.acc pairs (x, y) of row words in the order of normal.acc; "
                            + " ".join(f"{x}{y}" for x, y in PAIRS),
            "check": "check_golden(DIR, 'fixed') rebuilds the model from 'params' and 'input_range', quantises "
                     "input.L0/L1 (compared with q0, q1), runs the integer path from the stored q0, q1 and the "
                     "weighted sums from the stored w_q, and compares every integer entry exactly",
        },
        "formats": be.formats(frames),
    }


def _assert_within(arr: np.ndarray, fmts: list, axis, key: str) -> None:
    # a word outside its derived format would be a bug of the model, not of the golden file
    parts = [arr] if axis is None else [np.take(arr, i, axis=axis) for i in range(arr.shape[axis])]
    assert len(parts) == len(fmts), key
    for part, f in zip(parts, fmts):
        if part.size:
            assert int(np.abs(part).max()) <= f.bound and (f.signed or int(part.min()) >= 0), (key, f)


def _compare_int(entry: dict, x, ref: np.ndarray, note: str = "") -> StageResult:
    """Integer words compared exactly, in Python integers (no float64 rounding above 2^53)."""
    key = (entry["stage"], entry["name"])
    x = np.asarray(x)
    if x.shape != ref.shape:
        return StageResult(*key, "FAIL", float("nan"), float("nan"), "exact", f"shape {x.shape} != stored {ref.shape}")
    if x.dtype.kind not in "iu":
        return StageResult(*key, "FAIL", float("nan"), float("nan"), "exact", f"not integer words ({x.dtype})")
    xi, ri = x.astype(np.int64), ref.astype(np.int64)
    neq = xi != ri
    n = int(neq.sum())
    peak = max((abs(int(v)) for v in (ri.max(), ri.min())), default=0) if ri.size else 0
    if n == 0:
        return StageResult(*key, "pass", 0.0, 0.0, "exact", note)
    dif = np.abs(xi[neq].astype(object) - ri[neq].astype(object))
    max_abs = int(dif.max())
    first = tuple(int(i) for i in np.argwhere(neq)[0])
    text = (f"{n} of {neq.size} words differ; first at {first}: {int(xi[first])} != stored {int(ri[first])}"
            + (f"; {note}" if note else ""))
    return StageResult(*key, "FAIL", float(max_abs), max_abs / peak if peak else float("inf"), "exact", text)


def _stored_setup(arr: Dict[str, np.ndarray]):
    """Frames, camera, filter bank and margin of a golden directory's stored inputs."""
    L0, L1 = np.array(arr["input.L0"]), np.array(arr["input.L1"])
    K = Intrinsics(np.array(arr["input.H"]), float(arr["input.D"][0]))
    bank = FilterBank(**{a: FilterPair(np.array(arr[f"filters.P_{a}"]), np.array(arr[f"filters.D_{a}"]))
                         for a in AXES})
    margin = tuple(int(m) for m in arr["input.margin"])
    return L0, L1, K, bank, margin


def _fixed_for(cfg: dict, backend, directory) -> object:
    """The fixed model of ``cfg`` (``manifest["fixed"]``); ``backend`` must be it (or plain ``"fixed"``)."""
    from .fixed.backend import FixedBackend

    rng = cfg["input_range"]
    try:
        stored = FixedBackend(**cfg["params"], input_range=rng if rng == "pair" else tuple(rng))
    except (TypeError, ValueError) as exc:
        raise GoldenError(f"{directory / 'manifest.json'}: fixed.params / fixed.input_range do not make a fixed "
                          f"model ({exc})") from None
    if isinstance(backend, str) and backend.strip() == "fixed":
        return stored
    be = backend if isinstance(backend, FixedBackend) else get_backend(backend)
    diffs = [f"{k}={be.params[k]} (stored {v})" for k, v in stored.params.items() if be.params[k] != v]
    if be.input_range != stored.input_range:
        diffs.append(f"input_range={be.input_range!r} (stored {stored.input_range!r})")
    if diffs:
        raise GoldenError(f"{directory}: the bit-exact vectors were written by {cfg['spec']}; backend {be.name} "
                          f"differs in {', '.join(diffs)}. Integer words hold for one configuration only: check with "
                          f"--backend fixed (the stored configuration) or write new vectors with --fixed SPEC")
    return be


def _check_fixed(directory: Path, manifest: dict, arr: Dict[str, np.ndarray], backend,
                 tols: Dict[str, dict]) -> List[StageResult]:
    """:func:`check_golden` of the fixed model against the bit-exact entries (module docstring)."""
    from .pipeline import prepare_frames

    cfg = manifest["fixed"]
    be = _fixed_for(cfg, backend, directory)
    entries = {f"{e['stage']}.{e['name']}": e for e in manifest["entries"] if e.get("model") == "fixed"}
    n_float = len(manifest["entries"]) - len(entries)
    results = [StageResult("integrity", f"{len(manifest['entries'])} files", "pass", 0.0, 0.0, "sha256",
                           "every .bin matches"),
               StageResult("float", f"{n_float} entries", "n/a", float("nan"), float("nan"), "",
                           "the float64 reference's entries: the fixed model's quantisation error is far above "
                           "their tolerances by design (check them with a float backend)")]
    seen = set()

    def cmp(key, x, note="", exact=True):
        """Integer words exactly (``_compare_int``), host floats by the library's rule (``_compare``)."""
        seen.add(key)
        if exact:
            results.append(_compare_int(entries[key], x, arr[key], note))
        else:
            results.append(_compare(key, tols[key], x, arr[key], note))

    L0, L1, K, bank, margin = _stored_setup(arr)
    border, tiles = cfg["border"], tuple(cfg["tiles"])
    # the ADC on the stored float32 frames
    adc = prepare_frames(L0, L1, K, backend=be, filters=bank, border=border, margin=margin, form="ray")
    cmp("fixed_input.range", list(adc.data["range"]), exact=False, note="min/max of input.L0, input.L1" if
        be.input_range == "pair" else "the configured input_range")
    for i, n in enumerate(("q0", "q1")):
        cmp(f"fixed_input.{n}", adc.data["q"][i], f"quantisation of input.L{i}")
    # the integer path from the stored codes, the weighted sums from the stored weights
    try:
        frames = be.prepare_codes(arr["fixed_input.q0"], arr["fixed_input.q1"], tuple(arr["fixed_input.range"]),
                                  L0.shape, K, bank, border, margin)
    except ValueError as exc:
        results.append(StageResult("fixed_gradients", "datapath", "FAIL", float("nan"), float("nan"), "",
                                   f"the stored codes cannot be run: {exc}"))
        return results
    ww = (arr["fixed_irls.w_q"], int(arr["fixed_irls.w_exp"][0]))
    try:
        dp = _fixed_run(be, frames, tiles, ww)
    except ValueError as exc:
        results.append(StageResult("fixed_irls", "w_q", "FAIL", float("nan"), float("nan"), "",
                                   f"the stored weights cannot be run: {exc}"))
        return results
    words = _fixed_words(dp)
    floats = _fixed_float(dp)
    produced = [f"{w_[0]}.{w_[1]}" for w_ in words] + [f"{f[0]}.{f[1]}" for f in floats]
    missing = [k for k in produced if k not in entries]
    unknown = [k for k in entries if k not in produced]
    if missing or unknown:
        what = (f"entry {missing[0]} is missing" if missing else
                f"entry {unknown[0]} is not a word of the fixed model {be.name}")
        more = len(missing) + len(unknown) - 1
        raise GoldenError(f"{directory / 'manifest.json'}: {what}{f' (and {more} more differences)' if more else ''}; "
                          f"the model writes {len(produced)} fixed entries (regenerate with golden --out --fixed)")
    # the host's float64 weights at the stored twist, quantised by the model
    R_h = be.residual(frames, np.array(arr["fixed_solve.twist"]))
    w_h, _ = be.robust_weights(frames, R_h, cfg.get("robust", ROBUST))
    own = be.weight_words(frames, w_h)
    for st, name, x, fmts, axis, role, desc, extra in words:
        key = f"{st}.{name}"
        if key in seen:
            continue
        if key == "fixed_irls.w_q":
            cmp(key, own[0].reshape(-1), "host float64 weights at fixed_solve.twist, quantised")
        elif key == "fixed_irls.w_exp":
            cmp(key, np.array([own[1]]))
        else:
            cmp(key, np.asarray(x, dtype=np.int64))
    for st, name, v, desc in floats:
        key = f"{st}.{name}"
        if key in seen:
            continue
        if hasattr(v, "twist"):
            cmp(key, v.twist, "" if v.ok else f"solve refused: {v.reason}", exact=False)
        else:
            cmp(key, v, exact=False)
    order = {st: k for k, st in enumerate(("integrity", "float") + FIXED_STAGES)}
    return sorted(results, key=lambda r: order.get(r.stage, len(order)))  # stable: manifest order within a stage


# ---------------------------------------------------------------------------------------- checking
@dataclass
class StageResult:
    """One comparison of :func:`check_golden`: ``status`` is ``"pass"``, ``"FAIL"`` or ``"n/a"``.

    ``max_abs`` is ``max|x - ref|`` (for a mask: the number of differing pixels); ``max_rel`` is the
    quantity the rule bounds where it is relative (``rel_max``: the largest per-group
    ``max|x - ref| / max|ref|``; ``rel_norm``: ``‖x - ref‖/‖ref‖``; a mask: the fraction of differing
    pixels), else ``max|x - ref| / max|ref|`` for information.
    """

    stage: str
    name: str
    status: str
    max_abs: float
    max_rel: float
    tolerance: str
    note: str = ""

    @property
    def passed(self) -> Optional[bool]:
        return None if self.status == "n/a" else self.status == "pass"

    def as_dict(self) -> dict:
        return asdict(self)


_ROLES = ("input", "expected", "reference")
#: Required keys of a manifest entry and their JSON types.
_ENTRY_KEYS = {"stage": str, "name": str, "role": str, "files": dict, "dtype": str, "shape": list, "nbytes": int,
               "sha256": str, "tolerance": dict}
_HEX = frozenset("0123456789abcdef")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _validate(manifest, path: Path) -> Dict[str, dict]:
    """Check ``manifest`` against this library's schema and rules; return its entries by ``"stage.name"``.

    Raises :class:`GoldenError` with one line naming the first problem: a missing or mistyped key,
    other comparison rules (:data:`RULES_SHA256`), options or a scene this library does not write, an
    entry missing, unknown or duplicated, or an entry whose role, dtype or shape is not the scene's.
    """
    def bad(msg):
        raise GoldenError(f"{path}: {msg}")

    if not isinstance(manifest, dict):
        bad(f"expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("format") != FORMAT:
        bad(f"format {manifest.get('format')!r}, this lfkernels reads format {FORMAT}")
    rec = manifest.get("rules_sha256")
    if not isinstance(rec, str):
        bad("no rules_sha256: the comparison rules this directory was written under are not recorded "
            "(regenerate with golden --out)")
    comp = manifest.get("comparison")
    if not isinstance(comp, dict) or _sha256_json(_rules_material(manifest.get("rules"), comp)) != rec:
        bad("the recorded comparison rules ('rules', 'comparison') do not hash to rules_sha256: one of them was "
            "edited (regenerate with golden --out)")
    if rec != RULES_SHA256:
        bad(f"written under other comparison rules (rules_sha256 {rec[:12]}..., this lfkernels "
            f"{RULES_SHA256[:12]}...): a check uses this library's tolerances only; regenerate with golden --out")
    scene = manifest.get("scene")
    if not isinstance(scene, dict):
        bad("no 'scene' object")
    shp = scene.get("shape")
    if not (isinstance(shp, list) and len(shp) == 4 and all(_is_int(n) and n >= 1 for n in shp)):
        bad(f"scene.shape: expected 4 positive integers (T, S, V, U), got {shp!r}")
    if scene.get("channels") not in (1, 3) or not _is_int(scene.get("channels")):
        bad(f"scene.channels: expected 1 or 3, got {scene.get('channels')!r}")
    opts, lib = manifest.get("options"), _library_options(scene)
    if not isinstance(opts, dict):
        bad("no 'options' object")
    for k in sorted(set(lib) | set(opts)):
        if opts.get(k, "<absent>") != lib.get(k, "<absent>"):
            bad(f"options.{k} is {opts.get(k, '<absent>')!r}; this lfkernels writes {lib.get(k, '<absent>')!r} "
                f"for a {'x'.join(map(str, shp))} scene (edited?)")
    if "entries" not in manifest:
        bad("no 'entries' list")
    entries = manifest["entries"]
    if not isinstance(entries, list) or not entries:
        bad(f"'entries' must be a non-empty list, got {entries!r:.40}")
    by_key: Dict[str, dict] = {}
    for i, e in enumerate(entries):
        where = f"entries[{i}]"
        if not isinstance(e, dict):
            bad(f"{where}: expected an object, got {type(e).__name__}")
        if isinstance(e.get("stage"), str) and isinstance(e.get("name"), str):
            where = f"entry {e['stage']}.{e['name']}"
        for k, typ in _ENTRY_KEYS.items():
            if k not in e:
                bad(f"{where}: no '{k}'")
            if not isinstance(e[k], typ) or (typ is int and isinstance(e[k], bool)):
                bad(f"{where}: '{k}' must be a JSON {typ.__name__}, got {e[k]!r:.40}")
        key = f"{e['stage']}.{e['name']}"
        if key in by_key:
            bad(f"{where} appears twice")
        if e["role"] not in _ROLES:
            bad(f"{where}: role {e['role']!r} is not one of {_ROLES}")
        if e["files"] != {"npy": f"{key}.npy", "bin": f"{key}.bin"}:
            bad(f"{where}: files must be {{'npy': '{key}.npy', 'bin': '{key}.bin'}}, got {e['files']!r:.80}")
        try:
            dt = np.dtype(e["dtype"])
        except TypeError:
            bad(f"{where}: dtype {e['dtype']!r} is not a NumPy dtype")
        if dt.kind not in "iuf" or dt.str != e["dtype"] or dt.str[0] not in "<|":
            bad(f"{where}: dtype {e['dtype']!r}: expected a little-endian integer or float dtype ('<f8', '<i4', '|u1')")
        if not all(_is_int(n) and n >= 0 for n in e["shape"]):
            bad(f"{where}: shape must be a list of non-negative integers, got {e['shape']!r:.60}")
        need = int(np.prod(e["shape"], dtype=np.int64)) * dt.itemsize
        if e["nbytes"] != need:
            bad(f"{where}: nbytes {e['nbytes']} != {need}, what shape {e['shape']} of {e['dtype']} holds")
        if len(e["sha256"]) != 64 or not set(e["sha256"]) <= _HEX:
            bad(f"{where}: sha256 must be 64 lower-case hex digits")
        if e["tolerance"].get("rule") not in RULES:
            bad(f"{where}: tolerance.rule {e['tolerance'].get('rule')!r} is not one of {tuple(RULES)}")
        fixed_stage = e["stage"].startswith("fixed_")
        if fixed_stage != (e.get("model") == "fixed") or (fixed_stage and e["stage"] not in FIXED_STAGES):
            bad(f"{where}: an entry of the fixed model has a stage of {FIXED_STAGES} and model 'fixed', and only it")
        by_key[key] = e
    T, S, V, U = shp
    scene_text = f"{T}x{S}x{V}x{U} scene, {scene['channels']} channel(s)"
    schema = _float_schema(scene)
    missing = [k for k in schema if k not in by_key]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        bad(f"entry {missing[0]} is missing{more}: the float64 reference writes {len(schema)} entries "
            "(regenerate with golden --out)")
    for k in by_key:
        if not k.startswith("fixed_") and k not in schema:
            bad(f"entry {k} is not an entry of the float64 reference")
    for k, (role, dtype, shape) in schema.items():
        e = by_key[k]
        if e["role"] != role:
            bad(f"entry {k}: role {e['role']!r}, expected {role!r}")
        if e["dtype"] != dtype:
            bad(f"entry {k}: dtype {e['dtype']!r}, this entry is {dtype!r}")
        if e["shape"] != shape:
            bad(f"entry {k}: shape {e['shape']}, the {scene_text} gives {shape}")
    fixed_keys = [k for k in by_key if k.startswith("fixed_")]
    if "fixed" in manifest:
        cfg = manifest["fixed"]
        if not isinstance(cfg, dict):
            bad("'fixed' must be an object")
        for k, typ in (("spec", str), ("params", dict), ("border", str), ("tiles", list)):
            if not isinstance(cfg.get(k), typ):
                bad(f"fixed.{k}: expected a JSON {typ.__name__}, got {cfg.get(k)!r:.40}")
        rng = cfg.get("input_range")
        if not (rng == "pair" or (isinstance(rng, list) and len(rng) == 2 and
                                  all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)
                                      for x in rng))):
            bad(f"fixed.input_range: expected 'pair' or [lo, hi], got {rng!r:.40}")
        for k in ("border", "tiles"):
            if cfg[k] != opts[k]:
                bad(f"fixed.{k} is {cfg[k]!r}, options.{k} is {opts[k]!r}")
        if cfg.get("robust", ROBUST) != ROBUST:
            bad(f"fixed.robust is {cfg.get('robust')!r}; this lfkernels writes {ROBUST!r}")
        for k, (role, kinds, shape) in _fixed_schema(scene).items():
            if k not in by_key:
                bad(f"entry {k} is missing: the fixed model's check starts from it "
                    "(regenerate with golden --out --fixed)")
            e = by_key[k]
            if e["role"] != role or np.dtype(e["dtype"]).kind not in kinds or e["shape"] != shape:
                bad(f"entry {k}: role {e['role']!r}, dtype {e['dtype']!r}, shape {e['shape']}; expected role "
                    f"{role!r}, a{'n integer' if kinds == 'iu' else ' float'} dtype, shape {shape} ({scene_text})")
        floats = {"fixed_input.range", "fixed_normal.scale", "fixed_solve.twist", "fixed_irls.scale",
                  "fixed_irls.twist"}
        for k in fixed_keys:
            if k not in floats and np.dtype(by_key[k]["dtype"]).kind not in "iu":
                bad(f"entry {k}: dtype {by_key[k]['dtype']!r}; the fixed model's words are integers")
    elif fixed_keys:
        bad(f"entry {fixed_keys[0]} is a word of the fixed model, but the manifest has no 'fixed' section")
    return by_key


def _load(directory: Path):
    """The manifest (validated: :func:`_validate`) and its arrays read from the ``.bin`` files, with a list of
    integrity failures."""
    path = directory / "manifest.json"
    if not path.is_file():
        raise GoldenError(f"{directory}: no manifest.json (not a golden directory; write one with write_golden)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GoldenError(f"{path}: not valid JSON ({exc})") from None
    by_key = _validate(manifest, path)
    arrays: Dict[str, np.ndarray] = {}
    bad: List[StageResult] = []

    def fail(key, tol, note):
        bad.append(StageResult("integrity", key, "FAIL", float("nan"), float("nan"), tol, note))

    for key, e in by_key.items():
        f = directory / e["files"]["bin"]
        if not f.is_file():
            fail(key, "sha256", f"missing file {f.name}")
            continue
        raw = f.read_bytes()
        if len(raw) != e["nbytes"]:
            fail(key, "size", f"{f.name} holds {len(raw)} bytes, the manifest's {e['shape']} of {e['dtype']} "
                              f"{e['nbytes']}")
            continue
        digest = hashlib.sha256(raw).hexdigest()
        if digest != e["sha256"]:
            fail(key, "sha256", f"{f.name} altered: sha256 {digest[:12]}… != manifest {e['sha256'][:12]}…")
            continue
        a = np.frombuffer(raw, dtype=np.dtype(e["dtype"])).reshape(e["shape"])
        # the .npy is a convenience copy of the same bytes: an edited .npy would mislead a port too
        g = directory / e["files"]["npy"]
        try:
            b = np.load(g, allow_pickle=False) if g.is_file() else None
        except Exception:  # noqa: BLE001 - any unreadable .npy (truncated, pickled, garbage) is a failure
            b = None
        if b is None or b.tobytes() != raw:
            fail(key, "npy == bin", f"{g.name} missing, unreadable or its bytes differ from {f.name}")
            continue
        if b.dtype != a.dtype or b.shape != a.shape:
            fail(key, "npy == bin", f"{g.name} holds {b.dtype.str} {list(b.shape)}, the manifest says {e['dtype']} "
                                    f"{e['shape']}")
            continue
        arrays[key] = a
    if not bad:
        stored = [int(m) for m in arrays["input.margin"]]
        if stored != manifest["options"]["margin"]:
            raise GoldenError(f"{path}: input.margin holds {stored}, options.margin is {manifest['options']['margin']}")
    return manifest, arrays, bad


def _same_tolerance(a, b) -> bool:
    """Recorded and library tolerances agree: the same rule and groups, every bound within float64 rounding
    (a derived bound summed in another order on another machine differs in its last bits)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_tolerance(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_tolerance(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in (a, b)):
            return False
        return abs(a - b) <= 1e-9 * max(abs(a), abs(b))
    return type(a) is type(b) and a == b


def _tolerance_text(t: dict) -> str:
    return ", ".join(f"{k} {v!r:.60}" for k, v in t.items() if k != "text")


def _library_tolerances_of(path: Path, by_key: Dict[str, dict], arr: Dict[str, np.ndarray]) -> Dict[str, dict]:
    """The library's tolerance of every entry; a manifest recording another one is refused (:class:`GoldenError`)."""
    tols = _library_tolerances(list(by_key), arr)
    for key, e in by_key.items():
        if not _same_tolerance(e["tolerance"], tols[key]):
            raise GoldenError(f"{path}: the recorded tolerance of {key} ({_tolerance_text(e['tolerance'])}) is not "
                              f"this lfkernels' ({_tolerance_text(tols[key])}): a check uses the library's tolerances, "
                              "never the manifest's; the manifest was edited (regenerate with golden --out)")
    return tols


def _compare(key: str, tol: dict, x, ref: np.ndarray, note: str = "", extra: Optional[dict] = None) -> StageResult:
    """Compare ``x`` with the stored ``ref`` of entry ``key`` by the library's tolerance ``tol`` (:data:`RULES`)."""
    rule = tol["rule"]
    key = tuple(key.split(".", 1))
    x = np.asarray(x, np.float64)
    r = np.asarray(ref, np.float64)
    if x.shape != r.shape:
        return StageResult(*key, "FAIL", float("nan"), float("nan"), rule, f"shape {x.shape} != stored {r.shape}")
    d = np.abs(x - r)
    max_abs = float(d.max()) if d.size else 0.0
    peak = float(np.abs(r).max()) if r.size else 0.0
    max_rel = max_abs / peak if peak > 0 else (0.0 if max_abs == 0 else float("inf"))
    if rule == "exact":
        ok, text = bool(np.array_equal(x, r)), "exact"
    elif rule == "abs":
        atol = np.asarray(tol["atol"], np.float64)
        ok = bool(np.all(d <= atol))
        text = f"abs ≤ {float(np.max(atol)):.2g}" + (" (per element)" if atol.size > 1 else "")
    elif rule == "rel_max":
        rtol = float(tol["rtol"])
        groups = tol.get("groups") or [["all", 0, None]]
        rels = []
        for _, a, b in groups:
            gd, gr = d[..., a:b], np.abs(r[..., a:b])
            gp = float(gr.max()) if gr.size else 0.0
            ge = float(gd.max()) if gd.size else 0.0
            rels.append(ge / gp if gp > 0 else (0.0 if ge == 0 else float("inf")))
        max_rel = max(rels)
        ok, text = max_rel <= rtol, f"rel ≤ {rtol:.2g}" + (" per group" if tol.get("groups") else "")
    elif rule == "rel_norm":
        rtol = float(tol["rtol"])
        nr = float(np.linalg.norm(r))
        max_rel = float(np.linalg.norm(x - r)) / nr if nr > 0 else float(np.linalg.norm(x - r))
        ok, text = max_rel <= rtol, f"‖·‖ rel ≤ {rtol:.2g}"
    elif rule == "mask":
        score, thr = extra["score"], float(extra["threshold"])
        diff = x != r
        n_diff = int(diff.sum())
        borderline = np.abs(score - thr) <= float(tol["atol"])
        ok = bool(np.all(borderline[diff]))
        max_abs, max_rel = float(n_diff), n_diff / max(diff.size, 1)
        text = "differ only where |score-thr| ≤ {:.2g}".format(float(tol["atol"]))
        note = note or f"{n_diff} of {diff.size} pixels differ" + (" (all borderline)" if n_diff and ok else "")
    else:
        raise GoldenError(f"{'.'.join(key)}: unknown comparison rule {rule!r}")
    return StageResult(*key, "pass" if ok else "FAIL", max_abs, max_rel, text, note)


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
    from .fixed.backend import FixedBackend
    from .pipeline import prepare_frames

    be = get_backend(backend)  # an unknown name fails here, before any file is read
    d = Path(directory)
    manifest, arr, bad = _load(d)
    n_files = len(manifest["entries"])
    if bad:
        return bad
    entries = {f"{e['stage']}.{e['name']}": e for e in manifest["entries"]}
    tols = _library_tolerances_of(d / "manifest.json", entries, arr)
    is_fixed = isinstance(be, FixedBackend)
    if is_fixed and "fixed" in manifest:
        return _check_fixed(d, manifest, arr, backend, tols)
    results = [StageResult("integrity", f"{n_files} files", "pass", 0.0, 0.0, "sha256", "every .bin matches")]
    if is_fixed:
        results.append(StageResult("fixed", "no integer vectors", "n/a", float("nan"), float("nan"), "",
                                   "this directory has float vectors only: the fixed model's quantisation error is "
                                   "far above their tolerances by design (write bit-exact ones with --fixed SPEC)"))

    def cmp(key, x, note="", extra=None):
        results.append(_compare(key, tols[key], x, arr[key], note, extra))

    opts = manifest["options"]
    L0, L1, K, bank, margin = _stored_setup(arr)
    # host tables rebuilt from the stored taps and camera: a port that reads them reads what the kernels get
    bands = band_tables(bank, L0.shape, opts["border"])
    G, hray, _, _ = geometry_tables(K)
    for key, x in (("tables.band_taps", bands.taps), ("tables.band_lo", bands.los),
                   ("tables.band_struct", np.array(bands.struct)), ("tables.G", G), ("tables.hray", hray)):
        cmp(key, x, "host tables from the stored taps / H")

    frames = prepare_frames(L0, L1, K, backend=be, filters=bank, border=opts["border"], margin=margin,
                            form=opts.get("form", "ray"))
    use = np.broadcast_to(frames.use, frames.shape)

    # stage 1
    g = be.gradients(frames, GRADIENTS)
    H4t = K.H[:4, :4].T
    for key in ("gradients.view_A_PtPsM", "gradients.view_B_DtPsM", "gradients.view_C_PtDsM",
                "gradients.view_E_PtPsDelta"):
        results.append(StageResult(*key.split(".", 1), "n/a", float("nan"), float("nan"), "",
                                   "not exposed by the interface"))
    ray = [g["L_s"], g["L_t"], g["L_u"], g["L_v"]]
    for row, n in enumerate(("L_i", "L_j", "L_k", "L_l")):
        cmp(f"gradients.{n}", sum(H4t[row, c] * ray[c] for c in range(4) if H4t[row, c] != 0.0),
            "H4ᵀ · ray gradients")
    cmp("gradients.L_tau", g["L_tau"])
    for n in ("L_s", "L_t", "L_u", "L_v"):
        cmp(f"gradients.{n}", g[n])

    # stage 2: rows never leave the kernels
    for key in ("rows.a", "rows.b"):
        results.append(StageResult(*key.split(".", 1), "n/a", float("nan"), float("nan"), "",
                                   "rows live in registers; checked through the accumulators"))

    # stage 3
    ne = be.normal_equations(frames)
    cmp("normal.acc", pack(ne))
    cmp("normal.n", [ne.n])
    nv, nu = opts["tiles"]
    tl = be.normal_equations(frames, tiles=(nv, nu))
    cmp("normal.tiles", np.array([[pack(t) for t in row] for row in tl]))
    cmp("normal.tiles_n", np.array([[t.n for t in row] for row in tl]))

    # stage 4: the host solve, on the backend's accumulators
    sol = solve(ne)
    cmp("solve.twist", sol.twist, "" if sol.ok else f"solve refused: {sol.reason}")

    # stage 5, at the stored twist
    twist = np.array(arr["solve.twist"])
    R_h = be.residual(frames, twist)
    R = be.to_numpy(frames, R_h)
    cmp("residual.R", R)
    pw = power_db(g["L_tau"], R, use)
    cmp("residual.power_db", [pw["L_tau"], pw["R"], pw["ratio"]], "host, from the backend's L_tau and R")
    cm = change_mask(R, frames.margin, None, float(opts["mask_k"]))
    cmp("mask.score", cm.score, "host, from the backend's R")
    cmp("mask.threshold", [cm.threshold])
    cmp("mask.mask", cm.mask.astype(np.uint8),
        extra={"score": arr["mask.score"], "threshold": arr["mask.threshold"][0]})

    # stage 6: one IRLS iteration from the stored twist, on the backend's own residual
    w_h, scale = be.robust_weights(frames, R_h, opts["robust"])
    cmp("irls.scale", [scale])
    cmp("irls.weights", be.to_numpy(frames, w_h))
    wne = be.normal_equations(frames, w_h)
    cmp("irls.acc", pack(wne))
    wsol = solve(wne)
    cmp("irls.twist", wsol.twist, "" if wsol.ok else f"solve refused: {wsol.reason}")
    results.append(StageResult("irls", "median", "n/a", float("nan"), float("nan"), "",
                               "robust_scale returns the MAD only"))
    if "fixed" in manifest:
        n_int = sum(e.get("model") == "fixed" for e in manifest["entries"])
        results.append(StageResult("fixed", f"{n_int} entries", "n/a", float("nan"), float("nan"), "",
                                   f"bit-exact words of {manifest['fixed']['spec']}: check them with --backend fixed"))
    return results


def format_results(results: List[StageResult], title: str = "") -> str:
    """A plain-text table of :func:`check_golden` results."""
    head = ("stage", "name", "max abs", "max rel", "tolerance", "result", "note")
    rows = [head]
    for r in results:
        fa = "" if np.isnan(r.max_abs) else f"{r.max_abs:.3g}"
        fr = "" if np.isnan(r.max_rel) else f"{r.max_rel:.3g}"
        rows.append((r.stage, r.name, fa, fr, r.tolerance, r.status, r.note))
    widths = [max(len(row[k]) for row in rows) for k in range(len(head) - 1)]
    lines = [title] if title else []
    for k, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w_) for c, w_ in zip(row[:-1], widths)) + ("  " + row[-1] if row[-1] else ""))
        if k == 0:
            lines.append("  ".join("-" * w_ for w_ in widths))
    n_fail = sum(r.status == "FAIL" for r in results)
    n_pass = sum(r.status == "pass" for r in results)
    lines.append(f"{n_pass} passed, {n_fail} failed, {sum(r.status == 'n/a' for r in results)} not applicable")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------- CLI
def _finite(text: str) -> float:
    try:
        return _opt.real("x", float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    from ._cliargs import ArgumentParser
    from ._cliargs import count as _count

    p = ArgumentParser(
        prog="lfkernels golden",
        description="Write golden vectors of every stage (--out DIR), or check a backend against them (--check DIR).")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", metavar="DIR", help="write the golden vectors and manifest.json into DIR")
    mode.add_argument("--check", metavar="DIR", help="re-run --backend on DIR's inputs and compare every stage")
    p.add_argument("--backend", metavar="B", help="with --check: numpy, opencl[:device], warp-cpu, warp-cuda[:N], "
                   "fixed (default for a directory written with --fixed)")
    p.add_argument("--fixed", nargs="?", const="", metavar="SPEC",
                   help="with --out: also write the bit-exact integer words of the fixed-point model; SPEC as in "
                        "backend='fixed:SPEC' (e.g. 10, 10,48, 10,acc_bits=40; default: the fixed defaults)")
    p.add_argument("--input-range", nargs=2, type=_finite, metavar=("LO", "HI"),
                   help="with --fixed: the range the input codes span (default: min/max of the frame pair)")
    p.add_argument("--scene", default="moving-object", choices=SCENES, help="built-in scene (default moving-object)")
    p.add_argument("--size", nargs=2, type=_count(1), metavar=("V", "U"), default=(32, 32),
                   help="pixels (default 32 32)")
    p.add_argument("--views", nargs=2, type=_count(1), metavar=("T", "S"), default=(9, 9), help="views (default 9 9)")
    p.add_argument("--channels", type=int, default=1, choices=(1, 3), help="colour channels (default 1)")
    p.add_argument("--seed", type=_count(0), default=0, help="texture seed (default 0)")
    return p


def _has_fixed(directory) -> bool:
    """Whether ``directory``'s manifest holds bit-exact vectors of the fixed model (False if unreadable)."""
    try:
        return "fixed" in json.loads((Path(directory) / "manifest.json").read_text())
    except (OSError, ValueError):
        return False


def main(argv: Optional[List[str]] = None) -> int:
    """``golden --out DIR [--fixed [SPEC]] [...]`` → 0; ``golden --check DIR [--backend B]`` → 0 all pass,
    1 a stage failed (or a file was altered); 2 a usage error (unknown backend, not a golden directory,
    bad sizes, a fixed SPEC other than the stored one). ``--backend`` defaults to ``fixed`` for a
    directory written with ``--fixed``."""
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.out is not None:
            if args.backend is not None:
                p.error("--backend goes with --check (the golden vectors come from the float64 reference)")
            if args.input_range is not None and args.fixed is None:
                p.error("--input-range goes with --fixed")
            T, S = args.views
            V, U = args.size
            from ._cliargs import check_out_dir

            check_out_dir(args.out)
            fixed = None if args.fixed is None else _fixed_backend(args.fixed, args.input_range)
            try:
                m = write_golden(args.out, scene=args.scene, shape=(T, S, V, U), channels=args.channels,
                                 seed=args.seed, fixed=fixed)
            except OSError as exc:
                raise ValueError(f"--out: cannot write {args.out}: {exc.strerror or exc}") from None
            except ValueError as exc:
                msg = str(exc)
                if msg.startswith(("shape", "scene ")) or "filter support" in msg:   # the size: --views, --size
                    raise ValueError(f"--views {T} {S} --size {V} {U}: {msg}") from None
                raise
            total = sum(e["nbytes"] for e in m["entries"])
            extra = f", {m['fixed']['integer_entries']} of them bit-exact integer words of {m['fixed']['spec']}" \
                if "fixed" in m else ""
            print(f"wrote {len(m['entries'])} arrays{extra} ({total / 2**20:.1f} MiB of .bin, each also as .npy) and "
                  f"manifest.json to {args.out}")
            return 0
        if args.fixed is not None or args.input_range is not None:
            p.error("--fixed and --input-range go with --out (--check reads the configuration from the manifest)")
        if args.backend is None:
            if not _has_fixed(args.check):
                p.error("--check needs --backend B")
            args.backend = "fixed"
        results = check_golden(args.check, args.backend)
    except (ValueError, TypeError, OSError, RuntimeError) as exc:
        from ._cliargs import report_error

        return report_error("golden", exc)
    print(format_results(results, f"golden check of {args.check} on backend {args.backend}"))
    if any(r.stage == "integrity" and r.status == "FAIL" for r in results):
        print("golden files were altered or are missing: nothing was run (regenerate with --out)", file=sys.stderr)
    return 1 if any(r.status == "FAIL" for r in results) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
