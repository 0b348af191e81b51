"""The model-free baselines: Stable-Baselines3 PPO, A2C, SAC, TD3 and DDPG on the image observations.

Each algorithm's hyperparameters live in ``agents/hyperparams/<algo>.yml``, rl-baselines3-zoo
style: one entry per env id (YAML anchors share the defaults), every value commented there. Keys
that are not SB3 constructor arguments:

=================================  ===============================================================
key                                meaning
=================================  ===============================================================
``n_envs``                         training envs in one ``DummyVecEnv`` (in the job's process: the
                                   benchmark runs jobs in parallel, so no subprocess envs)
``image_size``                     side the agent downscales the env's pixels to (``cv2.INTER_AREA``)
                                   inside its own wrapper; the env renders at the benchmark's size
``noise_type``, ``noise_std``      TD3/DDPG exploration: ``normal`` -> ``NormalActionNoise``
``learning_starts_max_fraction``   off-policy: ``learning_starts`` is capped at this fraction of
                                   the budget, so a tiny smoke budget still learns (the effective
                                   value is recorded)
``action_space``                   how ``[-1, 1]`` maps onto the thickness (:data:`ACTION_SPACES`):
                                   ``linear`` (the default, :data:`DEFAULT_ACTION_SPACE`) or ``log``
=================================  ===============================================================

SB3's own options against actions stuck at a bound go where SB3 takes them: ``use_sde: true``
(gSDE, a constructor argument of PPO, A2C and SAC) with ``policy_kwargs: {squash_output: true}``
(PPO/A2C: a tanh-squashed Gaussian, which needs gSDE), ``policy_kwargs: {log_std_init: -1}``
(the Gaussian's initial log-std: PPO, A2C, SAC). ``policy_kwargs`` keys are checked against the
SB3 policy's constructor before any training.

``learning_rate: lin_3e-4`` is a linear decay to 0 (the zoo's notation); ``policy_kwargs.activation_fn``
is a name (``relu``, ``tanh``, ``elu``, ``leaky_relu``, ``gelu``, ``silu``), never evaluated code.

The agent's view of the env, in order: ``FilterObservation(["pixels", "target"])`` (never the
privileged state), :class:`PixelsResize` to ``image_size``, the action interface
(``action_space``: ``RescaleAction`` to ``[-1, 1]``, or ``slice_env.LogThicknessAction``). SB3
then transposes the uint8 HxWx3 pixels to channels-first itself (``VecTransposeImage``) and
``MultiInputPolicy`` runs its ``NatureCNN`` on them (at least 36 px a side) and concatenates the
target one-hot. Evaluation uses the same wrappers and ``predict(deterministic=True)``. Training
envs are also wrapped in SB3's ``Monitor`` (it only records the episodes' returns), and
``agents.sb3_diagnostics`` records the policy's actions and the returns over training into the
job record (``train.diagnostics``).

Budgets are upper bounds: a callback stops training before the next vector step (``n_envs`` env
steps) would pass the budget, so a budget that ``n_envs`` divides is used exactly; PPO/A2C's last
partial rollout is collected but not learned from.
"""

from __future__ import annotations

