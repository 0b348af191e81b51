"""Hyperparameter tuning of the SB3 baselines with Optuna (``slice-bench tune``), as rl-baselines3-zoo's ``--optimize``.

A study tunes one algorithm on one benchmark env within a stated budget: ``trials`` trials, each a
training of ``budget`` env steps on the tuning seed, evaluated ``evaluations`` times on the way
(the last at the end of training) on ``eval_episodes`` seeded episodes with the benchmark's own
:func:`benchmarks.harness.evaluation.evaluate`. Optuna's TPE sampler (seeded) proposes each trial's
hyperparameters from the algorithm's search space (:data:`SEARCH_SPACES`), its median pruner stops
a trial whose intermediate return is below the median of the earlier trials at the same point, and
the objective is the last evaluation's mean return.

Seeds. Tuning trains on :func:`tuning_train_seed` and evaluates on :func:`tuning_eval_seeds`,
drawn from their own ``SeedSequence`` roots, so no tuning episode is a benchmark evaluation
episode and no tuning training shares the benchmark's training seeds (tested for the first 1,000
seed indices). Every trial uses the same seeds (common random numbers: trials differ only in
their hyperparameters).

Storage. The study lives in ``OUT/journal.log`` (Optuna's journal storage: one appended line per
event), so rerunning the same command resumes it: the trials already finished are kept, a trial
that was running when the process died is marked failed and its hyperparameters are tried again
first, and the study goes on until it holds ``trials`` finished (complete or pruned) trials. A
journal made by another configuration is refused. After every trial ``OUT/summary.json`` (every
trial: hyperparameters, intermediate and final returns, the command spread, time) and
``OUT/best.yml`` (the best trial's values, rl-baselines3-zoo format) are rewritten atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from agents.configs import merge
from agents.devices import DeviceError, device_record, resolve_device
from agents.errors import FixableError
from benchmarks.harness.evaluation import evaluate
from benchmarks.harness.presets import STANDARD
from benchmarks.harness.spec import env_kwargs_for
from benchmarks.harness.worker import set_threads
from benchmarks.provenance import git_commit, machine_info, utc_now
from slice_env import ENV_VERSION  # importing slice_env registers the envs
from slice_env.records import package_versions, to_jsonable, write_json_atomic

TUNE_TRAIN_SEED_ROOT = 0x7E57_5EED
TUNE_EVAL_SEED_ROOT = 0x7E57_E7A1
SUMMARY_FORMAT = "slice-bench-tuning"
SUMMARY_FORMAT_VERSION = 1
MAX_CONSECUTIVE_FAILURES = 3
"""A study stops after this many failed trials in a row (a bug, not a bad draw: the errors are in the summary)."""


class TuningError(FixableError, ValueError):
    """A tuning configuration or study folder that cannot be used; the message names the problem, its
    fields (``agents.errors.FixableError``) the ``TuneConfig`` field or the study folder concerned."""


@dataclass(frozen=True)
class TuneConfig:
    """What ``slice-bench tune`` runs: one Optuna study of one SB3 algorithm."""

    algo: str = "ppo"
    """The SB3 algorithm to tune: ppo, a2c, sac, td3 or ddpg."""
    env_id: str = "SliceVegetable-v0"
    """The benchmark env (the standard preset's image size, fidelity and camera)."""
    budget: int = 10000
    """Env steps per trial's training."""
    trials: int = 20
    """Finished trials (complete or pruned) the study holds when it ends."""
    evaluations: int = 4
    """Evaluations per trial, evenly spaced over its budget, the last at the end (the pruner reads the others)."""
    eval_episodes: int = 50
    """Episodes per evaluation (the same seeded episodes every time, for every trial)."""
    sampler_seed: int = 0
    """Seed of the TPE sampler."""
    startup_trials: int = 5
    """Trials drawn at random before TPE models the results; the pruner waits for as many."""
    threads: int = 1
    """Torch/BLAS threads of the trials (1: two studies can share a 2-core machine)."""
    device: str = "auto"
    """Where the trials' networks train (``agents.devices.resolve_device``: auto, cpu, cuda[:N]); like
    ``threads``, not part of the study's identity, and recorded in the summary."""
    recheck: int = 0
    """After the trials: train the best this many complete trials again on another tuning seed; the
    best is then the highest mean over both seeds (the one seed's luck otherwise picks the winner)."""
    timeout_min: float = 0.0
    """Start no new trial after this many minutes of this invocation (0: no limit)."""
    out: str = ""
    """The study folder (journal.log, summary.json, best.yml); empty: results/tuning/<algo>."""

    def __post_init__(self) -> None:
        from agents.sb3 import ALGOS  # lazy: agents.sb3 loads stable_baselines3

        if self.algo not in ALGOS:
            raise TuningError(
                f"unknown algorithm {self.algo!r}; TuneConfig.algo takes {', '.join(ALGOS)}", setting="algo"
            )
        for name, low in (("budget", 1), ("trials", 1), ("evaluations", 1), ("eval_episodes", 1), ("threads", 1)):
            if int(getattr(self, name)) < low:
                raise TuningError(f"TuneConfig.{name} must be >= {low}, got {getattr(self, name)!r}", setting=name)
        if self.startup_trials < 0 or self.timeout_min < 0:
            raise TuningError("TuneConfig.startup_trials and timeout_min must be >= 0")
        try:
            resolve_device(self.device)
        except DeviceError as err:
            raise TuningError(str(err), setting="device") from err

    @property
    def folder(self) -> Path:
        """``out``, or ``results/tuning/<algo>``."""
        return Path(self.out or f"results/tuning/{self.algo}")

    def checkpoints(self) -> list[int]:
        """The env steps at which the trial is evaluated (the last is the budget)."""
        return [max(1, round(self.budget * k / self.evaluations)) for k in range(1, self.evaluations + 1)]


def tuning_train_seed(index: int = 0) -> int:
    """The training seed of the tuning trials (``index`` 0) and of their rechecks (1, 2, ...), a stream
    disjoint from the benchmark's ``train_seed``."""
    sequence = np.random.SeedSequence(TUNE_TRAIN_SEED_ROOT, spawn_key=(index,) if index else ())
    return int(sequence.generate_state(1)[0]) & 0x7FFFFFFF


def tuning_eval_seeds(episodes: int) -> list[int]:
    """The tuning evaluation episodes' env seeds (disjoint stream from the benchmark's evaluation seeds)."""
    return [int(s) & 0x7FFFFFFF for s in np.random.SeedSequence(TUNE_EVAL_SEED_ROOT).generate_state(int(episodes))]


def env_kwargs() -> dict[str, Any]:
    """The env the studies tune on: the standard preset's (128 px images, fast fidelity, side camera)."""
    return env_kwargs_for(STANDARD, privileged_state=False)


# ---------------------------------------------------------------------------- search spaces
# Each space returns the hyperparameters of one trial (nested as in agents/hyperparams/*.yml), on
# top of the algorithm's YAML file and the study's fixed settings. The on-policy spaces keep the
# measured fix against actions stuck at a bound (tanh-squashed gSDE: docs/experiments.md) fixed
# and tune the initial log-std with the rest; both action interfaces are a choice of every space.
ACTION_SPACE_CHOICES = ("linear", "log")


def _ppo_space(trial: Any) -> dict[str, Any]:
    n_steps = trial.suggest_categorical("n_steps", [32, 64, 128, 256])
    return {
        "action_space": trial.suggest_categorical("action_space", ACTION_SPACE_CHOICES),
        "use_sde": True,
        "sde_sample_freq": trial.suggest_categorical("sde_sample_freq", [-1, 4, 16]),
        "n_steps": n_steps,
        "batch_size": trial.suggest_categorical("batch_size", [32, 64, 128]),
        "n_epochs": trial.suggest_categorical("n_epochs", [2, 4, 8]),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.99]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.8, 0.9, 0.95, 1.0]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-6, 1e-2, log=True),
        "policy_kwargs": {"squash_output": True, "log_std_init": trial.suggest_float("log_std_init", -3.0, 0.0)},
    }


