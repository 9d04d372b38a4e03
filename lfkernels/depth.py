"""Disparity (and depth) from 4D light-field gradients — Dansereau & Bruton (2004).

The constraint
--------------
A Lambertian scene point seen by a rectified camera grid traces a *line* in every epipolar plane of
the light field: moving one view step along ``s`` (index ``i``, array axis 1) moves its image by a
constant number of pixels along ``u`` (index ``k``, axis 3), and likewise ``t`` (``j``, axis 0) with
``v`` (``l``, axis 2). With the **disparity** ``d`` in pixels per view step, defined so that

    L(j, i + 1, l, k − d) = L(j, i, l, k)      and      L(j + 1, i, l − ρ d, k) = L(j, i, l, k)

(a point at pixel ``k`` of view ``i`` appears at ``k − d`` in view ``i + 1``), the light field is
constant along the directions ``(Δi, Δk) = (1, −d)`` and ``(Δj, Δl) = (1, −ρ d)``; differentiating,
every ray obeys the two linear constraints

    L_i − d L_k = 0,        L_j − ρ d L_l = 0,

where ``L_i = ∂L/∂i`` etc. are **index** gradients and ``ρ`` is the ratio of the t/v disparity to
the s/u disparity (1 for square view spacing and square pixels; from the intrinsics,
``ρ = (H₁₁ H₂₂) / (H₃₃ H₀₀)``). Least squares over a window ``W`` (the inner views × a square of
pixels round each centre-view pixel, every colour channel) gives the closed form

    d = B / C,   B = Σ_W (L_i L_k + ρ L_j L_l),   C = Σ_W (L_k² + ρ² L_l²),

in which every ray counts in proportion to its gradient energy ``L_k² + ρ² L_l²`` (strongly textured
rays dominate, flat ones cannot bias the estimate). ``C`` is returned as ``energy``. With
``A = Σ_W (L_i² + L_j²)`` the squared residual of the fit is ``E = A − B²/C`` and the
``confidence`` is the coherence of the window's epipolar structure tensor ``[[C, B], [B, A]]``,

    confidence = ((λ₁ − λ₂)/(λ₁ + λ₂))² = 1 − 4 C E / (A + C)²   ∈ [0, 1],

1 where the window holds a single oriented line pattern (the model fits exactly), 0 for isotropic
noise or no texture. (Unlike ``B²/(A C)`` it stays defined at zero disparity, where ``A → 0``.)

Sign convention and depth
-------------------------
For the centred rectified camera of :meth:`Intrinsics.rectified` a point at depth ``Z`` has
``d = D H₀₀ / (H₂₂ Z) = b f / Z`` (baseline × focal length in pixels / depth): positive, and larger
for nearer points (checked on :func:`lfkernels.synth.make_scene` planes). The HCI 4D light-field
benchmark uses the same sign, so its ``gt_disp_lowres.pfm`` is directly comparable. See
:func:`disparity_to_depth` / :func:`depth_to_disparity`.

Large disparities: the shear
----------------------------
The derivative filters see only a few views, so the linearisation holds for ``|d|`` up to about one
pixel per view step; beyond it the view derivative aliases. The light field is therefore first
**sheared** (refocused) by a disparity hypothesis ``d₀``: ``L'(j, i, l, k) = L(j, i, l − ρ d₀ (j − j_c),
k − d₀ (i − i_c))`` (per view), whose disparity is ``d − d₀``. ``offsets`` sweeps several
hypotheses and keeps, per pixel, the one of highest ``confidence − |d − d₀|`` among those whose
residual disparity is within reach (``|d − d₀| ≤ max(1, step)``); ``refine`` iterations then shear every
view by the current per-pixel estimate (a backward warp with the centre view's map) and add the
residual. With ``offsets=(0,)`` and ``refine=0`` it is the plain one-shot estimate.

Stages: shear (host, OpenCV remap) → 4D gradients on ``backend`` (the pipeline's gradient stage,
:func:`lfkernels.pipeline.prepare_frames` with ``L0 = L1``) → products summed over views and
channels → box (or Gaussian) window sums over pixels on the host → per-pixel ``B/C``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .lightfield import Intrinsics, as_lightfield

__all__ = ["DisparityEstimate", "GradientStage", "disparity_from_gradients", "get_depth_stage", "disparity_to_depth",
           "depth_to_disparity", "box_sum", "shear", "WINDOW_KINDS"]

WINDOW_KINDS = ("box", "gaussian")

# Index-space gradients: with H = identity the pipeline's "ray" gradients L_s, L_t, L_u, L_v are the
# index gradients L_i, L_j, L_k, L_l themselves (the chain rule is the identity).
_INDEX = Intrinsics(np.eye(5))


@dataclass
class DisparityEstimate:
    """Result of :func:`disparity_from_gradients` (all maps of the centre view, shape (V, U)).

    Attributes
    ----------
    disparity : ndarray (V, U)
        ``d`` in pixels per view step along ``s`` (module docstring for the sign); the t/v
        disparity is ``rho · d``.
    confidence : ndarray (V, U)
        Structure-tensor coherence ``1 − 4 C E / (A + C)²`` in [0, 1].
    energy : ndarray (V, U)
        ``C = Σ_W (L_k² + ρ² L_l²)``, the denominator (gradient energy of the window, after the shear).
    residual : ndarray (V, U)
        ``E / n_W``: mean squared constraint residual per ray of the window.
    offset : ndarray (V, U)
        The shear hypothesis ``d₀`` each pixel's estimate was measured from (0 without shear).
    window : int
    filters : str
        Name of the gradient filter bank.
    views : (slice, slice)
        The (t, s) views whose gradients entered the sums.
    rho : float
    """

    disparity: np.ndarray
    confidence: np.ndarray
    energy: np.ndarray
    residual: np.ndarray
    offset: np.ndarray
    window: int
    filters: str
    views: Tuple[slice, slice]
    rho: float
    backend: str = field(default="numpy")


# ------------------------------------------------------------------------------------------ helpers


def box_sum(x: np.ndarray, window: int) -> np.ndarray:
    """Sum of ``x`` (V, U) over the ``window × window`` square centred on every pixel (reference).

    Running sums (two cumulative sums, O(1) per pixel whatever the window, as a streaming line-buffer
    implementation would do it). Outside the image counts as zero: near the border fewer rays enter
    the sums, which the ratio ``B/C`` tolerates.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2:
        raise ValueError(f"x: expected a 2D (V, U) map, got shape {x.shape}")
    w = _check_window(window)
    r = w // 2
    out = x
    for ax in (0, 1):
        n = out.shape[ax]
        pad = [(0, 0), (0, 0)]
        pad[ax] = (r + 1, r)
        c = np.cumsum(np.pad(out, pad), axis=ax)
        hi = [slice(None)] * 2
        lo = [slice(None)] * 2
        hi[ax] = slice(w, w + n)
        lo[ax] = slice(0, n)
        out = c[tuple(hi)] - c[tuple(lo)]
    return out