import copy
import inspect
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
import torch
import yaml
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.progress import Progress
from agents.registry import EnvFactory, TrainReport
from agents.sb3_diagnostics import TrainingDiagnostics
from slice_env.wrappers import LogThicknessAction

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
ALGOS: tuple[str, ...] = ("ppo", "a2c", "sac", "td3", "ddpg")
OFF_POLICY: frozenset[str] = frozenset({"sac", "td3", "ddpg"})
# Keys of the YAML files that configure this module rather than the SB3 constructor.
AGENT_KEYS: frozenset[str] = frozenset(
    {"n_envs", "image_size", "noise_type", "noise_std", "learning_starts_max_fraction", "policy", "action_space"}
)
ACTION_SPACES: dict[str, str] = {
    "linear": "RescaleAction to [-1, 1]",
    "log": "LogThicknessAction: [-1, 1] linear in log thickness (slice_env.wrappers)",
}
"""The action interfaces of every SB3 agent (``action_space``), with what the record says of each:
``linear``: ``gymnasium.wrappers.RescaleAction``, ``-1`` is 4 mm, ``+1`` 8 cm, linear in metres;
``log``: ``slice_env.LogThicknessAction``, the same ends, linear in the log of the thickness."""
DEFAULT_ACTION_SPACE = "linear"
# Policy constructor arguments that the algorithm sets itself (use_sde is the algorithm's argument).
_SET_BY_ALGORITHM = frozenset({"self", "observation_space", "action_space", "lr_schedule", "use_sde"})
OBSERVATION_KEYS: tuple[str, ...] = ("pixels", "target")
NATURE_CNN_MIN_PX = 36
_ACTIVATIONS = ("relu", "tanh", "elu", "leaky_relu", "gelu", "silu")


class HyperparameterError(ValueError):
    """A hyperparameter file or override that cannot be used; the message says which and how to fix it."""


def hyperparams_path(algo: str) -> Path:
    """``agents/hyperparams/<algo>.yml``."""
    return HYPERPARAMS_DIR / f"{algo}.yml"


