"""``slice-bench score``: a policy trained elsewhere, scored on the standard evaluation episodes.

``slice-bench score --policy my_policy:make_policy --name my_ppo --budget 20000 --out runs/my_ppo``
imports ``make_policy`` (the current folder is on the import path), calls it with no arguments for
the policy (a callable ``observation -> action``, or a ``BenchmarkAgent`` with nothing to train),
evaluates it on the standard preset's 5 seeds x 50 episodes (``benchmarks.harness.scoring``) and
writes ``OUT/jobs/``, ``OUT/runs/`` and ``OUT/leaderboard.json`` (with plots and page); then
``slice-bench leaderboard merge results/standard/leaderboard.json OUT/leaderboard.json --out M``
puts it beside the committed entries. The budget is recorded as stated: the harness did not train
it. Exit status 0 when every seed was scored, 1 when some failed (their errors are in their
records), 2 for a bad command line or a policy that cannot be made.
"""

from __future__ import annotations

import argparse
import sys

from benchmarks.cli.advice import failure
from benchmarks.cli.flags import int_in
from benchmarks.cli.run import import_path_with_cwd, say
from benchmarks.harness.progress import PROGRESS_MODES, ProgressSettings
from benchmarks.harness.spec import BenchmarkConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The policy, its name and stated budget, the output folder, the episodes, the progress display."""
    parser.add_argument(
        "--policy",
        required=True,
        metavar="MODULE:ATTR",
        help="a factory of the policy, called with no arguments: it returns a callable observation -> action "
        "(actions in the env's units, metres, unless --wrap-env rescales) or a BenchmarkAgent",
    )
    parser.add_argument("--name", required=True, help="the policy's name in the leaderboard")
    parser.add_argument(
        "--budget",
        required=True,
        type=int_in(0),
        metavar="N",
        help="the env steps it was trained with, as you state them (recorded as given, marked as not trained "
        "by the harness)",
    )
    parser.add_argument("--out", required=True, help="output folder (jobs/, runs/, leaderboard.json, plots/, page)")
    parser.add_argument(
        "--wrap-env",
        default=None,
        metavar="MODULE:ATTR",
        help="env -> env: the wrappers the policy was trained behind (the benchmark's env: 128 px images, "
        "actions in metres)",
    )
    parser.add_argument(
        "--kind", choices=("model-free", "model-based", "reference"), default="model-free", help="what it is"
    )
    parser.add_argument("--description", default="", help="one line for the tables and the page")
    parser.add_argument("--env", default="SliceVegetable-v0", help="the slicing env (default: SliceVegetable-v0)")
    parser.add_argument("--seeds", type=int_in(1), default=5, help="evaluation seeds (default: 5, the standard)")
    parser.add_argument("--first-seed", type=int_in(0), default=0, help="the first seed index (default: 0)")
    parser.add_argument(
        "--eval-episodes", type=int_in(1), default=50, help="episodes per seed (default: 50, the standard)"
    )
    parser.add_argument("--no-report", action="store_true", help="write the job records only, no leaderboard")
    parser.add_argument("--progress", choices=PROGRESS_MODES, default="auto", help="as for slice-bench run")
    parser.add_argument(
        "--progress-every", type=float, default=60.0, metavar="SECONDS", help="as for slice-bench run (default: 60)"
    )


def run(args: argparse.Namespace) -> int:
    """Scores the policy; 0 if every seed was scored, 1 if some failed, 2 for a bad command line."""
    # lazy: scoring and the leaderboard load scipy and the report (about a second); keeps --help fast
    from benchmarks.harness.scoring import load_target, policy_from, score_policy
    from benchmarks.report.leaderboard import LeaderboardError

    import_path_with_cwd()
    try:
        if not args.progress_every > 0:
            raise BenchmarkConfigError(f"--progress-every must be > 0 seconds, got {args.progress_every}")
        policy = policy_from(load_target(args.policy, "--policy"), args.policy)
        wrap_env = load_target(args.wrap_env, "--wrap-env") if args.wrap_env else None
        outcome = score_policy(
            policy,
            args.name,
            args.budget,
            args.out,
            wrap_env=wrap_env,
            env_id=args.env,
            seeds=args.seeds,
            first_seed=args.first_seed,
            eval_episodes=args.eval_episodes,
            kind=args.kind,
            description=args.description,
            factory=args.policy,
            log=say,
            progress=ProgressSettings(mode=args.progress, period_s=args.progress_every),
            report=not args.no_report,
        )
    except (BenchmarkConfigError, LeaderboardError, TypeError) as err:
        print(failure("score", err), file=sys.stderr)
        return 2
    return 1 if outcome.failed else 0
