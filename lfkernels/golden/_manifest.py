"""The manifest of a golden directory (:mod:`lfkernels.golden`): the schema of the entries the writer produces for a
scene, the validation of a manifest against it and against this library's rules, and the loading of the stored
arrays (sizes, sha256, the ``.npy`` copies)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Dict, List

import numpy as np

from ..device import band_tables
from ..lightfield import Intrinsics
from ..reference.filters import AXES, FilterBank, FilterPair, make_filter_bank
from ..reference.residual import DEFAULT_MASK_K
from ..reference.robust import TUNING
from ._results import GoldenError, StageResult
from ._rules import FORMAT, ROBUST, RULES, RULES_SHA256, TILES, _library_tolerances, _rules_material, _sha256_json

__all__ = ["FIXED_STAGES"]


FIXED_STAGES = ("fixed_input", "fixed_taps", "fixed_gradients", "fixed_geometry", "fixed_rows", "fixed_normal",
                "fixed_solve", "fixed_irls")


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



def _stored_setup(arr: Dict[str, np.ndarray]):
    """Frames, camera, filter bank and margin of a golden directory's stored inputs."""
    L0, L1 = np.array(arr["input.L0"]), np.array(arr["input.L1"])
    K = Intrinsics(np.array(arr["input.H"]), float(arr["input.D"][0]))
    bank = FilterBank(**{a: FilterPair(np.array(arr[f"filters.P_{a}"]), np.array(arr[f"filters.D_{a}"]))
                         for a in AXES})
    margin = tuple(int(m) for m in arr["input.margin"])
    return L0, L1, K, bank, margin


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
