"""The leaderboard as tables: its entries ranked per env, for ``leaderboard show`` and the HTML page.

An agent that reads more than the observation (``privileged``: naive, the oracles) is marked
``naive†``, with a footnote under the table saying what each one reads; where the leaderboard
holds paired differences (schema 1.3.0), a column gives each entry's against ``paired_against``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from agents.registry import UnknownAgentError, get_spec

PRIVILEGE_MARK = "†"
"""Follows the name of an agent that reads more than the observation (pixels and target)."""


def ranked(board: Mapping[str, Any], env_id: str) -> list[Mapping[str, Any]]:
    """The env's entries, best first: by IQM normalised score, then IQM return (entries without a score last)."""

    def key(e: Mapping[str, Any]) -> tuple[float, float]:
        norm = e["aggregates"]["normalized_score"]["iqm"]
        ret = e["aggregates"]["mean_return"]["iqm"]
        return (-(norm if norm is not None else float("-inf")), -(ret if ret is not None else float("-inf")))

    return sorted((e for e in board["entries"] if e["env_id"] == env_id), key=key)


def _fmt(value: Any, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def privileged(entry: Mapping[str, Any]) -> str:
    """What the entry's agent reads beyond the observation (``""``: nothing). A leaderboard made
    before entries carried it (schema < 1.3.0) gets it from the registry (``""`` if unregistered)."""
    if "privileged" in entry:
        return str(entry["privileged"])
    try:
        return get_spec(entry["agent"]).privileged
    except UnknownAgentError:
        return ""


SCORED = " (scored)"
"""After the name of an agent that the harness did not train (``slice-bench score``: its budget as stated)."""


def scored(entry: Mapping[str, Any]) -> bool:
    """Whether the harness did not train the entry's agent (a policy scored with ``slice-bench score``)."""
    return (entry.get("agent_origin") or {}).get("trained_by_harness") is False


def agent_label(entry: Mapping[str, Any]) -> str:
    """The agent's name, with :data:`PRIVILEGE_MARK` when it reads more than the observation and
    :data:`SCORED` when the harness did not train it."""
    return entry["agent"] + (PRIVILEGE_MARK if privileged(entry) else "") + (SCORED if scored(entry) else "")


def privilege_note(board: Mapping[str, Any], env_id: str) -> str | None:
    """The footnote of the † marks of the env's table (``None`` when no entry has one)."""
    reads = {e["agent"]: privileged(e) for e in ranked(board, env_id)}
    named = [f"{agent}: {text}" for agent, text in sorted(reads.items()) if text]
    if not named:
        return None
    return (
        f"{PRIVILEGE_MARK} reads more than the observation (the pixels and the target class), which the learned "
        f"agents see alone: {'; '.join(named)}."
    )


def _signed(value: float) -> str:
    return f"{value:+.2f}"


def paired_cell(paired: Mapping[str, Any] | None, entry: Mapping[str, Any] | None = None) -> str:
    """A paired difference as ``+0.12 [+0.03, +0.21]`` (``reference`` for the reference itself)."""
    if paired is None:
        return "-"
    against = paired.get("against")
    if entry is not None and against == {"agent": entry["agent"], "budget": entry["budget"]}:
        return "reference"
    low, high = paired["ci95"]
    return f"{_signed(paired['mean_return'])} [{_signed(low)}, {_signed(high)}]"


def paired_header(board: Mapping[str, Any], prefix: str = "") -> str | None:
    """The paired-difference column's title (``None``: the leaderboard holds none, schema < 1.3.0)."""
    against = board.get("paired_against")
    return None if against is None else f"{prefix}Δ return vs {against} [95% CI]"


def _command_spread(entry: Mapping[str, Any]) -> str:
    """The std of the commands over each seed's evaluation episodes, mean over seeds, in mm, and how
    many seeds ended in a constant policy (the jobs' ``metrics.commands``)."""
    spreads = [s["metrics"].get("commands") for s in entry["seeds"]]
    spreads = [c for c in spreads if c and c.get("std_mm") is not None]  # None: a seed that never commanded
    if not spreads:
        return "-"
    cell = _fmt(sum(c["std_mm"] for c in spreads) / len(spreads), 1)
    constant = sum(bool(c["constant_policy"]) for c in spreads)
    return f"{cell}, {constant} constant" if constant else cell


def table_rows(board: Mapping[str, Any], env_id: str) -> list[dict[str, str]]:
    """The ranked table's cells for one env (used by ``leaderboard show`` and the HTML page); ``cmd
    std mm`` is the spread of the commands over the evaluation episodes (:func:`_command_spread`)."""
    rows = []
    header = paired_header(board)
    for rank, e in enumerate(ranked(board, env_id), start=1):
        a = e["aggregates"]
        norm = a["normalized_score"]
        ci = norm.get("iqm_ci95")
        ret = a["mean_return"]
        rows.append(
            {
                "rank": str(rank),
                "agent": agent_label(e),
                "budget": str(e["budget"]),
                "seeds": str(len(e["seeds"])),
                "normalized IQM [95% CI]": f"{_fmt(norm['iqm'])} [{_fmt(ci[0])}, {_fmt(ci[1])}]"
                if ci
                else _fmt(norm["iqm"]),
                "return mean ± std": f"{_fmt(ret['mean'])} ± {_fmt(ret['std'])}",
                "return IQM": _fmt(ret["iqm"]),
                **({header: paired_cell(e.get("paired_difference"), e)} if header else {}),
                "on-class": _fmt(a["on_class_rate"]["mean"]),
                "|err| mm": _fmt(a["mean_abs_error_mm"]["mean"]),
                "STOP": _fmt(a["stop_rate"]["mean"]),
                "cmd std mm": _command_spread(e),
                "env steps": _fmt(a["env_steps"]["mean"], 0),
                "train steps/s": _fmt(a["train_steps_per_s"]["mean"], 1),
                "act/s": _fmt(a["inference_actions_per_s"]["mean"], 0),
            }
        )
    return rows


def vegetable_rows(board: Mapping[str, Any], env_id: str) -> list[dict[str, str]]:
    """The env's entries (ranked as in :func:`table_rows`) on each vegetable's episodes: IQM
    normalised score with its 95 % CI, the paired difference in mean return on that vegetable's
    episodes (where the leaderboard holds them), on-class rate and mean |actual - target| (means
    over seeds); empty when no entry splits its episodes by vegetable."""
    entries = ranked(board, env_id)
    vegetables = sorted({v for e in entries for v in e.get("per_vegetable", {})})
    if not vegetables:
        return []
    rows = []
    for e in entries:
        row = {"agent": agent_label(e), "budget": str(e["budget"])}
        for vegetable in vegetables:
            header = paired_header(board, f"{vegetable} ")
            figures = e.get("per_vegetable", {}).get(vegetable)
            if figures is None:
                row[f"{vegetable} normalized"] = "-"
                if header:
                    row[header] = "-"
                row.update({f"{vegetable} on-class": "-", f"{vegetable} |err| mm": "-"})
                continue
            norm = figures["normalized_score"]
            ci = norm.get("iqm_ci95")
            row[f"{vegetable} normalized"] = (
                f"{_fmt(norm['iqm'])} [{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else _fmt(norm["iqm"])
            )
            if header:
                paired = e.get("paired_difference")
                split = (paired or {}).get("per_vegetable", {}).get(vegetable)
                row[header] = paired_cell(split and {**split, "against": paired["against"]}, e)  # type: ignore[index]  # split is set only from paired
            row[f"{vegetable} on-class"] = _fmt(figures["on_class_rate"]["mean"])
            row[f"{vegetable} |err| mm"] = _fmt(figures["mean_abs_error_mm"]["mean"])
        rows.append(row)
    return rows


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # a bare pipe inside a cell would split it (|err| mm)


def _markdown(rows: list[dict[str, str]], escape: bool = True) -> list[str]:
    cell = _cell if escape else str
    header = list(rows[0])
    return [
        "| " + " | ".join(map(cell, header)) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(cell(r[h]) for h in header) + " |" for r in rows),
    ]


