"""Reference policies: the scripted yardsticks every learned agent is compared with.

Each policy acts on the raw env (actions in metres) through ``reset(seed)`` and ``act(obs)``.
Those that need to know the vegetable read it from the privileged state, so their env must be
made with ``privileged_state=True`` (the learned agents never see it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.registry import TrainReport
from slice_env import task
from slice_env.env import PRIVILEGED_STATE_FIELDS
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, nominal_thickness_m, slice_reward
from slice_env.vegetables import VegetableType

_IS_TOMATO = PRIVILEGED_STATE_FIELDS.index("is_tomato")
_REMAINING = PRIVILEGED_STATE_FIELDS.index("remaining_length_m")
# Kept back from the last cut so that the arm's tracking noise (clipped at 3 x 0.5 mm) cannot take
# the blade onto the tongs, which would be a STOP.
LAST_CUT_MARGIN_M = 0.0015


def _action(thickness_m: float) -> np.ndarray:
    return np.array([np.clip(thickness_m, ACTION_LOW_M, ACTION_HIGH_M)], dtype=np.float32)


def _state(obs: dict[str, Any]) -> np.ndarray:
    if "state" not in obs:
        raise KeyError("this reference policy reads obs['state']: make the env with privileged_state=True")
    return np.asarray(obs["state"])


def target_thickness_m(obs: dict[str, Any]) -> float:
    """Nominal thickness of the requested class, read from the privileged state and the target.

    Raises:
        KeyError: the observation has no ``state`` (make the env with ``privileged_state=True``).
    """
    kind = VegetableType.TOMATO if _state(obs)[_IS_TOMATO] > 0.5 else VegetableType.CUCUMBER
    return nominal_thickness_m(kind, int(np.argmax(obs["target"])))


def cuttable_length_m(obs: dict[str, Any]) -> float:
    """What the held piece can still give (``slice_env.task.cuttable_length_m``), from the privileged state."""
    state = _state(obs)
    kind = VegetableType.TOMATO if state[_IS_TOMATO] > 0.5 else VegetableType.CUCUMBER
    return task.cuttable_length_m(float(state[_REMAINING]), kind)


class RandomPolicy:
    """Commands drawn uniformly from the action range, from its own seeded generator."""

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        return _action(float(self._rng.uniform(ACTION_LOW_M, ACTION_HIGH_M)))


class ConstantRatioPolicy:
    """Commands ``ratio`` times the requested class's nominal thickness at every step.

    When less than that is left, it commands what is left (less ``LAST_CUT_MARGIN_M``) instead of
    a command the set-up cannot execute, so its episodes end by running out of vegetable, not by
    a STOP. It knows the vegetable (privileged state), not the knife's bias. ``ratio=1`` is the
    *naive* reference policy.

    Args:
        ratio: commanded thickness over the nominal one (``1.0`` asks for the target itself).
    """

    def __init__(self, ratio: float) -> None:
        if not (np.isfinite(ratio) and ratio > 0):
            raise ValueError(f"ratio must be a positive number, got {ratio!r}")
        self.ratio = float(ratio)

    def reset(self, seed: int | None = None) -> None:
        del seed  # deterministic

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        wanted = self.ratio * target_thickness_m(obs)
        return _action(min(wanted, cuttable_length_m(obs) - LAST_CUT_MARGIN_M))


def best_split(cuttable_m: float, steps_left: int, target_m: float, closeness_log_std: float) -> tuple[int, float]:
    """The most reward a length can still give if it is cut into equal slices, and how many.

    Cutting ``n`` equal slices of ``cuttable_m / n`` (at most the action range's 8 cm, at least its
    4 mm, at most ``steps_left`` of them) earns ``n * slice_reward(cuttable_m / n, target_m)``.
    Equal slices are the best split of a length for this reward when the slices come out as
    commanded (the reward is concave enough near the target), so this is the value-to-go the
    oracle adds to the reward of the cut it simulates.

    Args:
        cuttable_m: what the held piece can still give.
        steps_left: cuts left before the time limit.
        target_m: the requested class's nominal thickness.
        closeness_log_std: the env's ``RewardConfig.closeness_log_std``.

    Returns:
        ``(n, value)``: the best number of slices (0 when none fits) and the reward they earn.
    """
    n_max = min(int(steps_left), int(cuttable_m // ACTION_LOW_M))
    if n_max < 1:
        return 0, 0.0
    n = np.arange(1, n_max + 1)
    values = n * slice_reward(np.minimum(cuttable_m / n, ACTION_HIGH_M), target_m, closeness_log_std)
    best = int(np.argmax(values))
    return int(n[best]), float(values[best])


class OraclePolicy:
    """Plans on the true simulator: the upper bound of the normalised score.

    At every step it saves the whole env state (``env.unwrapped.snapshot()``), tries commands on
    the real simulator, restores the state after each try (``restore(snapshot)``: bitwise exact,
    the env's random generator included, so a try meets the same tracking noise as the real cut
    will) and commands the best one. Which thickness to aim for:

    * the target's nominal thickness ``T`` (the greedy choice, the most reward for this slice);
    * with ``value_to_go=True`` (default), also ``C / n*``: the thickness that splits the cuttable
      length ``C`` into the ``n*`` equal slices earning the most (:func:`best_split`). When ``C`` is
      not a whole number of target slices, ``n*`` slightly thinner (or thicker) slices beat ``n``
      target slices and a useless remainder. Without it (the one-step greedy oracle), what is left
      when that is less than ``1.5 T``, rather than a STOP.

    For each aim ``d`` it searches the command whose simulated actual thickness is ``d``: command
    ``d``, read the actual thickness ``a``, correct by the error (``command += d - a``), up to
    ``iterations`` tries (the hidden knife bias is close to constant, so one or two corrections hit
    ``d`` to a fraction of a millimetre). Every try is scored by its simulated reward plus, with
    ``value_to_go``, the best split of what it leaves over the cuts left; the best try is commanded.

    It reads the vegetable and the cuttable length from the privileged state (make the env with
    ``privileged_state=True``) and must be bound to its env (:meth:`bind`) before acting.

    Args:
        iterations: simulated tries per aimed thickness (>= 1; 2: one correction of the bias).
        value_to_go: also aim for the best equal split of the rest (a deeper plan); False is the
            one-step greedy oracle.
    """

    def __init__(self, iterations: int = 2, value_to_go: bool = True) -> None:
        if not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
        self.iterations = int(iterations)
        self.value_to_go = bool(value_to_go)
        self._env: Any = None
        self._max_steps = 0
        self._steps = 0
        self.simulated_steps = 0
        """Simulated (tried and undone) env steps since :meth:`bind`: the price of the lookahead."""
        self.last_plan: dict[str, float] = {}
        """The last decision: the command, its simulated reward and its score (reward + value-to-go)."""

    def bind(self, env: Any) -> None:
        """Attaches the env whose simulator the oracle plans on (the one it acts in).

        Raises:
            TypeError: the env has no ``snapshot()`` / ``restore()`` (an older ``slice_env``).
        """
        base = env.unwrapped
        if not (callable(getattr(base, "snapshot", None)) and callable(getattr(base, "restore", None))):
            raise TypeError(
                f"the oracle plans with env.unwrapped.snapshot() / restore(snap), which {type(base).__name__} "
                "does not have: update slice_env to a version with the snapshot API"
            )
        self._env = base
        spec = getattr(env, "spec", None)
        self._max_steps = int(spec.max_episode_steps) if spec is not None and spec.max_episode_steps else 24
        self.simulated_steps = 0

    def reset(self, seed: int | None = None) -> None:
        del seed  # deterministic given the env's state
        self._steps = 0

    def _try(self, snapshot: Any, command_m: float) -> tuple[float, dict[str, Any], bool]:
        _, reward, terminated, truncated, info = self._env.step(_action(command_m))
        self._env.restore(snapshot)
        self.simulated_steps += 1
        return float(reward), info, bool(terminated or truncated)

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("OraclePolicy.act before bind(env): bind it to the env it acts in")
        target = target_thickness_m(obs)
        cuttable = cuttable_length_m(obs)
        sigma = float(self._env.reward_config.closeness_log_std)
        steps_left = max(self._max_steps - self._steps, 1)
        aims = [target]
        if self.value_to_go:
            n, _ = best_split(cuttable, steps_left, target, sigma)
            if n >= 1:
                aims.append(min(cuttable / n, ACTION_HIGH_M))
        elif cuttable < 1.5 * target:
            aims.append(cuttable - LAST_CUT_MARGIN_M)  # greedy: the rest, rather than a STOP
        snapshot = self._env.snapshot()
        best_score, best_command, best_reward = -np.inf, float(_action(target)[0]), float("nan")
        tried: set[float] = set()
        for aim in dict.fromkeys(round(a, 6) for a in aims):
            command = float(_action(aim)[0])
            for _ in range(self.iterations):
                if command in tried:
                    break
                tried.add(command)
                reward, info, done = self._try(snapshot, command)
                score = reward
                if self.value_to_go and not done and info["slice_created"]:
                    left = float(info["cuttable_length_m"])
                    score += best_split(left, steps_left - 1, target, sigma)[1]
                if score > best_score:
                    best_score, best_command, best_reward = score, command, reward
                if not info["slice_created"]:
                    command = float(_action(command - LAST_CUT_MARGIN_M)[0])  # a STOP: aim shorter
                    continue
                command = float(_action(command + aim - float(info["actual_thickness_m"]))[0])
        self._steps += 1
        self.last_plan = {"command_m": best_command, "score": best_score, "reward": best_reward}
        return _action(best_command)

    def config(self) -> dict[str, Any]:
        """The oracle's settings (recorded with results)."""
        return {"iterations": self.iterations, "value_to_go": self.value_to_go}