def _a2c_space(trial: Any) -> dict[str, Any]:
    return {
        "action_space": trial.suggest_categorical("action_space", ACTION_SPACE_CHOICES),
        "use_sde": True,
        "sde_sample_freq": trial.suggest_categorical("sde_sample_freq", [-1, 4, 16]),
        "n_steps": trial.suggest_categorical("n_steps", [5, 8, 16, 32]),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.99]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.8, 0.9, 0.95, 1.0]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-6, 1e-2, log=True),
        "policy_kwargs": {"squash_output": True, "log_std_init": trial.suggest_float("log_std_init", -3.0, 0.0)},
    }


def _off_policy_common(
    trial: Any,
    learning_rates: tuple[float, float] = (3e-5, 3e-3),
    gammas: tuple[float, ...] = (0.9, 0.95, 0.99),
    warm_up: tuple[float, ...] = (0.05, 0.1, 0.2),
) -> dict[str, Any]:
    return {
        "action_space": trial.suggest_categorical("action_space", ACTION_SPACE_CHOICES),
        "learning_rate": trial.suggest_float("learning_rate", *learning_rates, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128]),
        "gamma": trial.suggest_categorical("gamma", list(gammas)),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
        # learning_starts is capped at this fraction of the budget (agents.sb3): more uniform
        # warm-up data before the first update.
        "learning_starts": 100000,
        "learning_starts_max_fraction": trial.suggest_categorical("learning_starts_fraction", list(warm_up)),
    }


