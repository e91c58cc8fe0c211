"""matching.py against oracles: brute force, scipy, and hypothesis-drawn instances."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linear_sum_assignment

from matching import METHODS, matching_cost, min_cost_matching


def brute_force_total(cost):
    n, k = cost.shape
    best = np.inf
    for rows in itertools.permutations(range(n), k):
        best = min(best, cost[list(rows), np.arange(k)].sum())
    return best


def scipy_total(cost):
    r, c = linear_sum_assignment(cost)
    return cost[r, c].sum()


def assert_valid_optimal(cost, rows, expected_total):
    n, k = cost.shape
    assert rows.shape == (k,)
    assert rows.dtype.kind == "i"
    assert len(set(rows.tolist())) == k, "rows must be distinct"
    assert ((0 <= rows) & (rows < n)).all()
    total = matching_cost(cost, rows)
    assert np.isfinite(total)
    assert total == pytest.approx(expected_total, rel=1e-9, abs=1e-9)


def random_instances(seed=0):
    rng = np.random.default_rng(seed)
    for n, k in [(1, 1), (5, 5), (8, 3), (40, 40), (200, 10), (300, 50), (1000, 50)]:
        yield "uniform", rng.uniform(0, 1, (n, k))
        yield "negative", rng.uniform(-5, 5, (n, k))
        yield "integer_ties", rng.integers(0, 3, (n, k)).astype(float)
        base = rng.uniform(0, 1, (max(1, n // 4), k))
        dup = np.concatenate([base] * 5)[:n] if n >= k else None
        if dup is not None and dup.shape[0] >= k:
            yield "duplicated_rows", dup  # the pool is padded with duplicates early in training
        c = rng.uniform(0, 10, (n, k))
        mask = rng.uniform(size=(n, k)) < 0.3
        # keep an identity-like feasible matching so the instance stays feasible
        mask[np.arange(k), np.arange(k)] = False
        c[mask] = np.inf
        yield "with_inf", c


@pytest.mark.parametrize("method", METHODS)
def test_brute_force_tiny(method):
    rng = np.random.default_rng(1)
    for _ in range(60):
        n = int(rng.integers(1, 6))
        k = int(rng.integers(1, n + 1))
        cost = rng.normal(size=(n, k)).round(int(rng.integers(0, 3)))
        rows = min_cost_matching(cost, method=method)
        assert_valid_optimal(cost, rows, brute_force_total(cost))


@pytest.mark.parametrize("method", METHODS)
def test_against_scipy_many(method):
    count = 0
    for seed in range(4):
        for kind, cost in random_instances(seed):
            rows = min_cost_matching(cost, method=method)
            assert_valid_optimal(cost, rows, scipy_total(cost))
            count += 1
    assert count > 100


def test_methods_agree_on_training_shape():
    rng = np.random.default_rng(7)
    cost = rng.uniform(0, 1, (1000, 50))
    a = min_cost_matching(cost, "mcmf")
    b = min_cost_matching(cost, "scipy")
    assert matching_cost(cost, a) == pytest.approx(matching_cost(cost, b), rel=1e-12)


def test_mcmf_beats_greedy_when_greedy_is_wrong():
    # greedy (each column takes its cheapest row) picks row 0 twice; the optimum must not
    cost = np.array([[0.0, 0.1], [1.0, 5.0]])
    rows = min_cost_matching(cost, "mcmf")
    assert rows.tolist() == [1, 0]
    assert matching_cost(cost, rows) == pytest.approx(1.1)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(1, 7).flatmap(
        lambda k: st.integers(k, 12).flatmap(
            lambda n: arrays(
                np.float64,
                (n, k),
                elements=st.one_of(
                    st.floats(-100, 100, allow_nan=False, allow_infinity=False),
                    st.sampled_from([0.0, 1.0, np.inf]),
                ),
            )
        )
    )
)
def test_hypothesis_matches_scipy(cost):
    try:
        r, c = linear_sum_assignment(cost)
        expected = cost[r, c].sum()
        feasible = np.isfinite(expected)
    except ValueError:
        feasible = False
    for method in METHODS:
        if feasible:
            rows = min_cost_matching(cost, method=method)
            assert_valid_optimal(cost, rows, expected)
        else:
            with pytest.raises(ValueError, match="no feasible complete matching"):
                min_cost_matching(cost, method=method)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    "cost, match",
    [
        (np.array([[np.nan, 1.0], [0.0, 1.0]]), "NaN"),
        (np.ones((2, 3)), r"N=2 < K=3"),
        (np.ones(4), "2-D"),
        (np.ones((2, 2, 2)), "2-D"),
        (np.ones((0, 3)), "at least one row"),
        (np.ones((3, 0)), "at least one row"),
        (np.array([[np.inf, 1.0], [np.inf, 2.0]]), "no feasible complete matching"),
        (np.array([[1.0, 1.0], [np.inf, np.inf], [np.inf, np.inf]]), "no feasible complete matching"),
        (np.array([[-np.inf, 1.0], [0.0, 1.0]]), "-inf"),
    ],
)
def test_bad_input(method, cost, match):
    with pytest.raises(ValueError, match=match):
        min_cost_matching(cost, method=method)


def test_unknown_method():
    with pytest.raises(ValueError, match="unknown matching method 'hungarian'.*mcmf, scipy"):
        min_cost_matching(np.ones((2, 2)), method="hungarian")
