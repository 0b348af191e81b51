"""Reference policies: the scripted yardsticks every learned agent is compared with.

Each policy acts on the raw env (actions in metres) through ``reset(seed)`` and ``act(obs)``.
Those that need to know the vegetable read it from the privileged state, so their env must be
made with ``privileged_state=True`` (the learned agents never see it).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from agents.registry import EnvFactory, TrainReport
from slice_env import task
from slice_env.env import PRIVILEGED_STATE_FIELDS
from slice_env.labels import VegetableType
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, nominal_thickness_m, slice_reward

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


NOISE_MODES = ("expected", "fresh", "clairvoyant")
"""What the oracle's tries meet as the arm's tracking noise (:class:`OraclePolicy`'s ``noise``)."""
NOISE_CLIP_STD = 3.0
"""``slice_env.task.draw_tracking_noise_m`` clips the tracking noise at this many standard deviations."""
_NOISE_STREAM_KEY = 0x0AC1E
# The spawn key of the oracle's own noise stream: SeedSequence(seed) alone is the env's own stream
# (Gymnasium seeds np_random with it), whose draws are the real cuts' noise.


class OraclePolicy:
    """Plans on the true simulator from its state: the upper bound of the normalised score.

    At every step it saves the whole env state (``env.unwrapped.snapshot()``), tries commands on
    the real simulator, restores the state after each try (``restore(snapshot)``: bitwise exact,
    the env's random generator included) and commands the best one. What a try meets as the arm's
    tracking noise (``noise``) decides what the oracle knows:

    * ``"expected"`` (the default; the benchmark's ``oracle``): the tries meet no tracking noise (the
      env's ``execution_error`` with ``tracking_noise_std_m = 0`` during the try): each command is
      scored at its expected cut, and one correction finds the command that lands on the aim under
      the knife's hidden bias exactly (the noise has mean 0). The margin keeps the noise it ignores
      from turning a split's last cut into a STOP.
    * ``"fresh"``: before each try the env's generator is set to a fresh state drawn from a stream
      of the oracle's own, seeded per episode from :meth:`reset`'s seed (``SeedSequence(seed,
      spawn_key=(0x0AC1E,))``, never the env's own stream). A try then meets noise from the same
      distribution as the real cut, never the real cut's own draw; ``samples`` tries per command
      average it out (their mean reward and value-to-go score the command, their mean thickness
      corrects it). The restore puts the env's generator back, so the real step draws exactly what
      it would have without the oracle.
    * ``"clairvoyant"`` (the benchmark's ``oracle_clairvoyant``): a try meets the env's own next
      draw, the very noise the real cut will meet, so the oracle picks the command that lands best
      under it: it knows the future, which no policy can.

    Which thickness to aim for:

    * the target's nominal thickness ``T`` (the greedy choice, the most reward for this slice);
    * with ``value_to_go=True`` (default), also ``C / n*``: the thickness that splits the usable
      length ``C`` (the cuttable length less ``margin_m``) into the ``n*`` equal slices earning the
      most (:func:`best_split`). When ``C`` is not a whole number of target slices, ``n*`` slightly
      thinner (or thicker) slices beat ``n`` target slices and a useless remainder. Without it (the
      one-step greedy oracle), what is left when that is less than ``1.5 T``, rather than a STOP.

    The margin keeps the last cut of a split, which takes all of ``C``, off the tongs whatever noise
    the real cut meets: an oracle that does not know the noise must leave room for it (the noise
    is clipped at ``NOISE_CLIP_STD`` standard deviations). With a margin, every aim is at most
    ``C``. The clairvoyant oracle needs none: it knows where the real cut lands.

    For each aim ``d`` it searches the command whose simulated actual thickness is ``d``: command
    ``d``, read the actual thickness ``a``, correct by the error (``command += d - a``), up to
    ``iterations`` tries (the hidden knife bias is close to constant, so one or two corrections hit
    ``d`` to a fraction of a millimetre). Every try is scored by its simulated reward plus, with
    ``value_to_go``, the best split of what it leaves over the cuts left; the best try is commanded.

    It reads the vegetable and the cuttable length from the privileged state (make the env with
    ``privileged_state=True``) and must be bound to its env (:meth:`bind`) before acting.

    Why ``expected``: measured on the standard preset's 250 evaluation episodes (5 seeds x 50,
    every variant on the same episodes; ``slice-bench run --preset standard --agents oracle
    --set oracle.noise=... --seeds 5``; docs/results.md, "The oracle"), mean return, and the paired
    difference against ``expected`` with its 95 % CI over episodes stratified by seed:

    ==========================================  ======  ========================  ===========
    tries meet                                  return  vs expected               STOP eps.
    ==========================================  ======  ========================  ===========
    the next cut's own noise (clairvoyant)      6.443   +0.31 [+0.26, +0.36]      0.000
    no noise, margin 1.5 mm (``expected``)      6.134   0                         0.000
    no noise, margin 1.0 mm                     6.149   +0.02 [-0.01, +0.04]      0.016
    no noise, margin 0.5 mm                     6.006   -0.13 [-0.20, -0.06]      0.116
    no noise, no margin                         5.702   -0.43 [-0.53, -0.34]      0.292
    fresh noise, 4 tries per command averaged   6.068   -0.07 [-0.08, -0.05]      0.000
    fresh noise, one try, margin 1.5 mm         5.926   -0.21 [-0.26, -0.16]      0.020
    fresh noise, one try, no margin             5.705   -0.43 [-0.52, -0.35]      0.176
    (naive)                                     5.465   -0.67 [-0.80, -0.55]      0.000
    ==========================================  ======  ========================  ===========

    ``expected`` is within 0.3 % of the best variant tried (the 1 mm margin, whose difference is
    within the noise and which STOPs on 1.6 % of the episodes), costs one try per command like the
    cheapest (3.8 simulated cuts per real one; four fresh tries per command simulate 15.2 and
    score 1 % less), and its margin is the noise's own bound, not a value tuned on these episodes.
    A fresh try's thickness carries one draw of the noise into the correction (``command += d -
    a``), which adds noise to the real cut instead of removing the bias only; averaging tries
    shrinks that, and no noise removes it. A third iteration changes nothing (6.134): one
    correction already hits the aim.

    Args:
        iterations: simulated tries per aimed thickness (>= 1; 2: one correction of the bias).
        value_to_go: also aim for the best equal split of the rest (a deeper plan); False is the
            one-step greedy oracle.
        noise: ``"expected"``, ``"fresh"`` or ``"clairvoyant"`` (``NOISE_MODES``, see above).
        samples: tries per command with ``noise="fresh"`` (>= 1), averaged; 1 for the other modes.
        margin_m: room left for the noise on the last cut of a split, in metres; ``None``: the
            noise's clip, ``NOISE_CLIP_STD`` times the env's ``tracking_noise_std_m`` (1.5 mm), for
            ``fresh`` and ``expected``, and 0 for ``clairvoyant``.
    """

    def __init__(
        self,
        iterations: int = 2,
        value_to_go: bool = True,
        noise: str = "expected",
        samples: int = 1,
        margin_m: float | None = None,
    ) -> None:
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
        if noise not in NOISE_MODES:
            raise ValueError(f"noise must be one of {', '.join(NOISE_MODES)}, got {noise!r}")
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise ValueError(f"samples must be an int >= 1, got {samples!r}")
        if samples > 1 and noise != "fresh":
            raise ValueError(f"samples > 1 averages fresh noise: it needs noise='fresh', got noise={noise!r}")
        if margin_m is not None and not (isinstance(margin_m, (int, float)) and 0.0 <= margin_m < ACTION_HIGH_M):
            raise ValueError(f"margin_m must be None or a length in [0, {ACTION_HIGH_M}) m, got {margin_m!r}")
        self.iterations = int(iterations)
        self.value_to_go = bool(value_to_go)
        self.noise = noise
        self.samples = int(samples)
        self.margin_m = None if margin_m is None else float(margin_m)
        self._env: Any = None
        self._max_steps = 0
        self._steps = 0
        self._rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(_NOISE_STREAM_KEY,)))
        self.simulated_steps = 0
        """Simulated (tried and undone) env steps since :meth:`bind`: the price of the lookahead."""
        self.last_plan: dict[str, float] = {}
        """The last decision: the command, its simulated reward and its score (reward + value-to-go),
        means over its tries."""
        self.last_tries: list[tuple[float, float]] = []
        """The last decision's tries: ``(command, simulated actual thickness)`` (NaN without a slice)."""

    def bind(self, env: gym.Env) -> None:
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
        """Starts an episode; ``seed`` (the episode's env seed) seeds the oracle's own noise stream."""
        self._steps = 0
        self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_NOISE_STREAM_KEY,)))

    def margin(self) -> float:
        """The room left for the noise on a split's last cut (``margin_m``, or its default), in metres."""
        if self.margin_m is not None:
            return self.margin_m
        if self.noise == "clairvoyant":
            return 0.0
        return NOISE_CLIP_STD * float(self._env.execution_error.tracking_noise_std_m)

    def _try(self, snapshot: Any, command_m: float) -> tuple[float, dict[str, Any], bool]:
        env = self._env
        if self.noise == "fresh":
            bit_generator = env.np_random.bit_generator
            bit_generator.state = type(bit_generator)(int(self._rng.integers(2**63))).state
        execution_error = env.execution_error
        if self.noise == "expected":
            env.execution_error = dataclasses.replace(execution_error, tracking_noise_std_m=0.0)
        try:
            _, reward, terminated, truncated, info = env.step(_action(command_m))
        finally:
            env.execution_error = execution_error
            env.restore(snapshot)
        self.simulated_steps += 1
        return float(reward), info, bool(terminated or truncated)

    def _score(self, snapshot: Any, command_m: float, steps_left: int, target: float, margin: float) -> dict[str, Any]:
        """The command's tries: mean reward, mean score (reward + value-to-go), mean thickness of those
        that made a slice (NaN if none did)."""
        sigma = float(self._env.reward_config.closeness_log_std)
        rewards, scores, actuals = [], [], []
        for _ in range(self.samples):
            reward, info, done = self._try(snapshot, command_m)
            score = reward
            if info["slice_created"]:
                actuals.append(float(info["actual_thickness_m"]))
                if self.value_to_go and not done:
                    score += best_split(float(info["cuttable_length_m"]) - margin, steps_left - 1, target, sigma)[1]
            self.last_tries.append((command_m, actuals[-1] if info["slice_created"] else float("nan")))
            rewards.append(reward)
            scores.append(score)
        return {
            "reward": float(np.mean(rewards)),
            "score": float(np.mean(scores)),
            "actual": float(np.mean(actuals)) if actuals else float("nan"),
        }

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("OraclePolicy.act before bind(env): bind it to the env it acts in")
        target = target_thickness_m(obs)
        cuttable = cuttable_length_m(obs)
        margin = self.margin()
        usable = cuttable - margin
        sigma = float(self._env.reward_config.closeness_log_std)
        steps_left = max(self._max_steps - self._steps, 1)
        aims = [target]
        if self.value_to_go:
            n, _ = best_split(usable, steps_left, target, sigma)
            if n >= 1:
                aims.append(min(usable / n, ACTION_HIGH_M))
        elif cuttable < 1.5 * target:
            aims.append(cuttable - LAST_CUT_MARGIN_M)  # greedy: the rest, rather than a STOP
        if margin > 0.0:
            # Leave the noise its room (the clairvoyant oracle, margin 0, tries T as it always did).
            aims = [min(aim, usable) for aim in aims if usable >= ACTION_LOW_M] or [ACTION_LOW_M]
        snapshot = self._env.snapshot()
        best_score, best_command, best_reward = -np.inf, float(_action(aims[0])[0]), float("nan")
        tried: set[float] = set()
        self.last_tries = []
        for aim in dict.fromkeys(round(a, 6) for a in aims):
            command = float(_action(aim)[0])
            for _ in range(self.iterations):
                if command in tried:
                    break
                tried.add(command)
                result = self._score(snapshot, command, steps_left, target, margin)
                if result["score"] > best_score:
                    best_score, best_command, best_reward = result["score"], command, result["reward"]
                if not np.isfinite(result["actual"]):
                    command = float(_action(command - LAST_CUT_MARGIN_M)[0])  # a STOP: aim shorter
                    continue
                command = float(_action(command + aim - result["actual"])[0])
        self._steps += 1
        self.last_plan = {"command_m": best_command, "score": best_score, "reward": best_reward}
        return _action(best_command)

    def config(self) -> dict[str, Any]:
        """The oracle's settings (recorded with results)."""
        return {
            "iterations": self.iterations,
            "value_to_go": self.value_to_go,
            "noise": self.noise,
            "samples": self.samples,
            "margin_m": self.margin_m,
        }


