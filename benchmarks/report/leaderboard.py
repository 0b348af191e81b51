"""The leaderboard JSON: built from job results and validated against its JSON Schema.

One entry per (agent, env, budget) holds the per-seed results (each with its own provenance:
commit, package versions, machine, start/end time), the aggregates over seeds (mean, std, IQM
with a 95 % stratified bootstrap CI; ``benchmarks.report.stats``), the normalised score
``(R - random) / (oracle - random)`` per env, the agent's hyperparameters and the env's
arguments and version. ``comparisons`` holds the probability of improvement between agents at
the same env and budget (reference policies, budget 0, join every budget's comparisons), and
``overall`` the IQM of the normalised score over all envs (strata = envs) when there are several,
and ``sample_efficiency`` how many env steps the model-free agents need to reach each
model-based agent's score at its smallest budget (:func:`sample_efficiency`).
The normalised score's floor and ceiling are the agents whose registry spec says so
(``AgentSpec.score_reference``: random and oracle).

The format is versioned (``schema_version``) and described by
``benchmarks/report/schemas/leaderboard.schema.json``; :func:`write` refuses to write a file that
does not validate. ``benchmarks.report.merge`` pools several leaderboards.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from itertools import combinations
from pathlib import Path
from typing import Any

from agents.registry import UnknownAgentError, get_spec, score_references
from benchmarks.harness.spec import JobSpec
from benchmarks.provenance import utc_now
from benchmarks.report import stats
from slice_env.records import to_jsonable, write_json_atomic

FORMAT = "slice-bench-leaderboard"
SCHEMA_VERSION = "1.2.0"
SCHEMA_PATH = Path(__file__).resolve().parent / "schemas" / "leaderboard.schema.json"
# Metrics aggregated with an IQM and its bootstrap CI (scores), and those summarised without (bookkeeping).
SCORE_METRICS = ("mean_return", "normalized_score", "on_class_rate", "mean_abs_error_mm", "stop_rate")
BOOKKEEPING_METRICS = (
    "env_steps",
    "mean_slices",
    "wall_time_s",
    "train_wall_time_s",
    "train_steps_per_s",
    "eval_steps_per_s",
    "inference_actions_per_s",
)
REFERENCE_KEYS = {"floor": "random", "ceiling": "oracle"}
"""Where ``references`` holds the floor's and the ceiling's mean return (the schema's names)."""
SCALE_NOTES = {
    "smoke": "smoke-scale numbers: tiny budgets and few seeds that check the pipeline end to end; "
    "they say nothing about how good an agent can get",
    "standard": "the standard leaderboard: 5 seeds, budgets up to 20k env steps (PPO and A2C to 100k), 50 evaluation episodes per seed",
    "custom": "a custom configuration (see each run's config)",
    "mixed": "merged from runs of different scales (see each run's config)",
}


class LeaderboardError(ValueError):
    """A leaderboard that is invalid, or leaderboards that cannot be merged; the message says why."""


# ------------------------------------------------------------------------------------ schema
def schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of the leaderboard format."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


def validate(board: Mapping[str, Any]) -> None:
    """Checks a leaderboard against the JSON Schema.

    Raises:
        LeaderboardError: naming the first offending place and what the schema wanted there.
    """
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(to_jsonable(board)), key=lambda e: list(e.absolute_path))
    if errors:
        err = errors[0]
        where = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        more = f" (and {len(errors) - 1} more problem(s))" if len(errors) > 1 else ""
        raise LeaderboardError(f"leaderboard does not match schema {SCHEMA_VERSION} at {where}: {err.message}{more}")


def load(path: str | Path) -> dict[str, Any]:
    """Reads and validates a leaderboard file."""
    try:
        board = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise LeaderboardError(f"cannot read leaderboard {path}: {err}") from None
    try:
        validate(board)
    except LeaderboardError as err:
        raise LeaderboardError(f"{path}: {err}") from None
    return board


def write(board: Mapping[str, Any], path: str | Path) -> Path:
    """Validates, then writes atomically."""
    validate(board)
    return write_json_atomic(path, board)


# --------------------------------------------------------------------------------- assembling
def _hash(value: Any) -> str:
    return hashlib.sha256(json.dumps(to_jsonable(value), sort_keys=True, separators=(",", ":")).encode()).hexdigest()[
        :16
    ]


