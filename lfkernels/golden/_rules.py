"""The comparison rules of the golden vectors (:mod:`lfkernels.golden`): the rule texts (:data:`RULES`), the rule
of every entry (:data:`RULE_TABLE`), the bounds derived from the stored values (:data:`DERIVED`) and the hash a
manifest records of them (:data:`RULES_SHA256`). The numeric tolerances are those of :mod:`lfkernels.tolerances`;
a check takes every tolerance from here, never from the manifest."""

from __future__ import annotations

import hashlib
import json
from typing import Dict

import numpy as np

from ..reference.residual import DEFAULT_MASK_K
from ..tolerances import (
    ACC_RTOL,
    FIXED_TWIST_RTOL,
    GRAD_RTOL,
    MAD_RTOL,
    RES_ATOL_OF_LTAU,
    TWIST_RTOL,
    WACC_RTOL,
    WEIGHT_ATOL,
)
from ._results import GoldenError

__all__ = ["FORMAT", "TILES", "ROBUST", "RULES", "RULE_TABLE", "DERIVED", "RULES_VERSION", "CONSTANTS",
           "RULES_SHA256"]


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



def _tol(rule: str, **kw) -> dict:
    t = {"rule": rule}
    t.update({k: v for k, v in kw.items() if v is not None})
    t["text"] = RULES[rule]
    return t