def _sac_space(trial: Any) -> dict[str, Any]:
    return {
        **_off_policy_common(trial),
        "policy_kwargs": {"log_std_init": trial.suggest_float("log_std_init", -3.0, 0.0)},
    }


def _td3_space(trial: Any) -> dict[str, Any]:
    # A first study over the common space (results/tuning/td3_first_space: 3 trials) ended every
    # trial with the actor pinned at -1 (4 mm): this one adds short horizons (the reward is paid
    # per slice), lower learning rates, more uniform warm-up and wider exploration noise.
    return {
        **_off_policy_common(trial, (1e-5, 1e-3), (0.5, 0.8, 0.9, 0.95, 0.99), (0.1, 0.2, 0.3)),
        "noise_type": "normal",
        "noise_std": trial.suggest_float("noise_std", 0.1, 1.0),
        "policy_delay": trial.suggest_categorical("policy_delay", [1, 2, 4]),
        "target_policy_noise": trial.suggest_categorical("target_policy_noise", [0.1, 0.2, 0.4]),
    }


def _ddpg_space(trial: Any) -> dict[str, Any]:
    return {
        **_off_policy_common(trial),
        "noise_type": "normal",
        "noise_std": trial.suggest_float("noise_std", 0.1, 0.8),
    }


SEARCH_SPACES: dict[str, Callable[[Any], dict[str, Any]]] = {
    "ppo": _ppo_space,
    "a2c": _a2c_space,
    "sac": _sac_space,
    "td3": _td3_space,
    "ddpg": _ddpg_space,
}
"""Algorithm -> the function that draws a trial's hyperparameters from an ``optuna.Trial``."""


