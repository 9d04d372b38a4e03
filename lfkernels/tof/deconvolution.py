"""Scattering compensation by Richardson–Lucy deconvolution (docs/design.md §4c).

Light scattered inside a ToF camera's lens and sensor spreads every pixel's signal over the image:
the measurement is ``g = h ⊛ f`` with a point-spread function ``h`` (a sharp core and a wide, faint
tail). Because a ToF pixel integrates *phasors*, what is blurred is the complex signal
``f = A·e^{iφ}`` (amplitude ``A``, phase ``φ``), not the range: a bright near object's scattered
light drags the phase of dim far pixels toward its own. Phase and range are tied by the modulation
frequency: ``ρ = c·φ / (4π f_mod)`` (:func:`phase_to_range`, unambiguous up to ``c / (2 f_mod)``).

Richardson–Lucy (non-negative data ``g``, non-negative PSF ``h``, ``Σh = 1``)::

    f₀ = g,     f_{k+1} = f_k · Hᵀ( g / H f_k ) / Hᵀ 1

with ``H f = h ⊛ f`` and ``Hᵀ`` its adjoint (correlation with ``h``, i.e. convolution with the
flipped ``h``). For a spatially invariant PSF away from the borders ``Hᵀ 1 = 1`` and this is the
classic ``f ← f · ((g / (f ⊛ h)) ⊛ hᵀ)``; the normalisation keeps it exact at the borders and for a
spatially varying PSF.

Complex signals: four non-negative "buckets"
--------------------------------------------
RL needs non-negative data; ``Re f`` and ``Im f`` are not. A ToF pixel measures four correlation
samples (phase steps 0, π/2, π, 3π/2)::

    c_k = B + Re(f · e^{-i k π/2}),   k = 0..3      (B ≥ |f|: offset of ambient light + signal)

which are non-negative intensities, and the scattering mixes them linearly with the same real PSF:
``h ⊛ c_k = h ⊛ B + Re((h ⊛ f) e^{-ikπ/2})``. So the complex measurement ``g`` is split into
``c_k = B + Re(g e^{-ikπ/2})`` with ``B = offset`` (default ``max |g|``, the smallest offset that keeps
every bucket non-negative), each bucket is deconvolved by RL, and the signal is reassembled as
``f = ((c₀ - c₂) + i (c₁ - c₃)) / 2`` — the four-bucket demodulation, in which the offset cancels.
This is the formulation a sensor with raw access would use on its raw frames; on ``(A, φ)`` data
it is exact for the forward model and keeps RL's non-negativity and flux conservation.

Spatially varying PSF (``RadialPSF``)
-------------------------------------
A lens' scattering grows away from the optical axis. ``RadialPSF`` holds PSFs ``h_j`` sampled at
radii ``r_j`` from the principal point; the operator interpolates linearly between the blurred
images (piecewise-linear PSF interpolation, Nagy & O'Leary 1998)::

    H f (x) = Σ_j α_j(|x - c|) (h_j ⊛ f)(x),      Hᵀ y = Σ_j h_j ⋆ (α_j y)

with hat-function weights ``α_j`` in the radius (``Σ_j α_j = 1``).

Convolutions are circular FFTs on an edge-replicated padded copy (pad = PSF radius), cropped back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .. import _options as opt

__all__ = ["SPEED_OF_LIGHT", "RadialPSF", "richardson_lucy", "phase_to_range", "range_to_phase", "complex_signal",
           "amplitude_range", "gaussian_psf", "scattering_psf", "blur"]

SPEED_OF_LIGHT = 299_792_458.0


def phase_to_range(phi, f_mod: float) -> np.ndarray:
    """Radial range ``ρ = c·φ / (4π f_mod)`` (metres) of phase ``φ`` (rad, wrapped to [0, 2π))."""
    _check_fmod(f_mod)
    return SPEED_OF_LIGHT * np.mod(np.asarray(phi, dtype=np.float64), 2 * np.pi) / (4 * np.pi * f_mod)


def range_to_phase(rho, f_mod: float) -> np.ndarray:
    """Phase ``φ = 4π f_mod ρ / c`` (rad, not wrapped) of radial range ``ρ`` (metres)."""
    _check_fmod(f_mod)
    return 4 * np.pi * f_mod * np.asarray(rho, dtype=np.float64) / SPEED_OF_LIGHT


def complex_signal(amplitude, rho, f_mod: float) -> np.ndarray:
    """``A·e^{iφ}`` with ``φ = 4π f_mod ρ / c``."""
    A = np.asarray(amplitude, dtype=np.float64)
    if np.any(A < 0):
        raise ValueError("amplitude: expected non-negative values")
    return A * np.exp(1j * range_to_phase(rho, f_mod))


def amplitude_range(f: np.ndarray, f_mod: float) -> Tuple[np.ndarray, np.ndarray]:
    """``(|f|, ρ(arg f))`` of a complex ToF signal."""
    f = np.asarray(f)
    return np.abs(f), phase_to_range(np.angle(f), f_mod)


def _check_fmod(f_mod: float) -> None:
    if not (np.isfinite(f_mod) and f_mod > 0):
        raise ValueError(f"f_mod: expected a positive modulation frequency in Hz, got {f_mod!r}")


def gaussian_psf(sigma: float, radius: Optional[int] = None) -> np.ndarray:
    """Normalised isotropic Gaussian PSF, ``(2r+1)²`` with ``r = ceil(3σ)`` by default."""
    if not sigma > 0:
        raise ValueError(f"sigma: expected a positive width in pixels, got {sigma!r}")
    r = int(np.ceil(3 * sigma)) if radius is None else int(radius)
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    h = np.exp(-(x * x + y * y) / (2.0 * sigma * sigma))
    return h / h.sum()


def scattering_psf(core_sigma: float = 0.7, tail_sigma: float = 12.0, tail_weight: float = 0.25,
                   radius: Optional[int] = None) -> np.ndarray:
    """A ToF-like scattering PSF: ``(1 - w)·Gauss(σ_core) + w·Gauss(σ_tail)``, normalised."""
    if not 0 <= tail_weight < 1:
        raise ValueError(f"tail_weight: expected a fraction in [0, 1), got {tail_weight!r}")
    r = int(np.ceil(3 * tail_sigma)) if radius is None else int(radius)
    return (1 - tail_weight) * gaussian_psf(core_sigma, r) + tail_weight * gaussian_psf(tail_sigma, r)


def _check_psf(psf, name: str = "psf") -> np.ndarray:
    h = np.asarray(psf, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] % 2 != 1 or h.shape[1] % 2 != 1:
        raise ValueError(f"{name}: expected a 2D kernel of odd size, got shape {h.shape}")
    if not np.all(np.isfinite(h)) or np.any(h < 0) or not h.sum() > 0:
        raise ValueError(f"{name}: expected finite, non-negative taps with a positive sum")
    return h / h.sum()


@dataclass
class RadialPSF:
    """A PSF that varies with the distance from the principal point (module docstring).

    Parameters
    ----------
    psfs : sequence of 2D arrays
        Odd-sized non-negative kernels (normalised here), one per radius; zero-padded to a common size.
    radii : sequence of float
        Increasing radii (pixels) at which each kernel applies; constant beyond the ends.
    centre : (c_x, c_y)
        Principal point (0-based pixels), e.g. ``(K[0, 2], K[1, 2])``.
    """

    psfs: Sequence[np.ndarray]
    radii: Sequence[float]
    centre: Tuple[float, float]

    def __post_init__(self):
        hs = [_check_psf(h, f"psfs[{j}]") for j, h in enumerate(self.psfs)]
        r = np.asarray(self.radii, dtype=np.float64)
        if len(hs) < 1 or r.shape != (len(hs),) or np.any(np.diff(r) <= 0):
            raise ValueError(f"radii: expected {len(hs)} strictly increasing radii, got {self.radii!r}")
        size = max(max(h.shape) for h in hs)
        self._h = [np.pad(h, (((size - h.shape[0]) // 2,) * 2, ((size - h.shape[1]) // 2,) * 2)) for h in hs]
        self._r = r

    @property
    def kernels(self):
        return self._h

    def weights(self, shape) -> np.ndarray:
        """Hat-function weights ``α_j(|x - c|)``, shape ``(J, H, W)``, summing to 1."""
        y, x = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
        rad = np.hypot(x - self.centre[0], y - self.centre[1])
        J = len(self._h)
        if J == 1:
            return np.ones((1,) + tuple(shape))
        rr = np.clip(rad, self._r[0], self._r[-1])
        a = np.empty((J,) + tuple(shape))
        for j in range(J):
            lo = self._r[j - 1] if j > 0 else None
            hi = self._r[j + 1] if j < J - 1 else None
            w = np.zeros(shape)
            if lo is not None:
                sel = (rr >= lo) & (rr <= self._r[j])
                w[sel] = (rr[sel] - lo) / (self._r[j] - lo)
            if hi is not None:
                sel = (rr >= self._r[j]) & (rr <= hi)
                w[sel] = (hi - rr[sel]) / (hi - self._r[j])
            a[j] = w
        return a / a.sum(axis=0)


class _Operator:
    """``H`` and ``Hᵀ`` of a (possibly radially varying) PSF on images of one shape, by FFT."""

    def __init__(self, psf, shape):
        if isinstance(psf, RadialPSF):
            kernels, self.alpha = psf.kernels, psf.weights(shape)
        else:
            kernels, self.alpha = [_check_psf(psf)], None
        kh, kw = kernels[0].shape
        self.ry, self.rx = kh // 2, kw // 2
        self.shape = tuple(shape)
        H, W = shape[0] + 2 * self.ry, shape[1] + 2 * self.rx
        self.fshape = (H, W)
        self.K = []
        for h in kernels:
            big = np.zeros((H, W))
            big[:kh, :kw] = h
            # Centre the kernel at the origin: circular convolution then equals linear convolution
            # on the padded image, away from the pad.
            big = np.roll(big, (-self.ry, -self.rx), axis=(0, 1))
            self.K.append(np.fft.rfft2(big))

    def _pad(self, f):
        return np.pad(f, ((self.ry, self.ry), (self.rx, self.rx)), mode="edge")

    def _crop(self, f):
        return f[self.ry:self.ry + self.shape[0], self.rx:self.rx + self.shape[1]]

    def _conv(self, f, Kf, adjoint=False):
        F = np.fft.rfft2(f)
        return np.fft.irfft2(F * (np.conj(Kf) if adjoint else Kf), s=self.fshape)

    def forward(self, f):
        fp = self._pad(f)
        if self.alpha is None:
            return self._crop(self._conv(fp, self.K[0]))
        return sum(a * self._crop(self._conv(fp, k)) for a, k in zip(self.alpha, self.K))

    def adjoint(self, y):
        # Adjoint of crop∘conv∘pad restricted to the image: zero-pad (the pad's samples are copies
        # of border samples; folding them back is a second-order border effect RL's
        # normalisation Hᵀ1 absorbs), correlate, crop.
        if self.alpha is None:
            yp = np.pad(y, ((self.ry, self.ry), (self.rx, self.rx)))
            return self._crop(self._conv(yp, self.K[0], adjoint=True))
        out = 0.0
        for a, k in zip(self.alpha, self.K):
            yp = np.pad(a * y, ((self.ry, self.ry), (self.rx, self.rx)))
            out = out + self._crop(self._conv(yp, k, adjoint=True))
        return out


def blur(f, psf) -> np.ndarray:
    """``H f``: ``f`` (real or complex, (H, W)) convolved with ``psf`` (array or :class:`RadialPSF`)."""
    f = np.asarray(f)
    if f.ndim != 2:
        raise ValueError(f"f: expected an (H, W) image, got shape {f.shape}")
    op = _Operator(psf, f.shape)
    if np.iscomplexobj(f):
        return op.forward(f.real) + 1j * op.forward(f.imag)
    return op.forward(np.asarray(f, dtype=np.float64))


def _rl(g: np.ndarray, op: _Operator, iterations: int, eps: float) -> np.ndarray:
    norm = op.adjoint(np.ones_like(g))
    norm = np.where(norm > eps, norm, eps)
    f = g.copy()
    for _ in range(iterations):
        Hf = op.forward(f)
        ratio = np.where(Hf > eps, g / np.where(Hf > eps, Hf, 1.0), 0.0)
        f = f * op.adjoint(ratio) / norm
        # FFT round-off can leave -1e-17; RL's iterate is non-negative by construction.
        np.maximum(f, 0.0, out=f)
    return f


def _rl_planes(planes, psf, op: _Operator, iterations: int, eps: float, backend) -> list:
    """RL of each non-negative plane: the NumPy/FFT reference, or the OpenCL (``kernels/deconv.cl``) or Warp
    (:mod:`lfkernels.warp.deconv`) kernels.

    The planes are divided by their largest value first and the result multiplied by it (RL commutes
    with scaling the data), so ``eps`` is relative to that value and the float32 kernels see data of
    magnitude 1 whatever the data's scale."""
    from ..backends import get_deconvolution

    run = get_deconvolution(backend)       # checks the name and starts the backend, before any work
    peak = max(float(np.max(p)) for p in planes)
    peak = peak if peak > 0 else 1.0       # all zero: nothing to scale (RL keeps zeros)
    unit = [p / peak for p in planes]
    if run is None:                        # the float64 FFT reference
        out = [_rl(p, op, iterations, eps) for p in unit]
    else:
        kernels = psf.kernels if isinstance(psf, RadialPSF) else [_check_psf(psf)]
        alpha = op.alpha if isinstance(psf, RadialPSF) else None
        out = list(run(np.stack(unit), kernels, alpha, iterations, eps))
    return [peak * f for f in out]


