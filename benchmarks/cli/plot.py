"""``slice-bench plot FILE --out DIR``: the leaderboard's PNGs (sample efficiency, final scores, profiles)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``FILE`` and ``--out``."""
    parser.add_argument("file", type=Path, help="leaderboard.json")
    parser.add_argument("--out", type=Path, default=None, help="folder for the PNGs (default: plots/ beside FILE)")


def run(args: argparse.Namespace) -> int:
    """Writes the PNGs and prints their paths; 2 for an invalid leaderboard."""
    from benchmarks.report import leaderboard, plots  # lazy: they load torch and scipy (seconds); keeps --help fast

    try:
        board = leaderboard.load(args.file)
    except leaderboard.LeaderboardError as err:
        print(f"slice-bench plot: {err}", file=sys.stderr)
        return 2
    for path in plots.write_plots(board, args.out or args.file.parent / "plots"):
        print(path)
    return 0