def _entry_config(identity: Mapping[str, Any]) -> dict[str, Any]:
    """What must agree between seeds pooled in one entry: the job identity less the seed."""
    return {k: v for k, v in identity.items() if k != "seed"}


def seed_row_from_job(record: Mapping[str, Any]) -> dict[str, Any]:
    """One per-seed row of the leaderboard from a job result file (``status == "ok"``)."""
    spec = JobSpec.from_dict(record["spec"])
    identity = spec.identity()
    prov = record.get("provenance", {})
    return to_jsonable(
        {
            "agent": spec.agent,
            "env_id": spec.env_id,
            "budget": spec.budget,
            "seed": spec.seed,
            "job_id": record["job_id"],
            "run_id": record.get("run_id"),
            "fingerprint": record["fingerprint"],
            "config_hash": _hash(_entry_config(identity)),
            "hyperparameters_hash": _hash(_stable_hyperparameters(record.get("hyperparameters", {}))),
            "started_utc": record["started_utc"],
            "finished_utc": record["finished_utc"],
            "metrics": record["metrics"],
            "train": record.get("train", {}),
            "inference": record.get("inference", {}),
            "provenance": {
                "git_commit": prov.get("git_commit"),
                "package_versions": prov.get("package_versions", {}),
                "machine": prov.get("machine", {}),
                "load_average_1m_start": prov.get("load_average_1m_start"),
            },
            "_entry": {
                "identity": _entry_config(identity),
                "hyperparameters": record.get("hyperparameters", {}),
                "env": record.get("env", {}),
            },
        }
    )


def _stable_hyperparameters(h: Mapping[str, Any]) -> Any:
    # The parameter count and library version are results/provenance, not settings.
    return {k: v for k, v in h.items() if k not in ("policy_parameters", "stable_baselines3")}


