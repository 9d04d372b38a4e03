"""Change masks: the change scenes' labels, the view-consistent rule's properties, every method= on every backend."""

import numpy as np
import pytest
from _backends import backend_params

from lfkernels import synth
from lfkernels.geometry import pose_from_twist
from lfkernels.metrics import precision_recall
from lfkernels.pipeline import MASK_METHODS, detect_change
from lfkernels.reference.residual import consistent_mask, grow_from, view_disparity, view_median, view_quantile

KERNEL_BACKENDS = backend_params("lf", "kernel")
SMALL = (3, 3, 32, 32)


@pytest.mark.parametrize("name", synth.CHANGE_SCENES)
def test_change_scene_labels(name):
    """The change is exactly the rays that see a moving plane in either frame; a still object changes nothing;
    the same seed renders the same light field."""
    case = synth.make_scene(name, np.zeros(6), shape=SMALL, supersample=1)
    moving = [i for i, pl in enumerate(case.scene.planes) if pl.moving]
    assert len(moving) == (2 if name == "two-objects" else 1)
    lab0 = synth.render_labels(case.scene, case.intrinsics, SMALL, (np.eye(3), np.zeros(3)), 0.0)
    lab1 = synth.render_labels(case.scene, case.intrinsics, SMALL, (np.eye(3), np.zeros(3)), 1.0)
    assert np.array_equal(case.change, np.isin(lab0, moving) | np.isin(lab1, moving))
    assert 0 < case.change_mask.sum() < 0.5 * case.change_mask.size
    assert len(case.scene.planes) >= 3                       # at least two static layers besides the objects
    still = synth.make_scene(name, np.zeros(6), shape=SMALL, supersample=1, object_velocity=(0, 0, 0))
    assert not still.change.any()
    again = synth.make_scene(name, np.zeros(6), shape=SMALL, supersample=1)
    assert np.array_equal(again.L0, case.L0) and np.array_equal(again.L1, case.L1)
    colour = synth.make_scene(name, np.zeros(6), shape=SMALL, supersample=1, channels=3)
    assert colour.L0.shape == SMALL + (3,) and np.array_equal(colour.change, case.change)


def test_unknown_scene_names_every_scene():
    with pytest.raises(ValueError, match="two-objects"):
        synth.make_scene("three-objects", shape=SMALL)


def test_view_quantile_and_grow_from():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 5, 12, 12, 1))
    assert np.allclose(view_quantile(x, 0.5, (1, 1, 2, 2)), view_median(x, (1, 1, 2, 2)))
    with pytest.raises(ValueError, match="q"):
        view_quantile(x, 1.5)
    region = np.zeros((10, 10), bool)
    region[1:4, 1:4] = True
    region[6:9, 6:9] = True
    seeds = np.zeros_like(region)
    seeds[2, 2] = True
    out = grow_from(seeds, region)
    assert out[1:4, 1:4].all() and not out[6:9, 6:9].any()
    assert not grow_from(np.zeros_like(region), region).any()


