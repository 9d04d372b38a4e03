"""Stage 2: the six constraint columns against finite-difference renders (docs/design.md §3)."""

import numpy as np
import pytest

from lfkernels import Intrinsics, synth
from lfkernels.geometry import pose_from_twist
from lfkernels.reference import Gradients, constraint_columns, constraint_rows, gradients, make_filter_bank

SHAPE = (5, 5, 32, 32)
EPS = 1e-5


@pytest.fixture(scope="module")
def plane():
    rng = np.random.default_rng(4)
    tex = synth.Texture.random(rng, 0.14, 0.56, 1)  # 14-56 px at 1 m and f = 100 px
    scene = synth.Scene([synth.Plane.facing(1.0, tex, tilt=(0.2, -0.3))])
    K = Intrinsics.rectified(0.01, 100.0, SHAPE)
    return scene, K


def _render(scene, K, pose=None):
    return synth.render(scene, K, SHAPE, pose, 0.0, supersample=1)[0]


def _shifted(K, coord, eps):
    H = K.H.copy()
    H["stuv".index(coord), 4] += eps  # every ray's coordinate moved by eps
    return Intrinsics(H, K.D)


def exact_gradients(scene, K) -> Gradients:
    """Ray gradients by central differences of the continuous renderer."""
    d = {c: (_render(scene, _shifted(K, c, EPS)) - _render(scene, _shifted(K, c, -EPS))) / (2 * EPS) for c in "stuv"}
    z = np.zeros_like(d["s"])
    return Gradients(L_s=d["s"], L_t=d["t"], L_u=d["u"], L_v=d["v"], L_tau=z)


def motion_derivative(scene, K, k):
    tw = np.zeros(6)
    tw[k] = EPS
    return (_render(scene, K, pose_from_twist(tw)) - _render(scene, K, pose_from_twist(-tw))) / (2 * EPS)


def corr(a, b):
    a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
    return float(a @ b / np.sqrt((a @ a) * (b @ b)))


@pytest.mark.parametrize("k", range(6))
def test_columns_with_exact_gradients_match_finite_difference_renders(plane, k):
    scene, K = plane
    cols, valid = constraint_columns(exact_gradients(scene, K), K.rays(SHAPE))
    fd = motion_derivative(scene, K, k)
    assert valid.all()
    # exact to O(EPS²): correlation 1 and the same magnitude (tolerance set by the FD step)
    assert corr(cols[k], fd) > 1 - 1e-6
    assert np.linalg.norm(cols[k] - fd) < 1e-3 * np.linalg.norm(fd)


@pytest.mark.parametrize("k", range(6))
def test_columns_with_farid_gradients_track_the_renders(plane, k):
    scene, K = plane
    L = _render(scene, K)
    g = gradients(L, L, K, make_filter_bank("farid5"))
    cols, _ = constraint_columns(g, K.rays(SHAPE))
    fd = motion_derivative(scene, K, k)
    inner = (slice(2, -2), slice(2, -2), slice(2, -2), slice(2, -2))  # full filter support
    # filtered gradients are band-limited estimates: 1 % agreement is what the 5-tap pair gives here
    assert corr(cols[k][inner], fd[inner]) > 0.99


def test_lambertian_form_equals_ray_form_on_a_lambertian_plane(plane):
    scene, K = plane
    g = exact_gradients(scene, K)
    ray, _ = constraint_columns(g, K.rays(SHAPE), "ray")
    lam, valid = constraint_columns(g, K.rays(SHAPE), "lambertian")
    assert valid.mean() > 0.9
    for k in range(6):
        assert np.allclose(lam[k][valid], ray[k][valid], rtol=1e-3, atol=1e-3 * np.abs(ray[k]).max())
    # rows where L_s or L_t vanish are reported invalid, not divided by zero
    g0 = Gradients(L_s=np.zeros_like(g.L_s), L_t=g.L_t, L_u=g.L_u, L_v=g.L_v, L_tau=g.L_tau)
    _, valid0 = constraint_columns(g0, K.rays(SHAPE), "lambertian")
    assert not valid0.any()


def test_rows_stack_the_columns_and_form_is_validated(plane):
    scene, K = plane
    g = exact_gradients(scene, K)
    A, valid = constraint_rows(g, K.rays(SHAPE))
    assert A.shape == SHAPE + (1, 6) and valid.all()
    assert np.array_equal(A[..., 2], -(K.rays(SHAPE).u[..., None] * g.L_s + K.rays(SHAPE).v[..., None] * g.L_t) / K.D)
    with pytest.raises(ValueError, match="form"):
        constraint_columns(g, K.rays(SHAPE), "paper")
