"""Scores of estimates against ground truth."""

from __future__ import annotations

from typing import Dict

import numpy as np

__all__ = ["precision_recall", "twist_error"]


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
