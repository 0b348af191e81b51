"""Agent name -> factory and capabilities: the one place where the benchmark learns which agents exist.

The benchmark (``slice-bench run``) builds every agent through :func:`make_agent` from its name. An
agent is anything that follows :class:`BenchmarkAgent`: it trains itself on envs the benchmark
makes for it (within a budget of env steps) and then acts, one command per step, on the evaluation
episodes. Adding an agent is one :func:`register` call at the bottom of this module::

    register(
        AgentSpec(
            name="latent_cem",
            factory="agents.planner.benchmark:make_benchmark_agent",   # imported only when the agent runs
            description="latent CEM planner over the learned forward model (paper V)",
            kind="model-based",
            trains=True,
        )
    )

The factory is called as ``factory(env_id=..., overrides={...}, **spec.kwargs)`` and returns a
:class:`BenchmarkAgent`; it checks every setting then, before any training, and raises
``ValueError`` naming an unknown or invalid one (:func:`check_settings` relies on it). Factories
are named by ``"module:attribute"`` strings so that the registry imports nothing heavy
(``slice-bench --help`` stays fast) and a job that crosses process boundaries (a process pool, a
Ray cluster) carries only the agent's name.

What the harness treats differently between agents is a field of :class:`AgentSpec`, never a
name: whether it trains, whether it reads the privileged state (and what it reads beyond the
observation, ``privileged``), whether it is a reference of the normalised score, whether its jobs share a training, and what its jobs roughly cost.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

EnvFactory = Callable[[], gym.Env]
"""Makes a fresh benchmark env (raw action units: metres); the caller seeds it with ``reset(seed=...)``."""


@dataclass(frozen=True)
class TrainReport:
    """What an agent's training used and measured."""

    env_steps: int
    """Env steps the agent interacted for (data collection included); at most the budget."""
    wall_time_s: float
    """Seconds spent in training (env steps, updates, anything else the agent did before evaluation)."""
    details: Mapping[str, Any] = field(default_factory=dict)
    """Agent-specific figures (updates, episodes, losses...), recorded with the results."""


@runtime_checkable
class BenchmarkAgent(Protocol):
    """What the benchmark needs from an agent.

    The benchmark calls, in order: :meth:`hyperparameters` (recorded), :meth:`train` once (a
    reference policy returns ``TrainReport(0, ...)``), :meth:`wrap_eval_env` once on the evaluation
    env, then per evaluation episode :meth:`reset` and :meth:`act` until the episode ends, and
    finally :meth:`close`. Evaluation must be deterministic given the env's seed (``act`` picks the
    policy's mode, not a sample).

    An agent whose spec names a ``shared_training`` group also has ``use_cache(folder)``, which the
    benchmark calls before :meth:`train` with a folder that every job of the run shares: what it
    keeps there must depend only on the settings and seed that made it (``latent_cem`` keeps its
    trained models there, keyed by their configuration).
    """

    def hyperparameters(self) -> dict[str, Any]:
        """Every setting that decides the agent's behaviour, JSON-ready (recorded with the results)."""
        ...

    def train(self, make_env: EnvFactory, budget_env_steps: int, seed: int) -> TrainReport:
        """Trains within ``budget_env_steps`` env steps on envs from ``make_env``, seeded from ``seed``."""
        ...

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
        """The evaluation env as the agent acts on it (its training wrappers; identity for most references)."""
        ...

    def reset(self, seed: int) -> None:
        """Called at the start of each evaluation episode with that episode's seed."""
        ...

    def act(self, obs: Any) -> np.ndarray:
        """The action for ``obs``, in the wrapped evaluation env's action space."""
        ...

    def close(self) -> None:
        """Frees what the agent holds (models, envs)."""
        ...


AgentKind = Literal["reference", "model-free", "model-based"]
ScoreReference = Literal["floor", "ceiling"]


