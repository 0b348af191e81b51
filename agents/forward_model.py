"""The latent forward model phi (Sharma, Zhang, Kroemer 2019, IV.B) and what the planner reads off it.

``phi(z°_t, a_t) -> (ẑ°_{t+1}, ẑˢ_{t+1}, end)``: from the held piece's embedding and a cutting
action it predicts the held piece's next embedding and the new slice's embedding. An action the
set-up cannot execute makes no slice; a learned STOP embedding (``ForwardModel.stop_embedding``)
stands for that outcome. Two probabilities come with every prediction, for the two ways the env
ends an episode: STOP (the command exceeded what is left: no slice, a penalty) and *last* (the
slice was cut, and less than the smallest slice is left: the episode ends without a penalty).

Architecture: the action enters as two features, the normalised command ``a`` in [-1, 1]
(``gymnasium.wrappers.RescaleAction``'s map onto 0.4-8 cm) and ``log`` of the commanded
thickness (the classes are logarithmic); a ReLU MLP on ``[z°, features]`` feeds the linear
outputs: the change of the held piece's embedding (``ẑ° = z° + Δ``: one cut changes the held
piece a little) and the slice embedding. The end logits (``ForwardConfig.end_model``) come by
default from the env's own rules on a reading of the held piece, what it can still give
``ĉ(z°)``: STOP when the command exceeds ``ĉ``, the last slice when it exceeds ``ĉ`` less the
smallest command. The collection's STOP commands exceed what is left by a margin
(by at least 5 mm in ``agents.data``'s collection), so end logits learned by the MLP alone
(``end_model="mlp"``, its own output layer ``end_out``) never see the boundary the planner
works at.

``LatentReward`` turns a prediction into the env's reward: the slice's thickness read off ẑˢ by
the embedding model's thickness estimate (the ordinal head's mean) and the vegetable's nominal
length, scored with ``slice_env.task.slice_reward`` against the requested thickness, and the
env's STOP penalty weighted by the STOP probability.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from agents.embedding import OrdinalSliceHead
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
    end_model: str = "cuttable"
    """How phi predicts the episode's end. ``"mlp"``: both end logits from the trunk.
    ``"cuttable"``: a head reads what the held piece can still give, ``ĉ(z°)`` (fitted to the
    collection's remaining lengths on the observed z°), and the env's own rule makes the logits: a STOP
    when the commanded thickness exceeds ``ĉ``, the last slice when it exceeds ``ĉ`` less the
    smallest command, each logistic in the excess with the width ``end_width_mm`` (+ ``end_width_rel``
    of ``ĉ``, added in quadrature): how precisely ĉ is read."""
    end_width_mm: float = 3.0
    """``end_model="cuttable"``: the end logits' absolute width (mm)."""
    end_width_rel: float = 0.1
    """``end_model="cuttable"``: the end logits' width relative to ``ĉ`` (a long piece's length is
    read less precisely)."""

    END_MODELS: ClassVar[tuple[str, ...]] = ("mlp", "cuttable")

    def __post_init__(self) -> None:
        if min(self.embedding_dim, self.hidden, self.layers) < 1:
            raise ValueError("embedding_dim, hidden and layers must be positive")
        if self.end_model not in self.END_MODELS:
            raise ValueError(f"end_model must be one of {self.END_MODELS}, got {self.end_model!r}")
        if not (self.end_width_mm > 0 and self.end_width_rel >= 0):
            raise ValueError("end_width_mm must be positive and end_width_rel non-negative")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``ForwardConfig(**d)`` inverts it."""
        return asdict(self)


END_EVENTS: tuple[str, ...] = ("stop", "last")
"""The columns of phi's ``end_logits``: STOP (no slice, penalised) and last (the final slice)."""


class ForwardModel(nn.Module):
    """phi: ``(z°_t, a_t) -> (ẑ°_{t+1}, ẑˢ_{t+1}, end logits)``.

    Attributes:
        trunk: the ReLU MLP on ``[z°, action features]``.
        held_out, slice_out: its linear outputs, the held piece's change and the slice embedding.
        end_out: the end logits' linear output with ``end_model="mlp"``, else ``None``.
        cuttable_out: the MLP head of ``log ĉ`` with ``end_model="cuttable"`` (absent otherwise).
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
        self.end_out = nn.Linear(width, len(END_EVENTS)) if config.end_model == "mlp" else None
        self.stop_embedding = nn.Parameter(torch.zeros(d))
        if config.end_model == "cuttable":
            # log ĉ (cm) from z°; the logits' widths are settings (ForwardConfig.end_width_*).
            self.cuttable_out = nn.Sequential(nn.Linear(d, config.hidden), nn.ReLU(), nn.Linear(config.hidden, 1))
            self.register_buffer("end_margin_m", torch.tensor([0.0, ACTION_LOW_M]), persistent=False)

    @staticmethod
    def action_features(action: torch.Tensor) -> torch.Tensor:
        """``[a, log(d / 1 cm)]`` ``[B, 2]`` of normalised actions ``[B, 1]``."""
        thickness = action_to_thickness_m(action)
        return torch.cat([action.clamp(-1.0, 1.0), torch.log(thickness) - _LOG_CM], dim=-1)

    def hidden(self, held: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The trunk's output ``[B, hidden]`` (what the outputs read)."""
        return self.trunk(torch.cat([held, self.action_features(action.to(held.dtype))], dim=-1))

    def forward(self, held: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Predicts one step.

        Args:
            held: ``[B, D]`` the held piece's embedding z°_t.
            action: ``[B, 1]`` the normalised command a_t in [-1, 1].

        Returns:
            ``(next_held [B, D], slice [B, D], end_logits [B, 2])``, the logits of ``END_EVENTS``.
        """
        h = self.hidden(held, action)
        delta = self.held_out(h)
        next_held = held + delta if self.config.residual_held else delta
        if self.end_out is None:  # end_model="cuttable"
            return next_held, self.slice_out(h), self.end_logits_of(self.cuttable_m(held), action)
        return next_held, self.slice_out(h), self.end_out(h)

    def log_cuttable(self, held: torch.Tensor) -> torch.Tensor:
        """``[B, 1]`` ``log(ĉ / 1 cm)``, what the held piece can still give, read off z° (``end_model="cuttable"``)."""
        return self.cuttable_out(held)

    def cuttable_m(self, held: torch.Tensor) -> torch.Tensor:
        """``[B, 1]`` what the held piece can still give (m), ``ĉ``."""
        return self.log_cuttable(held).exp() * 0.01

    def end_logits_of(self, cuttable_m: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[B, 2]`` end logits of ``end_model="cuttable"``: ``(t(a) - ĉ + margin) / width``, with
        margin 0 for STOP and the smallest command for the last slice (the env's rules), and
        ``width = sqrt(end_width_mm^2 + (end_width_rel ĉ)^2)``."""
        excess = action_to_thickness_m(action.to(cuttable_m.dtype)) - cuttable_m + self.end_margin_m
        width = torch.sqrt((self.config.end_width_mm * 1e-3) ** 2 + (self.config.end_width_rel * cuttable_m) ** 2)
        return excess / width


class LatentReward(nn.Module):
    """The env's reward, computed on a predicted step, weighted by the chance the episode still runs.

    One step's expected reward is ``r = (1 - p_stop) * slice_reward(t̂, T) + p_stop * stop_penalty``
    where ``t̂`` is the thickness the embedding model reads off ẑˢ (``exp(mu) * l``, ``mu`` its log
    relative thickness and ``l`` the nominal length of the vegetable) and ``T`` the requested
    thickness. An imagined rollout earns ``sum_t s_t r_t`` with the survival
    ``s_t = prod_{u<t} (1 - p_stop_u)(1 - p_last_u)``: a plan is worth what it earns while the
    episode lasts, and a STOP or the last slice ends it, as in the env. ``done`` is the predicted
    STOP or last slice (probability above 1/2): TorchRL's planners ignore the rewards after it.
    With ``objective="class_logprob"`` the slice term is the probability of the requested class
    under the slice head instead (in [0, 1] like the reward: a log-probability, always negative,
    would make an early STOP the cheapest plan).

    What it reads off ẑˢ goes through one linear layer of the embedding model (``reader``: the
    ordinal head's ``(mu, sigma)`` layer, or the linear model's thickness or class layer) and then
    ``step``; the planner folds that layer into phi's slice output (``FusedWorldModel``).

    Args:
        model: the trained psi and heads (``agents.embedding.EmbeddingModel``).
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

    def step(
        self,
        read: torch.Tensor,
        end_logits: torch.Tensor,
        target_thickness_m: torch.Tensor,
        nominal_length_m: torch.Tensor,
        target_class: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step: expected reward ``[B]``, the chance the episode goes on ``[B]`` and done ``[B]``.

        Args:
            read: ``[B, k]`` the reader's output on ẑˢ.
            end_logits: ``[B, 2]`` phi's STOP and last-slice logits.
            target_thickness_m, nominal_length_m, target_class: ``[B]`` or ``[B, 1]`` the request.
        """
        # A contiguous STOP column and a strided last-slice column take different sigmoid kernels
        # (vectorised, elementwise), which differ in the last bit: keep them so, or every plan's
        # last bits change.
        p_stop, p_last = torch.sigmoid(end_logits[:, 0].contiguous()), torch.sigmoid(end_logits[:, 1])
        if self.objective == "reward":
            log_ratio = read[:, 0] + torch.log(nominal_length_m.reshape(-1) / target_thickness_m.reshape(-1))
            slice_term = torch.exp(log_ratio.clamp(max=0.0)) * torch.exp(
                -(log_ratio**2) / (2.0 * self.closeness_log_std**2)
            )
        else:
            if self.ordinal:
                log_probs = self.slice_head.log_probs(read[:, 0], self.slice_head.scale(read[:, 1]))
            else:
                log_probs = torch.log_softmax(read, dim=-1)
            slice_term = log_probs.gather(-1, target_class.long().reshape(-1, 1)).squeeze(-1).exp()
        reward = (1.0 - p_stop) * slice_term + p_stop * self.stop_penalty
        return reward, (1.0 - p_stop) * (1.0 - p_last), (p_stop > 0.5) | (p_last > 0.5)

    def slice_thickness_m(self, slice_embedding: torch.Tensor, nominal_length_m: torch.Tensor) -> torch.Tensor:
        """The thickness (m) the embedding model reads off slice embeddings ``[B, D]`` (needs a thickness reader)."""
        return torch.exp(self.reader(slice_embedding)[:, 0]) * nominal_length_m

    def forward(
        self,
        slice_embedding: torch.Tensor,
        end_logits: torch.Tensor,
        target_thickness_m: torch.Tensor,
        nominal_length_m: torch.Tensor,
        target_class: torch.Tensor,
        survival: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The env step's ``(reward [B, 1], done [B, 1], next survival [B, 1])`` (unbatched inputs: ``[1]`` each)."""
        if slice_embedding.dim() == 1:
            args = (slice_embedding, end_logits, target_thickness_m, nominal_length_m, target_class, survival)
            reward, done, survival_next = self.forward(*(t.unsqueeze(0) for t in args))
            return reward[0], done[0], survival_next[0]
        r, go_on, done = self.step(
            self.reader(slice_embedding), end_logits, target_thickness_m, nominal_length_m, target_class
        )
        s = survival.reshape(-1)
        return (s * r).unsqueeze(-1), done.unsqueeze(-1), (s * go_on).unsqueeze(-1)


class ForwardModule(TensorDictModule):
    """phi as a ``TensorDictModule``.

    in_keys:
        ``"held_embedding"``: float32 ``[B, D]`` z°_t; ``"action"``: float32 ``[B, 1]`` in [-1, 1].

    out_keys:
        ``"held_embedding"``: ẑ°_{t+1} (it replaces z°_t, so the module can be applied repeatedly);
        ``"slice_embedding"``: ẑˢ_{t+1}; ``"end_logits"``: float32 ``[B, 2]`` (``END_EVENTS``).
    """

    def __init__(self, model: ForwardModel) -> None:
        super().__init__(
            model, in_keys=["held_embedding", "action"], out_keys=["held_embedding", "slice_embedding", "end_logits"]
        )
