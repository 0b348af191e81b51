"""The cross-entropy method over the latent world model: ``LatentCEMPlanner``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.modules import CEMPlanner
from torchrl.modules.planners.cem import _PrecomputedActionsSequentialSetter
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

from agents.forward_model import thickness_to_action
from agents.planner.config import PlannerConfig
from agents.planner.world_model import FusedWorldModel, LatentSlicingEnv


class LatentCEMPlanner(CEMPlanner):  # type: ignore[misc]  # torchrl has no type information: its classes are Any
    """TorchRL's ``CEMPlanner`` with what this task needs and it lacks.

    A warm start from the previous plan shifted by one step, a minimum standard deviation, a first
    iteration centred on the warm start (or on the target's command) with ``init_std``, and draws
    from its own seeded generator (so a seed fixes the plan): a CPU generator, whose draws move to
    the world model's device (the state's), so that a seed draws the same candidates on every device.
    Imagined returns come from ``FusedWorldModel`` or, with ``config.rollout="torchrl"``, from the
    env's own rollout.

    Args:
        env: the ``LatentSlicingEnv``.
        config: horizon, candidates, elites, iterations, ``init_std``, ``min_std``, ``warm_start``,
            ``rollout``, seed.
    """

    def __init__(self, env: LatentSlicingEnv, config: PlannerConfig) -> None:
        super().__init__(env, config.horizon, config.iterations, config.candidates, config.elites)
        self.config = config
        self.fused = FusedWorldModel(env.forward_model, env.reward_model)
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
        predicted STOP ignored (as TorchRL's planners mask them), step ``t``'s weighted by
        ``config.discount ** t``, plus with ``config.terminal_value`` what the rest is worth beyond
        the horizon (``FusedWorldModel``).

        ``rollout="torchrl"`` runs ``LatentSlicingEnv.rollout`` (``state`` expanded to ``[N]``);
        ``"fused"`` runs the same model on plain tensors (``FusedWorldModel``, ``state`` unbatched),
        without TorchRL's per-step TensorDict work. Both give the same returns up to float
        rounding (tested).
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
            h, discount = actions.shape[1], self.config.discount
            steps = discount ** torch.arange(h, dtype=masked.dtype).view(1, h, *([1] * (masked.dim() - 2)))
            returns = (masked * steps).sum(dim=1).squeeze(-1)
            if self.config.terminal_value:
                last = rollout[:, -1]["next"]
                left = (state["steps_left"][:, 0] - h).clamp_min(0.0)
                worth = self.env.reward_model.terminal_value(
                    last["cuttable_m"][:, 0], left, state["target_thickness_m"][:, 0]
                )
                returns = returns + last["survival"][:, 0] * worth * discount**h
            return returns
        return self.fused(state, actions, terminal_value=self.config.terminal_value, discount=self.config.discount)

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
        device = mean.device
        std = torch.full((h, 1), cfg.init_std, device=device)
        start = tensordict.expand(n).to_tensordict() if cfg.rollout == "torchrl" else tensordict
        best_return = torch.tensor(-float("inf"), device=device)
        for _ in range(cfg.iterations):
            noise = torch.randn((n, h, 1), generator=self.generator).to(device)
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
