"""PNG figures of a leaderboard (matplotlib, Agg): sample efficiency, final scores, performance profiles.

Per env, written by :func:`write_plots` (``slice-bench plot``, and ``slice-bench run`` at the end):

* ``sample_efficiency_<env>.png``: IQM of the normalised score (the mean return where the env has
  no random/oracle reference) against the training budget, with its 95 % bootstrap CI as a band;
  reference policies as horizontal lines.
* ``final_scores_<env>.png``: each agent at its largest budget, IQM and 95 % CI.
* ``performance_profile_<env>.png``: the fraction of seeds whose score exceeds a threshold tau
  (rliable's score distribution), with pointwise 95 % CIs, at each agent's largest budget.
* ``probability_of_improvement_<env>.png``: P(row > column) at the largest budget.
* ``training_<agent>_<env>.png``, per agent whose seeds record ``train.diagnostics`` (the SB3
  agents: ``agents.sb3_diagnostics``): against env steps, the policy's action mean with its std as
  a band (in the ``[-1, 1]`` space the agent acts in), the share of actions at a bound (the
  executed ones and the deterministic ones), and the training episodes' mean return; one line
  per seed, one colour per budget.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import stats


def _save(fig: Any, path: Path) -> Path:
    """Writes the figure atomically (a reader never sees half a PNG) and closes it."""
    from slice_env.atomic import atomic_write  # lazy: the slice_env package loads mujoco and dm_control

    atomic_write(path, lambda f: fig.savefig(f, format="png"), binary=True)
    _pyplot().close(fig)
    return path


def _pyplot() -> Any:
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _score_key(board: Mapping[str, Any], env_id: str) -> tuple[str, str]:
    """(aggregate name, axis label): the normalised score where the env has references."""
    if env_id in board.get("references", {}):
        return "normalized_score", "normalised score (random 0, oracle 1)"
    return "mean_return", "mean evaluation return"


def _seed_values(entry: Mapping[str, Any], key: str) -> list[float]:
    if key == "normalized_score":
        return [s["normalized_score"] for s in entry["seeds"] if s["normalized_score"] is not None]
    return [s["metrics"][key] for s in entry["seeds"] if s["metrics"].get(key) is not None]


def safe_name(env_id: str) -> str:
    """The env id as used in the plot file names."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in env_id)


