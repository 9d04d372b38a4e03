"""What a user would write instead: the plain estimate in NumPy + OpenCV, and in PyTorch.

The benchmark harness (:mod:`lfkernels.bench`) times these beside the library's backends, on the same
frame pair and in the same run, after checking each baseline's twist against the NumPy reference's
(``estimate_motion(L0, L1, K, backend="numpy", robust=False)``) to :data:`TWIST_RTOL`.

Each baseline is the plain estimate written the way a competent user would from the paper, with the
library's conventions (docs/design.md §2–3):

* gradients with the Farid 5-tap prefilter/derivative pair along all four axes, of the mid-time frame
  ``(L0 + L1)/2``, and ``L_τ = P(L1 − L0)``;
* only the rays with full filter support (the library's default margin: the filter radius at each end of
  every axis) enter the normal equations. Those rays never read a border extension, so each baseline
  filters "valid" (it computes the used rays' gradients only, wherever its library allows): the same
  numbers as the reference's ``"odd"`` border on the same rays;
* index gradients to ray gradients by the chain rule ``H₄⁻ᵀ``, the ray coordinates from
  :meth:`lfkernels.Intrinsics.rays` (the library's geometry helper, as a user of it would);
* the six ray-space columns of the constraint (``reference/constraint.py``), the normal equations
  ``M = AᵀA``, ``r = Aᵀb`` and a 6×6 solve.

The heavy lifting — filters, rows, reduction — is the baseline library's own code: ``cv2.sepFilter2D``
per view and NumPy along the view axes; or ``torch.nn.functional.conv2d`` per view, ``torch.tensordot``
along the view axes, and ``torch.linalg.solve``. Both keep the frames, gradients and rows in float32 (as
a user would, and as the kernels store them) and form the normal equations with one BLAS product in
float64 (:data:`ACCUMULATE`, why: the module's notes in ``perf/README.md``).

``torch`` and ``cv2`` are optional: :func:`available` says why a baseline cannot run here.
"""

from __future__ import annotations

import importlib.util
from typing import Callable, Dict, Optional, Tuple

import numpy as np

__all__ = ["BASELINES", "DEFAULT_BASELINES", "TWIST_RTOL", "available", "make", "check", "reference_twist"]

#: Every baseline by name: the plain estimate in NumPy + OpenCV, in PyTorch on the CPU and on CUDA, and the
#: PyTorch ones under ``torch.compile`` (not run by default: their first call compiles for tens of seconds).
BASELINES = ("opencv", "torch", "torch-cuda", "torch-compile", "torch-cuda-compile")
#: The ones the harness runs unless told otherwise (each skipped, with its reason, where it cannot run).
DEFAULT_BASELINES = ("opencv", "torch", "torch-cuda")
#: A baseline is timed only when its twist is within this relative norm of the reference's: the bound the
#: library's own float32 kernels are held to (:data:`lfkernels.tolerances.TWIST_RTOL`).
TWIST_RTOL = 1e-4
#: dtype of the normal equations' product: float32 rows, multiplied in float64 (the kernels' choice too:
#: float32 AᵀA over millions of rays misses TWIST_RTOL on the hci size; perf/README.md).
ACCUMULATE = "float64"


def _taps():
    from .reference.filters import farid_simoncelli_5

    f = farid_simoncelli_5()
    return f.prefilter.astype(np.float32), f.derivative.astype(np.float32), f.radius


def available(name: str) -> Optional[str]:
    """``None`` when baseline ``name`` can run here, else the reason it cannot (one line)."""
    if name not in BASELINES:
        raise ValueError(f"baseline: unknown {name!r}; expected one of {', '.join(BASELINES)}")
    if name == "opencv":
        return None if importlib.util.find_spec("cv2") else "OpenCV (cv2) is not installed"
    if importlib.util.find_spec("torch") is None:
        return "PyTorch is not installed (optional: pip install torch, or the 'baselines' extra)"
    import torch

    if "cuda" in name and not torch.cuda.is_available():
        return f"torch {torch.__version__} sees no CUDA device"
    if "compile" in name:
        try:
            import torch._inductor  # noqa: F401
        except Exception as exc:  # noqa: BLE001 - report why
            return f"torch.compile's inductor does not import ({exc})"
    return None


