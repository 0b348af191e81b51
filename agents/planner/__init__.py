"""The latent CEM planner (paper V): plan the next cut in the embedding space, every step.

The package's modules, each importing only those above it in this list:

* ``config``: ``PlannerConfig``, the planner's and the adaptation's settings;
* ``world_model``: phi and the latent reward as a TorchRL env (``LatentSlicingEnv``) and as the
  fused rollout on plain tensors (``FusedWorldModel``), phi's adaptation offset
  (``CorrectedForward``) and an observation's latent state (``latent_state``);
* ``cem``: ``LatentCEMPlanner``, TorchRL's CEM with a warm start, a minimum std and seeded draws;
* ``agent``: ``LatentCEMAgent`` (perception, adaptation, planning: ``act(obs) -> action``) and
  ``LatentCEMPolicy`` (the agent as a TorchRL policy);
* ``benchmark``: ``LatentCEMBenchmarkAgent`` (the pipeline trained within a budget, the shared
  pipeline cache and its lock) and ``make_benchmark_agent``, the registry's factory.
"""

from agents.planner.agent import LatentCEMAgent, LatentCEMPolicy
from agents.planner.benchmark import LatentCEMBenchmarkAgent, make_benchmark_agent
from agents.planner.cem import LatentCEMPlanner
from agents.planner.config import ADAPTATION_PRIOR_STD, ADAPTATION_THICKNESS_STD, PlannerConfig
from agents.planner.world_model import CorrectedForward, FusedWorldModel, LatentSlicingEnv, latent_state

__all__ = [
    "ADAPTATION_PRIOR_STD",
    "ADAPTATION_THICKNESS_STD",
    "CorrectedForward",
    "FusedWorldModel",
    "LatentCEMAgent",
    "LatentCEMBenchmarkAgent",
    "LatentCEMPlanner",
    "LatentCEMPolicy",
    "LatentSlicingEnv",
    "PlannerConfig",
    "latent_state",
    "make_benchmark_agent",
]
