"""Checking a backend against a golden directory (:func:`lfkernels.golden.check_golden`): the comparison of one
entry by its rule (:func:`_compare`), of integer words exactly (:func:`_compare_int`), and the re-run of a float
backend or of the fixed model stage by stage on the stored inputs."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from ..backend import GRADIENTS
from ..backends import get_backend
from ..device import band_tables, geometry_tables
from ..reference.normal import pack, solve
from ..reference.residual import change_mask, power_db
from ._fixed import _fixed_float, _fixed_for, _fixed_run, _fixed_words
from ._manifest import FIXED_STAGES, _library_tolerances_of, _load, _stored_setup
from ._results import GoldenError, StageResult
from ._rules import ROBUST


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



def _check_fixed(directory: Path, manifest: dict, arr: Dict[str, np.ndarray], backend,
                 tols: Dict[str, dict], compare=_compare) -> List[StageResult]:
    """:func:`lfkernels.golden.check_golden` of the fixed model against the bit-exact entries
    (:mod:`lfkernels.golden`); host floats are compared by ``compare``."""
    from ..pipeline import prepare_frames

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
        """Integer words exactly (``_compare_int``), host floats by the library's rule (``compare``)."""
        seen.add(key)
        if exact:
            results.append(_compare_int(entries[key], x, arr[key], note))
        else:
            results.append(compare(key, tols[key], x, arr[key], note))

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



def _check_golden(directory, backend, compare=_compare) -> List[StageResult]:
    """:func:`lfkernels.golden.check_golden` (its docstring says what is run and compared), every float entry
    compared by ``compare`` (:func:`_compare`)."""
    from ..fixed.backend import FixedBackend
    from ..pipeline import prepare_frames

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
        return _check_fixed(d, manifest, arr, backend, tols, compare)
    results = [StageResult("integrity", f"{n_files} files", "pass", 0.0, 0.0, "sha256", "every .bin matches")]
    if is_fixed:
        results.append(StageResult("fixed", "no integer vectors", "n/a", float("nan"), float("nan"), "",
                                   "this directory has float vectors only: the fixed model's quantisation error is "
                                   "far above their tolerances by design (write bit-exact ones with --fixed SPEC)"))

    def cmp(key, x, note="", extra=None):
        results.append(compare(key, tols[key], x, arr[key], note, extra))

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

