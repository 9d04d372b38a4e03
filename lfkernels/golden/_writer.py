"""Writing a golden directory (:func:`write_golden`): the float64 reference stage by stage on one scene, every
input and output as ``NAME.npy`` and ``NAME.bin``, and ``manifest.json`` (:mod:`lfkernels.golden`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from .. import _options as _opt
from ..backend import tile_slices
from ..device import band_tables, geometry_tables
from ..reference.constraint import constraint_columns
from ..reference.filters import AXES, FilterBank, make_filter_bank
from ..reference.gradients import _AXIS_INDEX, _apply, check_filter_support, filter_axis, gradients
from ..reference.normal import normal_equations, pack, solve
from ..reference.residual import DEFAULT_MASK_K, change_mask, power_db, residual
from ..reference.robust import TUNING, mad_scale, robust_weights
from ..synth import SCENES, make_scene
from ._fixed import _fixed_backend, _write_fixed
from ._manifest import _default_margin, _float_schema, _library_options
from ._rules import DERIVED, FORMAT, ROBUST, RULES, RULES_SHA256, TILES, _comparison, _library_tolerances

__all__ = ["write_golden"]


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
        Also write the bit-exact integer words of the fixed-point model (:mod:`lfkernels.golden`): an option
        string as in ``backend="fixed:<option>"`` (``""`` or ``"fixed"``: the defaults, ``"10,48"``,
        ``"10,acc_bits=40"``), a dict of its parameters, or a :class:`lfkernels.fixed.FixedBackend`
        (for an ``input_range`` other than ``"pair"``). None (default): float entries only.
    """
    from .. import __version__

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

