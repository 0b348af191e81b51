"""A run's report: ``OUT/leaderboard.json`` from its job records, then ``OUT/plots/*.png`` and ``OUT/leaderboard.html``."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarks.harness.spec import RunConfig, expand_jobs
from benchmarks.harness.store import ResultStore
from benchmarks.report import html, leaderboard, plots


@dataclass
class Report:
    """What :func:`publish_run` wrote."""

    leaderboard_path: Path
    html_path: Path
    plot_paths: list[Path] = field(default_factory=list)
    wall_time_s: float = 0.0


def publish(
    records: Sequence[Mapping[str, Any]],
    runs: Sequence[Mapping[str, Any]],
    out: str | Path,
    scale: str = "custom",
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
    paired_against: str = "naive",
) -> tuple[Path, list[Path], Path]:
    """Builds, validates and writes the leaderboard of ``records``, its plots and its page into ``out``.

    Args:
        records: job result records (``OUT/jobs/*.json``).
        runs: the run records (``OUT/runs/*.json``); those that made none of ``records`` are left out.
        out: the run's folder.
        scale, bootstrap_reps, bootstrap_seed, paired_against: as in
            :func:`benchmarks.report.leaderboard.build`.

    Returns:
        ``(leaderboard.json, the PNGs, leaderboard.html)``.
    """
    out = Path(out)
    board = leaderboard.build(
        records,
        runs=runs,
        scale=scale,
        bootstrap_reps=bootstrap_reps,
        bootstrap_seed=bootstrap_seed,
        paired_against=paired_against,
    )
    path = leaderboard.write(board, out / "leaderboard.json")
    plot_paths = plots.write_plots(board, out / "plots")
    html_path = html.write_page(board, out / "leaderboard.html", plot_paths)
    return path, plot_paths, html_path


def publish_run(config: RunConfig, log: Callable[[str], None] | None = None) -> Report:
    """The report of a run: the leaderboard of ``config``'s job records in ``config.out``, its plots and page.

    Raises:
        benchmarks.harness.store.CorruptRecordError: a record there that cannot be read.
        benchmarks.report.leaderboard.LeaderboardError: records that cannot be pooled.
    """
    start = time.perf_counter()
    store = ResultStore(config.out)
    records = store.records(job.job_id for job in expand_jobs(config))
    path, plot_paths, html_path = publish(
        records,
        store.runs(),
        store.out,
        scale=config.scale,
        bootstrap_reps=config.bootstrap_reps,
        bootstrap_seed=config.bootstrap_seed,
        paired_against=config.paired_against,
    )
    report = Report(path, html_path, plot_paths, time.perf_counter() - start)
    if log is not None:
        log(
            f"leaderboard: {path}; plots: {store.out / 'plots'} ({len(plot_paths)}); page: {html_path} "
            f"({report.wall_time_s:.1f} s)"
        )
    return report
