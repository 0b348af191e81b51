"""Shared fixtures: one torch thread per test process, and the environment tests' helpers (``tests/test_env_*.py``)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the environments, selects the GL backend)


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """The suite runs as two pytest-xdist workers on two cores: a second torch thread per worker
    only oversubscribes them (a tiny model's training step took 27 ms with two, 11 ms with one)."""
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture
def make_env() -> Iterator[Callable[..., gym.Env]]:
    """``make_env(env_id="SliceVegetable-v0", **kwargs)``: ``gymnasium.make``, closed at teardown."""
    envs: list[gym.Env] = []

    def _make(env_id: str = "SliceVegetable-v0", **kwargs: Any) -> gym.Env:
        env = gym.make(env_id, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def _assert_same(a: Any, b: Any, path: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict), f"{path}: dict vs {type(b).__name__}"
        assert a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            _assert_same(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{path}: ndarray vs {type(b).__name__}"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        equal_nan = np.issubdtype(a.dtype, np.floating)
        assert np.array_equal(a, b, equal_nan=equal_nan), f"{path}: arrays differ"
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), f"{path}: nan vs {b!r}"
    else:
        assert type(a) is type(b), f"{path}: {type(a).__name__} vs {type(b).__name__}"
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture
def assert_same() -> Callable[[Any, Any], None]:
    """Bitwise comparison of nested observations/infos (dicts, arrays, scalars); NaN equals NaN."""

    def _check(a: Any, b: Any, path: str = "") -> None:
        _assert_same(a, b, path)

    return _check


@pytest.fixture
def log_uniform_actions() -> Callable[..., np.ndarray]:
    """``log_uniform_actions(seed, n, low=0.004, high=0.08)``: float32 ``(n, 1)`` thickness commands."""

    def _actions(seed: int, n: int, low: float = 0.004, high: float = 0.08) -> np.ndarray:
        rng = np.random.default_rng(seed)
        return np.exp(rng.uniform(np.log(low), np.log(high), size=(n, 1))).astype(np.float32)

    return _actions
