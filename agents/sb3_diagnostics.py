"""What an SB3 agent's training records of its policy: the action distribution, the share of actions at a bound, the returns.

:class:`TrainingDiagnostics` is an SB3 callback. Every ``budget / 99`` env steps (at the end of the
first rollout past each mark: a PPO rollout, an A2C update's 5 steps per env, an off-policy
algorithm's ``train_freq`` steps) and once at the end of training it records one point, so a job
keeps at most :data:`MAX_POINTS` of them, however long it trains. A point holds, in the ``[-1, 1]``
space the agent acts in (``action_space`` ``linear`` or ``log``: ``agents.sb3``), over the last
batch of observations (the rollout buffer, or the replay buffer's newest transitions; at most
:data:`MAX_OBSERVATIONS`, evenly spaced):

=======================  ==========================================================================
column                   meaning
=======================  ==========================================================================
``env_steps``            env steps so far (``num_timesteps``)
``action_mean``          mean of the policy's action distribution over the batch: a Gaussian's mean
                         before clipping (PPO, A2C), the squashed action ``tanh(u)`` (SAC; PPO/A2C
                         with gSDE's ``squash_output``; 8 samples per observation), the actor's
                         output (TD3, DDPG)
``action_std``           its standard deviation over the batch: for a Gaussian
                         ``sqrt(mean(sigma^2) + var(mu))`` (the mixture over observations, before
                         clipping), else the std of the squashed samples or of the actor's outputs
``policy_std``           the policy's own noise: the Gaussian's mean ``sigma``, the mean
                         per-observation std of the squashed samples (gSDE: its weights drawn anew
                         per sample); ``None`` for TD3/DDPG (their exploration noise is the
                         ``noise_std`` hyperparameter)
``mode_spread``          the std over the batch of the deterministic action (what evaluation
                         commands: the Gaussian's mean, ``tanh`` of the squashed one's, the actor's
                         output): 0 for a policy that ignores its observation
``at_bound_share``       share of the batch's executed actions (sampled, noise included, after
                         SB3's clipping to ``[-1, 1]``; an off-policy algorithm's uniform warm-up
                         actions before ``learning_starts`` too) within :data:`AT_BOUND_TOLERANCE`
                         of -1 or +1; a Gaussian sample beyond a bound is clipped onto it
``mode_at_bound_share``  the same for the deterministic action (clipped as ``predict`` clips it)
``episodes``             training episodes finished since the previous point (from ``Monitor``)
``return_mean``          their mean return (``None`` when none finished)
``update_approx_kl``     PPO only (else ``None``): the approximate KL of the last update before the
                         point, as SB3 logs it (``train/approx_kl``: the mean over its minibatches);
                         ``None`` before the first update
``update_clip_fraction`` PPO only: the share of that update's samples whose ratio was clipped
=======================  ==========================================================================

The batch is evaluated under ``torch.random.fork_rng``: sampling for the statistics never moves
the generator that training draws from, so a run with the diagnostics learns bit for bit as one
without them.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

AT_BOUND_TOLERANCE = 1e-3
"""An action with ``|a| >= 1 - AT_BOUND_TOLERANCE`` is at a bound (a squashed action never reaches ±1)."""
MAX_POINTS = 100
MAX_OBSERVATIONS = 256
SQUASHED_SAMPLES = 8
UPDATE_STATISTICS = {"update_approx_kl": "train/approx_kl", "update_clip_fraction": "train/clip_fraction"}
"""The columns read from SB3's logger: what its last ``train()`` recorded (PPO logs both; the others neither)."""
COLUMNS = (
    "env_steps",
    "action_mean",
    "action_std",
    "policy_std",
    "mode_spread",
    "at_bound_share",
    "mode_at_bound_share",
    "episodes",
    "return_mean",
    *UPDATE_STATISTICS,
)
STATISTICS = ("gaussian", "squashed_gaussian", "deterministic")
"""What ``action_mean`` / ``action_std`` describe (the ``action_statistics`` field)."""


def _round(value: float | None) -> float | None:
    return None if value is None else float(f"{value:.5g}")


