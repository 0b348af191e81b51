"""The one table of names and ids that the env, the dataset, the models and the CLI share.

=====================  =============================================================================
what                   names / ids
=====================  =============================================================================
vegetables             ``VegetableType`` (0 cucumber, 1 tomato: the index in observations and
                       datasets), ``VEGETABLES`` (names by index), ``VEGETABLE_NAMES``
nominal lengths        ``NOMINAL_LENGTH_M``: the ``l`` that scales the thickness classes (20 cm, 5 cm)
slice classes          ``CLASS_NAMES`` (K=5); the held piece uses ``REMAINING_CLASS_NAMES`` (K=4)
segmentation labels    the env's label images and the dataset's ``labels_*``: ``LABEL_BACKGROUND`` 0,
                       ``LABEL_HELD_PIECE`` 1, ``LABEL_KNIFE`` 2, ``LABEL_TONGS`` 3, and
                       ``FIRST_SLICE_LABEL + i`` (4 + i) for the i-th slice cut
box kinds              ``BOX_KINDS``: the single boxes of ``info["boxes"]`` and of the dataset
                       (``"slices"`` holds one row per slice besides them)
=====================  =============================================================================
"""

from __future__ import annotations

from enum import IntEnum


class VegetableType(IntEnum):
    """Vegetable kinds; the integer is the index used in observations and datasets."""

    CUCUMBER = 0
    TOMATO = 1


VEGETABLES: tuple[str, ...] = ("cucumber", "tomato")
"""Vegetable names by ``VegetableType`` index."""
VEGETABLE_NAMES: dict[VegetableType, str] = {kind: VEGETABLES[int(kind)] for kind in VegetableType}

NOMINAL_LENGTH_M: dict[VegetableType, float] = {VegetableType.CUCUMBER: 0.20, VegetableType.TOMATO: 0.05}
"""The nominal length ``l`` of each vegetable (the paper's 20 cm cucumber and 5 cm tomato)."""

CLASS_NAMES: tuple[str, ...] = ("very_thin", "thin", "thick", "very_thick", "full")
"""Slice thickness classes (``slice_env.task`` holds their fractions of ``l`` and boundaries)."""
REMAINING_CLASS_NAMES: tuple[str, ...] = CLASS_NAMES[1:]
"""Held-piece classes: no *very thin* (the tongs need something to hold)."""

LABEL_BACKGROUND, LABEL_HELD_PIECE, LABEL_KNIFE, LABEL_TONGS, FIRST_SLICE_LABEL = 0, 1, 2, 3, 4
LABEL_IDS: dict[str, int] = {
    "background": LABEL_BACKGROUND,
    "held_piece": LABEL_HELD_PIECE,
    "knife": LABEL_KNIFE,
    "tongs": LABEL_TONGS,
    "first_slice": FIRST_SLICE_LABEL,
}
"""Segmentation label ids by name (written into every dataset manifest)."""

BOX_KINDS: tuple[str, ...] = ("held_piece", "new_slice", "knife", "tongs")
"""Single boxes ``(x0, y0, x1, y1)`` of ``info["boxes"]`` and of the dataset rows."""


def vegetable_type(name: str) -> VegetableType:
    """The ``VegetableType`` of a vegetable name.

    Raises:
        ValueError: not one of ``VEGETABLES``.
    """
    if name not in VEGETABLES:
        raise ValueError(f"unknown vegetable {name!r}; known: {VEGETABLES}")
    return VegetableType(VEGETABLES.index(name))
