"""Scores of estimates against ground truth."""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np

__all__ = ["precision_recall", "best_f1", "twist_error", "roc_auc", "roc_curve", "mask_scores"]


def precision_recall(mask: np.ndarray, truth: np.ndarray) -> Dict[str, float]:
    """``precision = TP/(TP+FP)``, ``recall = TP/(TP+FN)``, ``f1`` (their harmonic mean) and ``iou =
    TP/(TP+FP+FN)`` (intersection over union); NaN when undefined."""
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
    iou = tp / (tp + fp + fn) if tp + fp + fn else float("nan")
    return {"precision": p, "recall": r, "f1": f1, "iou": iou}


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
    best = {"f1": 0.0, "threshold": float("nan"), "precision": float("nan"), "recall": float("nan"),
            "iou": float("nan")}
    for thr in np.unique(np.quantile(sc, np.linspace(0.0, 1.0, n_thresholds))):
        m = precision_recall(sc > thr, truth)
        if m["f1"] == m["f1"] and m["f1"] > best["f1"]:
            best = {**m, "threshold": float(thr)}
    return best


def _midranks(x: np.ndarray) -> np.ndarray:
    # Ties get the mean of the ranks they span (1-based), so equal scores count ½ in the AUC.
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    _, start, counts = np.unique(xs, return_index=True, return_counts=True)
    mid = start + (counts + 1) / 2.0
    ranks = np.empty(x.size)
    ranks[order] = np.repeat(mid, counts)
    return ranks


def roc_auc(score: np.ndarray, truth: np.ndarray) -> float:
    """ROC area under the curve of ``score`` (higher = more likely changed) against the bool ``truth``.

    ``AUC = (Σ rank(score⁺) - n⁺(n⁺+1)/2) / (n⁺ n⁻)`` with mid-ranks; NaN when a class is empty.
    """
    s = np.asarray(score, np.float64).ravel()
    t = np.asarray(truth, bool).ravel()
    if s.shape != t.shape:
        raise ValueError(f"score and truth: sizes differ, {s.size} vs {t.size}")
    if not np.all(np.isfinite(s)):
        raise ValueError("score: contains non-finite values")
    n_pos = int(t.sum())
    n_neg = t.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = _midranks(s)
    return float((r[t].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def roc_curve(score: np.ndarray, truth: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """False- and true-positive rates ``(FPR, TPR)`` of ``score > thr`` for every distinct threshold,
    from (0, 0) to (1, 1): ``FPR = FP / n⁻``, ``TPR = TP / n⁺``."""
    s = np.asarray(score, np.float64).ravel()
    t = np.asarray(truth, bool).ravel()
    order = np.argsort(-s, kind="mergesort")
    s, t = s[order], t[order]
    # Cut only between distinct scores: tied pixels enter together (a diagonal segment, as the AUC counts them).
    cut = np.r_[np.nonzero(np.diff(s))[0], s.size - 1]
    tp = np.cumsum(t)[cut]
    fp = np.cumsum(~t)[cut]
    n_pos, n_neg = max(int(t.sum()), 1), max(int((~t).sum()), 1)
    return np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos]


def mask_scores(mask: np.ndarray, score: np.ndarray, truth: np.ndarray) -> Dict[str, float]:
    """A change mask scored the way the field reports it: precision, recall, F1, IoU of ``mask`` and the
    ROC AUC of the ``score`` it was thresholded from, against ``truth`` (all the same shape)."""
    return {**precision_recall(mask, truth), "auc": roc_auc(score, truth)}
