"""Dense metric scene flow from intensity + range window sums (issue 5)."""

import numpy as np
import pytest

from lfkernels import tof
from lfkernels.tof._image import box_sum, window_all


def test_box_sum_matches_brute_force():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(13, 17, 2))
    r = 2
    ref = np.zeros_like(a)
    p = np.pad(a, ((r, r), (r, r), (0, 0)))
    for y in range(13):
        for x in range(17):
            ref[y, x] = p[y:y + 2 * r + 1, x:x + 2 * r + 1].sum(axis=(0, 1))
    assert np.allclose(box_sum(a, r), ref)


def test_moving_object_flow_seen_by_a_static_camera():
    v = np.array([0.004, -0.003, 0.01])
    c = tof.make_rgbd_scene(np.zeros(6), object_fraction=0.2, object_velocity=v)
    sf = tof.scene_flow(c.I0, c.Z0, c.I1, c.Z1, c.K, window=9)
    inner = window_all(c.moving0 & c.moving1, 6) & sf.valid
    bg = window_all(~c.moving, 6) & sf.valid
    assert inner.sum() > 500 and sf.valid.mean() > 0.7
    err = np.linalg.norm(sf.flow[inner] - v, axis=-1)
    assert np.median(err) < 0.05 * np.linalg.norm(v)          # measured ~0.4 %
    assert np.median(np.linalg.norm(sf.flow[bg], axis=-1)) < 1e-4
    assert sf.flow.shape == c.I0.shape + (3,) and np.all(np.isfinite(sf.condition[sf.valid]))


def test_camera_motion_gives_the_rigid_flow():
    tw = np.array([0.003, -0.002, 0.004, 0.002, -0.001, 0.0015])
    c = tof.make_rgbd_scene(tw)
    sf = tof.scene_flow(c.I0, c.Z0, c.I1, c.Z1, c.K, window=9)
    rigid = tof.rigid_flow(c.Z0, c.K, tw)
    assert np.allclose(rigid, c.flow, equal_nan=True)
    rel = np.linalg.norm(sf.flow - rigid, axis=-1)[sf.valid] / np.linalg.norm(rigid, axis=-1)[sf.valid]
    assert np.median(rel) < 0.03                               # measured ~1 %


def test_textureless_flat_wall_is_ill_conditioned_everywhere():
    H, W = 40, 50
    K = tof.intrinsics_matrix(50.0, 50.0, 24.5, 19.5)
    I = np.full((H, W), 0.5)
    Z = np.full((H, W), 2.0)
    sf = tof.scene_flow(I, Z, I, Z + 0.001, K)
    assert not sf.valid.any() and np.all(np.isnan(sf.flow))
    with pytest.raises(ValueError, match="window"):
        tof.scene_flow(I, Z, I, Z, K, window=4)
    with pytest.raises(ValueError, match="Z1: shape"):
        tof.scene_flow(I, Z, I, Z[:-1], K)
