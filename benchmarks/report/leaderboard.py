"""The leaderboard JSON: built from job results and validated against its JSON Schema.

One entry per (agent, env, budget) holds the per-seed results (each with its own provenance:
commit, package versions, machine, start/end time), the aggregates over seeds (mean, std, IQM
with a 95 % stratified bootstrap CI; ``benchmarks.report.stats``), the normalised score
``(R - random) / (oracle - random)`` per env, the agent's hyperparameters and the env's
arguments and version. ``comparisons`` holds the probability of improvement between agents at
the same env and budget (reference policies, budget 0, join every budget's comparisons), and
``overall`` the IQM of the normalised score over all envs (strata = envs) when there are several,
and ``sample_efficiency`` the first budget at which each model-free agent is no longer below each
model-based agent at its smallest budget (:func:`sample_efficiency`).
The normalised score's floor and ceiling are the agents whose registry spec says so
(``AgentSpec.score_reference``: random and oracle; not ``oracle_clairvoyant``), and it is not
clipped: an agent above the oracle scores above 1.

Every agent is evaluated on the same episode seeds, so two entries of one env can be compared
episode by episode: each entry's ``paired_difference`` is its mean return less that of a reference
entry (``paired_against``: naive by default), over the pairs (episode ``e`` of seed ``s``, the
reference's episode ``e`` of seed ``s``), with a 95 % bootstrap CI over the pairs stratified by
seed (:func:`benchmarks.report.stats.paired_difference`), overall and per vegetable. Each seed
row keeps its episodes' seeds, vegetables and returns (``episodes``) so that a merge recomputes
them. Each entry also says what its agent reads beyond the observation (``privileged``,
``AgentSpec.privileged``; empty for nothing).
An outside agent's entry (``slice-bench run --agents module:factory``, or a policy scored with
``slice-bench score``) has ``agent_origin``: its factory, the distribution and version that provide
it, and whether the harness trained it (a scored policy's budget is the one its user stated); its
kind, description and privileges come from its job records.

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

import jsonschema

from agents.registry import UnknownAgentError, get_spec, score_references
from benchmarks.harness.spec import BenchmarkConfigError, JobSpec, parse_paired_against
from benchmarks.provenance import utc_now
from benchmarks.report import stats
from slice_env.records import to_jsonable, write_json_atomic

FORMAT = "slice-bench-leaderboard"
SCHEMA_VERSION = "1.4.0"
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


def _episode_columns(episodes: Sequence[Mapping[str, Any]] | None) -> dict[str, list[Any]] | None:
    """A job record's evaluation episodes as columns (env seed, vegetable, return): what pairs them."""
    if not episodes:
        return None
    return {
        "seeds": [int(e["seed"]) for e in episodes],
        "vegetables": [str(e["vegetable"]) for e in episodes],
        "returns": [float(e["return"]) for e in episodes],
    }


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
            "episodes": _episode_columns(record.get("episodes")),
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
                "agent_origin": spec.agent_origin,
            },
        }
    )


ORIGIN_FIELDS = (
    "factory",
    "entry_point",
    "distribution",
    "version",
    "module_sha256",
    "trained_by_harness",
    "budget_stated_by_user",
)
"""What an entry's ``agent_origin`` holds (the job's ``agent_origin`` less how to load it again)."""