def load_hyperparams(algo: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The hyperparameters of ``algo`` on ``env_id``, with ``overrides`` applied.

    Args:
        algo: one of :data:`ALGOS`.
        env_id: a key of the algorithm's YAML file.
        overrides: replace (or, for mappings such as ``policy_kwargs``, update) the file's values.

    Returns:
        A plain dict (YAML types: numbers, strings, lists, dicts).

    Raises:
        HyperparameterError: unknown algorithm, env id missing from the file, or a key SB3 does not know.
    """
    if algo not in ALGOS:
        raise HyperparameterError(f"unknown SB3 algorithm {algo!r}; known: {', '.join(ALGOS)}")
    path = hyperparams_path(algo)
    table = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if env_id not in table:
        raise HyperparameterError(
            f"{path} has no entry for env {env_id!r} (it has {', '.join(table)}); add one (YAML anchors "
            "can reuse the defaults)"
        )
    params = copy.deepcopy(dict(table[env_id]))
    for key, value in dict(overrides or {}).items():
        if isinstance(value, Mapping) and isinstance(params.get(key), Mapping):
            params[key] = {**params[key], **value}
        else:
            params[key] = value
    _check_keys(algo, params)
    return params


def _algo_class(algo: str) -> type:
    return {"ppo": sb3.PPO, "a2c": sb3.A2C, "sac": sb3.SAC, "td3": sb3.TD3, "ddpg": sb3.DDPG}[algo]


def _check_keys(algo: str, params: Mapping[str, Any]) -> None:
    if "device" in params:
        raise HyperparameterError(
            f"{algo}: device is not a hyperparameter: where an agent trains is the run's device setting "
            "(agents.devices), the same for every agent of a run"
        )
    accepted = set(inspect.signature(_algo_class(algo).__init__).parameters) - {"self", "env", "seed", "device"}  # type: ignore[misc]  # the class's own __init__ signature
    unknown = sorted(set(params) - accepted - AGENT_KEYS)
    if unknown:
        raise HyperparameterError(
            f"{algo}: unknown hyperparameter(s) {unknown}; SB3 {algo.upper()} accepts {sorted(accepted)}, and "
            f"this module reads {sorted(AGENT_KEYS)}"
        )
    if params.get("policy", "MultiInputPolicy") != "MultiInputPolicy":
        raise HyperparameterError(f"{algo}: the observations are a Dict, so policy must be MultiInputPolicy")
    size = params.get("image_size", NATURE_CNN_MIN_PX)
    if not isinstance(size, int) or size < NATURE_CNN_MIN_PX:
        raise HyperparameterError(f"{algo}: image_size must be an int >= {NATURE_CNN_MIN_PX} (NatureCNN), got {size!r}")
    if params.get("n_envs", 1) < 1:
        raise HyperparameterError(f"{algo}: n_envs must be >= 1")
    if params.get("noise_type") not in (None, "normal"):
        raise HyperparameterError(f"{algo}: noise_type must be 'normal' or absent, got {params['noise_type']!r}")
    if "learning_rate" in params and not _positive_rate(params["learning_rate"]):
        raise HyperparameterError(
            f"{algo}: learning_rate must be a positive number or lin_<positive number> (a linear decay), "
            f"got {params['learning_rate']!r}"
        )
    interface = params.get("action_space", DEFAULT_ACTION_SPACE)
    if interface not in ACTION_SPACES:
        raise HyperparameterError(f"{algo}: action_space must be one of {sorted(ACTION_SPACES)}, got {interface!r}")
    _check_policy_kwargs(algo, params)


def _check_policy_kwargs(algo: str, params: Mapping[str, Any]) -> None:
    """``policy_kwargs`` keys against the SB3 policy's constructor, and gSDE's squashing against ``use_sde``."""
    policy_kwargs = params.get("policy_kwargs") or {}
    if not isinstance(policy_kwargs, Mapping):
        raise HyperparameterError(f"{algo}: policy_kwargs must be a mapping, got {policy_kwargs!r}")
    if "use_sde" in policy_kwargs:
        raise HyperparameterError(
            f"{algo}: use_sde is an argument of SB3's {algo.upper()} itself: set it at the top level "
            "(use_sde: true), not in policy_kwargs"
        )
    policy_class = _algo_class(algo).policy_aliases["MultiInputPolicy"]  # type: ignore[attr-defined]  # every SB3 algorithm class has policy_aliases
    signature = inspect.signature(policy_class.__init__).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.values()):
        accepted = set(signature) - _SET_BY_ALGORITHM
        unknown = sorted(set(policy_kwargs) - accepted)
        if unknown:
            raise HyperparameterError(
                f"{algo}: unknown policy_kwargs {unknown}; SB3's {policy_class.__name__} accepts {sorted(accepted)}"
            )
    if policy_kwargs.get("squash_output") and not params.get("use_sde"):
        raise HyperparameterError(
            f"{algo}: policy_kwargs.squash_output needs gSDE (use_sde: true): SB3 squashes only its gSDE distribution"
        )


def _positive_rate(value: Any) -> bool:
    """A learning rate ``_schedule`` can use: a number > 0, or its text, or ``lin_<number > 0>``."""
    if isinstance(value, bool):
        return False
    if isinstance(value, str):
        try:
            value = float(value[4:] if value.startswith("lin_") else value)
        except ValueError:
            return False
    return isinstance(value, (int, float)) and value > 0


def _schedule(value: Any) -> Any:
    if isinstance(value, str) and value.startswith("lin_"):
        initial = float(value[4:])

        def linear(progress_remaining: float) -> float:
            return progress_remaining * initial

        return linear
    return float(value) if isinstance(value, str) else value


def sb3_kwargs(algo: str, params: Mapping[str, Any], budget_env_steps: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Turns the YAML values into SB3 constructor arguments.

    Args:
        algo: the algorithm.
        params: from :func:`load_hyperparams`.
        budget_env_steps: the training budget (caps ``learning_starts`` and ``buffer_size``).

    Returns:
        ``(kwargs, effective)``: the constructor's keyword arguments (``policy`` included), and the
        JSON-ready values actually used where they differ from the file (recorded with results).
    """
    kwargs = {k: v for k, v in params.items() if k not in AGENT_KEYS}
    kwargs["policy"] = "MultiInputPolicy"
    effective: dict[str, Any] = {}
    for key in ("learning_rate", "clip_range"):
        if key in kwargs:
            kwargs[key] = _schedule(kwargs[key])
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    if "activation_fn" in policy_kwargs:
        name = policy_kwargs["activation_fn"]
        if name not in _ACTIVATIONS:
            raise HyperparameterError(f"{algo}: activation_fn must be one of {_ACTIVATIONS}, got {name!r}")
        classes = {
            "relu": "ReLU",
            "tanh": "Tanh",
            "elu": "ELU",
            "leaky_relu": "LeakyReLU",
            "gelu": "GELU",
            "silu": "SiLU",
        }
        policy_kwargs["activation_fn"] = getattr(torch.nn, classes[name])
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    if algo in OFF_POLICY:
        fraction = float(params.get("learning_starts_max_fraction", 1.0))
        starts = min(int(kwargs.get("learning_starts", 100)), int(fraction * budget_env_steps))
        kwargs["learning_starts"] = effective["learning_starts"] = starts
        # The buffer never holds more than the budget; SB3 allocates buffer_size rows up front.
        size = min(int(kwargs.get("buffer_size", 1_000_000)), max(budget_env_steps, 1))
        kwargs["buffer_size"] = effective["buffer_size"] = size
        if params.get("noise_type") == "normal":
            std = float(params.get("noise_std", 0.1))
            kwargs["action_noise"] = NormalActionNoise(mean=np.zeros(1), sigma=std * np.ones(1))
    return kwargs, effective


class PixelsResize(gym.ObservationWrapper):
    """Downscales ``obs["pixels"]`` (uint8 HxWx3) to ``size x size`` with ``cv2.INTER_AREA`` (pixel averaging).

    Args:
        env: an env with a ``Dict`` observation holding ``pixels``.
        size: the new side in pixels; the wrapper is the identity when it equals the env's.
    """

    def __init__(self, env: gym.Env, size: int) -> None:
        super().__init__(env)
        self.size = int(size)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "pixels" not in space.spaces:
            raise ValueError("PixelsResize needs a Dict observation space with a 'pixels' entry")
        self.observation_space = spaces.Dict(
            {
                **space.spaces,
                "pixels": spaces.Box(0, 255, (self.size, self.size, space["pixels"].shape[2]), np.uint8),  # type: ignore[index, arg-type]  # a Box: its shape is set; gymnasium types Box dtypes as floating only
            }
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        pixels = observation["pixels"]
        if pixels.shape[0] != self.size or pixels.shape[1] != self.size:
            pixels = cv2.resize(pixels, (self.size, self.size), interpolation=cv2.INTER_AREA)
        return {**observation, "pixels": pixels}


def agent_view(env: gym.Env, image_size: int, action_space: str = DEFAULT_ACTION_SPACE) -> gym.Env:
    """The wrappers an SB3 agent sees the benchmark env through (training and evaluation alike).

    Raises:
        HyperparameterError: an ``action_space`` that is not a key of :data:`ACTION_SPACES`.
    """
    env = gym.wrappers.FilterObservation(env, list(OBSERVATION_KEYS))
    env = PixelsResize(env, image_size)
    if action_space == "log":
        return LogThicknessAction(env)
    if action_space != "linear":
        raise HyperparameterError(f"action_space must be one of {sorted(ACTION_SPACES)}, got {action_space!r}")
    shape = env.action_space.shape
    return gym.wrappers.RescaleAction(env, np.full(shape, -1.0, np.float32), np.full(shape, 1.0, np.float32))  # type: ignore[arg-type]  # a Box: its shape is set


def _stop_at_budget(budget: int, n_envs: int) -> Any:
    """An SB3 callback that stops ``learn`` before the next vector step would pass the budget."""

    class StopAtBudget(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps + n_envs <= budget

    return StopAtBudget()


def _report_progress(progress: Progress, budget: int) -> Any:
    """An SB3 callback that tells ``progress`` the env steps so far against the budget, at every vector step
    (``agents.progress``; the harness throttles what it sends on)."""

    class ReportProgress(BaseCallback):
        def _on_step(self) -> bool:
            progress("train", int(self.num_timesteps), int(budget))
            return True

    return ReportProgress()


def _at_smaller_budgets(budgets: Sequence[int], n_envs: int, reached: Callable[[int], bool | None]) -> Any:
    """An SB3 callback that calls ``reached(b)`` for each budget ``b`` at the step where a training of
    budget ``b`` alone stops (:func:`_stop_at_budget`'s test): the policy is then the one that training
    ends with. ``reached`` returning False ends this training there."""

    class AtSmallerBudgets(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.pending = sorted(int(b) for b in budgets)

        def _on_step(self) -> bool:
            while self.pending and self.num_timesteps + n_envs > self.pending[0]:
                if reached(self.pending.pop(0)) is False:
                    return False
            return True

    return AtSmallerBudgets()


class SB3Agent:
    """One Stable-Baselines3 algorithm as a benchmark agent (``agents.registry.BenchmarkAgent``).

    Args:
        algo: ``ppo``, ``a2c``, ``sac``, ``td3`` or ``ddpg``.
        env_id: the benchmark env (selects the YAML entry).
        overrides: hyperparameters replacing the file's.
    """

    def __init__(self, algo: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> None:
        self.algo = algo
        self.env_id = env_id
        self.params = load_hyperparams(algo, env_id, overrides)
        self.overrides = dict(overrides or {})
        self.image_size = int(self.params.get("image_size", 64))
        self.n_envs = int(self.params.get("n_envs", 1))
        self.action_space = str(self.params.get("action_space", DEFAULT_ACTION_SPACE))
        self.model: Any = None
        self._effective: dict[str, Any] = {}
        self._train_envs: Any = None

    def hyperparameters(self, budget: int | None = None) -> dict[str, Any]:
        """The YAML values, the overrides, the values used (budget-capped), the observation pipeline.

        ``budget``: the values used by a training of that budget (the record of a smaller budget
        served on the way, :meth:`same_training`: the same but for the replay buffer's capacity,
        which it never filled); default: this training's.
        """
        out: dict[str, Any] = {
            "algo": self.algo,
            "file": f"agents/hyperparams/{self.algo}.yml",
            "env_entry": self.env_id,
            "values": copy.deepcopy(self.params),
            "overrides": copy.deepcopy(self.overrides),
            "effective": dict(self._effective) if budget is None else sb3_kwargs(self.algo, self.params, budget)[1],
            "action_space": self.action_space,
            "observation": {
                "keys": list(OBSERVATION_KEYS),
                "image_size": self.image_size,
                "resize": "cv2.INTER_AREA",
                "action": ACTION_SPACES[self.action_space],
            },
            "stable_baselines3": sb3.__version__,
        }
        if self.model is not None:
            out["policy_parameters"] = int(sum(p.numel() for p in self.model.policy.parameters()))
        return out

    def same_training(self, smaller: int, larger: int) -> bool:
        """Whether the training of budget ``larger`` passes, at ``smaller`` env steps, through the very
        policy a training of budget ``smaller`` ends with, so that one training serves both
        (``train``'s ``on_the_way``): no setting may follow the budget. A linear schedule
        (``lin_``) does, and so do the off-policy values capped by it (``learning_starts``); the
        replay buffer's capacity does not matter (it is not full before the smaller budget)."""
        if any(str(self.params.get(k, "")).startswith("lin_") for k in ("learning_rate", "clip_range")):
            return False
        small = {k: v for k, v in sb3_kwargs(self.algo, self.params, smaller)[1].items() if k != "buffer_size"}
        large = {k: v for k, v in sb3_kwargs(self.algo, self.params, larger)[1].items() if k != "buffer_size"}
        return small == large

    def train(
        self,
        make_env: EnvFactory,
        budget_env_steps: int,
        seed: int,
        on_the_way: Sequence[int] = (),
        at_budget: Callable[[int, TrainReport], bool | None] | None = None,
        progress: Progress | None = None,
        device: torch.device | str = "cpu",
    ) -> TrainReport:
        """Builds the model on ``n_envs`` wrapped envs seeded from ``seed`` and learns for the budget.

        The report's details hold ``diagnostics`` (``agents.sb3_diagnostics``): the policy's
        actions and the training returns over training, at most 100 points. For each budget of
        ``on_the_way`` (smaller ones), ``at_budget(b, report)`` is called when the training holds
        the policy a training of budget ``b`` alone ends with (that policy, when the budgets are
        :meth:`same_training`); ``report`` is the training's so far (its diagnostics sampled on
        this budget's marks). It runs under ``torch.random.fork_rng``, so that evaluating the
        policy there never moves training's generators; its returning False ends the training
        there (``slice-bench tune`` prunes a trial so). ``progress`` (``agents.progress``) hears the env
        steps so far at every vector step. ``device`` (a ``torch.device`` or its string, ``agents.devices``)
        is where the policy trains and acts; it is not a hyperparameter (the YAML files and
        overrides cannot set it): the benchmark's worker resolves ``RunConfig.device`` to it.
        """
        start = time.perf_counter()
        kwargs, self._effective = sb3_kwargs(self.algo, self.params, budget_env_steps)
        self._train_envs = DummyVecEnv(
            [lambda: Monitor(agent_view(make_env(), self.image_size, self.action_space)) for _ in range(self.n_envs)]
        )
        # seed= seeds torch, numpy, the action space and the envs (env i gets seed + i at its first reset).
        self.model = _algo_class(self.algo)(
            env=self._train_envs, seed=int(seed), device=torch.device(device), verbose=0, **kwargs
        )
        diagnostics = TrainingDiagnostics(int(budget_env_steps))

        def reached(budget: int) -> bool | None:
            details = {
                "n_envs": self.n_envs,
                "diagnostics": diagnostics.record(),
                "trained_on_the_way_to": budget_env_steps,
            }
            n_updates = getattr(self.model, "_n_updates", None)
            if n_updates is not None:
                details["gradient_updates"] = int(n_updates)
            report = TrainReport(int(self.model.num_timesteps), time.perf_counter() - start, details)
            assert at_budget is not None
            with torch.random.fork_rng():
                return at_budget(budget, report)

        if budget_env_steps > 0:
            callbacks = [diagnostics, _stop_at_budget(int(budget_env_steps), self.n_envs)]
            if progress is not None:
                callbacks.append(_report_progress(progress, int(budget_env_steps)))
            if on_the_way:
                if at_budget is None:
                    raise ValueError("on_the_way needs at_budget")
                callbacks.append(_at_smaller_budgets(on_the_way, self.n_envs, reached))
            self.model.learn(total_timesteps=int(budget_env_steps), callback=CallbackList(callbacks))
        steps = int(self.model.num_timesteps)
        self._train_envs.close()
        self._train_envs = None
        details: dict[str, Any] = {"n_envs": self.n_envs}
        n_updates = getattr(self.model, "_n_updates", None)
        if n_updates is not None:
            details["gradient_updates"] = int(n_updates)
        if budget_env_steps > 0:
            details["diagnostics"] = diagnostics.record()
        return TrainReport(env_steps=steps, wall_time_s=time.perf_counter() - start, details=details)

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
        """The training wrappers (:func:`agent_view`)."""
        return agent_view(env, self.image_size, self.action_space)

    def reset(self, seed: int) -> None:
        del seed  # deterministic policy, no recurrent state

    def act(self, obs: Any) -> np.ndarray:
        """The policy's deterministic action (its mode), in [-1, 1]."""
        if self.model is None:
            raise RuntimeError(f"{self.algo}: act() before train()")
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape(1)

    def close(self) -> None:
        if self._train_envs is not None:
            self._train_envs.close()
        self.model = None


def make_benchmark_agent(env_id: str, overrides: dict[str, Any], algo: str) -> SB3Agent:
    """Registry factory of the SB3 baselines (``agents.registry``)."""
    return SB3Agent(algo, env_id, overrides)
