"""Stage 4 — residual, power table and change mask.

* Residual: ``R = L_τ - a · ṽ`` for every ray — the change the camera motion does not explain.
* Power in dB, as the paper's table: ``P(x) = 10 log10(mean(x²))`` over the rays used, for the
  (prefiltered) naive difference ``L_τ`` and for ``R``; ``ratio = P(L_τ) - P(R)`` (dB, higher = more
  of the change explained by the camera's motion).
* Change mask, per pixel ``(v, u)``: the residual aggregated over the views by the median of its
  magnitude, ``ρ(v, u) = median_{t, s} sqrt(mean_c R²)`` over the used views, thresholded. The
  median, not the mean, because a moving object changes the ray in (nearly) every view, while an
  occlusion edge — where the linear model also fails — corrupts only the few views in which the
  edge falls inside the filter support. The default threshold is robust:
  ``median(ρ) + k · 1.4826 · MAD(ρ)`` with ``k = 10`` (over the used pixels): background residual is
  noise plus linearisation error, changed pixels are outliers of it. Pixels outside the used slab
  get ``ρ = 0`` and are never flagged.
* The rim (``support``): the residual of a ray is nonzero wherever a changed sample lies inside its
  filter's (v, u) support, so the thresholded mask is the changed region dilated by that support, and
  an occlusion edge's thin streak is no wider than it. Eroding the mask by the support (a pixel stays only
  if its whole ``(2 r_v + 1) × (2 r_u + 1)`` window is flagged) undoes the dilation and removes the
  streaks (measured: docs/refinement.md, change masks). ``support = (0, 0)``: the threshold alone (the
  paper's rule, and the golden vectors').
* View consistency (``consistent_mask``): a moving object changes a pixel's ray in (nearly) every view, an
  occlusion edge or the rim of a changed region only in the views where it falls inside the filter support,
  and the linearisation error of a large camera motion is a part of a change that the motion mostly explains.
  The score is therefore a low quantile over the views, ``ρ_q(v, u) = quantile_q |R|`` (``q = 0.1``: changed
  in 90 % of the views), thresholded as above. *Seeds* are pixels far above that threshold (``med + 4 (thr −
  med)``, eroded by half the filter support) whose residual the camera motion leaves mostly unexplained,
  ``median |R| / median |L_τ| > 0.4``; the mask is the thresholded regions that hold a seed (hysteresis). The
  rim is undone by the known support: up to ``max(r_v, r_u)`` layers of a region's boundary are peeled off
  where the score is below a fifth of the seeds' median score (a rim pixel sees only the filter's tail of the
  change; the pixels of the change itself keep their level). Measured: docs/results/2026-12-19-masks.md.
* Depth agreement (``consistent_mask(..., L0=)``): a moving rigid object is one surface, at one disparity. A static
  occlusion edge next to it (its residual band joins the object's region) lies at the disparities of the static
  layers. Each seeded region's disparity is the median over its seeds of the photo-consistency disparity
  (:func:`view_disparity`) of ``L0`` and of the static view ``L0 + R`` (the scene at time 1 on L0's rays); up to
  :data:`DEPTH_LAYERS` boundary layers whose disparity agrees in neither (by :data:`DEPTH_TOL` px per view) are
  peeled off. Textureless pixels (no disparity) are kept. Measured: docs/results/2026-12-25-masks.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from ..lightfield import RayCoordinates
from .constraint import constraint_columns
from .gradients import Gradients

__all__ = ["residual", "power_db", "view_median", "view_quantile", "change_mask", "consistent_mask", "erode",
           "grow_from", "robust_threshold", "ChangeMask", "DEFAULT_MASK_K", "CONSISTENT_QUANTILE", "SEED_FACTOR",
           "MIN_UNEXPLAINED", "RIM_LEVEL", "view_disparity", "DEPTH_TOL", "DEPTH_LAYERS", "DISPARITY_RANGE",
           "DISPARITY_STEP"]

DEFAULT_MASK_K = 10.0
#: ``consistent_mask``: the quantile over the views of the score, how far above the threshold a seed lies (as a
#: multiple of ``thr − median``), the least unexplained fraction ``median |R| / median |L_τ|`` of a seed, and the
#: share of the seeds' median score below which a boundary pixel is rim.
CONSISTENT_QUANTILE = 0.1
SEED_FACTOR = 4.0
MIN_UNEXPLAINED = 0.4
RIM_LEVEL = 0.2
#: ``consistent_mask(..., L0=)``: the largest disparity difference (px per view) of a boundary pixel that still
#: agrees with its region's, and how many boundary layers may be peeled (the gradient filters' radius).
DEPTH_TOL = 0.3
DEPTH_LAYERS = 2
#: :func:`view_disparity`: the candidate disparities, ``-DISPARITY_RANGE … DISPARITY_RANGE`` px per view in steps of
#: ``DISPARITY_STEP`` (refined by a parabola through the best three). Steps of 0.05 and every used view scored the 18
#: built-in pairs' masks as 0.1 and the centre row and column of views did, to 0.002, at 10 times the samples
#: (docs/results/2026-12-25-masks.md).
DISPARITY_RANGE = 3.0
DISPARITY_STEP = 0.1
#: At most this many of a region's seeds (evenly spread) give its disparity.
SEED_SAMPLE = 256


def residual(g: Gradients, rays: RayCoordinates, twist: Sequence[float], form: str = "ray") -> np.ndarray:
    """``R = L_τ - Σ_k a_k ṽ_k`` for every ray, shape (T, S, V, U, C)."""
    twist = np.asarray(twist, dtype=np.float64)
    if twist.shape != (6,) or not np.all(np.isfinite(twist)):
        raise ValueError(f"twist: expected 6 finite values, got {twist!r}")
    cols, _ = constraint_columns(g, rays, form)
    R = np.array(g.L_tau, dtype=np.float64, copy=True)
    for c, x in zip(cols, twist):
        if x != 0.0:
            R -= x * c
    return R


def _power(x: np.ndarray, use: Optional[np.ndarray]) -> float:
    x = np.asarray(x, np.float64)
    vals = x[use] if use is not None else x
    m = float(np.mean(vals * vals)) if vals.size else float("nan")
    return 10.0 * np.log10(m) if m > 0 else float("-inf")


def power_db(L_tau: np.ndarray, R: np.ndarray, use: Optional[np.ndarray] = None) -> dict:
    """The paper's power table: ``{"L_tau": P(L_τ), "R": P(R), "ratio": P(L_τ) - P(R)}`` in dB."""
    p_l = _power(L_tau, use)
    p_r = _power(R, use)
    # No change at all (both powers -inf dB): R = L_τ, so the ratio is 0 dB, not -inf - -inf.
    ratio = 0.0 if p_l == p_r == float("-inf") else p_l - p_r
    return {"L_tau": p_l, "R": p_r, "ratio": ratio}


