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
piece a little) and the slice embedding.

The end probabilities (``ForwardConfig.end_model``) come by default from the env's own rules
on an estimate of what the held piece can still give, ``ĉ`` with its standard deviation (the
perception's ``agents.length`` reading of the image, ``end_model="estimate"``): a cut comes out
as the command plus the execution error (its mean ``cut_offset_m`` and spread ``cut_std_m`` per
vegetable, measured on the training collection's slices); it is a STOP when it exceeds ``ĉ``,
and the last slice when it leaves less than the smallest command. With ``ĉ`` and the cut both
Gaussian, ``P(STOP) = Φ((a + offset - ĉ) / s)`` and ``P(last | no STOP)`` follow in closed form
(``end_logits_of``), ``s² = σ_ĉ² + cut_std²``; each imagined cut takes its expected thickness off
``ĉ`` and adds its variance. ``end_model="mlp"`` instead learns both end logits from the trunk
(its own output layer ``end_out``); the collection's STOP commands never show it the boundary
the planner works at as sharply.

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
from torch import nn, special

from agents.configs import FromDict
from agents.embedding import OrdinalSliceHead
from slice_env.labels import VegetableType
from slice_env.scene import NUM_SLICE_POOL
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, DEFAULT_CLOSENESS_LOG_STD

_LOG_CM = math.log(0.01)
DEFAULT_CUT_STD_M = 0.0007
"""The spread of a cut's error (m) before ``ForwardModel.set_cut_error`` has seen cuts (the env's
measured spread, tracking noise and mount bias together, is 0.6-0.75 mm)."""


def action_to_thickness_m(action: torch.Tensor) -> torch.Tensor:
    """Normalised actions in [-1, 1] to commanded thicknesses (m), as ``RescaleAction(env, -1, 1)`` maps them."""
    a = action.clamp(-1.0, 1.0)
    return ACTION_LOW_M + (a + 1.0) * 0.5 * (ACTION_HIGH_M - ACTION_LOW_M)


def thickness_to_action(thickness_m: torch.Tensor | float) -> torch.Tensor:
    """Commanded thicknesses (m) to normalised actions (the inverse of ``action_to_thickness_m``)."""
    t = torch.as_tensor(thickness_m, dtype=torch.float32)
    return (t - ACTION_LOW_M) / (ACTION_HIGH_M - ACTION_LOW_M) * 2.0 - 1.0


@dataclass(frozen=True)
class ForwardConfig(FromDict):
    """Architecture of phi."""

    embedding_dim: int = 128
    """Size of z (the embedding model's ``embedding_dim``; ``train-forward`` sets it from the checkpoint)."""
    hidden: int = 256
    """Width of the hidden ReLU layers."""
    layers: int = 2
    """Hidden layers of the MLP."""
    residual_held: bool = True
    """Predict the held piece's next embedding as ``z° + Δ`` (a cut changes it a little) rather than afresh."""
    end_model: str = "estimate"
    """How phi predicts the episode's end. ``"estimate"``: from the env's own rules on the
    perception's estimate of the cuttable length and its std (``end_logits_of``; nothing learned but
    the execution error's mean and spread, ``cut_offset_m`` / ``cut_std_m``). ``"mlp"``: both end
    logits from the trunk (an ablation)."""

    END_MODELS: ClassVar[tuple[str, ...]] = ("mlp", "estimate")

    def __post_init__(self) -> None:
        if min(self.embedding_dim, self.hidden, self.layers) < 1:
            raise ValueError("embedding_dim, hidden and layers must be positive")
        if self.end_model not in self.END_MODELS:
            raise ValueError(f"end_model must be one of {self.END_MODELS}, got {self.end_model!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        return asdict(self)


END_EVENTS: tuple[str, ...] = ("stop", "last")
"""The columns of phi's ``end_logits``: STOP (no slice, penalised) and last (the final slice)."""


class ForwardModel(nn.Module):
    """phi: ``(z°_t, a_t) -> (ẑ°_{t+1}, ẑˢ_{t+1}, end logits)``.

    Attributes:
        trunk: the ReLU MLP on ``[z°, action features]``.
        held_out, slice_out: its linear outputs, the held piece's change and the slice embedding.
        end_out: the end logits' linear output with ``end_model="mlp"``, else ``None``.
        stop_embedding: the learned embedding of "no slice" (the training target of ẑˢ when an
            action made none).
        cut_offset_m, cut_std_m: ``[2]`` per ``VegetableType``, the mean and the spread of a cut's
            actual thickness less its command (buffers, saved; ``set_cut_error`` fits them).
    """

    cut_offset_m: torch.Tensor  # buffers
    cut_std_m: torch.Tensor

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
        n = len(VegetableType)
        self.register_buffer("cut_offset_m", torch.zeros(n))
        self.register_buffer("cut_std_m", torch.full((n,), DEFAULT_CUT_STD_M))

    @staticmethod
    def action_features(action: torch.Tensor) -> torch.Tensor:
        """``[a, log(d / 1 cm)]`` ``[B, 2]`` of normalised actions ``[B, 1]``."""
        thickness = action_to_thickness_m(action)
        return torch.cat([action.clamp(-1.0, 1.0), torch.log(thickness) - _LOG_CM], dim=-1)

    def hidden(self, held: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The trunk's output ``[B, hidden]`` (what the outputs read)."""
        return self.trunk(torch.cat([held, self.action_features(action.to(held.dtype))], dim=-1))

    def forward(
        self, held: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Predicts one step.

        Args:
            held: ``[B, D]`` the held piece's embedding z°_t.
            action: ``[B, 1]`` the normalised command a_t in [-1, 1].

        Returns:
            ``(next_held [B, D], slice [B, D], end_logits)``: the logits ``[B, 2]`` of ``END_EVENTS``
            with ``end_model="mlp"``; ``None`` with ``"estimate"``, whose logits need the estimate
            of what is left (``end_logits_of``).
        """
        h = self.hidden(held, action)
        delta = self.held_out(h)
        next_held = held + delta if self.config.residual_held else delta
        return next_held, self.slice_out(h), None if self.end_out is None else self.end_out(h)

    # -------------------------------------------------------------- the end of the piece
    @torch.no_grad()
    def set_cut_error(self, commanded_m: torch.Tensor, actual_m: torch.Tensor, vegetable: torch.Tensor) -> None:
        """Fits ``cut_offset_m`` and ``cut_std_m`` to cuts that made a slice (commanded and actual
        thickness, vegetable kind); a kind without cuts keeps offset 0 and ``DEFAULT_CUT_STD_M``."""
        error = (actual_m - commanded_m).double()
        for kind in range(len(VegetableType)):
            e = error[vegetable.long() == kind]
            e = e[torch.isfinite(e)]
            self.cut_offset_m[kind] = float(e.mean()) if e.numel() else 0.0
            self.cut_std_m[kind] = float(e.std()) if e.numel() > 1 else DEFAULT_CUT_STD_M

    def expected_cut_m(self, action: torch.Tensor, vegetable: torch.Tensor) -> torch.Tensor:
        """``[B, 1]`` the thickness a cut of normalised command ``action`` ``[B, 1]`` is expected to take off."""
        offset = self.cut_offset_m.to(action.dtype)[vegetable.long().reshape(-1)].view(-1, 1)
        return action_to_thickness_m(action) + offset

    def cut_variance_m2(self, vegetable: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``[B, 1]`` the variance a cut adds to what is known of the rest."""
        return (self.cut_std_m.to(dtype)[vegetable.long().reshape(-1)] ** 2).view(-1, 1)

    def end_logits_of(
        self, cuttable_m: torch.Tensor, cuttable_var_m2: torch.Tensor, action: torch.Tensor, vegetable: torch.Tensor
    ) -> torch.Tensor:
        """``[B, 2]`` the logits of STOP and of the last slice given no STOP (``end_model="estimate"``).

        With the cuttable length ``c ~ N(ĉ, var)`` and the cut ``t = a + offset + e``, ``e ~ N(0,
        cut_std²)``: ``P(STOP) = P(t > c) = Φ(z0)`` and the last slice ``P(c - t < L) = Φ(zL)``
        (``L`` the smallest command), with ``z = (a + offset + margin - ĉ) / s`` and ``s² = var +
        cut_std²``; ``P(last | no STOP) = (Φ(zL) - Φ(z0)) / (1 - Φ(z0))``, so that the chance the
        episode goes on, ``(1 - P(STOP)) (1 - P(last | no STOP))``, is ``1 - Φ(zL)``.

        Args:
            cuttable_m, cuttable_var_m2: ``[B, 1]`` the estimate and its variance before the cut.
            action: ``[B, 1]`` normalised commands.
            vegetable: ``[B]`` or ``[B, 1]`` ``VegetableType`` indices.
        """
        dtype = cuttable_m.dtype
        cut = self.expected_cut_m(action.to(dtype), vegetable)
        scale = torch.sqrt(cuttable_var_m2 + self.cut_variance_m2(vegetable, dtype)).clamp_min(1e-6)
        z0 = (cut - cuttable_m) / scale
        z_last = z0 + ACTION_LOW_M / scale
        log_go0, log_go = special.log_ndtr(-z0), special.log_ndtr(-z_last)
        stop_logit = special.log_ndtr(z0) - log_go0
        # log(Φ(zL) - Φ(z0)) = log(Φ(-z0) - Φ(-zL)): in the far tail both are tiny, not both near 1.
        gap = torch.clamp(log_go - log_go0, max=-1e-7)
        last_logit = log_go0 + torch.log1p(-torch.exp(gap)) - log_go
        return torch.cat([stop_logit, last_logit], dim=-1)


def best_split_value(
    cuttable_m: torch.Tensor,
    steps_left: torch.Tensor,
    target_thickness_m: torch.Tensor,
    closeness_log_std: float = DEFAULT_CLOSENESS_LOG_STD,
    max_slices: int = NUM_SLICE_POOL,
) -> torch.Tensor:
    """The most reward a length can still give in equal slices, elementwise (``[B]``).

    ``n`` slices (at most ``steps_left``, each at least the smallest command) of ``c / n``, or of
    the target ``T`` where ``c / n`` is more (the rest is left: the time limit ends the episode
    first, or cut off as slivers worth about nothing), earn ``n * slice_reward(min(c / n, T), T)``;
    the best ``n``, 0 where none fits. Where the best equal split's slices are no thicker than the
    target this is ``agents.references.best_split``, the oracle's value-to-go (tested equal);
    where they would be (31 mm for a 25 mm target and a few cuts), a target slice and a rest is
    worth more than the one thick slice that function scores.
    """
    c = cuttable_m.reshape(-1, 1)
    n = torch.arange(1, max_slices + 1, dtype=c.dtype, device=c.device).view(1, -1)
    target = target_thickness_m.reshape(-1, 1).to(c.dtype)
    thickness = c / n
    usable = (n <= steps_left.reshape(-1, 1).to(c.dtype)) & (thickness >= ACTION_LOW_M)
    log_ratio = torch.log(torch.minimum(thickness, target).clamp_min(ACTION_LOW_M) / target)
    value = n * torch.exp(log_ratio) * torch.exp(-(log_ratio**2) / (2.0 * closeness_log_std**2))
    return torch.where(usable, value, torch.zeros_like(value)).amax(dim=1)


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
        objective: ``"reward"``, ``"class_logprob"`` or ``"cut_reward"`` (the reward formula on the
            thickness phi's cut model expects from the command, ``ForwardModel.expected_cut_m``,
            instead of the one read off ẑˢ: the caller passes it as the read, ``log(cut / l)``).
        stop_penalty: the env's STOP reward.
        closeness_log_std: the env's reward width.
    """

    OBJECTIVES: tuple[str, ...] = ("reward", "class_logprob", "cut_reward")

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
        elif objective in ("reward", "cut_reward"):
            if model.thickness_head is None:
                raise ValueError(
                    f"objective {objective!r} needs a thickness estimate: a model with the ordinal slice head or a thickness head"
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
        if self.objective in ("reward", "cut_reward"):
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

    def terminal_value(
        self, cuttable_m: torch.Tensor, steps_left: torch.Tensor, target_thickness_m: torch.Tensor
    ) -> torch.Tensor:
        """``[B]`` what the rest of the piece is still worth beyond a plan's horizon: ``best_split_value``
        of the cuttable length ``[B]`` over ``steps_left`` ``[B]`` cuts for the target ``[B]`` (the
        env's reward; ``objective="class_logprob"`` scores it the same way, in slices)."""
        return best_split_value(cuttable_m, steps_left, target_thickness_m, self.closeness_log_std)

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


class _Embeddings(nn.Module):
    """phi's two embeddings alone (``end_model="estimate"``: its end logits need the estimate of what is left)."""

    def __init__(self, phi: ForwardModel) -> None:
        super().__init__()
        self.phi = phi

    def forward(self, held: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        next_held, slice_embedding, _ = self.phi(held, action)
        return next_held, slice_embedding


class ForwardModule(TensorDictModule):
    """phi as a ``TensorDictModule``.

    in_keys:
        ``"held_embedding"``: float32 ``[B, D]`` z°_t; ``"action"``: float32 ``[B, 1]`` in [-1, 1].

    out_keys:
        ``"held_embedding"``: ẑ°_{t+1} (it replaces z°_t, so the module can be applied repeatedly);
        ``"slice_embedding"``: ẑˢ_{t+1}; with ``end_model="mlp"`` also ``"end_logits"``: float32
        ``[B, 2]`` (``END_EVENTS``; the estimate's end logits come from ``ForwardModel.end_logits_of``).
    """

    def __init__(self, model: ForwardModel) -> None:
        out_keys = ["held_embedding", "slice_embedding"]
        if model.end_out is not None:
            super().__init__(model, in_keys=["held_embedding", "action"], out_keys=[*out_keys, "end_logits"])
        else:
            super().__init__(_Embeddings(model), in_keys=["held_embedding", "action"], out_keys=out_keys)
