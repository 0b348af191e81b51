"""benchmarks.report.stats against values computed by hand (IQM, bootstrap CIs, probability of improvement)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from benchmarks.report import stats


def test_iqm_cuts_a_quarter_of_the_runs_at_each_end() -> None:
    # 8 runs: floor(8/4) = 2 cut at each end -> mean(3, 4, 5, 6) = 4.5.
    assert stats.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    # 5 runs: 1 cut at each end of [1, 2, 3, 10, 100] -> mean(2, 3, 10) = 5.
    assert stats.iqm([10, 1, 3, 2, 100]) == pytest.approx(5.0)
    # 3 runs: nothing cut -> the mean.
    assert stats.iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)
    # Tasks are pooled: [0, 1] and [2, 3, 4, 5, 6, 7] -> 8 runs -> mean(2, 3, 4, 5) = 3.5.
    assert stats.iqm({"a": [0, 1], "b": [2, 3, 4, 5, 6, 7]}) == pytest.approx(3.5)


def test_bootstrap_ci_matches_the_exact_bootstrap_distribution() -> None:
    # Two runs {0, 1}: the resamples (0,0), (0,1), (1,0), (1,1) have IQM (= mean, nothing is cut)
    # 0, 0.5, 0.5, 1 with probabilities 1/4, 1/2, 1/4: the 2.5th percentile is 0, the 97.5th is 1.
    low, high = stats.stratified_bootstrap_ci([0.0, 1.0], reps=4000, seed=1)
    assert (low, high) == (0.0, 1.0)
    # Three runs {0, 3, 6}, statistic the mean: the 27 equally likely resamples have means
    # 0, 1, ..., 6; P(mean = 0) = P(mean = 6) = 1/27 = 0.037 > 0.025, so the exact 2.5th and 97.5th
    # percentiles are 0 and 6 (20000 replicates draw about 741 +- 27 zeros, far above the 500th).
    means = [np.mean(s) for s in itertools.product([0.0, 3.0, 6.0], repeat=3)]
    assert np.mean(np.array(means) == 0.0) == pytest.approx(1 / 27)
    low, high = stats.stratified_bootstrap_ci([0.0, 3.0, 6.0], statistic=lambda g: float(np.mean(g[0])), reps=20000)
    assert low == 0.0 and high == 6.0
    # A constant sample has a zero-width interval.
    assert stats.stratified_bootstrap_ci([2.5] * 5, reps=100) == (2.5, 2.5)


def test_bootstrap_resamples_within_tasks_only() -> None:
    # Task a is always [0, 0], task b always [10, 10]: a stratified resample always pools
    # [0, 0, 10, 10] (IQM 5); resampling the pooled runs instead would often draw four 0s or 10s.
    assert stats.stratified_bootstrap_ci({"a": [0, 0], "b": [10, 10]}, reps=500, seed=3) == (5.0, 5.0)


def test_bootstrap_is_seeded() -> None:
    x = [0.3, 1.2, 0.7, 2.2, 1.9]
    assert stats.stratified_bootstrap_ci(x, seed=7) == stats.stratified_bootstrap_ci(x, seed=7)
    assert stats.stratified_bootstrap_ci(x, seed=7) != stats.stratified_bootstrap_ci(x, seed=8)


def test_probability_of_improvement_counts_pairs_ties_half() -> None:
    # x = [1, 2, 3], y = [2, 2, 0]: pairs (x > y) are (1,0), (2,0), (3,2), (3,2), (3,0) = 5 wins
    # and (2,2), (2,2) = 2 ties: (5 + 2 * 0.5) / 9 = 6 / 9.
    assert stats.probability_of_improvement([1, 2, 3], [2, 2, 0]) == pytest.approx(6 / 9)
    assert stats.probability_of_improvement([2, 2, 0], [1, 2, 3]) == pytest.approx(3 / 9)
    # Averaged over tasks: task 1 as above (2/3), task 2 x always wins (1) -> 5/6.
    assert stats.probability_of_improvement([[1, 2, 3], [5, 6]], [[2, 2, 0], [1]]) == pytest.approx(5 / 6)
    low, high = stats.probability_of_improvement_ci([5, 6, 7], [1, 2], reps=200)
    assert (low, high) == (1.0, 1.0)
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement([[1], [2]], [[1]])


def test_normalized_score_and_summary() -> None:
    assert stats.normalized_score(3.0, random_score=1.0, oracle_score=5.0) == pytest.approx(0.5)
    assert stats.normalized_score(1.0, 1.0, 5.0) == 0.0 and stats.normalized_score(5.0, 1.0, 5.0) == 1.0
    assert stats.normalized_score(2.0, 1.0, 1.0) is None
    assert stats.normalized_score(6.0, 1.0, 5.0) == pytest.approx(1.25)  # above the oracle: not clipped
    summary = stats.summarize([4.0, None, 1.0, 2.0, float("nan"), 3.0, 100.0], reps=200)
    assert summary["n"] == 5 and summary["n_missing"] == 2
    assert summary["mean"] == pytest.approx(22.0)
    assert summary["std"] == pytest.approx(np.std([4, 1, 2, 3, 100], ddof=1))
    assert summary["iqm"] == pytest.approx(3.0)  # [1, 2, 3, 4, 100] -> mean(2, 3, 4)
    assert summary["median"] == 3.0 and summary["min"] == 1.0 and summary["max"] == 100.0
    low, high = summary["iqm_ci95"]
    assert 1.0 <= low <= 3.0 <= high <= 100.0
    empty = stats.summarize([None, None])
    assert empty["n"] == 0 and empty["mean"] is None and empty["iqm_ci95"] is None


def test_paired_difference_is_the_mean_difference_with_a_seeded_stratified_ci() -> None:
    # Two seeds' pairs: differences [1, 2, 3] and [5, 9]: the mean over the 5 pairs is 20 / 5 = 4.
    mean, (low, high) = stats.paired_difference({"s0": [1.0, 2.0, 3.0], "s1": [5.0, 9.0]}, reps=3000, seed=4)
    assert mean == pytest.approx(4.0)
    # Each replicate keeps 3 pairs of seed 0 and 2 of seed 1: its mean lies in
    # [(3 * 1 + 2 * 5) / 5, (3 * 3 + 2 * 9) / 5] = [2.6, 5.4], tighter than any 5 of the pooled pairs ([1, 9]).
    assert 2.6 <= low < mean < high <= 5.4
    # Seeded: the same seed, the same interval; another seed, another one.
    again = stats.paired_difference({"s0": [1.0, 2.0, 3.0], "s1": [5.0, 9.0]}, reps=3000, seed=4)
    assert again == (mean, (low, high))
    noisy = np.random.default_rng(0).normal(size=(2, 30))
    assert stats.paired_difference(noisy, seed=5) == stats.paired_difference(noisy, seed=5)
    assert stats.paired_difference(noisy, seed=5)[1] != stats.paired_difference(noisy, seed=6)[1]
    # Stratified: seed a's pairs all differ by 0, seed b's all by 10: every replicate draws two of
    # each, so the interval is exactly [5, 5] (resampling the four pooled pairs would not be).
    assert stats.paired_difference([[0.0, 0.0], [10.0, 10.0]], reps=500, seed=1) == (5.0, (5.0, 5.0))
    # The exact bootstrap of one stratum {0, 1}: means 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4.
    assert stats.paired_difference([0.0, 1.0], reps=4000, seed=2) == (0.5, (0.0, 1.0))
    with pytest.raises(ValueError, match="reps"):
        stats.paired_difference([1.0], reps=0)


def test_performance_profile_fraction_above_threshold() -> None:
    curve = stats.performance_profile([0.1, 0.5, 0.9, 1.3], [0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(curve, [1.0, 0.5, 0.25, 0.0])  # "above" is strict: 0.5 is not above 0.5
    low, high = stats.performance_profile_ci([0.1, 0.5, 0.9, 1.3], [0.0, 2.0], reps=100)
    np.testing.assert_allclose(low, [1.0, 0.0])
    np.testing.assert_allclose(high, [1.0, 0.0])