def _gaussian_sum(x: np.ndarray, window: int) -> np.ndarray:
    """Gaussian-weighted window sum: σ = window/4, support ``window`` (zero outside the image)."""
    import cv2

    w = _check_window(window)
    sigma = w / 4.0
    m = np.arange(w) - w // 2
    g = np.exp(-0.5 * (m / sigma) ** 2)
    g *= w / g.sum()  # same total weight per axis as the box of the same size
    return cv2.sepFilter2D(np.asarray(x, np.float64), cv2.CV_64F, g, g, borderType=cv2.BORDER_CONSTANT)


def _check_window(window) -> int:
    if isinstance(window, (bool, np.bool_)) or not isinstance(window, (int, np.integer)) or window < 1 \
            or window % 2 != 1:
        raise ValueError(f"window: expected an odd positive integer (pixels), got {window!r}")
    return int(window)


def _rho(intrinsics: Optional[Intrinsics]) -> float:
    if intrinsics is None:
        return 1.0
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics or None, got {type(intrinsics).__name__}")
    H = intrinsics.H
    if not _block_rectified(H):
        raise ValueError("intrinsics: disparity needs a rectified camera (each of s, t, u, v depending on "
                         "its own index plus at most s→u / t→v offsets); this H couples other axes")
    return float(H[1, 1] * H[2, 2] / (H[3, 3] * H[0, 0]))


def _block_rectified(H: np.ndarray) -> bool:
    # Allowed: diagonal, plus u depending on i (H[2,0]) and v on j (H[3,1]) — a converged / refocused
    # grid only offsets the disparity by a constant. Anything else mixes the epipolar planes.
    allowed = np.eye(4, dtype=bool)
    allowed[2, 0] = allowed[3, 1] = True
    return bool(np.all((H[:4, :4] == 0) | allowed))


