"""The optional progress hook of long computations: how an agent's training says how far it is.

``slice-bench run`` shows each running job's phase and how far it is (``benchmarks.harness.progress``).
An agent whose ``train`` takes a ``progress`` keyword gets a :data:`Progress` callable there and
calls it now and then; an agent without one still runs (the harness then knows only the
evaluation's progress). The call is cheap (the harness throttles what it sends on), so an agent
may call it at every env step::

    def train(self, make_env, budget_env_steps, seed, progress=None):
        for step in range(budget_env_steps):
            ...
            if progress is not None:
                progress("train", step + 1, budget_env_steps)  # env steps of the budget

The arguments: ``phase`` (:data:`PHASES`: ``collect`` for data collection, ``train`` for learning,
``evaluate`` for the evaluation episodes, which the harness reports itself), ``done`` and ``total``
in ``unit`` (``"env steps"`` by default; ``"episodes"``, ``"detector epochs"``...: whatever the
phase counts), and ``env_steps``, the env steps used so far when the unit is something else.
"""

from __future__ import annotations

from collections.abc import Callable

Progress = Callable[..., None]
"""``progress(phase, done, total, unit="env steps", env_steps=None)``: see the module docstring."""

PHASES = ("setup", "collect", "train", "evaluate")
"""The phases a job goes through: ``setup`` (building the agent, reported by the harness), ``collect``,
``train`` (the agent's), ``evaluate`` (the harness's)."""

ENV_STEPS = "env steps"
"""The default unit: env steps, counted against the job's budget."""


def callback_of(progress: bool | Progress | None) -> Progress | None:
    """``progress`` if it is a callable, else ``None`` (``True`` / ``False`` ask for a tqdm bar or none)."""
    return progress if callable(progress) else None
