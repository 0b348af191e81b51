"""Named run configurations: ``slice-bench run --preset quick | standard | paper``.

A preset is a :class:`benchmarks.runner.RunConfig`; every flag given next to ``--preset``
replaces that field (``--preset quick --seeds 3``).

* ``quick``: every registered agent trained for real at smoke scale (tiny budgets, 2 seeds), the
  README's main command; its leaderboard and page say that its numbers are smoke-scale.
* ``standard``: the leaderboard to cite: 5 seeds, budgets 2k and 20k env steps, 50 evaluation
  episodes per seed, 128 px env images (the SB3 agents see 64 px). Sized for the 150-minute aim on
  the 2-core development machine by a measured part: one seed of every current agent at 1.5k and
  3k steps (``--preset standard --seeds 1 --budgets 1500 3000``, 2 workers) gave marginal
  training speeds of 93 (PPO), 187 (A2C), 24 (SAC), 42 (TD3) and 25 (DDPG) env steps/s and 1-20 s
  of evaluation per job, which extrapolate to about 127 minutes for the 8 agents registered
  today (5k and 20k would take about 142). The three off-policy agents are 80 % of it; with
  ``train_freq: 8`` (half the gradient steps) SAC runs at 43 steps/s and the whole at about 96
  minutes. The latent agents do not fit beside them: measured with ``--preset standard --agents
  latent_cem latent_cem_adaptive --seeds 2 --budgets 2000`` (2 workers, 1 thread each), a seed's
  pipeline (collection, detector 597 s, psi 599 s, phi 17 s) takes 1244 s of a worker and serves
  that seed's four latent jobs (both agents, both budgets: ``OUT/cache``), whose evaluations take
  32-47 s each. Five seeds add about 59 minutes on 2 workers (without the shared pipeline they
  would add about 3.5 hours), about 186 minutes in all. Within 150: split the seeds over two
  machines (``--first-seed 3 --seeds 2`` on the second; ``slice-bench leaderboard merge``), or
  trade training for time (SB3's ``train_freq: 8`` for the off-policy agents: about 155 minutes;
  a lighter latent pipeline) -- a choice left open.
* ``paper``: the paper's pipeline and figures in one command (``benchmarks.paper``): the default
  dataset and an independent collection, detector, psi, phi, and eval-embedding / eval-forward.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from benchmarks.runner import BenchmarkConfigError, RunConfig

QUICK = RunConfig(
    agents=(),
    budgets=(400, 1200),
    seeds=2,
    eval_episodes=20,
    out="runs/quick",
    # PPO's rollout of 128 steps x 4 envs would leave a 400-step budget no update at all. The latent
    # agents train their three networks for a few epochs on what their budget collects and plan
    # with a smaller CEM (64 candidates, 4 iterations): at the default settings one latent job of
    # the 1200-step budget took 166 s (collection 29 s, detector 56 s, psi 52 s, evaluation 21 s)
    # and the preset 14 minutes. phi learns from psi's embeddings of the simulator's boxes: a
    # detector trained this little finds no held piece at all for some seeds, which leaves phi
    # nothing to learn from.
    overrides=(
        "ppo.n_steps=32",
        *(
            f"{agent}.{key}"
            for agent in ("latent_cem", "latent_cem_adaptive")
            for key in (
                "detector.epochs=2",
                "embedding.epochs=3",
                "forward.epochs=6",
                "forward.horizon_every=2",
                "forward.full_sequence_epochs=2",
                "forward.boxes=simulator",
                "candidates=64",
                "elites=8",
                "iterations=4",
            )
        ),
    ),
    preset="quick",
    scale="smoke",
)
STANDARD = RunConfig(
    agents=(),
    budgets=(2000, 20000),
    seeds=5,
    eval_episodes=50,
    out="runs/standard",
    preset="standard",
    scale="standard",
)
PRESETS: dict[str, RunConfig | None] = {"quick": QUICK, "standard": STANDARD, "paper": None}
"""``paper`` is not a run of agents x seeds: ``slice-bench run --preset paper`` runs the paper's
pipeline and figures (``benchmarks.paper``) instead."""
PAPER_NOT_A_RUN = (
    "the paper preset runs the paper's pipeline (benchmarks.paper), not a RunConfig: "
    "use `slice-bench run --preset paper [--out DIR]`"
)


class PresetNotARunError(BenchmarkConfigError):
    """A preset that is not a run of agents x seeds (``paper``)."""


def resolve(preset: str | None, overrides: dict[str, Any]) -> RunConfig:
    """The configuration of ``preset`` with the given fields replaced.

    Args:
        preset: a name of :data:`PRESETS`, or ``None`` for ``RunConfig()``'s defaults.
        overrides: field values that replace the preset's.

    Raises:
        BenchmarkConfigError: an unknown preset (the message lists them).
        PresetNotARunError: ``paper``, which is a pipeline, not a RunConfig.
    """
    if preset is None:
        base = RunConfig()
    elif preset not in PRESETS:
        raise BenchmarkConfigError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    elif PRESETS[preset] is None:
        raise PresetNotARunError(PAPER_NOT_A_RUN)
    else:
        base = PRESETS[preset]  # type: ignore[assignment]
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as err:
        raise BenchmarkConfigError(f"invalid run option: {err}") from None
