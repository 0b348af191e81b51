"""``slice-bench run``: agents x envs x budgets x seeds in, a leaderboard out.

Writes into ``OUT`` (``--out``)::

    OUT/jobs/<agent>__<env>__b<budget>__s<seed>.json   one result per job, written atomically
    OUT/runs/<run_id>.json                             each invocation: config, executor, timing
    OUT/leaderboard.json                               validated against benchmarks/schemas/
    OUT/plots/*.png                                    sample efficiency, final scores, profiles
    OUT/leaderboard.html                               one self-contained page

Rerunning the same command resumes: finished jobs are skipped, failed ones retried. Exit status
0 when every job succeeded, 1 when some failed (their errors are in their result files and the
leaderboard's ``failures``), 2 for an invalid command line.
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench run``: ``--preset``, ``--list-agents``, ``--dry-run`` and one flag per ``RunConfig`` field."""
    from benchmarks.flags import add_dataclass_arguments
    from benchmarks.presets import PRESETS
    from benchmarks.runner import EXECUTORS, RunConfig

    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="start from a named configuration (quick: smoke scale, every agent, <10 min; standard: the "
        "leaderboard); the other flags replace its fields. paper: the paper's pipeline and figures "
        "(collect, train-embedding, eval-embedding, train-forward, eval-forward; --out, --first-seed and "
        "--eval-episodes apply)",
    )
    parser.add_argument("--list-agents", action="store_true", help="print the registered agents and exit")
    parser.add_argument("--dry-run", action="store_true", help="print the jobs (and which are done) and exit")
    add_dataclass_arguments(
        parser,
        RunConfig,
        choices={
            "executor": EXECUTORS,
            "fidelity": ("fast", "full"),
            "arm_visual": ("mesh", "primitive"),
            "camera": ("side", "cutting_wrist", "holding_wrist"),
            "scale": ("smoke", "standard", "custom"),
        },
        skip=("preset",),  # --preset above sets it
    )


def _list_agents() -> int:
    """Prints the registry: name, kind, whether it trains, description."""
    from agents.registry import agent_names, get_spec

    for name in agent_names():
        spec = get_spec(name)
        budget = "trains within the budget" if spec.trains else "nothing to train (budget 0)"
        print(f"{name:<20} {spec.kind:<12} {budget:<26} {spec.description}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Runs (or resumes) the benchmark; 0 if every job succeeded, 1 if some failed, 2 for a bad command line."""
    from agents.registry import UnknownAgentError
    from benchmarks.executors import ExecutorUnavailable
    from benchmarks.flags import given_overrides
    from benchmarks.presets import resolve
    from benchmarks.runner import (
        BenchmarkConfigError,
        ResultConflictError,
        ResultStore,
        RunConfig,
        plan_jobs,
        run_benchmark,
        validate_config,
    )

    if args.list_agents:
        return _list_agents()
    if args.preset == "paper":
        from benchmarks.paper import run_paper

        out = args.out if getattr(args, "out", None) else "runs/paper"
        seed = args.first_seed if getattr(args, "first_seed", None) is not None else 0
        episodes = args.eval_episodes if getattr(args, "eval_episodes", None) else 50
        return run_paper(out, seed=seed, episodes=episodes, dry_run=args.dry_run)
    try:
        config = resolve(args.preset, given_overrides(args, RunConfig))
        if args.dry_run:
            validate_config(config)
            jobs, pending, skipped = plan_jobs(config, ResultStore(config.out))
            todo = {j.job_id for j in pending}
            for job in jobs:
                print(f"{'todo' if job.job_id in todo else 'done'}  {job.job_id}")
            print(f"{len(jobs)} jobs, {len(pending)} to run, {len(skipped)} done ({config.out})")
            return 0
        outcome = run_benchmark(config, log=lambda line: print(line, flush=True))
    except (BenchmarkConfigError, UnknownAgentError, ResultConflictError, ExecutorUnavailable) as err:
        print(f"slice-bench run: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "slice-bench run: interrupted; finished jobs are kept in OUT/jobs: rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    if outcome.leaderboard_path is not None:
        from benchmarks import leaderboard

        print()
        print(leaderboard.format_table(leaderboard.load(outcome.leaderboard_path)))
    return 1 if outcome.failed else 0
