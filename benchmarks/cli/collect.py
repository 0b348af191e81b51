"""``slice-bench collect``: collect the slicing dataset (paper III.C) into a directory.

Writes ``OUT/manifest.json`` and ``OUT/data/`` (see ``agents.data``), atomically: an interrupted
run leaves only ``OUT.partial/``, which ``--resume`` continues. Every ``CollectConfig`` field is
settable with ``--set collect.FIELD=VALUE`` (or ``--config FILE``); the named flags are shortcuts
for some of them.
"""

from __future__ import annotations

import argparse
import sys

from agents.data import CollectConfig, DatasetError, collect_dataset, load_dataset, partial_path
from benchmarks.cli.advice import failure
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs

EXAMPLE = "collect.n_tomato_demos=20"
# named flag (its dest) -> the CollectConfig field it sets
SHORTCUTS = {
    "cucumber_demos": "collect.n_cucumber_demos",
    "tomato_demos": "collect.n_tomato_demos",
    "image_size": "collect.image_size",
    "seed": "collect.seed",
    "fidelity": "collect.fidelity",
    "arm_visual": "collect.arm_visual",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = CollectConfig()
    parser.add_argument("--out", default="data/slicing", help="dataset directory to create (default: %(default)s)")
    parser.add_argument(
        "--cucumber-demos", type=int, default=None, help=f"cucumber demonstrations (default: {d.n_cucumber_demos})"
    )
    parser.add_argument(
        "--tomato-demos", type=int, default=None, help=f"tomato demonstrations (default: {d.n_tomato_demos})"
    )
    parser.add_argument("--image-size", type=int, default=None, help=f"image side in pixels (default: {d.image_size})")
    parser.add_argument("--seed", type=int, default=None, help=f"root seed (default: {d.seed})")
    parser.add_argument(
        "--fidelity", choices=("fast", "full"), default=None, help=f"env fidelity (default: {d.fidelity})"
    )
    parser.add_argument(
        "--arm-visual",
        choices=("mesh", "primitive"),
        default=None,
        help=f"how the arms are drawn (default: {d.arm_visual})",
    )
    parser.add_argument("--resume", action="store_true", help="continue an interrupted collection in OUT.partial")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing dataset at OUT (and discard OUT.partial)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_override_arguments(parser, roots=("collect",), example=EXAMPLE)


def collect_config(args: argparse.Namespace) -> CollectConfig:
    """The defaults, then ``--config``, then ``--set`` and the named flags.

    Raises:
        agents.configs.ConfigError: an unknown field or a refused value.
    """
    named = {field: getattr(args, dest) for dest, field in SHORTCUTS.items() if getattr(args, dest) is not None}
    return resolve_configs({"collect": CollectConfig()}, args, named, example=EXAMPLE)["collect"]


def run(args: argparse.Namespace) -> int:
    try:
        config = collect_config(args)
    except (ValueError, ConfigError) as err:
        print(f"slice-bench collect: invalid option: {err}", file=sys.stderr)
        return 2
    try:
        path = collect_dataset(
            args.out, config, resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress
        )
        ds = load_dataset(path)
    except DatasetError as err:
        print(failure("collect", err), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"slice-bench collect: interrupted; finished demonstrations are kept in {partial_path(args.out)}: "
            "rerun with --resume to continue",
            file=sys.stderr,
        )
        return 130
    counts = ds.manifest["counts"]
    print(f"dataset: {path}")
    for group, c in [("total", counts["total"])] + list(counts["per_vegetable"].items()):
        print(
            f"  {group:<10} demos {c['demos']:4d}  rows {c['rows']:5d}  slices {c['slices']:5d}  stops {c['stops']:4d}"
        )
    for name, c in counts["per_split"].items():
        print(f"  split {name:<10} demos {c['demos']:4d}  rows {c['rows']:5d}")
    return 0
