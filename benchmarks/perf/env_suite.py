"""``slice-bench perf env``: every env speed measurement, in order, with the targets and the table.

``SliceVegetable-v0`` steps/s per fidelity x image size x arm visual, single process and as a
2-process async vector env, under the cycling commands; the loaded case (thin-slice episodes with
up to 24 slices on the board, each configuration run ``repeats`` times); the bare-MuJoCo ceiling
of each configuration (``benchmarks.perf.ceiling``); the Gymnasium peer ``Reacher-v5``; the
agreement of the execution error between the fidelities; and profiles of a step (cycling and
loaded). Timings on a shared machine are noisy: every run records the 1-minute load average at its
start and end, and the loaded case reports the best of its repeats next to all of them.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import slice_env
from benchmarks.perf.agreement import measure_execution_error
from benchmarks.perf.ceiling import CEILING_METHOD, measure_ceiling, probe_physics_steps
from benchmarks.perf.common import (
    ARM_VISUALS,
    ENV_ID,
    FIDELITIES,
    IMAGE_SIZES,
    LOADED_COMMANDS_M,
    LOADED_CONFIGS,
    LOADED_SNAPSHOT_CUTS,
    POLICY_THICKNESSES_M,
    config_name,
)
from benchmarks.perf.env import (
    VECTOR_CONFIGS,
    VECTOR_NUM_ENVS,
    measure_loaded,
    measure_single,
    measure_snapshot,
    measure_vector,
)
from benchmarks.perf.peer import PEER_ENV_ID, measure_peers
from benchmarks.perf.profile import measure_profile
from benchmarks.provenance import provenance

SCHEMA = "slice-bench/perf-env/1"
LOADED_PROFILE_CONFIG = ("fast", 64, "mesh")
# Speed targets; only measured and reported here, never enforced. Light = cycling commands.
SPEED_TARGETS: tuple[tuple[str, tuple[str, int, str], str, float], ...] = (
    ("light fast+primitive 64 px steps/s", ("fast", 64, "primitive"), "steps_per_s", 200.0),
    ("light fast+primitive 64 px fraction of ceiling", ("fast", 64, "primitive"), "fraction_of_ceiling", 0.5),
    ("light fast+mesh 64 px steps/s", ("fast", 64, "mesh"), "steps_per_s", 50.0),
    ("light full+primitive 64 px steps/s", ("full", 64, "primitive"), "steps_per_s", 15.0),
    ("light full+mesh 64 px steps/s", ("full", 64, "mesh"), "steps_per_s", 15.0),
)
# The speed targets, on the loaded case: (label, (fidelity, size, arm visual, boxes), metric, threshold).
LOADED_TARGETS: tuple[tuple[str, tuple[str, int, str, bool], str, float], ...] = (
    ("loaded default (fast, mesh, 64 px) steps/s", ("fast", 64, "mesh", False), "steps_per_s", 150.0),
    ("loaded default fraction of ceiling", ("fast", 64, "mesh", False), "fraction_of_ceiling", 0.6),
    ("loaded with boxes steps/s", ("fast", 64, "mesh", True), "steps_per_s", 100.0),
    ("loaded 128 px steps/s", ("fast", 128, "mesh", False), "steps_per_s", 120.0),
    ("loaded full fidelity steps/s", ("full", 64, "mesh", False), "steps_per_s", 15.0),
)


@dataclass(frozen=True)
class EnvPerfSettings:
    """How much of everything ``perf env`` runs."""

    steps: int
    full_steps: int
    warmup_steps: int
    probe_steps: int
    vector_calls: int
    peer_steps: int
    episodes: int
    max_steps_per_episode: int | None
    profile_steps: int
    loaded_steps: int
    repeats: int
    seed: int
    quick: bool

    @classmethod
    def make(
        cls,
        steps: int = 200,
        full_steps: int | None = None,
        episodes: int = 10,
        loaded_steps: int = 300,
        repeats: int = 3,
        seed: int = 0,
        quick: bool = False,
    ) -> EnvPerfSettings:
        """The settings of ``perf env``'s options (``quick``: a few steps of everything, for tests)."""
        if quick:
            return cls(
                steps=3,
                full_steps=2,
                warmup_steps=1,
                probe_steps=2,
                vector_calls=3,
                peer_steps=5,
                episodes=1,
                max_steps_per_episode=3,
                profile_steps=3,
                loaded_steps=3,
                repeats=1,
                seed=seed,
                quick=True,
            )
        full = full_steps if full_steps is not None else max(2, steps // 4)
        return cls(
            steps=steps,
            full_steps=full,
            warmup_steps=5,
            probe_steps=12,
            vector_calls=steps,
            peer_steps=max(steps, 500),
            episodes=episodes,
            max_steps_per_episode=None,
            profile_steps=steps,
            loaded_steps=loaded_steps,
            repeats=repeats,
            seed=seed,
            quick=False,
        )

    def steps_for(self, fidelity: str) -> int:
        """Timed steps per configuration of ``fidelity`` (a full step costs about ten fast ones)."""
        return self.full_steps if fidelity == "full" else self.steps

    def loaded_steps_for(self, fidelity: str) -> int:
        """Timed steps per loaded-case run of ``fidelity``."""
        return max(2, self.loaded_steps // 4) if fidelity == "full" else self.loaded_steps


def _speed_targets(single: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_name = {r["name"]: r for r in single}
    out = []
    for label, config, metric, threshold in SPEED_TARGETS:
        record = by_name.get(config_name(*config))
        value = record.get(metric) if record else None
        out.append(
            {
                "target": label,
                "config": config_name(*config),
                "metric": metric,
                "threshold": threshold,
                "value": value,
                "met": (value >= threshold) if value is not None else None,
            }
        )
    return out


def _loaded_targets(loaded: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_name = {r["name"]: r for r in loaded}
    out = []
    for label, config, metric, threshold in LOADED_TARGETS:
        name = config_name(*config)
        record = by_name.get(name)
        value = record.get(metric) if record else None
        out.append(
            {
                "target": label,
                "config": name,
                "metric": metric,
                "threshold": threshold,
                "value": value,
                "met": (value >= threshold) if value is not None else None,
            }
        )
    return out


def _fmt(value: float | None, spec: str = ".1f") -> str:
    return "-" if value is None else format(value, spec)


def format_table(result: dict[str, Any]) -> str:
    """The human-readable summary of a ``perf env`` result."""
    lines = [f"slice-bench perf env ({'QUICK: numbers are noise' if result['settings']['quick'] else 'full run'})"]
    lines.append(
        f"{'mode':8s} {'config':20s} {'steps':>6s} {'steps/s':>9s} {'+resets':>9s} {'ceiling':>9s} {'fraction':>8s}"
    )
    for r in result["single_process"]:
        lines.append(
            f"{'single':8s} {r['name']:20s} {r['steps']:6d} {_fmt(r['steps_per_s']):>9s} "
            f"{_fmt(r['steps_per_s_incl_resets']):>9s} {_fmt(r['ceiling']['steps_per_s']):>9s} "
            f"{_fmt(r['fraction_of_ceiling'], '.2f'):>8s}"
        )
    for r in result["vector_async"]:
        lines.append(
            f"{'async x' + str(r['num_envs']):8s} {r['name']:20s} {r['env_steps']:6d} {'':>9s} "
            f"{_fmt(r['env_steps_per_s']):>9s} {'':>9s} {'':>8s}  (speed-up {_fmt(r.get('speedup_vs_single'), '.2f')})"
        )
    peer = result["peer"]
    if peer["available"]:
        for r in peer["results"]:
            lines.append(
                f"{'peer':8s} {peer['env_id'] + ' ' + str(r['image_size']) + 'px':20s} {r['steps']:6d} "
                f"{_fmt(r['steps_per_s']):>9s} {_fmt(r['steps_per_s_incl_resets']):>9s}"
            )
    else:
        lines.append(f"peer {peer['env_id']}: unavailable: {peer['error']}")
    ps = result["physics_steps_per_env_step"]
    lines.append("physics steps per env step: " + ", ".join(f"{f} {ps[f]['mean']:.0f}" for f in ps))
    loaded = result["loaded"]
    low, high = (1000 * c for c in loaded["commands_m"])
    lines.append(
        f"loaded case: thin-slice episodes, commands U({low:g}, {high:g}) mm, seed {result['settings']['seed']}; "
        f"best of {result['settings']['repeats']} runs (all runs and their load averages in the JSON)"
    )
    lines.append(
        f"{'':8s} {'config':20s} {'steps':>6s} {'steps/s':>9s} {'ceiling':>9s} {'fraction':>8s} {'frozen c.':>9s} "
        f"{'fraction':>8s} {'slices':>9s} "
        f"{'ms by slices on board ' + '/'.join(loaded['runs'][0]['step_ms_by_slices_on_board']) if loaded['runs'] else '':s}"
    )
    for r in loaded["runs"]:
        bins = "/".join(_fmt(b["mean_ms"], ".1f") for b in r["step_ms_by_slices_on_board"].values())
        runs = ", ".join(_fmt(v) for v in r["steps_per_s_runs"])
        loads = ", ".join(_fmt(v, ".2f") for v in r["load_average_1m_runs"])
        lines.append(
            f"{'loaded':8s} {r['name']:20s} {r['steps']:6d} {_fmt(r['steps_per_s']):>9s} "
            f"{_fmt(r['ceiling']['steps_per_s']):>9s} {_fmt(r['fraction_of_ceiling'], '.2f'):>8s} "
            f"{_fmt(r['ceiling_frozen']['steps_per_s']):>9s} {_fmt(r['fraction_of_ceiling_frozen'], '.2f'):>8s} "
            f"{_fmt(r['slices_on_board_mean'], '.1f'):>5s}/{r['slices_on_board_max']!s:<3s} {bins}  (runs {runs}; load {loads})"
        )
    ee = result["execution_error"]
    pf, ag = ee["per_fidelity"], ee["agreement"]
    lines.append(
        "execution error (actual - commanded): "
        + ", ".join(
            f"{f} {_fmt(pf[f]['mean_mm'], '+.2f')} +- {_fmt(pf[f]['std_mm'], '.2f')} mm (n={pf[f]['n']})" for f in pf
        )
        + f"; mean diff {_fmt(ag['mean_diff_mm'], '+.2f')} mm (ok: {ag['means_within_0_5_mm']}),"
        f" std ratio {_fmt(ag['std_ratio_full_over_fast'], '.2f')} (ok: {ag['stds_within_30_pct']})"
    )
    snap = loaded["snapshot"]
    lines.append(
        f"snapshot/restore on a loaded board ({snap['slices_on_board']} slices, {snap['resting_slices']} frozen): "
        f"snapshot {snap['snapshot_us']:.0f} us, restore {snap['restore_us']:.0f} us, "
        f"restore + step {_fmt(snap['lookahead_step_ms']['mean'], '.2f')} ms"
    )
    for label, profile in (("profile", result["profile"]), ("loaded profile", loaded["profile"])):
        mb = profile["manual_breakdown"]
        parts = sorted(mb["parts_ms_per_step"].items(), key=lambda kv: -kv[1])
        lines.append(
            f"{label} {profile['config']} ({mb['step_ms']:.1f} ms/step, load {_fmt(profile['load_average_1m'], '.2f')}): "
            + ", ".join(f"{p} {ms:.2f}" for p, ms in parts)
        )
    for t in result["speed_targets"] + loaded["targets"]:
        lines.append(
            f"target {t['target']} >= {t['threshold']:g}: {_fmt(t['value'], '.2f')} -> "
            f"{'met' if t['met'] else 'NOT met' if t['met'] is not None else 'n/a'}"
        )
    return "\n".join(lines)


def measure_env(settings: EnvPerfSettings) -> dict[str, Any]:
    """Every measurement of ``perf env``, in order, as one result (``SCHEMA``), with provenance."""
    wall0 = time.perf_counter()
    # Provenance first: its GL probe creates (and frees) a context before any measurement.
    header = provenance()

    physics_steps: dict[str, Any] = {}
    snapshots: dict[str, tuple[Any, Any]] = {}
    for fidelity in FIDELITIES:
        physics_steps[fidelity], scenes = probe_physics_steps(fidelity, settings.probe_steps, settings.seed)
        snapshots[fidelity] = scenes["bare"]

    single = []
    for fidelity in FIDELITIES:
        n = settings.steps_for(fidelity)
        for size in IMAGE_SIZES:
            for arm_visual in ARM_VISUALS:
                record = measure_single(fidelity, size, arm_visual, n, settings.warmup_steps, settings.seed)
                record["ceiling"] = measure_ceiling(
                    snapshots[fidelity], size, arm_visual, physics_steps[fidelity]["used_for_ceiling"], n
                )
                env_rate, ceiling = record["steps_per_s"], record["ceiling"]["steps_per_s"]
                record["fraction_of_ceiling"] = env_rate / ceiling if env_rate and ceiling else None
                single.append(record)

    # The same fast configuration with info["boxes"] (a second, segmentation render), against
    # the same ceiling.
    base = next(r for r in single if r["name"] == config_name("fast", 64, "primitive"))
    record = measure_single("fast", 64, "primitive", settings.steps, settings.warmup_steps, settings.seed, True)
    record["ceiling"] = base["ceiling"]
    ceiling = record["ceiling"]["steps_per_s"]
    record["fraction_of_ceiling"] = record["steps_per_s"] / ceiling if record["steps_per_s"] and ceiling else None
    single.append(record)

    singles = {r["name"]: r for r in single}
    vector = []
    for fidelity, size, arm_visual in VECTOR_CONFIGS:
        record = measure_vector(fidelity, size, arm_visual, settings.vector_calls, settings.warmup_steps, settings.seed)
        base = singles[config_name(fidelity, size, arm_visual)]["steps_per_s_incl_resets"]
        record["speedup_vs_single"] = record["env_steps_per_s"] / base if record["env_steps_per_s"] and base else None
        vector.append(record)

    # The loaded case: thin-slice episodes, each configuration against the ceiling of a board
    # that such an episode left.
    loaded_probe: dict[str, Any] = {}
    loaded_snapshots: dict[str, dict[str, tuple[Any, Any]]] = {}
    for fidelity in dict.fromkeys(c[0] for c in LOADED_CONFIGS):
        loaded_probe[fidelity], loaded_snapshots[fidelity] = probe_physics_steps(
            fidelity, settings.probe_steps, settings.seed, policy="loaded", snapshot_after=LOADED_SNAPSHOT_CUTS
        )
    loaded_runs = [
        measure_loaded(
            config,
            loaded_snapshots[config[0]],
            loaded_probe[config[0]]["used_for_ceiling"],
            settings.loaded_steps_for(config[0]),
            settings.warmup_steps,
            settings.seed,
            settings.repeats,
        )
        for config in LOADED_CONFIGS
    ]
    loaded_profile = measure_profile(
        settings.profile_steps, settings.warmup_steps, settings.seed, LOADED_PROFILE_CONFIG, policy="loaded"
    )
    snapshot_cost = measure_snapshot(settings.seed, repeats=5 if settings.quick else 200)

    peer = measure_peers(IMAGE_SIZES, settings.peer_steps, settings.warmup_steps, settings.seed)
    execution_error = measure_execution_error(settings.episodes, settings.seed, settings.max_steps_per_episode)
    profile = measure_profile(settings.profile_steps, settings.warmup_steps, settings.seed)

    result: dict[str, Any] = {
        "schema": SCHEMA,
        "target": "env",
        "env_id": ENV_ID,
        "env_version": slice_env.ENV_VERSION,
        **header,
        "settings": {
            **dataclasses.asdict(settings),
            "fidelities": FIDELITIES,
            "image_sizes": IMAGE_SIZES,
            "arm_visuals": ARM_VISUALS,
            "policy_thicknesses_m": POLICY_THICKNESSES_M,
            "vector_configs": [config_name(*c) for c in VECTOR_CONFIGS],
            "vector_num_envs": VECTOR_NUM_ENVS,
            "peer_env_id": PEER_ENV_ID,
            "ceiling_method": CEILING_METHOD,
        },
        "physics_steps_per_env_step": physics_steps,
        "single_process": single,
        "vector_async": vector,
        "peer": peer,
        "execution_error": execution_error,
        "profile": profile,
        "speed_targets": _speed_targets(single),
        "loaded": {
            "commands_m": LOADED_COMMANDS_M,
            "snapshot_after_cuts": LOADED_SNAPSHOT_CUTS,
            "configs": [config_name(*c) for c in LOADED_CONFIGS],
            "physics_steps_per_env_step": loaded_probe,
            "runs": loaded_runs,
            "profile": loaded_profile,
            "targets": _loaded_targets(loaded_runs),
            "snapshot": snapshot_cost,
        },
    }
    result["wall_time_s"] = time.perf_counter() - wall0
    return result