def _origin_of_entry(origin: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: origin.get(k) for k in ORIGIN_FIELDS if k in origin}
    out.setdefault("trained_by_harness", True)
    return out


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
    paired_against: str = "naive",
) -> dict[str, Any]:
    """Groups per-seed rows into entries and computes every aggregate.

    Args:
        paired_against: the reference of the paired differences, AGENT or AGENT@BUDGET
            (``RunConfig.paired_against``); an env without it has none.

    Raises:
        LeaderboardError: seeds of one (agent, env, budget) made with different settings, an
            invalid ``paired_against``, or paired episodes that sliced different vegetables.
    """
    try:
        against = parse_paired_against(paired_against)
    except BenchmarkConfigError as err:
        raise LeaderboardError(str(err)) from None
    copied = [dict(r) for r in rows]  # each gets its normalized_score
    refs = _references(copied)
    refs_per_vegetable = _references_per_vegetable(copied)
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for r in copied:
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
        origin = first.get("agent_origin")
        spec = None
        if origin is None:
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
                "agent_kind": spec.kind if spec else (origin or {}).get("kind") or "unregistered",
                "agent_description": spec.description if spec else (origin or {}).get("description") or "",
                "privileged": spec.privileged if spec else (origin or {}).get("privileged") or "",
                **({"agent_origin": _origin_of_entry(origin)} if origin is not None else {}),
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
    for entry in entries:
        reference = _reference_entry(entries, entry["env_id"], *against)
        entry["paired_difference"] = (
            None if reference is None else paired_difference(entry, reference, bootstrap_reps, bootstrap_seed)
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
            "R_random and R_oracle the reference policies' mean over their seeds on the same env (the oracle "
            "whose tries meet fresh noise; oracle_clairvoyant is not a normaliser); not clipped",
            "probability_of_improvement": "P(X > Y) over seed pairs, ties 1/2, averaged over envs",
            "paired_difference": "mean over episode pairs (episode e of seed s, the reference's episode e of seed "
            "s, matched by env seed) of the return difference; 95 % percentile bootstrap CI, pairs resampled within "
            "each seed (stratified): the evaluation episodes' uncertainty given these trainings",
            "sample_efficiency": "a model-free agent's budget needed: its smallest budget whose paired difference "
            "in mean return against the model-based agent at its smallest budget is not below 0 (95 % CI upper "
            "bound >= 0)",
            "bootstrap_reps": int(bootstrap_reps),
            "bootstrap_seed": int(bootstrap_seed),
        },
        "references": refs,
        "references_per_vegetable": refs_per_vegetable,
        "paired_against": str(paired_against),
        "entries": entries,
        "comparisons": _comparisons(entries, bootstrap_reps, bootstrap_seed),
        "overall": _overall(entries, bootstrap_reps, bootstrap_seed),
        "sample_efficiency": sample_efficiency(entries, bootstrap_reps, bootstrap_seed),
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


def _reference_entry(
    entries: Sequence[Mapping[str, Any]], env_id: str, agent: str, budget: int | None
) -> Mapping[str, Any] | None:
    """The env's entry of ``agent`` at ``budget`` (``None``: its smallest budget), if there is one."""
    mine = [e for e in entries if e["env_id"] == env_id and e["agent"] == agent]
    if budget is not None:
        mine = [e for e in mine if e["budget"] == budget]
    return min(mine, key=lambda e: e["budget"]) if mine else None


def episode_pairs(entry: Mapping[str, Any], reference: Mapping[str, Any]) -> dict[int, list[tuple[str, float]]]:
    """Per seed index that both entries hold: ``(vegetable, return - reference's return)`` of every
    episode both ran, matched by the episode's env seed (the same seed index evaluates every agent on
    the same episodes); seeds whose records hold no episodes are left out.

    Raises:
        LeaderboardError: a pair whose two episodes sliced different vegetables (not the same episode).
    """
    theirs = {s["seed"]: s.get("episodes") for s in reference["seeds"]}
    out: dict[int, list[tuple[str, float]]] = {}
    for row in entry["seeds"]:
        mine, other = row.get("episodes"), theirs.get(row["seed"])
        if not mine or not other:
            continue
        by_env_seed = dict(zip(other["seeds"], zip(other["vegetables"], other["returns"], strict=True), strict=True))
        pairs = []
        for env_seed, vegetable, value in zip(mine["seeds"], mine["vegetables"], mine["returns"], strict=True):
            if env_seed not in by_env_seed:
                continue
            their_vegetable, their_value = by_env_seed[env_seed]
            if their_vegetable != vegetable:
                raise LeaderboardError(
                    f"episode {env_seed} of seed {row['seed']} sliced a {vegetable} for {entry['agent']} and a "
                    f"{their_vegetable} for {reference['agent']}: not the same episode (different envs?)"
                )
            pairs.append((vegetable, float(value) - float(their_value)))
        if pairs:
            out[int(row["seed"])] = pairs
    return out


def _paired_summary(strata: Sequence[Sequence[float]], reps: int, seed: int) -> dict[str, Any]:
    mean, (low, high) = stats.paired_difference([list(s) for s in strata], reps=reps, seed=seed)
    return {"mean_return": mean, "ci95": [low, high], "n_pairs": sum(len(s) for s in strata)}


