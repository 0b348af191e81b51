"""Pooling the seeds of several leaderboards (runs on other machines, other seed ranges) into one.

The same (agent, env, budget, seed) twice is kept once and listed in ``duplicates``; the same
(agent, env, budget) made with different settings is an error, never pooled.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from benchmarks.report.leaderboard import LeaderboardError, assemble


def _rows_of(board: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for e in board["entries"]:
        identity = {
            "agent": e["agent"],
            "env_id": e["env_id"],
            "env_version": e["env"]["version"],
            "budget": e["budget"],
            "eval_episodes": e["eval_episodes"],
            "env_kwargs": e["env"]["kwargs"],
            "overrides": e["overrides"],
        }
        for s in e["seeds"]:
            row = {k: v for k, v in s.items() if k != "normalized_score"}
            row.setdefault("episodes", None)  # a board older than 1.3.0 kept none: nothing to pair them on
            row["_entry"] = {
                "identity": identity,
                "hyperparameters": e["hyperparameters"],
                "env": e["env"],
                "agent_origin": _origin_of(e),
            }
            rows.append(row)
    return rows


def _origin_of(entry: Mapping[str, Any]) -> dict[str, Any] | None:
    """An entry's ``agent_origin`` with its kind and description (what ``assemble`` reads back)."""
    origin = entry.get("agent_origin")
    if origin is None:
        return None
    return {
        **origin,
        "kind": entry["agent_kind"],
        "description": entry["agent_description"],
        "privileged": entry.get("privileged", ""),
    }


OUTCOME_METRICS = (
    "mean_return",
    "std_return",
    "on_class_rate",
    "mean_abs_error_mm",
    "stop_rate",
    "mean_slices",
    "env_steps",
    "eval_env_steps",
    "eval_episodes",
)
"""What a seed's evaluation found (timings and speeds aside): equal for a rerun of a deterministic job."""


def _outcome(row: Mapping[str, Any]) -> tuple[Any, ...]:
    return tuple(row["metrics"].get(k) for k in OUTCOME_METRICS)


def merge(
    boards: Sequence[Mapping[str, Any]], sources: Sequence[str] = (), paired_against: str | None = None
) -> dict[str, Any]:
    """Pools the seeds of several leaderboards into one.

    The same (agent, env, budget, seed) in several inputs is kept once (from the first input
    that has it) and reported in ``duplicates``, with whether its results (``OUTCOME_METRICS``)
    were identical (a re-merge of the same file, or a rerun of a deterministic job elsewhere); it
    is never counted twice.

    Args:
        boards: validated leaderboards.
        sources: a name per board (file paths), recorded.
        paired_against: the paired differences' reference (AGENT or AGENT@BUDGET); ``None``: the
            first board's (``naive`` for a board made before it was recorded).

    Returns:
        The merged leaderboard (aggregates recomputed over the pooled seeds).

    Raises:
        LeaderboardError: an entry's seeds disagree in settings across inputs.
    """
    if not boards:
        raise LeaderboardError("nothing to merge: pass at least one leaderboard")
    names = list(sources) or [f"input {i}" for i in range(len(boards))]
    kept: dict[tuple[str, str, int, int], dict[str, Any]] = {}
    origin: dict[tuple[str, str, int, int], str] = {}
    duplicates: list[dict[str, Any]] = []
    for board, name in zip(boards, names, strict=True):
        for row in _rows_of(board):
            key = (row["agent"], row["env_id"], int(row["budget"]), int(row["seed"]))
            if key in kept:
                first = kept[key]
                duplicates.append(
                    {
                        "agent": key[0],
                        "env_id": key[1],
                        "budget": key[2],
                        "seed": key[3],
                        "kept": {"source": origin[key], "run_id": first.get("run_id"), "job_id": first["job_id"]},
                        "dropped": {"source": name, "run_id": row.get("run_id"), "job_id": row["job_id"]},
                        "identical_results": _outcome(first) == _outcome(row),
                    }
                )
                continue
            kept[key] = row
            origin[key] = name
    runs = {r["run_id"]: r for b in boards for r in b.get("runs", [])}
    failures = [f for b in boards for f in b.get("failures", [])]
    scales = {b.get("scale", "custom") for b in boards}
    first = boards[0]["statistics"]
    merged = assemble(
        kept.values(),
        runs=[],
        failures=failures,
        duplicates=[d for b in boards for d in b.get("duplicates", [])] + duplicates,
        scale=scales.pop() if len(scales) == 1 else "mixed",
        bootstrap_reps=first["bootstrap_reps"],
        bootstrap_seed=first["bootstrap_seed"],
        sources=names,
        paired_against=paired_against or boards[0].get("paired_against", "naive"),
    )
    merged["runs"] = list(runs.values())
    return merged