def trial_settings(algo: str, params: Mapping[str, Any], fixed: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The hyperparameter overrides of a trial whose sampled values are ``params`` (a ``FixedTrial`` replays them).

    The study's ``fixed`` settings are merged last, so they hold whatever the space proposes.
    """
    import optuna  # lazy: optuna is a heavy import

    return merge(SEARCH_SPACES[algo](optuna.trial.FixedTrial(dict(params))), dict(fixed or {}))


# ---------------------------------------------------------------------------------- a trial
def run_trial(
    config: TuneConfig,
    settings: Mapping[str, Any],
    report: Callable[[dict[str, Any], int], bool] | None = None,
    seed_index: int = 0,
) -> dict[str, Any]:
    """Trains one configuration and evaluates it at the config's checkpoints.

    Args:
        config: the study's configuration (algorithm, env, budget, evaluations, episodes).
        settings: the hyperparameter overrides (on top of ``agents/hyperparams/<algo>.yml``).
        report: called with each evaluation's metrics and its index (0, 1, ...) but the last's;
            returning False stops the training (a pruned trial).
        seed_index: which tuning training seed (:func:`tuning_train_seed`; 0 for the trials).

    Returns:
        ``evaluations`` (``[{env_steps, mean_return, on_class_rate, mean_abs_error_mm, commands}]``),
        ``pruned``, ``train_wall_time_s``, ``train_env_steps`` and ``diagnostics`` (the end of
        training's point of ``agents.sb3_diagnostics``).
    """
    from agents.sb3 import SB3Agent  # lazy: agents.sb3 loads stable_baselines3

    make_env = functools.partial(gym.make, config.env_id, **env_kwargs())
    seeds = tuning_eval_seeds(config.eval_episodes)
    agent = SB3Agent(config.algo, config.env_id, settings)
    evaluations: list[dict[str, Any]] = []
    pruned = False

    def on_the_way(_budget: int, so_far: Any) -> bool:
        nonlocal pruned
        metrics = evaluate(agent, env, seeds)["metrics"]
        evaluations.append(_evaluation_row(metrics, so_far.env_steps))
        pruned = not (report(metrics, len(evaluations) - 1) if report is not None else True)
        return not pruned

    env = make_env()
    try:
        # The evaluations along the way are SB3Agent.train's: at each checkpoint the policy a
        # training of that budget alone would end with.
        train = agent.train(
            make_env,
            config.budget,
            tuning_train_seed(seed_index),
            on_the_way=config.checkpoints()[:-1],
            at_budget=on_the_way,
            device=resolve_device(config.device),
        )
        if not pruned:
            evaluations.append(_evaluation_row(evaluate(agent, env, seeds)["metrics"], train.env_steps))
    finally:
        env.close()
        agent.close()
    columns = (train.details.get("diagnostics") or {}).get("points") or {}
    last = {name: values[-1] for name, values in columns.items() if values} or None
    return {
        "evaluations": evaluations,
        "pruned": pruned,
        "train_wall_time_s": float(train.wall_time_s),
        "train_env_steps": int(train.env_steps),
        "diagnostics": last,
    }


def _evaluation_row(metrics: Mapping[str, Any], steps: int) -> dict[str, Any]:
    commands = metrics["commands"]
    return {
        "env_steps": int(steps),
        "mean_return": float(metrics["mean_return"]),
        "on_class_rate": metrics["on_class_rate"],
        "mean_abs_error_mm": metrics["mean_abs_error_mm"],
        "commands": {k: commands[k] for k in ("mean_mm", "std_mm", "min_mm", "max_mm", "distinct", "constant_policy")},
    }


# ---------------------------------------------------------------------------------- a study
def study_identity(config: TuneConfig, fixed: Mapping[str, Any]) -> dict[str, Any]:
    """What makes two invocations the same study (``trials`` and ``timeout_min`` may change between them)."""
    identity = dataclasses.asdict(config)
    for key in ("trials", "timeout_min", "out", "threads", "recheck", "device"):
        identity.pop(key)
    return to_jsonable(
        {
            **identity,
            "fixed": dict(fixed),
            "env_kwargs": env_kwargs(),
            "env_version": ENV_VERSION,
            "train_seed": tuning_train_seed(),
        }
    )


def _fingerprint(identity: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def open_study(config: TuneConfig, fixed: Mapping[str, Any]) -> Any:
    """Creates or resumes the study in ``config.folder`` (refuses one of another configuration)."""
    # lazy: optuna is a heavy import
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    folder = config.folder
    folder.mkdir(parents=True, exist_ok=True)
    identity = study_identity(config, fixed)
    storage = JournalStorage(JournalFileBackend(str(folder / "journal.log")))
    sampler = optuna.samplers.TPESampler(seed=config.sampler_seed, n_startup_trials=config.startup_trials)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=config.startup_trials, n_warmup_steps=0)
    name = f"{config.algo}-{config.env_id}"
    try:
        study = optuna.create_study(
            storage=storage, sampler=sampler, pruner=pruner, study_name=name, direction="maximize", load_if_exists=True
        )
    except Exception as err:
        raise TuningError(
            f"{folder / 'journal.log'} cannot be read as an Optuna journal ({type(err).__name__}: {err}); move it away "
            "to start the study afresh"
        ) from err
    recorded = study.user_attrs.get("fingerprint")
    if recorded is None:
        study.set_user_attr("fingerprint", _fingerprint(identity))
        study.set_user_attr("identity", identity)
    elif recorded != _fingerprint(identity):
        raise TuningError(
            f"{folder} holds a study of another configuration (recorded: {study.user_attrs.get('identity')})",
            path=folder,
            resumable=True,
        )
    for stale in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        # The process that ran it died: the trial is failed, and its values are tried again first.
        study._storage.set_trial_state_values(stale._trial_id, TrialState.FAIL)
        study.enqueue_trial(stale.params)
    return study


def finished_trials(study: Any) -> list[Any]:
    """The study's complete and pruned trials."""
    from optuna.trial import TrialState  # lazy: optuna is a heavy import

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))


