"""The bit-exact integer words of the fixed-point model (:mod:`lfkernels.fixed`) in a golden directory: which words
are stored, their Q formats and dtypes, writing them (``write_golden(..., fixed=SPEC)``) and rebuilding the model a
directory was written with (:mod:`lfkernels.golden`)."""

from __future__ import annotations

from dataclasses import replace
from typing import List

import numpy as np

from ..backends import get_backend
from ..reference.filters import AXES
from ..reference.normal import pack, solve
from ._manifest import FIXED_STAGES
from ._results import GoldenError
from ._rules import ROBUST


def _fixed_backend(fixed, input_range=None):
    """A :class:`lfkernels.fixed.FixedBackend` from ``write_golden``'s ``fixed`` argument."""
    from ..fixed.backend import FixedBackend, parse_option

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
    from ..fixed.gradients import CHAINS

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
    from ..fixed.gradients import CHAINS, INDEX_GRADIENTS, pass_name
    from ..fixed.normal import PAIRS
    from ..fixed.qformat import Fmt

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
    from ..reference.normal import unpack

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


def _write_fixed(w, be, L0, L1, K, bank, border, margin, tiles) -> dict:
    """Write the fixed model's words (:func:`_fixed_words`) through ``w`` (the writer of
    :func:`lfkernels.golden.write_golden`) and return the manifest's ``fixed`` section."""
    from ..fixed.normal import PAIRS
    from ..pipeline import prepare_frames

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



def _fixed_for(cfg: dict, backend, directory) -> object:
    """The fixed model of ``cfg`` (``manifest["fixed"]``); ``backend`` must be it (or plain ``"fixed"``)."""
    from ..fixed.backend import FixedBackend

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
