"""Run-time geom edits MuJoCo does not follow by itself: sizes with their bounds, visibility, and each body's BVH.

After ``geom_size`` changes, ``geom_aabb`` and ``geom_rbound`` must be refreshed by hand
(``mj_forward`` does not), and so must the per-body bounding-volume hierarchy the midphase culls
with: stale bounds make objects pass through a resized geom. The held piece, the tongs' jaws and
the slice pool are all shaped with these functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from slice_env import scene

HIDDEN_GROUP = scene.GROUP_HIDDEN  # never rendered (the renderer shows groups 0-2)


def cylinder_bounds(radius: float, half_length: float) -> tuple[np.ndarray, float]:
    """``geom_aabb`` and ``geom_rbound`` of a cylinder of ``radius`` and ``half_length``."""
    return np.array([0.0, 0.0, 0.0, radius, radius, half_length]), float(np.hypot(radius, half_length))


def set_cylinder(
    m: mujoco.MjModel, g: int, radius: float, half_length: float, x_center: float, rgba: Sequence[float]
) -> None:
    """Makes geom ``g`` a cylinder along its body's x axis, centred at ``x_center``, with its bounds."""
    m.geom_size[g] = [radius, half_length, 0.0]
    m.geom_pos[g] = [x_center, 0.0, 0.0]
    m.geom_aabb[g], m.geom_rbound[g] = cylinder_bounds(radius, half_length)
    m.geom_rgba[g] = rgba


def hide_geom(m: mujoco.MjModel, g: int) -> None:
    """Hides geom ``g``: never drawn, no collisions, shrunk to a point."""
    m.geom_group[g] = HIDDEN_GROUP
    m.geom_contype[g] = 0
    m.geom_conaffinity[g] = 0
    m.geom_size[g] = [1e-4, 1e-4, 0.0]
    m.geom_aabb[g], m.geom_rbound[g] = cylinder_bounds(1e-4, 1e-4)


def show_geom(m: mujoco.MjModel, g: int, contype: int, conaffinity: int) -> None:
    """Shows geom ``g`` in the scene group with the given collision bits."""
    m.geom_group[g] = scene.GROUP_SCENE
    m.geom_contype[g] = contype
    m.geom_conaffinity[g] = conaffinity


@dataclass(frozen=True)
class _BVHLayout:
    """Index arrays to refresh one body's BVH.

    Leaves are listed in depth-first order, so the leaves under any inner node are a contiguous
    run of them: ``inner_ranges`` holds, per inner node, the start and end (exclusive) of its run,
    interleaved as ``np.minimum.reduceat`` wants them.
    """

    leaf_nodes: np.ndarray
    leaf_geoms: np.ndarray
    leaf_rotations: np.ndarray  # (n, 3, 3) geom frames in the body: geom_quat never changes at run time
    inner_nodes: np.ndarray
    inner_ranges: np.ndarray

    @classmethod
    def of(cls, m: mujoco.MjModel, body: int) -> _BVHLayout:
        adr = int(m.body_bvhadr[body])
        leaves: list[int] = []
        inner: list[int] = []
        ranges: list[int] = []
        stack = [(0, -1)]  # (node relative to adr, start of its leaf run once its children are done)
        while stack:
            node, start = stack.pop()
            if start >= 0:
                inner.append(adr + node)
                ranges += [start, len(leaves)]
            elif m.bvh_nodeid[adr + node] >= 0:
                leaves.append(adr + node)
            else:
                stack.append((node, len(leaves)))
                stack.extend((int(c), -1) for c in reversed(m.bvh_child[adr + node]) if c >= 0)
        geoms = m.bvh_nodeid[leaves].astype(np.int64)
        rotations = np.empty((len(geoms), 9))
        for k, g in enumerate(geoms):
            mujoco.mju_quat2Mat(rotations[k], m.geom_quat[g])
        return cls(
            np.array(leaves),
            geoms,
            rotations.reshape(-1, 3, 3),
            np.array(inner, dtype=np.int64),
            np.array(ranges, dtype=np.int64),
        )


class BVHRefresher:
    """Refreshes a body's collision BVH from its geoms (``refresh``), each body's tree layout read once."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._layouts: dict[int, _BVHLayout] = {}

    def refresh(self, body: int) -> None:
        """Recomputes ``body``'s collision bounding-volume hierarchy after its geoms moved or resized.

        MuJoCo's midphase culls geom pairs with a per-body BVH built at compile time, its boxes in
        the body's inertial frame (``body_ipos``/``body_iquat``: the tongs' centre of mass sits
        10 cm from their frame, and boxes in the body frame left the jaws' boxes 10 cm off, up to
        0.3.0); ``mj_forward`` does not refresh it, so resized geoms outside their compiled boxes
        would never collide. Leaves are recomputed from the geoms, and each inner node is
        the box around the leaves under it (two ``reduceat`` calls for all of them: a loop over
        the tree's levels cost ~0.1 ms for the held piece's 41 geoms).
        """
        m = self.model
        layout = self._layouts.get(body)
        if layout is None:
            layout = self._layouts[body] = _BVHLayout.of(m, body)
        geoms = layout.leaf_geoms
        inertial = np.zeros(9)
        mujoco.mju_quat2Mat(inertial, m.body_iquat[body])
        # Geom frames in the inertial frame: R_i^T R_g (geom_quat never changes at run time).
        r = np.einsum("ji,njk->nik", inertial.reshape(3, 3), layout.leaf_rotations)
        aabb = m.geom_aabb[geoms]
        centres = (m.geom_pos[geoms] - m.body_ipos[body]) @ inertial.reshape(3, 3) + np.einsum(
            "nij,nj->ni", r, aabb[:, :3]
        )
        halves = np.einsum("nij,nj->ni", np.abs(r), aabb[:, 3:])
        m.bvh_aabb[layout.leaf_nodes, :3], m.bvh_aabb[layout.leaf_nodes, 3:] = centres, halves
        if layout.inner_nodes.size:
            # One row of padding: reduceat's last range runs to the end of the array.
            lo = np.minimum.reduceat(np.vstack([centres - halves, centres[-1:]]), layout.inner_ranges)[::2]
            hi = np.maximum.reduceat(np.vstack([centres + halves, centres[-1:]]), layout.inner_ranges)[::2]
            m.bvh_aabb[layout.inner_nodes, :3] = 0.5 * (lo + hi)
            m.bvh_aabb[layout.inner_nodes, 3:] = 0.5 * (hi - lo)
