"""``slice-bench tune``: seeds disjoint from the benchmark's, valid draws, a seeded and resumable study, a neutral evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest
import torch
import yaml

from agents.sb3 import ALGOS, load_hyperparams, sb3_kwargs
from benchmarks.cli import main
from benchmarks.harness.spec import eval_episode_seeds, train_seed
from benchmarks.harness.tuning import (
    SEARCH_SPACES,
    TuneConfig,
    TuningError,
    open_study,
    run_study,
    run_trial,
    trial_settings,
    tuning_eval_seeds,
    tuning_train_seed,
)

# A trial small enough for CI: PPO on 2 envs, an update every 16 env steps.
TINY = {"n_envs": 2, "n_steps": 8, "batch_size": 8, "n_epochs": 1}


def test_tuning_seeds_are_disjoint_from_the_benchmark_seeds() -> None:
    benchmark_eval = {s for k in range(1000) for s in eval_episode_seeds(k, 50)}
    benchmark_train = {train_seed(k) for k in range(1000)}
    tuning = set(tuning_eval_seeds(500))
    assert len(tuning) == 500
    assert not tuning & benchmark_eval
    assert tuning_train_seed() not in benchmark_train | benchmark_eval | tuning
    assert tuning_eval_seeds(10) == tuning_eval_seeds(500)[:10]  # a prefix-stable stream


@pytest.mark.parametrize("algo", ALGOS)
def test_every_draw_of_a_search_space_is_a_valid_configuration(algo: str) -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(8):
        trial = study.ask()
        settings = SEARCH_SPACES[algo](trial)
        params = load_hyperparams(algo, "SliceVegetable-v0", settings)  # raises on an unknown or bad value
        kwargs, _ = sb3_kwargs(algo, params, 10000)
        assert kwargs["policy"] == "MultiInputPolicy"
        # FixedTrial replays the sampled values into the same settings (best.yml, resumed trials).
        assert trial_settings(algo, trial.params) == settings
        study.tell(trial, 0.0)


def test_the_evaluation_on_the_way_leaves_training_unchanged() -> None:
    config = TuneConfig(algo="ppo", budget=48, evaluations=3, eval_episodes=2)
    result = run_trial(config, TINY)
    assert [row["env_steps"] for row in result["evaluations"]] == [16, 32, 48]

    import functools

    import gymnasium as gym
    import torch

    from agents.sb3 import SB3Agent
    from benchmarks.harness.evaluation import evaluate
    from benchmarks.harness.tuning import env_kwargs

    make_env = functools.partial(gym.make, "SliceVegetable-v0", **env_kwargs())
    plain = SB3Agent("ppo", "SliceVegetable-v0", TINY)
    plain.train(make_env, 48, tuning_train_seed())
    watched = SB3Agent("ppo", "SliceVegetable-v0", TINY)
    env = make_env()
    seen = []

    def evaluated(_budget: int, so_far) -> bool:
        evaluate(watched, env, tuning_eval_seeds(2))
        seen.append(so_far.env_steps)
        return True

    watched.train(make_env, 48, tuning_train_seed(), on_the_way=[16, 32], at_budget=evaluated)
    assert seen == [16, 32]  # the env steps of each evaluation
    for a, b in zip(plain.model.policy.parameters(), watched.model.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    # A pruned trial: at_budget returning False ends the training at that budget.
    pruned = SB3Agent("ppo", "SliceVegetable-v0", TINY)
    report = pruned.train(make_env, 48, tuning_train_seed(), on_the_way=[16, 32], at_budget=lambda b, r: False)
    env.close()
    assert report.env_steps == 16


def test_a_study_is_seeded_resumable_and_refuses_another_configuration(tmp_path: Path) -> None:
    def study(folder: Path, trials: int, **changes: object) -> dict:
        fields = {"budget": 32, "evaluations": 2, "eval_episodes": 2, "startup_trials": 1, **changes}
        config = TuneConfig(algo="ppo", trials=trials, out=str(folder), **fields)  # type: ignore[arg-type]
        run_study(config, TINY, log=lambda _line: None)
        return json.loads((folder / "summary.json").read_text())

    first = study(tmp_path / "a", 3)
    # The device is no part of the study (as the threads are not); on a CPU-only machine auto is the CPU.
    again = study(tmp_path / "b", 3, device="auto" if torch.cuda.is_available() else "cpu")
    assert again["identity"] == first["identity"] and again["device"] == first["device"]
    # Each trial records the device it trained on (a study resumed elsewhere keeps the earlier ones').
    assert all(t["device"] == first["device"] for t in first["trials"])
    assert first["counts"]["complete"] + first["counts"]["pruned"] == 3
    assert [t["params"] for t in first["trials"]] == [t["params"] for t in again["trials"]]
    assert [t["intermediate"] for t in first["trials"]] == [t["intermediate"] for t in again["trials"]]
    assert first["seeds"]["train"] == tuning_train_seed()

    best = first["best"]
    entry = yaml.safe_load((tmp_path / "a" / "best.yml").read_text())["SliceVegetable-v0"]
    assert entry == best["settings"] and entry["n_steps"] == TINY["n_steps"]  # fixed settings win over draws
    assert best["value"] == max(t["value"] for t in first["trials"] if t["state"] == "complete")

    resumed = study(tmp_path / "a", 3)  # nothing left to do
    assert [t["number"] for t in resumed["trials"]] == [t["number"] for t in first["trials"]]
    extended = study(tmp_path / "a", 4)  # one more trial, after the first three
    assert len(extended["trials"]) == 4 and extended["trials"][:3] == resumed["trials"][:3]
    with pytest.raises(TuningError, match="another configuration"):
        study(tmp_path / "a", 4, budget=64)
    # A recheck trains the best complete trial again on tuning seed 1; the best is then its mean.
    rechecked = study(tmp_path / "a", 4, recheck=1)
    assert len(rechecked["trials"]) == 4 and [r["seed_index"] for r in rechecked["rechecks"]] == [1]
    check = rechecked["rechecks"][0]
    assert check["train_seed"] == tuning_train_seed(1) != tuning_train_seed(0)
    top = max((t for t in extended["trials"] if t["state"] == "complete"), key=lambda t: t["value"])
    assert check["trial"] == top["number"] == rechecked["best"]["number"]
    assert rechecked["best"]["mean_over_seeds"] == pytest.approx((top["value"] + check["value"]) / 2)
    assert check["device"] == first["device"]
    assert "recheck" in (tmp_path / "a" / "best.yml").read_text().splitlines()[0]


def test_a_trial_killed_while_running_is_tried_again_first(tmp_path: Path) -> None:
    config = TuneConfig(algo="td3", out=str(tmp_path))
    study = open_study(config, {})
    crashed = study.ask()  # a trial that never reported: its process died
    SEARCH_SPACES["td3"](crashed)
    reopened = open_study(config, {})
    states = [t.state.name for t in reopened.get_trials()]
    assert states == ["FAIL", "WAITING"]
    retried = reopened.ask()
    SEARCH_SPACES["td3"](retried)
    assert retried.params == crashed.params


def test_cli_refuses_settings_of_another_algorithm(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["tune", "--algo", "ppo", "--out", str(tmp_path), "--set", "td3.noise_std=0.3"])
    assert code == 2
    assert "settings of td3 given, but the study tunes ppo" in capsys.readouterr().err
    assert main(["tune", "--algo", "ppo", "--out", str(tmp_path), "--set", "ppo.nosuch=1"]) == 2
    assert "unknown hyperparameter" in capsys.readouterr().err
    assert not (tmp_path / "journal.log").exists()


def test_a_constant_policy_is_never_the_best_trial() -> None:
    from benchmarks.harness.tuning import summarize

    study = optuna.create_study(direction="maximize")
    for value, constant in ((4.0, True), (3.0, False)):
        trial = study.ask()
        trial.suggest_float("learning_rate", 1e-4, 1e-3)
        trial.set_user_attr("settings", {"learning_rate": trial.params["learning_rate"]})
        trial.set_user_attr("evaluations", [{"mean_return": value, "commands": {"constant_policy": constant}}])
        study.tell(trial, value)
    best = summarize(study, TuneConfig(algo="a2c"), {})["best"]
    assert best["value"] == 3.0  # the constant trial scored higher, and is degenerate


def test_a_device_the_machine_lacks_is_refused_by_name() -> None:
    with pytest.raises(TuningError, match="cud") as err:
        TuneConfig(device=f"cuda:{torch.cuda.device_count()}" if torch.cuda.is_available() else "cuda")
    assert err.value.setting == "device"
    with pytest.raises(TuningError) as bad:
        TuneConfig(device="gpu")
    assert bad.value.setting == "device"


def test_a_trial_trains_on_the_study_s_device(monkeypatch: pytest.MonkeyPatch) -> None:
    from agents.sb3 import SB3Agent

    seen = []
    original = SB3Agent.train

    def spy(self: SB3Agent, *args: object, **kwargs: object) -> object:
        seen.append(kwargs.get("device"))
        return original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(SB3Agent, "train", spy)
    result = run_trial(TuneConfig(algo="ppo", budget=16, evaluations=1, eval_episodes=1, device="cpu"), TINY)
    assert seen == [torch.device("cpu")] and result["train_env_steps"] == 16
