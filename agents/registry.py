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

Outside agents (your own, in your own package) need no change here: wherever the benchmark takes an
agent's name, it also takes

* ``module:attribute`` (``NAME=module:attribute`` to name it): a factory as above, or an
  :class:`AgentSpec` (to say its kind, whether it trains, its description); the name is the
  spec's, else NAME, else the module's last part (``my_agent`` for ``my_agent:make_agent``);
* the name of an entry point in the group :data:`ENTRY_POINT_GROUP` that an installed package
  declares (``[project.entry-points."slice_bench.agents"] myagent = "mypkg.agents:make_agent"`` in
  its ``pyproject.toml``), pointing at the same.

Such an agent's spec records where it came from (:attr:`AgentSpec.origin`: the factory, the entry
point, the distribution and its version, a hash of the factory's module), and its jobs' identity
covers it. The factory is called with the keywords it accepts of ``env_id`` and ``overrides``, and
what it returns must have every method of :class:`BenchmarkAgent` (:func:`make_agent` checks).
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import inspect
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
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
        """Trains within ``budget_env_steps`` env steps on envs from ``make_env``, seeded from ``seed``.

        It may also take a ``progress`` keyword: the harness then passes an ``agents.progress.Progress``
        callable, which the agent calls to say how far it is (shown live by ``slice-bench run``); and a
        ``device`` keyword: the harness then passes the ``torch.device`` the job resolved
        (``RunConfig.device``, ``agents.devices``), where the agent should train and act."""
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


AGENT_METHODS = ("hyperparameters", "train", "wrap_eval_env", "reset", "act", "close")
"""The methods of :class:`BenchmarkAgent` (what :func:`make_agent` checks a built agent for)."""
ENTRY_POINT_GROUP = "slice_bench.agents"
"""The entry-point group through which an installed package declares agents by name (module docstring)."""
AGENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""What an agent's name may be: it names its job files (``<agent>__<env>__b<budget>__s<seed>.json``)."""
ORIGIN_IDENTITY = ("factory", "entry_point", "distribution", "version", "module_sha256", "trained_by_harness")
"""The entries of :attr:`AgentSpec.origin` that decide a job's result (its fingerprint covers them); the
others (``ref``, ``kind``, ``description``, ``privileged``) say how to load it and what it is."""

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
    origin: Mapping[str, Any] | None = None
    """``None`` for the agents registered here; for an outside agent (set by :func:`get_spec`): ``ref``
    (what loads it again, in a worker), ``factory`` (the ``module:attribute`` named), ``entry_point``,
    ``distribution`` and ``version`` (the installed package that provides it, or ``None``),
    ``module_sha256`` (of the factory's module file), ``kind``, ``description``, ``privileged``,
    ``trained_by_harness``."""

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


class AgentLoadError(ImportError):
    """An outside agent that cannot be loaded (its module does not import, the attribute is missing or
    is neither a factory nor an ``AgentSpec``); the message names the agent and what is wrong."""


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


def installed_agents() -> dict[str, importlib.metadata.EntryPoint]:
    """The entry points of :data:`ENTRY_POINT_GROUP` that installed packages declare, by name (nothing
    is imported; a name that a registered agent has is left out: the registered one wins)."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for entry_point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if entry_point.name not in _REGISTRY:
            found.setdefault(entry_point.name, entry_point)
    return found


def is_outside(name: str) -> bool:
    """Whether ``name`` is an outside agent: ``[NAME=]module:attribute``, or an installed entry point's name."""
    return name not in _REGISTRY and (":" in name or name in installed_agents())


