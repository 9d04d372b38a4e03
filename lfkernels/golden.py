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
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import asdict, dataclass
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

__all__ = ["write_golden", "check_golden", "StageResult", "GoldenError", "RULES", "FORMAT", "main"]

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
                 seed: int = 0) -> dict:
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
    """
    from . import __version__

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
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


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

    be = get_backend(backend)  # an unknown name fails here, before any file is read
    d = Path(directory)
    manifest, arr, bad = _load(d)
    n_files = len(manifest["entries"])
    if bad:
        return bad
    results = [StageResult("integrity", f"{n_files} files", "pass", 0.0, 0.0, "sha256", "every .bin matches")]
    entries = {f"{e['stage']}.{e['name']}": e for e in manifest["entries"]}

    def cmp(key, x, note="", extra=None):
        results.append(_compare(entries[key], x, arr[key], note, extra))

    opts = manifest["options"]
    L0, L1 = np.array(arr["input.L0"]), np.array(arr["input.L1"])
    K = Intrinsics(np.array(arr["input.H"]), float(arr["input.D"][0]))
    bank = FilterBank(**{a: FilterPair(np.array(arr[f"filters.P_{a}"]), np.array(arr[f"filters.D_{a}"]))
                         for a in AXES})
    margin = tuple(int(m) for m in arr["input.margin"])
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
    p.add_argument("--backend", metavar="B", help="with --check: numpy, opencl[:device], warp-cpu, warp-cuda[:N]")
    p.add_argument("--scene", default="moving-object", choices=SCENES, help="built-in scene (default moving-object)")
    p.add_argument("--size", nargs=2, type=int, metavar=("V", "U"), default=(32, 32), help="pixels (default 32 32)")
    p.add_argument("--views", nargs=2, type=int, metavar=("T", "S"), default=(9, 9), help="views (default 9 9)")
    p.add_argument("--channels", type=int, default=1, choices=(1, 3), help="colour channels (default 1)")
    p.add_argument("--seed", type=int, default=0, help="texture seed (default 0)")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    """``golden --out DIR [...]`` → 0; ``golden --check DIR --backend B`` → 0 all pass, 1 a stage failed
    (or a file was altered); 2 a usage error (unknown backend, not a golden directory, bad sizes)."""
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.out is not None:
            if args.backend is not None:
                p.error("--backend goes with --check (the golden vectors come from the float64 reference)")
            T, S = args.views
            V, U = args.size
            m = write_golden(args.out, scene=args.scene, shape=(T, S, V, U), channels=args.channels, seed=args.seed)
            total = sum(e["nbytes"] for e in m["entries"])
            print(f"wrote {len(m['entries'])} arrays ({total / 2**20:.1f} MiB of .bin, each also as .npy) and "
                  f"manifest.json to {args.out}")
            return 0
        if args.backend is None:
            p.error("--check needs --backend B")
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
