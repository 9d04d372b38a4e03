"""Stage 3: normal equations (28 accumulators) and the conditioned 6×6 solve."""

import numpy as np
import pytest

from lfkernels.reference import normal_equations, pack, solve, unpack


def system(n=500, seed=0, scale=(1, 1, 1, 100, 100, 100)):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, 6)) * np.asarray(scale, float)
    x = rng.normal(size=6) / np.asarray(scale, float)
    return A, x, A @ x


def test_accumulators_match_explicit_products():
    A, x, b = system()
    w = np.random.default_rng(1).random(b.shape)
    ne = normal_equations(A, b, w)
    assert np.allclose(ne.M, A.T @ (w[:, None] * A))
    assert np.allclose(ne.r, A.T @ (w * b))
    assert ne.E == pytest.approx(np.sum(w * b * b))
    assert ne.n == 500 and ne.sum_w == pytest.approx(w.sum())
    # columns in, same sums; a use-mask is the same as a zero weight
    cols = [A[:, k] for k in range(6)]
    assert np.allclose(normal_equations(cols, b, w).M, ne.M)
    use = np.arange(500) % 3 != 0
    assert np.allclose(normal_equations(A, b, use=use).M, normal_equations(A, b, use.astype(float)).M)
    # the cost identity Σ w (b - a·x)² = E - 2 x·r + xᵀ M x
    y = x + 0.01
    assert ne.cost(y) == pytest.approx(np.sum(w * (b - A @ y) ** 2), rel=1e-9)


def test_pack_unpack_round_trip_is_28_values():
    A, x, b = system()
    ne = normal_equations(A, b)
    acc = pack(ne)
    assert acc.shape == (28,)
    back = unpack(acc, ne.n, ne.sum_w)
    assert np.array_equal(back.M, ne.M) and np.array_equal(back.r, ne.r) and back.E == ne.E
    with pytest.raises(ValueError, match="28"):
        unpack(acc[:27])


def test_solve_recovers_an_exact_system_with_mixed_units():
    A, x, b = system(scale=(1, 1, 1, 1000, 1000, 1000))
    sol = solve(normal_equations(A, b))
    assert sol.ok and sol.reason == ""
    assert np.allclose(sol.twist, x, rtol=1e-9)
    # equilibration: the condition number does not see the 1000× unit change of the last three columns
    assert sol.condition < 10
    assert np.all(np.diff(sol.eigenvalues) >= 0)


def test_sum_of_partial_systems_is_the_whole_system():
    A, x, b = system()
    parts = [normal_equations(A[k::4], b[k::4]) for k in range(4)]
    total = parts[0] + parts[1] + parts[2] + parts[3]
    assert np.allclose(total.M, normal_equations(A, b).M) and total.n == 500


def test_zero_column_is_refused_with_its_name():
    A, x, b = system()
    A[:, 0] = 0.0  # no gradient supports q_x (a light field one view wide along s)
    sol = solve(normal_equations(A, b))
    assert not sol.ok and "q_x" in sol.reason and np.all(np.isnan(sol.twist))


def test_ill_conditioned_system_is_flagged():
    A, x, b = system()
    A[:, 5] = A[:, 4] + 1e-7 * A[:, 3]  # two motion components indistinguishable
    sol = solve(normal_equations(A, A @ x))
    assert not sol.ok and "ill-conditioned" in sol.reason and sol.condition > 1e8
    assert np.all(np.isnan(sol.twist))
    # without the condition check, Cholesky itself must fail cleanly or solve — never raise
    relaxed = solve(normal_equations(A, A @ x), max_condition=np.inf)
    assert relaxed.ok or "positive definite" in relaxed.reason


def test_too_few_rays_and_non_finite_input_are_refused():
    A, x, b = system(n=5)
    assert "only 5 rays" in solve(normal_equations(A, b)).reason
    A, x, b = system()
    b[3] = np.nan
    assert "non-finite" in solve(normal_equations(A, b)).reason


def test_shape_errors_name_the_argument():
    A, x, b = system()
    with pytest.raises(ValueError, match="A: expected shape"):
        normal_equations(A[:, :5], b)
    with pytest.raises(ValueError, match="w: expected"):
        normal_equations(A, b, np.ones(3))


def test_solve_many_is_solve_of_each():
    # Batched LAPACK calls run the same routine per matrix: results bit-identical to solve(), the
    # refused systems with solve()'s reasons.
    from lfkernels.reference.normal import NormalEquations, solve_many

    rng = np.random.default_rng(0)
    nes = []
    for _ in range(12):
        A = rng.normal(size=(200, 6)) * rng.uniform(0.1, 10, 6)
        nes.append(normal_equations(A, rng.normal(size=200), rng.uniform(0, 1, 200)))
    nes.append(normal_equations(np.zeros((10, 6)), np.ones(10)))                 # no gradient
    A = rng.normal(size=(200, 6))
    A[:, 5] = A[:, 4] * (1 + 1e-9)
    nes.append(normal_equations(A, rng.normal(size=200)))                        # ill-conditioned
    nes.append(NormalEquations(np.full((6, 6), np.nan), np.zeros(6), 0.0, 100, 1.0))
    nes.append(normal_equations(rng.normal(size=(3, 6)), rng.normal(size=3)))   # too few rays
    one, many = [solve(ne) for ne in nes], solve_many(nes)
    assert [s.ok for s in many] == [True] * 12 + [False] * 4
    for a, b in zip(one, many):
        assert (a.ok, a.reason) == (b.ok, b.reason)
        assert np.array_equal(a.twist, b.twist, equal_nan=True)
        assert np.array_equal(a.eigenvalues, b.eigenvalues, equal_nan=True)
    assert solve_many([]) == []


def test_unpack_many_is_unpack_of_each_row():
    from lfkernels.reference.normal import unpack, unpack_many

    accs = np.random.default_rng(1).normal(size=(5, 28))
    for a, b in zip(unpack_many(accs, 40, 40.0), [unpack(x, 40, 40.0) for x in accs]):
        assert np.array_equal(a.M, b.M) and np.array_equal(a.r, b.r)
        assert (a.E, a.n, a.sum_w) == (b.E, b.n, b.sum_w)
    with pytest.raises(ValueError, match="accs"):
        unpack_many(accs[:, :27])