def get_spec(name: str) -> AgentSpec:
    """The spec of a registered agent, or of an outside one (module docstring).

    Args:
        name: a registered name, ``[NAME=]module:attribute``, or the name of an installed entry point.

    Raises:
        UnknownAgentError: none of these (the message lists the known names).
        AgentLoadError: an outside agent that cannot be loaded (the message says why).
        ValueError: an outside agent's name that is not a valid name, or that a registered agent has.
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    if is_outside(name):
        return _outside_spec(name)
    known = ", ".join(_REGISTRY)
    installed = ", ".join(installed_agents())
    raise UnknownAgentError(
        f"unknown agent {name!r}; known agents: {known}"
        + (f"; installed (entry points): {installed}" if installed else "")
        + f"; or your own as module:attribute of its factory (NAME=module:attribute to name it), or declared "
        f"by an installed package in the {ENTRY_POINT_GROUP!r} entry-point group"
    ) from None


def split_reference(text: str) -> tuple[str | None, str]:
    """``NAME=module:attribute`` as ``(NAME, "module:attribute")`` (``NAME`` ``None`` when not given).

    Raises:
        ValueError: not ``module:attribute``, or a NAME that is not a valid agent name (:data:`AGENT_NAME`).
    """
    name: str | None
    name, sep, target = text.partition("=")
    if not sep:
        name, target = None, text
    module_name, _, attribute = target.partition(":")
    if not module_name or not attribute.isidentifier():
        raise ValueError(f"{text!r}: write an outside agent as module:attribute (NAME=module:attribute to name it)")
    if name is not None and not AGENT_NAME.fullmatch(name):
        raise ValueError(f"{text!r}: an agent's name takes letters, digits, '_', '.' and '-' (it names files)")
    return name, target


@functools.cache
def _distributions() -> Mapping[str, list[str]]:
    return importlib.metadata.packages_distributions()


def _distribution_of(module_name: str) -> tuple[str | None, str | None]:
    """The installed distribution that provides ``module_name``, and its version (``None`` when none does)."""
    names = _distributions().get(module_name.partition(".")[0], [])
    if not names:
        return None, None
    try:
        return names[0], importlib.metadata.version(names[0])
    except importlib.metadata.PackageNotFoundError:
        return names[0], None


def _module_sha256(module: Any) -> str | None:
    path = getattr(module, "__file__", None)
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except OSError:
        return None


def module_fingerprint(module_name: str) -> tuple[str | None, str | None, str | None]:
    """``(distribution, version, sha256 of the module's file)`` of an imported or importable module;
    ``None`` for what is unknown (a module of no installed distribution, a module without a file)."""
    if not module_name:
        return None, None, None
    distribution, version = _distribution_of(module_name)
    try:
        module = importlib.import_module(module_name)
    except Exception:  # only a fingerprint: a module that does not import has none
        return distribution, version, None
    return distribution, version, _module_sha256(module)


def _import_target(label: str, target: str) -> Any:
    """``module:attribute`` imported; ``label`` names the agent in the messages."""
    module_name, _, attribute = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # a broken module raises anything; the message says what
        raise AgentLoadError(
            f"agent {label}: cannot import module {module_name!r} ({type(err).__name__}: {err})"
        ) from err
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise AgentLoadError(f"agent {label}: module {module_name!r} has no attribute {attribute!r}") from None


def _default_name(target: str) -> str:
    """The name of an outside factory named without NAME=: its module's last part."""
    return target.partition(":")[0].rpartition(".")[2]


def _outside_spec(text: str) -> AgentSpec:
    """The spec of an outside agent (``[NAME=]module:attribute`` or an entry point's name), with its origin."""
    installed = installed_agents()
    entry_point = installed.get(text) if ":" not in text else None
    if entry_point is not None:
        name, target = entry_point.name, entry_point.value
        split_reference(target)  # the entry point's value must be module:attribute too
    else:
        name, target = split_reference(text)
    return _load_outside(name, target, entry_point.name if entry_point is not None else None)


@functools.cache
def _load_outside(name: str | None, target: str, entry_point: str | None) -> AgentSpec:
    label = f"{name or _default_name(target)!r} ({target})"
    obj = _import_target(label, target)
    if isinstance(obj, AgentSpec):
        spec = obj if name is None else replace(obj, name=name)
    elif callable(obj):
        spec = AgentSpec(
            name=name or _default_name(target),
            factory=target,
            description=f"outside agent {target}",
            kind="model-free",
            trains=True,
        )
    else:
        raise AgentLoadError(
            f"agent {label}: {target} is a {type(obj).__name__}, neither a factory (a callable returning a "
            "BenchmarkAgent) nor an agents.registry.AgentSpec"
        )
    if not AGENT_NAME.fullmatch(spec.name):
        raise ValueError(f"agent {label}: its name {spec.name!r} is not a valid agent name: name it NAME={target}")
    if spec.name in _REGISTRY:
        raise ValueError(f"agent {label}: {spec.name!r} is the name of a registered agent; name yours: NAME={target}")
    distribution, version, module_sha256 = module_fingerprint(spec.factory.partition(":")[0])
    if entry_point is not None:
        found = next(
            (e for e in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if e.name == entry_point), None
        )
        if found is not None and found.dist is not None:
            distribution, version = found.dist.name, found.dist.version
    origin = {
        "ref": entry_point or f"{spec.name}={target}",
        "factory": target,
        "entry_point": entry_point,
        "distribution": distribution,
        "version": version,
        "module_sha256": module_sha256,
        "kind": spec.kind,
        "description": spec.description,
        "privileged": spec.privileged,
        "trained_by_harness": True,
    }
    return replace(spec, origin=origin)


def placeholder_spec(name: str, error: BaseException) -> AgentSpec:
    """A spec for an outside agent that cannot be loaded, so that its jobs can be listed and recorded as
    failed (with ``error``) while the others run."""
    try:
        given, target = split_reference(name)
    except ValueError:
        given, target = None, f"{name}:?"
    label = given or (name if ":" not in name else _default_name(target))
    if not AGENT_NAME.fullmatch(label):
        label = re.sub(r"[^A-Za-z0-9_.-]", "_", label) or "outside"
    return AgentSpec(
        name=label,
        factory=target,
        description=f"outside agent {target} (cannot be loaded)",
        kind="model-free",
        trains=True,
        origin={"ref": name, "factory": target, "error": f"{type(error).__name__}: {error}"},
    )


def resolve_factory(spec: AgentSpec) -> Callable[..., BenchmarkAgent]:
    """Imports ``spec.factory``.

    Raises:
        ImportError: the module or attribute does not exist (the message names the agent).
    """
    if spec.origin is not None:
        return _import_target(repr(spec.name), spec.factory)
    module_name, _, attribute = spec.factory.partition(":")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise ImportError(f"agent {spec.name!r}: {module_name} has no attribute {attribute!r}") from None


def accepts_keyword(function: Callable[..., Any], name: str) -> bool:
    """Whether ``function`` takes the keyword ``name`` (by name, or through ``**kwargs``)."""
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): assume it does
        return True
    return any(
        p.kind is inspect.Parameter.VAR_KEYWORD
        or (p.name == name and p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY))
        for p in parameters
    )