def run_study(config: TuneConfig, fixed: Mapping[str, Any] | None = None, log: Callable[[str], None] = print) -> Any:
    """Runs (or resumes) a study until it holds ``config.trials`` finished trials, writing the summary after each.

    Args:
        config: the study.
        fixed: hyperparameters every trial takes, over the search space (``--set ALGO.KEY=VALUE``).
        log: where one line per trial goes.

    Returns:
        The ``optuna.Study``.
    """
    fixed = dict(fixed or {})
    set_threads(config.threads)  # torch.set_num_threads and the BLAS variables, for every trial of this process
    # lazy: optuna is a heavy import, and agents.sb3 loads stable_baselines3
    import optuna

    from agents.sb3 import load_hyperparams

    load_hyperparams(config.algo, config.env_id, fixed)  # a bad fixed setting fails here, before any trial
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(config, fixed)
    started = time.monotonic()
    device = device_record(resolve_device(config.device))

    def objective(trial: Any) -> float:
        settings = merge(SEARCH_SPACES[config.algo](trial), fixed)

        def report(metrics: dict[str, Any], index: int) -> bool:
            trial.report(float(metrics["mean_return"]), index)
            return not trial.should_prune()

        t0 = time.perf_counter()
        trial.set_user_attr("device", device)  # a study resumed elsewhere keeps each trial's own
        try:
            result = run_trial(config, settings, report)
        except Exception as err:
            trial.set_user_attr("error", f"{type(err).__name__}: {err}")
            log(f"trial {trial.number} failed: {type(err).__name__}: {err}")
            raise
        trial.set_user_attr("settings", to_jsonable(settings))
        trial.set_user_attr("evaluations", to_jsonable(result["evaluations"]))
        trial.set_user_attr("diagnostics", to_jsonable(result["diagnostics"]))
        trial.set_user_attr("train_wall_time_s", result["train_wall_time_s"])
        trial.set_user_attr("train_env_steps", result["train_env_steps"])
        trial.set_user_attr("wall_time_s", time.perf_counter() - t0)
        last = result["evaluations"][-1]
        log(
            f"trial {trial.number}: {'pruned at' if result['pruned'] else 'return'} {last['mean_return']:.3f} "
            f"({last['env_steps']} env steps, mean command {last['commands']['mean_mm']:.1f} mm, "
            f"{last['commands']['distinct']} distinct) in {time.perf_counter() - t0:.0f} s"
        )
        if result["pruned"]:
            raise optuna.TrialPruned()
        return float(last["mean_return"])

    failures = 0

    def after_trial(study: Any, trial: Any) -> None:
        nonlocal failures
        failures = failures + 1 if trial.state.name == "FAIL" else 0
        write_summary(study, config, fixed)
        if len(finished_trials(study)) >= config.trials:
            study.stop()
        elif failures >= MAX_CONSECUTIVE_FAILURES:
            log(f"{failures} trials in a row failed (errors in summary.json); stopping the study")
            study.stop()
        elif config.timeout_min and time.monotonic() - started > config.timeout_min * 60.0:
            log(f"timeout: {config.timeout_min} min passed; rerun the same command to go on")
            study.stop()

    remaining = config.trials - len(finished_trials(study))
    if remaining > 0:
        study.optimize(objective, n_trials=None, callbacks=[after_trial], catch=(Exception,))
    if len(finished_trials(study)) >= config.trials:
        recheck(study, config, log)
    write_summary(study, config, fixed)
    return study


