"""What a collection is: its configuration (``CollectConfig``), every demonstration's seeds, the splits.

Demonstration ``i`` (cucumbers first, then tomatoes) takes its seeds from
``SeedSequence(config.seed, spawn_key=(i,))`` (:func:`demo_seeds`), never from a global RNG, so it is
the same whichever demonstrations were collected before it, in this process or another. The splits
are drawn by demonstration, per vegetable, from the config seed (:func:`make_splits`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.configs import FromDict
from slice_env.task import ACTION_HIGH_M as _ACTION_HIGH_M
from slice_env.task import ACTION_LOW_M as _ACTION_LOW_M

SPLITS = ("train", "validation", "test")
_SPLIT_TAG = 0x5B1175  # entropy word that separates the split draw from the demonstrations' seeds


@dataclass(frozen=True)
class CollectConfig(FromDict):
    """How the slicing dataset is collected (defaults: the paper's dataset, III.C)."""

    n_cucumber_demos: int = 100
    """Number of cucumber demonstrations (paper: 50; see ``n_tomato_demos``)."""
    n_tomato_demos: int = 150
    """Number of tomato demonstrations (paper: 25, a real-robot budget; here a demonstration costs
    a fraction of a second): a tomato's thin classes differ by a pixel or two in the image. Training
    balances the vegetables within each epoch (``agents.training.balanced_epoch_order``)."""
    task_share: float = 0.6
    """*Task* demonstrations per paper demonstration of each vegetable (rounded; after the paper's
    ones): each cuts its episode's requested class until the piece ends (``task_noise``,
    ``task_max_cuts``), as an agent does. They show what the paper's short demonstrations never
    do: a piece cut down to its end by many slices, the tongs pulled back as far as they go (a
    long cucumber's tongs then leave the side camera's frame) and a board full of slices, where a
    length net trained without them read the cuttable length about 10 mm short. On naive's
    episodes, after a cucumber's eighth cut: a share of 0.2 left the length net (reading the
    slices too) 3-5 mm short, 0.6 about 2 mm."""
    task_noise: float = 0.2
    """A task demonstration commands the requested class's nominal thickness times ``exp(noise *
    e)``, ``e ~ N(0, 1)`` (within what fits, less 2 mm); when less than 1.5 times that is left, the
    rest less ``finish_margin_m``."""
    task_max_cuts: int = 16
    """At most this many cuts per task demonstration (the env's limit is 24): what the budget
    sizing counts on."""
    cucumber_slices: tuple[int, int] = (3, 7)
    """Inclusive range of the number of cuts planned per cucumber demonstration, drawn uniformly
    (mean 5, as in the paper); a STOP or an exhausted vegetable can end a demonstration sooner."""
    tomato_slices: tuple[int, int] = (2, 4)
    """Inclusive range of the number of cuts planned per tomato demonstration (mean 3, as in the paper)."""
    cucumber_thickness_m: tuple[float, float] = (0.004, 0.08)
    """Range of the commanded thickness of each cucumber slice (paper: 0.4-8 cm). Each cut draws
    uniformly from the part of this range the held piece can still give (its cuttable length less
    2 mm), as a demonstrator would: the planned cuts then fit the vegetable."""
    tomato_thickness_m: tuple[float, float] = (0.004, 0.03)
    """Range of the commanded thickness of each tomato slice (paper: 0.4-3 cm), drawn as for cucumbers."""
    stop_probability: float = 0.5
    """Probability that a demonstration ends with one command the set-up cannot execute: the
    cuttable length plus a uniform draw from ``stop_excess_m`` (within the thickness range
    above): the STOP examples the forward model needs (paper IV.B)."""
    stop_excess_m: tuple[float, float] = (0.0, 0.01)
    """How far a STOP command reaches beyond the cuttable length (m, uniform): near the end, where
    a planner's STOPs happen. The cut that comes down differs from its command by the execution
    error (about -1 mm), so the commands just beyond the end sometimes still cut: the boundary is
    seen from both sides."""
    finish_probability: float = 0.5
    """Probability that a demonstration's last planned cut takes what is left: the cuttable length
    less a uniform draw from ``finish_margin_m`` (where it lies within the thickness range), the
    last-slice examples and the images of an almost used-up piece."""
    finish_margin_m: tuple[float, float] = (0.0, 0.002)
    """How much a finishing cut's command leaves of the cuttable length (m, uniform). The cut comes
    out about 1 mm thinner than commanded, so most such cuts leave less than the smallest command
    (the last slice), and the ones with no margin sometimes exceed the end (a STOP)."""
    image_size: int = 128
    """Side of the square side-camera images (pixels), 16-512."""
    seed: int = 0
    """Root seed (non-negative): every demonstration's seed and the split draw derive from it."""
    fidelity: str = "fast"
    """Env fidelity: "fast" (kinematic arm) or "full" (the DMP runs on the simulated arm)."""
    arm_visual: str = "mesh"
    """How the arms are drawn: "mesh" (the Jaco meshes) or "primitive" (cheaper stand-ins)."""
    camera: str = "side"
    """The env camera the images come from ("side", "cutting_wrist", "holding_wrist"); the models
    trained on them refuse observations of another camera."""
    split_fractions: tuple[float, float, float] = (0.6, 0.15, 0.25)
    """Fractions of each vegetable's demonstrations in train / validation / test (sum 1)."""

    def __post_init__(self) -> None:
        # Accept lists (e.g. from JSON) for the tuple fields; store tuples so the config stays hashable.
        for name in (
            "cucumber_slices",
            "tomato_slices",
            "cucumber_thickness_m",
            "tomato_thickness_m",
            "stop_excess_m",
            "finish_margin_m",
            "split_fractions",
        ):
            value = getattr(self, name)
            if isinstance(value, (list, np.ndarray)):
                object.__setattr__(self, name, tuple(value.tolist() if isinstance(value, np.ndarray) else value))
        for name in ("n_cucumber_demos", "n_tomato_demos"):
            value = getattr(self, name)
            if not _is_int(value) or value < 0:
                raise ValueError(f"{name} must be a non-negative int, got {value!r}")
        if self.n_demos == 0:
            raise ValueError("at least one demonstration is needed: every n_*_demos is 0")
        if not _is_int(self.task_max_cuts) or not 1 <= self.task_max_cuts <= 24:
            raise ValueError(f"task_max_cuts must be an int in [1, 24], got {self.task_max_cuts!r}")
        if not _is_real(self.task_noise) or self.task_noise < 0:
            raise ValueError(f"task_noise must be a non-negative number, got {self.task_noise!r}")
        if not _is_real(self.task_share) or self.task_share < 0:
            raise ValueError(f"task_share must be a non-negative number, got {self.task_share!r}")
        for name in ("cucumber_slices", "tomato_slices"):
            value = getattr(self, name)
            if (
                not isinstance(value, tuple)
                or len(value) != 2
                or not all(_is_int(v) for v in value)
                or not 1 <= value[0] <= value[1]
            ):
                raise ValueError(f"{name} must be a pair (low, high) of ints with 1 <= low <= high, got {value!r}")
        for name in ("cucumber_thickness_m", "tomato_thickness_m"):
            value = getattr(self, name)
            if (
                not isinstance(value, tuple)
                or len(value) != 2
                or not all(_is_real(v) for v in value)
                or not _ACTION_LOW_M <= value[0] <= value[1] <= _ACTION_HIGH_M
            ):
                raise ValueError(
                    f"{name} must be a pair (low, high) of metres with {_ACTION_LOW_M} <= low <= high <= "
                    f"{_ACTION_HIGH_M} (the env's action range), got {value!r}"
                )
        for name in ("stop_probability", "finish_probability"):
            value = getattr(self, name)
            if not _is_real(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        for name in ("stop_excess_m", "finish_margin_m"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != 2 or not all(_is_real(v) for v in value):
                raise ValueError(f"{name} must be a pair (low, high) of metres, got {value!r}")
            if not 0.0 <= value[0] <= value[1] <= _ACTION_HIGH_M:
                raise ValueError(f"{name} must satisfy 0 <= low <= high <= {_ACTION_HIGH_M}, got {value!r}")
        if not _is_int(self.image_size) or not 16 <= self.image_size <= 512:
            raise ValueError(f"image_size must be an int in [16, 512], got {self.image_size!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")
        if self.fidelity not in ("fast", "full"):
            raise ValueError(f"fidelity must be 'fast' or 'full', got {self.fidelity!r}")
        if self.camera not in ("side", "cutting_wrist", "holding_wrist"):
            raise ValueError(f"camera must be 'side', 'cutting_wrist' or 'holding_wrist', got {self.camera!r}")
        if self.arm_visual not in ("mesh", "primitive"):
            raise ValueError(f"arm_visual must be 'mesh' or 'primitive', got {self.arm_visual!r}")
        fr = self.split_fractions
        if (
            not isinstance(fr, tuple)
            or len(fr) != 3
            or not all(_is_real(v) and v >= 0 for v in fr)
            or abs(sum(fr) - 1.0) > 1e-6
        ):
            raise ValueError(
                f"split_fractions must be three non-negative numbers (train, validation, test) summing to 1, got {fr!r}"
            )

    @property
    def n_cucumber_task_demos(self) -> int:
        """Cucumber task demonstrations: ``round(task_share * n_cucumber_demos)``."""
        return int(round(self.task_share * self.n_cucumber_demos))

    @property
    def n_tomato_task_demos(self) -> int:
        """Tomato task demonstrations: ``round(task_share * n_tomato_demos)``."""
        return int(round(self.task_share * self.n_tomato_demos))

    @property
    def n_demos(self) -> int:
        return self.n_cucumber_demos + self.n_tomato_demos + self.n_cucumber_task_demos + self.n_tomato_task_demos

    def _groups(self) -> list[tuple[str, bool, list[int]]]:
        """``(vegetable, is_task, ids)`` of the four kinds of demonstration, in id order: the paper's
        cucumbers, its tomatoes, then the task cucumbers and tomatoes (a config without task
        demonstrations numbers its demonstrations as before they existed)."""
        out, start = [], 0
        for vegetable, task, n in (
            ("cucumber", False, self.n_cucumber_demos),
            ("tomato", False, self.n_tomato_demos),
            ("cucumber", True, self.n_cucumber_task_demos),
            ("tomato", True, self.n_tomato_task_demos),
        ):
            out.append((vegetable, task, list(range(start, start + n))))
            start += n
        return out

    def _kind_of(self, demo: int) -> tuple[str, bool]:
        if not 0 <= demo < self.n_demos:
            raise IndexError(f"demo {demo} out of range [0, {self.n_demos})")
        return next((veg, task) for veg, task, ids in self._groups() if ids and ids[0] <= demo <= ids[-1])

    def vegetable_of(self, demo: int) -> str:
        """Vegetable of demonstration ``demo`` (the paper's cucumbers, its tomatoes, then the task ones)."""
        return self._kind_of(demo)[0]

    def is_task_demo(self, demo: int) -> bool:
        """Whether demonstration ``demo`` is a task demonstration (``task_share``)."""
        return self._kind_of(demo)[1]

    def max_rows(self) -> int:
        """The most rows (env steps) the collection can take: each demonstration its most cuts and its STOP."""
        paper = self.n_cucumber_demos * (self.cucumber_slices[1] + 1) + self.n_tomato_demos * (
            self.tomato_slices[1] + 1
        )
        return paper + (self.n_cucumber_task_demos + self.n_tomato_task_demos) * self.task_max_cuts

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists); ``from_dict`` inverts it."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON of the config (identifies shards of the same collection)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: Any) -> bool:
    return (
        isinstance(v, (int, float, np.integer, np.floating))
        and not isinstance(v, (bool, np.bool_))
        and math.isfinite(v)
    )


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


# ---------------------------------------------------------------------------------------- seeding
def demo_seed_sequence(config: CollectConfig, demo: int) -> np.random.SeedSequence:
    """The SeedSequence of demonstration ``demo``: ``SeedSequence(config.seed, spawn_key=(demo,))``."""
    return np.random.SeedSequence(config.seed, spawn_key=(demo,))


def demo_seeds(config: CollectConfig, demo: int) -> tuple[int, np.random.Generator]:
    """The env seed of demonstration ``demo`` and the generator of its slice count and thicknesses."""
    ss = demo_seed_sequence(config, demo)
    env_seed = int(ss.generate_state(1, dtype=np.uint64)[0])
    rng = np.random.default_rng(ss.spawn(1)[0])
    return env_seed, rng


def make_splits(config: CollectConfig) -> dict[str, list[int]]:
    """Demonstration ids of each split, stratified per kind of demonstration, drawn from the config seed.

    For each kind (the paper's cucumbers and tomatoes, the task cucumbers and tomatoes) its
    demonstrations are permuted and cut into train / validation / test by
    ``config.split_fractions`` (largest-remainder rounding). Splits are by demonstration, so all
    slices of one vegetable stay in one split.
    """
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, _SPLIT_TAG]))
    groups = tuple(ids for _, _, ids in config._groups() if ids)
    return _stratified_splits(groups, config.split_fractions, rng)


def _stratified_splits(
    groups: tuple[list[int], ...], fractions: tuple[float, ...], rng: np.random.Generator
) -> dict[str, list[int]]:
    """Each group of demonstration ids permuted and cut into the splits by ``fractions`` (largest remainder)."""
    splits: dict[str, list[int]] = {name: [] for name in SPLITS}
    for ids in groups:
        n = len(ids)
        exact = [f * n for f in fractions]
        counts = [math.floor(x) for x in exact]
        order = sorted(range(3), key=lambda k: (-(exact[k] - counts[k]), k))
        for k in order[: n - sum(counts)]:
            counts[k] += 1
        perm = rng.permutation(n) if n else np.zeros(0, dtype=np.int64)
        start = 0
        for name, c in zip(SPLITS, counts, strict=True):
            splits[name].extend(ids[int(j)] for j in perm[start : start + c])
            start += c
    return {name: sorted(v) for name, v in splits.items()}
