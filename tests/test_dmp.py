"""Tests of the joint-space DMP: fitting, generalisation, cached rollouts, persistence, inputs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from slice_env.dmp import AMPLITUDE_EPS, DMPConfig, JointDMP, fit_error

DT = 0.004
N_JOINTS = 6


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _make_demos(seed: int = 0, n: int = 10, return_joint: int | None = None) -> list[np.ndarray]:
    """Min-jerk strokes plus a bump, varied per demo in start, goal, bump size and duration.

    The bump is ``sin(pi * sigma)`` of the min-jerk profile ``sigma`` rather than of time, so
    every demo starts and ends at rest, as a real stroke does. ``return_joint`` makes that joint
    go out and come back to exactly its start (amplitude 0) with a fixed bump.
    """
    rng = np.random.default_rng(seed)
    start = rng.uniform(-1.0, 1.0, N_JOINTS)
    amplitude = rng.uniform(0.4, 1.0, N_JOINTS) * rng.choice([-1.0, 1.0], N_JOINTS)
    bump = rng.uniform(-0.15, 0.15, N_JOINTS)
    demos = []
    for _ in range(n):
        n_samples = round(rng.uniform(0.8, 1.2) / DT) + 1
        sigma = _min_jerk(np.linspace(0.0, 1.0, n_samples))[:, None]
        y0 = start + rng.uniform(-0.05, 0.05, N_JOINTS)
        goal = start + amplitude + rng.uniform(-0.05, 0.05, N_JOINTS)
        bumps = bump * rng.uniform(0.8, 1.2)
        if return_joint is not None:
            goal[return_joint] = y0[return_joint]
            bumps[return_joint] = 0.3
        demos.append(y0 + (goal - y0) * sigma + bumps * np.sin(np.pi * sigma))
    return demos


@pytest.fixture(scope="module")
def demos() -> list[np.ndarray]:
    return _make_demos()


@pytest.fixture(scope="module")
def dmp(demos: list[np.ndarray]) -> JointDMP:
    return JointDMP.fit(demos, DT)


def _reference_rollout(
    dmp: JointDMP,
    y0: np.ndarray,
    goal: np.ndarray,
    n_steps: int,
    duration_s: float,
    substeps: int = 80,
) -> tuple[np.ndarray, np.ndarray]:
    """Slow direct RK4 integration of the full DMP ODE for these y0 and goal, in time."""
    cfg = dmp.config
    amplitude = goal - y0
    scale = np.where(np.abs(amplitude) < AMPLITUDE_EPS, 1.0, amplitude)
    if not cfg.amplitude_scaling:
        scale = np.ones_like(amplitude)
    hoffmann = cfg.formulation == "hoffmann"
    tau = duration_s
    n_fine = (n_steps - 1) * substeps
    h = tau / n_fine
    forcing = dmp._unit_forcing(np.linspace(0.0, 1.0, 2 * n_fine + 1)) * scale

    # Hoffmann et al. 2009: the spring's pull is faded in with the canonical phase x(s).
    phase = np.exp(-cfg.alpha_x * np.linspace(0.0, 1.0, 2 * n_fine + 1))
    onset = (
        -(cfg.alpha_z * cfg.beta_z) * np.outer(phase, amplitude) if hoffmann else np.zeros((2 * n_fine + 1, len(y0)))
    )
    drive = forcing + onset

    def deriv(y: np.ndarray, z: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return z / tau, (cfg.alpha_z * (cfg.beta_z * (goal - y) - z) + f) / tau

    y = y0.copy()
    z = np.zeros_like(y0)
    positions, velocities = [y.copy()], [z / tau]
    for i in range(n_fine):
        k1 = deriv(y, z, drive[2 * i])
        k2 = deriv(y + h / 2 * k1[0], z + h / 2 * k1[1], drive[2 * i + 1])
        k3 = deriv(y + h / 2 * k2[0], z + h / 2 * k2[1], drive[2 * i + 1])
        k4 = deriv(y + h * k3[0], z + h * k3[1], drive[2 * i + 2])
        y = y + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        z = z + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        if (i + 1) % substeps == 0:
            positions.append(y.copy())
            velocities.append(z / tau)
    return np.array(positions), np.array(velocities)


def test_reproduces_demos(demos: list[np.ndarray], dmp: JointDMP) -> None:
    # One DMP cannot reproduce all ten demos exactly: after amplitude normalisation they still
    # differ (bump size +-20 %, start/goal +-5 cm-equivalent), so the fit is their average shape.
    # Measured 0.0064 rad, 0.85 % of the mean amplitude 0.76 rad; the bound leaves 2x margin.
    typical_amplitude = float(np.mean([np.abs(d[-1] - d[0]).mean() for d in demos]))
    error = fit_error(dmp, demos, DT)
    assert error < 0.013
    assert error < 0.02 * typical_amplitude
    assert dmp.duration_s == pytest.approx(np.mean([(len(d) - 1) * DT for d in demos]))


def test_reproduces_a_single_demo_closely(demos: list[np.ndarray]) -> None:
    # With one demo the only errors are basis approximation and finite differences:
    # measured 6.8e-5 rad for a 0.75 rad movement.
    single = JointDMP.fit([demos[0]], DT)
    assert fit_error(single, [demos[0]], DT) < 2e-4


def test_generalises_to_new_start_and_goal(dmp: JointDMP) -> None:
    rng = np.random.default_rng(7)
    y0 = rng.uniform(-1.0, 1.0, N_JOINTS)
    goal = y0 + rng.uniform(0.4, 1.0, N_JOINTS) * rng.choice([-1.0, 1.0], N_JOINTS)
    positions, velocities = dmp.rollout(y0, goal, 100, 1.0)
    assert positions.shape == velocities.shape == (100, N_JOINTS)
    assert np.array_equal(positions[0], y0)
    assert np.array_equal(velocities[0], np.zeros(N_JOINTS))
    # Measured: end error <= 3.7e-5 of the amplitude, end speed 5e-5 rad/s (peak 1.9 rad/s).
    assert np.all(np.abs(positions[-1] - goal) <= 2e-4 * np.abs(goal - y0))
    assert np.max(np.abs(velocities[-1])) < 1e-3
    # The velocities are the time derivative of the positions.
    dt = 1.0 / 99
    np.testing.assert_allclose(
        np.gradient(positions, dt, axis=0)[1:-1], velocities[1:-1], atol=0.02 * np.abs(velocities).max()
    )


def test_duration_only_rescales_velocities(dmp: JointDMP) -> None:
    y0 = np.zeros(N_JOINTS)
    goal = np.linspace(-0.5, 0.7, N_JOINTS)
    pos1, vel1 = dmp.rollout(y0, goal, 60, 1.0)
    pos2, vel2 = dmp.rollout(y0, goal, 60, 2.0)
    pos_default, _ = dmp.rollout(y0, goal, 60)
    np.testing.assert_array_equal(pos1, pos2)
    np.testing.assert_array_equal(pos1, pos_default)
    np.testing.assert_allclose(vel2, vel1 / 2, rtol=1e-15, atol=1e-15)


def test_cached_rollout_matches_direct_integration(dmp: JointDMP) -> None:
    rng = np.random.default_rng(3)
    y0 = rng.uniform(-1.0, 1.0, N_JOINTS)
    goal = y0 + rng.uniform(-1.0, 1.0, N_JOINTS)
    goal[1] = y0[1]  # amplitude 0: forcing scaled by 1, the additive term of the cache
    goal[4] = y0[4] + 0.5 * AMPLITUDE_EPS  # tiny but non-zero amplitude, same regime
    positions, velocities = dmp.rollout(y0, goal, 101, 1.3)
    ref_positions, ref_velocities = _reference_rollout(dmp, y0, goal, 101, 1.3)
    # Measured differences: 8e-13 rad (positions), 2e-11 rad/s (velocities).
    np.testing.assert_allclose(positions, ref_positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(velocities, ref_velocities, rtol=0, atol=1e-9)
    # A cache hit returns the same numbers.
    again = dmp.rollout(y0, goal, 101, 1.3)
    np.testing.assert_array_equal(again[0], positions)
    np.testing.assert_array_equal(again[1], velocities)


def test_zero_weights_give_the_critically_damped_step_response() -> None:
    config = DMPConfig(n_basis=5)
    dmp = JointDMP(np.zeros((2, 5)), config, 0.8)
    y0 = np.array([0.2, -1.0])
    goal = np.array([1.1, -0.4])
    positions, velocities = dmp.rollout(y0, goal, 41)
    s = np.linspace(0.0, 1.0, 41)[:, None]
    omega = config.alpha_z / 2  # beta_z = alpha_z / 4: double root at -alpha_z / 2 per unit phase
    step = 1 - (1 + omega * s) * np.exp(-omega * s)
    np.testing.assert_allclose(positions, y0 + step * (goal - y0), rtol=0, atol=1e-10)
    np.testing.assert_allclose(velocities, omega**2 * s * np.exp(-omega * s) * (goal - y0) / 0.8, rtol=0, atol=1e-9)


def test_joint_returning_to_its_start_is_reproduced() -> None:
    demos = _make_demos(seed=1, return_joint=2)
    dmp = JointDMP.fit(demos, DT)
    for demo in demos[:3]:
        positions, _ = dmp.rollout(demo[0], demo[-1], len(demo), (len(demo) - 1) * DT)
        assert positions[0, 2] == demo[0, 2]
        # The out-and-back bump (0.3 rad) is reproduced, not flattened; measured error 1.8e-4 rad.
        assert np.max(np.abs(positions[:, 2] - demo[:, 2])) < 2e-3
        assert np.ptp(positions[:, 2]) > 0.25


def test_fit_is_deterministic(demos: list[np.ndarray]) -> None:
    first = JointDMP.fit(demos, DT)
    second = JointDMP.fit([d.copy() for d in demos], DT)
    assert np.array_equal(first.weights, second.weights)
    assert first.duration_s == second.duration_s


def test_save_load_round_trip(tmp_path: Path, dmp: JointDMP) -> None:
    path = tmp_path / "stroke.json"
    path.write_text("old contents")
    dmp.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stroke.json"]  # no temp file left
    json.loads(path.read_text())
    loaded = JointDMP.load(path)
    assert loaded.config == dmp.config
    assert loaded.duration_s == dmp.duration_s
    assert np.array_equal(loaded.weights, dmp.weights)
    y0 = np.linspace(-0.3, 0.3, N_JOINTS)
    goal = np.linspace(0.5, -0.5, N_JOINTS)
    fresh = JointDMP.from_dict(dmp.to_dict())
    for n_steps in (100, 37):
        expected = fresh.rollout(y0, goal, n_steps)
        actual = loaded.rollout(y0, goal, n_steps)
        assert np.array_equal(expected[0], actual[0])
        assert np.array_equal(expected[1], actual[1])


@pytest.mark.parametrize(
    ("contents", "reason"),
    [
        ("{not json", "not valid JSON"),
        ('{"weights": [[1.0]]}', "not a JointDMP file"),
        ("[1, 2, 3]", "not a JointDMP file"),
    ],
)
def test_load_rejects_non_dmp_files(tmp_path: Path, contents: str, reason: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(contents)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + reason):
        JointDMP.load(path)


def test_load_rejects_binary_garbage(tmp_path: Path) -> None:
    path = tmp_path / "garbage.json"
    path.write_bytes(b"\xff\xfe\x00\x9c garbage")
    with pytest.raises(ValueError, match=re.escape(str(path))):
        JointDMP.load(path)


def test_load_rejects_inconsistent_weights(tmp_path: Path, dmp: JointDMP) -> None:
    d = dmp.to_dict()
    d["weights"] = [row[:-1] for row in d["weights"]]
    path = tmp_path / "short.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*shape"):
        JointDMP.load(path)


def test_fit_rejects_bad_demos(demos: list[np.ndarray]) -> None:
    with pytest.raises(ValueError, match="mismatched joint counts: demo 1 has 5 joints"):
        JointDMP.fit([demos[0], demos[1][:, :5]], DT)
    with pytest.raises(ValueError, match="demo 1 has 2 samples; need at least 3"):
        JointDMP.fit([demos[0], demos[1][:2]], DT)
    with pytest.raises(ValueError, match="empty"):
        JointDMP.fit([], DT)
    with pytest.raises(ValueError, match="2-D"):
        JointDMP.fit([demos[0][:, 0]], DT)
    with pytest.raises(ValueError, match="dt"):
        JointDMP.fit(demos, 0.0)
    with pytest.raises(ValueError, match="joints, the DMP has"):
        fit_error(JointDMP.fit(demos, DT), [d[:, :5] for d in demos], DT)


def test_rollout_rejects_bad_input(dmp: JointDMP) -> None:
    y0 = np.zeros(N_JOINTS)
    with pytest.raises(ValueError, match="y0 must have shape"):
        dmp.rollout(np.zeros(5), y0, 10)
    with pytest.raises(ValueError, match="n_steps"):
        dmp.rollout(y0, y0, 1)
    with pytest.raises(ValueError, match="duration_s"):
        dmp.rollout(y0, y0, 10, -1.0)
    with pytest.raises(ValueError, match="n_basis"):
        DMPConfig(n_basis=1)


HOFFMANN = DMPConfig(amplitude_scaling=False, formulation="hoffmann")


def test_hoffmann_cached_rollout_matches_direct_integration(demos: list[np.ndarray]) -> None:
    dmp = JointDMP.fit(demos, DT, HOFFMANN)
    rng = np.random.default_rng(5)
    y0 = rng.uniform(-1.0, 1.0, N_JOINTS)
    goal = y0 + rng.uniform(-1.0, 1.0, N_JOINTS)
    positions, velocities = dmp.rollout(y0, goal, 101, 0.9)
    ref_positions, ref_velocities = _reference_rollout(dmp, y0, goal, 101, 0.9)
    np.testing.assert_allclose(positions, ref_positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(velocities, ref_velocities, rtol=0, atol=1e-9)


def test_hoffmann_reproduces_demos_and_starts_smoothly(demos: list[np.ndarray]) -> None:
    classic = JointDMP.fit(demos, DT, DMPConfig(amplitude_scaling=False))
    hoffmann = JointDMP.fit(demos, DT, HOFFMANN)
    assert fit_error(hoffmann, demos, DT) < 0.013
    # A goal far from every demo: the classic form's spring jumps to full strength at t=0 while the
    # absolute forcing no longer cancels it; Hoffmann's fades the spring in.
    y0 = np.zeros(N_JOINTS)
    goal = np.full(N_JOINTS, -1.5)
    accel = {}
    for name, dmp in (("classic", classic), ("hoffmann", hoffmann)):
        _, vel = dmp.rollout(y0, goal, 201, 1.0)
        accel[name] = float(np.max(np.abs(np.diff(vel[:6], axis=0)))) / (1.0 / 200)
    assert accel["hoffmann"] < 0.2 * accel["classic"]


def test_hoffmann_needs_absolute_forcing() -> None:
    with pytest.raises(ValueError, match="amplitude_scaling"):
        DMPConfig(formulation="hoffmann")
    with pytest.raises(ValueError, match="formulation"):
        DMPConfig(formulation="other")
