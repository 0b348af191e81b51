"""``slice-bench run``: agents x envs x budgets x seeds in, a leaderboard out.

Writes into ``OUT`` (``--out``)::

    OUT/jobs/<agent>__<env>__b<budget>__s<seed>.json   one result per job, written atomically
    OUT/runs/<run_id>.json                             each invocation: config, executor, timing
    OUT/leaderboard.json                               validated against benchmarks/report/schemas/
    OUT/plots/*.png                                    sample efficiency, final scores, profiles
    OUT/leaderboard.html                               one self-contained page

The configuration: a preset (``--preset``) or ``RunConfig``'s defaults, then ``--config FILE``
(``{"run": {RunConfig fields}, "ppo": {hyperparameters}, ...}``), then the command line: the named
flags (``--seeds 3``) and ``--set ROOT.FIELD=VALUE``, where ROOT is ``run`` (a ``RunConfig``
field) or an agent (its hyperparameters, merged into the preset's). Every agent's settings are
checked before any job starts. Rerunning the same command resumes: finished jobs are skipped,
failed ones retried. While jobs run, their progress shows (``--progress``): a live display on a
terminal, a block of lines every ``--progress-every`` seconds otherwise.

Your own agent: ``--agents mypkg.module:factory`` (``NAME=mypkg.module:factory`` to name it; the
current folder is on the import path, as with ``python -m``), or the name an installed package gives
it in the ``slice_bench.agents`` entry-point group (``agents.registry``; docs/your_agent.md). Exit status 0 when every job succeeded, 1 when some failed (their errors are
in their result files and the leaderboard's ``failures``), 2 for an invalid command line or an
``OUT`` that cannot be resumed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys

from agents.registry import ENTRY_POINT_GROUP, UnknownAgentError, agent_names, get_spec, installed_agents
from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_dataclass_arguments, given_overrides
from benchmarks.harness.executors import ExecutorUnavailable
from benchmarks.harness.presets import PRESETS, preset_config
from benchmarks.harness.progress import PROGRESS_MODES, ProgressSettings
from benchmarks.harness.runner import (
    ResultConflictError,
    outside_problems,
    plan_jobs,
    run_benchmark,
    validate_config,
)
from benchmarks.harness.spec import EXECUTORS, BenchmarkConfigError, RunConfig
from benchmarks.harness.store import CorruptRecordError, ResultStore
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs
from benchmarks.report import table

EXAMPLE = "ppo.n_steps=64"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench run``: ``--preset``, ``--list-agents``, ``--dry-run``, one flag per
    ``RunConfig`` field, ``--config`` and ``--set``."""
    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="start from a named configuration (quick: smoke scale, every agent, <10 min; standard: the "
        "leaderboard); the other options replace its fields and merge into its agents' settings. paper: the "
        "paper's pipeline and figures (collect, train-embedding, eval-embedding, train-forward, eval-forward; "
        "--out, --first-seed and --eval-episodes apply)",
    )
    parser.add_argument(
        "--list-agents", action="store_true", help="print the registered agents (and installed ones) and exit"
    )
    parser.add_argument(
        "--progress",
        choices=PROGRESS_MODES,
        default="auto",
        help="how the running jobs' progress shows: bar (a live display), lines (a block of lines every "
        "--progress-every seconds, for a log file), off; auto: bar on a terminal, else lines (default: auto)",
    )
    parser.add_argument(
        "--progress-every",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="seconds between two blocks of progress lines (default: 60)",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the jobs (and which are done) and exit")
    parser.add_argument(
        "--publish-only",
        action="store_true",
        help="run no job: write the leaderboard, plots and page of the jobs already done in OUT (a run made "
        "in chunks of seeds, between chunks)",
    )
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
        skip=("preset", "overrides"),  # --preset above sets it; --set sets the agents' settings
    )
    add_override_arguments(parser, roots=("run", *agent_names(), *installed_agents()), example=EXAMPLE)


def _list_agents() -> int:
    """Prints the registry: name (``†`` when it reads more than the observation), kind, whether it
    trains, description, and what a privileged agent reads; then the installed agents (entry points)."""
    for name in agent_names():
        spec = get_spec(name)
        budget = "trains within the budget" if spec.trains else "nothing to train (budget 0)"
        kind = spec.kind if spec.default else f"{spec.kind}, not default"
        label = f"{name}†" if spec.privileged else name
        print(f"{label:<20} {kind:<22} {budget:<26} {spec.description}")
        print(f"{'':<20} reads beyond the observation: {spec.privileged or 'nothing (pixels and target only)'}")
    for name, entry_point in installed_agents().items():
        dist = entry_point.dist
        by = f"{dist.name} {dist.version}" if dist is not None else "an installed package"
        print(f"{name:<20} {'installed':<22} {'(' + ENTRY_POINT_GROUP + ')':<26} {entry_point.value}, from {by}")
    print("not default: run only by name (--agents NAME); † reads more than the observation (a privileged reference)")
    return 0