def action_statistics_kind(model: Any) -> str:
    """``gaussian`` (PPO/A2C), ``squashed_gaussian`` (SAC; PPO/A2C with ``squash_output``) or ``deterministic`` (TD3/DDPG)."""
    if isinstance(model, OnPolicyAlgorithm):
        return "squashed_gaussian" if model.policy.squash_output else "gaussian"
    return "squashed_gaussian" if hasattr(model.policy.actor, "action_dist") else "deterministic"


def _at_bound_share(actions: np.ndarray) -> float:
    clipped = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    return float(np.mean(np.abs(clipped) >= 1.0 - AT_BOUND_TOLERANCE))


def _evenly_spaced(n: int, at_most: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, at_most)).round().astype(np.int64))


def _samples(dist: Any, log_std: Any) -> torch.Tensor:
    """:data:`SQUASHED_SAMPLES` draws of ``dist`` per observation, stacked.

    gSDE's noise is a linear map of the features with weights drawn once per rollout (or every
    ``sde_sample_freq`` steps): within a batch it is one draw. For its distribution the weights
    are drawn anew for each sample, and the policy's own are put back after.
    """
    if not isinstance(dist, StateDependentNoiseDistribution):
        return torch.stack([dist.sample() for _ in range(SQUASHED_SAMPLES)])
    saved = dist.exploration_mat, dist.exploration_matrices
    try:
        draws = []
        for _ in range(SQUASHED_SAMPLES):
            dist.sample_weights(log_std)
            draws.append(dist.sample())
    finally:
        dist.exploration_mat, dist.exploration_matrices = saved
    return torch.stack(draws)