class ReferenceAgent:
    """A reference policy behind the benchmark's agent interface (``agents.registry.BenchmarkAgent``).

    Nothing to train: :meth:`train` reports zero env steps. The oracle is bound to the evaluation
    env in :meth:`wrap_eval_env`.

    Args:
        name: ``random``, ``naive`` or ``oracle``.
        policy: the policy object.
    """

    def __init__(self, name: str, policy: Any) -> None:
        self.name = name
        self.policy = policy

    def hyperparameters(self) -> dict[str, Any]:
        """The policy's name, class and settings."""
        config = self.policy.config() if hasattr(self.policy, "config") else {}
        if isinstance(self.policy, ConstantRatioPolicy):
            config = {"ratio": self.policy.ratio}
        return {"policy": self.name, "class": type(self.policy).__name__, **config}

    def train(self, make_env: Any, budget_env_steps: int, seed: int) -> Any:
        del make_env, budget_env_steps, seed
        return TrainReport(env_steps=0, wall_time_s=0.0)

    def wrap_eval_env(self, env: Any) -> Any:
        if isinstance(self.policy, OraclePolicy):
            self.policy.bind(env)
        return env

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def act(self, obs: Any) -> np.ndarray:
        return self.policy.act(obs)

    def inference_details(self) -> dict[str, Any]:
        """Extra evaluation figures: the oracle's simulated steps."""
        if isinstance(self.policy, OraclePolicy):
            return {"simulated_steps": self.policy.simulated_steps}
        return {}

    def close(self) -> None:
        """Nothing to free: the policies hold no models, and the env belongs to the caller."""


def make_benchmark_agent(env_id: str, overrides: dict[str, Any], policy: str) -> ReferenceAgent:
    """Registry factory of the reference policies (``agents.registry``).

    Args:
        env_id: unused (the references work on every slicing env).
        overrides: settings: ``ratio`` for naive; ``iterations``, ``value_to_go`` for oracle.
        policy: ``random``, ``naive`` or ``oracle``.

    Raises:
        ValueError: an unknown policy or setting.
    """
    del env_id
    known = {"random": (), "naive": ("ratio",), "oracle": ("iterations", "value_to_go")}
    if policy not in known:
        raise ValueError(f"unknown reference policy {policy!r}; known: {', '.join(known)}")
    unknown = set(overrides) - set(known[policy])
    if unknown:
        allowed = ", ".join(known[policy]) or "none"
        raise ValueError(f"reference policy {policy!r} has no setting {sorted(unknown)}; its settings: {allowed}")
    if policy == "random":
        return ReferenceAgent(policy, RandomPolicy())
    if policy == "naive":
        return ReferenceAgent(policy, ConstantRatioPolicy(float(overrides.get("ratio", 1.0))))
    return ReferenceAgent(policy, OraclePolicy(**overrides))
