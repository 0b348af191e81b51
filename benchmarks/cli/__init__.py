"""``slice-bench``: the benchmark's command line.

Each subcommand is a module of this package that provides
``add_arguments(parser: argparse.ArgumentParser) -> None`` and ``run(args) -> int``: it parses its
options and calls the library that does the work (``benchmarks.harness``, ``benchmarks.report``,
``benchmarks.perf``, ``benchmarks.figures``, ``benchmarks.scripted``, the agents' training).
Modules are imported only when their subcommand runs, so ``slice-bench --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module in this package, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("benchmarks.cli.demo", "cut a vegetable with a scripted policy; write frames (PNG) and a JSON summary"),
    "perf": ("benchmarks.cli.perf", "speed benchmarks (steps/s, against the bare-MuJoCo ceiling and a Gymnasium peer)"),
    "collect": ("benchmarks.cli.collect", "collect the slicing dataset (images before/after each cut, labels)"),
    "train-embedding": ("benchmarks.cli.train_embedding", "train the detector and the thickness embedding network"),
    "eval-embedding": ("benchmarks.cli.eval_embedding", "evaluate detector and embeddings (paper Fig. 5-6)"),
    "train-forward": (
        "benchmarks.cli.train_forward",
        "train the latent forward model with its STOP embedding (paper IV.B)",
    ),
    "eval-forward": (
        "benchmarks.cli.eval_forward",
        "forward-model predictions (paper Fig. 7-9) and planning with the latent CEM agent",
    ),
    "reward-sweep": (
        "benchmarks.cli.reward_sweep",
        "return of constant-ratio policies per vegetable, class and ratio",
    ),
    "run": (
        "benchmarks.cli.run",
        "the benchmark: agents x envs x budgets x seeds -> leaderboard JSON, plots, HTML page",
    ),
    "score": (
        "benchmarks.cli.score",
        "score a policy trained elsewhere on the standard evaluation episodes -> job records, leaderboard",
    ),
    "tune": ("benchmarks.cli.tune", "tune an SB3 baseline's hyperparameters with Optuna (trials on seeds of its own)"),
    "leaderboard": ("benchmarks.cli.leaderboard", "show, merge, validate a leaderboard, or write its HTML page"),
    "plot": ("benchmarks.cli.plot", "a leaderboard's PNGs: sample efficiency, final scores, performance profiles"),
}


def main(argv: list[str] | None = None) -> int:
    """Parses ``argv`` (default: ``sys.argv[1:]``) and runs the subcommand; returns its exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="slice-bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = argv[0] if argv else None
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)
    args = parser.parse_args(argv)
    return int(importlib.import_module(args._module).run(args) or 0)
