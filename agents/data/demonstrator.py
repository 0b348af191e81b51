"""The collection (Sharma, Zhang, Kroemer 2019, III.C): the scripted demonstrator, the env it runs in, and the run that collects a dataset.

Collection protocol, per demonstration ``i`` (the paper's cucumbers, its tomatoes, then the task
demonstrations' cucumbers and tomatoes, ``CollectConfig.task_share``):

1. ``SeedSequence(config.seed, spawn_key=(i,))`` gives the demonstration its environment seed
   (``reset(seed=...)``: vegetable size, colours, knife mount error, tracking noise) and, through a
   child sequence, the generator that draws the number of slices (uniform over the configured
   inclusive range) and each slice's commanded thickness (uniform over the vegetable's range).
   The global RNGs are never used, so demonstration ``i`` is the same whichever demonstrations
   were collected before it, in this process or another (which makes resuming exact).
2. Each cut is one row (``agents.data.rows``): the observation before (``I_t``) and after
   (``I_t+1``), the segmentation labels and object boxes before and after, the commanded and
   actual thickness, the slice and remaining-piece classes and what happened (slice made, STOP).
3. A thickness that cannot be executed (the blade would reach the tongs) gives the env's STOP
   outcome: that row is kept (``stop=True, slice_created=False``; the forward model needs STOP
   examples) and the demonstration ends. The STOP commands reach just beyond the end
   (``CollectConfig.stop_excess_m``), and half the demonstrations' last planned cut takes what is
   left (``finish_probability``): the collection shows the end of the piece from both sides. So does an episode that terminates because no slice of the
   minimum thickness fits any more, or one that is truncated (physics error, time limit).

:func:`collect_dataset` runs every demonstration of a config and stores each as a shard as soon
as it is finished (``agents.data.store``: atomic, resumable); :func:`record_episode` records the
episode of any policy in the same rows, for ``agents.data.append_episodes``.
"""

from __future__ import annotations

import os
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from tensordict import TensorDict
from tqdm.auto import tqdm

from agents.data.config import CollectConfig, demo_seeds
from agents.data.rows import CutRows
from agents.data.store import finished_shards, open_build, publish_build, write_collection_log, write_shard
from agents.progress import Progress, callback_of
from slice_env.labels import VEGETABLES

_FIT_MARGIN_M = 0.002  # a planned cut stays this far inside the cuttable length (execution error)


def make_env(config: CollectConfig):
    """The collection's env: ``SliceVegetable-v0`` with segmentation labels and object boxes."""
    return gymnasium.make(
        "SliceVegetable-v0",
        image_size=config.image_size,
        fidelity=config.fidelity,
        arm_visual=config.arm_visual,
        camera=config.camera,
        render_segmentation=True,
        segmentation_boxes=True,  # the rows store info["boxes"]; the env's default (RL use) has none
    )


def collect_demonstration(env, config: CollectConfig, demo: int) -> tuple[TensorDict, dict[str, Any]]:
    """Runs demonstration ``demo`` on ``env`` and returns its rows and a JSON-ready record.

    Args:
        env: an env from ``make_env(config)`` (reused across demonstrations; ``reset`` seeds it).
        config: the collection's configuration.
        demo: demonstration index in ``[0, config.n_demos)``.

    Returns:
        ``(rows, record)``: a TensorDict with one row per cut (keys as in ``load_dataset``), and
        ``{"demo", "vegetable", "seed", "planned_slices", "rows", "slices", "stops", "end", "length_m",
        "radius_m", "task"}`` where ``end`` is "planned" (all planned cuts done), "stop",
        "past_end_cut" (the command meant as a STOP, just beyond the end, still cut a slice: the
        execution error), "no_room", "truncated", or for a task demonstration (``task`` True,
        ``planned_slices`` None) "max_cuts".
    """
    vegetable = config.vegetable_of(demo)
    env_seed, rng = demo_seeds(config, demo)
    if config.is_task_demo(demo):
        return _task_demonstration(env, config, demo, vegetable, env_seed, rng)
    lo_n, hi_n = config.cucumber_slices if vegetable == "cucumber" else config.tomato_slices
    lo_t, hi_t = config.cucumber_thickness_m if vegetable == "cucumber" else config.tomato_thickness_m
    planned = int(rng.integers(lo_n, hi_n + 1))
    wants_stop = bool(rng.random() < config.stop_probability)
    finishes = bool(rng.random() < config.finish_probability)

    ended = ["planned"]

    def choose(obs: Any, info: Any, step: int) -> float | None:
        cuttable = float(info["cuttable_length_m"])
        if step < planned:
            if finishes and step == planned - 1:
                rest = cuttable - float(rng.uniform(*config.finish_margin_m))
                if lo_t <= rest <= hi_t:
                    return rest  # the last planned cut takes what is left
            high = min(hi_t, cuttable - _FIT_MARGIN_M)
            if high < lo_t:
                ended[0] = "no_room"  # nothing of the range fits any more
                return None
            return float(rng.uniform(lo_t, high))
        low = cuttable + config.stop_excess_m[0]
        if step == planned and wants_stop and low < hi_t:
            ended[0] = "past_end_cut"  # unless the env calls it a STOP: the blade came down inside the end
            return float(rng.uniform(low, min(cuttable + config.stop_excess_m[1], hi_t)))
        return None

    rows, record, _ = _record_cuts(env, choose, demo=demo, seed=env_seed, vegetable=vegetable, planned=planned)
    if record["end"] is None:
        record["end"] = ended[0]
    return rows, {**record, "task": False}