def shear(L: np.ndarray, offset: Union[float, np.ndarray], rho: float = 1.0,
          interpolation: str = "cubic") -> np.ndarray:
    """Refocus a light field: ``L'(j, i, l, k) = L(j, i, l − ρ d₀ (j − j_c), k − d₀ (i − i_c))``.

    ``offset`` is a scalar disparity ``d₀`` (pixels per view step) or a (V, U) map of the centre view
    (then every view is warped backwards with the centre's map — exact where the disparity is
    locally constant). The result has disparity ``d − d₀``. Edges replicated. Interpolation blurs
    each view by its own sub-pixel shift — a spurious change along the views that biases ``d`` — so
    integer hypotheses (exact integer shifts) and bicubic interpolation (``"cubic"``, default;
    ``"linear"`` = bilinear) keep it small.

    Parameters
    ----------
    L : ndarray (T, S, V, U, C)
    """
    import cv2

    _INTERP = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}
    if interpolation not in _INTERP:
        raise ValueError(f"interpolation: expected one of {tuple(_INTERP)}, got {interpolation!r}")
    L = np.asarray(L)
    T, S, V, U, C = L.shape
    off = np.asarray(offset, np.float64)
    if off.ndim == 0:
        if off == 0:
            return L
    elif off.shape != (V, U):
        raise ValueError(f"offset: expected a scalar or a (V, U) = {(V, U)} map, got shape {off.shape}")
    jc, ic = (T - 1) / 2, (S - 1) / 2
    ku = np.arange(U, dtype=np.float64)[None, :]
    lv = np.arange(V, dtype=np.float64)[:, None]
    work = L.astype(np.float32) if L.dtype != np.float32 else L
    out = np.empty(L.shape, dtype=np.float32)
    for j in range(T):
        for i in range(S):
            mx = np.broadcast_to(ku - off * (i - ic), (V, U)).astype(np.float32)
            my = np.broadcast_to(lv - rho * off * (j - jc), (V, U)).astype(np.float32)
            for c in range(C):
                out[j, i, :, :, c] = cv2.remap(np.ascontiguousarray(work[j, i, :, :, c]), mx, my,
                                               _INTERP[interpolation], borderMode=cv2.BORDER_REPLICATE)
    return out


def disparity_to_depth(disparity, intrinsics: Intrinsics):
    """Depth ``Z`` (the unit of the intrinsics) of a disparity map (pixels per view step, along s).

    For ``u = H₂₂ k + H₂₀ i + …`` and ``s = H₀₀ i + …`` a point at depth ``Z`` moves by
    ``Δu = −(D/Z) Δs − H₂₀ Δi`` per view step ``Δi``, i.e. ``d = −Δk/Δi = (D H₀₀/Z + H₂₀)/H₂₂``, so

        Z = D H₀₀ / (H₂₂ d − H₂₀)        (= b f / d for :meth:`Intrinsics.rectified`).

    Disparities at or beyond the plane at infinity (``H₂₂ d − H₂₀ ≤ 0``) give ``inf``.
    """
    _rho(intrinsics)  # validates the structure of H
    H, D = intrinsics.H, intrinsics.D
    den = H[2, 2] * np.asarray(disparity, np.float64) - H[2, 0]
    with np.errstate(divide="ignore"):
        return np.where(den > 0, D * H[0, 0] / np.where(den > 0, den, 1.0), np.inf)


def depth_to_disparity(depth, intrinsics: Intrinsics):
    """Inverse of :func:`disparity_to_depth`: ``d = (D H₀₀ / Z + H₂₀) / H₂₂`` (``Z = inf`` allowed)."""
    _rho(intrinsics)
    H, D = intrinsics.H, intrinsics.D
    Z = np.asarray(depth, np.float64)
    if np.any(~(Z > 0)):
        raise ValueError("depth: expected positive depths (inf allowed)")
    return (D * H[0, 0] / Z + H[2, 0]) / H[2, 2]


# ------------------------------------------------------------------------------------------ estimate


class GradientStage:
    """The depth family's stage on a light-field backend: the index gradients of one light field.

    ``stage(L, filters, sigma, border)`` returns ``(L_i, L_j, L_k, L_l)``, each (T, S, V, U, C) float: the
    pipeline's gradient stage on the pair ``L0 = L1`` with ``H`` the identity, where the ray gradients
    are the index gradients. A backend registers another one with ``register_backend(..., depth=...)``.
    """

    def __init__(self, backend) -> None:
        self.backend = backend
        self.name = backend.name

    def __call__(self, L, filters, sigma, border) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        from .pipeline import prepare_frames

        frames = prepare_frames(L, L, _INDEX, backend=self.backend, filters=filters, sigma=sigma, border=border)
        g = frames.backend.gradients(frames, ("L_s", "L_t", "L_u", "L_v"))
        return tuple(np.asarray(g[n]).reshape(frames.shape) for n in ("L_s", "L_t", "L_u", "L_v"))


