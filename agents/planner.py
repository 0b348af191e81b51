"""The latent CEM planner agent (paper V): plan the next cut in the embedding space, every step.

Every env step (model-predictive control)::

    observation --Perception--> z° (held piece), vegetable --> plan with CEM over phi --> first action

* ``LatentSlicingEnv`` is a TorchRL ``ModelBasedEnvBase`` whose state is the held piece's
  embedding (plus the request: target thickness, class and the vegetable's nominal length); one
  step applies phi (``ForwardModule``) and ``LatentReward`` (the env's own reward formula on the
  thickness the heads read off the predicted slice, the STOP penalty weighted by the predicted
  STOP probability); ``done`` is the predicted STOP. Actions are normalised to [-1, 1].
* ``LatentCEMPlanner`` is TorchRL's ``CEMPlanner`` with what this task needs and it lacks: a warm
  start from the previous plan shifted by one step, a minimum standard deviation, a first
  iteration centred on the warm start with ``init_std``, and draws from its own seeded generator
  (so a seed fixes the plan).
* Online adaptation (paper IV.B, ``PlannerConfig.adaptation``): after each real step the observed
  embeddings of the held piece and the new slice are compared with phi's prediction for the
  action taken; a per-episode offset of phi's action input (``CorrectedForward.action_offset``,
  reset at every episode start) takes a few gradient steps on that error over the episode's steps
  so far. The knife's hidden mount error makes every slice thinner or thicker than commanded by
  about the same amount: that offset is what it learns.

``LatentCEMAgent`` exposes all of it as a plain ``act(obs) -> action`` object (``reset``,
``save``/``load``), and ``policy_module()`` as a TorchRL policy for ``GymEnv.rollout``.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.modules import CEMPlanner
from torchrl.modules.planners.cem import _PrecomputedActionsSequentialSetter
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

from agents.forward_model import ForwardModel, LatentReward, action_to_thickness_m, thickness_to_action
from agents.perception import Perception
from slice_env.labels import NOMINAL_LENGTH_M, VegetableType
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD, nominal_thickness_m

AGENT_FILE = "latent_cem_agent.json"
ADAPTATION_PRIOR_STD = 0.05
"""Standard deviation of the adaptation's prior on the action offset (normalised units; 1.9 mm)."""
ADAPTATION_THICKNESS_STD = 0.06
"""Noise of a thickness read off a slice embedding (natural-log units): psi's median relative
thickness error on the independent collection is 0.04-0.05 (README)."""


@dataclass(frozen=True)
class PlannerConfig:
    """The latent CEM planner's and the adaptation's settings."""

    horizon: int = 5
    """Steps of each imagined rollout (paper: multi-step predictions up to 5)."""
    candidates: int = 256
    """Action sequences sampled per CEM iteration."""
    elites: int = 32
    """Best sequences the Gaussian is refitted to each iteration."""
    iterations: int = 10
    """CEM iterations per decision."""
    init_std: float = 0.5
    """Standard deviation (normalised action units) of the first iteration's Gaussian."""
    min_std: float = 0.02
    """Floor of the refitted standard deviation, so a collapsed Gaussian still explores (~0.8 mm)."""
    warm_start: bool = True
    """Start each decision from the previous plan shifted by one step (its last step repeated)."""
    rollout: str = "fused"
    """How imagined rollouts run: ``"fused"`` (the world model's modules on plain tensors) or
    ``"torchrl"`` (``LatentSlicingEnv.rollout``, 25x slower here); both give the same returns."""
    objective: str = "reward"
    """``"reward"``: the env's reward formula on the thickness read off each predicted slice;
    ``"class_logprob"``: the target class's log-probability under the slice head."""
    stop_penalty: float = -1.0
    """Reward of a predicted STOP (the env's ``RewardConfig.stop_penalty``)."""
    cuttable_rollout: str = "additive"
    """How an imagined rollout of phi with ``end_model="cuttable"`` knows what is left:
    ``"additive"``: ĉ is read once, off the observed z°, and each imagined cut takes its
    thickness off it (the env's own bookkeeping: a slice leaves the piece shorter by itself);
    ``"read"``: ĉ is read again off every predicted ẑ° (the first planner's way). Reading it
    again lets CEM find plans whose imagined piece shrinks less than they cut (a 4 mm cut first
    pushed the end of a thick-slice plan out of the horizon), and costs the head on every step."""
    discount: float = 1.0
    """Weight ``discount ** t`` of an imagined step's reward (1: every step of the horizon counts
    the same). Below 1 a plan takes its sure slices first and leaves what it cannot place to the
    end of the horizon, which the next decision plans again."""
    stop_logit_bias: float = 0.0
    """Added to phi's STOP logit (``LatentReward``): above 0 the planner keeps further from the
    end of the piece than phi alone would."""
    adaptation: bool = False
    """Correct phi online from the observed embeddings (a per-episode action offset)."""
    adaptation_steps: int = 25
    """Gradient steps on the offset after each real step."""
    adaptation_after: int = 1
    """Observed steps before the first fit (1: from the first cut on, where a fit to the one cut
    overshot in the measurements of docs/experiments.md)."""
    adaptation_window: int = 0
    """Observed steps the fit looks at: the last ``adaptation_window`` (0: all of the episode's).
    A window lets the offset follow an error that changes over the episode instead of averaging
    the early cuts into the late ones (measured with windows of 1 and 2: no gain,
    docs/experiments.md)."""
    adaptation_lr: float = 0.02
    """Adam's learning rate for the offset (normalised action units)."""
    adaptation_signal: str = "embedding"
    """What the fit matches: ``"embedding"`` (every entry of the predicted held and slice
    embeddings against the observed ones) or ``"thickness"`` (only the log thickness that the
    slice head reads off the predicted and the observed slice: the one number the knife's bias
    moves, with a noise of ``ADAPTATION_THICKNESS_STD``)."""
    adaptation_prior: float = 1.0
    """Weight of the offset's Gaussian prior (standard deviation ``ADAPTATION_PRIOR_STD`` = 0.05 in
    normalised units, 1.9 mm). The adaptation minimises ``sum sq / (2 error_scale) + prior * 0.5 *
    (offset / 0.05)^2`` over the episode's observed steps (``sq`` the squared errors of phi's
    predictions, every embedding entry, ``error_scale`` phi's one-step validation error per entry,
    from its checkpoint): 1 is the MAP estimate if the entries' errors were independent. They
    are correlated, so the data count for less than that; raise the prior to trust them less."""
    seed: int = 0
    """Seeds the planner's draws (each episode reseeds from its env seed when the agent is reset with one)."""

    def __post_init__(self) -> None:
        for name in (
            "horizon",
            "candidates",
            "elites",
            "iterations",
            "adaptation_steps",
            "adaptation_after",
            "adaptation_window",
        ):
            minimum = 0 if name in ("adaptation_steps", "adaptation_window") else 1
            if not isinstance(getattr(self, name), int) or getattr(self, name) < minimum:
                kind = "a non-negative" if minimum == 0 else "a positive"
                raise ValueError(f"{name} must be {kind} int, got {getattr(self, name)!r}")
        if self.elites > self.candidates or self.elites < 2:
            raise ValueError(f"elites must be in [2, candidates], got {self.elites} of {self.candidates}")
        if not (self.init_std > 0 and self.min_std >= 0):
            raise ValueError("init_std must be positive and min_std non-negative")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount!r}")
        if self.cuttable_rollout not in ("additive", "read"):
            raise ValueError(f"cuttable_rollout must be 'additive' or 'read', got {self.cuttable_rollout!r}")
        if self.rollout not in ("fused", "torchrl"):
            raise ValueError(f"rollout must be 'fused' or 'torchrl', got {self.rollout!r}")
        if self.objective not in LatentReward.OBJECTIVES:
            raise ValueError(f"objective must be one of {LatentReward.OBJECTIVES}, got {self.objective!r}")
        if self.adaptation_signal not in ("embedding", "thickness"):
            raise ValueError(f"adaptation_signal must be 'embedding' or 'thickness', got {self.adaptation_signal!r}")
        if not (self.adaptation_lr > 0 and self.adaptation_prior >= 0):
            raise ValueError("adaptation_lr must be positive and adaptation_prior non-negative")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------------------------- the latent env
