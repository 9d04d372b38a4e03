"""The ``"numpy"`` backend: every stage straight from the float64 reference functions."""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np

from ..backend import GRADIENTS, Backend, Frames, sample_flat_index, tile_slices
from ..lightfield import Intrinsics
from .constraint import constraint_columns
from .filters import FilterBank
from .gradients import Gradients, gradients
from .normal import normal_equations
from .residual import residual
from .robust import mad_scale, robust_loss, robust_weights, sample_positions


class NumpyBackend(Backend):
    """Reference backend (float64, host memory). The golden model the kernels are tested against."""

    name = "numpy"

    def prepare(self, L0, L1, shape, intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        g = gradients(L0, L1, intrinsics, bank, border)
        return Frames(backend=self, shape=tuple(shape), intrinsics=intrinsics, form=form, margin=margin,
                      data={"g": g, "rays": intrinsics.rays(tuple(shape))})

    def _slab(self, frames: Frames):
        # Crop gradients and rays to the used slab once: rows outside it never enter a sum.
        T, S, V, U, _ = frames.shape
        mt, ms, mv, mu = frames.margin
        sl = (slice(mt, T - mt), slice(ms, S - ms), slice(mv, V - mv), slice(mu, U - mu))
        return sl

    def normal_equations(self, frames: Frames, weights_handle=None, tiles=None):
        g: Gradients = frames.data["g"]
        rays = frames.data["rays"]
        sl = self._slab(frames)
        gc = Gradients(*(getattr(g, n)[sl] for n in ("L_s", "L_t", "L_u", "L_v", "L_tau")))
        rc = type(rays)(*(np.broadcast_to(getattr(rays, n), frames.shape[:4])[sl] for n in ("s", "t", "u", "v")),
                        D=rays.D)
        cols, valid = constraint_columns(gc, rc, frames.form)
        w = None if weights_handle is None else weights_handle[sl]
        if not np.all(valid):
            w = valid.astype(np.float64) if w is None else w * valid
        if tiles is None:
            return normal_equations(cols, gc.L_tau, w)
        out = []
        for vs in tile_slices(gc.L_tau.shape[2], tiles[0]):
            row = []
            for us in tile_slices(gc.L_tau.shape[3], tiles[1]):
                t4 = (slice(None), slice(None), vs, us)
                row.append(normal_equations([c[t4] for c in cols], gc.L_tau[t4], None if w is None else w[t4]))
            out.append(row)
        return out

    def residual(self, frames: Frames, twist: np.ndarray, used_only: bool = False):
        # every ray either way: the reference has no cheaper path worth keeping apart
        return residual(frames.data["g"], frames.data["rays"], twist, frames.form)

    def residual_sample(self, frames: Frames, twists: np.ndarray, n: int, later: bool = False):
        """The reference residual evaluated at the sample rays only (the same arithmetic as :meth:`residual`)."""
        if frames.form != "ray":   # the Lambertian rows' validity is relative to the whole field's gradients
            return super().residual_sample(frames, twists, n, later)
        g, rays = frames.data["g"], frames.data["rays"]
        flat = sample_flat_index(frames.shape, frames.margin, sample_positions(frames.n_used, n))
        j, i, l, k, c = np.unravel_index(flat, frames.shape)
        # (n, 1) fields and (n,) rays: the reference's (…, C) and (…) layout, one sample ray per row
        gs = Gradients(*(getattr(g, name)[j, i, l, k, c][:, None] for name in ("L_s", "L_t", "L_u", "L_v", "L_tau")))
        rs = type(rays)(*(np.broadcast_to(getattr(rays, a), frames.shape[:4])[j, i, l, k] for a in "stuv"), D=rays.D)
        r = np.stack([residual(gs, rs, tw, frames.form)[:, 0] for tw in np.asarray(twists, np.float64).reshape(-1, 6)])
        return (lambda: r) if later else r

    def robust_scale(self, frames: Frames, residual_handle) -> float:
        return mad_scale(residual_handle[self._slab(frames)])

    def robust_weights(self, frames: Frames, residual_handle, kind: str, prior_handle=None):
        scale = self.robust_scale(frames, residual_handle)
        w = robust_weights(residual_handle, scale, kind) * frames.use
        if prior_handle is not None:
            w = w * prior_handle
        return w, scale

    def robust_cost(self, frames: Frames, residual_handle, scale: float, kind: str, prior_handle=None) -> float:
        sl = self._slab(frames)
        r = residual_handle[sl]
        if prior_handle is not None:
            r = np.where(prior_handle[sl] > 0, r, 0.0)
        return robust_loss(r, scale, kind)

    def upload(self, frames: Frames, array: np.ndarray):
        return np.asarray(array, dtype=np.float64)

    def fetch(self, frames: Frames, handle):
        return lambda: handle  # already a host array

    def to_numpy(self, frames: Frames, handle) -> np.ndarray:
        return np.asarray(handle, dtype=np.float64)

    def gradients(self, frames: Frames, names=GRADIENTS) -> Dict[str, np.ndarray]:
        g: Gradients = frames.data["g"]
        return {n: getattr(g, n) for n in names}
