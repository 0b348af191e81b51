"""One self-contained HTML page of a leaderboard: ranked tables, plots, each entry's provenance.

Everything is inside the file (CSS inline, plots as base64 ``data:`` PNGs, no script or font from
anywhere else), so the page opens from disk, from a mail attachment or a CI artifact. A few lines
of inline script only record, once the page has loaded, how many of its images decoded
(``<body data-images-loaded="3/3">``): the browser test reads it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmarks.report import plots, table
from slice_env.atomic import atomic_write

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th { background: #f2f2f2; } td.name, th.name { text-align: left; }
tr.reference td { color: #555; background: #fafafa; }
.banner { padding: 0.8em 1em; border-left: 5px solid #c80; background: #fff6e0; margin: 1em 0; }
.banner.standard { border-color: #383; background: #eef8ee; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; }
.plots { display: grid; grid-template-columns: repeat(auto-fit, minmax(420px, 1fr)); gap: 1em; }
details { margin: 0.4em 0; } summary { cursor: pointer; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; font-size: 0.8em; }
"""

_SCRIPT = """
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var ok = images.filter(function (im) { return im.complete && im.naturalWidth > 0; }).length;
  document.body.setAttribute("data-images-loaded", ok + "/" + images.length);
});
"""


def _e(value: Any) -> str:
    return html.escape(str(value))


def _table(rows: Sequence[Mapping[str, str]], reference_agents: set[str]) -> str:
    if not rows:
        return "<p>no entries</p>"
    header = list(rows[0])
    cells = "".join(f'<th class="{"name" if h == "agent" else ""}">{_e(h)}</th>' for h in header)
    body = []
    for r in rows:
        name = r["agent"].removesuffix(table.PRIVILEGE_MARK)
        cls = ' class="reference"' if name in reference_agents and r["budget"] == "0" else ""
        tds = "".join(f'<td class="{"name" if h == "agent" else ""}">{_e(r[h])}</td>' for h in header)
        body.append(f"<tr{cls}>{tds}</tr>")
    return f"<table><thead><tr>{cells}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _image(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<figure><img alt="{_e(path.stem)}" src="data:image/png;base64,{data}"><figcaption>{_e(path.name)}</figcaption></figure>'


def _json_block(value: Any) -> str:
    return f"<pre>{_e(json.dumps(value, indent=2, sort_keys=True))}</pre>"


def _entry_details(entry: Mapping[str, Any]) -> str:
    prov = entry["provenance"]
    seeds_rows = "".join(
        "<tr>"
        + "".join(
            f"<td>{_e(v)}</td>"
            for v in (
                s["seed"],
                f"{s['metrics']['mean_return']:.3f}",
                "-" if s["normalized_score"] is None else f"{s['normalized_score']:.3f}",
                "-" if s["metrics"]["on_class_rate"] is None else f"{s['metrics']['on_class_rate']:.3f}",
                "-" if s["metrics"]["mean_abs_error_mm"] is None else f"{s['metrics']['mean_abs_error_mm']:.2f}",
                f"{s['metrics']['stop_rate']:.2f}",
                s["metrics"]["env_steps"],
                f"{s['metrics']['wall_time_s']:.1f}",
                s["started_utc"],
                s["finished_utc"],
                (s["provenance"].get("machine") or {}).get("hostname", "-"),
                (s["provenance"].get("git_commit") or "unknown")[:12],
            )
        )
        + "</tr>"
        for s in entry["seeds"]
    )
    head = "".join(
        f"<th>{h}</th>"
        for h in (
            "seed",
            "return",
            "normalised",
            "on-class",
            "|err| mm",
            "STOP",
            "env steps",
            "wall s",
            "started",
            "finished",
            "host",
            "commit",
        )
    )
    title = f"{table.agent_label(entry)} · {entry['env_id']} · budget {entry['budget']} · {len(entry['seeds'])} seed(s)"
    reads = table.privileged(entry)
    paired = entry.get("paired_difference")
    paired_text = ""
    if paired is not None:
        against = paired["against"]
        split = "; ".join(f"{v} {table.paired_cell(f)}" for v, f in paired["per_vegetable"].items())
        paired_text = (
            f"<p class='paired'>paired difference in mean return against {_e(against['agent'])} (budget "
            f"{against['budget']}), over {paired['n_pairs']} episode pairs of {paired['n_seeds']} seed(s): "
            f"{_e(table.paired_cell(paired))} (95 % CI); {_e(split)}.</p>"
        )
    return (
        f"<details><summary>{_e(title)}</summary>"
        f"<p class='privileged'>reads beyond the observation: {_e(reads or 'nothing (pixels and target only)')}</p>"
        f"{paired_text}"
        f"<p>{_e(entry['agent_description'])} ({_e(entry['agent_kind'])}); env version {_e(entry['env']['version'])}; "
        f"{entry['eval_episodes']} evaluation episodes per seed; commits {_e(', '.join(prov['git_commits']))}; "
        f"from {_e(prov['started_utc'])} to {_e(prov['finished_utc'])}; package versions "
        f"{'agree' if prov['package_versions_agree'] else 'DIFFER between seeds'}.</p>"
        f"<table><thead><tr>{head}</tr></thead><tbody>{seeds_rows}</tbody></table>"
        f"<p>env arguments</p>{_json_block(entry['env']['kwargs'])}"
        + (f"<p>agent origin</p>{_json_block(entry['agent_origin'])}" if entry.get("agent_origin") else "")
        + f"<p>hyperparameters</p>{_json_block(entry['hyperparameters'])}"
        f"<p>package versions</p>{_json_block(prov['package_versions'])}"
        f"<p>hardware</p>{_json_block(prov['hardware'])}"
        "</details>"
    )


