"""``slice-bench demo``: cut each vegetable once with a scripted policy; write frames and a summary.

The policy asks, every step, for the nominal thickness of the episode's target class
(``benchmarks.scripted.demo``). Output: ``DIR/<vegetable>/frame_NNN.png``, ``DIR/scene.png`` (256x256,
the first vegetable after its third cut) and ``DIR/summary.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.cli.flags import int_in
from benchmarks.scripted.demo import VEGETABLE_ARGS, run_demo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench demo``."""
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory (default: demo_out)")
    parser.add_argument(
        "--vegetable",
        choices=VEGETABLE_ARGS,
        default="both",
        help="which vegetable(s) to cut (default: both)",
    )
    parser.add_argument("--seed", type=int, default=0, help="reset seed of every episode (default: 0)")
    parser.add_argument(
        "--fidelity", choices=("full", "fast"), default="full", help="simulation fidelity (default: full)"
    )
    parser.add_argument(
        "--image-size",
        type=int_in(16, 512),
        default=256,
        help="observation image size in pixels, 16-512 (default: 256)",
    )
    parser.add_argument(
        "--arm-visual", choices=("mesh", "primitive"), default="mesh", help="how the arms are drawn (default: mesh)"
    )


def run(args: argparse.Namespace) -> int:
    """Runs the demo and prints a line per episode."""
    payload, path = run_demo(args.out, args.vegetable, args.seed, args.fidelity, args.image_size, args.arm_visual)
    episodes, out = payload["episodes"], args.out
    print(f"slice-bench demo: {args.fidelity} fidelity, {args.image_size} px, {args.arm_visual} arms, seed {args.seed}")
    for vegetable, s in episodes.items():
        err = (
            f"error {s['error_mean_mm']:+.2f} mm"
            + (f" +- {s['error_std_mm']:.2f}" if s["error_std_mm"] is not None else "")
            if s["error_mean_mm"] is not None
            else "no slices"
        )
        print(
            f"  {vegetable:8s} target {s['target_class_name']} ({s['target_thickness_m'] * 1000:.1f} mm): "
            f"{s['steps']} steps, {s['num_slices']} slices, return {s['return']:.2f}, "
            f"end {s['termination_reason']}, {err}, {s['wall_time_s']:.1f} s"
        )
    print(f"  frames in {out}/<vegetable>/, scene.png, summary: {path}")
    return 0