def device_label(name: str) -> str:
    """The library and device of baseline ``name``, for the harness's records."""
    if name == "opencv":
        import cv2

        return f"cv2 {cv2.__version__} + numpy {np.__version__}"
    import torch

    try:
        dev = torch.cuda.get_device_name(0) if "cuda" in name else "cpu"
    except Exception:  # noqa: BLE001 - a label, never a reason to stop
        dev = "cuda ?"
    return f"torch {torch.__version__} {dev}" + (" compiled" if "compile" in name else "")


def _geometry(shape, K, r: int):
    """The used slab's ray coordinates (broadcastable float32 arrays), ``H₄⁻ᵀ`` and ``D``."""
    T, S, V, U = shape
    rays = K.rays(shape)
    # crop each coordinate to the used slab along the axes it varies on (singleton axes stay singleton)
    def used(a):
        return a[tuple(slice(r, n - r) if a.shape[k] > 1 else slice(None) for k, n in enumerate(shape))]

    s, t, u, v = (used(np.asarray(getattr(rays, a), np.float64)).astype(np.float32) for a in "stuv")
    G = np.linalg.inv(np.asarray(K.H, np.float64)[:4, :4]).T
    return (s, t, u, v), G, float(K.D)


def _columns(g, rays, D):
    """The six ray-space columns from ray gradients ``g = (L_s, L_t, L_u, L_v)`` (any array library)."""
    L_s, L_t, L_u, L_v = g
    s, t, u, v = rays
    L_z = -(u * L_s + v * L_t) / D
    Q = (u * L_u + v * L_v) / D
    return (L_s, L_t, L_z, t * L_z - D * L_v - v * Q, -s * L_z + D * L_u + u * Q,
            s * L_t - t * L_s + u * L_v - v * L_u)


# --------------------------------------------------------------------------------------- NumPy + OpenCV
def _valid_axis(x: np.ndarray, taps: np.ndarray, axis: int) -> np.ndarray:
    """Correlate along ``axis`` where the taps fit inside (output shorter by ``2 r``): ``Σ_m h[m] x[n + m]``."""
    n = x.shape[axis] - taps.size + 1
    out = None
    for m, h in enumerate(taps):
        if h != 0.0:
            term = h * x[(slice(None),) * axis + (slice(m, m + n),)]
            out = term if out is None else out + term
    return out


def _view_matrix(taps: np.ndarray, n: int) -> np.ndarray:
    """(n − 2r, n) banded matrix of a valid correlation along a view axis: row a holds the taps at a … a + 2r."""
    r = taps.size // 2
    return sum(h * np.eye(n - 2 * r, n, m, dtype=np.float32) for m, h in enumerate(taps))


