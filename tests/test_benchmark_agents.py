"""The agent registry, the SB3 baselines' hyperparameters and training, the reference agents."""

from __future__ import annotations

import argparse
import functools

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the envs)
from agents import registry
from agents.references import ConstantRatioPolicy, ReferenceAgent, make_benchmark_agent
from agents.sb3 import ALGOS, HyperparameterError, SB3Agent, load_hyperparams, sb3_kwargs
from agents.sb3_diagnostics import COLUMNS
from benchmarks.cli import main
from benchmarks.cli.run import add_arguments, resolve_run_config
from benchmarks.harness.spec import RunConfig, expand_jobs
from slice_env import LogThicknessAction

# Small, fast env for training tests: 36 px (NatureCNN's minimum), primitive arms (cheaper to
# draw, same physics), no segmentation render.
SMALL_ENV = {"image_size": 36, "arm_visual": "primitive", "segmentation_boxes": False}


def test_unknown_agent_lists_the_known_ones(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(registry.UnknownAgentError) as info:
        registry.get_spec("latent_cme")
    message = str(info.value)
    assert "latent_cme" in message
    for name in ("random", "naive", "oracle", "ppo", "sac", "td3", "a2c", "ddpg"):
        assert name in message
    assert main(["run", "--agents", "nope", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert (
        "unknown agent 'nope'" in err
        and "known agents: random, naive, oracle, oracle_clairvoyant, target_only, ppo" in err
    )


def test_registry_rules() -> None:
    names = registry.agent_names()
    assert names[:3] == ("random", "naive", "oracle") and set(ALGOS) <= set(names)
    with pytest.raises(ValueError, match="already registered"):
        registry.register(registry.get_spec("ppo"))
    with pytest.raises(ValueError, match="only reference policies may read the privileged state"):
        registry.AgentSpec("x", "m:f", "d", kind="model-free", trains=True, privileged_state=True)
    with pytest.raises(ValueError, match="only reference policies may read more than the observation"):
        registry.AgentSpec("x", "m:f", "d", kind="model-free", trains=True, privileged="the future")
    with pytest.raises(ValueError, match="say what it reads in AgentSpec.privileged"):
        registry.AgentSpec("x", "m:f", "d", kind="reference", trains=False, privileged_state=True)
    with pytest.raises(ValueError, match="'module:attribute'"):
        registry.AgentSpec("x", "no_colon", "d", kind="model-free", trains=True)
    with pytest.raises(ValueError, match="a reference of the score has nothing to train"):
        registry.AgentSpec("x", "m:f", "d", kind="model-free", trains=True, score_reference="floor")
    for name in names:
        spec = registry.get_spec(name)
        assert callable(registry.resolve_factory(spec))
        assert spec.trains == (spec.kind != "reference" or name == "target_only")  # a sweep within the budget
        assert spec.privileged_state == (name in ("naive", "oracle", "oracle_clairvoyant"))
        assert bool(spec.privileged) == spec.privileged_state  # every privileged reader says what it reads
    # What the harness treats differently is a capability of the spec, not a name.
    assert registry.score_references() == {"floor": "random", "ceiling": "oracle"}
    oracle, naive = registry.get_spec("oracle"), registry.get_spec("naive")
    assert oracle.eval_cost_s_per_episode > naive.eval_cost_s_per_episode  # it looks ahead at every step
    jobs = expand_jobs(RunConfig(agents=("random", "naive", "oracle"), seeds=1))
    assert jobs[0].agent == "oracle"  # the longest job starts first
    # The default set (a run without --agents) leaves the ablations out; they run by name.
    assert registry.default_agent_names() == tuple(
        n for n in names if n not in ("latent_cem_adaptive", "latent_cem_loop", "oracle_clairvoyant")
    )  # the clairvoyant oracle is a reference of what foresight buys, run by name
    assert registry.get_spec("oracle_clairvoyant").score_reference is None
    assert all("ablation" in registry.get_spec(n).description for n in ("latent_cem_adaptive", "latent_cem_loop"))
    assert {j.agent for j in expand_jobs(RunConfig(seeds=1))} == set(registry.default_agent_names())
    shared = {n: registry.get_spec(n).shared_training for n in names}
    assert {n for n, group in shared.items() if group} == {"latent_cem", "latent_cem_adaptive", "latent_cem_loop"}
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        registry.check_settings("ppo", "SliceVegetable-v0", {"n_stepz": 3})
    registry.check_settings("ppo", "SliceVegetable-v0", {"n_steps": 3})  # builds the agent, trains nothing


def test_list_agents_says_what_each_reads_beyond_the_observation(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--list-agents"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name in registry.agent_names():
        spec = registry.get_spec(name)
        (i,) = [k for k, line in enumerate(lines) if line.split()[0] == (f"{name}†" if spec.privileged else name)]
        reads = lines[i + 1].strip()
        assert reads == f"reads beyond the observation: {spec.privileged or 'nothing (pixels and target only)'}"
    assert "the vegetable and the exact remaining length" in registry.get_spec("naive").privileged
    assert "simulator's state" in registry.get_spec("oracle").privileged
    assert "next cut's own noise" in registry.get_spec("oracle_clairvoyant").privileged
    assert not registry.get_spec("ppo").privileged and not registry.get_spec("latent_cem").privileged


def test_hyperparameter_files_load_for_every_env() -> None:
    for algo in ALGOS:
        for env_id in ("SliceVegetable-v0", "SliceCucumber-v0", "SliceTomato-v0"):
            params = load_hyperparams(algo, env_id)
            assert params["policy"] == "MultiInputPolicy" and params["image_size"] >= 36
    off = load_hyperparams("sac", "SliceVegetable-v0")
    assert (off["batch_size"], off["train_freq"], off["gradient_steps"]) == (64, 4, 1)  # the CPU-budget settings


def test_hyperparameter_errors_name_the_problem() -> None:
    with pytest.raises(HyperparameterError, match="unknown hyperparameter.*'n_stepz'"):
        load_hyperparams("ppo", "SliceVegetable-v0", {"n_stepz": 3})
    with pytest.raises(HyperparameterError, match="no entry for env 'Pendulum-v1'"):
        load_hyperparams("ppo", "Pendulum-v1")
    with pytest.raises(HyperparameterError, match="image_size must be an int >= 36"):
        load_hyperparams("sac", "SliceVegetable-v0", {"image_size": 32})
    with pytest.raises(HyperparameterError, match="unknown SB3 algorithm 'trpo'"):
        load_hyperparams("trpo", "SliceVegetable-v0")
    with pytest.raises(HyperparameterError, match="action_space must be one of \\['linear', 'log'\\], got 'exp'"):
        load_hyperparams("td3", "SliceVegetable-v0", {"action_space": "exp"})
    with pytest.raises(HyperparameterError, match="unknown policy_kwargs \\['log_std_inti'\\].*'log_std_init'"):
        load_hyperparams("ppo", "SliceVegetable-v0", {"policy_kwargs": {"log_std_inti": -1.0}})
    with pytest.raises(HyperparameterError, match="td3: unknown policy_kwargs \\['log_std_init'\\]"):
        load_hyperparams("td3", "SliceVegetable-v0", {"policy_kwargs": {"log_std_init": -1.0}})  # deterministic actor
    with pytest.raises(HyperparameterError, match="squash_output needs gSDE \\(use_sde: true\\)"):
        load_hyperparams("a2c", "SliceVegetable-v0", {"use_sde": False, "policy_kwargs": {"squash_output": True}})
    with pytest.raises(HyperparameterError, match="set it at the top level"):
        load_hyperparams("ppo", "SliceVegetable-v0", {"policy_kwargs": {"use_sde": True}})
    # SB3's own options against saturation pass where SB3 takes them (training them: below).
    for algo in ("ppo", "a2c"):
        gsde = {"use_sde": True, "policy_kwargs": {"squash_output": True, "log_std_init": -1.0}}
        assert load_hyperparams(algo, "SliceVegetable-v0", gsde)["policy_kwargs"]["squash_output"] is True
    assert load_hyperparams("sac", "SliceVegetable-v0", {"use_sde": True, "policy_kwargs": {"log_std_init": -2.0}})


def test_off_policy_settings_follow_the_budget() -> None:
    params = load_hyperparams("td3", "SliceVegetable-v0")
    kwargs, effective = sb3_kwargs("td3", params, budget_env_steps=500)
    assert effective == {"learning_starts": 100, "buffer_size": 500}  # 20 % of the budget; the budget
    assert kwargs["action_noise"] is not None and kwargs["policy"] == "MultiInputPolicy"
    kwargs, effective = sb3_kwargs("td3", params, budget_env_steps=50_000)
    assert effective == {"learning_starts": 2000, "buffer_size": 20000}
    schedule = sb3_kwargs("ppo", {**load_hyperparams("ppo", "SliceVegetable-v0"), "learning_rate": "lin_1e-3"}, 100)[0]
    assert schedule["learning_rate"](1.0) == pytest.approx(1e-3) and schedule["learning_rate"](0.5) == pytest.approx(
        5e-4
    )


def _train_and_act(seed: int) -> tuple[int, list[np.ndarray]]:
    agent = SB3Agent("ppo", "SliceVegetable-v0", {"n_steps": 8, "batch_size": 16, "n_epochs": 1, "image_size": 36})
    make_env = functools.partial(gym.make, "SliceVegetable-v0", **SMALL_ENV)
    report = agent.train(make_env, budget_env_steps=64, seed=seed)
    env = agent.wrap_eval_env(make_env())
    obs, _ = env.reset(seed=123)
    actions = []
    for _ in range(4):
        action = agent.act(obs)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()
    agent.close()
    return report, actions


def test_sb3_training_keeps_the_budget_and_is_seeded() -> None:
    report_a, actions_a = _train_and_act(seed=5)
    report_b, actions_b = _train_and_act(seed=5)
    report_c, actions_c = _train_and_act(seed=6)
    assert report_a.env_steps == report_b.env_steps == report_c.env_steps == 64  # 4 envs x 8 steps x 2 rollouts
    assert all(a.shape == (1,) and a.dtype == np.float32 and -1.0 <= a[0] <= 1.0 for a in actions_a)
    np.testing.assert_array_equal(np.concatenate(actions_a), np.concatenate(actions_b))  # same seed, same policy
    assert not np.array_equal(np.concatenate(actions_a), np.concatenate(actions_c))
    # The diagnostics are seeded too (no wall time in them), and sampling for them moved no generator.
    assert report_a.details["diagnostics"] == report_b.details["diagnostics"]
    assert report_a.details["diagnostics"]["points"]["env_steps"] == [32, 64]  # each rollout's end, then the end


_DIAGNOSED = {
    "gaussian": (  # PPO's file uses squashed gSDE: the plain clipped Gaussian is asked for here
        "ppo",
        {
            "n_steps": 8,
            "batch_size": 16,
            "n_epochs": 1,
            "use_sde": False,
            "policy_kwargs": {"log_std_init": 3.0, "squash_output": False},
        },
        64,  # two rollouts: the second's point holds the first update's KL
    ),
    "gsde_squashed": (
        "ppo",
        {
            "n_steps": 8,
            "batch_size": 16,
            "n_epochs": 1,
            "use_sde": True,
            "policy_kwargs": {"squash_output": True, "log_std_init": -2.0},
        },
        64,
    ),
    "sac": ("sac", {"learning_starts": 8}, 32),
    "td3": ("td3", {"learning_starts": 8, "train_freq": 1, "gradient_steps": 0}, 150),  # a point per step: capped
}


@pytest.mark.parametrize("case", sorted(_DIAGNOSED))
def test_sb3_training_records_the_action_distribution(case: str) -> None:
    algo, settings, budget = _DIAGNOSED[case]
    agent = SB3Agent(algo, "SliceVegetable-v0", {"image_size": 36, **settings})
    report = agent.train(functools.partial(gym.make, "SliceVegetable-v0", **SMALL_ENV), budget, seed=1)
    agent.close()
    record = report.details["diagnostics"]
    points = record["points"]
    assert set(points) == set(COLUMNS) and len({len(v) for v in points.values()}) == 1
    assert 1 <= len(points["env_steps"]) <= 100 and points["env_steps"][-1] == budget
    assert points["env_steps"] == sorted(set(points["env_steps"]))
    assert sum(points["episodes"]) == record["episodes"] > 0  # every training episode counted once
    for name in ("at_bound_share", "mode_at_bound_share"):
        assert all(0.0 <= v <= 1.0 for v in points[name])
    last = {name: values[-1] for name, values in points.items()}
    if algo == "ppo":  # the last update's statistics, from SB3's logger: none before the first update
        assert points["update_approx_kl"][0] is None and last["update_approx_kl"] >= 0.0
        assert 0.0 <= last["update_clip_fraction"] <= 1.0
    else:
        assert set(points["update_approx_kl"]) == set(points["update_clip_fraction"]) == {None}
    if case == "gaussian":  # sigma = e^3 = 20 in [-1, 1]: nearly every sample is clipped, the mean is not
        assert record["action_statistics"] == "gaussian"
        assert last["policy_std"] == pytest.approx(np.exp(3.0), rel=0.01) and last["at_bound_share"] > 0.8
        assert last["mode_at_bound_share"] == 0.0 and abs(last["action_mean"]) < 0.5
    elif case == "gsde_squashed":  # SB3 2.9.2 takes gSDE with squash_output: tanh never reaches a bound
        assert record["action_statistics"] == "squashed_gaussian" and last["at_bound_share"] == 0.0
        assert 0.0 < last["action_std"] < 1.0 and last["policy_std"] > 0.0
    elif case == "sac":
        assert record["action_statistics"] == "squashed_gaussian" and -1.0 < last["action_mean"] < 1.0
        assert last["policy_std"] > 0.0
    else:  # a deterministic actor: its spread over the batch is its std
        assert record["action_statistics"] == "deterministic" and last["policy_std"] is None
        assert points["action_std"] == points["mode_spread"] and len(points["env_steps"]) < budget


def test_the_action_space_setting_reaches_the_training_env() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = resolve_run_config(parser.parse_args(["--agents", "ppo", "--set", "ppo.action_space=log"]))
    assert config.overrides["ppo"] == {"action_space": "log"}
    settings = {**config.overrides["ppo"], "image_size": 36, "n_steps": 4, "batch_size": 16}
    agent = registry.make_agent("ppo", "SliceVegetable-v0", settings)
    agent.train(functools.partial(gym.make, "SliceVegetable-v0", **SMALL_ENV), 16, seed=0)
    wrappers, env = [], agent.model.get_env().envs[0]
    while isinstance(env, gym.Wrapper):
        wrappers.append(type(env))
        env = env.env
    assert LogThicknessAction in wrappers and gym.wrappers.RescaleAction not in wrappers
    assert agent.hyperparameters()["action_space"] == "log"
    assert "LogThicknessAction" in agent.hyperparameters()["observation"]["action"]
    view = agent.wrap_eval_env(gym.make("SliceVegetable-v0", **SMALL_ENV))
    view.reset(seed=0)
    info = view.step(np.array([0.0], dtype=np.float32))[4]
    assert info["commanded_thickness_m"] == pytest.approx(np.sqrt(0.004 * 0.08), rel=1e-6)  # the log scale's middle
    view.close()
    agent.close()
    # The interface is each file's: PPO's study chose log; a file without the key acts linearly.
    assert SB3Agent("ppo", "SliceVegetable-v0").hyperparameters()["action_space"] == "log"
    linear = SB3Agent("ppo", "SliceVegetable-v0", {"action_space": "linear"})
    assert linear.hyperparameters()["observation"]["action"].startswith("RescaleAction")


def test_sb3_agent_sees_pixels_and_target_only() -> None:
    agent = SB3Agent("a2c", "SliceVegetable-v0", {"image_size": 40})
    env = agent.wrap_eval_env(gym.make("SliceVegetable-v0", privileged_state=True, **{**SMALL_ENV, "image_size": 64}))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"pixels", "target"} and obs["pixels"].shape == (40, 40, 3) and obs["pixels"].dtype == np.uint8
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    info = env.step(np.array([1.0], dtype=np.float32))[4]
    assert info["commanded_thickness_m"] == pytest.approx(0.08)  # +1 is the range's top, 8 cm
    env.close()


def test_reference_agents() -> None:
    naive = make_benchmark_agent("SliceVegetable-v0", {}, policy="naive")
    assert isinstance(naive, ReferenceAgent) and isinstance(naive.policy, ConstantRatioPolicy)
    assert naive.policy.ratio == 1.0 and naive.hyperparameters()["ratio"] == 1.0
    with pytest.raises(ValueError, match="has no setting \\['iterations'\\]; its settings: ratio"):
        make_benchmark_agent("SliceVegetable-v0", {"iterations": 2}, policy="naive")
    oracle = registry.make_agent("oracle", "SliceVegetable-v0", {"noise": "expected"})
    assert oracle.hyperparameters()["noise"] == "expected"
    seer = registry.make_agent("oracle_clairvoyant", "SliceVegetable-v0")
    assert seer.hyperparameters() == {
        "policy": "oracle_clairvoyant",
        "class": "OraclePolicy",
        "iterations": 2,
        "value_to_go": True,
        "noise": "clairvoyant",
        "samples": 1,
        "margin_m": None,
    }
    with pytest.raises(ValueError, match="has no setting \\['noise'\\]"):
        registry.make_agent("oracle_clairvoyant", "SliceVegetable-v0", {"noise": "fresh"})
    random_agent = registry.make_agent("random", "SliceVegetable-v0")
    obs = {"target": np.eye(5, dtype=np.float32)[1]}
    random_agent.reset(11)
    first = [random_agent.act(obs)[0] for _ in range(3)]
    random_agent.reset(11)
    assert first == [random_agent.act(obs)[0] for _ in range(3)]  # each episode's draws from its seed
    assert all(0.004 <= a <= 0.08 for a in first)