def view_median(x: np.ndarray, margin: Sequence[int] = (0, 0, 0, 0)) -> np.ndarray:
    """``median over the used views of sqrt(mean_c x²)`` per pixel; shape (V, U), 0 outside the slab.

    ``margin = (m_t, m_s, m_v, m_u)`` samples are dropped at each end of each axis.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 5:
        raise ValueError(f"x: expected a (T, S, V, U, C) array, got shape {x.shape}")
    T, S, V, U, _ = x.shape
    mt, ms, mv, mu = (int(m) for m in margin)
    mag = np.sqrt(np.mean(x[mt:T - mt, ms:S - ms] ** 2, axis=4))
    out = np.zeros((V, U))
    out[mv:V - mv, mu:U - mu] = np.median(mag, axis=(0, 1))[mv:V - mv, mu:U - mu]
    return out


def view_quantile(x: np.ndarray, q: float, margin: Sequence[int] = (0, 0, 0, 0)) -> np.ndarray:
    """``quantile_q over the used views of sqrt(mean_c x²)`` per pixel; shape (V, U), 0 outside the slab
    (``view_median`` is ``q = 0.5``)."""
    x = np.asarray(x, np.float64)
    if x.ndim != 5:
        raise ValueError(f"x: expected a (T, S, V, U, C) array, got shape {x.shape}")
    if not 0.0 <= float(q) <= 1.0:
        raise ValueError(f"q: expected a quantile in [0, 1], got {q}")
    T, S, V, U, _ = x.shape
    mt, ms, mv, mu = (int(m) for m in margin)
    mag = np.sqrt(np.mean(x[mt:T - mt, ms:S - ms, mv:V - mv, mu:U - mu] ** 2, axis=4))
    out = np.zeros((V, U))
    out[mv:V - mv, mu:U - mu] = np.quantile(mag.reshape(-1, *mag.shape[2:]), float(q), axis=0)
    return out


def robust_threshold(score: np.ndarray, margin: Sequence[int], k: float,
                     valid: Optional[np.ndarray] = None) -> Tuple[float, float]:
    """``(median, median + k · 1.4826 · MAD)`` of ``score`` over the pixels inside the (v, u) margin (and in
    ``valid``, (V, U) bool, when given; ``(0, 0)`` when no pixel is left)."""
    V, U = score.shape
    mv, mu = int(margin[2]), int(margin[3])
    inner = score[mv:V - mv, mu:U - mu]
    if valid is not None:
        inner = inner[np.asarray(valid, bool)[mv:V - mv, mu:U - mu]]
        if inner.size == 0:
            return 0.0, 0.0
    med = float(np.median(inner))
    mad = 1.4826 * float(np.median(np.abs(inner - med)))
    return med, med + k * mad


@dataclass
class ChangeMask:
    """``mask`` (V, U) bool, the view-aggregated residual ``score`` (V, U) and the ``threshold`` used."""

    mask: np.ndarray
    score: np.ndarray
    threshold: float


def erode(mask: np.ndarray, radius: Sequence[int]) -> np.ndarray:
    """``mask`` (V, U) eroded by a ``(2 r_v + 1) × (2 r_u + 1)`` window: ``out[v, u]`` is True when every
    pixel of the window centred there is (pixels beyond the image count as False)."""
    m = np.asarray(mask, bool)
    rv, ru = (int(r) for r in radius)
    if rv == 0 and ru == 0:
        return m.copy()
    V, U = m.shape
    c = np.zeros((V + 2 * rv + 1, U + 2 * ru + 1), np.int64)       # integral image of the zero-padded mask
    c[1 + rv:1 + rv + V, 1 + ru:1 + ru + U] = m
    c = c.cumsum(0).cumsum(1)
    h, w = 2 * rv + 1, 2 * ru + 1
    win = c[h:h + V, w:w + U] - c[:V, w:w + U] - c[h:h + V, :U] + c[:V, :U]
    return win == h * w


def change_mask(R: np.ndarray, margin: Sequence[int] = (0, 0, 0, 0), threshold: Optional[float] = None,
                k: float = DEFAULT_MASK_K, support: Sequence[int] = (0, 0)) -> ChangeMask:
    """Per-pixel change mask from the view-aggregated residual (module docstring).

    Parameters
    ----------
    R : ndarray (T, S, V, U, C)
        Residual (or, for the naive detector, ``L_τ``).
    margin : 4 ints
        Samples dropped at each end of (t, s, v, u): the rays without full filter support.
    threshold : float, optional
        Absolute threshold on the score; the robust default (median + k·MAD) when omitted.
    k : float
        Multiplier of the robust default.
    support : 2 ints
        ``(r_v, r_u)``: erode the thresholded mask by the filter support of these radii (module docstring);
        ``(0, 0)``: the threshold alone.
    """
    score = view_median(R, margin)
    threshold = _threshold(score, margin, threshold, k)[1]
    return ChangeMask(mask=erode(score > threshold, support), score=score, threshold=float(threshold))


def _threshold(score: np.ndarray, margin, threshold: Optional[float], k: float,
               valid: Optional[np.ndarray] = None) -> Tuple[float, float]:
    """``(median of the score, threshold)``: the given one, checked, or the robust default."""
    med, thr = robust_threshold(score, margin, k, valid)
    if threshold is None:
        return med, thr
    threshold = float(threshold)
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold: expected a non-negative finite value, got {threshold}")
    return med, threshold


def _dilate3(mask: np.ndarray) -> np.ndarray:
    """``mask`` (V, U) bool dilated by a 3 × 3 window."""
    V, U = mask.shape
    p = np.zeros((V + 2, U + 2), bool)
    p[1:-1, 1:-1] = mask
    out = np.zeros_like(mask)
    for dv in range(3):
        for du in range(3):
            out |= p[dv:dv + V, du:du + U]
    return out


def grow_from(seeds: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The connected components (8-neighbourhood) of ``region`` that hold a pixel of ``seeds`` (both (V, U) bool;
    seeds outside ``region`` are added to it)."""
    region = np.asarray(region, bool) | np.asarray(seeds, bool)
    out = np.asarray(seeds, bool).copy()
    while True:   # reconstruction by dilation: grow the seeds by a 3 × 3 step inside the region until it stops
        grown = _dilate3(out) & region
        if np.array_equal(grown, out):
            return out
        out = grown


