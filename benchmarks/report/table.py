"""The leaderboard as tables: its entries ranked per env, for ``leaderboard show`` and the HTML page."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def ranked(board: Mapping[str, Any], env_id: str) -> list[Mapping[str, Any]]:
    """The env's entries, best first: by IQM normalised score, then IQM return (entries without a score last)."""

    def key(e: Mapping[str, Any]) -> tuple[float, float]:
        norm = e["aggregates"]["normalized_score"]["iqm"]
        ret = e["aggregates"]["mean_return"]["iqm"]
        return (-(norm if norm is not None else float("-inf")), -(ret if ret is not None else float("-inf")))

    return sorted((e for e in board["entries"] if e["env_id"] == env_id), key=key)


def _fmt(value: Any, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table_rows(board: Mapping[str, Any], env_id: str) -> list[dict[str, str]]:
    """The ranked table's cells for one env (used by ``leaderboard show`` and the HTML page)."""
    rows = []
    for rank, e in enumerate(ranked(board, env_id), start=1):
        a = e["aggregates"]
        norm = a["normalized_score"]
        ci = norm.get("iqm_ci95")
        ret = a["mean_return"]
        rows.append(
            {
                "rank": str(rank),
                "agent": e["agent"],
                "budget": str(e["budget"]),
                "seeds": str(len(e["seeds"])),
                "normalized IQM [95% CI]": f"{_fmt(norm['iqm'])} [{_fmt(ci[0])}, {_fmt(ci[1])}]"
                if ci
                else _fmt(norm["iqm"]),
                "return mean ± std": f"{_fmt(ret['mean'])} ± {_fmt(ret['std'])}",
                "return IQM": _fmt(ret["iqm"]),
                "on-class": _fmt(a["on_class_rate"]["mean"]),
                "|err| mm": _fmt(a["mean_abs_error_mm"]["mean"]),
                "STOP": _fmt(a["stop_rate"]["mean"]),
                "env steps": _fmt(a["env_steps"]["mean"], 0),
                "train steps/s": _fmt(a["train_steps_per_s"]["mean"], 1),
                "act/s": _fmt(a["inference_actions_per_s"]["mean"], 0),
            }
        )
    return rows


def format_table(board: Mapping[str, Any]) -> str:
    """Markdown tables, one per env, ranked; then duplicates and failures."""
    lines = [f"leaderboard ({board['scale']}): {board['note']}", ""]
    for env_id in sorted({e["env_id"] for e in board["entries"]}):
        rows = table_rows(board, env_id)
        if not rows:
            continue
        header = list(rows[0])
        lines += [f"## {env_id}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r[h] for h in header) + " |" for r in rows]
        lines.append("")
    if board["duplicates"]:
        lines.append(f"{len(board['duplicates'])} duplicate seed result(s) kept once:")
        for d in board["duplicates"]:
            same = "identical" if d["identical_results"] else "DIFFERENT results"
            lines.append(
                f"  {d['agent']} {d['env_id']} budget {d['budget']} seed {d['seed']}: kept {d['kept']['source']}, "
                f"dropped {d['dropped']['source']} ({same})"
            )
    if board["failures"]:
        lines.append(f"{len(board['failures'])} failed job(s):")
        lines += [f"  {f['job_id']}: {f['error_type']}: {f['message']}" for f in board["failures"]]
    return "\n".join(lines).rstrip() + "\n"