def opencv_estimate(L0: np.ndarray, L1: np.ndarray, K) -> np.ndarray:
    """The plain twist: NumPy (BLAS) along the views (t, s), then ``cv2.sepFilter2D`` per used view (v, u).

    Views first: the view filters leave the 25 used views of 81 (at 9×9), so OpenCV filters 5 fields of
    25 views instead of 4 of 81 (2× faster than space first on the hci size, measured).
    """
    import cv2

    p, d, r = _taps()
    T, S, V, U = L0.shape
    L0 = np.asarray(L0, np.float32)
    L1 = np.asarray(L1, np.float32)
    mid = (0.5 * (L0 + L1)).reshape(T, S, V * U)
    diff = (L1 - L0).reshape(T, S, V * U)
    Pt, Dt, Ps, Ds = _view_matrix(p, T), _view_matrix(d, T), _view_matrix(p, S), _view_matrix(d, S)
    # views: valid correlations along t (one matrix product over the frame) and s (batched over t')
    pt_mid = (Pt @ mid.reshape(T, -1)).reshape(T - 2 * r, S, V * U)
    dt_mid = (Dt @ mid.reshape(T, -1)).reshape(T - 2 * r, S, V * U)
    pt_diff = (Pt @ diff.reshape(T, -1)).reshape(T - 2 * r, S, V * U)
    views = (T - 2 * r, S - 2 * r, V, U)
    pp = np.matmul(Ps, pt_mid).reshape(views)      # P_t P_s  (mid)
    pd = np.matmul(Ds, pt_mid).reshape(views)      # P_t D_s  (mid)
    dp = np.matmul(Ps, dt_mid).reshape(views)      # D_t P_s  (mid)
    pq = np.matmul(Ps, pt_diff).reshape(views)     # P_t P_s  (difference)
    # space: per used view, kernelX along u, kernelY along v; the border pixels are cropped (unused rays)
    crop = (slice(r, V - r), slice(r, U - r))
    g = np.empty((5,) + views[:2] + (V - 2 * r, U - 2 * r), np.float32)
    for j in range(views[0]):
        for i in range(views[1]):
            g[0, j, i] = cv2.sepFilter2D(pd[j, i], cv2.CV_32F, p, p)[crop]   # L_i
            g[1, j, i] = cv2.sepFilter2D(dp[j, i], cv2.CV_32F, p, p)[crop]   # L_j
            g[2, j, i] = cv2.sepFilter2D(pp[j, i], cv2.CV_32F, d, p)[crop]   # L_k
            g[3, j, i] = cv2.sepFilter2D(pp[j, i], cv2.CV_32F, p, d)[crop]   # L_l
            g[4, j, i] = cv2.sepFilter2D(pq[j, i], cv2.CV_32F, p, p)[crop]   # L_tau
    rays, G, D = _geometry((T, S, V, U), K, r)
    L_tau = g[4]
    ray_g = (G.astype(np.float32) @ g[:4].reshape(4, -1)).reshape((4,) + L_tau.shape)   # chain rule
    A = np.stack(np.broadcast_arrays(*_columns(tuple(ray_g), rays, D)), axis=-1).reshape(-1, 6)
    A = A.astype(ACCUMULATE)
    M = A.T @ A
    rhs = A.T @ L_tau.reshape(-1).astype(ACCUMULATE)
    return np.linalg.solve(M.astype(np.float64), rhs.astype(np.float64))


# ---------------------------------------------------------------------------------------------- PyTorch
def _torch_estimator(device: str, compiled: bool):
    import torch
    import torch.nn.functional as F

    p, d, r = _taps()
    dev = torch.device(device)
    tp = torch.from_numpy(p).to(dev)
    td = torch.from_numpy(d).to(dev)
    # per used view, one conv2d of four input channels (the view-filtered fields) into five outputs:
    # P_v P_u of the first three (L_i, L_j, L_τ) and P_v D_u, D_v P_u of the fourth (L_k, L_l). Dense, mostly
    # zero weights: on the CPU this 4 -> 5 convolution was faster than single-channel ones (measured), and
    # cuDNN takes it as it is
    w = torch.zeros(5, 4, 2 * r + 1, 2 * r + 1, device=dev)
    for o, (i, a, b) in enumerate([(0, tp, tp), (1, tp, tp), (2, tp, tp), (3, tp, td), (3, td, tp)]):
        w[o, i] = torch.outer(a, b)        # rows along v, columns along u (conv2d correlates)
    geo: Dict[Tuple, tuple] = {}
    acc = getattr(torch, ACCUMULATE)

    def view_matrix(taps, n):
        return torch.from_numpy(_view_matrix(taps, n)).to(dev)

    def core(L0, L1, s, t, u, v, G, Pt, Dt, Ps, Ds, D: float):
        T, S, V, U = L0.shape
        mid = (0.5 * (L0 + L1)).reshape(T, S * V * U)
        diff = (L1 - L0).reshape(T, S * V * U)
        # views first (as the OpenCV baseline): valid correlations along t, then s, as matrix products
        pt_mid = (Pt @ mid).reshape(T - 2 * r, S, V * U)
        dt_mid = (Dt @ mid).reshape(T - 2 * r, S, V * U)
        pt_diff = (Pt @ diff).reshape(T - 2 * r, S, V * U)
        x = torch.stack([Ds @ pt_mid, Ps @ dt_mid, Ps @ pt_diff, Ps @ pt_mid], dim=2)   # (T', S', 4, V U)
        n = (T - 2 * r) * (S - 2 * r)
        y = F.conv2d(x.reshape(n, 4, V, U), w).reshape(T - 2 * r, S - 2 * r, 5, V - 2 * r, U - 2 * r)
        idx = torch.stack([y[:, :, 0], y[:, :, 1], y[:, :, 3], y[:, :, 4]])           # L_i, L_j, L_k, L_l
        g = torch.einsum("ab,b...->a...", G, idx)                                     # chain rule
        cols = _columns(tuple(g), (s, t, u, v), D)
        A = torch.stack(torch.broadcast_tensors(*cols), dim=-1).reshape(-1, 6).to(acc)
        b = y[:, :, 2].reshape(-1).to(acc)                                            # L_τ
        return A.T @ A, A.T @ b

    fn = torch.compile(core, dynamic=False) if compiled else core

    def estimate(L0, L1, K) -> np.ndarray:
        shape = tuple(L0.shape)
        if shape not in geo:
            rays, G, D = _geometry(shape, K, r)
            T, S = shape[:2]
            geo[shape] = (tuple(torch.from_numpy(np.ascontiguousarray(a)).to(dev) for a in rays),
                torch.from_numpy(G.astype(np.float32)).to(dev),
                view_matrix(p, T), view_matrix(d, T), view_matrix(p, S), view_matrix(d, S), D)
        rays, G, Pt, Dt, Ps, Ds, D = geo[shape]
        M, rhs = fn(L0, L1, *rays, G, Pt, Dt, Ps, Ds, D)
        return torch.linalg.solve(M.double(), rhs.double()).cpu().numpy()

    return estimate