def _task_demonstration(
    env, config: CollectConfig, demo: int, vegetable: str, env_seed: int, rng: np.random.Generator
) -> tuple[TensorDict, dict[str, Any]]:
    """A task demonstration: the episode's requested class, cut down to the end of the piece.

    Each cut commands the class's nominal thickness times ``exp(task_noise * e)`` within what
    fits (the thickness range, the cuttable length less 2 mm); once less than 1.5 times that is
    left, the rest less a draw from ``finish_margin_m``; at most ``task_max_cuts`` cuts. The record
    has ``planned_slices`` None and ``task`` True.
    """
    lo_t, hi_t = config.cucumber_thickness_m if vegetable == "cucumber" else config.tomato_thickness_m

    def choose(obs: Any, info: Any, step: int) -> float | None:
        if step >= config.task_max_cuts:
            return None
        cuttable = float(info["cuttable_length_m"])
        wanted = float(info["target_thickness_m"]) * float(np.exp(config.task_noise * rng.standard_normal()))
        if cuttable < 1.5 * wanted:
            rest = cuttable - float(rng.uniform(*config.finish_margin_m))
            return float(np.clip(rest, lo_t, hi_t))
        return float(np.clip(wanted, lo_t, max(lo_t, min(hi_t, cuttable - _FIT_MARGIN_M))))

    rows, record, _ = _record_cuts(env, choose, demo=demo, seed=env_seed, vegetable=vegetable)
    if record["end"] is None:
        record["end"] = "max_cuts"
    return rows, {**record, "task": True}


def record_episode(
    env, choose: Any, *, demo: int, seed: int, vegetable: str | None = None
) -> tuple[TensorDict, dict[str, Any]]:
    """Runs one episode with a policy and records every cut as a dataset row (as ``collect_demonstration`` does).

    Args:
        env: an env from :func:`make_env` (segmentation labels and boxes on: they are the rows'
            training labels).
        choose: ``choose(obs, info) -> thickness in metres`` for each step (a planner, with its
            exploration noise).
        demo: the demonstration id the rows get (``append_episodes`` renumbers them).
        seed: the env seed of the episode (``reset(seed=...)``).
        vegetable: force ``cucumber`` or ``tomato``; None lets the env draw it.

    Returns:
        ``(rows, record)`` like ``collect_demonstration``'s; the record's ``planned_slices`` is
        None, ``end`` is "stop", "no_room" (the env ended the episode: no target slice fits) or
        "truncated", and it adds ``target_class``, ``return`` and ``on_class_slices``.
    """
    rows, record, extra = _record_cuts(
        env, lambda obs, info, _step: float(choose(obs, info)), demo=demo, seed=seed, vegetable=vegetable
    )
    return rows, {**record, **extra}


