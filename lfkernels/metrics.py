"""Scores of estimates against ground truth."""

from __future__ import annotations

from typing import Dict

import numpy as np

__all__ = ["precision_recall", "best_f1", "twist_error"]


def precision_recall(mask: np.ndarray, truth: np.ndarray) -> Dict[str, float]:
    """``precision = TP/(TP+FP)``, ``recall = TP/(TP+FN)``, ``f1`` (their harmonic mean); NaN when undefined."""
    m = np.asarray(mask, dtype=bool)
    t = np.asarray(truth, dtype=bool)
    if m.shape != t.shape:
        raise ValueError(f"mask and truth: shapes differ, {m.shape} vs {t.shape}")
    tp = int(np.sum(m & t))
    fp = int(np.sum(m & ~t))
    fn = int(np.sum(~m & t))
    p = tp / (tp + fp) if tp + fp else float("nan")
    r = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * p * r / (p + r) if (tp and p + r > 0) else (0.0 if tp + fp + fn else float("nan"))
    return {"precision": p, "recall": r, "f1": f1}


def twist_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Relative error ``|ṽ̂ - ṽ| / |ṽ|`` (Euclidean, over the six components)."""
    e = np.asarray(estimate, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    return float(np.linalg.norm(e - t) / np.linalg.norm(t))


def best_f1(score: np.ndarray, truth: np.ndarray, n_thresholds: int = 256) -> Dict[str, float]:
    """The best F1 over thresholds of ``score`` (an oracle: it looks at ``truth``), with its threshold.

    Thresholds are ``n_thresholds`` quantiles of the score; for comparing detectors independently of
    their threshold rule.
    """
    sc = np.asarray(score, dtype=np.float64)
    best = {"f1": 0.0, "threshold": float("nan"), "precision": float("nan"), "recall": float("nan")}
    for thr in np.unique(np.quantile(sc, np.linspace(0.0, 1.0, n_thresholds))):
        m = precision_recall(sc > thr, truth)
        if m["f1"] == m["f1"] and m["f1"] > best["f1"]:
            best = {**m, "threshold": float(thr)}
    return best