def make(name: str, L0: np.ndarray, L1: np.ndarray, K) -> Tuple[Callable[[], np.ndarray], Callable[[], None]]:
    """``(run, sync)`` for baseline ``name`` on this pair: ``run()`` returns the plain twist (6,).

    The frames are handed over the way the library's backends get them in the harness: already in the
    baseline's memory (host float32 arrays; torch tensors on its device), outside the timed call.
    """
    reason = available(name)
    if reason:
        raise RuntimeError(f"baseline {name}: {reason}")
    L0, L1 = (np.asarray(x) for x in (L0, L1))
    if L0.ndim == 5 and L0.shape[-1] == 1:       # a trailing single colour channel
        L0, L1 = L0[..., 0], L1[..., 0]
    if L0.ndim != 4 or L1.shape != L0.shape:
        raise ValueError(f"baseline {name}: expected two single-channel (T, S, V, U) frames, got {L0.shape} "
                         f"and {L1.shape}")
    if name == "opencv":
        A, B = np.ascontiguousarray(L0, np.float32), np.ascontiguousarray(L1, np.float32)
        return (lambda: opencv_estimate(A, B, K)), (lambda: None)
    import torch

    device = "cuda" if "cuda" in name else "cpu"
    if device == "cuda":
        # cuDNN convolutions default to TF32 on Ampere and later (10-bit mantissa): a user who wants the
        # float32 answer turns that off, or the gradients lose three digits
        torch.backends.cudnn.allow_tf32 = False
        torch.backends.cuda.matmul.allow_tf32 = False
    est = _torch_estimator(device, "compile" in name)
    A = torch.from_numpy(np.ascontiguousarray(L0, np.float32)).to(device)
    B = torch.from_numpy(np.ascontiguousarray(L1, np.float32)).to(device)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    return (lambda: est(A, B, K)), sync


def reference_twist(L0: np.ndarray, L1: np.ndarray, K) -> np.ndarray:
    """The NumPy float64 reference's plain twist, the one every baseline must reproduce."""
    from .pipeline import estimate_motion

    return np.asarray(estimate_motion(L0, L1, K, backend="numpy", robust=False).twist, np.float64)


def check(twist: np.ndarray, ref: np.ndarray, rtol: float = TWIST_RTOL) -> dict:
    """``{"ok", "rel_err", "rtol"}``: ``‖twist − ref‖ / ‖ref‖`` against ``rtol`` (NaN fails)."""
    twist = np.asarray(twist, np.float64)
    err = float(np.linalg.norm(twist - ref) / np.linalg.norm(ref))
    return {"ok": bool(np.isfinite(err) and err <= rtol), "rel_err": err, "rtol": rtol}