class ReferenceAgent:
    """A reference policy behind the benchmark's agent interface (``agents.registry.BenchmarkAgent``).

    Nothing to train: :meth:`train` reports zero env steps. The oracle is bound to the evaluation
    env in :meth:`wrap_eval_env`.

    Args:
        name: ``random``, ``naive``, ``oracle`` or ``oracle_clairvoyant``.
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

    def train(self, make_env: EnvFactory, budget_env_steps: int, seed: int) -> TrainReport:
        del make_env, budget_env_steps, seed
        return TrainReport(env_steps=0, wall_time_s=0.0)

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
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
        overrides: settings: ``ratio`` for naive; ``iterations``, ``value_to_go``, ``noise``,
            ``samples``, ``margin_m`` for oracle; ``iterations``, ``value_to_go`` for
            oracle_clairvoyant (its tries always meet the real cut's noise).
        policy: ``random``, ``naive``, ``oracle`` or ``oracle_clairvoyant``.

    Raises:
        ValueError: an unknown policy or setting.
    """
    del env_id
    known = {
        "random": (),
        "naive": ("ratio",),
        "oracle": ("iterations", "value_to_go", "noise", "samples", "margin_m"),
        "oracle_clairvoyant": ("iterations", "value_to_go"),
    }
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
    if policy == "oracle_clairvoyant":
        return ReferenceAgent(policy, OraclePolicy(noise="clairvoyant", **overrides))
    return ReferenceAgent(policy, OraclePolicy(**overrides))