def _final_entries(entries: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    best: dict[str, Mapping[str, Any]] = {}
    for e in entries:
        if e["agent"] not in best or e["budget"] > best[e["agent"]]["budget"]:
            best[e["agent"]] = e
    return list(best.values())


def _title(board: Mapping[str, Any], text: str) -> str:
    return f"{text}\n[{board['scale']} scale]" if board.get("scale") == "smoke" else text


def sample_efficiency(board: Mapping[str, Any], env_id: str, path: Path) -> Path:
    """Score against budget per learning agent, references as lines."""
    plt = _pyplot()
    key, label = _score_key(board, env_id)
    entries = [e for e in board["entries"] if e["env_id"] == env_id]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    learners = sorted({e["agent"] for e in entries if e["budget"] > 0})
    for i, agent in enumerate(learners):
        points = sorted((e for e in entries if e["agent"] == agent and e["budget"] > 0), key=lambda e: e["budget"])
        x = [e["budget"] for e in points]
        y = [e["aggregates"][key]["iqm"] for e in points]
        ci = [e["aggregates"][key]["iqm_ci95"] or [v, v] for e, v in zip(points, y, strict=True)]
        color = colors[i % len(colors)]
        ax.plot(x, y, "o-", color=color, label=agent)
        ax.fill_between(x, [c[0] for c in ci], [c[1] for c in ci], color=color, alpha=0.2)
    for j, e in enumerate(sorted((e for e in entries if e["budget"] == 0), key=lambda e: e["agent"])):
        value = e["aggregates"][key]["iqm"]
        if value is not None:
            ax.axhline(
                value, color="0.3", linestyle=("--", ":", "-.")[j % 3], linewidth=1, label=f"{e['agent']} (reference)"
            )
    if learners and len({e["budget"] for e in entries if e["budget"] > 0}) > 1:
        ax.set_xscale("log")
    ax.set_xlabel("training budget (env steps)")
    ax.set_ylabel(f"IQM {label}")
    ax.set_title(_title(board, f"{env_id}: sample efficiency (IQM, 95 % CI)"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def final_scores(board: Mapping[str, Any], env_id: str, path: Path) -> Path:
    """IQM and 95 % CI per agent at its largest budget."""
    plt = _pyplot()
    key, label = _score_key(board, env_id)
    entries = sorted(
        _final_entries([e for e in board["entries"] if e["env_id"] == env_id]),
        key=lambda e: e["aggregates"][key]["iqm"] if e["aggregates"][key]["iqm"] is not None else -np.inf,
    )
    fig, ax = plt.subplots(figsize=(6.4, 0.6 + 0.45 * max(len(entries), 1)), dpi=110)
    for i, e in enumerate(entries):
        agg = e["aggregates"][key]
        if agg["iqm"] is None:
            continue
        lo, hi = agg["iqm_ci95"] or [agg["iqm"], agg["iqm"]]
        color = "0.5" if e["budget"] == 0 else "C0"
        ax.errorbar(agg["iqm"], i, xerr=[[agg["iqm"] - lo], [hi - agg["iqm"]]], fmt="o", color=color, capsize=4)
    ax.set_yticks(range(len(entries)))
    ax.set_yticklabels(
        [f"{e['agent']} ({e['budget']} steps)" if e["budget"] else f"{e['agent']} (reference)" for e in entries]
    )
    ax.set_xlabel(f"IQM {label}")
    ax.set_title(_title(board, f"{env_id}: final scores (IQM, 95 % CI)"))
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _save(fig, path)


def performance_profile(board: Mapping[str, Any], env_id: str, path: Path) -> Path:
    """Fraction of seeds above each threshold, per agent at its largest budget."""
    plt = _pyplot()
    key, label = _score_key(board, env_id)
    entries = sorted(_final_entries([e for e in board["entries"] if e["env_id"] == env_id]), key=lambda e: e["agent"])
    values = [v for e in entries for v in _seed_values(e, key)]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    if values:
        lo, hi = min(values), max(values)
        pad = 0.05 * (hi - lo if hi > lo else 1.0)
        tau = np.linspace(lo - pad, hi + pad, 101)
        reps = int(board["statistics"]["bootstrap_reps"])
        seed = int(board["statistics"]["bootstrap_seed"])
        for i, e in enumerate(entries):
            scores = _seed_values(e, key)
            if not scores:
                continue
            curve = stats.performance_profile(scores, tau)
            low, high = stats.performance_profile_ci(scores, tau, reps=min(reps, 1000), seed=seed)
            color = f"C{i % 10}"
            ax.plot(
                tau, curve, color=color, label=f"{e['agent']} ({e['budget']})" if e["budget"] else f"{e['agent']} (ref)"
            )
            ax.fill_between(tau, low, high, color=color, alpha=0.15)
    ax.set_xlabel(f"{label} threshold tau")
    ax.set_ylabel("fraction of seeds with score > tau")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(_title(board, f"{env_id}: performance profile (95 % CI)"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def improvement_matrix(board: Mapping[str, Any], env_id: str, path: Path) -> Path:
    """P(row agent > column agent) at the largest budget that the most agents share (references
    included): with PPO and A2C alone at 100k, the standard leaderboard's matrix is at 20k."""
    plt = _pyplot()
    agents_at: dict[int, set[str]] = {}
    for c in board["comparisons"]:
        if c["env_id"] == env_id:
            agents_at.setdefault(c["budget"], set()).update((c["x"]["agent"], c["y"]["agent"]))
    top = max(agents_at, key=lambda b: (len(agents_at[b]), b)) if agents_at else 0
    comps = [c for c in board["comparisons"] if c["env_id"] == env_id and c["budget"] == top]
    names = sorted({c["x"]["agent"] for c in comps} | {c["y"]["agent"] for c in comps})
    index = {n: i for i, n in enumerate(names)}
    matrix = np.full((len(names), len(names)), np.nan)
    for c in comps:
        i, j = index[c["x"]["agent"]], index[c["y"]["agent"]]
        matrix[i, j] = c["probability_of_improvement"]
        matrix[j, i] = 1.0 - c["probability_of_improvement"]
    fig, ax = plt.subplots(figsize=(1.6 + 0.7 * max(len(names), 1), 1.2 + 0.6 * max(len(names), 1)), dpi=110)
    image = ax.imshow(matrix, vmin=0, vmax=1, cmap="RdBu")
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(matrix[i, j]):
                shade = "white" if abs(matrix[i, j] - 0.5) > 0.3 else "black"
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7, color=shade)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=45, ha="right")
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names)
    ax.set_title(_title(board, f"{env_id}: P(row > column), budget {top}"), fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    return _save(fig, path)


def _diagnosed_agents(board: Mapping[str, Any], env_id: str) -> list[str]:
    return sorted(
        {
            e["agent"]
            for e in board["entries"]
            if e["env_id"] == env_id and any("diagnostics" in s.get("train", {}) for s in e["seeds"])
        }
    )


def _column(points: Mapping[str, list[Any]], name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(env steps, values)`` where the column has a value."""
    pairs = [(x, y) for x, y in zip(points["env_steps"], points.get(name, []), strict=False) if y is not None]
    if not pairs:
        return np.zeros(0), np.zeros(0)
    x, y = zip(*pairs, strict=True)
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)


def training_diagnostics(board: Mapping[str, Any], env_id: str, agent: str, path: Path) -> Path:
    """One agent's training, per seed and budget: action mean +- std, the share at a bound, the returns."""
    plt = _pyplot()
    entries = sorted(
        (e for e in board["entries"] if e["env_id"] == env_id and e["agent"] == agent), key=lambda e: e["budget"]
    )
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 7.2), dpi=110, sharex=True)
    interface = ""
    for i, entry in enumerate(entries):
        color = f"C{i % 10}"
        interface = interface or str(entry.get("hyperparameters", {}).get("action_space", ""))
        for j, seed in enumerate(entry["seeds"]):
            diagnostics = seed.get("train", {}).get("diagnostics")
            if not diagnostics:
                continue
            points = diagnostics["points"]
            label = f"budget {entry['budget']}" if j == 0 else None
            x, mean = _column(points, "action_mean")
            _, std = _column(points, "action_std")
            if x.size:
                axes[0].plot(x, mean, color=color, linewidth=1, label=label)
                if std.size == mean.size:
                    axes[0].fill_between(x, mean - std, mean + std, color=color, alpha=0.12, linewidth=0)
            x, share = _column(points, "at_bound_share")
            axes[1].plot(x, share, color=color, linewidth=1, label=f"{label}: executed" if label else None)
            x, share = _column(points, "mode_at_bound_share")
            axes[1].plot(x, share, color=color, linewidth=1, linestyle="--", label=f"{label}: mode" if label else None)
            x, returns = _column(points, "return_mean")
            axes[2].plot(x, returns, color=color, linewidth=1, marker=".", markersize=3, label=label)
    for bound in (-1.0, 1.0):
        axes[0].axhline(bound, color="0.4", linewidth=0.8, linestyle=":")
    space = f", {interface} action space" if interface else ""
    axes[0].set_ylabel("action in [-1, 1]: mean ± std")
    axes[1].set_ylabel("share at a bound")
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_ylabel("training return (mean)")
    axes[2].set_xlabel("env steps")
    axes[0].set_title(_title(board, f"{agent} on {env_id}: training (one line per seed{space})"), fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def write_plots(board: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Writes every figure of every env into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for env_id in sorted({e["env_id"] for e in board["entries"]}):
        name = safe_name(env_id)
        paths.append(sample_efficiency(board, env_id, out / f"sample_efficiency_{name}.png"))
        paths.append(final_scores(board, env_id, out / f"final_scores_{name}.png"))
        paths.append(performance_profile(board, env_id, out / f"performance_profile_{name}.png"))
        if any(c["env_id"] == env_id for c in board["comparisons"]):
            paths.append(improvement_matrix(board, env_id, out / f"probability_of_improvement_{name}.png"))
        for agent in _diagnosed_agents(board, env_id):
            paths.append(training_diagnostics(board, env_id, agent, out / f"training_{safe_name(agent)}_{name}.png"))
    return paths