def _bilinear_at(img: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``img`` (n, V, U, C) sampled bilinearly at the points ``(v, u)`` ((n, N) float arrays: N points of each of the
    n images), edges clamped: (n, N, C)."""
    V, U = img.shape[1:3]
    v = np.clip(v, 0, V - 1)
    u = np.clip(u, 0, U - 1)
    v0 = np.minimum(np.floor(v).astype(np.intp), max(V - 2, 0))
    u0 = np.minimum(np.floor(u).astype(np.intp), max(U - 2, 0))
    v1, u1 = np.minimum(v0 + 1, V - 1), np.minimum(u0 + 1, U - 1)
    fv, fu = (v - v0)[..., None], (u - u0)[..., None]
    q = np.arange(img.shape[0])[:, None]
    return ((1 - fv) * ((1 - fu) * img[q, v0, u0] + fu * img[q, v0, u1])
            + fv * ((1 - fu) * img[q, v1, u0] + fu * img[q, v1, u1]))


def view_disparity(L: np.ndarray, margin: Sequence[int] = (0, 0, 0, 0), at: Optional[np.ndarray] = None,
                   max_disparity: float = DISPARITY_RANGE,
                   step: float = DISPARITY_STEP) -> Tuple[np.ndarray, np.ndarray]:
    """Photo-consistency disparity of the reference view ``[T // 2, S // 2]``: ``(d, contrast)``, each (V, U).

    ``d`` (px per view) minimises the 3 × 3 windowed sum over the views of the reference's row and column (the
    cross ``t = t_c`` or ``s = s_c`` within ``margin``'s t, s) and channels of
    ``(L[t, s](v + d (t − t_c), u + d (s − s_c)) − L[t_c, s_c](v, u))²`` over the candidates ``-max_disparity …
    max_disparity`` in ``step`` (bilinear samples, edges clamped; refined by a parabola through the best three).
    ``contrast`` is the mean cost over the candidates less the least: near 0 where nothing textured fixes a
    disparity. ``at`` ((V, U) bool, optional): only those pixels are computed (the cost read on their 3 × 3
    neighbourhood); elsewhere ``d = 0`` and ``contrast = 0``.
    """
    L = np.asarray(L, np.float64)
    if L.ndim == 4:
        L = L[..., np.newaxis]
    if L.ndim != 5:
        raise ValueError(f"L: expected a (T, S, V, U[, C]) array, got shape {L.shape}")
    T, S, V, U, _ = L.shape
    want = np.ones((V, U), bool) if at is None else np.asarray(at, bool)
    if want.shape != (V, U):
        raise ValueError(f"at: expected a (V, U) = {(V, U)} bool array, got shape {want.shape}")
    mt, ms = int(margin[0]), int(margin[1])
    tc, sc = T // 2, S // 2
    near = _dilate3(want)                                   # the pixels whose cost the 3 × 3 windows read
    vq, uq = (x.astype(np.float64) for x in np.nonzero(near))
    index = -np.ones((V, U), np.intp)
    index[near] = np.arange(vq.size)
    ref = L[tc, sc][near]                                   # (N, C)
    cands = np.arange(-float(max_disparity), float(max_disparity) + 0.5 * step, float(step))
    views = [(t, s) for t in range(mt, T - mt) for s in range(ms, S - ms) if (t == tc) != (s == sc)]
    stack = np.stack([L[t, s] for t, s in views]) if views else np.zeros((0, V, U, L.shape[4]))
    dt = np.array([t - tc for t, _ in views], np.float64)[:, None]
    ds = np.array([s - sc for _, s in views], np.float64)[:, None]
    cost = np.zeros((cands.size, vq.size))
    for i, d in enumerate(cands):                           # every view of the cross in one gather
        if views:
            cost[i] = np.sum((_bilinear_at(stack, vq + d * dt, uq + d * ds) - ref) ** 2, axis=(0, 2))
    vw, uw = np.nonzero(want)
    win = np.zeros((cands.size, vw.size))
    for dv in (-1, 0, 1):                                   # the 3 × 3 window, edges repeated
        for du in (-1, 0, 1):
            win += cost[:, index[np.clip(vw + dv, 0, V - 1), np.clip(uw + du, 0, U - 1)]]
    out_d, out_c = np.zeros((V, U)), np.zeros((V, U))
    if cands.size < 3 or vw.size == 0:
        return out_d, out_c
    k = np.clip(np.argmin(win, axis=0), 1, cands.size - 2)
    c0, c1, c2 = (np.take_along_axis(win, (k + j)[np.newaxis], 0)[0] for j in (-1, 0, 1))
    den = c0 - 2 * c1 + c2
    off = np.where(den > 0, 0.5 * (c0 - c2) / np.where(den > 0, den, 1.0), 0.0)
    out_d[vw, uw] = cands[k] + np.clip(off, -1.0, 1.0) * step
    out_c[vw, uw] = win.mean(axis=0) - win.min(axis=0)
    return out_d, out_c


def _components(mask: np.ndarray) -> list:
    """The connected components (8-neighbourhood) of ``mask`` (V, U), each a (V, U) bool array."""
    left = np.asarray(mask, bool).copy()
    out = []
    while left.any():
        seed = np.zeros_like(left)
        seed[np.unravel_index(np.argmax(left), left.shape)] = True
        c = grow_from(seed, left)
        out.append(c)
        left &= ~c
    return out


def _depth_peel(mask: np.ndarray, seeds: np.ndarray, L0: np.ndarray, static1: np.ndarray, margin, tol: float,
                layers: int) -> np.ndarray:
    """``mask`` with up to ``layers`` boundary layers peeled where the disparity of neither ``L0`` nor ``static1``
    agrees (within ``tol``) with the median over the seeds of the mask's component (textureless pixels kept)."""
    # where a disparity is needed: the boundary layers that may be peeled, and a sample of each component's seeds
    band = mask & ~erode(mask, (int(layers), int(layers)))
    comps = [c for c in _components(mask) if (c & seeds).any()]
    sample = np.zeros_like(mask)
    for comp in comps:
        sv, su = np.nonzero(comp & seeds)
        pick = np.linspace(0, sv.size - 1, min(sv.size, SEED_SAMPLE)).round().astype(np.intp)
        sample[sv[pick], su[pick]] = True
    at = band | sample
    d0, e0 = view_disparity(L0, margin, at)
    d1, e1 = view_disparity(static1, margin, at)
    floor = 0.05 * float(np.median(np.concatenate([e0[at], e1[at]])))
    t0, t1 = e0 > floor, e1 > floor
    agree = np.zeros_like(mask)
    for comp in comps:
        sd = comp & sample
        dobj = float(np.median(np.concatenate([d0[sd], d1[sd]])))
        agree |= comp & ((t0 & (np.abs(d0 - dobj) < tol)) | (t1 & (np.abs(d1 - dobj) < tol)) | (~t0 & ~t1))
    out = mask.copy()
    for _ in range(int(layers)):
        rim = out & ~erode(out, (1, 1)) & ~agree
        if not rim.any():
            break
        out &= ~rim
    return grow_from(out & seeds, out)


def consistent_mask(R: np.ndarray, L_tau: np.ndarray, margin: Sequence[int] = (0, 0, 0, 0),
                    threshold: Optional[float] = None, k: float = DEFAULT_MASK_K, support: Sequence[int] = (0, 0),
                    q: float = CONSISTENT_QUANTILE, seed_factor: float = SEED_FACTOR,
                    min_unexplained: float = MIN_UNEXPLAINED, rim_level: float = RIM_LEVEL,
                    valid: Optional[np.ndarray] = None, L0=None, depth_tol: float = DEPTH_TOL,
                    depth_layers: int = DEPTH_LAYERS, grow_level: Optional[float] = None) -> ChangeMask:
    """The view-consistent change mask, grown from confident seeds, its rim peeled off (module docstring).

    ``score = view_quantile(R, q)``; ``region = score > thr``; ``seeds = erode(score > med + seed_factor · (thr −
    med), support // 2)`` where ``view_median(R) > min_unexplained · view_median(L_τ)``; up to ``max(support)``
    times, the boundary pixels of ``region`` (those its 3 × 3 erosion drops) with ``score < rim_level ·
    median(score[seeds])`` are removed; the mask is the components of ``region`` holding a seed
    (:func:`grow_from`). ``thr`` is ``threshold`` or the robust default of ``score`` (median + k·MAD), ``med`` the
    median of the score. ``support`` is the filters' (r_v, r_u), as for :func:`change_mask`. ``valid`` ((V, U)
    bool, optional): the pixels that can be scored (e.g. not vignetted); the others get score 0, stay out of
    the threshold's statistics and are never flagged.

    ``L0`` (the pair's first light field, R's shape, or a callable returning it — called only where the mask has a
    component, so that a device's frame is downloaded only then; optional): the mask's components are then checked
    for depth agreement (module docstring): up to ``depth_layers`` boundary layers whose photo-consistency disparity
    in neither ``L0`` nor the static view ``L0 + R`` is within ``depth_tol`` px per view of the component's seeds' are
    peeled.
    ``grow_level`` (optional): afterwards one boundary layer is added where the score is above ``med + grow_level ·
    (thr − med)`` (hysteresis of one sample, for a zero-order ``R`` whose change the view quantile erodes by the
    object's parallax).
    """
    R = np.asarray(R, np.float64)
    L_tau = np.asarray(L_tau, np.float64)
    if L_tau.shape != R.shape:
        raise ValueError(f"L_tau: expected the residual's shape {R.shape}, got {L_tau.shape}")
    score = view_quantile(R, q, margin)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != score.shape:
            raise ValueError(f"valid: expected a (V, U) = {score.shape} bool array, got shape {valid.shape}")
        score[~valid] = 0.0
    med, thr = _threshold(score, margin, threshold, k, valid)
    # the part of the change the camera motion leaves unexplained, per pixel (0 where nothing changed)
    unexplained = view_median(R, margin) > min_unexplained * view_median(L_tau, margin)
    region = score > thr if valid is None else (score > thr) & valid
    seeds = erode(score > med + seed_factor * (thr - med), tuple(int(r) // 2 for r in support)) & unexplained & region
    if seeds.any():
        weak = score < rim_level * float(np.median(score[seeds]))
        for _ in range(max(int(r) for r in support)):
            rim = region & ~erode(region, (1, 1)) & weak
            if not rim.any():
                break
            region &= ~rim
    mask = grow_from(seeds & region, region)
    if L0 is not None and mask.any():
        L0 = np.asarray(L0() if callable(L0) else L0, np.float64)
        if L0.size != R.size:
            raise ValueError(f"L0: expected the residual's shape {R.shape}, got {L0.shape}")
        L0 = L0.reshape(R.shape)
        mask = _depth_peel(mask, seeds & mask, L0, L0 + R, margin, float(depth_tol), int(depth_layers))
    if grow_level is not None and mask.any():
        low = score > med + float(grow_level) * (thr - med)
        mask = mask | (low & _dilate3(mask) & (valid if valid is not None else True))
    return ChangeMask(mask=mask, score=score, threshold=float(thr))
