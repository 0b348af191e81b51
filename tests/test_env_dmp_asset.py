"""The shipped cutting-stroke DMP (``slice_env/assets/cutting_dmp.json``): reproducible from its
generator, and usable for strokes it was not fitted to."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slice_env import scene
from slice_env.cutting import DURATIONS
from slice_env.dmp import STROKE_BOTTOM_Z, JointDMP, fit_cutting_dmp, generate_demonstrations, load_cutting_dmp
from slice_env.physics import CUTTING_ARM_SEED, SlicePhysics


@pytest.fixture(scope="module")
def physics() -> SlicePhysics:
    model, names = scene.compile_scene()
    return SlicePhysics(model, names)


@pytest.fixture(scope="module")
def shipped() -> JointDMP:
    return load_cutting_dmp()


def _stroke_goals(physics: SlicePhysics, x: float, top: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint poses above the vegetable and at the stroke's bottom, as the controller solves them."""
    q_above = physics.solve_ik(physics.cutting_arm, np.array([x, 0.0, top]), CUTTING_ARM_SEED)
    q_bottom = physics.solve_ik(physics.cutting_arm, np.array([x, 0.0, STROKE_BOTTOM_Z]), q_above)
    return q_above, q_bottom


def _stroke_steps() -> int:
    return int(round(DURATIONS["stroke"] / scene.TIMESTEP_S)) + 1


def test_fit_reproduces_the_shipped_asset(tmp_path: Path, shipped: JointDMP) -> None:
    out = tmp_path / "cutting_dmp.json"
    fitted = fit_cutting_dmp(seed=0, out=out)
    assert fitted.config == shipped.config
    assert fitted.n_joints == shipped.n_joints == 6
    assert fitted.weights.shape == shipped.weights.shape == (6, shipped.config.n_basis)
    assert fitted.duration_s == pytest.approx(shipped.duration_s, rel=0, abs=1e-12)
    scale = float(np.max(np.abs(shipped.weights)))
    # Tight: the same demonstrations and the same linear solve; only a different BLAS could move
    # the last bits (bitwise equal on this machine).
    np.testing.assert_allclose(fitted.weights, shipped.weights, rtol=1e-10, atol=1e-10 * scale)
    # What fit_cutting_dmp(out=...) wrote is what it returned, bit for bit.
    reloaded = load_cutting_dmp(out)
    assert np.array_equal(reloaded.weights, fitted.weights)
    assert reloaded.config == fitted.config and reloaded.duration_s == fitted.duration_s


def test_fit_depends_on_the_seed(shipped: JointDMP) -> None:
    other = fit_cutting_dmp(seed=1)
    assert other.config == shipped.config
    assert not np.allclose(other.weights, shipped.weights, rtol=1e-3, atol=0.0)


# Strokes the DMP was not fitted to: tool x along the cutting zone, start height a vegetable's top
# plus the controller's lift clearance.
NEW_STROKES = [(-0.05, 0.072), (-0.1, 0.08), (0.0, 0.065), (-0.15, 0.07)]


@pytest.mark.parametrize(("x", "top"), NEW_STROKES)
def test_shipped_rollout_starts_at_y0_and_ends_at_the_goal(physics, shipped, x: float, top: float) -> None:
    y0, goal = _stroke_goals(physics, x, top)
    assert np.max(np.abs(goal - y0)) > 0.05  # a real movement, not a near no-op
    positions, velocities = shipped.rollout(y0, goal, _stroke_steps(), DURATIONS["stroke"])
    assert positions.shape == velocities.shape == (_stroke_steps(), 6)
    assert np.array_equal(positions[0], y0)
    assert np.all(velocities[0] == 0.0)
    # Measured: <= 0.25 mrad with alpha_x = 8 (the phase is 3e-4 at t = tau).
    assert np.max(np.abs(positions[-1] - goal)) < 1e-3
    # In the workspace: the edge comes down to the board, and it descends monotonically through
    # the heights where vegetable axes lie (the controller finds the crossing by bisection).
    edge_z = np.array([physics.edge_z(physics.forward_sites(physics.cutting_arm, q)) for q in positions])
    assert edge_z[0] == pytest.approx(top, abs=1e-6)
    assert abs(edge_z[-1] - STROKE_BOTTOM_Z) < 1e-3
    # (Vegetable axes lie 16-35 mm above the board; the first samples may rise by a few um.)
    band = (edge_z[:-1] > scene.BOARD_TOP_Z + 0.01) & (edge_z[:-1] < min(scene.BOARD_TOP_Z + 0.045, top - 0.002))
    assert band.sum() >= 10
    assert np.all(np.diff(edge_z)[band] < 0)
    assert np.max(np.diff(edge_z)) < 1e-4


def test_demonstrations_and_the_shipped_stroke_end_at_rest(physics, shipped) -> None:
    demos = generate_demonstrations(physics, np.random.default_rng(0))
    for demo in demos:
        speed = np.abs(np.gradient(demo, scene.TIMESTEP_S, axis=0))
        assert np.max(speed[[0, -1]]) < 0.02 * np.max(speed), "demonstration does not start/end at rest"
    for x, top in NEW_STROKES:
        y0, goal = _stroke_goals(physics, x, top)
        _, velocities = shipped.rollout(y0, goal, _stroke_steps(), DURATIONS["stroke"])
        assert np.max(np.abs(velocities[-1])) < 0.05 * np.max(np.abs(velocities))


# Strokes of the largest tomatoes: the lift height (top + clearance) reaches 0.102 m.
HIGH_STROKES = [(0.0, 0.095), (0.01, 0.1), (0.02, 0.102)]


@pytest.mark.parametrize(("x", "top"), HIGH_STROKES)
def test_shipped_rollout_ends_at_the_goal_for_high_strokes(physics, shipped, x: float, top: float) -> None:
    y0, goal = _stroke_goals(physics, x, top)
    positions, _ = shipped.rollout(y0, goal, _stroke_steps(), DURATIONS["stroke"])
    assert np.array_equal(positions[0], y0)
    # Measured: <= 0.25 mrad with alpha_x = 8 (the phase is 3e-4 at t = tau).
    assert np.max(np.abs(positions[-1] - goal)) < 1e-3
