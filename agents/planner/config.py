"""The latent CEM planner's settings (``PlannerConfig``) and the adaptation's fixed noise levels."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from agents.configs import FromDict, require_ints
from agents.forward_model import LatentReward

ADAPTATION_PRIOR_STD = 0.05
"""Standard deviation of the adaptation's prior on the action offset (normalised units; 1.9 mm)."""
ADAPTATION_THICKNESS_STD = 0.06
"""Noise of a thickness read off a slice embedding (natural-log units): the error scale of the
adaptation's ``"thickness"`` signal."""


@dataclass(frozen=True)
class PlannerConfig(FromDict):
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
    """How imagined rollouts run: ``"fused"`` (the world model's modules on plain tensors,
    ``FusedWorldModel``) or ``"torchrl"`` (``LatentSlicingEnv.rollout``, the reference it is
    tested against; much slower); both give the same returns."""
    objective: str = "reward"
    """``"reward"``: the env's reward formula on the thickness read off each predicted slice;
    ``"class_logprob"``: the target class's probability under the slice head. It stays as the
    one objective that needs no thickness estimate (a psi with the linear slice head and no
    thickness head). ``"cut_reward"``: the env's reward formula on the thickness phi's cut model
    expects from the command (``ForwardModel.expected_cut_m``, learned from the collection's cuts)
    in place of the read of ẑˢ, so that the plan's cuts and the value beyond it are scored alike
    (with the estimate's end model ẑ then decides nothing in the plan; fused rollout only)."""
    stop_penalty: float = -1.0
    """Reward of a predicted STOP (the env's ``RewardConfig.stop_penalty``)."""
    discount: float = 0.95
    """Each imagined step's reward (and the rest's worth beyond the horizon) counts ``discount ** t``.
    Below 1 a slice now is worth more than the same slice later: without it a plan is indifferent
    to cutting a worthless sliver first (the rest is worth as much one step later, and the next
    decision plans the same way again), and the agent procrastinates into the time limit."""
    length_filter: bool = True
    """Combine each image's estimate of the cuttable length with the one the last decision predicts
    (its estimate less the expected cut, wider by the cut's spread), each by its inverse variance
    (a Kalman filter on what is left). Late in an episode thin slices stack against the cut face and
    hide it, and the image alone reads the end short; the prediction carries what the earlier,
    clearer images saw."""
    terminal_value: bool = True
    """Add to each imagined rollout what the rest of the piece is worth beyond the horizon: the best
    equal split of the estimated cuttable length left after it, over the cuts left
    (``agents.forward_model.best_split_value``), weighted by the chance the episode still runs.
    Without it a plan shorter than the piece cannot tell a rest that splits well from one that
    leaves a useless sliver."""
    adaptation: bool = False
    """Correct phi online from the observed embeddings (a per-episode action offset)."""
    adaptation_steps: int = 25
    """Gradient steps on the offset after each real step."""
    adaptation_after: int = 1
    """Observed steps before the first fit (1: from the first cut on)."""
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
        require_ints(self, 1, ("horizon", "candidates", "elites", "iterations"))
        require_ints(self, 0, ("adaptation_steps",))
        require_ints(self, 1, ("adaptation_after",))
        if self.elites > self.candidates or self.elites < 2:
            raise ValueError(f"elites must be in [2, candidates], got {self.elites} of {self.candidates}")
        if not (self.init_std > 0 and self.min_std >= 0):
            raise ValueError("init_std must be positive and min_std non-negative")
        if self.rollout not in ("fused", "torchrl"):
            raise ValueError(f"rollout must be 'fused' or 'torchrl', got {self.rollout!r}")
        if self.objective not in LatentReward.OBJECTIVES:
            raise ValueError(f"objective must be one of {LatentReward.OBJECTIVES}, got {self.objective!r}")
        if self.objective == "cut_reward" and self.rollout != "fused":
            raise ValueError("objective 'cut_reward' is computed by the fused rollout only: set rollout='fused'")
        if self.adaptation_signal not in ("embedding", "thickness"):
            raise ValueError(f"adaptation_signal must be 'embedding' or 'thickness', got {self.adaptation_signal!r}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount!r}")
        if not (self.adaptation_lr > 0 and self.adaptation_prior >= 0):
            raise ValueError("adaptation_lr must be positive and adaptation_prior non-negative")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        return asdict(self)
