"""``slice-bench leaderboard {show,merge,html,validate}``: read, pool and publish leaderboard files.

* ``show FILE``: the ranked tables (per env: IQM normalised score with its 95 % CI, return, on-class
  rate, thickness error, STOP rate, env steps, speeds), then duplicates and failures; ``--format
  markdown --into PAGE`` writes them into PAGE's leaderboard block (the README's results).
* ``merge FILE ... --out FILE [--paired-against AGENT[@BUDGET]]``: pools the seeds of several
  leaderboards (other machines, other seed ranges); the same (agent, env, budget, seed) twice is
  kept once and reported; every aggregate, the paired differences included, is recomputed.
* ``html FILE --out PAGE``: the self-contained page (plots made on the way, into ``--plots``).
* ``validate FILE ...``: checks files against the JSON Schema.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The actions ``show``, ``merge``, ``html`` and ``validate`` and their options."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print the ranked table")
    show.add_argument("file", type=Path, help="leaderboard.json")
    show.add_argument(
        "--format",
        choices=("text", "markdown"),
        default="text",
        help="text: the tables with the scale note, duplicates and failures (default); markdown: the ranked "
        "tables only, as the README's results section holds them",
    )
    show.add_argument(
        "--into",
        type=Path,
        default=None,
        metavar="PAGE",
        help="with --format markdown: write the ranked tables (#### headings, no per-vegetable tables) between "
        "PAGE's '<!-- leaderboard:begin -->' and '<!-- leaderboard:end -->' lines instead of printing them "
        "(how README.md's results are made)",
    )
    pool = sub.add_parser("merge", help="pool several leaderboards into one (duplicates reported, not doubled)")
    pool.add_argument("files", type=Path, nargs="+", help="leaderboard files, earlier ones win duplicates")
    pool.add_argument("--out", type=Path, required=True, help="merged leaderboard to write")
    pool.add_argument(
        "--paired-against",
        default=None,
        metavar="AGENT[@BUDGET]",
        help="the reference of the paired differences, recomputed over the pooled episodes (default: the first "
        "file's, naive for files made before it was recorded)",
    )
    page = sub.add_parser("html", help="write the self-contained HTML page")
    page.add_argument("file", type=Path, help="leaderboard.json")
    page.add_argument("--out", type=Path, required=True, help="HTML file to write")
    page.add_argument(
        "--plots", type=Path, default=None, help="where to write the PNGs (default: beside --out, plots/)"
    )
    check = sub.add_parser("validate", help="check files against benchmarks/report/schemas/leaderboard.schema.json")
    check.add_argument("files", type=Path, nargs="+")


def run(args: argparse.Namespace) -> int:
    """Runs the chosen action; 2 (and the reason on stderr) for an invalid or unreadable leaderboard."""
    # lazy: the report loads torch and scipy, slice_env loads mujoco (seconds); keeps --help fast
    from benchmarks.report import html, leaderboard, merge, plots, table
    from slice_env.atomic import atomic_write

    try:
        if args.action == "show":
            board = leaderboard.load(args.file)
            if args.into is not None:
                if args.format != "markdown":
                    print("slice-bench leaderboard show: --into needs --format markdown", file=sys.stderr)
                    return 2
                try:
                    page = table.embed_markdown(args.into.read_text(encoding="utf-8"), board)
                except (OSError, ValueError) as err:
                    print(f"slice-bench leaderboard show: {args.into}: {err}", file=sys.stderr)
                    return 2
                atomic_write(args.into, lambda f: f.write(page))
                print(f"wrote the tables of {args.file} into {args.into}")
            else:
                print(table.format_markdown(board) if args.format == "markdown" else table.format_table(board), end="")
        elif args.action == "merge":
            boards = [leaderboard.load(p) for p in args.files]
            merged = merge.merge(boards, sources=[str(p) for p in args.files], paired_against=args.paired_against)
            leaderboard.write(merged, args.out)
            print(f"merged {len(args.files)} leaderboards into {args.out}: {len(merged['entries'])} entries")
            if merged["duplicates"]:
                print(f"{len(merged['duplicates'])} duplicate seed result(s) were kept once:")
                for d in merged["duplicates"]:
                    same = "identical results" if d["identical_results"] else "DIFFERENT results"
                    print(
                        f"  {d['agent']} {d['env_id']} budget {d['budget']} seed {d['seed']}: kept from "
                        f"{d['kept']['source']}, dropped from {d['dropped']['source']} ({same})"
                    )
        elif args.action == "html":
            board = leaderboard.load(args.file)
            plot_dir = args.plots or args.out.parent / "plots"
            paths = plots.write_plots(board, plot_dir)
            print(html.write_page(board, args.out, paths))
        else:
            for path in args.files:
                leaderboard.load(path)
                print(f"{path}: valid (schema {leaderboard.SCHEMA_VERSION})")
    except leaderboard.LeaderboardError as err:
        print(f"slice-bench leaderboard {args.action}: {err}", file=sys.stderr)
        return 2
    return 0
