"""Intrinsics, ray coordinates, the chain rule and input validation (docs/design.md §2)."""

import numpy as np
import pytest

from lfkernels import Intrinsics, as_lightfield
from lfkernels.lightfield import check_pair


def test_rectified_maps_indices_to_centred_rays():
    K = Intrinsics.rectified(baseline=(0.01, 0.02), focal_px=(100.0, 50.0), shape=(5, 7, 9, 11), D=2.0)
    r = K.rays((5, 7, 9, 11))
    # s from i (axis 1), t from j (axis 0), u from k (axis 3), v from l (axis 2); centred, 0-based.
    assert np.allclose(r.s.ravel(), 0.01 * (np.arange(7) - 3))
    assert np.allclose(r.t.ravel(), 0.02 * (np.arange(5) - 2))
    assert np.allclose(r.u.ravel(), (2.0 / 100.0) * (np.arange(11) - 5))
    assert np.allclose(r.v.ravel(), (2.0 / 50.0) * (np.arange(9) - 4))
    assert r.s.shape == (1, 7, 1, 1) and r.u.shape == (1, 1, 1, 11)
    assert K.D == 2.0 and K.is_rectified


def test_rays_of_general_affine_H_match_the_matrix_product():
    H = np.eye(5)
    H[:4, :4] = [[0.1, 0.0, 0.02, 0.0], [0.0, 0.1, 0.0, 0.03], [0.005, 0.0, 0.01, 0.0], [0.0, -0.004, 0.001, 0.01]]
    H[:4, 4] = [-0.2, -0.2, -0.1, -0.1]
    K = Intrinsics(H)
    shape = (3, 4, 5, 6)
    r = K.rays(shape)
    j, i, l, k = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    idx = np.stack([i, j, k, l, np.ones_like(i)], axis=0).reshape(5, -1)
    expect = (H @ idx)[:4].reshape((4,) + shape)
    for name, e in zip("stuv", expect):
        assert np.allclose(np.broadcast_to(getattr(r, name), shape), e)
    assert not K.is_rectified


def test_chain_rule_recovers_ray_gradients_of_a_linear_field():
    # L = a·[s,t,u,v]: index gradients are H4ᵀ a; the chain rule must return a exactly.
    rng = np.random.default_rng(1)
    H = np.eye(5)
    H[:4, :4] = rng.normal(size=(4, 4)) * 0.1 + np.eye(4)
    K = Intrinsics(H)
    a = np.array([0.3, -1.2, 2.0, 0.7])
    n = H[:4, :4].T @ a
    out = K.chain_rule(*(np.full((2, 2), x) for x in n))
    assert np.allclose([o[0, 0] for o in out], a)


def test_from_one_based_shifts_the_origin():
    K0 = Intrinsics.rectified(0.5, 10.0, (3, 3, 5, 5))
    H1 = K0.H.copy()
    H1[:4, 4] -= np.diag(K0.H)[:4]  # 1-based index n+1 must give the ray of 0-based n
    assert np.allclose(Intrinsics.from_one_based(H1).H, K0.H)


@pytest.mark.parametrize("H, message", [
    (np.eye(4), "5x5"),
    (np.diag([1, 1, 0, 1, 1.0]), "not invertible"),
    (np.vstack([np.eye(5)[:4], [0, 0, 0, 1, 1]]), "last row"),
    (np.full((5, 5), np.nan), "non-finite"),
])
def test_intrinsics_rejects_bad_H(H, message):
    with pytest.raises(ValueError, match=message):
        Intrinsics(H)


def test_intrinsics_rejects_bad_D_baseline_focal():
    with pytest.raises(ValueError, match="D"):
        Intrinsics(np.eye(5), D=0.0)
    with pytest.raises(ValueError, match="baseline"):
        Intrinsics.rectified(-1.0, 10.0, (3, 3, 4, 4))
    with pytest.raises(ValueError, match="focal_px"):
        Intrinsics.rectified(1.0, (1.0, 2.0, 3.0), (3, 3, 4, 4))
    with pytest.raises(ValueError, match="shape"):
        Intrinsics.rectified(1.0, 1.0, (3, 3, 4))


def test_as_lightfield_layout_and_dtypes():
    L = np.arange(3 * 3 * 4 * 5, dtype=np.uint8).reshape(3, 3, 4, 5)
    A = as_lightfield(L)
    assert A.shape == (3, 3, 4, 5, 1) and A.dtype == np.float64  # integers are never computed on as such
    assert as_lightfield(L.astype(np.float32)).dtype == np.float32
    with pytest.raises(ValueError, match="4D"):
        as_lightfield(np.zeros((3, 4, 5)))
    with pytest.raises(TypeError, match="real numeric"):
        as_lightfield(np.zeros((3, 3, 4, 5), dtype=complex))
    bad = np.zeros((3, 3, 4, 5))
    bad[1, 1, 1, 1] = np.nan
    with pytest.raises(ValueError, match="1 non-finite"):
        as_lightfield(bad, "L0")


def test_check_pair_rejects_mismatch_constant_and_bad_intrinsics():
    K = Intrinsics.rectified(1.0, 10.0, (3, 3, 4, 5))
    L = np.random.default_rng(0).random((3, 3, 4, 5))
    with pytest.raises(ValueError, match="shapes differ"):
        check_pair(L, L[:, :, :, :4], K)
    with pytest.raises(ValueError, match="constant"):
        check_pair(np.ones_like(L), np.ones_like(L), K)
    with pytest.raises(TypeError, match="intrinsics"):
        check_pair(L, L, np.eye(5))