class CorrectedForward(nn.Module):
    """phi with a per-episode offset of its action input (the online adaptation's correction)."""

    def __init__(self, phi: ForwardModel) -> None:
        super().__init__()
        self.phi = phi.requires_grad_(False)  # only the offset ever learns here
        self.action_offset = nn.Parameter(torch.zeros(1), requires_grad=False)

    def forward(self, held: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.phi(held, action + self.action_offset)


class _ImaginedStep(nn.Module):
    """One imagined step of phi: ``(z°, a, ĉ) -> (ẑ°, ẑˢ, end logits, ĉ')``.

    With ``additive`` (and phi's ``end_model="cuttable"``) the end logits come from the carried
    ``ĉ`` (+inf: not read yet, so it is read off this step's z°) and the cut's thickness is taken
    off it; otherwise phi's own logits, and ``ĉ`` passes through.
    """

    def __init__(self, forward: CorrectedForward, additive: bool) -> None:
        super().__init__()
        self.forward_model = forward
        self.additive = additive and forward.phi.config.end_model == "cuttable"

    def forward(self, held, action, cuttable):
        phi = self.forward_model.phi
        if not self.additive:
            return (*self.forward_model(held, action), cuttable)
        corrected = action + self.forward_model.action_offset
        next_held, slice_embedding, _ = phi(held, corrected)
        cuttable = torch.where(torch.isinf(cuttable), phi.cuttable_m(held), cuttable)
        end_logits = phi.end_logits_of(cuttable, corrected)
        return next_held, slice_embedding, end_logits, cuttable - action_to_thickness_m(corrected.to(cuttable.dtype))


class _Reward(nn.Module):
    def __init__(self, reward: LatentReward) -> None:
        super().__init__()
        self.reward = reward

    def forward(self, slice_embedding, end_logits, target_thickness_m, nominal_length_m, target_class, survival):
        reward, done, survival = self.reward(
            slice_embedding, end_logits, target_thickness_m, nominal_length_m, target_class, survival
        )
        return reward, done, done.clone(), survival


class LatentSlicingEnv(ModelBasedEnvBase):
    """The slicing task imagined in the embedding space (a TorchRL model-based env, empty batch size).

    Observation (= state) keys: ``"held_embedding"`` ``[D]``, ``"target_thickness_m"`` ``[1]``,
    ``"nominal_length_m"`` ``[1]``, ``"target_class"`` ``[1]`` (float), ``"survival"`` ``[1]`` (the
    chance the imagined episode still runs, 1 at the start). Action: ``Bounded(-1, 1, (1,))``. A
    step writes the next ``"held_embedding"``, ``"slice_embedding"``, ``"end_logits"`` ``[2]``,
    ``"survival"``, ``"reward"`` ``[1]`` (survival times the step's expected reward) and
    ``"done"``/``"terminated"`` ``[1]`` (a predicted STOP or last slice). ``"cuttable_m"`` ``[1]``
    is what the imagined piece can still give (+inf until read; ``additive_cuttable``).

    Args:
        forward: phi with its correction.
        reward: the latent reward.
        additive_cuttable: ``PlannerConfig.cuttable_rollout == "additive"``.
    """

    STATE_KEYS = ("held_embedding", "target_thickness_m", "nominal_length_m", "target_class")

    def __init__(self, forward: CorrectedForward, reward: LatentReward, additive_cuttable: bool = True) -> None:
        world_model = TensorDictSequential(
            TensorDictModule(
                _ImaginedStep(forward, additive_cuttable),
                in_keys=["held_embedding", "action", "cuttable_m"],
                out_keys=["held_embedding", "slice_embedding", "end_logits", "cuttable_m"],
            ),
            TensorDictModule(
                _Reward(reward),
                in_keys=[
                    "slice_embedding",
                    "end_logits",
                    "target_thickness_m",
                    "nominal_length_m",
                    "target_class",
                    "survival",
                ],
                out_keys=["reward", "done", "terminated", "survival"],
            ),
        )
        super().__init__(world_model, batch_size=torch.Size([]))
        self.forward_model, self.reward_model = forward, reward
        self.additive_cuttable = additive_cuttable
        d = forward.phi.config.embedding_dim
        self.observation_spec = Composite(
            held_embedding=Unbounded((d,)),
            target_thickness_m=Unbounded((1,)),
            nominal_length_m=Unbounded((1,)),
            target_class=Unbounded((1,)),
            survival=Unbounded((1,)),
            cuttable_m=Unbounded((1,)),
            slice_embedding=Unbounded((d,)),
            end_logits=Unbounded((2,)),
        )
        self.state_spec = self.observation_spec.clone()
        self.action_spec = Bounded(-1.0, 1.0, (1,))
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        # Planning starts from the observed state (rollout with auto_reset=False). A reset -- TorchRL
        # resets the candidates an imagined STOP ended, whose later rewards are masked anyway --
        # gives zeros of the input's batch shape.
        shape = tensordict.batch_size if tensordict is not None else torch.Size([])
        return self.observation_spec.zero(shape).update(self.full_done_spec.zero(shape))


def latent_state(held_embedding: torch.Tensor, vegetable: int, target_class: int, dim: int | None = None) -> TensorDict:
    """The ``LatentSlicingEnv`` state of an observation: z°, the requested thickness and class, ``l``."""
    kind = VegetableType(int(vegetable))
    d = held_embedding.shape[-1] if dim is None else dim
    return TensorDict(
        {
            "held_embedding": held_embedding.reshape(d).float(),
            "target_thickness_m": torch.tensor([nominal_thickness_m(kind, int(target_class))]),
            "nominal_length_m": torch.tensor([NOMINAL_LENGTH_M[kind]]),
            "target_class": torch.tensor([float(target_class)]),
            "survival": torch.ones(1),
            "cuttable_m": torch.full((1,), float("inf")),  # not read yet: read off z° at the first imagined step
            "slice_embedding": torch.zeros(d),
            "end_logits": torch.zeros(2),
            "done": torch.zeros(1, dtype=torch.bool),
            "terminated": torch.zeros(1, dtype=torch.bool),
        },
        batch_size=[],
    )


class FusedWorldModel(nn.Module):
    """``LatentSlicingEnv``'s step on plain tensors, for the planner's inner loop.

    The same computation as ``CorrectedForward`` followed by ``LatentReward``, with two changes
    that only reorder float operations: the reward's linear reader of ẑˢ is folded into phi's
    slice output (``reader(W h + b) = (R W) h + (R b + c)``), so the 128-wide slice embedding is
    never formed, and the held and folded outputs share one matrix product. The weights are read
    at construction: build a new one after changing phi (the adaptation's offset is read live).
    """

    def __init__(
        self, forward: CorrectedForward, reward: LatentReward, additive_cuttable: bool = True, discount: float = 1.0
    ) -> None:
        super().__init__()
        phi, reader = forward.phi, reward.reader
        self.additive_cuttable, self.discount = additive_cuttable, discount
        self.forward_model, self.reward = forward, reward
        d = phi.config.embedding_dim
        linears = [m for m in phi.trunk if isinstance(m, nn.Linear)]
        with torch.no_grad():
            folded_w = reader.weight @ phi.slice_out.weight
            folded_b = reader.weight @ phi.slice_out.bias + reader.bias
            out_w = torch.cat([phi.held_out.weight, folded_w, phi.end_out.weight])
            out_b = torch.cat([phi.held_out.bias, folded_b, phi.end_out.bias])
            # The first layer reads [z, action features]: its action part is computed for every
            # step at once, before the loop.
            first = linears[0]
            self.first_held_t = first.weight[:, :d].T.contiguous()
            self.first_action_t = first.weight[:, d:].T.contiguous()
            self.first_b = first.bias.clone()
            self.layers_t = [(m.weight.T.contiguous(), m.bias.clone()) for m in linears[1:]]
            self.out_t, self.out_b = out_w.T.contiguous(), out_b.clone()
        self.dim, self.read_dim = d, reader.out_features

    @torch.no_grad()
    def forward(self, state: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
        """Returns ``[N]`` of action sequences ``[N, H, 1]`` from one state (rewards after a predicted STOP ignored)."""
        phi = self.forward_model.phi
        residual = phi.config.residual_held
        n, h = actions.shape[:2]
        held = state["held_embedding"].expand(n, -1)
        corrected = (actions + self.forward_model.action_offset).reshape(n * h, 1)
        features = phi.action_features(corrected)
        pre = torch.addmm(self.first_b, features, self.first_action_t).view(n, h, -1)
        d, k = self.dim, self.read_dim
        reads, ends = [], []
        reads_cuttable = phi.config.end_model == "cuttable"
        additive = reads_cuttable and self.additive_cuttable
        if additive:  # read once off the observed z°, then each imagined cut takes its thickness off
            cuttable = state["cuttable_m"].reshape(1, 1)
            if torch.isinf(cuttable).any():
                cuttable = phi.cuttable_m(state["held_embedding"].reshape(1, -1))
            cuttable = cuttable.expand(n, 1)
            cut = action_to_thickness_m(corrected.to(cuttable.dtype)).view(n, h)
        for t in range(h):
            if additive:
                ends.append(cuttable)
                cuttable = cuttable - cut[:, t : t + 1]
            elif reads_cuttable:
                ends.append(phi.cuttable_m(held))  # of the step's input z°; the logits below
            x = torch.addmm(pre[:, t], held, self.first_held_t).relu_()
            for w_t, b in self.layers_t:
                x = torch.addmm(b, x, w_t).relu_()
            out = torch.addmm(self.out_b, x, self.out_t)
            held = held + out[:, :d] if residual else out[:, :d]
            reads.append(out[:, d : d + k])
            if not reads_cuttable:
                ends.append(out[:, d + k :])
        if reads_cuttable:  # step-major like the reads: [H * N, 1]
            step_major = corrected.view(n, h).T.reshape(n * h, 1)
            ends = [phi.end_logits_of(torch.cat(ends), step_major)]
        request = [state[key].expand(n * h, 1) for key in ("target_thickness_m", "nominal_length_m", "target_class")]
        reward, go_on, done = self.reward.step(torch.cat(reads), torch.cat(ends), *request)
        reward, go_on, done = reward.view(h, n).T, go_on.view(h, n).T, done.view(h, n).T.long()
        # Survival before each step (1, then the running product), as the env's "survival" state.
        survival = torch.cat([state["survival"].expand(n, 1), go_on[:, :-1]], dim=1).cumprod(dim=1)
        after_done = done.cumsum(1) > done
        return torch.where(after_done, torch.zeros_like(reward), survival * reward * self.step_weights(h)).sum(1)

    def step_weights(self, horizon: int) -> torch.Tensor:
        """``[horizon]`` the discount's weight of each imagined step."""
        return self.discount ** torch.arange(horizon, dtype=torch.float32)


# ---------------------------------------------------------------------------------------- CEM
class LatentCEMPlanner(CEMPlanner):
    """TorchRL's ``CEMPlanner`` with a warm start, a minimum std and seeded draws (see the module docstring).

    Args:
        env: the ``LatentSlicingEnv`` (built with ``additive_cuttable`` as ``config.cuttable_rollout`` says).
        config: horizon, candidates, elites, iterations, ``init_std``, ``min_std``, ``warm_start``, seed.
    """

    def __init__(self, env: LatentSlicingEnv, config: PlannerConfig) -> None:
        if env.additive_cuttable != (config.cuttable_rollout == "additive"):
            raise ValueError(
                f"the latent env counts what is left {'additively' if env.additive_cuttable else 'by reading'} "
                f"but config.cuttable_rollout is {config.cuttable_rollout!r}: build LatentSlicingEnv with "
                "additive_cuttable=(config.cuttable_rollout == 'additive')"
            )
        super().__init__(env, config.horizon, config.iterations, config.candidates, config.elites)
        self.config = config
        self.fused = FusedWorldModel(env.forward_model, env.reward_model, env.additive_cuttable, config.discount)
        self.generator = torch.Generator().manual_seed(config.seed)
        self._previous_mean: torch.Tensor | None = None
        self.last_plan: dict[str, torch.Tensor] = {}

    def reset(self, seed: int | None = None) -> None:
        """Forgets the previous plan (a new episode) and, with ``seed``, reseeds the draws."""
        self._previous_mean = None
        if seed is not None:
            self.generator.manual_seed(int(seed))

    def imagined_returns(self, state: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
        """Return ``[N]`` of each action sequence ``[N, H, 1]`` from ``state``, rewards after a
        predicted STOP ignored (as TorchRL's planners mask them).

        ``rollout="torchrl"`` runs ``LatentSlicingEnv.rollout``; ``"fused"`` runs the same model
        on plain tensors (``FusedWorldModel``): TorchRL's per-step TensorDict plumbing costs about
        1.7 ms a step here, 85 ms a decision at the default settings, against ~0.4 ms of
        arithmetic. Both give the same returns up to float rounding (tested).
        """
        if self.config.rollout == "torchrl":
            rollout = self.env.rollout(
                max_steps=actions.shape[1],
                policy=_PrecomputedActionsSequentialSetter(actions),
                auto_reset=False,
                tensordict=state.clone(),
                break_when_any_done=False,
            )
            masked = _mask_post_done_reward(
                rollout, reward_key=self.reward_key, done_key=_planning_done_keys(self.env), time_dim=1
            )
            return (masked * self.fused.step_weights(actions.shape[1]).view(1, -1, 1)).sum(dim=1).squeeze(-1)
        return self.fused(state, actions)

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        if tensordict.batch_dims:
            raise ValueError("LatentCEMPlanner plans for one state at a time (an empty batch size)")
        cfg = self.config
        h, n = cfg.horizon, cfg.candidates
        # Without a previous plan, every step starts at the command of the target thickness (the
        # action range is linear in millimetres: a 5 mm target sits at -0.97 of [-1, 1]); a warm
        # start appends that command after the shifted plan.
        at_target = thickness_to_action(tensordict["target_thickness_m"].reshape(1, 1))
        mean = at_target.expand(h, 1).clone()
        if cfg.warm_start and self._previous_mean is not None:
            mean = torch.cat([self._previous_mean[1:], at_target])
        std = torch.full((h, 1), cfg.init_std)
        start = tensordict.expand(n).to_tensordict() if cfg.rollout == "torchrl" else tensordict
        best_return = torch.tensor(-float("inf"))
        for _ in range(cfg.iterations):
            noise = torch.randn((n, h, 1), generator=self.generator)
            actions = (mean + std * noise).clamp(-1.0, 1.0)
            returns = self.imagined_returns(start, actions)
            top = returns.topk(cfg.elites).indices
            elites = actions[top]
            mean = elites.mean(dim=0)
            std = elites.std(dim=0).clamp_min(cfg.min_std)
            best_return = torch.maximum(best_return, returns[top[0]])
        self._previous_mean = mean.detach().clone()
        self.last_plan = {"mean": mean.detach().clone(), "std": std.detach().clone(), "best_return": best_return}
        return mean[0].clone()


# ---------------------------------------------------------------------------------------- the agent
class LatentCEMAgent:
    """The paper's method as an agent: perception, the latent forward model, CEM, adaptation.

    ``act`` takes the raw env's observation (``pixels`` uint8 HxWx3 at the models' image size and
    the one-hot ``target``) and returns the command in metres (``action_units="metres"``, the raw
    env's action space) or normalised to [-1, 1] (``action_units="normalized"``, for an env
    wrapped in ``RescaleAction(env, -1, 1)``).

    Args:
        perception: the perception module (detector + psi).
        phi: the forward model.
        config: the planner's settings.
        action_units: ``"metres"`` or ``"normalized"``.
        checkpoint_dir: where the models came from (recorded by ``save``).
    """

    def __init__(
        self,
        perception: Perception,
        phi: ForwardModel,
        config: PlannerConfig | None = None,
        action_units: str = "metres",
        checkpoint_dir: str | Path | None = None,
    ) -> None:
        if action_units not in ("metres", "normalized"):
            raise ValueError(f"action_units must be 'metres' or 'normalized', got {action_units!r}")
        self.config = config = config or PlannerConfig()
        self.perception = perception
        self.forward = CorrectedForward(phi.eval())
        self.reward = LatentReward(
            perception.model, config.objective, config.stop_penalty, DEFAULT_CLOSENESS_LOG_STD, config.stop_logit_bias
        )
        if config.adaptation_signal == "thickness" and self.reward.reader is self.reward.slice_head:
            raise ValueError(
                "adaptation_signal 'thickness' needs a thickness estimate: the ordinal slice head or a thickness head"
            )
        self.env = LatentSlicingEnv(self.forward, self.reward, config.cuttable_rollout == "additive")
        self.planner = LatentCEMPlanner(self.env, config)
        self.action_units = action_units
        self.checkpoint_dir = None if checkpoint_dir is None else str(checkpoint_dir)
        self.error_scale = 1.0
        """phi's one-step validation error (per embedding entry), the adaptation's noise level."""
        self._history: list[dict[str, torch.Tensor]] = []
        self._last: dict[str, torch.Tensor] | None = None
        self._vegetable_log_probs: torch.Tensor | None = None
        self.decision_times_ms: list[float] = []

    # -------------------------------------------------------------- construction
    @classmethod
    def from_checkpoint(
        cls, checkpoint_dir: str | Path, config: PlannerConfig | None = None, action_units: str = "metres"
    ) -> LatentCEMAgent:
        """The agent of a ``CKPT_DIR`` holding ``detector/``, ``embedding/`` and ``forward/``.

        Raises:
            agents.training.CheckpointError: a stage is missing or unreadable.
        """
        from agents.perception import load_perception
        from agents.training import read_checkpoint
        from agents.training.checkpoints import resolve_checkpoint
        from agents.training.forward import load_forward_model
        from agents.training.loop import check_upstream, model_fingerprint

        perception = load_perception(checkpoint_dir)
        phi, finetuned, upstream = load_forward_model(checkpoint_dir)
        current = {"embedding": model_fingerprint(perception.model.state_dict())}
        if "detector" in upstream:
            current["detector"] = model_fingerprint(perception.detector.state_dict())
        check_upstream(resolve_checkpoint(checkpoint_dir, "forward"), upstream, current, "forward")
        if finetuned is not None:  # psi fine-tuned with phi: perception must embed with that psi
            perception = Perception(finetuned, perception.detector, perception.image_size, perception.camera)
        agent = cls(perception, phi, config, action_units, checkpoint_dir)
        metrics = read_checkpoint(resolve_checkpoint(checkpoint_dir, "forward"), "forward", True).get("metrics", {})
        if metrics.get("one_step_mse"):
            agent.error_scale = float(metrics["one_step_mse"])
        elif agent.config.adaptation:
            warnings.warn(
                f"{checkpoint_dir}: phi's checkpoint has no validation error (no validation split?): the "
                "adaptation assumes an error of 1.0 per embedding entry; set agent.error_scale to phi's error",
                stacklevel=2,
            )
        return agent

    def save(self, path: str | Path) -> Path:
        """Writes the agent's description (checkpoint directory, planner config, units) as JSON."""
        from slice_env.atomic import atomic_write

        if self.checkpoint_dir is None:
            raise ValueError("this agent was not built from a checkpoint directory: nothing to point to")
        payload = {
            "checkpoint_dir": self.checkpoint_dir,
            "planner": self.config.to_dict(),
            "action_units": self.action_units,
        }
        return atomic_write(Path(path), lambda f: f.write(json.dumps(payload, indent=2) + "\n"))

    @classmethod
    def load(cls, path: str | Path) -> LatentCEMAgent:
        """The agent ``save`` described."""
        payload = json.loads(Path(path).read_text(encoding="utf-8"))
        return cls.from_checkpoint(
            payload["checkpoint_dir"], PlannerConfig(**payload["planner"]), payload["action_units"]
        )

    def hyperparameters(self) -> dict[str, Any]:
        return {
            "planner": self.config.to_dict(),
            "action_units": self.action_units,
            "checkpoint_dir": self.checkpoint_dir,
        }

    # -------------------------------------------------------------- acting
    def reset(self, seed: int | None = None) -> None:
        """A new episode: the warm start, the adaptation's offset and its history are cleared."""
        self.planner.reset(self.config.seed if seed is None else seed)
        with torch.no_grad():
            self.forward.action_offset.zero_()
        self._history.clear()
        self._last = None
        self._vegetable_log_probs = None

    @property
    def action_offset(self) -> float:
        """The adaptation's current correction of phi's action input (normalised units)."""
        return float(self.forward.action_offset)

    @torch.no_grad()
    def perceive(self, obs: dict[str, Any]) -> TensorDict:
        """The perception module's outputs for one raw observation."""
        pixels = torch.as_tensor(np.asarray(obs["pixels"]))
        return self.perception(TensorDict({"pixels": pixels}, batch_size=[]))

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        """The command for a raw observation (image to action: perception, adaptation, planning)."""
        t0 = time.perf_counter()
        seen = self.perceive(obs)
        held = seen["held_embedding"]
        if self.config.adaptation and self._last is not None:
            self._history.append(
                {
                    **self._last,
                    "next_held": held.clone(),
                    "held_found": seen["held_found"].clone(),
                    "next_slice": seen["slice_embedding"].clone(),
                    "has_slice": seen["has_new_slice"].clone(),
                }
            )
            if len(self._history) >= self.config.adaptation_after:
                self._adapt()
        if not bool(seen["held_found"]) and self._last is not None:
            # The detector missed the held piece: plan from phi's prediction of it instead.
            with torch.no_grad():
                held = self.forward(self._last["held"][None], self._last["action"].view(1, 1))[0][0]
        # The vegetable does not change within an episode: the evidence of every image adds up.
        log_probs = torch.log(seen["vegetable_probs"].clamp_min(1e-6))
        self._vegetable_log_probs = (
            log_probs if self._vegetable_log_probs is None else self._vegetable_log_probs + log_probs
        )
        vegetable = int(self._vegetable_log_probs.argmax())
        target_class = int(np.argmax(np.asarray(obs["target"])))
        state = latent_state(held, vegetable, target_class)
        with torch.no_grad():
            action = self.planner.planning(state).clamp(-1.0, 1.0)
        self._last = {"held": held.clone(), "action": action.clone()}
        self.decision_times_ms.append((time.perf_counter() - t0) * 1e3)
        if self.action_units == "normalized":
            return action.numpy().astype(np.float32)
        return action_to_thickness_m(action).numpy().astype(np.float32)

    def _adapt(self) -> None:
        """Adam steps on the action offset: the MAP estimate from this episode's observed steps.

        The negative log-posterior is ``sum_steps sum_entries sq / (2 error_scale) + prior * 0.5 *
        (offset / 0.05)^2`` over the observed held-piece entries, and the slice entries where a
        slice was found (``sq`` the squared error of phi's prediction for the action taken), of
        the last ``adaptation_window`` steps (0: all of the episode's).
        """
        offset = self.forward.action_offset
        window = self.config.adaptation_window
        history = self._history[-window:] if window else self._history
        held = torch.stack([h["held"] for h in history])
        action = torch.stack([h["action"] for h in history]).view(-1, 1)
        next_held = torch.stack([h["next_held"] for h in history])
        next_slice = torch.stack([h["next_slice"] for h in history])
        use_held = torch.stack([h["held_found"] for h in history]).view(-1)
        use_slice = torch.stack([h["has_slice"] for h in history]).view(-1)
        opt = torch.optim.Adam([offset], lr=self.config.adaptation_lr)
        # act() may run under torch.no_grad() (a TorchRL collector, a benchmark): the fit needs gradients.
        with torch.enable_grad():
            offset.requires_grad_(True)
            try:
                if self.config.adaptation_signal == "thickness":
                    # A functional reader: psi's own weights stay out of the graph (nothing of them learns).
                    weight, bias = self.reward.reader.weight.detach(), self.reward.reader.bias.detach()
                    observed_log_t = torch.nn.functional.linear(next_slice, weight, bias)[:, 0]
                for _ in range(self.config.adaptation_steps):
                    pred_held, pred_slice, _ = self.forward(held, action)
                    prior = self.config.adaptation_prior * 0.5 * (offset / ADAPTATION_PRIOR_STD).pow(2).sum()
                    if self.config.adaptation_signal == "thickness":
                        predicted_log_t = torch.nn.functional.linear(pred_slice, weight, bias)[:, 0]
                        sq = torch.where(use_slice, (predicted_log_t - observed_log_t) ** 2, 0.0)
                        loss = sq.sum() / (2.0 * ADAPTATION_THICKNESS_STD**2) + prior
                    else:
                        sq = torch.where(use_held, ((pred_held - next_held) ** 2).sum(-1), 0.0)
                        sq = sq + torch.where(use_slice, ((pred_slice - next_slice) ** 2).sum(-1), 0.0)
                        loss = sq.sum() / (2.0 * self.error_scale) + prior
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            finally:
                offset.requires_grad_(False)

    def close(self) -> None:
        self._history.clear()

    def policy_module(self) -> LatentCEMPolicy:
        """This agent as a TorchRL policy: reads ``"pixels"`` and ``"target"``, writes ``"action"``."""
        return LatentCEMPolicy(self)


class LatentCEMPolicy(TensorDictModuleBase):
    """``LatentCEMAgent`` as a TorchRL policy module (e.g. ``GymEnv(...).rollout(n, policy)``).

    in_keys: ``"pixels"`` uint8 ``[H, W, 3]``, ``"target"`` float ``[5]``; out_keys: ``"action"`` ``[1]``
    (in the agent's ``action_units``). It plans one observation at a time. An episode starts
    afresh (warm start, adaptation) after ``agent.reset()`` or where ``"is_init"`` is set (TorchRL's
    ``InitTracker`` transform writes it).
    """

    def __init__(self, agent: LatentCEMAgent) -> None:
        super().__init__()
        self.agent = agent
        self.in_keys = ["pixels", "target"]
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims:
            raise ValueError("LatentCEMPolicy acts on one observation at a time (an unbatched env)")
        is_init = tensordict.get("is_init", None)
        if is_init is not None and bool(torch.as_tensor(is_init).any()):
            self.agent.reset()
        obs = {"pixels": tensordict.get("pixels").numpy(), "target": tensordict.get("target").numpy()}
        action = self.agent.act(obs)
        tensordict.set("action", torch.as_tensor(action, dtype=torch.float32))
        return tensordict


# ---------------------------------------------------------------------------------------- benchmark
class LatentCEMBenchmarkAgent:
    """``LatentCEMAgent`` behind the benchmark's agent interface (``agents.registry.BenchmarkAgent``).

    ``train`` runs the paper's pipeline (``agents.pipeline.train_pipeline``): it collects a
    dataset within the budget -- every cut is one env step, and all of them count -- and trains
    the detector, psi and phi on it. The dataset's size follows the budget: as many
    demonstrations as fit when every one takes its most cuts (8 for a cucumber, 5 for a tomato),
    at most the default collection's (100 cucumbers, 150 tomatoes), in the default's proportion
    for the mixed env; ``pipeline`` settings replace any of it. With a ``checkpoint`` it plans with
    those trained models instead and reports the env steps of the dataset they learned from.

    Args:
        config: the planner's settings.
        pipeline: settings of the pipeline's configs, ``{"collect": {...}, "detector": {...},
            "embedding": {...}, "forward": {...}}`` (``agents.pipeline.PipelineConfig`` fields).
        checkpoint: a ``CKPT_DIR`` with ``detector/``, ``embedding/`` and ``forward/``, or None.
        workdir: where ``train`` writes its dataset and checkpoints (default: a temporary folder,
            removed by ``close``).
        env_id: the env it trains and is evaluated on.
        name: the registry name (recorded).
    """

    def __init__(
        self,
        config: PlannerConfig,
        pipeline: dict[str, Any] | None = None,
        checkpoint: str | Path | None = None,
        workdir: str | Path | None = None,
        env_id: str = "SliceVegetable-v0",
        name: str = "latent_cem",
    ) -> None:
        self.config = config
        self.pipeline = dict(pipeline or {})
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self.workdir = None if workdir is None else Path(workdir)
        self.env_id = env_id
        self.name = name
        self.agent: LatentCEMAgent | None = None
        self.cache_dir: Path | None = None
        self._tmp: Any = None
        self._trained: dict[str, Any] = {}

    def use_cache(self, folder: str | Path) -> None:
        """Trains into (or reuses) ``folder/latent_pipeline/<key>``, where ``key`` hashes the pipeline's
        configuration, the env's version and the torch thread count: ``latent_cem`` and
        ``latent_cem_adaptive`` plan with the same models, and a budget of 2k env steps already
        buys the default collection, so one seed's models serve four jobs. Jobs of one key take
        turns on a file lock; what a job reuses is what it would have trained (the same seed, the same
        data), and its record says it was reused. An explicit ``workdir`` or ``checkpoint`` wins."""
        self.cache_dir = Path(folder)

    def hyperparameters(self) -> dict[str, Any]:
        """The settings of this agent, the same for every seed of a run (the leaderboard pools
        seeds of equal settings only): the pipeline's stage seeds are the job's ``train_seed``,
        which the job's record holds, so they are left out here."""
        pipeline = self._trained.get("pipeline", self.pipeline)
        return {
            "agent": self.name,
            "planner": self.config.to_dict(),
            "pipeline": {
                stage: {k: v for k, v in cfg.items() if k != "seed"} if isinstance(cfg, dict) else cfg
                for stage, cfg in pipeline.items()
            },
            "checkpoint": None if self.checkpoint is None else str(self.checkpoint),
        }

    def pipeline_config(self, budget_env_steps: int, seed: int, image_size: int, camera: str) -> Any:
        """The pipeline's configs for a budget: the collection sized to it, everything seeded from ``seed``."""
        import dataclasses

        from agents.configs import apply_overrides
        from agents.pipeline import PipelineConfig

        default = PipelineConfig()
        n_c, n_t = default.collect.n_cucumber_demos, default.collect.n_tomato_demos
        worst_c, worst_t = default.collect.cucumber_slices[1] + 1, default.collect.tomato_slices[1] + 1
        if self.env_id == "SliceCucumber-v0":
            n_c, n_t = min(n_c, budget_env_steps // worst_c), 0
        elif self.env_id == "SliceTomato-v0":
            n_c, n_t = 0, min(n_t, budget_env_steps // worst_t)
        else:  # the default's 2 : 3 proportion
            units = min(budget_env_steps // (2 * worst_c + 3 * worst_t), n_c // 2)
            n_c, n_t = 2 * units, 3 * units
        collect = dataclasses.replace(
            default.collect, n_cucumber_demos=n_c, n_tomato_demos=n_t, seed=seed, image_size=image_size, camera=camera
        )
        config = PipelineConfig(
            collect=collect,
            detector=dataclasses.replace(default.detector, seed=seed),
            embedding=dataclasses.replace(default.embedding, seed=seed),
            forward=dataclasses.replace(default.forward, seed=seed),
        )
        return apply_overrides(config, self.pipeline)

    def train(self, make_env: Any, budget_env_steps: int, seed: int) -> Any:
        import tempfile

        from agents.registry import TrainReport
        from agents.training import checkpoint_dataset

        t0 = time.perf_counter()
        if self.checkpoint is not None:
            record = checkpoint_dataset(self.checkpoint, "forward")
            rows = _dataset_rows(record.get("path"))
            if rows is not None and rows > budget_env_steps:
                raise ValueError(
                    f"{self.name}: its models learned from {rows} env steps (the dataset at {record.get('path')}), "
                    f"more than the budget of {budget_env_steps}: run it at a budget of at least {rows}"
                )
            self.agent = LatentCEMAgent.from_checkpoint(self.checkpoint, self.config)
            return TrainReport(
                env_steps=int(rows or 0), wall_time_s=time.perf_counter() - t0, details={"dataset": record}
            )
        probe = make_env()
        try:
            image_size, camera = int(probe.unwrapped.image_size), str(probe.unwrapped.camera)
        finally:
            probe.close()
        config = self.pipeline_config(budget_env_steps, seed, image_size, camera)
        if config.collect.n_demos == 0:
            c, t = config.collect.cucumber_slices[1] + 1, config.collect.tomato_slices[1] + 1
            raise ValueError(
                f"{self.name}: a budget of {budget_env_steps} env steps fits no demonstration (a cucumber takes "
                f"up to {c} env steps, a tomato {t}, and the mixed env collects them 2 : 3, {2 * c + 3 * t} at "
                "a time): give it a larger budget"
            )
        if self.workdir is not None:
            work, shared = self.workdir, None
        elif self.cache_dir is not None:
            work = self.cache_dir / "latent_pipeline" / _pipeline_key(config, self.env_id)
            shared = work
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="latent_cem_")
            work, shared = Path(self._tmp.name), None
        if shared is None:
            trained, reused = _train_record(work, config, self.name), False
        else:
            trained, reused = _train_shared(work, config, self.name)
        self.agent = LatentCEMAgent.from_checkpoint(work / "ckpt", self.config)
        self._trained = {"pipeline": config.to_dict()}
        details = {
            "demonstrations": config.collect.n_demos,
            "stages": trained["stages"],
            "workdir": str(work) if self.workdir is not None or shared is not None else None,
        }
        if shared is not None:
            details["pipeline_cache"] = {"reused": reused, "trained_by": trained.get("trained_by")}
        # A reused pipeline reports the time its training took, so that per-seed training figures
        # do not depend on which job of the key ran first.
        wall = time.perf_counter() - t0 + (float(trained["wall_time_s"]) if reused else 0.0)
        return TrainReport(env_steps=int(trained["env_steps"]), wall_time_s=wall, details=details)

    def wrap_eval_env(self, env: Any) -> Any:
        assert self.agent is not None, "train() first"
        self.agent.perception.check_env(env)
        return env

    def reset(self, seed: int) -> None:
        assert self.agent is not None, "train() first"
        self.agent.reset(seed)

    def act(self, obs: Any) -> np.ndarray:
        assert self.agent is not None, "train() first"
        return self.agent.act(obs)

    def inference_details(self) -> dict[str, Any]:
        """Decision latency (image to action) of the evaluation, median and p90 in ms."""
        times = np.asarray(self.agent.decision_times_ms if self.agent else [])
        if not times.size:
            return {}
        return {"decision_ms_median": float(np.median(times)), "decision_ms_p90": float(np.percentile(times, 90))}

    def close(self) -> None:
        if self.agent is not None:
            self.agent.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


PIPELINE_RECORD = "pipeline.json"
"""Written (atomically) into a shared pipeline folder once its training has finished."""


def _pipeline_key(config: Any, env_id: str) -> str:
    """What decides a trained pipeline: its configuration, the env and torch's thread count (CPU
    reductions differ bitwise between thread counts)."""
    import hashlib

    from slice_env import ENV_VERSION

    identity = {"pipeline": config.to_dict(), "env_id": env_id, "env_version": ENV_VERSION}
    identity["torch"] = {"version": torch.__version__, "threads": torch.get_num_threads()}
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _train_record(work: Path, config: Any, name: str) -> dict[str, Any]:
    """Runs (or resumes) the pipeline in ``work``: its env steps, wall time, stages, and who trained it."""
    from agents.pipeline import train_pipeline

    t0 = time.perf_counter()
    result = train_pipeline(work, config)
    return {
        "env_steps": result.env_steps,
        "wall_time_s": time.perf_counter() - t0,
        "stages": {stage: r.to_dict() for stage, r in result.stages.items()},
        "trained_by": name,
        "pipeline": config.to_dict(),
    }


def _train_shared(work: Path, config: Any, name: str) -> tuple[dict[str, Any], bool]:
    """Trains the pipeline in the shared folder ``work`` unless another job has: returns its record
    (env steps, wall time, stages) and whether it was reused. One job at a time holds the folder's
    lock; a job killed while training leaves its partial work, which the next one resumes."""
    import fcntl

    from slice_env.atomic import atomic_write

    work.mkdir(parents=True, exist_ok=True)
    record_path = work / PIPELINE_RECORD
    with open(work / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if record_path.is_file():
                return json.loads(record_path.read_text(encoding="utf-8")), True
            text = json.dumps(_train_record(work, config, name), indent=2, default=str) + "\n"
            atomic_write(record_path, lambda f: f.write(text))
            return json.loads(text), False
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _dataset_rows(path: str | None) -> int | None:
    """Env steps (rows) of the dataset at ``path``, from its manifest, or None when it is gone."""
    if not path:
        return None
    manifest = Path(path) / "manifest.json"
    if not manifest.is_file():
        return None
    return int(json.loads(manifest.read_text(encoding="utf-8"))["counts"]["total"]["rows"])


def make_benchmark_agent(env_id: str, overrides: dict[str, Any], adaptation: bool = False) -> LatentCEMBenchmarkAgent:
    """Registry factory of ``latent_cem`` and ``latent_cem_adaptive`` (``agents.registry``).

    Args:
        env_id: the env it trains and is evaluated on.
        overrides: ``checkpoint`` (a ``CKPT_DIR``: plan with it, train nothing), ``workdir``,
            nested ``collect`` / ``detector`` / ``embedding`` / ``forward`` settings of the pipeline,
            and any ``PlannerConfig`` field.
        adaptation: the online adaptation on (``latent_cem_adaptive``).

    Raises:
        ValueError: an unknown setting.
    """
    settings = dict(overrides)
    checkpoint = settings.pop("checkpoint", None)
    workdir = settings.pop("workdir", None)
    pipeline = {k: settings.pop(k) for k in ("collect", "detector", "embedding", "forward") if k in settings}
    known = set(PlannerConfig.__dataclass_fields__)
    unknown = set(settings) - known
    if unknown:
        raise ValueError(
            f"latent_cem has no setting {sorted(unknown)}; its settings: checkpoint, workdir, collect.*, detector.*, "
            f"embedding.*, forward.*, {', '.join(sorted(known))}"
        )
    config = PlannerConfig(**{"adaptation": adaptation, **settings})
    name = "latent_cem_adaptive" if adaptation else "latent_cem"
    return LatentCEMBenchmarkAgent(config, pipeline, checkpoint, workdir, env_id, name)