def _paired_figure(paired: Mapping[str, Any]) -> str:
    low, high = paired["ci95"]
    return f"{_signed(paired['mean_return'])} [{_signed(low)}, {_signed(high)}]"


def _efficiency_line(row: Mapping[str, Any]) -> str:
    """The sentence of a sample-efficiency row made from paired differences (schema >= 1.3.0)."""
    base = f"{row['agent']} at {row['budget']} env steps"
    if not row["paired_available"]:
        return f"Sample efficiency: no paired differences against {base} (the job records hold no episodes)."
    if row["best"] is None:
        last = []
        for n in row["model_free"]:
            largest = n["paired"][-1]
            figure = _paired_figure(largest) if largest["ci95"] is not None else "-"
            last.append(f"{n['agent']} {largest['budget']} {figure}")
        return (
            f"Sample efficiency: every model-free agent stays below {base} at the budgets measured: the paired "
            f"difference in mean return (episode by episode, 95 % CI) at each one's largest budget is "
            f"{', '.join(last)}."
        )
    best = next(n for n in row["model_free"] if n["agent"] == row["best"])
    at = next(p for p in best["paired"] if p["budget"] == row["budget_needed"])
    return (
        f"Sample efficiency: against {base}, {row['best']} is first not below it at {row['budget_needed']} env "
        f"steps ({row['ratio']:g} times as many): its paired difference in mean return there, episode by episode, is "
        f"{_paired_figure(at)} (95 % CI)."
    )


