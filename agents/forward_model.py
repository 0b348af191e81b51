"""The latent forward model phi (Sharma, Zhang, Kroemer 2019, IV.B) and what the planner reads off it.

``phi(z°_t, a_t) -> (ẑ°_{t+1}, ẑˢ_{t+1}, STOP)``: from the held piece's embedding and a cutting
action it predicts the held piece's next embedding and the new slice's embedding. An action the
set-up cannot execute makes no slice; a learned STOP embedding (``ForwardModel.stop_embedding``)
stands for that outcome, and a STOP probability comes with every prediction: the planner ends an
imagined episode where it exceeds one half, as the env ends one at a STOP.

Architecture: the action enters as two features, the normalised command ``a`` in [-1, 1]
(``gymnasium.wrappers.RescaleAction``'s map onto 0.4-8 cm) and ``log`` of the commanded
thickness (the classes are logarithmic); a ReLU MLP on ``[z°, features]`` feeds three linear
outputs: the change of the held piece's embedding (``ẑ° = z° + Δ``: one cut changes the held
piece a little), the slice embedding and the STOP logit.

``LatentReward`` turns a prediction into the env's reward: the slice's thickness read off ẑˢ by
the embedding model's thickness estimate (the ordinal head's mean) and the vegetable's nominal
length, scored with ``slice_env.task.slice_reward`` against the requested thickness, and the
env's STOP penalty weighted by the STOP probability.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, DEFAULT_CLOSENESS_LOG_STD

_LOG_CM = math.log(0.01)


def action_to_thickness_m(action: torch.Tensor) -> torch.Tensor:
    """Normalised actions in [-1, 1] to commanded thicknesses (m), as ``RescaleAction(env, -1, 1)`` maps them."""
    a = action.clamp(-1.0, 1.0)
    return ACTION_LOW_M + (a + 1.0) * 0.5 * (ACTION_HIGH_M - ACTION_LOW_M)


def thickness_to_action(thickness_m: torch.Tensor | float) -> torch.Tensor:
    """Commanded thicknesses (m) to normalised actions (the inverse of ``action_to_thickness_m``)."""
    t = torch.as_tensor(thickness_m, dtype=torch.float32)
    return (t - ACTION_LOW_M) / (ACTION_HIGH_M - ACTION_LOW_M) * 2.0 - 1.0


@dataclass(frozen=True)
class ForwardConfig:
    """Architecture of phi."""

    embedding_dim: int = 128
    """Size of z (the embedding model's ``embedding_dim``; ``train-forward`` sets it from the checkpoint)."""
    hidden: int = 256
    """Width of the hidden ReLU layers."""
    layers: int = 2
    """Hidden layers of the MLP."""
    residual_held: bool = True
    """Predict the held piece's next embedding as ``z° + Δ`` (a cut changes it a little) rather than afresh."""

    def __post_init__(self) -> None:
        if min(self.embedding_dim, self.hidden, self.layers) < 1:
            raise ValueError("embedding_dim, hidden and layers must be positive")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``ForwardConfig(**d)`` inverts it."""
        return asdict(self)


class ForwardModel(nn.Module):
    """phi: ``(z°_t, a_t) -> (ẑ°_{t+1}, ẑˢ_{t+1}, STOP logit)``.

    Attributes:
        stop_embedding: the learned embedding of "no slice" (the training target of ẑˢ when an
            action made none).
    """

    def __init__(self, config: ForwardConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or ForwardConfig()
        d = config.embedding_dim
        layers: list[nn.Module] = []
        width = d + 2
        for _ in range(config.layers):
            layers += [nn.Linear(width, config.hidden), nn.ReLU(inplace=True)]
            width = config.hidden
        self.trunk = nn.Sequential(*layers)
        self.held_out = nn.Linear(width, d)
        self.slice_out = nn.Linear(width, d)
        self.stop_out = nn.Linear(width, 1)
        self.stop_embedding = nn.Parameter(torch.zeros(d))

    @staticmethod
    def action_features(action: torch.Tensor) -> torch.Tensor:
        """``[a, log(d / 1 cm)]`` ``[B, 2]`` of normalised actions ``[B, 1]``."""
        thickness = action_to_thickness_m(action)
        return torch.cat([action.clamp(-1.0, 1.0), torch.log(thickness) - _LOG_CM], dim=-1)

    def hidden(self, held: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The trunk's output ``[B, hidden]`` (what the three outputs read)."""
        return self.trunk(torch.cat([held, self.action_features(action.to(held.dtype))], dim=-1))

    def forward(self, held: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Predicts one step.

        Args:
            held: ``[B, D]`` the held piece's embedding z°_t.
            action: ``[B, 1]`` the normalised command a_t in [-1, 1].

        Returns:
            ``(next_held [B, D], slice [B, D], stop_logit [B])``.
        """
        h = self.hidden(held, action)
        delta = self.held_out(h)
        next_held = held + delta if self.config.residual_held else delta
        return next_held, self.slice_out(h), self.stop_out(h).squeeze(-1)


class LatentReward(nn.Module):
    """The env's reward, computed on a predicted step.

    ``reward = (1 - p_stop) * slice_reward(t̂, T) + p_stop * stop_penalty`` where ``t̂`` is the
    thickness the embedding model reads off ẑˢ (``exp(mu) * l`` with ``mu`` its log relative
    thickness and ``l`` the nominal length of the vegetable) and ``T`` the requested thickness;
    ``done = p_stop > 0.5``. With ``objective="class_logprob"`` the slice term is instead the
    log-probability of the requested class under the slice head.

    What it reads off ẑˢ goes through one linear layer of the embedding model (``reader``: the
    ordinal head's ``(mu, sigma)`` layer, or the linear model's thickness or class layer) and then
    ``score``; the planner folds that layer into phi's slice output (``FusedWorldModel``).

    Args:
        model: the trained psi and heads (``agents.embedding.ThicknessModel``).
        objective: ``"reward"`` or ``"class_logprob"``.
        stop_penalty: the env's STOP reward.
        closeness_log_std: the env's reward width.
    """

    OBJECTIVES: tuple[str, ...] = ("reward", "class_logprob")

    def __init__(
        self,
        model: Any,
        objective: str = "reward",
        stop_penalty: float = -1.0,
        closeness_log_std: float = DEFAULT_CLOSENESS_LOG_STD,
    ) -> None:
        super().__init__()
        from agents.embedding import OrdinalSliceHead

        if objective not in self.OBJECTIVES:
            raise ValueError(f"objective must be one of {self.OBJECTIVES}, got {objective!r}")
        self.ordinal = isinstance(model.slice_head, OrdinalSliceHead)
        if self.ordinal:
            reader = model.slice_head.linear
        elif objective == "reward":
            if model.thickness_head is None:
                raise ValueError(
                    "objective 'reward' needs a thickness estimate: a model with the ordinal slice head or a thickness head"
                )
            reader = model.thickness_head
        else:
            reader = model.slice_head
        self.reader: nn.Linear = reader
        self.slice_head = model.slice_head
        self.objective = objective
        self.stop_penalty = stop_penalty
        self.closeness_log_std = closeness_log_std

    def score(
        self,
        read: torch.Tensor,
        stop_logit: torch.Tensor,
        target_thickness_m: torch.Tensor,
        nominal_length_m: torch.Tensor,
        target_class: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reward ``[B, 1]`` and done ``[B, 1]`` from the reader's output ``[B, k]`` on ẑˢ and the STOP logit ``[B]``.

        Unbatched inputs (``[k]``, ``[]``, ``[1]``...) give unbatched outputs ``[1]``.
        """
        if read.dim() == 1:
            batched = [t.unsqueeze(0) for t in (read, stop_logit, target_thickness_m, nominal_length_m, target_class)]
            reward, done = self.score(*batched)
            return reward[0], done[0]
        p_stop = torch.sigmoid(stop_logit)
        if self.objective == "reward":
            log_ratio = read[:, 0] + torch.log(nominal_length_m.squeeze(-1) / target_thickness_m.squeeze(-1))
            slice_term = torch.exp(log_ratio.clamp(max=0.0)) * torch.exp(
                -(log_ratio**2) / (2.0 * self.closeness_log_std**2)
            )
        else:
            if self.ordinal:
                log_probs = self.slice_head.log_probs(read[:, 0], self.slice_head.scale(read[:, 1]))
            else:
                log_probs = torch.log_softmax(read, dim=-1)
            slice_term = log_probs.gather(-1, target_class.long().view(-1, 1)).squeeze(-1)
        reward = (1.0 - p_stop) * slice_term + p_stop * self.stop_penalty
        return reward.unsqueeze(-1), (p_stop > 0.5).unsqueeze(-1)

    def slice_thickness_m(self, slice_embedding: torch.Tensor, nominal_length_m: torch.Tensor) -> torch.Tensor:
        """The thickness (m) the embedding model reads off slice embeddings ``[B, D]`` (needs a thickness reader)."""
        return torch.exp(self.reader(slice_embedding)[:, 0]) * nominal_length_m

    def forward(
        self,
        slice_embedding: torch.Tensor,
        stop_logit: torch.Tensor,
        target_thickness_m: torch.Tensor,
        nominal_length_m: torch.Tensor,
        target_class: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.score(self.reader(slice_embedding), stop_logit, target_thickness_m, nominal_length_m, target_class)


class ForwardModule(TensorDictModule):
    """phi as a ``TensorDictModule``.

    in_keys:
        ``"held_embedding"``: float32 ``[B, D]`` z°_t; ``"action"``: float32 ``[B, 1]`` in [-1, 1].

    out_keys:
        ``"held_embedding"``: ẑ°_{t+1} (it replaces z°_t, so the module can be applied repeatedly);
        ``"slice_embedding"``: ẑˢ_{t+1}; ``"stop_logit"``: float32 ``[B]``.
    """

    def __init__(self, model: ForwardModel) -> None:
        super().__init__(
            model, in_keys=["held_embedding", "action"], out_keys=["held_embedding", "slice_embedding", "stop_logit"]
        )