def render(board: Mapping[str, Any], plot_paths: Sequence[Path] = ()) -> str:
    """The page as a string."""
    scale = board["scale"]
    envs = sorted({e["env_id"] for e in board["entries"]})
    references = {e["agent"] for e in board["entries"] if e["agent_kind"] == "reference"}
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>slice-bench leaderboard ({_e(scale)})</title><style>{_CSS}</style></head><body>",
        "<h1>slice-bench leaderboard</h1>",
        f"<div class='banner {'standard' if scale == 'standard' else ''}' id='scale-note'><b>{_e(scale)}</b>: "
        f"{_e(board['note'])}</div>",
        f"<p>schema {_e(board['schema_version'])}, created {_e(board['created_utc'])}; {len(board['entries'])} entries, "
        f"{sum(len(e['seeds']) for e in board['entries'])} seed results. Scores: {_e(board['statistics']['normalized_score'])}. "
        f"IQM: {_e(board['statistics']['iqm'])}; CI: {_e(board['statistics']['ci'])} "
        f"({board['statistics']['bootstrap_reps']} replicates).</p>",
    ]
    for env_id in envs:
        parts.append(f"<h2 id='env-{_e(env_id)}'>{_e(env_id)}</h2>")
        ref = board["references"].get(env_id)
        if ref:
            parts.append(f"<p>reference returns: random {ref['random']:.3f}, oracle {ref['oracle']:.3f}</p>")
        else:
            parts.append("<p>no random and oracle results for this env: no normalised scores (ranked by return)</p>")
        parts.append(_table(table.table_rows(board, env_id), references))
        note = table.privilege_note(board, env_id)
        if note:
            parts.append(f"<p class='privilege-note'>{_e(note)}</p>")
        if board.get("paired_against"):
            parts.append(
                f"<p>Δ return: the paired difference in mean return against {_e(board['paired_against'])}, episode by "
                f"episode ({_e(board['statistics'].get('paired_difference', ''))}).</p>"
            )
        per_vegetable = table.vegetable_rows(board, env_id)
        if per_vegetable:
            parts.append("<h3>per vegetable (the episodes split by what they sliced)</h3>")
            parts.append(_table(per_vegetable, references))
        parts += [f"<p>{_e(line)}</p>" for line in table.sample_efficiency_lines(board, env_id)]
        env_plots = [p for p in plot_paths if p.stem.endswith("_" + plots.safe_name(env_id))]
        if env_plots:
            parts.append("<div class='plots'>" + "".join(_image(p) for p in env_plots) + "</div>")
        parts.append("<h3>provenance of each entry</h3>")
        parts += [_entry_details(e) for e in table.ranked(board, env_id)]
    if board["overall"]:
        parts.append("<h2>all envs (normalised score, envs as strata)</h2>")
        rows = [
            {
                "agent": o["agent"],
                "budget": str(o["budget"]),
                "envs": str(len(o["envs"])),
                "IQM [95% CI]": f"{o['normalized_score_iqm']:.2f} [{o['normalized_score_iqm_ci95'][0]:.2f}, "
                f"{o['normalized_score_iqm_ci95'][1]:.2f}]",
                "mean": f"{o['normalized_score_mean']:.2f}",
            }
            for o in board["overall"]
        ]
        parts.append(_table(rows, set()))
    parts.append(f"<h2>duplicates ({len(board['duplicates'])})</h2>")
    parts.append(_json_block(board["duplicates"]) if board["duplicates"] else "<p>none</p>")
    parts.append(f"<h2>failed jobs ({len(board['failures'])})</h2>")
    parts.append(_json_block(board["failures"]) if board["failures"] else "<p>none</p>")
    parts.append(f"<h2>runs ({len(board['runs'])})</h2>")
    for run in board["runs"]:
        timing = run.get("timing", {})
        wall = timing.get("run_wall_time_s") or timing.get("executor_wall_time_s")
        parts.append(
            f"<details><summary>{_e(run['run_id'])} · {_e(run.get('preset') or 'no preset')} · "
            f"{_e(run.get('executor', {}).get('name', '?'))} · {'-' if wall is None else f'{wall:.0f} s'}</summary>"
            f"{_json_block(run)}</details>"
        )
    parts.append(f"<script>{_SCRIPT}</script></body></html>")
    return "\n".join(parts)


def write_page(board: Mapping[str, Any], path: str | Path, plot_paths: Sequence[Path] = ()) -> Path:
    """Writes the page atomically; returns its path."""
    text = render(board, [Path(p) for p in plot_paths])
    return atomic_write(path, lambda f: f.write(text))