def _record_cuts(
    env, choose: Any, *, demo: int, seed: int, vegetable: str | None, planned: int | None = None
) -> tuple[TensorDict, dict[str, Any], dict[str, Any]]:
    """The one episode loop of every collection: reset, then ``choose(obs, info, step)``'s thickness
    each step, every cut a row (:class:`CutRows`), until ``choose`` returns None or the env ends
    the episode.

    Returns:
        ``(rows, record, extra)``: the rows; the demonstration's record, whose ``end`` is "stop"
        (a STOP), "truncated" (``physics_error`` added when there was one), "no_room" (the env
        terminated: no slice fits) or None (``choose`` ended it); and ``target_class``, ``return``
        and ``on_class_slices`` of the episode.
    """
    obs, info = env.reset(seed=int(seed), options={"vegetable": vegetable} if vegetable else None)
    shape_obj = env.unwrapped.physics.vegetable
    shape = np.array([shape_obj.length_m, shape_obj.radius_m], dtype=np.float32)
    vegetable = str(info["vegetable"])
    veg_id = VEGETABLES.index(vegetable)
    cuts = CutRows()
    end, total, on_class, step, errors = None, 0.0, 0, 0, {}
    while (thickness := choose(obs, info, step)) is not None:
        next_obs, reward, terminated, truncated, next_info = env.step(np.array([thickness], dtype=np.float32))
        cuts.add(obs, info, next_obs, next_info, demo=demo, step=step, vegetable=veg_id, shape=shape)
        total += float(reward)
        on_class += int(bool(next_info["slice_created"]) and bool(next_info["on_class"]))
        obs, info, step = next_obs, next_info, step + 1
        if next_info["stop"]:
            end = "stop"
        elif truncated:
            end = "truncated"
            if "physics_error" in next_info:
                errors["physics_error"] = str(next_info["physics_error"])
        elif terminated:
            end = "no_room"
        if end is not None:
            break
    rows = cuts.to_tensordict()
    record = {
        "demo": demo,
        "vegetable": vegetable,
        "seed": int(seed),
        "planned_slices": planned,
        "rows": int(rows.batch_size[0]),
        "slices": int(rows["slice_created"].sum()),
        "stops": int(rows["stop"].sum()),
        "end": end,
        "length_m": float(shape_obj.length_m),
        "radius_m": float(shape_obj.radius_m),
        **errors,
    }
    extra = {"target_class": int(info["target_class"]), "return": total, "on_class_slices": on_class}
    return rows, record, extra


def collect_dataset(
    out_dir: str | Path,
    config: CollectConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
) -> Path:
    """Collects the slicing dataset into ``out_dir`` (atomically and resumably: ``agents.data.store``).

    Args:
        out_dir: the dataset directory ``DIR`` to create.
        config: what to collect (default ``CollectConfig()``: the paper's 50 + 25 demonstrations).
        resume: continue an interrupted collection from the complete shards in ``DIR.partial``
            (which must have been started with the same config). If ``DIR`` is already complete
            with the same config, nothing is done.
        overwrite: replace an existing complete ``DIR`` (only once the new one is complete), and
            without ``resume``, discard an existing ``DIR.partial``.
        progress: show a tqdm progress bar; or an ``agents.progress.Progress`` callable, told
            ``("collect", demonstrations done, demonstrations, "demonstrations", env_steps=rows)`` after each.

    Returns:
        The path of the complete dataset.

    Raises:
        DatasetError: ``DIR`` exists (without ``overwrite``), ``DIR.partial`` exists (without
            ``resume`` or ``overwrite``), or it belongs to another configuration.
    """
    config = config or CollectConfig()
    out_dir = Path(out_dir)
    t_start = time.perf_counter()
    started_utc = datetime.now(UTC).isoformat(timespec="seconds")
    partial = open_build(out_dir, config, resume=resume, overwrite=overwrite)
    if partial is None:
        return out_dir  # nothing left to collect
    done, shard_times = finished_shards(partial, config)
    resumed = sorted(done)

    env = None
    n_new_rows = 0
    t_collect = time.perf_counter()
    hook = callback_of(progress)
    bar = tqdm(total=config.n_demos, initial=len(done), desc="collect", unit="demo", disable=progress is not True)
    try:
        for demo in range(config.n_demos):
            if demo in done:
                continue
            if env is None:
                env = make_env(config)
            t0 = time.perf_counter()
            rows, record = collect_demonstration(env, config, demo)  # a module global: tests may wrap it
            wall = time.perf_counter() - t0
            write_shard(partial, config, demo, rows, record, wall)
            done[demo] = (rows, record)
            shard_times[demo] = wall
            n_new_rows += record["rows"]
            if hook is not None:
                collected = sum(r["rows"] for _, r in done.values())
                hook("collect", len(done), config.n_demos, "demonstrations", env_steps=collected)
            bar.update(1)
            bar.set_postfix(rows=sum(r["rows"] for _, r in done.values()))
    finally:
        bar.close()
        if env is not None:
            env.close()
    collect_wall = time.perf_counter() - t_collect

    publish_build(partial, config, [done[d] for d in range(config.n_demos)], out_dir)

    total_rows = sum(r["rows"] for _, r in done.values())
    write_collection_log(
        out_dir,
        {
            "started_utc": started_utc,
            "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "wall_time_s": round(time.perf_counter() - t_start, 3),
            "collect_time_s": round(collect_wall, 3),
            "demos_collected": config.n_demos - len(resumed),
            "demos_resumed": len(resumed),
            "rows_collected": n_new_rows,
            "cuts_per_s": round(n_new_rows / collect_wall, 3) if collect_wall > 0 and n_new_rows else None,
            "per_demo_wall_time_s_total": round(sum(shard_times.values()), 3),
            "rows_total": total_rows,
            "cpu_count": os.cpu_count(),
        },
    )
    return out_dir