def paired_difference(
    entry: Mapping[str, Any], reference: Mapping[str, Any], reps: int = 2000, seed: int = 0
) -> dict[str, Any] | None:
    """``entry``'s paired difference in mean return against ``reference`` (:func:`episode_pairs`),
    overall and per vegetable, each with its 95 % bootstrap CI stratified by seed index
    (:func:`benchmarks.report.stats.paired_difference`); ``None`` without a single pair."""
    pairs = episode_pairs(entry, reference)
    if not pairs:
        return None
    strata = [[d for _, d in pairs[s]] for s in sorted(pairs)]
    out = {
        "against": {"agent": reference["agent"], "budget": int(reference["budget"])},
        **_paired_summary(strata, reps, seed),
        "n_seeds": len(strata),
        "per_vegetable": {},
    }
    for vegetable in sorted({v for p in pairs.values() for v, _ in p}):
        split = [[d for v, d in pairs[s] if v == vegetable] for s in sorted(pairs)]
        out["per_vegetable"][vegetable] = _paired_summary([s for s in split if s], reps, seed)
    return out


def sample_efficiency(entries: Sequence[Mapping[str, Any]], reps: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """Per env and model-based agent: the first budget at which each model-free agent is no longer
    below it at its smallest budget.

    "No longer below" is read from the paired difference in mean return (:func:`paired_difference`,
    the model-free entry less the model-based one, over the episodes both ran): a model-free agent
    "needs" the smallest of its measured budgets whose 95 % CI upper bound is at least 0, i.e. where
    the evaluation episodes no longer show it worse (the grid of budgets, no interpolation). Where
    the mean difference itself is still negative there, the agent is not shown better either: the
    row keeps each budget's difference and interval (``paired``). The best is the agent that needs
    the fewest, and ``ratio`` its budget over the model-based agent's. When none gets there,
    ``budget_needed`` is None and ``more_than`` the largest budget measured. An env without
    model-free entries has no row.
    """
    out = []
    for env_id in sorted({e["env_id"] for e in entries}):
        in_env = [e for e in entries if e["env_id"] == env_id and e["budget"] > 0]
        model_free = [e for e in in_env if e["agent_kind"] == "model-free"]
        if not model_free:
            continue
        for agent in sorted({e["agent"] for e in in_env if e["agent_kind"] == "model-based"}):
            base = min((e for e in in_env if e["agent"] == agent), key=lambda e: e["budget"])
            needs = []
            for name in sorted({e["agent"] for e in model_free}):
                paired: list[dict[str, Any]] = []
                for e in sorted((e for e in model_free if e["agent"] == name), key=lambda e: e["budget"]):
                    diff = paired_difference(e, base, reps, seed)
                    paired.append(
                        {
                            "budget": int(e["budget"]),
                            "mean_return": diff["mean_return"] if diff else None,
                            "ci95": diff["ci95"] if diff else None,
                        }
                    )
                reached = [p["budget"] for p in paired if p["ci95"] is not None and p["ci95"][1] >= 0.0]
                needs.append(
                    {
                        "agent": name,
                        "budget_needed": min(reached) if reached else None,
                        "largest_budget": paired[-1]["budget"],
                        "paired": paired,
                    }
                )
            reached_any = [n for n in needs if n["budget_needed"] is not None]
            best = min(reached_any, key=lambda n: (n["budget_needed"], n["agent"])) if reached_any else None
            out.append(
                {
                    "env_id": env_id,
                    "agent": agent,
                    "budget": int(base["budget"]),
                    "normalized_score_iqm": _iqm_score(base),
                    "criterion": "paired_ci_high_not_below_0",
                    "paired_available": any(p["ci95"] is not None for n in needs for p in n["paired"]),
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
    paired_against: str = "naive",
) -> dict[str, Any]:
    """The leaderboard of a set of job result records (``OUT/jobs/*.json``).

    Args:
        records: job results; ``ok`` ones become seeds, ``failed`` ones are listed in ``failures``.
        runs: the run records (``OUT/runs/*.json``) that produced them.
        scale: what the figures are (``RunConfig.scale``).
        bootstrap_reps, bootstrap_seed: the confidence intervals' bootstrap.
        paired_against: the paired differences' reference (``RunConfig.paired_against``).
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
        paired_against=paired_against,
    )