def _constant(trial: Any) -> bool:
    """Whether the trial's policy ended constant (one command whatever it sees): a degenerate policy,
    never chosen while another is not."""
    evaluations = trial.user_attrs.get("evaluations") or [{}]
    return bool(evaluations[-1].get("commands", {}).get("constant_policy"))


def recheck(study: Any, config: TuneConfig, log: Callable[[str], None] = print) -> None:
    """Trains the ``config.recheck`` best complete trials (not constant ones, :func:`_constant`) again
    on tuning seed 1 (kept in the study's attributes, so a rerun does not repeat them)."""
    from optuna.trial import TrialState  # lazy: optuna is a heavy import

    complete = sorted(study.get_trials(states=(TrialState.COMPLETE,)), key=lambda t: -t.value)
    complete = [t for t in complete if not _constant(t)] or complete
    for t in complete[: config.recheck]:
        key = f"recheck_{t.number}"
        if key in study.user_attrs:
            continue
        t0 = time.perf_counter()
        result = run_trial(config, t.user_attrs["settings"], seed_index=1)
        last = result["evaluations"][-1]
        study.set_user_attr(
            key,
            to_jsonable(
                {
                    "trial": t.number,
                    "seed_index": 1,
                    "train_seed": tuning_train_seed(1),
                    "value": last["mean_return"],
                    "evaluations": result["evaluations"],
                    "wall_time_s": time.perf_counter() - t0,
                    "device": device_record(resolve_device(config.device)),
                }
            ),
        )
        log(f"recheck of trial {t.number} on tuning seed 1: return {last['mean_return']:.3f} (seed 0: {t.value:.3f})")


# -------------------------------------------------------------------------------- the record
def summarize(study: Any, config: TuneConfig, fixed: Mapping[str, Any]) -> dict[str, Any]:
    """The study as JSON-ready data: configuration, seeds, every trial, the best one, the machine time."""
    from optuna.trial import TrialState  # lazy: optuna is a heavy import

    trials = []
    for t in study.get_trials(deepcopy=False):
        trials.append(
            {
                "number": t.number,
                "state": t.state.name.lower(),
                "params": dict(t.params),
                "value": t.value,
                "intermediate": {str(k): v for k, v in sorted(t.intermediate_values.items())},
                "evaluations": t.user_attrs.get("evaluations"),
                "diagnostics_end": t.user_attrs.get("diagnostics"),
                "error": t.user_attrs.get("error"),
                "train_env_steps": t.user_attrs.get("train_env_steps"),
                "wall_time_s": t.user_attrs.get("wall_time_s"),
                "device": t.user_attrs.get("device"),
                "started_utc": t.datetime_start.isoformat() if t.datetime_start else None,
                "completed_utc": t.datetime_complete.isoformat() if t.datetime_complete else None,
            }
        )
    complete = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    rechecks = {int(v["trial"]): v for k, v in study.user_attrs.items() if k.startswith("recheck_")}

    def score(t: Any) -> float:
        return (t.value + rechecks[t.number]["value"]) / 2.0 if t.number in rechecks else t.value

    # A trial whose policy ends constant is never the best while another complete trial is not
    # (_constant). With rechecks, the best is the rechecked trial with the highest mean over both seeds.
    complete = [t for t in complete if not _constant(t)] or complete
    pool = [t for t in complete if t.number in rechecks] or complete
    best = max(pool, key=score) if pool else None
    counts = {state: sum(1 for t in trials if t["state"] == state) for state in ("complete", "pruned", "fail")}
    return to_jsonable(
        {
            "format": SUMMARY_FORMAT,
            "format_version": SUMMARY_FORMAT_VERSION,
            "written_utc": utc_now(),
            "config": dataclasses.asdict(config),
            "device": device_record(resolve_device(config.device)),
            "identity": study_identity(config, fixed),
            "objective": "mean return of the last evaluation (at the budget) over the tuning episodes",
            "sampler": {"name": "TPESampler", "seed": config.sampler_seed, "n_startup_trials": config.startup_trials},
            "pruner": {
                "name": "MedianPruner",
                "n_startup_trials": config.startup_trials,
                "checkpoints": config.checkpoints(),
            },
            "seeds": {"train": tuning_train_seed(), "eval_episodes": tuning_eval_seeds(config.eval_episodes)},
            "counts": counts,
            "machine_time_s": float(
                sum(t["wall_time_s"] or 0.0 for t in trials) + sum(r["wall_time_s"] for r in rechecks.values())
            ),
            "rechecks": [rechecks[n] for n in sorted(rechecks)],
            "best": None
            if best is None
            else {
                "number": best.number,
                "value": best.value,
                "mean_over_seeds": score(best) if best.number in rechecks else None,
                "params": dict(best.params),
                "settings": best.user_attrs.get("settings"),
                "evaluations": best.user_attrs.get("evaluations"),
            },
            "trials": trials,
            "provenance": {
                "git_commit": git_commit(),
                "package_versions": package_versions(("optuna", "stable_baselines3", "torch", "mujoco", "gymnasium")),
                "machine": machine_info(include_gl=False),
            },
        }
    )