def _summaries(rows: Sequence[Mapping[str, Any]], reps: int, seed: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in SCORE_METRICS:
        values = [r["normalized_score"] if name == "normalized_score" else r["metrics"].get(name) for r in rows]
        out[name] = stats.summarize(values, reps=reps, seed=seed, with_ci=True)
    for name in BOOKKEEPING_METRICS:
        out[name] = stats.summarize([r["metrics"].get(name) for r in rows], with_ci=False)
    return out


def _references(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Per env: the mean return (over their seeds) of the floor and the ceiling of the normalised
    score (``AgentSpec.score_reference``), where both exist, under the schema's keys ``random`` and
    ``oracle`` (``REFERENCE_KEYS``)."""
    role_of = {name: role for role, name in score_references().items()}
    refs: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        role = role_of.get(r["agent"])
        if role is not None:
            refs.setdefault(r["env_id"], {}).setdefault(REFERENCE_KEYS[role], []).append(r["metrics"]["mean_return"])
    return {
        env: {key: sum(v) / len(v) for key, v in d.items()}
        for env, d in refs.items()
        if set(d) == set(REFERENCE_KEYS.values())
    }


PER_VEGETABLE_METRICS = ("normalized_score", "mean_return", "on_class_rate", "mean_abs_error_mm")
"""The figures an entry gives per vegetable (``per_vegetable``), from the jobs' ``metrics.per_vegetable``."""


def _references_per_vegetable(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per env and vegetable: the references' mean return over their seeds on that vegetable's
    episodes (from job records that split their episodes by vegetable)."""
    role_of = {name: role for role, name in score_references().items()}
    refs: dict[str, dict[str, dict[str, list[float]]]] = {}
    for r in rows:
        role = role_of.get(r["agent"])
        for vegetable, figures in (r["metrics"].get("per_vegetable") or {}).items():
            if role is not None:
                per = refs.setdefault(r["env_id"], {}).setdefault(vegetable, {})
                per.setdefault(REFERENCE_KEYS[role], []).append(figures["mean_return"])
    return {
        env: {
            vegetable: {key: sum(v) / len(v) for key, v in d.items()}
            for vegetable, d in per_env.items()
            if set(d) == set(REFERENCE_KEYS.values())
        }
        for env, per_env in refs.items()
    }


def _per_vegetable(
    group: Sequence[Mapping[str, Any]], refs: Mapping[str, Mapping[str, float]], reps: int, seed: int
) -> dict[str, Any] | None:
    """An entry's figures per vegetable (IQM and CI over seeds), when every seed's record splits them."""
    splits = [r["metrics"].get("per_vegetable") for r in group]
    if not all(splits):
        return None
    out: dict[str, Any] = {}
    for vegetable in sorted(set.intersection(*(set(s) for s in splits))):
        figures = [s[vegetable] for s in splits]
        ref = refs.get(vegetable)
        values = {
            "normalized_score": [
                stats.normalized_score(f["mean_return"], ref["random"], ref["oracle"]) if ref else None for f in figures
            ],
            **{name: [f.get(name) for f in figures] for name in PER_VEGETABLE_METRICS if name != "normalized_score"},
        }
        out[vegetable] = {
            "episodes": [int(f["episodes"]) for f in figures],
            **{
                name: stats.summarize(values[name], reps=reps, seed=seed, with_ci=True)
                for name in PER_VEGETABLE_METRICS
            },
        }
    return out


def assemble(
    rows: Iterable[Mapping[str, Any]],
    runs: Sequence[Mapping[str, Any]] = (),
    failures: Sequence[Mapping[str, Any]] = (),
    duplicates: Sequence[Mapping[str, Any]] = (),
    scale: str = "custom",
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
    sources: Sequence[str] = (),
) -> dict[str, Any]:
    """Groups per-seed rows into entries and computes every aggregate.

    Raises:
        LeaderboardError: seeds of one (agent, env, budget) made with different settings.
    """
    rows = [dict(r) for r in rows]
    refs = _references(rows)
    refs_per_vegetable = _references_per_vegetable(rows)
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for r in rows:
        ref = refs.get(r["env_id"])
        r["normalized_score"] = (
            stats.normalized_score(r["metrics"]["mean_return"], ref["random"], ref["oracle"]) if ref else None
        )
        groups.setdefault((r["agent"], r["env_id"], int(r["budget"])), []).append(r)
    entries = []
    for (agent, env_id, budget), group in sorted(groups.items()):
        group.sort(key=lambda r: r["seed"])
        for field_name in ("config_hash", "hyperparameters_hash"):
            values = {r[field_name] for r in group}
            if len(values) > 1:
                raise LeaderboardError(
                    f"the seeds of ({agent}, {env_id}, budget {budget}) were made with different "
                    f"{'settings' if field_name == 'config_hash' else 'hyperparameters'} ({sorted(values)}): "
                    "they are different experiments and cannot be pooled; merge leaderboards of the same configuration"
                )
        seeds = [r["seed"] for r in group]
        if len(set(seeds)) != len(seeds):
            raise LeaderboardError(f"({agent}, {env_id}, budget {budget}) has seed(s) twice: {seeds}")
        first = group[0]["_entry"]
        try:
            spec = get_spec(agent)
        except UnknownAgentError:  # a merged leaderboard may hold agents this checkout does not register
            spec = None
        machines = {
            _hash([r["provenance"]["machine"].get(k) for k in ("cpu_model", "cpu_count", "hostname")]): {
                k: r["provenance"]["machine"].get(k) for k in ("hostname", "cpu_model", "cpu_count", "platform")
            }
            for r in group
        }
        per_vegetable = _per_vegetable(group, refs_per_vegetable.get(env_id, {}), bootstrap_reps, bootstrap_seed)
        entries.append(
            {
                "agent": agent,
                "agent_kind": spec.kind if spec else "unregistered",
                "agent_description": spec.description if spec else "",
                "env_id": env_id,
                "budget": budget,
                "eval_episodes": int(first["identity"]["eval_episodes"]),
                "config_hash": group[0]["config_hash"],
                "env": {
                    "id": env_id,
                    "version": first["identity"]["env_version"],
                    "kwargs": first["identity"]["env_kwargs"],
                },
                "overrides": first["identity"]["overrides"],
                "hyperparameters": first["hyperparameters"],
                "seeds": [{k: v for k, v in r.items() if k != "_entry"} for r in group],
                "aggregates": _summaries(group, bootstrap_reps, bootstrap_seed),
                **({"per_vegetable": per_vegetable} if per_vegetable is not None else {}),
                "provenance": {
                    "git_commits": sorted({r["provenance"]["git_commit"] or "unknown" for r in group}),
                    "package_versions": group[0]["provenance"]["package_versions"],
                    "package_versions_agree": len({_hash(r["provenance"]["package_versions"]) for r in group}) == 1,
                    "hardware": list(machines.values()),
                    "started_utc": min(r["started_utc"] for r in group),
                    "finished_utc": max(r["finished_utc"] for r in group),
                },
            }
        )
    board = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "created_utc": utc_now(),
        "scale": scale,
        "note": SCALE_NOTES.get(scale, SCALE_NOTES["custom"]),
        "statistics": {
            "iqm": "interquartile mean over seeds: scipy.stats.trim_mean(x, 0.25)",
            "ci": "95 % percentile bootstrap, runs resampled within each env (stratified)",
            "normalized_score": "(R - R_random) / (R_oracle - R_random), R = a seed's mean evaluation return, "
            "R_random and R_oracle the reference policies' mean over their seeds on the same env",
            "probability_of_improvement": "P(X > Y) over seed pairs, ties 1/2, averaged over envs",
            "bootstrap_reps": int(bootstrap_reps),
            "bootstrap_seed": int(bootstrap_seed),
        },
        "references": refs,
        "references_per_vegetable": refs_per_vegetable,
        "entries": entries,
        "comparisons": _comparisons(entries, bootstrap_reps, bootstrap_seed),
        "overall": _overall(entries, bootstrap_reps, bootstrap_seed),
        "sample_efficiency": sample_efficiency(entries),
        "duplicates": list(duplicates),
        "failures": list(failures),
        "runs": [_run_summary(r) for r in runs],
        "sources": list(sources),
    }
    return to_jsonable(board)


def _seed_scores(entry: Mapping[str, Any]) -> list[float]:
    return [s["metrics"]["mean_return"] for s in entry["seeds"]]


def _comparisons(entries: Sequence[Mapping[str, Any]], reps: int, seed: int) -> list[dict[str, Any]]:
    """P(X > Y) on the seeds' mean returns for every pair of agents at one (env, budget)."""
    out = []
    envs = sorted({e["env_id"] for e in entries})
    for env_id in envs:
        in_env = [e for e in entries if e["env_id"] == env_id]
        refs = [e for e in in_env if e["budget"] == 0]
        budgets = sorted({e["budget"] for e in in_env if e["budget"] > 0}) or [0]
        for budget in budgets:
            group = refs + [e for e in in_env if e["budget"] == budget and budget > 0]
            for x, y in combinations(group, 2):
                sx, sy = _seed_scores(x), _seed_scores(y)
                out.append(
                    {
                        "env_id": env_id,
                        "budget": budget,
                        "x": {"agent": x["agent"], "budget": x["budget"]},
                        "y": {"agent": y["agent"], "budget": y["budget"]},
                        "probability_of_improvement": stats.probability_of_improvement(sx, sy),
                        "ci95": list(stats.probability_of_improvement_ci(sx, sy, reps=reps, seed=seed)),
                        "n_x": len(sx),
                        "n_y": len(sy),
                    }
                )
    return out


def _overall(entries: Sequence[Mapping[str, Any]], reps: int, seed: int) -> list[dict[str, Any]]:
    """Per (agent, budget) present on several envs: IQM of the normalised score, envs as strata."""
    by_key: dict[tuple[str, int], dict[str, list[float]]] = {}
    for e in entries:
        scores = [s["normalized_score"] for s in e["seeds"] if s["normalized_score"] is not None]
        if scores:
            by_key.setdefault((e["agent"], e["budget"]), {})[e["env_id"]] = scores
    out = []
    for (agent, budget), strata in sorted(by_key.items()):
        if len(strata) < 2:
            continue
        out.append(
            {
                "agent": agent,
                "budget": budget,
                "envs": sorted(strata),
                "normalized_score_iqm": stats.iqm(strata),
                "normalized_score_iqm_ci95": list(stats.stratified_bootstrap_ci(strata, reps=reps, seed=seed)),
                "normalized_score_mean": stats.mean(strata),
                "n": sum(len(v) for v in strata.values()),
            }
        )
    return out


def _iqm_score(entry: Mapping[str, Any]) -> float | None:
    return entry["aggregates"]["normalized_score"]["iqm"]


def sample_efficiency(entries: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per env and model-based agent: the env steps the model-free agents need to reach its IQM
    normalised score at its smallest budget.

    A model-free agent "needs" the smallest of its measured budgets whose IQM normalised score is
    at least that target (point estimates: the grid of budgets, no interpolation); the best is the
    one that needs the fewest, and ``ratio`` is its budget over the model-based agent's. When none
    gets there, ``budget_needed`` is None and ``more_than`` the largest budget measured (each
    agent's own largest is in ``model_free``). An env without model-free entries has no row.
    """
    out = []
    for env_id in sorted({e["env_id"] for e in entries}):
        in_env = [e for e in entries if e["env_id"] == env_id and _iqm_score(e) is not None and e["budget"] > 0]
        model_free = [e for e in in_env if e["agent_kind"] == "model-free"]
        if not model_free:
            continue
        for agent in sorted({e["agent"] for e in in_env if e["agent_kind"] == "model-based"}):
            base = min((e for e in in_env if e["agent"] == agent), key=lambda e: e["budget"])
            target = float(_iqm_score(base))
            needs = []
            for name in sorted({e["agent"] for e in model_free}):
                mine = [e for e in model_free if e["agent"] == name]
                reached = [e["budget"] for e in mine if _iqm_score(e) >= target]
                needs.append(
                    {
                        "agent": name,
                        "budget_needed": min(reached) if reached else None,
                        "largest_budget": max(e["budget"] for e in mine),
                    }
                )
            reached_any = [n for n in needs if n["budget_needed"] is not None]
            best = min(reached_any, key=lambda n: (n["budget_needed"], n["agent"])) if reached_any else None
            out.append(
                {
                    "env_id": env_id,
                    "agent": agent,
                    "budget": int(base["budget"]),
                    "normalized_score_iqm": target,
                    "model_free": needs,
                    "best": best["agent"] if best else None,
                    "budget_needed": best["budget_needed"] if best else None,
                    "ratio": best["budget_needed"] / base["budget"] if best else None,
                    "more_than": None if best else max((e["budget"] for e in model_free), default=None),
                }
            )
    return out


def _run_summary(run: Mapping[str, Any]) -> dict[str, Any]:
    prov = run.get("provenance", {})
    return to_jsonable(
        {
            "run_id": run["run_id"],
            "started_utc": run.get("started_utc"),
            "finished_utc": run.get("finished_utc"),
            "preset": run.get("config", {}).get("preset", ""),
            "scale": run.get("config", {}).get("scale", "custom"),
            "config": run.get("config", {}),
            "executor": run.get("executor", {}),
            "timing": run.get("timing", {}),
            "jobs": {k: run.get(f"jobs_{k}") for k in ("total", "skipped", "run", "failed")},
            "git_commit": prov.get("git_commit"),
            "hostname": prov.get("machine", {}).get("hostname"),
            "machine": prov.get("machine", {}),
        }
    )


def build(
    records: Iterable[Mapping[str, Any]],
    runs: Sequence[Mapping[str, Any]] = (),
    scale: str = "custom",
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> dict[str, Any]:
    """The leaderboard of a set of job result records (``OUT/jobs/*.json``).

    Args:
        records: job results; ``ok`` ones become seeds, ``failed`` ones are listed in ``failures``.
        runs: the run records (``OUT/runs/*.json``) that produced them.
        scale: what the figures are (``RunConfig.scale``).
        bootstrap_reps, bootstrap_seed: the confidence intervals' bootstrap.
    """
    records = list(records)
    rows = [seed_row_from_job(r) for r in records if r.get("status") == "ok"]
    failures = [
        {
            "job_id": r["job_id"],
            "run_id": r.get("run_id"),
            "error_type": r["error"]["type"],
            "message": r["error"]["message"],
            "finished_utc": r.get("finished_utc"),
        }
        for r in records
        if r.get("status") != "ok"
    ]
    run_ids = {r.get("run_id") for r in records}
    return assemble(
        rows,
        runs=[r for r in runs if r.get("run_id") in run_ids],
        failures=failures,
        scale=scale,
        bootstrap_reps=bootstrap_reps,
        bootstrap_seed=bootstrap_seed,
    )
