"""``slice-bench run --preset paper``: the paper's pipeline and figures in one command.

The same steps a user runs one command at a time, with the same code (each step is the
subcommand's module, parsed and run as ``slice-bench`` would), into one folder::

    OUT/data/                     slice-bench collect --seed SEED                     (the default dataset)
    OUT/independent/              slice-bench collect --seed SEED+1                   (judged on: never trained on)
    OUT/ckpt/                     slice-bench train-embedding, then train-forward     (detector, psi, phi)
    OUT/eval_embedding_test/      slice-bench eval-embedding --split test             (Fig. 5-6, test split)
    OUT/eval_embedding/           slice-bench eval-embedding --split all on independent/   (the headline figures)
    OUT/eval_forward/             slice-bench eval-forward --split all on independent/     (Fig. 7-9, planning)

A step whose output exists is skipped, and the training steps resume (``--resume``), so rerunning
the command after a crash finishes the work. Every figure it reports reproduces with the
subcommands above and the same seeds.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

from benchmarks.cli import collect, eval_embedding, eval_forward, train_embedding, train_forward

STEP_COMMANDS: dict[str, ModuleType] = {
    "collect": collect,
    "train-embedding": train_embedding,
    "eval-embedding": eval_embedding,
    "train-forward": train_forward,
    "eval-forward": eval_forward,
}
"""The commands the steps run: the modules ``slice-bench`` dispatches them to."""


def paper_steps(out: Path, seed: int, episodes: int) -> list[tuple[str, Path, list[str]]]:
    """``(name, marker file, argv)`` of every step, in order."""
    data, independent, ckpt = out / "data", out / "independent", out / "ckpt"
    return [
        ("collect", data / "manifest.json", ["collect", "--out", str(data), "--seed", str(seed), "--no-progress"]),
        (
            "collect independent",
            independent / "manifest.json",
            ["collect", "--out", str(independent), "--seed", str(seed + 1), "--no-progress"],
        ),
        (
            "train-embedding",
            ckpt / "train_summary.json",
            [
                "train-embedding",
                "--data",
                str(data),
                "--out",
                str(ckpt),
                "--seed",
                str(seed),
                "--resume",
                "--no-progress",
            ],
        ),
        (
            "eval-embedding (test split)",
            out / "eval_embedding_test" / "embedding_eval.json",
            [
                "eval-embedding",
                "--data",
                str(data),
                "--checkpoint",
                str(ckpt),
                "--out",
                str(out / "eval_embedding_test"),
            ],
        ),
        (
            "eval-embedding (independent collection)",
            out / "eval_embedding" / "embedding_eval.json",
            [
                "eval-embedding",
                "--data",
                str(independent),
                "--checkpoint",
                str(ckpt),
                "--split",
                "all",
                "--out",
                str(out / "eval_embedding"),
            ],
        ),
        (
            "train-forward",
            ckpt / "forward_summary.json",
            [
                "train-forward",
                "--data",
                str(data),
                "--checkpoint",
                str(ckpt),
                "--seed",
                str(seed),
                "--resume",
                "--no-progress",
            ],
        ),
        (
            "eval-forward (independent collection)",
            out / "eval_forward" / "forward_eval.json",
            [
                "eval-forward",
                "--data",
                str(independent),
                "--checkpoint",
                str(ckpt),
                "--split",
                "all",
                "--episodes",
                str(episodes),
                "--out",
                str(out / "eval_forward"),
            ],
        ),
    ]


def run_paper(
    out: str | Path,
    seed: int = 0,
    episodes: int = 50,
    say: Callable[[str], None] = print,
    dry_run: bool = False,
) -> int:
    """Runs the steps that have not finished; returns the first failing step's exit code, or 0.
    With ``dry_run`` it only lists the steps, each ``done`` or ``todo``."""
    out = Path(out)
    steps = paper_steps(out, seed, episodes)
    if dry_run:
        todo = [step for step in steps if not step[1].is_file()]
        for name, marker, argv in steps:
            say(f"{'done' if marker.is_file() else 'todo'}  {name}: slice-bench {' '.join(argv)}")
        say(f"{len(steps)} steps, {len(todo)} to run, {len(steps) - len(todo)} done ({out})")
        return 0
    for name, marker, argv in steps:
        if marker.is_file():
            say(f"paper: {name}: done ({marker})")
            continue
        say(f"paper: {name}: slice-bench {' '.join(argv)}")
        code = run_command(argv)
        if code:
            say(f"paper: {name} failed (exit code {code}); fix it and rerun the same command to go on")
            return code
    say(f"paper: all steps done in {out}")
    return 0


def run_command(argv: list[str]) -> int:
    """``slice-bench ARGV``: the step's command module parses ``argv[1:]`` and runs."""
    module = STEP_COMMANDS[argv[0]]
    parser = argparse.ArgumentParser(prog=f"slice-bench {argv[0]}")
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(argv[1:])) or 0)