@dataclass(frozen=True)
class AgentSpec:
    """One registered agent."""

    name: str
    """The name used on the command line (``--agents NAME``) and in the leaderboard."""
    factory: str
    """``"module:attribute"`` of the callable ``factory(env_id=..., overrides=..., **kwargs) -> BenchmarkAgent``."""
    description: str
    """One line for ``slice-bench run --list-agents`` and the HTML page."""
    kind: AgentKind
    """``reference`` (a yardstick: scripted, or a sweep within the budget such as ``target_only``),
    ``model-free`` or ``model-based`` (learned)."""
    trains: bool
    """False for policies with nothing to learn: they run once per seed at budget 0, whatever ``--budgets`` says."""
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Fixed keyword arguments of the factory (e.g. the SB3 algorithm's name)."""
    privileged_state: bool = False
    """The agent reads ``obs["state"]`` (the vegetable, the knife's bias...): its envs are made with
    ``privileged_state=True``. Only reference policies may; learned agents see pixels and target."""
    privileged: str = ""
    """What the policy reads beyond the observation (pixels and target), in words, or ``""`` for
    nothing: shown by ``slice-bench run --list-agents``, carried into each leaderboard entry and
    marked on the page and in the README's table (``naive†``). Required where ``privileged_state``
    is set; only reference policies may have it."""
    cost_hint_s_per_step: float = 0.01
    """Rough seconds per training env step on one core, used only to start the longest jobs first."""
    eval_cost_s_per_episode: float = 0.08
    """Rough seconds per evaluation episode on one core (with ``cost_hint_s_per_step``: scheduling only)."""
    score_reference: ScoreReference | None = None
    """``floor`` or ``ceiling``: the normalised score is ``(R - floor) / (ceiling - floor)``, with the
    mean returns of the floor agent (score 0) and the ceiling agent (score 1) on the same env."""
    shared_training: str | None = None
    """A training group: the jobs of one env and seed of agents in the same group may share one
    training (``use_cache``: one job trains, the others wait on its lock, then reuse it), so the
    benchmark does not start them side by side while another job could run."""
    default: bool = True
    """In the default agent set (what a run without ``--agents`` runs); False: an ablation, registered
    and run by name (``--agents NAME``), with the reason in its ``description``."""

    def __post_init__(self) -> None:
        if ":" not in self.factory:
            raise ValueError(f"AgentSpec.factory must be 'module:attribute', got {self.factory!r}")
        if self.kind not in ("reference", "model-free", "model-based"):
            raise ValueError(f"AgentSpec.kind must be reference, model-free or model-based, got {self.kind!r}")
        if self.privileged_state and self.kind != "reference":
            raise ValueError(f"agent {self.name!r}: only reference policies may read the privileged state")
        if self.privileged and self.kind != "reference":
            raise ValueError(f"agent {self.name!r}: only reference policies may read more than the observation")
        if self.privileged_state and not self.privileged.strip():
            raise ValueError(
                f"agent {self.name!r} reads the privileged state: say what it reads in AgentSpec.privileged"
            )
        if self.score_reference not in (None, "floor", "ceiling"):
            raise ValueError(f"agent {self.name!r}: score_reference must be floor, ceiling or None")
        if self.score_reference is not None and self.trains:
            raise ValueError(f"agent {self.name!r}: a reference of the score has nothing to train")


class UnknownAgentError(KeyError):
    """An agent name that is not registered; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


_REGISTRY: dict[str, AgentSpec] = {}


def register(spec: AgentSpec, *, replace: bool = False) -> AgentSpec:
    """Adds an agent to the registry.

    Args:
        spec: the agent.
        replace: allow replacing an agent of the same name (otherwise that is an error).

    Returns:
        ``spec``.

    Raises:
        ValueError: the name is taken and ``replace`` is False.
    """
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"an agent named {spec.name!r} is already registered; pass replace=True to replace it")
    _REGISTRY[spec.name] = spec
    return spec


def agent_names() -> tuple[str, ...]:
    """Registered names, in registration order (references first, then the learned agents)."""
    return tuple(_REGISTRY)


def default_agent_names() -> tuple[str, ...]:
    """The default agent set: the registered agents without the ablations (``AgentSpec.default``)."""
    return tuple(name for name, spec in _REGISTRY.items() if spec.default)


def get_spec(name: str) -> AgentSpec:
    """The spec of a registered agent.

    Raises:
        UnknownAgentError: ``name`` is not registered (the message lists the known names).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(_REGISTRY)
        raise UnknownAgentError(f"unknown agent {name!r}; known agents: {known}") from None


def resolve_factory(spec: AgentSpec) -> Callable[..., BenchmarkAgent]:
    """Imports ``spec.factory``.

    Raises:
        ImportError: the module or attribute does not exist (the message names the agent).
    """
    module_name, _, attribute = spec.factory.partition(":")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise ImportError(f"agent {spec.name!r}: {module_name} has no attribute {attribute!r}") from None


def make_agent(name: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> BenchmarkAgent:
    """Builds a registered agent for ``env_id``.

    Args:
        name: registered agent name.
        env_id: the env it will be trained and evaluated on (picks its hyperparameters).
        overrides: hyperparameters replacing the agent's defaults (keys as in its YAML file).

    Returns:
        The agent.

    Raises:
        UnknownAgentError: ``name`` is not registered.
    """
    spec = get_spec(name)
    return resolve_factory(spec)(env_id=env_id, overrides=dict(overrides or {}), **dict(spec.kwargs))


def check_settings(name: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> None:
    """Checks an agent's settings for ``env_id`` without training it: builds the agent, then closes it.

    Raises:
        UnknownAgentError: ``name`` is not registered.
        ValueError: an unknown setting (the message names the known ones) or an invalid value.
    """
    make_agent(name, env_id, overrides).close()


def score_references() -> dict[ScoreReference, str]:
    """The registered agents that anchor the normalised score, by role (``floor``, ``ceiling``)."""
    return {spec.score_reference: spec.name for spec in _REGISTRY.values() if spec.score_reference is not None}


# ------------------------------------------------------------------------------- the agents
register(
    AgentSpec(
        name="random",
        factory="agents.references:make_benchmark_agent",
        kwargs={"policy": "random"},
        description="uniform commands over the action range (normalised score 0)",
        kind="reference",
        trains=False,
        cost_hint_s_per_step=0.0,
        score_reference="floor",
    )
)
register(
    AgentSpec(
        name="naive",
        factory="agents.references:make_benchmark_agent",
        kwargs={"policy": "naive"},
        description="knows the vegetable, not the knife's bias: commands the target's nominal thickness",
        kind="reference",
        trains=False,
        privileged_state=True,
        privileged="the vegetable and the exact remaining length (privileged state)",
        cost_hint_s_per_step=0.0,
    )
)
register(
    AgentSpec(
        name="oracle",
        factory="agents.references:make_benchmark_agent",
        kwargs={"policy": "oracle"},
        description="plans on the true simulator from its state (snapshot/restore lookahead), its tries meeting "
        "no tracking noise (the expected cut), not the next cut's: the upper bound (normalised score 1)",
        kind="reference",
        trains=False,
        privileged_state=True,
        privileged="the simulator's state (it tries commands on the true simulator, then restores it)",
        cost_hint_s_per_step=0.0,
        eval_cost_s_per_episode=0.72,  # a lookahead of the simulator at every step
        score_reference="ceiling",
    )
)
# What foresight would buy: the oracle whose tries meet the env's own next draw of the tracking
# noise. No policy can know it, so it is neither in the default set nor a normaliser.
register(
    AgentSpec(
        name="oracle_clairvoyant",
        factory="agents.references:make_benchmark_agent",
        kwargs={"policy": "oracle_clairvoyant"},
        description="the oracle whose tries meet the very tracking noise the real cut will meet (it foresees "
        "the next cut): what foresight would buy; not in the default set, not a normaliser",
        kind="reference",
        trains=False,
        privileged_state=True,
        privileged="the simulator's state and its random generator: each try meets the next cut's own noise",
        cost_hint_s_per_step=0.0,
        eval_cost_s_per_episode=0.72,
        default=False,
    )
)
# The floor a learned agent must beat: it reads the target class only, so beating it needs the image.
# It trains (a sweep of constant commands on the job's env, within the budget), hence budgets > 0.
register(
    AgentSpec(
        name="target_only",
        factory="agents.target_only:make_benchmark_agent",
        description="reads the target class only: per class, the best constant thickness of a sweep within the budget",
        kind="reference",
        trains=True,
        cost_hint_s_per_step=1 / 150,  # the env alone: no learning
    )
)
# SB3 model-free baselines; hyperparameters in agents/hyperparams/<algo>.yml. The cost hints are
# the inverse of their training speeds on SliceVegetable-v0 (see the YAML files).
for _algo, _cost, _description in (
    ("ppo", 1 / 93, "Stable-Baselines3 PPO, MultiInputPolicy (CNN on the pixels)"),
    ("a2c", 1 / 187, "Stable-Baselines3 A2C, MultiInputPolicy (CNN on the pixels)"),
    ("sac", 1 / 24, "Stable-Baselines3 SAC, MultiInputPolicy (CNN on the pixels), CPU-budget settings"),
    ("td3", 1 / 42, "Stable-Baselines3 TD3, MultiInputPolicy (CNN on the pixels), CPU-budget settings"),
    ("ddpg", 1 / 25, "Stable-Baselines3 DDPG, MultiInputPolicy (CNN on the pixels), CPU-budget settings"),
):
    register(
        AgentSpec(
            name=_algo,
            factory="agents.sb3:make_benchmark_agent",
            kwargs={"algo": _algo},
            description=_description,
            kind="model-free",
            trains=True,
            cost_hint_s_per_step=_cost,
        )
    )
# The paper's method: it collects its dataset within the budget (each cut one env step) and trains
# the detector, psi and phi on it before planning (agents.planner, agents.pipeline).
for _name, _adaptive, _description in (
    (
        "latent_cem",
        False,
        "latent CEM planner over the learned forward model (paper V), trained on a dataset it collects",
    ),
    (
        "latent_cem_adaptive",
        True,
        "latent_cem with online adaptation of the forward model during each episode (paper IV.B); an "
        "ablation, not in the default set: every adaptation tried scored below the plain planner",
    ),
):
    register(
        AgentSpec(
            name=_name,
            factory="agents.planner.benchmark:make_benchmark_agent",
            kwargs={"adaptation": _adaptive},
            description=_description,
            kind="model-based",
            trains=True,
            cost_hint_s_per_step=1.0,
            shared_training="latent_pipeline",  # both variants plan with the models of one pipeline
            default=not _adaptive,  # docs/experiments.md: the adaptive planner stays below the plain one
        )
    )
