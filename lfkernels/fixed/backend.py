"""The ``"fixed"`` backend: a bit-exact integer model of the gradient, row and reduction kernels.

Stages and their arithmetic:

=====================================  =====================================================================
stage                                  arithmetic
=====================================  =====================================================================
input quantisation (``prepare``)       float64 ADC model ``q = ⌊(x − lo)(2^B − 1)/(hi − lo) + ½⌋``, then integer
M2 = q0 + q1, Δ = q1 − q0              integer, exact
17 separable 1D passes → L_i..L_τ      integer (int64), taps with ``tap_bits`` fraction bits, rounding to
                                       ``grad_frac`` fraction bits after every pass
chain rule → L_s, L_t, D·L_u, D·L_v    integer (``normal_equations``, used rays), ``coef_bits`` coefficients,
                                       ``row_bits`` words
rows a (6), b (``normal_equations``)   integer, ``coef_bits`` geometry, ``row_bits`` words
28 accumulators                        integer, pre-accumulation shift per accumulator, ``acc_bits`` wide
IRLS weights in the accumulation       quantised to ``weight_bits`` fraction bits (integer from there on)
6×6 solve                              float64 on the host (the pipeline's ``solve``), from the dequantised sums
residual, MAD scale, IRLS weights,     float64: the reference functions (the float chain rule included) on
robust cost, ``gradients()``           the *dequantised* index-gradient words, what a port would hand to a float
                                       host; inherited from the numpy backend
=====================================  =====================================================================

Every format, bound and shift is derived at configuration time from the widths, the filter taps,
the light-field shape and the geometry (never from the data); :meth:`FixedBackend.formats` lists
them. Deterministic to the bit: integer NumPy (int64, proven not to overflow) in a fixed order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from ..backend import Frames, tile_slices
from ..lightfield import Intrinsics, check_span
from ..reference.backend import NumpyBackend
from ..reference.filters import AXES, FilterBank
from ..reference.gradients import Gradients
from ..reference.normal import NormalEquations, unpack
from .gradients import CHAINS, INDEX_GRADIENTS, GradientPlan, int_gradients, int_passes, quantise_input
from .normal import PAIRS, AccPlan, acc_plan, accumulate, chain_words, geometry_words, ray_gradient_words, row_words
from .qformat import Fmt, Word, format_table

__all__ = ["FixedBackend", "parse_option", "PARAMS", "DEFAULTS"]

#: Parameters, their accepted ranges and meaning (also the keywords of the option string).
PARAMS = {
    "input_bits": (2, 16, "B: unsigned input code width"),
    "acc_bits": (8, 64, "W: width of each of the 28 accumulators"),
    "tap_bits": (1, 24, "F: fraction bits of the filter taps"),
    "grad_frac": (0, 24, "G: fraction bits kept after every 1D filter pass (in input LSBs)"),
    "coef_bits": (2, 32, "width of the geometry words (chain rule G', s, t, u/D, v/D)"),
    "row_bits": (2, 32, "width of the per-ray words (ray gradients, L_z, Q, a, b)"),
    "weight_bits": (1, 30, "fraction bits of the IRLS weights"),
}
#: Default widths (kernels/README.md, "Fixed-point model": 1 % on every built-in scene needs much less).
DEFAULTS = {"input_bits": 10, "acc_bits": 48, "tap_bits": 10, "grad_frac": 4, "coef_bits": 16, "row_bits": 18,
            "weight_bits": 16}
#: Positional order of the option string ``fixed:B,W``.
POSITIONAL = ("input_bits", "acc_bits")


def _check_int(name: str, value) -> int:
    lo, hi, what = PARAMS[name]
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}] ({what}), got {value!r}")
    return int(value)


def parse_option(option: str) -> dict:
    """Parse the option of ``backend="fixed:<option>"``.

    Syntax: up to two positional integers ``B[,W]`` (input_bits, acc_bits), then (or instead)
    ``name=value`` items, comma separated, e.g. ``"10"``, ``"10,48"``, ``"10,acc_bits=40,row_bits=16"``.
    """
    out: dict = {}
    items = [it.strip() for it in str(option).split(",")] if str(option).strip() else []
    seen_kw = False
    for pos, item in enumerate(items):
        if not item:
            raise ValueError(f"backend='fixed:{option}': empty item; expected 'B[,W]' or name=value items "
                             f"({', '.join(PARAMS)})")
        if "=" in item:
            seen_kw = True
            name, _, text = (s.strip() for s in item.partition("="))
            if name not in PARAMS:
                raise ValueError(f"backend='fixed:{option}': unknown parameter {name!r}; expected one of "
                                 f"{', '.join(PARAMS)}")
        else:
            if seen_kw or pos >= len(POSITIONAL):
                raise ValueError(f"backend='fixed:{option}': positional item {item!r} at place {pos + 1}; only "
                                 f"{' and '.join(POSITIONAL)} may be given by position, before name=value items")
            name, text = POSITIONAL[pos], item
        if name in out:
            raise ValueError(f"backend='fixed:{option}': {name} given twice")
        try:
            value = int(text, 10)
        except ValueError:
            raise ValueError(f"backend='fixed:{option}': {name}: expected an integer, got {text!r}") from None
        try:
            out[name] = _check_int(name, value)
        except ValueError as exc:
            raise ValueError(f"backend='fixed:{option}': {exc}") from None
    return out


@dataclass
class _RowPlan:
    """Geometry words, row formats and accumulator shifts of one used slab."""

    sl: Tuple[slice, ...]
    geo: Dict[str, Word]
    row_fmts: List[Fmt]
    formats: Dict[str, Fmt]
    acc: AccPlan
    # the intermediate words of the row stage, kept for :meth:`FixedBackend.datapath`
    chain: List[Word] = field(default_factory=list)
    ray: Dict[str, Word] = field(default_factory=dict)
    extra: Dict[str, Word] = field(default_factory=dict)


class FixedBackend(NumpyBackend):
    """Bit-exact fixed-point model of the gradient, row and accumulation kernels (module docstring).

    Parameters
    ----------
    input_bits : int
        B, the unsigned input code width (8, 10, 12, ...).
    acc_bits : int
        W, the width of each of the 28 accumulators. Products are shifted right before the sum by
        the least amount that provably keeps the sum of the light field's used rays inside W bits.
    tap_bits : int
        F, fraction bits of the quantised filter taps.
    grad_frac : int
        G, fraction bits (below the input LSB) kept after every 1D filter pass.
    coef_bits : int
        Width of the geometry words (chain-rule matrix, s, t, u/D, v/D).
    row_bits : int
        Width of the per-ray words (ray gradients, L_z, Q̃, the six row values, b).
    weight_bits : int
        Fraction bits of the IRLS weights when they enter the accumulation.
    input_range : "pair" or (lo, hi)
        What the codes ``0 .. 2^B − 1`` span: ``"pair"`` (default) the minimum and maximum over both
        frames (an exposure set per pair; the twist does not depend on it), or a fixed
        ``(lo, hi)`` (an ADC range): samples outside it raise a ValueError (nothing is clamped).

    Use ``estimate_motion(..., backend=FixedBackend(input_bits=10, acc_bits=40))`` or the option
    string ``backend="fixed:10,40"`` (:func:`parse_option`).
    """

    def __init__(self, input_bits: int = DEFAULTS["input_bits"], acc_bits: int = DEFAULTS["acc_bits"], *,
                 tap_bits: int = DEFAULTS["tap_bits"], grad_frac: int = DEFAULTS["grad_frac"],
                 coef_bits: int = DEFAULTS["coef_bits"], row_bits: int = DEFAULTS["row_bits"],
                 weight_bits: int = DEFAULTS["weight_bits"], input_range: Union[str, Tuple[float, float]] = "pair"):
        p = {k: _check_int(k, v) for k, v in dict(input_bits=input_bits, acc_bits=acc_bits, tap_bits=tap_bits,
                                                   grad_frac=grad_frac, coef_bits=coef_bits, row_bits=row_bits,
                                                   weight_bits=weight_bits).items()}
        # int64 safety of the weighted row w_q·a: at most 2^weight_bits · 2^(row_bits−1) <= 2^61 within these ranges
        self.params = p
        for k, v in p.items():  # also as attributes: be.input_bits, be.acc_bits, ...
            setattr(self, k, v)
        self.input_range = self._check_range(input_range)
        extras = ",".join(f"{k}={v}" for k, v in p.items() if k not in POSITIONAL and v != DEFAULTS[k])
        rng = "" if self.input_range == "pair" else f",range={self.input_range[0]:g}..{self.input_range[1]:g}"
        self.name = f"fixed:{p['input_bits']},{p['acc_bits']}" + (f",{extras}" if extras else "") + rng

    @staticmethod
    def _check_range(r):
        if isinstance(r, str):
            if r != "pair":
                raise ValueError(f"input_range: expected 'pair' or (lo, hi), got {r!r}")
            return r
        try:
            lo, hi = (float(x) for x in r)
        except (TypeError, ValueError):
            raise ValueError(f"input_range: expected 'pair' or two numbers (lo, hi), got {r!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"input_range: expected finite lo < hi, got {r!r}")
        check_span("input_range", lo, hi)  # the LSB squared scales the normal equations: it must stay in float64
        return lo, hi

    def __repr__(self) -> str:
        return (f"FixedBackend({', '.join(f'{k}={v}' for k, v in self.params.items())}, "
                f"input_range={self.input_range!r})")

    def _widths(self, *names: str) -> str:
        return ", ".join(f"{n}={self.params[n]}" for n in names)

    # ------------------------------------------------------------------ stage 1 (integer)
    def prepare(self, L0, L1, shape, intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        if form != "ray":
            raise ValueError(f"form: backend 'fixed' implements the division-free ray-space form only, got {form!r} "
                             "(the Lambertian form divides; use backend='numpy')")
        p = self.params
        lo, hi = self._range(L0, L1)
        q0 = quantise_input(L0, lo, hi, p["input_bits"], "L0")
        q1 = quantise_input(L1, lo, hi, p["input_bits"], "L1")
        return self.prepare_codes(q0, q1, (lo, hi), shape, intrinsics, bank, border, margin, form)

    def prepare_codes(self, q0, q1, input_range: Tuple[float, float], shape, intrinsics: Intrinsics,
                      bank: FilterBank, border: str, margin: Tuple[int, int, int, int], form: str = "ray") -> Frames:
        """:meth:`prepare` from the input codes (what the ADC delivers): the integer path from ``q0``, ``q1``.

        ``input_range = (lo, hi)`` is what the codes ``0 .. 2^B − 1`` span (it sets the LSB ``Δx``, used
        only to dequantise). Codes that are not integers in ``[0, 2^B − 1]`` of ``shape`` raise a ValueError.
        """
        if form != "ray":
            raise ValueError(f"form: backend 'fixed' implements the division-free ray-space form only, got {form!r}")
        shape = tuple(int(n) for n in shape)
        p = self.params
        top = (1 << p["input_bits"]) - 1
        codes = []
        for name, q in (("q0", q0), ("q1", q1)):
            q = np.asarray(q)
            if q.shape != shape or q.dtype.kind not in "iu":
                raise ValueError(f"{name}: expected integer codes of shape {shape}, got {q.dtype} {q.shape}")
            q = np.asarray(q, dtype=np.int64)
            if q.size and (int(q.min()) < 0 or int(q.max()) > top):
                raise ValueError(f"{name}: codes outside [0, {top}] (input_bits={p['input_bits']})")
            codes.append(q)
        q0, q1 = codes
        if isinstance(input_range, str):
            raise ValueError(f"input_range: expected the (lo, hi) the codes span, got {input_range!r}")
        lo, hi = self._check_range(input_range)
        lsb = (hi - lo) / ((1 << p["input_bits"]) - 1)
        gplan = GradientPlan.build(shape, bank, border, p["input_bits"], p["tap_bits"], p["grad_frac"])
        idx_fmts = gplan.output_fmts()
        g = int_gradients(q0, q1, gplan)
        idx = {k: Word(g[k], idx_fmts[k]) for k in INDEX_GRADIENTS}
        data = {"int": {"index": idx}, "plan": gplan, "lsb": lsb, "range": (lo, hi), "q": (q0, q1), "rows": {}}
        data["g"] = self._dequantised(idx, intrinsics, lsb)
        data["rays"] = intrinsics.rays(shape)
        return Frames(backend=self, shape=shape, intrinsics=intrinsics, form=form, margin=margin, data=data)

    def _range(self, L0, L1) -> Tuple[float, float]:
        if self.input_range != "pair":
            return self.input_range
        lo = float(min(np.min(L0), np.min(L1)))
        hi = float(max(np.max(L0), np.max(L1)))
        if not hi > lo:  # both frames one constant: no code range to span (the pipeline refuses this earlier)
            raise ValueError("input_range: the frame pair is one constant value; give input_range=(lo, hi)")
        check_span("L0 and L1", lo, hi)  # each frame passed; two frames far apart can still span too much
        return lo, hi

    @staticmethod
    def _dequantised(idx: Dict[str, Word], intrinsics: Intrinsics, lsb: float) -> Gradients:
        """Float64 gradients of the integer index-gradient words ``X·2^-G·Δx``, through the float chain rule."""
        def val(w: Word):
            return w.x.astype(np.float64) * (2.0 ** -w.fmt.frac * lsb)

        L_s, L_t, L_u, L_v = intrinsics.chain_rule(*(val(idx[k]) for k in ("L_i", "L_j", "L_k", "L_l")))
        return Gradients(L_s=L_s, L_t=L_t, L_u=L_u, L_v=L_v, L_tau=val(idx["L_tau"]))

    # ------------------------------------------------------------------ stages 2-3 (integer)
    def _row_plan(self, frames: Frames) -> Tuple[_RowPlan, List[Word]]:
        data = frames.data
        key = tuple(frames.margin)
        if key not in data["rows"]:
            sl = self._slab(frames)
            p = self.params
            gplan: GradientPlan = data["plan"]
            # the used slab's index gradients, with the (tighter) bound of the slab: rows never see the border
            idx = {k: Word(w.x[sl], replace(w.fmt, bound=gplan.slab_bound(CHAINS[k], frames.margin)))
                   for k, w in data["int"]["index"].items()}
            G = chain_words(frames.intrinsics, p["coef_bits"])
            geo = geometry_words(frames.intrinsics, frames.shape, sl, p["coef_bits"])
            formats: Dict[str, Fmt] = {k: w.fmt for k, w in idx.items()}
            formats.update({w.fmt.name: w.fmt for w in G})
            formats.update({k: w.fmt for k, w in geo.items()})
            widths = self._widths("row_bits", "coef_bits", "grad_frac")
            ray = ray_gradient_words(idx, G, p["row_bits"], widths, formats)
            extra: Dict[str, Word] = {}
            words = row_words(ray, idx["L_tau"], geo, p["row_bits"], widths, formats, extra)
            acc = acc_plan([w.fmt for w in words], frames.n_used, p["acc_bits"])
            data["rows"] = {key: (_RowPlan(sl, geo, [w.fmt for w in words], formats, acc, G, ray, extra),
                                  words)}  # one slab kept
        return data["rows"][key]

    def normal_equations_batch(self, frames: Frames, pairs: int):
        # the word formats are planned for one light field's shape and bounds: a stack is another datapath
        raise ValueError("backend: 'fixed' models one pair's integer datapath; estimate_motion_batch is not "
                         "part of it (call estimate_motion per pair)")

    def normal_equations(self, frames: Frames, weights_handle=None, tiles=None):
        plan, words = self._row_plan(frames)
        lsb2 = frames.data["lsb"] * frames.data["lsb"]
        w_q, e = None, 0
        if weights_handle is not None:
            w_q, e = self._weights(np.broadcast_to(weights_handle, frames.shape)[plan.sl])
        scale = plan.acc.scales([f.frac for f in plan.row_fmts]) * lsb2 * 2.0 ** e

        def system(region) -> NormalEquations:
            S = accumulate(words, plan.acc, w_q, self.params["weight_bits"], region)
            n = int(np.prod(np.broadcast_to(words[6].x, words[6].x.shape)[region].shape))
            sum_w = float(n) if w_q is None else float(w_q[region].sum()) * 2.0 ** (e - self.params["weight_bits"])
            # float64 from here on (the host's solve): exact below 2^53, relative 2^-53 above
            return unpack(np.array([float(s) for s in S]) * scale, n, sum_w)

        if tiles is None:
            return system(())
        V, U = words[6].x.shape[2:4]
        return [[system((slice(None), slice(None), vs, us)) for us in tile_slices(U, tiles[1])]
                for vs in tile_slices(V, tiles[0])]

    def _weights(self, w: np.ndarray) -> Tuple[np.ndarray, int]:
        """``w_q = rha(w·2^(weight_bits − e))`` with the block exponent ``e = max(0, ⌈log2 max w⌉)`` (0 for w ≤ 1)."""
        w = np.asarray(w, dtype=np.float64)
        wmax = float(w.max()) if w.size else 0.0
        e = max(0, int(np.ceil(np.log2(wmax)))) if wmax > 0 else 0
        y = w * 2.0 ** (self.params["weight_bits"] - e)
        return np.floor(y + 0.5).astype(np.int64), e

    def weight_words(self, frames: Frames, weights_handle) -> Tuple[np.ndarray, int]:
        """The quantised weights of the used slab and their block exponent, ``(w_q, e)``, exactly as
        :meth:`normal_equations` forms them from ``weights_handle`` (value ``w_q·2^(e − weight_bits)``)."""
        plan, _ = self._row_plan(frames)
        return self._weights(np.broadcast_to(weights_handle, frames.shape)[plan.sl])

    def datapath(self, frames: Frames, tiles: Optional[Tuple[int, int]] = None,
                 weight_words: Optional[Tuple[np.ndarray, int]] = None) -> dict:
        """Every integer word of the model for ``frames``, with its format (bit-exact golden vectors).

        Computed by the model's own functions (the gradient passes are re-run unfreed by
        :func:`~lfkernels.fixed.gradients.int_passes` and asserted equal to the kept index
        gradients); nothing here changes a result. Keys:

        ``q0, q1`` (Word: codes), ``range`` (lo, hi), ``lsb``; ``taps`` {axis: (P, D) Words};
        ``bands`` {(axis, "P"/"D"): IntBand}; ``passes`` {chain prefix: Word}, the sources M2, Δ and every
        distinct pass output over the whole field (full-length prefixes: the index gradients);
        ``slab_fmts`` {index gradient: its format over the used slab}; ``chain`` (4 Words, G' rows);
        ``geometry`` {s, t, ũ, ṽ: Word} (broadcastable to the used slab); ``ray`` {L_s, L_t, L_ũ, L_ṽ: Word};
        ``Q`` (Word Q̃); ``rows`` (7 Words a0..a5, b over the used slab); ``acc`` (AccPlan: shifts, formats);
        ``sums`` (28 int64), ``n``, ``scale`` (28 float64: value = sum·scale, in the light field's units²);
        with ``tiles=(n_v, n_u)``: ``tiles`` (n_v, n_u, 28) int64 with the whole slab's shifts, ``tiles_n``;
        with ``weight_words=(w_q, e)`` (:meth:`weight_words`): ``weighted`` {w_q, e, sums, scale, sum_w}.
        """
        data = frames.data
        p = self.params
        gplan: GradientPlan = data["plan"]
        q0, q1 = data["q"]
        memo = int_passes(q0, q1, gplan)
        for g in INDEX_GRADIENTS:  # the very words the model keeps (a failure is a bug in this model)
            assert np.array_equal(memo[CHAINS[g]], data["int"]["index"][g].x), g
        plan, words = self._row_plan(frames)
        B, F = p["input_bits"], p["tap_bits"]
        code = Fmt("input q", 0, (1 << B) - 1, False, "ADC code")
        taps = {}
        for a in AXES:
            P, D = gplan.taps[a]
            taps[a] = (Word(P, Fmt(f"taps P{a}", F, int(np.abs(P).max()), True)),
                       Word(D, Fmt(f"taps D{a}", F, int(np.abs(D).max()), True)))
        region_shape = words[6].x.shape
        lsb2 = data["lsb"] * data["lsb"]
        scale = plan.acc.scales([f.frac for f in plan.row_fmts]) * lsb2
        out = {"q0": Word(q0, replace(code, name="q0")), "q1": Word(q1, replace(code, name="q1")),
               "range": data["range"], "lsb": data["lsb"], "taps": taps, "bands": dict(gplan.bands),
               "passes": {k: Word(x, gplan.fmt(k)) for k, x in memo.items()},
               "slab_fmts": {g: plan.formats[g] for g in INDEX_GRADIENTS},
               "chain": list(plan.chain), "geometry": dict(plan.geo), "ray": dict(plan.ray),
               "Q": plan.extra["Q̃"], "rows": list(words), "acc": plan.acc,
               "sums": self._int_sums(accumulate(words, plan.acc)), "n": int(np.prod(region_shape)),
               "scale": scale}
        if tiles is not None:
            V, U = region_shape[2:4]
            vsl, usl = tile_slices(V, tiles[0]), tile_slices(U, tiles[1])
            sums = [[self._int_sums(accumulate(words, plan.acc, region=(slice(None), slice(None), vs, us)))
                     for us in usl] for vs in vsl]
            out["tiles"] = np.array(sums, dtype=np.int64).reshape(len(vsl), len(usl), len(PAIRS))
            T_, S_, _, _, C_ = region_shape
            out["tiles_n"] = np.array([[T_ * S_ * (vs.stop - vs.start) * (us.stop - us.start) * C_ for us in usl]
                                       for vs in vsl], dtype=np.int64)
        if weight_words is not None:
            w_q, e = weight_words
            w_q = np.asarray(w_q, dtype=np.int64).reshape(region_shape)
            wb = p["weight_bits"]
            out["weighted"] = {"w_q": w_q, "e": int(e),
                               "sums": self._int_sums(accumulate(words, plan.acc, w_q, wb)),
                               "scale": scale * 2.0 ** int(e),
                               "sum_w": float(w_q.sum()) * 2.0 ** (int(e) - wb)}
        return out

    @staticmethod
    def _int_sums(S) -> np.ndarray:
        return np.array([int(s) for s in S], dtype=np.int64)  # |S| <= 2^(W-1) - 1 <= 2^63 - 1

    # ------------------------------------------------------------------ reports
    def gradient_error_bounds(self, frames: Frames, bank: FilterBank, border: str = "odd") -> Dict[str, float]:
        """Worst-case ``|gradients() − reference|`` per field, in the light field's units.

        The reference is the float64 pipeline on the *dequantised input* ``lo + q·Δx`` (the input
        quantisation itself is not an error of the kernels). Index gradients: :func:`index_error_bounds`.
        Ray gradients go through the float chain rule ``H4⁻ᵀ`` (the host's), so
        ``e_r = Δx · Σ_c |H4⁻ᵀ[r, c]| · e_c``.
        """
        from .gradients import index_error_bounds

        data = frames.data
        e_idx = index_error_bounds(data["plan"], bank, border, frames.shape)
        G = np.linalg.inv(frames.intrinsics.H[:4, :4]).T
        lsb = data["lsb"]
        out = {name: lsb * sum(abs(G[r, c]) * e_idx[g] for c, g in enumerate(("L_i", "L_j", "L_k", "L_l")))
               for r, name in enumerate(("L_s", "L_t", "L_u", "L_v"))}
        out["L_tau"] = lsb * e_idx["L_tau"]
        return out

    def formats(self, frames: Frames) -> List[dict]:
        """Every word of the integer path for these frames: name, Q format, width, fraction, max value.

        Rows of the gradient stage (input, sources, pass outputs), geometry, ray gradients, row
        words and the 28 accumulators (with their pre-accumulation shifts).
        """
        data = frames.data
        p = self.params
        gplan: GradientPlan = data["plan"]
        B = p["input_bits"]
        fm: List[Fmt] = [Fmt("input q", 0, (1 << B) - 1, False, "ADC code"),
                         gplan.fmt(("M",)), gplan.fmt(("Δ",))]
        F = p["tap_bits"]
        for a in ("t", "s", "v", "u"):
            P, D = gplan.taps[a]
            fm.append(Fmt(f"taps P{a}", F, int(np.abs(P).max()), True, " ".join(map(str, P.tolist()))))
            fm.append(Fmt(f"taps D{a}", F, int(np.abs(D).max()), True, " ".join(map(str, D.tolist()))))
        fm += list(gplan.pass_fmts().values())
        fm.append(Fmt("pass MAC (widest)", F + p["grad_frac"], gplan.mac_bound(), True,
                      "raw Σ band·x before the rounding shift (passes 2-4; pass 1 has frac F+1 or F)"))
        plan, _ = self._row_plan(frames)
        fm += [replace(f, name=f"{k} (used slab)") if k in INDEX_GRADIENTS else f for k, f in plan.formats.items()]
        fm += list(plan.acc.fmts)
        return format_table(fm)
