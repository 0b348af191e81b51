"""Vegetable shapes: radius profiles, per-episode sampling and the piece geometry used for cuts.

A vegetable is a solid of revolution about the world x axis. Its shape is a radius profile
``r(u)`` over the axial coordinate ``u`` in ``[0, length]``, measured from the held end (``u = 0``,
inside the tongs) to the free end (``u = length``), where the knife cuts. Everything the simulator
builds from a vegetable -- the held piece, each slice, masses and inertias -- is sampled from this
profile, so a slice taken near a tapered end is narrower than one from the middle.

MuJoCo cannot resize meshes at run time, so pieces are stacks of cylinders (see ``scene.py``);
this module only does the geometry and knows nothing about MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slice_env.labels import VEGETABLE_NAMES, VegetableType


@dataclass(frozen=True)
class VegetableShape:
    """One vegetable drawn for an episode.

    Attributes:
        kind: cucumber or tomato.
        length_m: axial length, held end to free end.
        radius_m: the largest radius of the profile.
        end_taper_m: cucumber only: axial length of each rounded end.
        skin_rgba: skin colour.
        flesh_rgba: colour of cut faces.
        density_kg_m3: density used for slice masses.
    """

    kind: VegetableType
    length_m: float
    radius_m: float
    end_taper_m: float
    skin_rgba: tuple[float, float, float, float]
    flesh_rgba: tuple[float, float, float, float]
    density_kg_m3: float

    @property
    def name(self) -> str:
        return VEGETABLE_NAMES[self.kind]

    def radius_at(self, u: np.ndarray | float) -> np.ndarray:
        """Radius of the vegetable at axial coordinate(s) ``u`` (metres from the held end)."""
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, self.length_m)
        if self.kind == VegetableType.TOMATO:
            # A sphere stretched along the axis to the drawn length: r(u)^2 + (scaled offset)^2 = R^2.
            half = 0.5 * self.length_m
            s = (u - half) / half
            return self.radius_m * np.sqrt(np.clip(1.0 - s * s, 0.0, None))
        # Cucumber: a cylinder whose last ``end_taper_m`` at each end closes as a quarter ellipse,
        # down to a blunt tip of 40 % of the radius (real cucumbers are not pointed).
        dist_to_end = np.minimum(u, self.length_m - u)
        t = np.clip(1.0 - dist_to_end / self.end_taper_m, 0.0, 1.0)
        return self.radius_m * (0.4 + 0.6 * np.sqrt(1.0 - t * t))

    def volume_between(self, u0: float, u1: float, n: int = 64) -> float:
        """Volume (m^3) of the solid between axial coordinates ``u0 < u1`` (midpoint rule)."""
        edges = np.linspace(u0, u1, n + 1)
        mids = 0.5 * (edges[:-1] + edges[1:])
        return float(np.pi * np.sum(self.radius_at(mids) ** 2) * (u1 - u0) / n)


# Per-episode ranges: cucumber length 16-24 cm, radius 1.6-2.4 cm; tomato diameter 4.5-7 cm.
CUCUMBER_LENGTH_RANGE_M = (0.16, 0.24)
CUCUMBER_RADIUS_RANGE_M = (0.016, 0.024)
CUCUMBER_TAPER_RANGE_M = (0.02, 0.035)
TOMATO_DIAMETER_RANGE_M = (0.045, 0.07)
TOMATO_ASPECT_RANGE = (0.85, 1.0)  # axial length / diameter: tomatoes are slightly flattened


def _jitter_rgba(
    rng: np.random.Generator, base: tuple[float, float, float], spread: float
) -> tuple[float, float, float, float]:
    rgb = np.clip(np.asarray(base) + rng.uniform(-spread, spread, size=3), 0.0, 1.0)
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)


def sample_vegetable(rng: np.random.Generator, kind: VegetableType) -> VegetableShape:
    """Draws a vegetable's size, shape and colours from ``rng``.

    Args:
        rng: the episode's generator (``env.np_random``); the only source of randomness.
        kind: which vegetable to draw.

    Returns:
        The drawn shape.
    """
    if kind == VegetableType.CUCUMBER:
        return VegetableShape(
            kind=kind,
            length_m=float(rng.uniform(*CUCUMBER_LENGTH_RANGE_M)),
            radius_m=float(rng.uniform(*CUCUMBER_RADIUS_RANGE_M)),
            end_taper_m=float(rng.uniform(*CUCUMBER_TAPER_RANGE_M)),
            skin_rgba=_jitter_rgba(rng, (0.16, 0.36, 0.12), 0.06),
            flesh_rgba=_jitter_rgba(rng, (0.80, 0.88, 0.58), 0.06),
            density_kg_m3=950.0,
        )
    diameter = float(rng.uniform(*TOMATO_DIAMETER_RANGE_M))
    aspect = float(rng.uniform(*TOMATO_ASPECT_RANGE))
    return VegetableShape(
        kind=kind,
        length_m=diameter * aspect,
        radius_m=0.5 * diameter,
        end_taper_m=0.0,
        skin_rgba=_jitter_rgba(rng, (0.78, 0.12, 0.08), 0.08),
        flesh_rgba=_jitter_rgba(rng, (0.98, 0.66, 0.52), 0.06),  # pale pericarp: the cut faces stand out
        density_kg_m3=1000.0,
    )
