"""Golden vectors: every stage of the float64 reference on one scene, as files a port diffs against.

``write_golden(DIR)`` renders a built-in scene (:func:`lfkernels.synth.make_scene`), rounds the pair
to float32 (what a port's input buffers hold), runs the float64 reference stage by stage on those
float32 values and writes every input and output twice — ``NAME.npy`` and ``NAME.bin`` (raw,
little-endian, C order: last axis fastest) — with ``manifest.json`` saying, per entry, the stage,
dtype, shape, tolerance and the rule it is compared by, and the sha256 of the ``.bin``.
``check_golden(DIR, backend)`` re-runs a backend on the stored inputs through the
:class:`lfkernels.Backend` interface only and compares every stage that interface produces.

The stages and their formulas (``DESIGN.md`` §2–3, ``lfkernels/reference/``):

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
with the derived ones (power table, mask score and threshold) bounded from them; each manifest
entry states its rule (:data:`RULES`).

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

from .backend import GRADIENTS, get_backend, tile_slices
from .device import band_tables, geometry_tables
from .lightfield import Intrinsics
from .reference.constraint import constraint_columns
from .reference.filters import AXES, FilterBank, FilterPair, make_filter_bank
from .reference.gradients import _AXIS_INDEX, _apply, check_filter_support, filter_axis, gradients
from .reference.normal import normal_equations, pack, solve
from .reference.residual import DEFAULT_MASK_K, change_mask, power_db, residual
from .reference.robust import TUNING, mad_scale, robust_weights
from .synth import SCENES, make_scene

__all__ = ["write_golden", "check_golden", "StageResult", "GoldenError", "RULES", "FORMAT", "FIXED_STAGES", "main"]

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

# Tolerances of tests/test_backends.py (its docstring gives the reasoning).
GRAD_RTOL = 3e-6        # four float32 filter passes of up to 9 taps, relative to max|ref|
ACC_RTOL = 1e-6         # rows formed in float32, summed in float64: M and r relative to their max
RES_ATOL_OF_LTAU = 5e-6  # the residual cancels: its error is stated against max|L_tau|
MAD_RTOL = 1e-4         # MAD scale: float32 cancellation near zero; histogram selection resolves 2^-30
WEIGHT_ATOL = 1e-3      # weights inherit the float32 residual error divided by sigma
WACC_RTOL = 1e-4        # weighted accumulators, through the weights
TWIST_RTOL = 1e-4       # the twist of the issue, end to end
FIXED_TWIST_RTOL = 1e-9  # fixed vectors: the float64 host solve of exact integer sums (LAPACK rounding only)

#: Stages of the fixed model's bit-exact words (``write_golden(..., fixed=SPEC)``), in manifest order.
FIXED_STAGES = ("fixed_input", "fixed_taps", "fixed_gradients", "fixed_geometry", "fixed_rows", "fixed_normal",
                "fixed_solve", "fixed_irls")


class GoldenError(ValueError):
    """A golden directory that cannot be used: missing files, a wrong format, altered files."""


# ---------------------------------------------------------------------------------------- writing
def _acc_groups() -> list:
    # M, r and E have different units (M ~ a², r ~ a·b, E ~ b²): each is compared against its own max.
    return [["M", 0, 21], ["r", 21, 27], ["E", 27, 28]]


class _Writer:
    def __init__(self, out: Path):
        self.out = out
        self.entries: List[dict] = []

    def add(self, stage: str, name: str, arr, dtype: str, description: str, tolerance: dict,
            role: str = "expected", **extra) -> np.ndarray:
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
                 "tolerance": tolerance, "description": description}
        entry.update(extra)
        self.entries.append(entry)
        return a


def _tol(rule: str, **kw) -> dict:
    t = {"rule": rule}
    t.update({k: v for k, v in kw.items() if v is not None})
    t["text"] = RULES[rule]
    return t


def _default_margin(bank: FilterBank, shape) -> tuple:
    # The pipeline's default (lfkernels.pipeline._margin): each axis' filter radius, 0 on a singleton axis.
    return tuple(bank[a].radius if shape[i] > 1 else 0 for i, a in enumerate(AXES))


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
    shape = tuple(int(n) for n in shape)
    if len(shape) != 4:
        raise ValueError(f"shape: expected (T, S, V, U), got {shape}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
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
    w = _Writer(out)

    # ---- inputs
    w.add("input", "L0", L0, "<f4", "frame at tau0, L[t, s, v, u, c] (float32: the port's input)",
          _tol("exact"), role="input")
    w.add("input", "L1", L1, "<f4", "frame at tau1, L[t, s, v, u, c]", _tol("exact"), role="input")
    w.add("input", "H", K.H, "<f8", "5x5 intrinsics, [s, t, u, v, 1] = H [i, j, k, l, 1], 0-based indices",
          _tol("exact"), role="input")
    w.add("input", "D", [K.D], "<f8", "plane separation D: a ray leaves (s, t, 0) in direction (u, v, D)",
          _tol("exact"), role="input")
    w.add("input", "margin", margin, "<i4", "samples without full filter support at each end of (t, s, v, u)",
          _tol("exact"), role="input")
    for a in AXES:
        w.add("filters", f"P_{a}", bank[a].prefilter, "<f8",
              f"prefilter taps of axis {a} (correlation: y[n] = sum_m h[m] x[n + m - r]; sum h = 1)",
              _tol("exact"), role="input")
        w.add("filters", f"D_{a}", bank[a].derivative, "<f8",
              f"derivative taps of axis {a} (correlation; sum_m h[m] (m - r) = 1)", _tol("exact"), role="input")
    bands = band_tables(bank, L0.shape, border)
    w.add("tables", "band_taps", bands.taps, "<f4",
          "every 1D filter as a banded matrix, border folded in: for t, s, v, u in turn P_a then D_a, each "
          "n_a x W_a row-major; y[n] = sum_w band[n, w] x[lo[n] + w] (lfkernels.device.band_tables)",
          _tol("exact"), role="input")
    w.add("tables", "band_lo", bands.los, "<i4", "lo[n] of each axis (t, s, v, u concatenated)",
          _tol("exact"), role="input")
    w.add("tables", "band_struct", np.array(bands.struct), "<i4",
          "rows n[4], W[4], offP[4], offD[4], offlo[4] (the kernels' bands_t; offsets into band_taps / band_lo)",
          _tol("exact"), role="input")
    G, hray, _, _ = geometry_tables(K)
    w.add("tables", "G", G, "<f4", "chain-rule matrix H4^-T (4x4 row-major, float32)", _tol("exact"), role="input")
    w.add("tables", "hray", hray, "<f4", "rows 0-3 of H (4x5 row-major, float32): ray coordinates of a sample",
          _tol("exact"), role="input")

    # ---- stage 1: gradients
    L0d, L1d = L0.astype(np.float64), L1.astype(np.float64)
    mid, diff = 0.5 * (L0d + L1d), L1d - L0d
    view = {"A_PtPsM": _view_pass(mid, bank, None, border), "B_DtPsM": _view_pass(mid, bank, "t", border),
            "C_PtDsM": _view_pass(mid, bank, "s", border), "E_PtPsDelta": _view_pass(diff, bank, None, border)}
    for n, x in view.items():
        w.add("gradients", f"view_{n}", x, "<f8",
              f"view pass (the kernels' view_filter) {n.split('_')[1]}, M = (L0+L1)/2, Delta = L1-L0; the pixel "
              "pass (v, u) of these gives the index gradients", _tol("rel_max", rtol=GRAD_RTOL), role="reference")
    idx = {"L_i": _apply(mid, bank, "s", border), "L_j": _apply(mid, bank, "t", border),
           "L_k": _apply(mid, bank, "u", border), "L_l": _apply(mid, bank, "v", border)}
    g = gradients(L0d, L1d, K, bank, border)
    ray = dict(zip(("L_s", "L_t", "L_u", "L_v"), K.chain_rule(idx["L_i"], idx["L_j"], idx["L_k"], idx["L_l"])))
    for n in ray:  # the stored index gradients and the reference's ray gradients are one computation
        assert np.array_equal(ray[n], getattr(g, n)), n
    formula = {"L_i": "P_t D_s P_v P_u M", "L_j": "D_t P_s P_v P_u M", "L_k": "P_t P_s P_v D_u M",
               "L_l": "P_t P_s D_v P_u M", "L_tau": "P_t P_s P_v P_u (L1 - L0)"}
    for n in ("L_i", "L_j", "L_k", "L_l"):
        w.add("gradients", n, idx[n], "<f8", f"index gradient {n} = {formula[n]} (T, S, V, U, C)",
              _tol("rel_max", rtol=GRAD_RTOL))
    w.add("gradients", "L_tau", g.L_tau, "<f8", f"temporal derivative L_tau = {formula['L_tau']}",
          _tol("rel_max", rtol=GRAD_RTOL))
    for n in ("L_s", "L_t", "L_u", "L_v"):
        w.add("gradients", n, ray[n], "<f8", f"ray gradient {n}: [L_s, L_t, L_u, L_v] = H4^-T [L_i, L_j, L_k, L_l]",
              _tol("rel_max", rtol=GRAD_RTOL))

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
    w.add("rows", "index", index, "<i4", f"(j, i, l, k, c) of each used ray; N rows, {order}", _tol("exact"),
          role="reference")
    w.add("rows", "rays", coords, "<f8", "(s, t, u, v) of each used ray, same order", _tol("exact"), role="reference")
    row_groups = [[f"a{k}", k, k + 1] for k in range(6)]
    w.add("rows", "a", A, "<f8",
          "constraint rows a (N x 6): [L_s, L_t, L_z, t L_z - D L_v - v Q, -s L_z + D L_u + u Q, "
          "s L_t - t L_s + u L_v - v L_u], L_z = -(u L_s + v L_t)/D, Q = (u L_u + v L_v)/D; not exposed by the "
          "Backend interface (rows live in registers): for a port's own diff",
          _tol("rel_max", rtol=GRAD_RTOL, groups=row_groups), role="reference")
    w.add("rows", "b", b, "<f8", "right-hand sides b = L_tau of the used rays, same order",
          _tol("rel_max", rtol=GRAD_RTOL), role="reference")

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
          _tol("exact"), role="reference")
    w.add("normal", "tiles", tiles, "<f8",
          f"28 accumulators of each tile ({nv} x {nu} x 28; tile_slices: contiguous, the first ones longer)",
          _tol("rel_max", rtol=ACC_RTOL, groups=_acc_groups()))
    w.add("normal", "tiles_n", tiles_n, "<i8", "rays folded into each tile", _tol("exact"))
    w.add("normal", "acc", pack(ne), "<f8",
          "the 28 accumulators [M_00..M_55 upper row-major (21), r_0..r_5, E], M = sum a a^T, r = sum a b, "
          "E = sum b^2", _tol("rel_max", rtol=ACC_RTOL, groups=_acc_groups()))
    w.add("normal", "n", [ne.n], "<i8", "rays folded in (N)", _tol("exact"))

    # ---- stage 4: solve
    sol = solve(ne)
    if not sol.ok:
        raise ValueError(f"scene {scene!r} at {shape}: the normal equations are refused ({sol.reason}); "
                         "choose a larger size")
    twist = w.add("solve", "twist", sol.twist, "<f8",
                  f"(q_x, q_y, q_z, w_x, w_y, w_z) solving M v = r (equilibrated Cholesky; cond {sol.condition:.3g})",
                  _tol("rel_norm", rtol=TWIST_RTOL))

    # ---- stage 5: residual, power table, change mask
    R = residual(g, rays, twist, "ray")
    eps_r = RES_ATOL_OF_LTAU * float(np.abs(g.L_tau).max())
    w.add("residual", "R", R, "<f8", "R = L_tau - a . v at solve.twist, every ray (T, S, V, U, C)",
          _tol("abs", atol=eps_r), atol_rule=f"{RES_ATOL_OF_LTAU:g} * max|L_tau|")
    pw = power_db(g.L_tau, R, use)
    # dB error bound from a per-ray error e: |mean((x+e)^2) - mean(x^2)| <= 2 e rms(x) + e^2.
    eps_t = GRAD_RTOL * float(np.abs(g.L_tau).max())

    def db_bound(x, e):
        ms_ = float(np.mean(x[use] ** 2))
        return float(10.0 * np.log10(1.0 + (2.0 * e * np.sqrt(ms_) + e * e) / ms_))

    p_tol = [db_bound(g.L_tau, eps_t), db_bound(R, eps_r)]
    p_tol.append(p_tol[0] + p_tol[1])
    w.add("residual", "power_db", [pw["L_tau"], pw["R"], pw["ratio"]], "<f8",
          "power table over the used rays, dB: [P(L_tau), P(R), P(L_tau) - P(R)], P(x) = 10 log10(mean x^2)",
          _tol("abs", atol=p_tol),
          atol_rule="10 log10(1 + (2 e rms + e^2)/ms) with e the per-ray bound of L_tau (gradients) or R")
    cm = change_mask(R, margin)
    # The score is a median (1-Lipschitz in the max norm) of sqrt(mean_c R^2) (1-Lipschitz too): its
    # error is at most R's; the threshold med + k 1.4826 MAD moves by at most (1 + 2 k 1.4826) times that.
    thr_tol = (1.0 + 2.0 * DEFAULT_MASK_K * 1.4826) * eps_r
    w.add("mask", "score", cm.score, "<f8",
          "rho(v, u) = median over the used views of sqrt(mean_c R^2); 0 outside the used pixels",
          _tol("abs", atol=eps_r))
    w.add("mask", "threshold", [cm.threshold], "<f8",
          f"median(rho) + {DEFAULT_MASK_K:g} * 1.4826 * MAD(rho) over the used pixels", _tol("abs", atol=thr_tol))
    w.add("mask", "mask", cm.mask, "u1", "change mask rho > threshold (V, U), 1 = changed",
          _tol("mask", atol=eps_r + thr_tol))

    # ---- stage 6: one IRLS iteration from solve.twist
    used_R = R[use]
    med = float(np.median(used_R))
    sigma = mad_scale(R, use)
    wts = robust_weights(R, sigma, ROBUST) * use
    wne = normal_equations(A, b, wts[slab].reshape(-1))
    wsol = solve(wne)
    if not wsol.ok:
        raise ValueError(f"scene {scene!r} at {shape}: the weighted normal equations are refused ({wsol.reason})")
    w.add("irls", "median", [med], "<f8", "median(R) over the used rays (the centre of the MAD)",
          _tol("none"), role="reference")
    w.add("irls", "scale", [sigma], "<f8", "sigma = 1.4826 * median(|R - median(R)|) over the used rays",
          _tol("rel_max", rtol=MAD_RTOL))
    w.add("irls", "weights", wts, "<f8",
          f"{ROBUST} weights w = 1/(1 + (R/(c sigma))^2), c = {TUNING[ROBUST]}, 0 outside the used rays",
          _tol("abs", atol=WEIGHT_ATOL))
    w.add("irls", "acc", pack(wne), "<f8", "weighted 28 accumulators (M = sum w a a^T, r = sum w a b, E = sum w b^2)",
          _tol("rel_max", rtol=WACC_RTOL, groups=_acc_groups()))
    w.add("irls", "twist", wsol.twist, "<f8", f"next twist: solve of the weighted system (cond {wsol.condition:.3g})",
          _tol("rel_norm", rtol=TWIST_RTOL))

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
        "entries": w.entries,
    }
    if fixed_be is not None:
        manifest["fixed"] = _write_fixed(w, fixed_be, L0, L1, K, bank, border, margin, (nv, nu))
        manifest["conventions"]["roles"] += ("; fixed_input.q0/q1: fed to the fixed model's integer path, and "
                                             "compared with the fixed model's quantisation of input.L0/L1")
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
    """``(stage, name, value, rule, description)`` of the float64 words of the fixed vectors."""
    from .reference.normal import unpack

    def twist(S, scale, n, sum_w):  # as FixedBackend.normal_equations, then the host's solve
        return solve(unpack(np.array([float(s) for s in S]) * scale, n, sum_w))

    out = [("fixed_input", "range", list(dp["range"]), _tol("exact"),
            "(lo, hi) the codes 0 .. 2^B - 1 span; LSB = (hi - lo)/(2^B - 1)"),
           ("fixed_normal", "scale", dp["scale"], _tol("exact"),
            "dequantisation of acc: value = S * 2^(k_xy - f_x - f_y) * LSB^2 (float64, what the host solves)"),
           ("fixed_solve", "twist", twist(dp["sums"], dp["scale"], dp["n"], float(dp["n"])),
            _tol("rel_norm", rtol=FIXED_TWIST_RTOL), "dequantised twist: host float64 solve of acc * scale")]
    if "weighted" in dp:
        wt = dp["weighted"]
        out += [("fixed_irls", "scale", wt["scale"], _tol("exact"), "dequantisation of the weighted sums (scale 2^e)"),
                ("fixed_irls", "twist", twist(wt["sums"], wt["scale"], dp["n"], wt["sum_w"]),
                 _tol("rel_norm", rtol=FIXED_TWIST_RTOL), "next twist: host float64 solve of the weighted sums")]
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
    floats = {(st, nm): (v, tol, desc) for st, nm, v, tol, desc in _fixed_float(dp)}
    assert np.array_equal(floats[("fixed_solve", "twist")][0].twist, sol.twist)
    if not floats[("fixed_irls", "twist")][0].ok:
        raise ValueError(f"fixed: the {be.name} weighted normal equations are refused")

    def put_float(stage, name):
        v, tol, desc = floats.pop((stage, name))
        w.add(stage, name, v.twist if hasattr(v, "twist") else v, "<f8", desc, tol, model="fixed")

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
            w.add(st, name, arr, _int_dtype(fl), desc, _tol("exact"), role=role, model="fixed", qformat=qf,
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
    stored = FixedBackend(**cfg["params"], input_range=rng if rng == "pair" else tuple(rng))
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


def _check_fixed(directory: Path, manifest: dict, arr: Dict[str, np.ndarray], backend) -> List[StageResult]:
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
        """Integer words exactly (``_compare_int``), host floats by their entry's rule (``_compare``)."""
        seen.add(key)
        if key not in entries:
            results.append(StageResult(*key.split(".", 1), "FAIL", float("nan"), float("nan"),
                                       "exact" if exact else "", "produced by the model but not in the manifest"))
        else:
            results.append((_compare_int if exact else _compare)(entries[key], x, arr[key], note))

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
    ww = (arr["fixed_irls.w_q"], int(arr["fixed_irls.w_exp"][0])) if "fixed_irls.w_q" in arr else None
    dp = _fixed_run(be, frames, tiles, ww)
    own = None
    if ww is not None:  # the host's float64 weights at the stored twist, quantised by the model
        R_h = be.residual(frames, np.array(arr["fixed_solve.twist"]))
        w_h, _ = be.robust_weights(frames, R_h, cfg.get("robust", ROBUST))
        own = be.weight_words(frames, w_h)
    for st, name, x, fmts, axis, role, desc, extra in _fixed_words(dp):
        key = f"{st}.{name}"
        if key in seen:
            continue
        if key == "fixed_irls.w_q":
            cmp(key, own[0].reshape(-1), "host float64 weights at fixed_solve.twist, quantised")
        elif key == "fixed_irls.w_exp":
            cmp(key, np.array([own[1]]))
        else:
            cmp(key, np.asarray(x, dtype=np.int64))
    for st, name, v, tol, desc in _fixed_float(dp):
        key = f"{st}.{name}"
        if key in seen:
            continue
        if hasattr(v, "twist"):
            cmp(key, v.twist, "" if v.ok else f"solve refused: {v.reason}", exact=False)
        else:
            cmp(key, v, exact=False)
    for key in entries:
        if key not in seen:
            results.append(StageResult(*key.split(".", 1), "FAIL", float("nan"), float("nan"), "",
                                       "in the manifest but not produced by the model"))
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