def import_path_with_cwd() -> None:
    """Puts the current folder at the end of the import path (as ``python -m`` does, at its start), so that
    ``--agents my_agent:make_agent`` finds ``./my_agent.py``; the pool's workers inherit the path."""
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())


def _terminated(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def resolve_run_config(args: argparse.Namespace) -> RunConfig:
    """The run's ``RunConfig``: the preset (or the defaults), then ``--config``, then ``--set`` and the named flags.

    Raises:
        benchmarks.harness.spec.BenchmarkConfigError: an unknown preset.
        benchmarks.overrides.ConfigError: an unknown root or field, or a refused value.
    """
    base = preset_config(args.preset)
    named = {f"run.{k}": v for k, v in given_overrides(args, RunConfig).items() if k not in ("preset", "overrides")}
    names = (*agent_names(), *installed_agents())
    configs = {"run": base, **{name: dict(base.overrides.get(name, {})) for name in names}}
    note = "; and run, whose fields are RunConfig's (run.seeds=3)"
    resolved = resolve_configs(
        configs, args, named, example=EXAMPLE, root_kind="agent", root_note=note, unlisted_roots=("run",)
    )
    run = resolved.pop("run")
    if run.overrides != base.overrides:
        raise ConfigError("set the agents' settings as AGENT.KEY=VALUE (--set ppo.n_steps=64), not run.overrides")
    return dataclasses.replace(run, overrides={name: fields for name, fields in resolved.items() if fields})


def run(args: argparse.Namespace) -> int:
    """Runs (or resumes) the benchmark; 0 if every job succeeded, 1 if some failed, 2 for a bad command line."""
    # SIGTERM (a scheduler, `kill`) ends the run as Ctrl-C does: the executor stops its workers
    # instead of leaving them running their jobs to the end.
    signal.signal(signal.SIGTERM, _terminated)
    # lazy: the leaderboard and its publishing load scipy and the report (about a second); keeps --help fast
    from benchmarks.report import leaderboard
    from benchmarks.report.leaderboard import LeaderboardError
    from benchmarks.report.publish import publish_run

    import_path_with_cwd()
    if args.list_agents:
        return _list_agents()
    if args.preset == "paper":
        from benchmarks.cli.paper import run_paper  # lazy: it loads every training command (torch, tensordict)

        given = [
            flag
            for flag, on in (("--set", args.overrides), ("--config", args.config), ("--settings", args.settings))
            if on
        ]
        if given:
            print(
                f"slice-bench run: --preset paper takes no {', '.join(given)}: it runs the paper's commands "
                "with their defaults; run those commands one by one to change their settings (--dry-run lists them)",
                file=sys.stderr,
            )
            return 2

        out = args.out if getattr(args, "out", None) else "runs/paper"
        seed = args.first_seed if getattr(args, "first_seed", None) is not None else 0
        episodes = args.eval_episodes if getattr(args, "eval_episodes", None) else 50
        return run_paper(out, seed=seed, episodes=episodes, dry_run=args.dry_run)
    try:
        config = resolve_run_config(args)
        if args.dry_run:
            validate_config(config)
            jobs, pending, skipped = plan_jobs(config, ResultStore(config.out))
            todo = {j.job_id for j in pending}
            for job in jobs:
                print(f"{'todo' if job.job_id in todo else 'done'}  {job.job_id}")
            for name, error in outside_problems(config).items():
                print(f"agent {name!r} cannot run ({type(error).__name__}: {error}): its jobs would fail")
            print(f"{len(jobs)} jobs, {len(pending)} to run, {len(skipped)} done ({config.out})")
            return 0
        if args.publish_only:
            validate_config(config)
            jobs, pending, skipped = plan_jobs(
                config, ResultStore(config.out)
            )  # refuses records of another configuration
            say(f"publishing {len(skipped)} of {len(jobs)} jobs ({len(pending)} not done yet)")
            report = publish_run(config, log=say)
            print()
            print(table.format_table(leaderboard.load(report.leaderboard_path)))
            return 0
        if not args.progress_every > 0:
            raise BenchmarkConfigError(f"--progress-every must be > 0 seconds, got {args.progress_every}")
        settings = ProgressSettings(mode=args.progress, period_s=args.progress_every)
        outcome = run_benchmark(config, log=say, progress=settings)
        report = publish_run(config, log=say) if config.report else None
    except (
        BenchmarkConfigError,
        ConfigError,
        UnknownAgentError,
        ResultConflictError,
        CorruptRecordError,
        ExecutorUnavailable,
        LeaderboardError,
    ) as err:
        print(failure("run", err), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "slice-bench run: interrupted; finished jobs are kept in OUT/jobs: rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    if report is not None:
        print()
        print(table.format_table(leaderboard.load(report.leaderboard_path)))
    return 1 if outcome.failed else 0


def say(line: str) -> None:
    """One line of the run's log, at once."""
    print(line, flush=True)
