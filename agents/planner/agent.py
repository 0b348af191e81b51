"""The latent CEM agent (paper V): perception, then CEM over phi, every step; and its online adaptation.

Every env step (model-predictive control)::

    observation --Perception--> z° (held piece), vegetable, cuttable length ĉ ± σ
        --> plan with CEM over phi (and the rest's worth beyond the horizon) --> first action

Where the detector finds no held piece, its embedding comes from phi's prediction for the last
action and ĉ from the last estimate less the cut's expected thickness, with the cut's variance
added (``missing_length_estimates`` counts those steps).

Online adaptation (paper IV.B, ``PlannerConfig.adaptation``): after each real step the observed
embeddings of the held piece and the new slice are compared with phi's prediction for the action
taken; a per-episode offset of phi's action input (``CorrectedForward.action_offset``, reset at
every episode start) takes a few gradient steps on that error over the episode's steps so far. The
knife's hidden mount error makes every slice thinner or thicker than commanded by about the same
amount: that offset is what it learns.

``LatentCEMAgent`` is a plain ``act(obs) -> action`` object (``reset``, ``save``/``load``), and
``LatentCEMPolicy`` the same agent as a TorchRL policy for ``GymEnv.rollout``.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from agents.checkpoints import PlannerModels, load_planner_models
from agents.forward_model import ForwardModel, LatentReward, action_to_thickness_m
from agents.perception import Perception
from agents.planner.cem import LatentCEMPlanner
from agents.planner.config import ADAPTATION_PRIOR_STD, ADAPTATION_THICKNESS_STD, PlannerConfig
from agents.planner.world_model import CorrectedForward, LatentSlicingEnv, latent_state
from slice_env.labels import NOMINAL_LENGTH_M, VegetableType
from slice_env.records import write_json_atomic
from slice_env.scene import NUM_SLICE_POOL
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD


class LatentCEMAgent:
    """The paper's method as an agent: perception, the latent forward model, CEM, adaptation.

    ``act`` takes the raw env's observation (``pixels`` uint8 HxWx3 at the models' image size and
    the one-hot ``target``) and returns the command in metres (``action_units="metres"``, the raw
    env's action space) or normalised to [-1, 1] (``action_units="normalized"``, for an env
    wrapped in ``RescaleAction(env, -1, 1)``).

    The agent computes on the device its models are on (``from_checkpoint``'s ``device``): perception,
    planning and the adaptation there, the CEM's draws on its CPU generator; ``act`` returns a NumPy
    action.

    Args:
        perception: the perception module (detector + psi).
        phi: the forward model (on the perception's device).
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
        self.reward = LatentReward(perception.model, config.objective, config.stop_penalty, DEFAULT_CLOSENESS_LOG_STD)
        if config.adaptation_signal == "thickness" and self.reward.reader is self.reward.slice_head:
            raise ValueError(
                "adaptation_signal 'thickness' needs a thickness estimate: the ordinal slice head or a thickness head"
            )
        self.env = LatentSlicingEnv(self.forward, self.reward)
        self.planner = LatentCEMPlanner(self.env, config)
        self.action_units = action_units
        self.checkpoint_dir = None if checkpoint_dir is None else str(checkpoint_dir)
        self.error_scale = 1.0
        """phi's one-step validation error (per embedding entry), the adaptation's noise level."""
        self._history: list[dict[str, torch.Tensor]] = []
        self._last: dict[str, torch.Tensor] | None = None
        self._vegetable_log_probs: torch.Tensor | None = None
        self._cuttable: tuple[float, float] | None = None
        self._steps = 0
        self.decision_times_ms: list[float] = []
        self.missing_length_estimates = 0
        """Decisions where the image gave no estimate of the cuttable length (no held piece found)."""

    # -------------------------------------------------------------- construction
    @classmethod
    def from_checkpoint(
        cls,
        checkpoint_dir: str | Path,
        config: PlannerConfig | None = None,
        action_units: str = "metres",
        device: torch.device | str = "cpu",
    ) -> LatentCEMAgent:
        """The agent of a ``CKPT_DIR`` holding ``detector/``, ``embedding/`` and ``forward/``, its models
        on ``device`` (``agents.devices``).

        Raises:
            agents.checkpoints.CheckpointError: a stage is missing or unusable, or phi was
                trained on other perception models than the ones in the directory.
        """
        return cls.from_models(load_planner_models(checkpoint_dir, device=device), config, action_units, checkpoint_dir)

    @classmethod
    def from_models(
        cls,
        models: PlannerModels,
        config: PlannerConfig | None = None,
        action_units: str = "metres",
        checkpoint_dir: str | Path | None = None,
    ) -> LatentCEMAgent:
        """The agent of models loaded by ``agents.checkpoints.load_planner_models`` (several agents
        may share them: planning reads the models and changes none of their weights)."""
        seen = models.perception
        perception = Perception(seen.embedding_model, seen.detector, seen.image_size, seen.camera, seen.length)
        agent = cls(perception, models.forward_model, config, action_units, checkpoint_dir)
        metrics = models.forward.metrics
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
        if self.checkpoint_dir is None:
            raise ValueError("this agent was not built from a checkpoint directory: nothing to point to")
        payload = {
            "checkpoint_dir": self.checkpoint_dir,
            "planner": self.config.to_dict(),
            "action_units": self.action_units,
        }
        return write_json_atomic(Path(path), payload)

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str = "cpu") -> LatentCEMAgent:
        """The agent ``save`` described, its models on ``device``.

        Raises:
            agents.configs.ConfigError: its planner config names a setting ``PlannerConfig`` does
                not have (one that was removed since it was saved) or a value it refuses.
            agents.checkpoints.CheckpointError: see ``from_checkpoint``.
        """
        payload = json.loads(Path(path).read_text(encoding="utf-8"))
        config = PlannerConfig.from_dict(payload["planner"])
        return cls.from_checkpoint(payload["checkpoint_dir"], config, payload["action_units"], device)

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
        self._cuttable = None
        self._steps = 0

    @property
    def action_offset(self) -> float:
        """The adaptation's current correction of phi's action input (normalised units)."""
        return float(self.forward.action_offset)

    @torch.no_grad()
    def perceive(self, obs: Mapping[str, Any]) -> TensorDict:
        """The perception module's outputs for one raw observation."""
        pixels = torch.as_tensor(np.asarray(obs["pixels"]))
        return self.perception(TensorDict({"pixels": pixels}, batch_size=[]))

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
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
        cuttable, cuttable_std = self._cuttable_estimate(seen, vegetable)
        steps_left = max(NUM_SLICE_POOL - self._steps, 1)
        state = latent_state(held, vegetable, target_class, cuttable, cuttable_std, steps_left)
        kind = torch.tensor([vegetable], device=held.device)
        with torch.no_grad():
            action = self.planner.planning(state).clamp(-1.0, 1.0)
            cut = float(self.forward.phi.expected_cut_m((action + self.forward.action_offset).view(1, 1), kind)[0, 0])
        cut_var = float(self.forward.phi.cut_variance_m2(kind)[0, 0])
        self._cuttable = (cuttable - cut, float(np.hypot(cuttable_std, np.sqrt(cut_var))))
        self._steps += 1
        self._last = {"held": held.clone(), "action": action.clone()}
        self.decision_times_ms.append((time.perf_counter() - t0) * 1e3)
        if self.action_units == "normalized":
            return action.cpu().numpy().astype(np.float32)
        return action_to_thickness_m(action).cpu().numpy().astype(np.float32)

    def _cuttable_estimate(self, seen: TensorDict, vegetable: int) -> tuple[float, float]:
        """The estimate of the cuttable length and its std (m) the planner starts from.

        The image's (for the believed vegetable), combined with what the last decision predicted
        (its estimate less the cut's expected thickness, wider by the cut's spread) as a Kalman
        filter does, weighting each by its inverse variance (``PlannerConfig.length_filter``; off:
        the image's alone). Where the image gave none (no held piece found), the prediction alone;
        before any, the vegetable's nominal length, as wide.
        """
        mean = float(seen["cuttable_m_by_vegetable"][vegetable])
        std = float(seen["cuttable_std_m_by_vegetable"][vegetable])
        predicted = self._cuttable
        if not (np.isfinite(mean) and np.isfinite(std)):
            self.missing_length_estimates += 1
            if predicted is not None:
                return predicted
            nominal = NOMINAL_LENGTH_M[VegetableType(vegetable)]
            return nominal, nominal
        if predicted is None or not self.config.length_filter:
            return mean, std
        prior_var, var = predicted[1] ** 2, std**2
        gain = prior_var / (prior_var + var)
        return predicted[0] + gain * (mean - predicted[0]), float(np.sqrt((1.0 - gain) * prior_var))

    def _adapt(self) -> None:
        """Adam steps on the action offset: the MAP estimate from this episode's observed steps.

        The negative log-posterior is ``sum_steps sum_entries sq / (2 error_scale) + prior * 0.5 *
        (offset / 0.05)^2`` over the observed held-piece entries, and the slice entries where a
        slice was found (``sq`` the squared error of phi's prediction for the action taken); with
        ``adaptation_signal="thickness"`` only the slice head's log thickness of each found slice,
        with the noise ``ADAPTATION_THICKNESS_STD``.
        """
        offset = self.forward.action_offset
        history = self._history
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


class LatentCEMPolicy(TensorDictModuleBase):  # type: ignore[misc]  # tensordict has no py.typed: its classes are Any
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