def get_depth_stage(backend):
    """The depth family's stage of ``backend`` (a name, ``"auto"`` or a Backend): the factory registered
    with ``register_backend(..., depth=...)``, else the light-field backend's :class:`GradientStage`."""
    from .backends import DEPTH_FACTORIES, get_backend

    be = get_backend(backend)
    factory = DEPTH_FACTORIES.get(be.name.partition(":")[0])
    return factory(be) if factory is not None else GradientStage(be)


def _sums(L, *, stage, filters, sigma, border, window, window_kind, views, rho):
    """``A, B, C`` window sums and ray counts for one (already sheared) light field."""
    T, S = L.shape[:2]
    vt, vs = views
    # Index gradients of the used views: L_i (along s), L_j (along t), L_k (along u), L_l (along v).
    Li, Lj, Lk, Ll = (x[vt, vs] for x in stage(L, filters, sigma, border))
    # A single view row (T = 1) or column (S = 1) has no parallax along that axis: its derivative is
    # zero, and keeping its constraint (0 − ρ d L_l = 0) would pull d towards 0. Drop the pair.
    w_su, w_tv = float(S > 1), float(T > 1)
    # Sum over views and colour channels first (per pixel), then over the pixel window.
    a = w_su * np.einsum("tsvuc,tsvuc->vu", Li, Li) + w_tv * np.einsum("tsvuc,tsvuc->vu", Lj, Lj)
    b = w_su * np.einsum("tsvuc,tsvuc->vu", Li, Lk) + w_tv * rho * np.einsum("tsvuc,tsvuc->vu", Lj, Ll)
    c = w_su * np.einsum("tsvuc,tsvuc->vu", Lk, Lk) + w_tv * rho * rho * np.einsum("tsvuc,tsvuc->vu", Ll, Ll)
    n_rays = Li.shape[0] * Li.shape[1] * Li.shape[4] * (w_su + w_tv)
    wsum = box_sum if window_kind == "box" else _gaussian_sum
    A, B, C = (wsum(x, window) for x in (a, b, c))
    N = wsum(np.full(a.shape, float(n_rays)), window)
    return A, B, C, N


def _solve(A, B, C, N, eps):
    # Floor the denominator: textureless windows shrink towards zero residual disparity instead of 0/0.
    floor = eps * max(float(np.mean(C)), np.finfo(float).tiny)
    Cf = np.maximum(C, floor)
    d = B / Cf
    E = np.maximum(A - B * d, 0.0)                     # A − B²/C, the least-squares residual energy
    tot = A + Cf
    conf = np.clip(1.0 - 4.0 * Cf * E / (tot * tot), 0.0, 1.0)
    conf = np.where(C > floor, conf, 0.0)
    return d, conf, E / N


def _views(shape, margin, views) -> Tuple[slice, slice]:
    T, S = shape[:2]
    if views is None:
        # Views with full filter support only: the border views' derivative reads the extension.
        mt, ms = margin[:2]
        return slice(mt, T - mt), slice(ms, S - ms)
    if isinstance(views, (bool, np.bool_)) or not isinstance(views, (int, np.integer)) or views < 0:
        raise ValueError(f"views: expected None or a non-negative view radius, got {views!r}")
    jc, ic = T // 2, S // 2
    return slice(max(jc - views, 0), min(jc + views + 1, T)), slice(max(ic - views, 0), min(ic + views + 1, S))