def richardson_lucy(g, psf: Union[np.ndarray, RadialPSF], iterations: int = 30, *,
                    offset: Optional[float] = None, eps: float = 1e-12, backend: Optional[str] = None) -> np.ndarray:
    """Richardson–Lucy deconvolution of an amplitude image or a complex ToF signal.

    Parameters
    ----------
    g : ndarray (H, W), real non-negative or complex
        The measured amplitude / intensity, or the complex signal ``A·e^{iφ}``
        (:func:`complex_signal`).
    psf : 2D array or RadialPSF
        Non-negative point-spread function (normalised here); a :class:`RadialPSF` for a PSF that
        varies with the distance from the principal point.
    iterations : int
        RL iterations (more = sharper, and noisier).
    offset : float, optional
        Complex input only: the bucket offset ``B`` (default ``max |g|``; module docstring).
    eps : float
        Relative, in (0, 1): a pixel whose blurred estimate ``H f`` is at most ``eps · m`` counts as
        having no signal to redistribute (its ratio is 0), with ``m`` the data's largest value — of
        ``g``, or of the four buckets (``≈ offset + max |g|``) of a complex signal; ``Hᵀ 1`` is floored at
        ``eps``. The result is therefore proportional to the data: ``richardson_lucy(k·g) = k ·
        richardson_lucy(g)`` on every backend, whatever the scale ``k > 0``.
    backend : {"auto", "numpy", "opencl", "opencl:<device>", "warp-cpu", "warp-cuda", "warp-cuda:<N>"}, optional
        None or ``auto`` (default): the fastest that starts here (:func:`lfkernels.backends.auto_name`);
        ``numpy``: the float64 FFT reference; ``opencl``: direct convolution kernels
        (``kernels/deconv.cl``, float32), same boundary rules — for PSFs of moderate size (the cost
        is the PSF's area per pixel); ``warp-cpu`` / ``warp-cuda``: the same kernels in Warp
        (:mod:`lfkernels.warp.deconv`; on the CPU a serial loop on one core).

    Returns
    -------
    ndarray (H, W), same kind as ``g`` (real non-negative, or complex).
    """
    iterations = opt.integer("iterations", iterations, 0)
    eps = opt.real("eps", eps, 0.0, 1.0, lo_open=True, hi_open=True)
    if offset is not None:
        offset = opt.real("offset", offset)
    g = np.asarray(g)
    if g.ndim != 2:
        raise ValueError(f"g: expected an (H, W) image, got shape {g.shape}")
    if not (np.issubdtype(g.dtype, np.number) and g.dtype != bool):
        raise ValueError(f"g: expected real or complex numbers, got dtype {g.dtype}")
    if not np.all(np.isfinite(g)):
        raise ValueError("g: contains NaN or infinite values (fill invalid pixels first)")
    op = _Operator(psf, g.shape)
    if not np.iscomplexobj(g):
        g = g.astype(np.float64)
        if np.any(g < 0):
            raise ValueError("g: Richardson-Lucy needs non-negative data (pass a complex signal for phasors)")
        return _rl_planes([g], psf, op, iterations, eps, backend)[0]
    B = float(np.max(np.abs(g))) if offset is None else offset
    if not B >= float(np.max(np.abs(g))):
        raise ValueError(f"offset: must be at least max|g| = {np.max(np.abs(g)):g} to keep the buckets "
                         f"non-negative, got {offset!r}")
    buckets = [B + np.real(g * np.exp(-0.5j * np.pi * k)) for k in range(4)]
    c = _rl_planes([np.maximum(b, 0.0) for b in buckets], psf, op, iterations, eps, backend)
    return 0.5 * ((c[0] - c[2]) + 1j * (c[1] - c[3]))
