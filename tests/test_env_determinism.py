"""Determinism of ``SliceVegetable-v0``: seeds fully determine episodes, bit for bit, and returned
observations are fresh arrays."""

from __future__ import annotations

import itertools

import numpy as np

from slice_env import SliceVegetableEnv


def _episode(env, seed: int, actions: np.ndarray, options: dict | None = None, max_steps: int | None = None):
    """Runs one episode; returns (state after reset, [(obs, info)] + [(obs, reward, term, trunc, info, state)])."""
    obs, info = env.reset(seed=seed, options=options)
    state0 = env.unwrapped.get_state()
    steps: list[tuple] = [(obs, info)]
    for k, action in enumerate(actions):
        if max_steps is not None and k >= max_steps:
            break
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs, reward, terminated, truncated, info, env.unwrapped.get_state()))
        if terminated or truncated:
            break
    return state0, steps


def _assert_same_episode(a, b, assert_same) -> None:
    state_a, steps_a = a
    state_b, steps_b = b
    assert np.array_equal(state_a, state_b)
    assert len(steps_a) == len(steps_b)
    for k, (sa, sb) in enumerate(zip(steps_a, steps_b, strict=True)):
        if k == 0:
            assert_same(sa[0], sb[0], "reset obs")
            assert_same(sa[1], sb[1], "reset info")
            continue
        obs_a, rew_a, term_a, trunc_a, info_a, st_a = sa
        obs_b, rew_b, term_b, trunc_b, info_b, st_b = sb
        assert_same(obs_a, obs_b, f"step {k} obs")
        assert rew_a == rew_b and type(rew_a) is type(rew_b), f"step {k} reward"
        assert (term_a, trunc_a) == (term_b, trunc_b), f"step {k} done flags"
        assert_same(info_a, info_b, f"step {k} info")
        assert np.array_equal(st_a, st_b), f"step {k} physics state"


def test_two_envs_same_seed_identical_fast(make_env, assert_same, log_uniform_actions) -> None:
    kwargs = dict(privileged_state=True, render_segmentation=True)
    env_a, env_b = make_env(**kwargs), make_env(**kwargs)
    n_steps = 0
    for seed, options in ((21, {"vegetable": "cucumber"}), (22, {"vegetable": "tomato"})):
        actions = log_uniform_actions(seed, 24, high=0.04)
        run_a = _episode(env_a, seed, actions, options)
        run_b = _episode(env_b, seed, actions, options)
        _assert_same_episode(run_a, run_b, assert_same)
        last = run_a[1][-1]
        assert last[2] or last[3], "the episode ran to its end"
        n_steps += len(run_a[1]) - 1
    assert n_steps >= 8


def test_two_envs_same_seed_identical_full_fidelity(make_env, assert_same) -> None:
    kwargs = dict(fidelity="full", privileged_state=True, render_segmentation=True)
    env_a, env_b = make_env(**kwargs), make_env(**kwargs)
    actions = np.array([[0.012], [0.02], [0.008]], dtype=np.float32)
    run_a = _episode(env_a, 5, actions, {"vegetable": "cucumber"})
    run_b = _episode(env_b, 5, actions, {"vegetable": "cucumber"})
    assert len(run_a[1]) == 4 and all(step[4]["slice_created"] for step in run_a[1][1:])
    _assert_same_episode(run_a, run_b, assert_same)


def test_same_env_replays_after_another_episode(make_env, assert_same, log_uniform_actions) -> None:
    env = make_env(privileged_state=True, render_segmentation=True)
    actions = log_uniform_actions(7, 24, high=0.03)
    first = _episode(env, 7, actions, {"vegetable": "cucumber"})
    # A different episode in between: another vegetable and many thin slices, so pool bodies, the
    # held piece and the knife mount are all left in other states.
    between = _episode(env, 8, np.full((24, 1), 0.004, dtype=np.float32), {"vegetable": "cucumber"})
    assert between[1][-1][4]["num_slices"] > first[1][-1][4]["num_slices"]
    _episode(env, 9, np.full((3, 1), 0.006, dtype=np.float32), {"vegetable": "tomato"})
    again = _episode(env, 7, actions, {"vegetable": "cucumber"})
    assert np.array_equal(first[0], again[0])  # get_state() after reset
    _assert_same_episode(first, again, assert_same)


def test_reset_without_options_is_seeded_too(make_env, assert_same) -> None:
    env_a, env_b = make_env(), make_env()
    for seed in (0, 1, 2):
        obs_a, info_a = env_a.reset(seed=seed)
        obs_b, info_b = env_b.reset(seed=seed)
        assert_same(obs_a, obs_b, "obs")
        assert_same(info_a, info_b, "info")
    # Unseeded resets continue each env's generator identically.
    for _ in range(2):
        assert_same(env_a.reset()[1], env_b.reset()[1], "info")


def test_different_seeds_give_different_first_observations(make_env) -> None:
    env = make_env()
    firsts = []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        firsts.append((obs["pixels"].copy(), info["vegetable"], env.unwrapped.get_state()))
    for (pa, _, sa), (pb, _, sb) in itertools.combinations(firsts, 2):
        assert not np.array_equal(pa, pb)
        assert not np.array_equal(sa, sb)
    assert {veg for _, veg, _ in firsts} == {"cucumber", "tomato"}


def test_observations_do_not_share_memory(make_env, assert_same) -> None:
    kwargs = dict(privileged_state=True, render_segmentation=True)
    env, reference = make_env(**kwargs), make_env(**kwargs)
    actions = np.array([[0.01], [0.012], [0.008]], dtype=np.float32)
    obs, info = env.reset(seed=3, options={"vegetable": "cucumber"})
    ref_obs, _ = reference.reset(seed=3, options={"vegetable": "cucumber"})
    previous = []
    for action in actions:
        # Scribble over everything the env returned, then step: the next results must be unaffected.
        for value in obs.values():
            value[...] = 0
        for key in ("segmentation", "depth"):
            info[key][...] = 0
        for value in info["boxes"].values():
            value[...] = 7
        previous.append((obs, info))
        obs, _, _, _, info = env.step(action)
        ref_obs, _, _, _, ref_info = reference.step(action)
        assert_same(obs, ref_obs, "obs")
        assert_same(info, ref_info, "info")
        for old_obs, old_info in previous:
            for key in obs:
                assert not np.shares_memory(obs[key], old_obs[key]), key
            for key in ("segmentation", "depth"):
                assert not np.shares_memory(info[key], old_info[key]), key
            for key in info["boxes"]:
                assert not np.shares_memory(info["boxes"][key], old_info["boxes"][key]), key


def test_render_is_not_affected_by_mutating_the_observation() -> None:
    env = SliceVegetableEnv(render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=0)
        frame = env.render()
        assert np.array_equal(frame, obs["pixels"])
        obs["pixels"][...] = 0
        assert np.array_equal(env.render(), frame)
    finally:
        env.close()