def sample_efficiency_lines(board: Mapping[str, Any], env_id: str) -> list[str]:
    """One sentence per model-based agent of the env: the first budget at which a model-free agent is
    no longer below its score at its smallest budget (by the paired difference; by the IQM normalised
    score in a leaderboard made before 1.3.0)."""
    lines = []
    for row in board.get("sample_efficiency", []):
        if row["env_id"] != env_id:
            continue
        if "criterion" in row:
            lines.append(_efficiency_line(row))
            continue
        reach = (
            f"{row['agent']}'s IQM normalised score at {row['budget']} env steps ({row['normalized_score_iqm']:.2f})"
        )
        if row["best"] is None:
            measured = ", ".join(f"{n['agent']} {n['largest_budget']}" for n in row["model_free"])
            lines.append(
                f"Sample efficiency: no model-free agent reaches {reach} at the budgets measured (up to: {measured})."
            )
        else:
            lines.append(
                f"Sample efficiency: {row['best']} needs {row['budget_needed']} env steps to reach {reach}: "
                f"{row['ratio']:g} times as many."
            )
    return lines


def format_markdown(
    board: Mapping[str, Any], heading: str = "###", per_vegetable: bool = True, escape: bool = True
) -> str:
    """The ranked tables only, one per env and (``per_vegetable``) one per env and vegetable, under
    ``heading`` titles, the footnote of the privileged agents (:func:`privilege_note`) and the
    sample-efficiency sentences (:func:`sample_efficiency_lines`);
    ``escape=False`` leaves the pipes inside cells bare (for a terminal, not a markdown page)."""
    lines: list[str] = []
    for env_id in sorted({e["env_id"] for e in board["entries"]}):
        rows = table_rows(board, env_id)
        if not rows:
            continue
        lines += [f"{heading} {env_id}", "", *_markdown(rows, escape), ""]
        note = privilege_note(board, env_id)
        if note:
            lines += [note, ""]
        split = vegetable_rows(board, env_id) if per_vegetable else []
        if split:
            lines += [f"{heading} {env_id}, per vegetable", "", *_markdown(split, escape), ""]
        efficiency = sample_efficiency_lines(board, env_id)
        if efficiency:
            lines += [*efficiency, ""]
    return "\n".join(lines).rstrip() + "\n"


def format_table(board: Mapping[str, Any]) -> str:
    """Markdown tables, one per env, ranked (:func:`format_markdown`); then duplicates and failures."""
    lines = [f"leaderboard ({board['scale']}): {board['note']}", "", format_markdown(board, "##", escape=False)]
    if any(SCORED in row["agent"] for env in {e["env_id"] for e in board["entries"]} for row in table_rows(board, env)):
        lines.append(f"{SCORED.strip()}: scored with slice-bench score, trained outside the harness; budget as stated")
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


#: The lines that frame a leaderboard's markdown inside a page such as the README.
BLOCK_BEGIN = "<!-- leaderboard:begin -->"
BLOCK_END = "<!-- leaderboard:end -->"


def _block_span(text: str) -> tuple[int, int]:
    """Where the block's content lies: after the line ``BLOCK_BEGIN``, up to the line ``BLOCK_END``;
    exactly one such pair, each marker a line of its own."""
    lines = text.splitlines(keepends=True)
    begins = [i for i, line in enumerate(lines) if line.strip() == BLOCK_BEGIN]
    ends = [i for i, line in enumerate(lines) if line.strip() == BLOCK_END]
    if len(begins) != 1 or len(ends) != 1 or ends[0] < begins[0]:
        raise ValueError(
            f"needs exactly one {BLOCK_BEGIN} line followed by one {BLOCK_END} line (found {len(begins)} and "
            f"{len(ends)}): put the two lines where the tables go"
        )
    start = sum(len(line) for line in lines[: begins[0] + 1])
    stop = sum(len(line) for line in lines[: ends[0]])
    return start, stop


def embedded_markdown(text: str) -> str:
    """The markdown between :data:`BLOCK_BEGIN` and :data:`BLOCK_END` in ``text``, without the framing newlines."""
    start, stop = _block_span(text)
    return text[start:stop].strip("\n") + "\n"


def embed_markdown(text: str, board: Mapping[str, Any], heading: str = "####", per_vegetable: bool = False) -> str:
    """``text`` with its leaderboard block replaced by :func:`format_markdown` of ``board`` (by default
    without the per-vegetable tables, which the page and ``leaderboard show`` give)."""
    start, stop = _block_span(text)
    return text[:start] + format_markdown(board, heading, per_vegetable) + text[stop:]