def _load(directory: Path):
    """The manifest and its arrays read from the ``.bin`` files, with a list of integrity failures."""
    path = directory / "manifest.json"
    if not path.is_file():
        raise GoldenError(f"{directory}: no manifest.json (not a golden directory; write one with write_golden)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise GoldenError(f"{path}: not valid JSON ({exc})") from None
    if manifest.get("format") != FORMAT:
        raise GoldenError(f"{path}: format {manifest.get('format')!r}, this lfkernels reads format {FORMAT}")
    arrays: Dict[str, np.ndarray] = {}
    bad: List[StageResult] = []
    for e in manifest["entries"]:
        key = f"{e['stage']}.{e['name']}"
        f = directory / e["files"]["bin"]
        if not f.is_file():
            bad.append(StageResult("integrity", key, "FAIL", float("nan"), float("nan"), "sha256",
                                   f"missing file {f.name}"))
            continue
        raw = f.read_bytes()
        digest = hashlib.sha256(raw).hexdigest()
        if digest != e["sha256"]:
            bad.append(StageResult("integrity", key, "FAIL", float("nan"), float("nan"), "sha256",
                                   f"{f.name} altered: sha256 {digest[:12]}… != manifest {e['sha256'][:12]}…"))
            continue
        a = np.frombuffer(raw, dtype=np.dtype(e["dtype"])).reshape(e["shape"])
        # the .npy is a convenience copy of the same bytes: an edited .npy would mislead a port too
        g = directory / e["files"]["npy"]
        try:
            same = g.is_file() and np.load(g, allow_pickle=False).astype(a.dtype).tobytes() == raw
        except Exception:  # noqa: BLE001 - any unreadable .npy (truncated, pickled, garbage) is a failure
            same = False
        if not same:
            bad.append(StageResult("integrity", key, "FAIL", float("nan"), float("nan"), "npy == bin",
                                   f"{g.name} missing or differs from {f.name}"))
            continue
        arrays[key] = a
    return manifest, arrays, bad


def _compare(entry: dict, x, ref: np.ndarray, note: str = "", extra: Optional[dict] = None) -> StageResult:
    """Compare ``x`` with the stored ``ref`` by the entry's rule (:data:`RULES`)."""
    tol = entry["tolerance"]
    rule = tol["rule"]
    key = (entry["stage"], entry["name"])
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
        raise GoldenError(f"{entry['stage']}.{entry['name']}: unknown comparison rule {rule!r}")
    return StageResult(*key, "pass" if ok else "FAIL", max_abs, max_rel, text, note)


def check_golden(directory, backend) -> List[StageResult]:
    """Re-run ``backend`` on the stored inputs and compare every stage it produces with the stored values.

    Only the :class:`lfkernels.Backend` interface is used (``prepare`` through
    :func:`lfkernels.pipeline.prepare_frames`, ``gradients``, ``normal_equations`` whole and tiled,
    ``residual``, ``robust_weights``, ``to_numpy``), plus host float64 steps every pipeline shares
    (the 6×6 solve, the power table, the change mask). Each stage is fed the *stored* inputs of that
    stage (the residual and the IRLS iteration use the stored twist), so an error shows where it
    arises instead of propagating.

    Every ``.bin`` file is first checked against its sha256 in the manifest; if any was altered or
    is missing, only those failures are returned (stage ``"integrity"``) and nothing is run.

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
        not a golden directory (:class:`GoldenError`).
    """
    from .pipeline import prepare_frames

    from .fixed.backend import FixedBackend

    be = get_backend(backend)  # an unknown name fails here, before any file is read
    d = Path(directory)
    manifest, arr, bad = _load(d)
    n_files = len(manifest["entries"])
    if bad:
        return bad
    is_fixed = isinstance(be, FixedBackend)
    if is_fixed and "fixed" in manifest:
        return _check_fixed(d, manifest, arr, backend)
    results = [StageResult("integrity", f"{n_files} files", "pass", 0.0, 0.0, "sha256", "every .bin matches")]
    if is_fixed:
        results.append(StageResult("fixed", "no integer vectors", "n/a", float("nan"), float("nan"), "",
                                   "this directory has float vectors only: the fixed model's quantisation error is "
                                   "far above their tolerances by design (write bit-exact ones with --fixed SPEC)"))
    entries = {f"{e['stage']}.{e['name']}": e for e in manifest["entries"]}

    def cmp(key, x, note="", extra=None):
        results.append(_compare(entries[key], x, arr[key], note, extra))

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
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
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
    p.add_argument("--input-range", nargs=2, type=float, metavar=("LO", "HI"),
                   help="with --fixed: the range the input codes span (default: min/max of the frame pair)")
    p.add_argument("--scene", default="moving-object", choices=SCENES, help="built-in scene (default moving-object)")
    p.add_argument("--size", nargs=2, type=int, metavar=("V", "U"), default=(32, 32), help="pixels (default 32 32)")
    p.add_argument("--views", nargs=2, type=int, metavar=("T", "S"), default=(9, 9), help="views (default 9 9)")
    p.add_argument("--channels", type=int, default=1, choices=(1, 3), help="colour channels (default 1)")
    p.add_argument("--seed", type=int, default=0, help="texture seed (default 0)")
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
            fixed = None if args.fixed is None else _fixed_backend(args.fixed, args.input_range)
            m = write_golden(args.out, scene=args.scene, shape=(T, S, V, U), channels=args.channels, seed=args.seed,
                             fixed=fixed)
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
    except (ValueError, TypeError, FileNotFoundError, RuntimeError) as exc:
        print(f"lfkernels golden: error: {exc}", file=sys.stderr)
        return 2
    print(format_results(results, f"golden check of {args.check} on backend {args.backend}"))
    if any(r.stage == "integrity" and r.status == "FAIL" for r in results):
        print("golden files were altered or are missing: nothing was run (regenerate with --out)", file=sys.stderr)
    return 1 if any(r.status == "FAIL" for r in results) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
