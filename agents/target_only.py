"""The ``target_only`` reference: one constant thickness per target class, found by a seeded sweep within the budget.

It reads only ``obs["target"]``, the one-hot of the requested class: never the pixels, never the
privileged state. It is therefore the best a policy can do without looking at the vegetable, a
floor for the learned agents: on the mixed env the classes *thin* and *thick* are asked of
cucumbers (2 and 4 cm) and of tomatoes (0.5 and 1 cm) alike, so one command per class must
serve both, and an agent that beats it reads the image.

Training is a sweep on the job's env, within the budget like a learned agent's training (every
env step counts; resets do not, as for SB3). For each target class the env can ask for, a grid of
``candidates`` thicknesses log-spaced over the action range (24 by default: a ratio of 1.14
between neighbours) is tried, one command held for a whole episode, and the candidate with the
highest mean return becomes the class's command. The sweep goes in rounds: round ``j`` gives every
(class, candidate) its ``j``-th episode, on the same episode seed for every candidate of a class
(common random numbers: the candidates of a class meet the same vegetables and knife errors, so
their difference is not noise of the draw). The episode seeds come from the job's training seed
(``numpy.random.default_rng(seed)``, each reset's target class read off the observation), a
stream apart from the evaluation seeds. Within a round the candidates go coarse to fine (the
grid's middle, then its quarters, then its eighths...), so a budget that ends mid-round has still
tried every class over the whole range. An episode starts only while the budget can hold a whole
one (the time limit, 24 steps), so at budget ``B`` the sweep uses at most ``B`` env steps; with
``episodes_per_candidate=0`` (the default) the rounds go on as long as the budget allows (about
800 env steps a round on the mixed env, so about 2 rounds at 2k and 25 at 20k), a positive value
caps them. A candidate is scored on the episodes every tried candidate of its class has had (a
round the budget cut short is left out of the comparison); a class the budget never reached gets
the grid's middle.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from agents.progress import Progress
from agents.registry import EnvFactory, TrainReport
from slice_env.labels import VegetableType
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, NUM_SLICE_CLASSES, TARGET_CLASSES

DEFAULT_CANDIDATES = 24
_SCAN_LIMIT = 10_000  # resets spent looking for one more episode of a class before giving up on it
_KINDS = {"cucumber": (VegetableType.CUCUMBER,), "tomato": (VegetableType.TOMATO,)}


def coarse_to_fine(n: int) -> list[int]:
    """The indices ``0 .. n-1``, the middle first, then the quarters, the eighths... (a van der Corput order)."""
    order: list[int] = []
    seen: set[int] = set()
    denominator = 2
    while len(order) < n and denominator <= 4 * n:
        for numerator in range(1, denominator, 2):
            index = int(round(numerator / denominator * (n - 1)))
            if index not in seen:
                seen.add(index)
                order.append(index)
        denominator *= 2
    return order + [i for i in range(n) if i not in seen]


def target_classes_of(env: gym.Env) -> tuple[int, ...]:
    """The classes a slicing env can ask for: ``slice_env.task.TARGET_CLASSES`` of its vegetables.

    Read from the env's ``vegetable`` argument (``mixed``, ``cucumber`` or ``tomato``: its
    configuration, the same for every episode), never from an episode's state; an env without one
    may ask for any class.
    """
    vegetable = getattr(env.unwrapped, "vegetable", None)
    if vegetable is None:
        return tuple(range(NUM_SLICE_CLASSES))
    kinds = _KINDS.get(vegetable, tuple(VegetableType))
    return tuple(sorted({k for kind in kinds for k in TARGET_CLASSES[kind]}))


def target_class(obs: dict[str, Any]) -> int:
    """The requested class: the index of the one-hot ``obs["target"]`` (nothing else of ``obs`` is read)."""
    return int(np.argmax(np.asarray(obs["target"])))


class _EpisodeSeeds:
    """Per class, its episodes' seeds in the order of one seeded stream (each reset's class read off its target)."""

    def __init__(self, env: Any, seed: int) -> None:
        self._env = env
        self._rng = np.random.default_rng(int(seed))
        self._pools: dict[int, list[int]] = {}
        self._exhausted: set[int] = set()

    def get(self, klass: int, j: int) -> int | None:
        """The ``j``-th episode seed of class ``klass`` (``None`` if the stream seems never to ask for it)."""
        pool = self._pools.setdefault(klass, [])
        scanned = 0
        while len(pool) <= j and klass not in self._exhausted:
            episode_seed = int(self._rng.integers(2**31))
            obs, _ = self._env.reset(seed=episode_seed)
            self._pools.setdefault(target_class(obs), []).append(episode_seed)
            scanned += 1
            if scanned >= _SCAN_LIMIT and len(pool) <= j:
                self._exhausted.add(klass)
        return pool[j] if len(pool) > j else None


class TargetOnlyAgent:
    """The ``target_only`` reference behind the benchmark's agent interface (``agents.registry.BenchmarkAgent``).

    Args:
        candidates: thicknesses per class in the sweep's grid (log-spaced over the action range, >= 2).
        episodes_per_candidate: at most this many episodes per (class, candidate); 0: as many as the budget holds.
    """

    def __init__(self, candidates: int = DEFAULT_CANDIDATES, episodes_per_candidate: int = 0) -> None:
        if isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer)) or candidates < 2:
            raise ValueError(f"candidates must be an int >= 2, got {candidates!r}")
        if (
            isinstance(episodes_per_candidate, bool)
            or not isinstance(episodes_per_candidate, (int, np.integer))
            or episodes_per_candidate < 0
        ):
            raise ValueError(
                f"episodes_per_candidate must be an int >= 0 (0: as the budget allows), got {episodes_per_candidate!r}"
            )
        self.candidates = int(candidates)
        self.episodes_per_candidate = int(episodes_per_candidate)
        self.grid_m = np.geomspace(ACTION_LOW_M, ACTION_HIGH_M, self.candidates)
        self.default_m = float(self.grid_m[coarse_to_fine(self.candidates)[0]])
        self.commands_m: dict[int, float] = {}
        """The command per target class, after :meth:`train` (a class missing here gets ``default_m``)."""

    def hyperparameters(self) -> dict[str, Any]:
        """The sweep's settings and grid (the choices are results: in the job record's ``train``)."""
        return {
            "policy": "target_only",
            "class": type(self).__name__,
            "candidates": self.candidates,
            "episodes_per_candidate": self.episodes_per_candidate,
            "grid": "log-spaced over the action range",
            "grid_mm": [round(float(t) * 1000.0, 4) for t in self.grid_m],
            "reads": ["target"],
        }

    def train(
        self, make_env: EnvFactory, budget_env_steps: int, seed: int, progress: Progress | None = None
    ) -> TrainReport:
        """The sweep: rounds of one episode per (class, candidate) on the job's env, within ``budget_env_steps``
        (``progress``, ``agents.progress``, hears the env steps used after each episode)."""
        start = time.perf_counter()
        env = make_env()
        try:
            spec = getattr(env, "spec", None)
            max_steps = int(spec.max_episode_steps) if spec is not None and spec.max_episode_steps else None
            classes = target_classes_of(env)
            seeds = _EpisodeSeeds(env, seed)
            returns: dict[int, list[list[float]]] = {k: [[] for _ in self.grid_m] for k in classes}
            order = coarse_to_fine(self.candidates)
            used, rounds, done = 0, 0, False
            while not done and (self.episodes_per_candidate == 0 or rounds < self.episodes_per_candidate):
                for index in order:
                    for klass in classes:
                        if budget_env_steps - used < (max_steps or 1):
                            done = True
                            break
                        episode_seed = seeds.get(klass, rounds)
                        if episode_seed is None:
                            continue
                        total, steps, whole = self._episode(
                            env, episode_seed, self.grid_m[index], budget_env_steps - used
                        )
                        used += steps
                        if whole:
                            returns[klass][index].append(total)
                        if progress is not None:
                            progress("train", used, budget_env_steps)
                    if done:
                        break
                if done:
                    break
                rounds += 1
                if all(seeds.get(k, rounds) is None for k in classes):
                    break  # no class has another episode to give
        finally:
            env.close()
        table: dict[int, dict[str, Any]] = {}
        for klass in classes:
            tried = [i for i, r in enumerate(returns[klass]) if r]
            if not tried:
                table[klass] = {"command_mm": round(self.default_m * 1000.0, 4), "tried": 0}
                self.commands_m[klass] = self.default_m
                continue
            common = min(len(returns[klass][i]) for i in tried)
            scores = {i: float(np.mean(returns[klass][i][:common])) for i in tried}
            best = max(tried, key=lambda i: (scores[i], -i))  # ties: the thinner command
            self.commands_m[klass] = float(self.grid_m[best])
            table[klass] = {
                "command_mm": round(float(self.grid_m[best]) * 1000.0, 4),
                "mean_return": round(scores[best], 5),
                "compared_on_episodes": common,
                "tried": len(tried),
                "mean_returns": [round(scores[i], 5) if i in scores else None for i in range(self.candidates)],
            }
        details = {
            "sweep_rounds": rounds,
            "sweep_episodes": int(sum(len(r) for k in classes for r in returns[k])),
            "classes": {str(k): v for k, v in table.items()},
        }
        return TrainReport(env_steps=used, wall_time_s=time.perf_counter() - start, details=details)

    @staticmethod
    def _episode(env: gym.Env, episode_seed: int, thickness_m: float, steps_left: int) -> tuple[float, int, bool]:
        """One episode of a constant command: ``(return, env steps, whether it ended within steps_left)``."""
        env.reset(seed=episode_seed)
        action = np.array([thickness_m], dtype=np.float32)
        total, steps = 0.0, 0
        while steps < steps_left:
            _, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            steps += 1
            if terminated or truncated:
                return total, steps, True
        return total, steps, False

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
        """The raw env: the agent commands metres."""
        return env

    def reset(self, seed: int) -> None:
        del seed  # deterministic, no state within an episode

    def act(self, obs: Any) -> np.ndarray:
        """The sweep's command for the requested class (only ``obs["target"]`` is read)."""
        thickness = self.commands_m.get(target_class(obs), self.default_m)
        return np.array([thickness], dtype=np.float32)

    def close(self) -> None:
        """Nothing to free: the sweep's env is closed after training."""


def make_benchmark_agent(env_id: str, overrides: dict[str, Any]) -> TargetOnlyAgent:
    """Registry factory of ``target_only`` (``agents.registry``).

    Args:
        env_id: unused (the sweep runs on the job's env, whichever it is).
        overrides: ``candidates``, ``episodes_per_candidate``.

    Raises:
        ValueError: an unknown setting or an invalid value.
    """
    del env_id
    known = ("candidates", "episodes_per_candidate")
    unknown = set(overrides) - set(known)
    if unknown:
        raise ValueError(f"target_only has no setting {sorted(unknown)}; its settings: {', '.join(known)}")
    return TargetOnlyAgent(**overrides)