def _field(change_views: float, block=(slice(10, 20), slice(10, 20)), level=1.0, rim=0.1, seed=0):
    """A residual of small noise with a block raised in a share ``change_views`` of the views, with a 1 px rim at
    ``rim`` of its level round it (the filters' tail, as they spread a change)."""
    rng = np.random.default_rng(seed)
    R = 1e-3 * rng.normal(size=(7, 7, 32, 32, 1))
    views = rng.permutation(49)[:int(round(change_views * 49))]
    (v0, v1), (u0, u1) = (block[0].start, block[0].stop), (block[1].start, block[1].stop)
    for k in views:
        R[k // 7, k % 7, v0 - 1:v1 + 1, u0 - 1:u1 + 1] = rim * level
        R[k // 7, k % 7, v0:v1, u0:u1] = level
    return R


def test_consistent_mask_finds_a_change_in_every_view_and_drops_a_few_views_streak():
    R = _field(1.0)
    streak = _field(0.3, (slice(3, 29), slice(26, 28)), rim=1.0, seed=1)
    R[..., 2:30, 25:29, :] = streak[..., 2:30, 25:29, :]
    L_tau = R.copy()                                    # nothing of it explained by the camera motion
    cm = consistent_mask(R, L_tau, (1, 1, 2, 2), support=(2, 2))
    truth = np.zeros((32, 32), bool)
    truth[10:20, 10:20] = True
    s = precision_recall(cm.mask, truth)
    assert s["recall"] >= 0.9 and s["precision"] == 1.0
    assert not cm.mask[:, 24:].any()                    # the streak, changed in 30 % of the views, is gone


def test_consistent_mask_needs_an_unexplained_seed():
    """A change the camera motion mostly explains (|R| a tenth of |L_τ|, as linearisation error) flags nothing."""
    R = _field(1.0)
    assert consistent_mask(R, R, (1, 1, 2, 2), support=(2, 2)).mask.any()
    assert not consistent_mask(R, 10 * R, (1, 1, 2, 2), support=(2, 2)).mask.any()
    zero = np.zeros_like(R)
    assert not consistent_mask(zero, zero, (1, 1, 2, 2), support=(2, 2)).mask.any()
    with pytest.raises(ValueError, match="L_tau"):
        consistent_mask(R, R[:, :, :4], (1, 1, 2, 2))


def _layered(layers, T=5, S=5, V=40, U=40):
    """A light field (T, S, V, U, 1) of fronto-parallel layers, nearest first: ``(tex, disparity, box)`` with
    ``tex(v, u)`` a function of float arrays, ``disparity`` in px per view (view (t, s) sees at ``(v + d (t − t_c),
    u + d (s − s_c))`` what the reference view sees at (v, u)) and ``box = (v0, v1, u0, u1)`` the layer's extent in
    the reference view (None: everywhere)."""
    v, u = np.meshgrid(np.arange(V, dtype=float), np.arange(U, dtype=float), indexing="ij")
    L = np.empty((T, S, V, U, 1))
    for t in range(T):
        for s in range(S):
            out = np.full((V, U), np.nan)
            for tex, d, box in layers:
                y, x = v - d * (t - T // 2), u - d * (s - S // 2)
                inside = np.ones((V, U), bool) if box is None else \
                    (y >= box[0]) & (y < box[1]) & (x >= box[2]) & (x < box[3])
                out = np.where(np.isnan(out) & inside, tex(y, x), out)
            L[t, s, :, :, 0] = out
    return L


def _texture(seed):
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.3, 0.9, size=(6, 2)) * rng.choice([-1, 1], size=(6, 2))
    ph = rng.uniform(0, 2 * np.pi, 6)
    return lambda v, u: sum(np.sin(k[i, 0] * v + k[i, 1] * u + ph[i]) for i in range(6))


def test_view_disparity_finds_a_planes_disparity():
    """Photo-consistency disparity: a textured plane's to a few hundredths of a pixel per view, either sign, and no
    contrast (no disparity to be found) on a flat field; ``at=`` computes only those pixels, as the whole."""
    for d in (-1.25, 0.4):
        est, contrast = view_disparity(_layered([(_texture(3), d, None)]))
        inner = (slice(8, 32), slice(8, 32))
        assert np.max(np.abs(est[inner] - d)) < 0.03, d
        assert np.all(contrast[inner] > 0)
    _, flat = view_disparity(np.ones((5, 5, 20, 20, 1)))
    assert np.all(flat == 0)
    at = np.zeros((40, 40), bool)
    at[10:20, 12:22] = True
    L = _layered([(_texture(1), -1.25, (12, 28, 14, 30)), (_texture(2), -0.5, None)])
    est, con = view_disparity(L, at=at)
    full, full_con = view_disparity(L)
    assert np.allclose(est[at], full[at]) and np.allclose(con[at], full_con[at])
    assert not est[~at].any() and not con[~at].any()


def test_consistent_mask_peels_a_static_band_at_another_disparity():
    """A region grown from an object's seeds into an adjacent band at another depth (a static occlusion edge's
    residual): with ``L0`` the band is peeled off — its disparity is not the object's — and the object kept."""
    L0 = _layered([(_texture(1), -1.25, (12, 28, 14, 30)),     # the object
                   (_texture(2), -0.5, None)])                  # the static background, farther
    rng = np.random.default_rng(0)
    R = 1e-3 * rng.normal(size=L0.shape)
    R[..., 12:28, 14:30, :] += 1.0             # the object changed in every view
    R[..., 8:32, 12:14, :] += 0.4              # a band 2 px wide along its side, above the rim level,
    L_tau = R.copy()
    L_tau[..., 8:32, 12:14, :] *= 5            # mostly explained by the camera motion (as an edge's): no seed
    truth = np.zeros((40, 40), bool)
    truth[12:28, 14:30] = True
    plain = consistent_mask(R, L_tau, (1, 1, 2, 2), support=(2, 2))
    assert plain.mask[8:32, 12:14].mean() > 0.9                  # the band joins the object's region
    checked = consistent_mask(R, L_tau, (1, 1, 2, 2), support=(2, 2), L0=L0)
    # peeled: the background's disparity in L0 and L0 + R (but where the 3 × 3 window reaches the object's side)
    assert not checked.mask[:, :13].any() and checked.mask[8:32, 12:14].mean() < 0.5
    assert precision_recall(checked.mask, truth)["recall"] > 0.95
    assert precision_recall(checked.mask, truth)["precision"] > precision_recall(plain.mask, truth)["precision"] + 0.1
    with pytest.raises(ValueError, match="L0"):
        consistent_mask(R, L_tau, (1, 1, 2, 2), L0=L0[:, :, :4])


@pytest.fixture(scope="module")
def pair():
    """The quick apparent-motion scene (64×64, 0.4 px camera motion), and the same scene without the object."""
    from lfkernels.eval.apparent_motion import _make_case, _scene_cases

    spec = _scene_cases(True)[0]
    case, _ = _make_case(spec)
    still = synth.make_scene("moving-object", case.twist, shape=spec["shape"], seed=spec["seed"],
                             object_velocity=(0.0, 0.0, 0.0), supersample=spec["supersample"])
    return case, still


def test_consistent_rule_on_numpy(pair):
    case, still = pair
    res = {m: detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", method=m) for m in MASK_METHODS}
    scores = {m: precision_recall(r.mask, case.change_mask) for m, r in res.items()}
    assert scores["consistent"]["recall"] >= 0.9 and scores["consistent"]["f1"] >= 0.9
    assert scores["consistent"]["f1"] > scores["support"]["f1"] > scores["linear"]["f1"]
    assert res["consistent"].support == res["support"].support == (2, 2)
    # Nothing moved: the occlusion edges of the still object are all that is flagged, fewer than by the support rule
    flagged = {m: int(detect_change(still.L0, still.L1, still.intrinsics, backend="numpy", method=m).mask.sum())
               for m in ("support", "consistent")}
    assert flagged["consistent"] < flagged["support"] and flagged["consistent"] < 0.05 * still.change_mask.size


def test_consistent_rule_flags_nothing_on_a_static_plane():
    case = synth.make_scene("plane", (0.002, -0.001, 0.003, 0.002, -0.003, 0.002), shape=(9, 9, 48, 48),
                            supersample=1)
    assert not detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", method="consistent").mask.any()


@pytest.mark.parametrize("name", KERNEL_BACKENDS)
def test_every_method_on_the_kernel_backends(pair, name):
    """Each rule through the pipeline on a kernel backend gives numpy's mask (to a few float32 border pixels)."""
    case, _ = pair
    for m in MASK_METHODS:
        ref = detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", method=m)
        got = detect_change(case.L0, case.L1, case.intrinsics, backend=name, method=m)
        assert np.sum(ref.mask != got.mask) <= 3, m
        assert np.allclose(got.score, ref.score, rtol=1e-3, atol=1e-3 * float(ref.score.max()))


def test_consistent_rule_leaves_out_black_pixels(pair):
    """Pixels that record no light in some view (vignetting) are never flagged, however much they change."""
    case, _ = pair
    L0, L1 = case.L0.copy(), case.L1.copy()
    L0[:3, :, 40:64, 40:64] = 0.0          # black in three view rows of L0 only: a change, were it not invalid
    res = detect_change(L0, L1, case.intrinsics, twist=case.twist, backend="numpy", method="consistent")
    assert not res.mask[40:64, 40:64].any() and not res.score[40:64, 40:64].any()
    plain = detect_change(L0, L1, case.intrinsics, twist=case.twist, backend="numpy", method="support")
    assert plain.mask[40:62, 40:62].any()  # the other rules see the blackened corner as changed
    R = _field(1.0)
    with pytest.raises(ValueError, match="valid"):
        consistent_mask(R, R, (1, 1, 2, 2), valid=np.ones((4, 4), bool))


def test_change_is_of_l0s_rays_traced_before_and_after_the_objects_move():
    """The ground truth of a moving camera's pair: L0's rays held fixed in the world (the virtually static camera),
    not L1's own rays, which see the object's second position where the camera's motion put it in L1's image."""
    tw = (0.01, 0.0, 0.0, 0.0, 0.0, 0.0)     # a few samples of image motion
    case = synth.make_scene("two-layers", tw, shape=SMALL, supersample=1)
    moving = [i for i, pl in enumerate(case.scene.planes) if pl.moving]
    I = (np.eye(3), np.zeros(3))
    lab0 = synth.render_labels(case.scene, case.intrinsics, SMALL, I, 0.0)
    lab01 = synth.render_labels(case.scene, case.intrinsics, SMALL, I, 1.0)
    assert np.array_equal(case.change, np.isin(lab0, moving) | np.isin(lab01, moving))
    lab1 = synth.render_labels(case.scene, case.intrinsics, SMALL, pose_from_twist(np.asarray(tw)), 1.0)
    assert not np.array_equal(case.change, np.isin(lab0, moving) | np.isin(lab1, moving))
    seq = synth.render_sequence("two-layers", 2, shape=SMALL, supersample=1)
    lab = synth.render_labels(seq.scene, seq.intrinsics, SMALL, seq.poses[0], 0.0)
    lab_next = synth.render_labels(seq.scene, seq.intrinsics, SMALL, seq.poses[0], 1.0)
    assert np.array_equal(seq.changes[0], np.isin(lab, moving) | np.isin(lab_next, moving))


@pytest.fixture(scope="module")
def large_motion():
    """A change scene with a 2 px camera motion (as the change-masks evaluation renders it, 96×96, no
    supersampling), detected with one refinement pass on numpy."""
    from lfkernels.eval.change_masks import _scaled_case

    d = np.array([0.6, -0.3, 0.2, 0.5, -0.4, 0.3])
    case = _scaled_case("two-layers", 0, 2.0, d / np.linalg.norm(d), (9, 9, 96, 96), 1, 1, (0.007, 0.0, 0.0))
    return case, detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", refine=1)


def test_refined_consistent_mask_is_built_on_the_compensated_difference(large_motion):
    """After a refinement pass the rule scores the motion-compensated difference: it equals the reference
    resampling's, and its mask beats the same rule on the first-order residual (whose filters blur a rim)."""
    from lfkernels.geometry import half_pose, invert, pose_from_twist
    from lfkernels.pipeline import COMPENSATED_SUPPORT
    from lfkernels.reference.resample import resample

    case, chg = large_motion
    assert chg.estimate.refined == 1 and chg.support == COMPENSATED_SUPPORT
    H = half_pose(pose_from_twist(chg.twist))
    want = resample(resample(case.L1, case.intrinsics, invert(H)) - resample(case.L0, case.intrinsics, H),
                    case.intrinsics, invert(H))
    assert np.allclose(chg.compensated, want, atol=1e-12)
    on_residual = consistent_mask(chg.residual, chg.L_tau, chg.margin, support=(2, 2))
    got, old = precision_recall(chg.mask, case.change_mask), precision_recall(on_residual.mask, case.change_mask)
    assert got["f1"] >= 0.85 and got["precision"] > old["precision"] + 0.2 and got["f1"] > old["f1"] + 0.1  # 0.90, 0.75
    assert detect_change(case.L0, case.L1, case.intrinsics, backend="numpy").compensated is None   # no pass: R


def test_depth_check_drops_the_occlusion_edge_next_to_the_object():
    """three-layers at 0.2 px (no pass: the residual rule): the static occlusion edge along the object's side joined
    its region; the depth check of ``detect_change`` peels it (F1 0.86 → 0.91, precision 0.76 → 0.85 here)."""
    from lfkernels.eval.change_masks import _scaled_case
    from lfkernels.pipeline import _black

    d = np.array([0.6, -0.3, 0.2, 0.5, -0.4, 0.3])
    case = _scaled_case("three-layers", 0, 0.2, d / np.linalg.norm(d), (9, 9, 96, 96), 1, 1, (0.007, 0.0, 0.0))
    chg = detect_change(case.L0, case.L1, case.intrinsics, backend="numpy")
    valid = ~_black((case.L0, case.L1), chg.margin)
    old = consistent_mask(chg.residual, chg.L_tau, chg.margin, support=chg.support, valid=valid)
    got, was = precision_recall(chg.mask, case.change_mask), precision_recall(old.mask, case.change_mask)
    assert got["f1"] >= 0.9 and got["recall"] >= 0.95
    assert got["precision"] > was["precision"] + 0.05 and got["f1"] > was["f1"] + 0.03
    assert not (chg.mask & ~old.mask).any()     # no grow step without a pass: the check only removes


@pytest.mark.parametrize("name", KERNEL_BACKENDS)
def test_compensated_difference_on_the_kernel_backends(large_motion, name):
    case, ref = large_motion
    got = detect_change(case.L0, case.L1, case.intrinsics, twist=ref.twist, backend=name, refine=1)
    again = detect_change(case.L0, case.L1, case.intrinsics, twist=ref.twist, backend="numpy", refine=1)
    assert np.allclose(got.compensated, again.compensated, atol=2e-4 * float(np.abs(again.compensated).max()))
    assert np.sum(got.mask != again.mask) <= 3


def test_compensated_quantile_tolerates_one_row_or_column_of_views():
    from lfkernels.pipeline import compensated_quantile

    assert compensated_quantile((2, 2, 2, 2), (9, 9, 96, 96)) == pytest.approx(5.5 / 24)     # 5 × 5 used views
    assert compensated_quantile((2, 2, 2, 2), (7, 7, 40, 40)) == pytest.approx(3.5 / 8)
    assert compensated_quantile((2, 1, 2, 2), (9, 3, 40, 40)) == 0.5      # one column of views: the median
    assert compensated_quantile((2, 2, 2, 2), (5, 5, 40, 40)) == 0.5


def test_the_compensated_quantile_keeps_the_ring_the_parallax_moves_off():
    """A square changed in every used view, moved by its parallax (1.25 px per view, rounded): a pixel one sample
    inside its top edge is off it in the outermost row of views (5 of 25). The first-order rule's q = 0.1 scores it
    as background; the compensated difference's quantile keeps it, and a pixel outside the square stays out."""
    from lfkernels.pipeline import compensated_quantile
    from lfkernels.reference.residual import view_quantile

    T = S = 9
    R = np.zeros((T, S, 40, 40, 1))
    for t in range(T):
        for s in range(S):
            dv, du = int(np.floor(1.25 * (t - 4) + 0.5)), int(np.floor(1.25 * (s - 4) + 0.5))
            R[t, s, 15 + dv:25 + dv, 15 + du:25 + du] = 1.0
    margin = (2, 2, 2, 2)
    q = compensated_quantile(margin, R.shape)
    ring, inside, outside = (16, 20), (20, 20), (13, 20)
    assert view_quantile(R, 0.1, margin)[ring] == 0.0 and view_quantile(R, 0.1, margin)[inside] == 1.0
    assert view_quantile(R, q, margin)[ring] == 1.0 and view_quantile(R, q, margin)[outside] == 0.0
