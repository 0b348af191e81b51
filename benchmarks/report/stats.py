"""Aggregate statistics of the leaderboard: IQM, stratified bootstrap CIs, probability of improvement.

The definitions follow rliable (Agarwal et al., "Deep RL at the Edge of the Statistical
Precipice", NeurIPS 2021), computed with numpy/scipy (rliable itself needs ``pandas<3``):

* **IQM**, the interquartile mean: the mean of the middle 50 % of the runs,
  ``scipy.stats.trim_mean(x, 0.25)`` over all runs of all tasks pooled (``floor(n / 4)`` runs
  cut at each end).
* **Stratified bootstrap CI**: each replicate resamples the runs *within* each task (the strata)
  with replacement, pools them and computes the statistic; the interval is the replicates'
  ``[alpha/2, 1 - alpha/2]`` percentiles (the percentile bootstrap, rliable's default).
* **Probability of improvement** ``P(X > Y)``: per task, the fraction of run pairs ``(x_i, y_j)``
  with ``x_i > y_j``, ties counting 1/2 (the Mann-Whitney U statistic over ``n m``), averaged over
  the tasks.
* **Normalised score**: ``(R - R_random) / (R_oracle - R_random)``: random 0, oracle 1 (not
  clipped: an agent above the oracle scores above 1).
* **Paired difference** (:func:`paired_difference`): where two agents were evaluated on the same
  episodes, the mean over episode pairs of their return difference, with a percentile bootstrap
  CI that resamples the pairs within each stratum (the seed index).

Every random draw comes from a ``numpy.random.Generator`` made from the caller's seed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as _scipy_stats

Scores = Mapping[str, Sequence[float] | np.ndarray] | Sequence[Sequence[float] | np.ndarray]
"""Runs per task: ``{task: [run scores]}`` or a list of per-task lists (tasks may differ in run count)."""


def _strata(scores: Scores | Sequence[float] | np.ndarray) -> list[np.ndarray]:
    if isinstance(scores, Mapping):
        groups = [np.asarray(v, dtype=float).reshape(-1) for v in scores.values()]
    else:
        arr = list(scores)
        if arr and np.ndim(arr[0]) == 0:  # a flat list: one task
            groups = [np.asarray(arr, dtype=float)]
        else:
            groups = [np.asarray(v, dtype=float).reshape(-1) for v in arr]
    groups = [g for g in groups if g.size]
    if not groups:
        raise ValueError("no scores: every task is empty")
    return groups


def iqm(scores: Scores | Sequence[float] | np.ndarray) -> float:
    """Interquartile mean of all runs pooled: ``trim_mean(x, 0.25)``.

    Args:
        scores: a flat list of runs, or runs per task.

    Returns:
        The mean of the runs left after cutting ``floor(n / 4)`` from each end of the sorted runs.
    """
    pooled = np.concatenate(_strata(scores))
    return float(_scipy_stats.trim_mean(pooled, 0.25))


def mean(scores: Scores | Sequence[float] | np.ndarray) -> float:
    """Mean of all runs pooled."""
    return float(np.mean(np.concatenate(_strata(scores))))


def _resample(groups: list[np.ndarray], reps: int, rng: np.random.Generator) -> np.ndarray:
    """``(reps, N)``: each row draws every task's runs with replacement from that task (strata), pooled."""
    return np.concatenate([g[rng.integers(0, g.size, size=(reps, g.size))] for g in groups], axis=1)


def _percentiles(values: np.ndarray, confidence: float, axis: int | None = None) -> tuple[Any, Any]:
    alpha = 1.0 - confidence
    low, high = np.percentile(values, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=axis)
    return low, high


