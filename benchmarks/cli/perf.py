"""``slice-bench perf TARGET``: speed benchmarks, written as JSON (atomically) and printed as a table.

Targets (``PERF_TARGETS``; a new one is one more entry there): ``env`` (``benchmarks.perf.env_suite``),
``perception`` and ``planner`` (``benchmarks.perf.latent``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_device_argument, device_of, int_in
from benchmarks.perf.env_suite import EnvPerfSettings, format_table, measure_env
from benchmarks.perf.latent import PLANNER_SETTINGS, perception_latency, planner_latency
from slice_env.records import write_json_atomic


@dataclass(frozen=True)
class PerfTarget:
    """One ``slice-bench perf`` target: its help line, its options and its runner."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("perf_env.json"), help="result file (default: perf_env.json)")
    parser.add_argument(
        "--steps",
        type=int_in(1),
        default=200,
        help="timed env steps per fast configuration, and iterations of its ceiling loop (default: 200)",
    )
    parser.add_argument(
        "--full-steps",
        type=int_in(1),
        default=None,
        help="timed env steps per full-fidelity configuration, which costs ~10x a fast step (default: steps/4)",
    )
    parser.add_argument(
        "--episodes",
        type=int_in(1),
        default=10,
        help="episodes per vegetable and fidelity for the execution-error agreement (default: 10)",
    )
    parser.add_argument(
        "--loaded-steps",
        type=int_in(1),
        default=300,
        help="timed env steps per fast loaded-case run (thin-slice episodes; full fidelity: a quarter) (default: 300)",
    )
    parser.add_argument(
        "--repeats",
        type=int_in(1),
        default=3,
        help="runs of each loaded-case configuration and of its ceiling; the best is reported with all (default: 3)",
    )
    parser.add_argument("--seed", type=int, default=0, help="first reset seed (default: 0)")
    parser.add_argument("--quick", action="store_true", help="a few steps of everything (for tests; numbers are noise)")


def _run_env(args: argparse.Namespace) -> int:
    settings = EnvPerfSettings.make(
        steps=args.steps,
        full_steps=args.full_steps,
        episodes=args.episodes,
        loaded_steps=args.loaded_steps,
        repeats=args.repeats,
        seed=args.seed,
        quick=args.quick,
    )
    result = measure_env(settings)
    path = write_json_atomic(args.out, result)
    print(format_table(result))
    print(f"written: {path}")
    sys.stdout.flush()
    return 0


def _add_latency_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--observations", type=int, default=64, help="distinct observations rendered (default: 64)")
    parser.add_argument("--repeats", type=int, default=4, help="timed passes over them per thread count (default: 4)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts (default: 1 2)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    add_device_argument(parser)


def _add_perception_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR written by train-embedding")
    parser.add_argument(
        "--out", type=Path, default=Path("perf_perception.json"), help="result file (default: perf_perception.json)"
    )
    _add_latency_arguments(parser)


def _add_planner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR with detector/, embedding/, forward/")
    parser.add_argument(
        "--out", type=Path, default=Path("perf_planner.json"), help="result file (default: perf_planner.json)"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=tuple(PLANNER_SETTINGS),
        default=list(PLANNER_SETTINGS),
        help="planner variants to time (default: all)",
    )
    _add_latency_arguments(parser)


def _run_perception(args: argparse.Namespace) -> int:
    from agents.checkpoints import CheckpointError  # lazy: agents.checkpoints loads torch; keeps --help fast

    device = device_of(args, "perf perception")
    if device is None:
        return 2
    try:
        payload = perception_latency(args.checkpoint, args.observations, args.repeats, args.threads, args.seed, device)
    except CheckpointError as err:
        print(failure("perf perception", err), file=sys.stderr)
        return 2
    path = write_json_atomic(args.out, payload)
    print(
        f"perception latency per observation ({payload['image_size']} px, {payload['observations']} observations, "
        f"{payload['device']['device']}):"
    )
    for r in payload["latency"]:
        print(f"  {r['threads']} thread(s): median {r['median_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms")
    print(f"results: {path}")
    return 0


def _run_planner(args: argparse.Namespace) -> int:
    from agents.checkpoints import CheckpointError  # lazy: agents.checkpoints loads torch; keeps --help fast

    device = device_of(args, "perf planner")
    if device is None:
        return 2
    try:
        payload = planner_latency(
            args.checkpoint, list(args.variants), args.observations, args.repeats, args.threads, args.seed, device
        )
    except CheckpointError as err:
        print(failure("perf planner", err), file=sys.stderr)
        return 2
    path = write_json_atomic(args.out, payload)
    print(f"latent CEM decision latency (image to action, {payload['device']['device']}):")
    for r in payload["latency"]:
        print(
            f"  {r['setting']:<9} H={r['horizon']:<2} N={r['candidates']:<4} top {r['elites']:<3} x{r['iterations']}, "
            f"{r['threads']} thread(s): median {r['median_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms"
        )
    print(f"results: {path}")
    return 0


PERF_TARGETS: dict[str, PerfTarget] = {
    "env": PerfTarget(
        help="SliceVegetable-v0 steps/s (single and async vector; light and loaded case), bare-MuJoCo ceiling, "
        "Reacher-v5 peer, fidelity agreement, step profiles",
        add_arguments=_add_env_arguments,
        run=_run_env,
    ),
    "perception": PerfTarget(
        help="latency of the perception module per live observation (median, p90; 1 and 2 torch threads)",
        add_arguments=_add_perception_arguments,
        run=_run_perception,
    ),
    "planner": PerfTarget(
        help="image-to-action latency of the latent CEM agent per decision (default, adaptive and PlaNet's setting)",
        add_arguments=_add_planner_arguments,
        run=_run_planner,
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench perf``: one sub-command per target."""
    parser.set_defaults(_perf_parser=parser, target=None)
    sub = parser.add_subparsers(dest="target", metavar="TARGET", title="targets")
    for name, target in PERF_TARGETS.items():
        target.add_arguments(sub.add_parser(name, help=target.help, description=target.help))


def run(args: argparse.Namespace) -> int:
    """Runs the chosen target; with none, exits with an error that lists the targets."""
    if args.target not in PERF_TARGETS:
        listing = "; ".join(f"{name}: {t.help}" for name, t in PERF_TARGETS.items())
        args._perf_parser.error(f"a TARGET is required; choose one of: {listing}")
    return PERF_TARGETS[args.target].run(args)
