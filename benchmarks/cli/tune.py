"""``slice-bench tune``: an Optuna study of one SB3 baseline's hyperparameters (``benchmarks.harness.tuning``).

    slice-bench tune --algo ppo --trials 20 --budget 10000          # -> results/tuning/ppo/
    slice-bench tune --algo td3 --set td3.train_freq=8              # a fixed setting, over the search space

Writes ``OUT/journal.log`` (the study: rerun the same command to resume or extend it with a
larger ``--trials``), ``OUT/summary.json`` (every trial) and ``OUT/best.yml`` (the best trial's
values, to merge into ``agents/hyperparams/<algo>.yml``). The trials train on the tuning seed and
evaluate on tuning episodes, both disjoint from the benchmark's seeds. Exit status 0 when the
study holds ``--trials`` finished trials, 1 when it stopped before (``--timeout-min``), 2 for an
invalid command line or a study folder of another configuration.
"""

from __future__ import annotations

import argparse
import sys

from agents.sb3 import ALGOS, HyperparameterError
from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_dataclass_arguments, given_overrides
from benchmarks.harness.tuning import (
    TuneConfig,
    TuningError,
    finished_trials,
    format_summary,
    run_study,
    summarize,
)
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs

EXAMPLE = "ppo.n_epochs=4"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataclass_arguments(parser, TuneConfig, choices={"algo": ALGOS})
    add_override_arguments(parser, roots=("tune", *ALGOS), example=EXAMPLE)


def run(args: argparse.Namespace) -> int:
    named = {f"tune.{k}": v for k, v in given_overrides(args, TuneConfig).items()}
    try:
        resolved = resolve_configs(
            {"tune": TuneConfig(), **{algo: {} for algo in ALGOS}}, args, named, example=EXAMPLE, root_kind="root"
        )
        config = resolved.pop("tune")
        others = sorted(algo for algo, fields in resolved.items() if fields and algo != config.algo)
        if others:
            raise ConfigError(f"settings of {', '.join(others)} given, but the study tunes {config.algo}")
        fixed = resolved[config.algo]
        study = run_study(config, fixed, log=lambda line: print(line, flush=True))
    except (ConfigError, TuningError, HyperparameterError, ValueError) as err:
        print(failure("tune", err), file=sys.stderr)
        return 2
    summary = summarize(study, config, fixed)
    print(format_summary(summary))
    print(f"study: {config.folder}/ (summary.json, best.yml, journal.log)")
    return 0 if len(finished_trials(study)) >= config.trials else 1
