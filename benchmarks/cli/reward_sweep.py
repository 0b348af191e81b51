"""``slice-bench reward-sweep``: the return of constant-ratio policies, the reward's sanity check.

Runs ``benchmarks.scripted.reward_sweep.sweep`` for every vegetable, target class and ratio on the
same seeded episodes and prints the tables. The env's reward is ``RewardConfig``: every field is
settable with ``--set reward.FIELD=VALUE`` (or ``--config FILE``); ``--closeness-log-std`` is a
shortcut.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs
from benchmarks.provenance import provenance
from benchmarks.scripted.reward_sweep import SWEEP_ENV_KWARGS, SWEEP_RATIOS, by_vegetable, format_tables, sweep
from slice_env.records import write_json_atomic
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD, RewardConfig

EXAMPLE = "reward.closeness_log_std=0.3"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=20, help="episodes per (vegetable, class, ratio) (20)")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (0)")
    parser.add_argument("--ratios", type=float, nargs="+", default=list(SWEEP_RATIOS), help="thickness ratios")
    parser.add_argument("--no-execution-error", action="store_true", help="knife mount error and noise off")
    parser.add_argument(
        "--closeness-log-std",
        type=float,
        default=None,
        help=f"RewardConfig.closeness_log_std, the reward's width ({DEFAULT_CLOSENESS_LOG_STD:.4f})",
    )
    parser.add_argument("--out", default=None, help="also write the rows as JSON to this file")
    add_override_arguments(parser, roots=("reward",), example=EXAMPLE)


def run(args: argparse.Namespace) -> int:
    named = {} if args.closeness_log_std is None else {"reward.closeness_log_std": args.closeness_log_std}
    try:
        reward = resolve_configs({"reward": RewardConfig()}, args, named, example=EXAMPLE)["reward"]
    except (ValueError, ConfigError) as err:
        print(f"slice-bench reward-sweep: invalid option: {err}", file=sys.stderr)
        return 2
    rows = sweep(tuple(args.ratios), args.episodes, not args.no_execution_error, args.seed, reward=reward)
    print(format_tables(rows))
    if args.out:
        payload = {
            "execution_error": not args.no_execution_error,
            "episodes": args.episodes,
            "seed": args.seed,
            "env_kwargs": SWEEP_ENV_KWARGS,
            "reward": asdict(reward),
            "rows": [asdict(r) for r in rows],
            "by_vegetable": by_vegetable(rows),
            "provenance": provenance(include_gl=False),
        }
        write_json_atomic(args.out, payload)
    return 0