def best_yaml(summary: Mapping[str, Any]) -> str:
    """The best trial's hyperparameters as an rl-baselines3-zoo entry (merge them into agents/hyperparams/<algo>.yml)."""
    best = summary["best"]
    config = summary["config"]
    again = (
        f", mean {best['mean_over_seeds']:.3f} over it and a recheck on a second tuning seed"
        if best.get("mean_over_seeds") is not None
        else ""
    )
    head = (
        f"# The best of {summary['counts']['complete']} complete trials ({summary['counts']['pruned']} pruned) of "
        f"slice-bench tune {config['algo']}: trial {best['number']}, mean return {best['value']:.3f} at "
        f"{config['budget']} env steps over {config['eval_episodes']} tuning episodes{again}. Every trial: "
        "summary.json.\n"
    )
    return head + yaml.safe_dump({config["env_id"]: best["settings"]}, sort_keys=True)


def write_summary(study: Any, config: TuneConfig, fixed: Mapping[str, Any]) -> dict[str, Any]:
    """Writes ``summary.json`` and, once a trial is complete, ``best.yml`` (both atomically)."""
    summary = summarize(study, config, fixed)
    folder = config.folder
    write_json_atomic(folder / "summary.json", summary)
    if summary["best"] is not None:
        target = folder / "best.yml"
        tmp = target.with_suffix(".yml.tmp")
        tmp.write_text(best_yaml(summary), encoding="utf-8")
        tmp.replace(target)
    return summary


def format_summary(summary: Mapping[str, Any], top: int = 5) -> str:
    """A few lines for the terminal: counts, machine time, the best trials."""
    trials = [t for t in summary["trials"] if t["state"] == "complete"]
    trials.sort(key=lambda t: -(t["value"] if t["value"] is not None else -math.inf))
    c = summary["counts"]
    lines = [
        f"{summary['config']['algo']}: {c['complete']} complete, {c['pruned']} pruned, {c['fail']} failed trials; "
        f"{summary['machine_time_s'] / 60:.1f} min of trials"
    ]
    for t in trials[:top]:
        commands = (t["evaluations"] or [{}])[-1].get("commands", {})
        lines.append(
            f"  trial {t['number']:>3}: return {t['value']:.3f}, mean command {commands.get('mean_mm', float('nan')):.1f} "
            f"mm, {commands.get('distinct')} distinct  {json.dumps(t['params'], sort_keys=True)}"
        )
    return "\n".join(lines)
