"""Named run configurations: ``slice-bench run --preset quick | standard | paper``.

A preset is a :class:`benchmarks.harness.spec.RunConfig`; what the command line gives replaces
its fields (``--preset quick --seeds 3``) and merges into its agents' settings (``--preset quick
--set ppo.n_steps=16`` keeps the preset's other settings).

* ``quick``: every registered agent (the ablations too) trained for real at smoke scale (tiny budgets, 2 seeds), the
  README's main command; its leaderboard and page say that its numbers are smoke-scale. PPO's
  rollout is shortened (128 steps x 4 envs would leave a 400-step budget no update at all); the
  latent agents train their three networks for a few epochs on what their budget collects, phi on
  the simulator's boxes (a detector trained this little may find no held piece, which would leave
  phi nothing to learn from), and plan with a smaller CEM.
* ``standard``: the leaderboard to cite: the default agent set, 5 seeds, budgets 2k, 5k and 20k env steps (PPO and A2C
  also 100k, DDPG and TD3 also 50k: the long model-free curve; one training serves the smaller
  budgets whose settings it shares on the way: PPO and A2C all three, DDPG and TD3 the 20k), 50
  evaluation episodes per seed, 128 px env images (the SB3 agents see 64 px), written to
  ``results/standard`` (the committed leaderboard, made in chunks of seeds: ``--first-seed K
  --seeds N``).
* ``paper``: the paper's pipeline and figures in one command (``benchmarks.cli.paper``): the default
  dataset and an independent collection, detector, psi, phi, and eval-embedding / eval-forward.
"""

from __future__ import annotations

from typing import Any

from agents.registry import agent_names
from benchmarks.harness.spec import BenchmarkConfigError, RunConfig

_QUICK_LATENT: dict[str, Any] = {
    "detector": {"epochs": 2},
    "embedding": {"epochs": 3},
    "length": {"epochs": 20},
    "forward": {"epochs": 6, "horizon_every": 2, "full_sequence_epochs": 2, "boxes": "simulator"},
    "candidates": 64,
    "elites": 8,
    "iterations": 4,
}
QUICK = RunConfig(
    agents=agent_names(),
    budgets=(400, 1200),
    seeds=2,
    eval_episodes=20,
    out="runs/quick",
    overrides={
        "ppo": {"n_steps": 32},
        "latent_cem": _QUICK_LATENT,
        "latent_cem_adaptive": _QUICK_LATENT,
        # the loop's rounds at smoke scale: a cheaper CEM while collecting, a few epochs a refit
        "latent_cem_loop": {**_QUICK_LATENT, "loop": {"candidates": 32, "iterations": 2, "refit_epochs": 3}},
    },
    preset="quick",
    scale="smoke",
)
STANDARD = RunConfig(
    agents=(),
    budgets=(2000, 5000, 20000),
    extra_budgets=("ppo=100000", "a2c=100000", "ddpg=50000", "td3=50000"),
    seeds=5,
    eval_episodes=50,
    out="results/standard",
    preset="standard",
    scale="standard",
)
PRESETS: dict[str, RunConfig | None] = {"quick": QUICK, "standard": STANDARD, "paper": None}
"""``paper`` is not a run of agents x seeds: ``slice-bench run --preset paper`` runs the paper's
pipeline and figures (``benchmarks.cli.paper``) instead."""
PAPER_NOT_A_RUN = (
    "the paper preset runs the paper's pipeline and figures (benchmarks.cli.paper.run_paper), not a RunConfig"
)


class PresetNotARunError(BenchmarkConfigError):
    """A preset that is not a run of agents x seeds (``paper``)."""


def preset_config(preset: str | None) -> RunConfig:
    """The configuration of ``preset`` (``None``: ``RunConfig()``'s defaults).

    Raises:
        BenchmarkConfigError: an unknown preset (the message lists them).
        PresetNotARunError: ``paper``, which is a pipeline, not a RunConfig.
    """
    if preset is None:
        return RunConfig()
    if preset not in PRESETS:
        raise BenchmarkConfigError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    config = PRESETS[preset]
    if config is None:
        raise PresetNotARunError(PAPER_NOT_A_RUN, setting="preset")
    return config
