"""Snapshots of the simulation: a deep copy of the ``MjData``, of the model arrays changed at run time and of the Python-side state.

``SlicePhysics.snapshot`` / ``restore`` are these functions applied to its data, its model and the
state of its parts; the env adds its own episode state and RNG on top (``SliceVegetableEnv.snapshot``).
A restore gives back bitwise what the snapshot saw (``tests/test_env_snapshot.py``).
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

# Model arrays the env writes at run time (a snapshot copies them; a test checks that
# a restore brings back every array of the model).
RUNTIME_MODEL_FIELDS = (
    "body_pos",
    "body_quat",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_iquat",
    "body_gravcomp",
    "body_subtreemass",
    "body_invweight0",
    "body_contype",
    "body_conaffinity",
    "dof_damping",
    "dof_armature",
    "dof_M0",
    "dof_invweight0",
    "geom_size",
    "geom_pos",
    "geom_aabb",
    "geom_rbound",
    "geom_rgba",
    "geom_group",
    "geom_contype",
    "geom_conaffinity",
    "geom_margin",
    "geom_gap",
    "bvh_aabb",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
)

_MAX_SPARE_DATA = 4


def _copy_state(state: dict[str, Any]) -> dict[str, Any]:
    """Copies a state dict deeply enough that later steps cannot change the copy.

    ``copy.deepcopy`` costs ~0.4 ms here; this copies what steps mutate in place (arrays, lists,
    sets, dicts of sets) and shares what they only replace (frozen dataclasses, the arrays held
    by ``_supports``, numbers).
    """
    out: dict[str, Any] = {}
    for name, value in state.items():
        if isinstance(value, np.ndarray):
            value = value.copy()
        elif isinstance(value, (list, set)):
            value = type(value)(value)
        elif isinstance(value, dict):
            value = {k: set(v) if isinstance(v, set) else v for k, v in value.items()}
        out[name] = value
    return out


@dataclass(frozen=True)
class PhysicsSnapshot:
    """What ``SlicePhysics.snapshot`` saves (treat as opaque)."""

    data: mujoco.MjData
    model_fields: dict[str, np.ndarray]
    state: dict[str, dict[str, Any]]
    """Per owner (the physics, its resting slices), the attributes it set back on a restore."""


def runtime_bvh_nodes(model: mujoco.MjModel, bodies: Iterable[int]) -> np.ndarray:
    """The BVH nodes of ``bodies``: those whose geoms change at run time (a snapshot copies only these)."""
    return np.concatenate(
        [np.arange(model.body_bvhadr[b], model.body_bvhadr[b] + model.body_bvhnum[b]) for b in bodies]
    )


def _hand_back(spare: list[mujoco.MjData], data: mujoco.MjData) -> None:
    """A dropped snapshot's ``MjData``, back to ``spare`` unless it holds enough already."""
    if len(spare) < _MAX_SPARE_DATA:
        spare.append(data)


def take_snapshot(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    bvh_nodes: np.ndarray,
    state: dict[str, dict[str, Any]],
    spare: list[mujoco.MjData],
) -> PhysicsSnapshot:
    """A snapshot of ``data``, of the ``RUNTIME_MODEL_FIELDS`` of ``model`` (of ``bvh_aabb`` the rows
    ``bvh_nodes``) and a copy of ``state`` (per owner, its attributes by name).

    Allocating an ``MjData`` costs ~0.5 ms, so the snapshot takes one from ``spare`` when there is
    one, and a dropped snapshot hands its ``MjData`` back there (copying into it costs ~10 us).
    """
    m = model
    snap_data = spare.pop() if spare else mujoco.MjData(m)
    mujoco.mj_copyData(snap_data, m, data)
    fields = {name: getattr(m, name).copy() for name in RUNTIME_MODEL_FIELDS if name != "bvh_aabb"}
    fields["bvh_aabb"] = m.bvh_aabb[bvh_nodes]
    snap = PhysicsSnapshot(snap_data, fields, {owner: _copy_state(attrs) for owner, attrs in state.items()})
    weakref.finalize(snap, _hand_back, spare, snap_data)
    return snap


def restore_snapshot(
    model: mujoco.MjModel, data: mujoco.MjData, bvh_nodes: np.ndarray, snap: PhysicsSnapshot
) -> dict[str, dict[str, Any]]:
    """Puts ``snap``'s data and model arrays back into ``data`` and ``model``, and returns a fresh copy
    of its state for its owners to set (``snap`` stays valid for further restores)."""
    m = model
    mujoco.mj_copyData(data, m, snap.data)
    for name, values in snap.model_fields.items():
        if name == "bvh_aabb":
            m.bvh_aabb[bvh_nodes] = values
        else:
            getattr(m, name)[...] = values
    return {owner: _copy_state(attrs) for owner, attrs in snap.state.items()}
