"""The world model the planner imagines with: phi and the latent reward, as a TorchRL env and fused.

* ``CorrectedForward``: phi with the online adaptation's per-episode offset of its action input.
* ``LatentSlicingEnv``: a TorchRL ``ModelBasedEnvBase`` whose state is the held piece's embedding
  (plus the request: target thickness, class and the vegetable's nominal length); one step applies
  phi and ``LatentReward`` (the env's own reward formula on the thickness the heads read off the
  predicted slice, the STOP penalty weighted by the predicted STOP probability); ``done`` is the
  predicted STOP or last slice. Actions are normalised to [-1, 1].
* ``FusedWorldModel``: the same step on plain tensors for a batch of action sequences at once, the
  planner's inner loop.
* ``latent_state``: the env's state of an observation.

An imagined rollout knows what is left the env's way: it starts from the perception's estimate of
the cuttable length ``ĉ`` and its variance (``agents.length``), each imagined cut takes its
expected thickness off ``ĉ`` and adds its variance (``ForwardModel.expected_cut_m``), and with
phi's ``end_model="estimate"`` the STOP and last-slice logits follow from them
(``ForwardModel.end_logits_of``). Beyond the horizon the rest is worth its best equal split
(``LatentReward.terminal_value``), added by the planner with the chance the imagined episode
still runs.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from agents.forward_model import ForwardModel, LatentReward
from slice_env.labels import NOMINAL_LENGTH_M, VegetableType
from slice_env.scene import NUM_SLICE_POOL
from slice_env.task import ACTION_LOW_M, nominal_thickness_m


class CorrectedForward(nn.Module):
    """phi with a per-episode offset of its action input (the online adaptation's correction)."""

    def __init__(self, phi: ForwardModel) -> None:
        super().__init__()
        self.phi = phi.requires_grad_(False)  # only the offset ever learns here
        self.action_offset = nn.Parameter(torch.zeros(1, device=phi.stop_embedding.device), requires_grad=False)

    def forward(self, held: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.phi(held, action + self.action_offset)


class _ImaginedStep(nn.Module):
    """One imagined step of phi: ``(z°, a, ĉ, var, vegetable) -> (ẑ°, ẑˢ, end logits, ĉ', var')``.

    The end logits are phi's own (``end_model="mlp"``) or the estimate's (``"estimate"``); either
    way the cut's expected thickness comes off ``ĉ`` and its variance is added.
    """

    def __init__(self, forward: CorrectedForward) -> None:
        super().__init__()
        self.forward_model = forward

    def forward(
        self,
        held: torch.Tensor,
        action: torch.Tensor,
        cuttable: torch.Tensor,
        variance: torch.Tensor,
        vegetable: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        phi = self.forward_model.phi
        corrected = action + self.forward_model.action_offset
        next_held, slice_embedding, end_logits = phi(held, corrected)
        corrected = corrected.to(cuttable.dtype)
        if end_logits is None:
            # (an unbatched state, [1] each, as the planning env's own rollout gives: [2] logits)
            end_logits = phi.end_logits_of(cuttable, variance, corrected, vegetable).reshape(*cuttable.shape[:-1], 2)
        cut = phi.expected_cut_m(corrected, vegetable).reshape(cuttable.shape)
        return (
            next_held,
            slice_embedding,
            end_logits,
            cuttable - cut,
            variance + phi.cut_variance_m2(vegetable).reshape(variance.shape),
        )


class _Reward(nn.Module):
    def __init__(self, reward: LatentReward) -> None:
        super().__init__()
        self.reward = reward

    def forward(
        self,
        slice_embedding: torch.Tensor,
        end_logits: torch.Tensor,
        target_thickness_m: torch.Tensor,
        nominal_length_m: torch.Tensor,
        target_class: torch.Tensor,
        survival: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        reward, done, survival = self.reward(
            slice_embedding, end_logits, target_thickness_m, nominal_length_m, target_class, survival
        )
        return reward, done, done.clone(), survival


class LatentSlicingEnv(ModelBasedEnvBase):  # type: ignore[misc]  # torchrl has no type information: its classes are Any
    """The slicing task imagined in the embedding space (a TorchRL model-based env, empty batch size).

    Observation (= state) keys: ``"held_embedding"`` ``[D]``, ``"target_thickness_m"`` ``[1]``,
    ``"nominal_length_m"`` ``[1]``, ``"target_class"`` ``[1]`` (float), ``"survival"`` ``[1]`` (the
    chance the imagined episode still runs, 1 at the start), ``"cuttable_m"`` and
    ``"cuttable_var_m2"`` ``[1]`` (what the imagined piece can still give, and the variance of
    that estimate), ``"vegetable"`` ``[1]`` (its ``VegetableType``, float) and ``"steps_left"``
    ``[1]`` (cuts before the time limit, at the start). Action: ``Bounded(-1, 1, (1,))``. A step
    writes the next ``"held_embedding"``, ``"slice_embedding"``, ``"end_logits"`` ``[2]``,
    ``"cuttable_m"``, ``"cuttable_var_m2"``, ``"survival"``, ``"reward"`` ``[1]`` (survival times
    the step's expected reward) and ``"done"``/``"terminated"`` ``[1]`` (a predicted STOP or last
    slice).

    Args:
        forward: phi with its correction.
        reward: the latent reward.
    """

    STATE_KEYS = (
        "held_embedding",
        "target_thickness_m",
        "nominal_length_m",
        "target_class",
        "cuttable_m",
        "cuttable_var_m2",
        "vegetable",
        "steps_left",
    )

    def __init__(self, forward: CorrectedForward, reward: LatentReward) -> None:
        world_model = TensorDictSequential(
            TensorDictModule(
                _ImaginedStep(forward),
                in_keys=["held_embedding", "action", "cuttable_m", "cuttable_var_m2", "vegetable"],
                out_keys=["held_embedding", "slice_embedding", "end_logits", "cuttable_m", "cuttable_var_m2"],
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
        super().__init__(world_model, device=forward.action_offset.device, batch_size=torch.Size([]))
        self.forward_model, self.reward_model = forward, reward
        d = forward.phi.config.embedding_dim
        self.observation_spec = Composite(
            held_embedding=Unbounded((d,)),
            target_thickness_m=Unbounded((1,)),
            nominal_length_m=Unbounded((1,)),
            target_class=Unbounded((1,)),
            survival=Unbounded((1,)),
            cuttable_m=Unbounded((1,)),
            cuttable_var_m2=Unbounded((1,)),
            vegetable=Unbounded((1,)),
            steps_left=Unbounded((1,)),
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


def latent_state(
    held_embedding: torch.Tensor,
    vegetable: int,
    target_class: int,
    cuttable_m: float,
    cuttable_std_m: float,
    steps_left: int = NUM_SLICE_POOL,
    dim: int | None = None,
) -> TensorDict:
    """The ``LatentSlicingEnv`` state of an observation: z°, the request, ``l``, the estimate of
    what the piece can still give (mean and std, m) and the cuts left before the time limit, on
    the device of ``held_embedding``."""
    kind = VegetableType(int(vegetable))
    d = held_embedding.shape[-1] if dim is None else dim
    on: dict[str, Any] = {
        "device": held_embedding.device
    }  # typed loosely: mypy checks a ** dict against every parameter
    return TensorDict(
        {
            "held_embedding": held_embedding.reshape(d).float(),
            "target_thickness_m": torch.tensor([nominal_thickness_m(kind, int(target_class))], **on),
            "nominal_length_m": torch.tensor([NOMINAL_LENGTH_M[kind]], **on),
            "target_class": torch.tensor([float(target_class)], **on),
            "survival": torch.ones(1, **on),
            "cuttable_m": torch.tensor([float(cuttable_m)], **on),
            "cuttable_var_m2": torch.tensor([float(cuttable_std_m) ** 2], **on),
            "vegetable": torch.tensor([float(int(kind))], **on),
            "steps_left": torch.tensor([float(steps_left)], **on),
            "slice_embedding": torch.zeros(d, **on),
            "end_logits": torch.zeros(2, **on),
            "done": torch.zeros(1, dtype=torch.bool, **on),
            "terminated": torch.zeros(1, dtype=torch.bool, **on),
        },
        batch_size=[],
    )


class FusedWorldModel(nn.Module):
    """``LatentSlicingEnv``'s step on plain tensors, for the planner's inner loop.

    The same computation as ``CorrectedForward`` followed by ``LatentReward``, with two changes
    that only reorder float operations: the reward's linear reader of ẑˢ is folded into phi's
    slice output (``reader(W h + b) = (R W) h + (R b + c)``), so the slice embedding is never
    formed, and the held and folded outputs (and the MLP end logits of ``end_model="mlp"``) share
    one matrix product. The weights are read at construction: build a new one after changing phi
    (the adaptation's offset is read live).
    """

    def __init__(self, forward: CorrectedForward, reward: LatentReward) -> None:
        super().__init__()
        phi, reader = forward.phi, reward.reader
        self.forward_model, self.reward = forward, reward
        d = phi.config.embedding_dim
        linears = [m for m in phi.trunk if isinstance(m, nn.Linear)]
        with torch.no_grad():
            folded_w = reader.weight @ phi.slice_out.weight
            folded_b = reader.weight @ phi.slice_out.bias + reader.bias
            weights, biases = [phi.held_out.weight, folded_w], [phi.held_out.bias, folded_b]
            if phi.end_out is not None:
                weights.append(phi.end_out.weight)
                biases.append(phi.end_out.bias)
            out_w, out_b = torch.cat(weights), torch.cat(biases)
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
    def forward(
        self, state: TensorDictBase, actions: torch.Tensor, terminal_value: bool = False, discount: float = 1.0
    ) -> torch.Tensor:
        """Returns ``[N]`` of action sequences ``[N, H, 1]`` from one state (rewards after a predicted
        STOP ignored, step ``t``'s weighted by ``discount ** t``); with ``terminal_value``, plus the
        rest's worth beyond the horizon (``LatentReward.terminal_value`` of what is left after the H
        cuts, over the steps left), weighted by the chance the imagined episode still runs then and
        by ``discount ** H``."""
        phi = self.forward_model.phi
        residual = phi.config.residual_held
        n, h = actions.shape[:2]
        held = state["held_embedding"].expand(n, -1)
        corrected = (actions + self.forward_model.action_offset).reshape(n * h, 1)
        features = phi.action_features(corrected)
        pre = torch.addmm(self.first_b, features, self.first_action_t).view(n, h, -1)
        d, k = self.dim, self.read_dim
        reads, ends = [], []
        for t in range(h):
            x = torch.addmm(pre[:, t], held, self.first_held_t).relu_()
            for w_t, b in self.layers_t:
                x = torch.addmm(b, x, w_t).relu_()
            out = torch.addmm(self.out_b, x, self.out_t)
            held = held + out[:, :d] if residual else out[:, :d]
            reads.append(out[:, d : d + k])
            if phi.end_out is not None:
                ends.append(out[:, d + k :])
        # What is left before each step (step-major, [H * N, 1], like the reads): the cuts' expected
        # thicknesses come off the estimate and their variances add up. They do not depend on z.
        vegetable = state["vegetable"].reshape(1).long().expand(n * h)
        cut = phi.expected_cut_m(corrected, vegetable).view(n, h)
        cut_var = phi.cut_variance_m2(vegetable[:1], cut.dtype).reshape(())
        taken = torch.cumsum(cut, dim=1)
        cuttable0 = state["cuttable_m"].reshape(()).to(cut.dtype)
        before = (cuttable0 - (taken - cut)).T.reshape(n * h, 1)
        steps = torch.arange(h, dtype=cut.dtype, device=cut.device).view(h, 1).expand(h, n).reshape(n * h, 1)
        variance = state["cuttable_var_m2"].reshape(()).to(cut.dtype) + steps * cut_var
        step_major = corrected.view(n, h).T.reshape(n * h, 1)
        if phi.end_out is None:
            ends = [phi.end_logits_of(before, variance, step_major, vegetable)]
        request = [state[key].expand(n * h, 1) for key in ("target_thickness_m", "nominal_length_m", "target_class")]
        read = torch.cat(reads)
        if self.reward.objective == "cut_reward":  # the cut model's thickness, as the read's log relative thickness
            nominal = state["nominal_length_m"].reshape(()).to(cut.dtype)
            expected = cut.T.reshape(n * h, 1).clamp_min(ACTION_LOW_M)
            read = torch.cat([torch.log(expected / nominal).to(read.dtype), read[:, 1:]], dim=1)
        reward, go_on, done = self.reward.step(read, torch.cat(ends), *request)
        reward, go_on, done = reward.view(h, n).T, go_on.view(h, n).T, done.view(h, n).T.long()
        # Survival before each step (1, then the running product), as the env's "survival" state.
        survival = torch.cat([state["survival"].expand(n, 1), go_on[:, :-1]], dim=1).cumprod(dim=1)
        after_done = done.cumsum(1) > done
        weighted = survival * reward
        if discount != 1.0:
            weighted = weighted * discount ** torch.arange(h, dtype=weighted.dtype, device=weighted.device)
        returns = torch.where(after_done, torch.zeros_like(reward), weighted).sum(1)
        if terminal_value:
            alive = survival[:, -1] * go_on[:, -1] * discount**h
            left = (state["steps_left"].reshape(()) - h).clamp_min(0.0).expand(n)
            target = state["target_thickness_m"].reshape(()).expand(n)
            returns = returns + alive * self.reward.terminal_value(cuttable0 - taken[:, -1], left, target)
        return returns
