"""The pool of slice bodies: parking them, a free body's derived constants, and turning a cut span into one.

The scene is compiled with ``scene.NUM_SLICE_POOL`` slice bodies (free joints, parked with their
collisions off, invisible and gravity-compensated: MuJoCo puts them to sleep). A cut activates the
next one: ``SlicePool.activate`` sizes its cylinders to the cut span of the vegetable, gives it that
solid's mass and inertia, and starts it where the material was. ``SlicePhysics`` owns the pool and
keeps the episode's count of active slices; the resting-slice bookkeeping reads the pool's ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from slice_env import scene
from slice_env.geoms import HIDDEN_GROUP, BVHRefresher, hide_geom, set_cylinder, show_geom
from slice_env.vegetables import VegetableShape

ROLL_DAMPING_RATE = 40.0  # 1/s: decay of a slice's spin about its own axis (rolling, or spinning flat)
TIP_DAMPING_RATE = 10.0  # 1/s: about the other two axes


@dataclass(frozen=True)
class SliceGeometry:
    """A slice cut from the vegetable: axial span ``[u_start, u_end]`` and whether its outer face is a cut."""

    u_start: float
    u_end: float
    outer_is_cut: bool

    @property
    def thickness_m(self) -> float:
        return self.u_end - self.u_start


class SlicePool:
    """The slice bodies' ids and the model edits that park, activate and re-derive them.

    Args:
        model: the compiled scene.
        data: its simulation data (an activated slice's initial pose and velocity go there).
        bodies: the pool's body ids, in pool order.
        geoms: per body, its geom ids in ``scene.slice_geom_names`` order (the collider last).
        bvh: the refresher of the bodies' BVHs.
    """

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, bodies: np.ndarray, geoms: np.ndarray, bvh: BVHRefresher
    ) -> None:
        m = model
        self.model, self.data, self._bvh = model, data, bvh
        self.bodies, self.geoms = bodies, geoms
        self.qpos_adr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in bodies])
        self.dof_adr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in bodies])
        self.colliders = geoms[:, -1].copy()
        self.dofs6 = self.dof_adr[:, None] + np.arange(6)
        self.collider_margin_gap = (m.geom_margin[self.colliders].copy(), m.geom_gap[self.colliders].copy())
        """The colliders' compiled ``geom_margin`` and ``geom_gap``."""
        # A parked pool body gets back its compiled inertial properties, so that nothing an
        # episode leaves behind reaches the next one.
        b = bodies
        self._parked_inertials = {
            "body_mass": m.body_mass[b].copy(),
            "body_inertia": m.body_inertia[b].copy(),
            "body_ipos": m.body_ipos[b].copy(),
            "body_iquat": m.body_iquat[b].copy(),
            "body_subtreemass": m.body_subtreemass[b].copy(),
            "body_invweight0": m.body_invweight0[b].copy(),
            "dof_armature": m.dof_armature[self.dofs6].copy(),
            "dof_M0": m.dof_M0[self.dofs6].copy(),
            "dof_invweight0": m.dof_invweight0[self.dofs6].copy(),
        }

    def park(self, i: int) -> None:
        """Hides pool body ``i`` and gives it back its compiled inertia (model only: ``mj_resetData``
        puts it at its park position, ``qpos0``)."""
        m = self.model
        body = self.bodies[i]
        for g in self.geoms[i]:
            hide_geom(m, g)
        m.body_gravcomp[body] = 1.0
        m.dof_damping[self.dofs6[i]] = 0.0
        m.geom_margin[self.colliders[i]] = self.collider_margin_gap[0][i]
        m.geom_gap[self.colliders[i]] = self.collider_margin_gap[1][i]
        m.body_contype[body], m.body_conaffinity[body] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        for name, values in self._parked_inertials.items():
            index = self.dofs6[i] if name.startswith("dof_") else body
            getattr(m, name)[index] = values[i]
        # No BVH refresh: hidden geoms keep their positions and shrink, so stale boxes still contain them.

    def set_free_body_constants(self, i: int) -> None:
        """The derived constants ``mj_setConst`` would give pool body ``i`` after a change of its
        mass, inertia or armature.

        A pool body is a free body alone in its kinematic tree with its centre of mass at its
        origin and principal axes along its frame, so at ``qpos0`` its mass matrix is diagonal,
        ``(m, m, m, Ixx, Iyy, Izz)`` plus the joint's armature, and the constants have closed forms
        (a test compares them with ``mj_setConst``). ``mj_setConst`` itself costs 0.24 ms, a third
        of a spawn; the model-wide statistics it also refreshes (``stat.meaninertia``, ...) stay as
        compiled.
        """
        m = self.model
        body, dofs = self.bodies[i], self.dofs6[i]
        diagonal = np.concatenate([np.full(3, m.body_mass[body]), m.body_inertia[body]]) + m.dof_armature[dofs]
        m.body_subtreemass[body] = m.body_mass[body]
        m.dof_M0[dofs] = diagonal
        translation, rotation = float(np.mean(1.0 / diagonal[:3])), float(np.mean(1.0 / diagonal[3:]))
        m.dof_invweight0[dofs[:3]] = translation
        m.dof_invweight0[dofs[3:]] = rotation
        m.body_invweight0[body] = [translation, rotation]

    def activate(
        self,
        i: int,
        shape: VegetableShape,
        geometry: SliceGeometry,
        held_end_x: float,
        kerf_m: float,
        axis_z: float,
        push_velocity: np.ndarray,
    ) -> int:
        """Makes pool body ``i`` the span ``geometry`` of ``shape`` (held end at world x ``held_end_x``).

        The body's cylinders follow the radius profile over the span (up to three skin segments --
        one where the profile is straight -- plus flesh-coloured cut faces), its mass and inertia
        are those of that solid at the vegetable's density, and it starts where the material was,
        ``kerf_m`` further out, on the axis at height ``axis_z``, moving with ``push_velocity``
        (linear xyz, angular xyz).

        Returns:
            The body's collider geom.
        """
        m, d = self.model, self.data
        u0, u1 = geometry.u_start, geometry.u_end
        thickness = u1 - u0
        face = min(scene.CUT_FACE_THICKNESS_M, 0.25 * thickness)
        outer_face = face if geometry.outer_is_cut else 0.0
        skin0, skin1 = u0 + face, u1 - outer_face
        parts: list[tuple[float, float, float, tuple[float, ...]]] = []  # (radius, u_a, u_b, rgba)
        parts.append((float(shape.radius_at(u0)), u0, skin0, shape.flesh_rgba))
        edges = np.linspace(skin0, skin1, scene.SLICE_SKIN_SEGMENTS + 1)
        skin_radii = shape.radius_at(0.5 * (edges[:-1] + edges[1:]))
        n_skins = 0
        for a, b, radius in zip(edges[:-1], edges[1:], skin_radii.tolist(), strict=True):
            if n_skins and parts[-1][0] == radius:
                # One cylinder for a straight stretch: the same solid, a draw call less a frame.
                parts[-1] = (radius, parts[-1][1], b, shape.skin_rgba)
            else:
                parts.append((radius, a, b, shape.skin_rgba))
                n_skins += 1
        if outer_face > 0:
            parts.append((float(shape.radius_at(u1)), skin1, u1, shape.flesh_rgba))
        radii = np.array([p[0] for p in parts])
        lengths = np.array([p[2] - p[1] for p in parts])
        centers = np.array([0.5 * (p[1] + p[2]) for p in parts])
        masses = shape.density_kg_m3 * np.pi * radii**2 * lengths
        total_mass = float(np.sum(masses))
        com_u = float(np.sum(masses * centers) / total_mass)
        ixx = float(np.sum(0.5 * masses * radii**2))
        iyy = float(np.sum(masses * (3 * radii**2 + lengths**2) / 12 + masses * (centers - com_u) ** 2))
        geoms = self.geoms[i]
        # Geom order: skins, inner face, outer face (scene.slice_geom_names).
        order = [scene.SLICE_SKIN_SEGMENTS] + list(range(n_skins))
        for k in range(n_skins, scene.SLICE_SKIN_SEGMENTS):
            hide_geom(m, geoms[k])
        if outer_face > 0:
            order.append(scene.SLICE_SKIN_SEGMENTS + 1)
        else:
            hide_geom(m, geoms[scene.SLICE_SKIN_SEGMENTS + 1])
        for (radius, a, b, rgba), k in zip(parts, order, strict=True):
            g = geoms[k]
            show_geom(m, g, 0, 0)  # visual only
            set_cylinder(m, g, radius, 0.5 * (b - a), 0.5 * (a + b) - com_u, rgba)
        collider = geoms[-1]
        set_cylinder(m, collider, float(np.max(radii)), 0.5 * thickness, 0.5 * (u0 + u1) - com_u, (0, 0, 0, 0))
        # The collider stays in the hidden group: it only collides.
        m.geom_contype[collider], m.geom_conaffinity[collider] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        body = self.bodies[i]
        self._bvh.refresh(body)
        m.body_contype[body], m.body_conaffinity[body] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        m.body_mass[body] = total_mass
        m.body_inertia[body] = [ixx, iyy, iyy]
        m.body_ipos[body] = 0.0
        m.body_iquat[body] = [1.0, 0.0, 0.0, 0.0]
        m.body_gravcomp[body] = 0.0
        # Derived constants (body_subtreemass, dof_invweight0, ...) follow the new mass.
        self.set_free_body_constants(i)
        qa, da = self.qpos_adr[i], self.dof_adr[i]
        # Angular damping about the slice's own axis (free-joint angular dofs are body-local)
        # stands in for a wet slice's rolling resistance on wood: without it a disc pushed
        # sideways rolls off the board (condim-6 rolling friction costs ~2x per step). Tipping
        # about the other axes is barely damped, so a slice on its rim falls over promptly.
        m.dof_damping[da : da + 3] = 0.0
        m.dof_damping[da + 3 : da + 6] = np.array(
            [ROLL_DAMPING_RATE * ixx, TIP_DAMPING_RATE * iyy, TIP_DAMPING_RATE * iyy]
        )
        d.qpos[qa : qa + 3] = [held_end_x + com_u + kerf_m, 0.0, axis_z]
        d.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[da : da + 6] = push_velocity
        return collider

    def extent_m(self, i: int) -> float:
        """Axial thickness of active body ``i`` measured from its geoms (for tests and checks)."""
        m = self.model
        lo, hi = np.inf, -np.inf
        for g in self.geoms[i]:
            if m.geom_group[g] == HIDDEN_GROUP:
                continue
            lo = min(lo, m.geom_pos[g][0] - m.geom_size[g][1])
            hi = max(hi, m.geom_pos[g][0] + m.geom_size[g][1])
        return float(hi - lo)