def make_agent(name: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> BenchmarkAgent:
    """Builds an agent for ``env_id``.

    Args:
        name: registered agent name, or an outside agent (:func:`get_spec`).
        env_id: the env it will be trained and evaluated on (picks its hyperparameters).
        overrides: hyperparameters replacing the agent's defaults (keys as in its YAML file).

    Returns:
        The agent.

    Raises:
        UnknownAgentError: ``name`` is not registered.
        AgentLoadError: an outside agent that cannot be loaded.
        TypeError: the factory returned something that is not a ``BenchmarkAgent`` (the message
            names the methods it lacks), or an outside factory that takes no ``overrides`` got some.
    """
    spec = get_spec(name)
    factory = resolve_factory(spec)
    kwargs: dict[str, Any] = {"env_id": env_id, "overrides": dict(overrides or {}), **dict(spec.kwargs)}
    if spec.origin is not None:  # an outside factory may take fewer keywords
        if overrides and not accepts_keyword(factory, "overrides"):
            raise TypeError(
                f"agent {spec.name!r}: its factory {spec.factory} takes no overrides, got {dict(overrides)}"
            )
        kwargs = {k: v for k, v in kwargs.items() if k in spec.kwargs or accepts_keyword(factory, k)}
    agent = factory(**kwargs)
    missing = [method for method in AGENT_METHODS if not callable(getattr(agent, method, None))]
    if missing:
        raise TypeError(
            f"agent {spec.name!r}: its factory {spec.factory} returned an object of type {type(agent).__name__}, not a "
            f"BenchmarkAgent: it has no {', '.join(missing)} (agents.registry.BenchmarkAgent lists what an agent needs)"
        )
    return agent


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
LOOP_ON: Mapping[str, Any] = {"rounds": 5, "round_growth": 2.0}
"""``latent_cem_loop``'s loop: round 0 on half the budget, then up to 5 rounds of act-record-refit,
each twice the env steps of the one before (``agents.planner.loop.LoopConfig``)."""
for _name, _kwargs, _default, _description in (
    (
        "latent_cem",
        {},
        True,
        "latent CEM planner over the learned forward model (paper V), trained on a dataset it collects",
    ),
    (
        "latent_cem_adaptive",
        {"adaptation": True},
        False,  # docs/experiments.md: the adaptive planner stays below the plain one
        "latent_cem with online adaptation of the forward model during each episode (paper IV.B); an "
        "ablation, not in the default set: every adaptation tried scored below the plain planner",
    ),
    (
        "latent_cem_loop",
        {"loop": LOOP_ON},
        False,  # the loop's default is latent_cem's; this runs the other side of the comparison, by name
        "latent_cem with the model-based loop on (round 0 on half the budget, then rounds that act, record "
        "and refit phi); an ablation run beside latent_cem, paired by episode, to decide the loop's default",
    ),
):
    register(
        AgentSpec(
            name=_name,
            factory="agents.planner.benchmark:make_benchmark_agent",
            kwargs={**_kwargs, "name": _name},
            description=_description,
            kind="model-based",
            trains=True,
            cost_hint_s_per_step=1.0,
            shared_training="latent_pipeline",  # the variants plan with the models of one pipeline where they can
            default=_default,
        )
    )