def stratified_bootstrap_ci(
    scores: Scores | Sequence[float] | np.ndarray,
    statistic: Callable[[list[np.ndarray]], float] | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``statistic``, resampling runs within each task.

    Args:
        scores: runs per task (a flat list is one task).
        statistic: maps the resampled strata (one array per task) to a number; default the IQM
            of the pooled runs (computed for all replicates at once).
        reps: bootstrap replicates.
        confidence: the interval's coverage (0.95: the 2.5th and 97.5th percentiles).
        seed: seeds the resampling.

    Returns:
        ``(low, high)``.
    """
    if reps < 1 or not 0 < confidence < 1:
        raise ValueError(f"need reps >= 1 and 0 < confidence < 1, got {reps}, {confidence}")
    groups = _strata(scores)
    rng = np.random.default_rng(seed)
    if statistic is None:
        values = _scipy_stats.trim_mean(_resample(groups, reps, rng), 0.25, axis=1)
    else:
        values = np.array([statistic([g[rng.integers(0, g.size, size=g.size)] for g in groups]) for _ in range(reps)])
    low, high = _percentiles(values, confidence)
    return float(low), float(high)


def probability_of_improvement(x: Scores | Sequence[float], y: Scores | Sequence[float]) -> float:
    """``P(X > Y)``: per task the fraction of run pairs where X beats Y (ties 1/2), averaged over tasks.

    Args:
        x: runs per task of algorithm X (same tasks, in the same order, as ``y``).
        y: runs per task of algorithm Y.

    Returns:
        A probability in [0, 1]; 0.5 means neither is better.
    """
    gx, gy = _strata(x), _strata(y)
    if len(gx) != len(gy):
        raise ValueError(f"x has {len(gx)} tasks and y {len(gy)}: compare on the same tasks")
    return float(np.mean([_pair_win_rate(a, b) for a, b in zip(gx, gy, strict=True)]))


def _pair_win_rate(a: np.ndarray, b: np.ndarray) -> float:
    diff = a[:, None] - b[None, :]
    return float((np.sum(diff > 0) + 0.5 * np.sum(diff == 0)) / diff.size)


def probability_of_improvement_ci(
    x: Scores | Sequence[float],
    y: Scores | Sequence[float],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified bootstrap CI of :func:`probability_of_improvement` (both sides resampled per task)."""
    gx, gy = _strata(x), _strata(y)
    if len(gx) != len(gy):
        raise ValueError(f"x has {len(gx)} tasks and y {len(gy)}: compare on the same tasks")
    rng = np.random.default_rng(seed)
    per_task = []
    for a, b in zip(gx, gy, strict=True):
        ra = a[rng.integers(0, a.size, size=(reps, a.size))]
        rb = b[rng.integers(0, b.size, size=(reps, b.size))]
        diff = ra[:, :, None] - rb[:, None, :]
        per_task.append(((diff > 0).sum(axis=(1, 2)) + 0.5 * (diff == 0).sum(axis=(1, 2))) / (a.size * b.size))
    low, high = _percentiles(np.mean(per_task, axis=0), confidence)
    return float(low), float(high)


def paired_difference(
    differences: Scores | Sequence[float],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, tuple[float, float]]:
    """The mean of paired differences and its stratified percentile bootstrap CI.

    Each replicate draws, within every stratum, as many pairs as it holds, with replacement, pools
    them and takes the mean (rliable's stratified bootstrap with the mean as its statistic). With
    the benchmark's strata, the seed indices, the interval says how precisely the evaluation
    episodes measure the difference between these trained agents; it does not resample the
    trainings themselves.

    Args:
        differences: per stratum, the differences of its pairs (``x_i - y_i``); a flat list is one stratum.
        reps: bootstrap replicates.
        confidence: the interval's coverage.
        seed: seeds the resampling.

    Returns:
        ``(mean, (low, high))``: the mean over all pairs pooled and its interval.
    """
    if reps < 1 or not 0 < confidence < 1:
        raise ValueError(f"need reps >= 1 and 0 < confidence < 1, got {reps}, {confidence}")
    groups = _strata(differences)
    replicates = _resample(groups, reps, np.random.default_rng(seed)).mean(axis=1)
    low, high = _percentiles(replicates, confidence)
    return mean(groups), (float(low), float(high))


def normalized_score(value: float, random_score: float, oracle_score: float) -> float | None:
    """``(value - random) / (oracle - random)``; ``None`` when the references coincide (no scale)."""
    span = oracle_score - random_score
    if not np.isfinite(span) or abs(span) < 1e-12:
        return None
    return float((value - random_score) / span)


def performance_profile(scores: Scores | Sequence[float], thresholds: Sequence[float] | np.ndarray) -> np.ndarray:
    """Fraction of runs (all tasks pooled) scoring above each threshold (rliable's score distribution)."""
    pooled = np.concatenate(_strata(scores))
    tau = np.asarray(thresholds, dtype=float)
    return (pooled[None, :] > tau[:, None]).mean(axis=1)


def performance_profile_ci(
    scores: Scores | Sequence[float],
    thresholds: Sequence[float] | np.ndarray,
    reps: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise stratified bootstrap CI of :func:`performance_profile`."""
    tau = np.asarray(thresholds, dtype=float)
    pooled = _resample(_strata(scores), reps, np.random.default_rng(seed))  # (reps, N)
    values = (pooled[:, None, :] > tau[None, :, None]).mean(axis=2)  # (reps, thresholds)
    low, high = _percentiles(values, confidence, axis=0)
    return np.asarray(low), np.asarray(high)


def summarize(values: Sequence[float | None], reps: int = 2000, seed: int = 0, with_ci: bool = True) -> dict[str, Any]:
    """The aggregate block of one metric over seeds: n, mean, std, IQM, its 95 % CI, median, min, max.

    Missing values (``None``, NaN: e.g. an on-class rate of a seed that cut no slice) are left out
    and counted in ``n_missing``.

    Args:
        values: one value per seed.
        reps: bootstrap replicates of the IQM's CI.
        seed: seeds the bootstrap.
        with_ci: compute the CI (skip for bookkeeping figures such as wall time).

    Returns:
        A JSON-ready dict; ``std`` is the sample standard deviation (``ddof=1``; 0 for one seed).
    """
    arr = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    out: dict[str, Any] = {"n": int(arr.size), "n_missing": int(len(values) - arr.size)}
    if arr.size == 0:
        out.update(mean=None, std=None, iqm=None, median=None, min=None, max=None)
        if with_ci:
            out["iqm_ci95"] = None
        return out
    out.update(
        mean=float(arr.mean()),
        std=float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
        iqm=iqm(arr),
        median=float(np.median(arr)),
        min=float(arr.min()),
        max=float(arr.max()),
    )
    if with_ci:
        out["iqm_ci95"] = list(stratified_bootstrap_ci(arr, reps=reps, seed=seed))
    return out
