"""Image-domain building blocks of the ToF / RGB-D stages (private).

Each is a data-parallel stage a kernel will implement: separable gradient filtering (the same
prefilter / derivative pairs as the light-field path, :mod:`lfkernels.reference.filters`), masked
2×2 pyramids, window sums by running sums, window minimum / maximum, and bilinear sampling with a
validity test.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ..reference.filters import FilterPair
from ..reference.gradients import filter_axis

__all__ = ["image_gradients", "box_sum", "window_all", "window_spread", "downsample_intensity",
           "downsample_depth", "bilinear"]


def image_gradients(img: np.ndarray, pair: FilterPair) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Prefiltered image and its pixel gradients ``(P_y P_x f, P_y D_x f, D_y P_x f)``.

    Correlation taps (:mod:`lfkernels.reference.filters`), odd (point-reflection) border
    extension; the derivative is per pixel. The prefiltered image — not the raw one — is what the
    temporal difference and the warp use, so that the spatial and temporal derivatives see the
    same spectrum (as ``L_τ = P(L1 - L0)`` in the light-field path).
    """
    px = filter_axis(img, pair.prefilter, 1)
    dx = filter_axis(img, pair.derivative, 1)
    return filter_axis(px, pair.prefilter, 0), filter_axis(dx, pair.prefilter, 0), filter_axis(px, pair.derivative, 0)


def box_sum(a: np.ndarray, radius: int) -> np.ndarray:
    """``Σ`` of ``a`` over the ``(2r+1)×(2r+1)`` window centred on each pixel (zero outside the image).

    Computed as running sums — the O(1)-per-pixel scheme of streaming hardware with line buffers,
    ``S[x] = S[x-1] + a[x+r] - a[x-r-1]`` along each axis — here via cumulative sums (a summed-area
    table) of the zero-padded array. Extra trailing axes are summed independently.
    """
    r = int(radius)
    if r < 0:
        raise ValueError(f"radius: expected >= 0, got {radius}")
    a = np.asarray(a, dtype=np.float64)
    if r == 0:
        return a.copy()
    pad = [(r + 1, r)] + [(r + 1, r)] + [(0, 0)] * (a.ndim - 2)
    c = np.pad(a, pad)
    c = np.cumsum(c, axis=0)
    c = c[2 * r + 1:] - c[:-2 * r - 1]
    c = np.cumsum(c, axis=1)
    return c[:, 2 * r + 1:] - c[:, :-2 * r - 1]


def window_all(mask: np.ndarray, radius: int) -> np.ndarray:
    """True where every pixel of the ``(2r+1)²`` window is True and the window lies inside the image."""
    n = (2 * int(radius) + 1) ** 2
    return box_sum(mask.astype(np.float64), radius) > n - 0.5


def window_spread(Z: np.ndarray, radius: int) -> np.ndarray:
    """``max - min`` of ``Z`` over the ``(2r+1)²`` window (edge-replicated border); NaN-free input."""
    r = int(radius)
    p = np.pad(Z, r, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(p, (2 * r + 1, 2 * r + 1))
    return win.max(axis=(-1, -2)) - win.min(axis=(-1, -2))


def downsample_intensity(I: np.ndarray) -> np.ndarray:
    """2×2 block mean (odd trailing row / column dropped)."""
    H, W = (I.shape[0] // 2) * 2, (I.shape[1] // 2) * 2
    b = I[:H, :W]
    return 0.25 * (b[0::2, 0::2] + b[1::2, 0::2] + b[0::2, 1::2] + b[1::2, 1::2])


def downsample_depth(Z: np.ndarray, valid: np.ndarray, max_jump: float) -> Tuple[np.ndarray, np.ndarray]:
    """2×2 mean of the valid depths of each block.

    A block is invalid when it has no valid depth, or when its valid depths spread by more than
    ``max_jump · mean`` — the average of a foreground and a background depth is a point on neither
    surface (a "flying pixel") and must not enter the coarse level.
    """
    H, W = (Z.shape[0] // 2) * 2, (Z.shape[1] // 2) * 2
    z = np.where(valid, Z, 0.0)[:H, :W]
    v = valid[:H, :W]
    blocks_z = np.stack([z[0::2, 0::2], z[1::2, 0::2], z[0::2, 1::2], z[1::2, 1::2]])
    blocks_v = np.stack([v[0::2, 0::2], v[1::2, 0::2], v[0::2, 1::2], v[1::2, 1::2]])
    n = blocks_v.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = blocks_z.sum(axis=0) / n
    hi = np.where(blocks_v, blocks_z, -np.inf).max(axis=0)
    lo = np.where(blocks_v, blocks_z, np.inf).min(axis=0)
    ok = (n > 0) & (hi - lo <= max_jump * np.where(n > 0, mean, 0.0))
    return np.where(ok, mean, np.nan), ok


def bilinear(stack: np.ndarray, valid: np.ndarray, x: np.ndarray, y: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Sample ``stack`` (H, W, C) at ``(x, y)`` (N,) bilinearly.

    A sample is usable (``ok``) only when its four neighbours are inside the image and all
    ``valid``: interpolating across an invalid depth or a masked depth edge would invent data.
    Returns ``(values (N, C), ok (N,))`` with zeros where not ok.
    """
    H, W = valid.shape
    fin = np.isfinite(x) & np.isfinite(y)
    xs = np.where(fin, x, -1.0)
    ys = np.where(fin, y, -1.0)
    x0 = np.floor(xs).astype(np.int64)
    y0 = np.floor(ys).astype(np.int64)
    inside = fin & (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
    x0c = np.where(inside, x0, 0)
    y0c = np.where(inside, y0, 0)
    ok = inside & valid[y0c, x0c] & valid[y0c, x0c + 1] & valid[y0c + 1, x0c] & valid[y0c + 1, x0c + 1]
    ax = (xs - x0c)[:, None]
    ay = (ys - y0c)[:, None]
    flat = stack.reshape(H * W, -1)
    i00 = y0c * W + x0c
    out = ((1 - ay) * ((1 - ax) * flat[i00] + ax * flat[i00 + 1])
           + ay * ((1 - ax) * flat[i00 + W] + ax * flat[i00 + W + 1]))
    out[~ok] = 0.0
    return out, ok