class TrainingDiagnostics(BaseCallback):
    """Records the policy's action distribution and the training returns while SB3 learns.

    Args:
        budget_env_steps: the training budget (sets the spacing of the points).
        max_points: at most this many points (the last one at the end of training).
        max_observations: at most this many observations per point.
    """

    def __init__(
        self, budget_env_steps: int, max_points: int = MAX_POINTS, max_observations: int = MAX_OBSERVATIONS
    ) -> None:
        super().__init__(verbose=0)
        if max_points < 2:
            raise ValueError(f"max_points must be >= 2, got {max_points}")
        self._every = max(float(budget_env_steps) / (max_points - 1), 1.0)
        self._next_mark = self._every
        self._max_observations = int(max_observations)
        self.points: dict[str, list[Any]] = {name: [] for name in COLUMNS}
        self._returns_since: list[float] = []
        self._last_100: deque[float] = deque(maxlen=100)
        self._episodes = 0
        self._last_obs: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ SB3 hooks
    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            episode = info.get("episode")
            if episode is not None:
                self._returns_since.append(float(episode["r"]))
                self._last_100.append(float(episode["r"]))
                self._episodes += 1
        return True

    def _on_rollout_end(self) -> None:
        if self.num_timesteps >= self._next_mark:
            self._record()
            while self._next_mark <= self.num_timesteps:
                self._next_mark += self._every

    def _on_training_end(self) -> None:
        steps = self.points["env_steps"]
        if not steps or steps[-1] != self.num_timesteps or self._returns_since:
            self._record()

    # ------------------------------------------------------------------ the record
    def record(self) -> dict[str, Any]:
        """The ``train.diagnostics`` section of the job record (JSON-ready, columns of equal length)."""
        return {
            "action_statistics": action_statistics_kind(self.model),
            "at_bound_tolerance": AT_BOUND_TOLERANCE,
            "max_observations_per_point": self._max_observations,
            "points": {name: list(values) for name, values in self.points.items()},
            "episodes": self._episodes,
            "return_mean_last_100": _round(float(np.mean(self._last_100))) if self._last_100 else None,
        }

    def _record(self) -> None:
        obs, executed = self._batch()
        if obs is not None:
            self._last_obs = obs
        stats = self._action_stats(self._last_obs) if self._last_obs is not None else {}
        returns = self._returns_since
        row = {
            "env_steps": int(self.num_timesteps),
            **{name: _round(stats.get(name)) for name in ("action_mean", "action_std", "policy_std", "mode_spread")},
            "at_bound_share": _round(_at_bound_share(executed)) if executed is not None and executed.size else None,
            "mode_at_bound_share": _round(stats.get("mode_at_bound_share")),
            "episodes": len(returns),
            "return_mean": _round(float(np.mean(returns))) if returns else None,
            **self._update_stats(),
        }
        for name in COLUMNS:
            self.points[name].append(row[name])
        self._returns_since = []

    def _update_stats(self) -> dict[str, float | None]:
        """What SB3's logger holds of the last update (at a rollout's end it is not dumped yet)."""
        logged = getattr(getattr(self.model, "logger", None), "name_to_value", {})
        return {name: _round(float(logged[key])) if key in logged else None for name, key in UPDATE_STATISTICS.items()}

    def _batch(self) -> tuple[dict[str, np.ndarray] | None, np.ndarray | None]:
        """The newest observations and the actions executed on them, or ``(None, None)`` when none are stored."""
        model = self.model
        if isinstance(model, OnPolicyAlgorithm):
            buffer = model.rollout_buffer
            if getattr(buffer, "generator_ready", False):  # already flattened by a training pass
                obs = dict(buffer.observations)
                actions = buffer.actions
            else:
                rows = buffer.buffer_size if buffer.full else buffer.pos
                if rows == 0:
                    return None, None
                obs = {k: v[:rows].reshape(-1, *v.shape[2:]) for k, v in buffer.observations.items()}  # type: ignore[attr-defined]  # a Dict space: DictRolloutBuffer holds a dict
                actions = buffer.actions[:rows].reshape(-1, buffer.actions.shape[-1])
            pick = _evenly_spaced(len(actions), self._max_observations)
            return {k: v[pick] for k, v in obs.items()}, actions[pick]
        buffer = model.replay_buffer  # type: ignore[attr-defined]  # not on-policy: an off-policy algorithm
        rows = buffer.buffer_size if buffer.full else buffer.pos
        if rows == 0:
            return None, None
        newest = (buffer.pos - 1 - np.arange(min(rows, self._max_observations))) % buffer.buffer_size
        obs = {k: v[newest].reshape(-1, *v.shape[2:]) for k, v in buffer.observations.items()}
        return obs, buffer.actions[newest].reshape(-1, buffer.actions.shape[-1])

    def _action_stats(self, obs: dict[str, np.ndarray]) -> dict[str, float | None]:
        model = self.model
        policy = model.policy
        kind = action_statistics_kind(model)
        # A policy on a CUDA device samples there: fork that device's generator too.
        devices = [policy.device] if policy.device.type == "cuda" else []
        with torch.no_grad(), torch.random.fork_rng(devices=devices):
            obs_tensor, _ = policy.obs_to_tensor(obs)
            if kind == "deterministic":
                mode = policy.actor(obs_tensor)  # type: ignore[operator]  # SB3 types the policy as nn.Module
                mean, std, own = mode.mean(), mode.std(unbiased=False), None
            else:
                if isinstance(model, OnPolicyAlgorithm):
                    dist = policy.get_distribution(obs_tensor)  # type: ignore[operator]  # policy.actor: a module (nn.Module attribute)
                    log_std = getattr(policy, "log_std", None)
                else:
                    mean_actions, log_std, kwargs = policy.actor.get_action_dist_params(obs_tensor)  # type: ignore[union-attr, operator]  # an off-policy actor (nn.Module attribute)
                    dist = policy.actor.action_dist.proba_distribution(mean_actions, log_std, **kwargs)  # type: ignore[union-attr, operator]  # an off-policy actor (nn.Module attribute)
                mode = dist.mode()
                if kind == "gaussian":
                    mu, sigma = dist.distribution.mean, dist.distribution.stddev
                    mean = mu.mean()
                    std = torch.sqrt((sigma**2).mean() + mu.var(unbiased=False))
                    own = sigma.mean()
                else:
                    samples = _samples(dist, log_std)
                    mean, std = samples.mean(), samples.std(unbiased=False)
                    own = samples.std(dim=0, unbiased=False).mean()
            mode_np = mode.cpu().numpy()
        return {
            "action_mean": float(mean),
            "action_std": float(std),
            "policy_std": None if own is None else float(own),
            "mode_spread": float(np.std(mode_np)),
            "mode_at_bound_share": _at_bound_share(mode_np),
        }