def disparity_from_gradients(L, *, intrinsics: Optional[Intrinsics] = None, backend="auto", window: int = 9,
                             window_kind: str = "box", filters="farid5", sigma=None, border: str = "odd",
                             views: Optional[int] = None, offsets: Optional[Sequence[float]] = None,
                             refine: int = 0, eps: float = 1e-6) -> DisparityEstimate:
    """Per-pixel disparity of the centre view from the 4D gradients of one light field.

    Least-squares slope of the epipolar lines over a window (module docstring):
    ``d = Σ(L_i L_k + ρ L_j L_l) / Σ(L_k² + ρ² L_l²)``.

    Parameters
    ----------
    L : array_like, shape (T, S, V, U) or (T, S, V, U, C)
        The light field ``L[t, s, v, u(, c)]`` (host array). Both view axes need ≥ 3 views (a
        single view row or column is allowed: that pair of constraints then drops out).
    intrinsics : Intrinsics, optional
        Only for ``ρ = (H₁₁ H₂₂)/(H₃₃ H₀₀)`` (t/v vs s/u disparity ratio); None means square
        sampling, ``ρ = 1``. The disparity itself stays in index units (pixels per view step along
        s); :func:`disparity_to_depth` converts. With s→u / t→v offsets (``H₂₀``, ``H₃₁``, a
        converged grid) the pairs agree only if ``H₃₁ / H₃₃ = ρ H₂₀ / H₂₂``.
    backend : str or Backend
        Runs the depth family's gradient stage (``"numpy"``, ``"opencl"``, ``"warp-cpu"``, …, ``"auto"``;
        :func:`get_depth_stage`). The window sums run on the host.
    window : odd int
        Side of the square pixel window of the sums.
    window_kind : {"box", "gaussian"}
        Box (running sums) or Gaussian weights (σ = window/4).
    filters, sigma, border
        The gradient filter bank and border extension, as in :func:`lfkernels.estimate_motion`.
    views : int, optional
        Use the views within this radius of the centre; default: every view with full filter
        support along t and s (5×5 of 9×9 for the 5-tap filters).
    offsets : sequence of float, optional
        Shear hypotheses ``d₀`` (pixels per view step) to sweep; default ``(0,)`` (no shear).
    refine : int
        Per-pixel shear-and-re-estimate iterations after the sweep.
    eps : float
        Denominator floor relative to the mean gradient energy.

    Returns
    -------
    DisparityEstimate
    """
    from .pipeline import _bank, _margin

    L = as_lightfield(L, "L")
    rho = _rho(intrinsics)
    _check_window(window)
    if window_kind not in WINDOW_KINDS:
        raise ValueError(f"window_kind: expected one of {WINDOW_KINDS}, got {window_kind!r}")
    if isinstance(refine, (bool, np.bool_)) or not isinstance(refine, (int, np.integer)) or refine < 0:
        raise ValueError(f"refine: expected a non-negative integer, got {refine!r}")
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps: expected a small positive number, got {eps!r}")
    offs = np.array([0.0] if offsets is None else offsets, dtype=np.float64).ravel()
    if offs.size == 0 or not np.all(np.isfinite(offs)):
        raise ValueError(f"offsets: expected one or more finite disparities, got {offsets!r}")
    T, S, V, U, C = L.shape
    if T == 1 and S == 1:
        raise ValueError(f"L: a single view (shape {L.shape[:4]}) has no parallax to measure disparity from")
    bank = _bank(filters, sigma)
    vsel = _views(L.shape, _margin(None, bank, L.shape), views)
    stage = get_depth_stage(backend)
    kw = dict(stage=stage, filters=filters, sigma=sigma, border=border, window=window,
              window_kind=window_kind, views=vsel, rho=rho)

    # Reach of one linearised estimate: the residual disparity of a hypothesis counts only if within it.
    step = float(np.min(np.diff(np.sort(offs)))) if offs.size > 1 else np.inf
    reach = max(1.0, step)
    best = None
    for d0 in offs:
        A, B, Cs, N = _sums(shear(L, d0, rho), **kw)
        dd, conf, res = _solve(A, B, Cs, N, eps)
        # Rank: confidence minus the residual disparity |d − d₀| (the linearisation is best near its
        # hypothesis: the smaller the shear remainder the less aliasing); an estimate outside its
        # hypothesis' reach is aliased — demote it below every in-reach one.
        score = np.where(np.abs(dd) <= reach, conf - np.abs(dd), conf - np.abs(dd) - 4.0 * reach)
        cand = (d0 + dd, conf, Cs, res, np.full((V, U), d0), score)
        if best is None:
            best = list(cand)
        else:
            take = score > best[5]
            for k in range(6):
                best[k] = np.where(take, cand[k], best[k])
    d, conf, energy, res, offset, _ = best
    for _ in range(refine):
        A, B, Cs, N = _sums(shear(L, d, rho), **kw)
        dd, conf, res = _solve(A, B, Cs, N, eps)
        # Clamp the update to the linear range: a larger step is an aliased, unreliable one.
        offset = d
        d = d + np.clip(dd, -reach, reach)
        energy = Cs
    return DisparityEstimate(disparity=d, confidence=conf, energy=energy, residual=res, offset=offset,
                             window=int(window), filters=bank.name, views=vsel, rho=rho,
                             backend=stage.name)
