"""Joint-space discrete DMPs (fitting to demonstrations, cached fast rollouts, JSON persistence) and the cutting stroke's DMP.

One Dynamic Movement Primitive (Ijspeert, Nakanishi, Hoffmann, Pastor, Schaal 2013) per joint, all
joints sharing one canonical system. With ``tau`` the movement duration, per joint::

    tau * dx = -alpha_x * x                      x(0) = 1, so x(tau) = exp(-alpha_x)
    tau * dz = alpha_z * (beta_z * (g - y) - z) + f(x)
    tau * dy = z                                 y(0) = y0, z(0) = 0
    f(x)     = x * (sum_i psi_i(x) w_i / sum_i psi_i(x)) * k,   k = g - y0

with Gaussian basis functions ``psi_i(x) = exp(-h_i (x - c_i)^2)``.

Amplitude scaling ``k``
    The forcing term is scaled by the amplitude ``g - y0`` so that a DMP fitted to one movement
    generalises to other starts and goals. Where ``|g - y0| < 1e-6`` (``AMPLITUDE_EPS``) the
    scaling is 1 instead, both when fitting and when rolling out: the forcing term then acts in
    absolute units (rad). This keeps a joint that returns to its start (e.g. a wrist that lifts
    and comes back) from having its forcing target divided by ~0. The flip side: the scale jumps
    from ~1e-6 to 1 at the threshold, so a joint whose demos *did* move, rolled out with
    ``g == y0``, plays its per-radian forcing profile unscaled and makes a large out-and-back
    excursion (0.7 rad for the 0.76 rad demos of the tests), while ``g - y0 = 2e-6`` keeps it
    still. Keep each joint in the same regime in demos and rollouts; to hold a joint, give it a
    goal ``AMPLITUDE_EPS`` or more away, or overwrite its column after the rollout.

Fitting
    Each demo is time-normalised to the phase ``s = t / tau_i in [0, 1]`` with its own duration
    ``tau_i = (T_i - 1) dt``; velocities and accelerations come from ``np.gradient`` (second-order
    edges). The forcing target ``tau_i^2 ydd - alpha_z (beta_z (g - y) - tau_i yd)`` divided by
    ``k`` is regressed onto the features ``x psi_i(x) / sum psi(x)`` of all samples of all demos
    (longer demos thus weigh more), by ridge regression with penalty
    ``ridge * mean(diag(Phi^T Phi))`` so that ``ridge`` is a relative, unit-free number. The basis
    is shared by all joints, so one linear solve with one right-hand side per joint fits them all.

Fast rollouts
    In the phase ``s = t / tau`` the ODE reads ``y' = z, z' = alpha_z (beta_z (g - y) - z) + f``:
    it does not depend on ``tau``, which only divides velocities (``dy/dt = z / tau``). For fixed
    weights it is linear in ``(y0, g)`` and the forcing, so per joint::

        y(s) = y0 + Q(s) (g - y0) + R_j(s) k_j

    where ``Q`` is the (joint-independent) response of the spring-damper to a unit goal step and
    ``R_j`` the response of joint ``j`` to its unit-amplitude forcing term. ``k_j`` is ``g - y0``
    or, for tiny amplitudes, 1 -- so the tiny-amplitude case is the same formula with an additive
    ``R_j`` term and stays exact. ``Q, R`` and their phase derivatives are integrated once per
    ``n_steps`` (classical RK4 with at least ``_FINE_STEPS`` steps over the movement, which is
    accurate to ~1e-12 for the default gains) and cached; a rollout is then a few array
    multiply-adds. ``Q(0) = R(0) = 0`` exactly, so ``positions[0] == y0`` bit for bit.

End of the movement
    At ``t = tau`` the canonical phase is ``exp(-alpha_x)`` (1.8 % for the default), not 0, and
    the critically damped spring has not fully settled (``1 - Q(1) = (1 + alpha_z / 2)
    exp(-alpha_z / 2) = 5e-5`` for the default gains). For demos that end at rest the final
    position is within a few 1e-5 of the amplitude of the goal (guaranteed by nothing but the fit:
    the tests check 2e-4) and the final velocity is near zero; ``tests/test_dmp.py`` has the
    measured figures.

The cutting stroke
    ``generate_demonstrations`` makes the strokes a person guiding the arm might give (inverse
    kinematics of the nominal tool site, ``SlicePhysics.solve_ik``), ``fit_cutting_dmp`` fits one
    DMP to them, and ``load_cutting_dmp`` loads the fitted asset the package ships
    (``assets/cutting_dmp.json``). ``python -m slice_env.dmp`` refits and writes it (seed 0
    reproduces it).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from slice_env import scene
from slice_env.atomic import atomic_write
from slice_env.physics import CUTTING_ARM_SEED, SlicePhysics
from slice_env.vegetables import CUCUMBER_LENGTH_RANGE_M

AMPLITUDE_EPS = 1e-6
"""Amplitudes ``|g - y0|`` below this (rad) scale the forcing term by 1 instead of ``g - y0``."""

_FORMAT = "slice_env.JointDMP"
_VERSION = 1

# RK4 steps over the whole movement (phase 0..1) when filling the response cache. The stiffest
# time scale is 2 / alpha_z in phase units and the narrowest basis function is ~1/n_basis wide,
# so 4096 steps leave the integration error far below what any test or controller can see.
_FINE_STEPS = 4096
# Distinct n_steps values kept in the response cache; a controller uses one or two.
_CACHE_SIZE = 32


def _is_real(value: object) -> bool:
    # Defined before DMPConfig: its default instance in JointDMP.fit is built at import time.
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


@dataclass(frozen=True)
class DMPConfig:
    """Hyper-parameters of a :class:`JointDMP`.

    Attributes:
        n_basis: Gaussian basis functions per joint (at least 2).
        alpha_z: Spring gain of the transformation system.
        beta_z: Damper gain; ``alpha_z / 4`` makes the system critically damped.
        alpha_x: Decay of the canonical system; the phase goes from 1 to ``exp(-alpha_x)`` over
            the movement.
        ridge: Ridge penalty relative to the mean diagonal of ``Phi^T Phi`` (unit-free).
        amplitude_scaling: Scale the forcing term by ``g - y0`` (the classic DMP, for movements
            whose joints all travel well away from their start). ``False`` keeps it in absolute
            units for every joint: the right choice when some joints barely move, or move by
            amounts whose sign differs between demos, as in a vertical cut across a workspace.
        formulation: ``"ijspeert"`` (the classic transformation system above) or ``"hoffmann"``
            (Hoffmann, Pastor, Park, Schaal 2009): the spring's pull toward the goal is faded in
            with the phase, ``alpha_z beta_z ((g - y) - (g - y0) x)``, so a rollout to a new goal
            starts without the acceleration jump of the classic form; its forcing term is in
            absolute units (``amplitude_scaling`` must be ``False``).

    Raises:
        TypeError: If ``n_basis`` is not an int.
        ValueError: If a value is out of range or not finite.
    """

    n_basis: int = 25
    alpha_z: float = 25.0
    beta_z: float = 6.25
    alpha_x: float = 4.0
    ridge: float = 1e-6
    amplitude_scaling: bool = True
    formulation: str = "ijspeert"

    def __post_init__(self) -> None:
        if self.formulation not in ("ijspeert", "hoffmann"):
            raise ValueError(f"DMPConfig.formulation must be 'ijspeert' or 'hoffmann', got {self.formulation!r}")
        if self.formulation == "hoffmann" and self.amplitude_scaling:
            raise ValueError("DMPConfig: the 'hoffmann' formulation needs amplitude_scaling=False")
        if isinstance(self.n_basis, bool) or not isinstance(self.n_basis, (int, np.integer)):
            raise TypeError(f"DMPConfig.n_basis must be an int, got {self.n_basis!r}")
        if self.n_basis < 2:
            raise ValueError(f"DMPConfig.n_basis must be >= 2, got {self.n_basis}")
        for name in ("alpha_z", "beta_z", "alpha_x"):
            value = getattr(self, name)
            if not _is_real(value) or not value > 0 or not math.isfinite(value):
                raise ValueError(f"DMPConfig.{name} must be a finite number > 0, got {value!r}")
        if not _is_real(self.ridge) or not self.ridge >= 0 or not math.isfinite(self.ridge):
            raise ValueError(f"DMPConfig.ridge must be a finite number >= 0, got {self.ridge!r}")


class JointDMP:
    """``n_joints`` independent DMPs sharing one canonical system.

    Attributes:
        config: The hyper-parameters.
        duration_s: Default movement duration of :meth:`rollout` (s).
    """

    def __init__(self, weights: np.ndarray, config: DMPConfig, duration_s: float) -> None:
        """Builds a DMP from its weights.

        Args:
            weights: Basis weights, shape ``(n_joints, config.n_basis)``.
            config: The hyper-parameters the weights were fitted with.
            duration_s: Default movement duration (s), > 0.

        Raises:
            TypeError: If ``config`` is not a :class:`DMPConfig`.
            ValueError: If the weights have the wrong shape or are not finite, or the duration is
                not a positive finite number.
        """
        if not isinstance(config, DMPConfig):
            raise TypeError(f"config must be a DMPConfig, got {type(config).__name__}")
        w = np.array(weights, dtype=np.float64)
        if w.ndim != 2 or w.shape[0] < 1 or w.shape[1] != config.n_basis:
            raise ValueError(f"weights must have shape (n_joints, {config.n_basis}), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("weights must be finite")
        # The response cache depends on the weights, so they must not change under it.
        w.setflags(write=False)
        self._weights = w
        self.config = config
        self.duration_s = _positive_duration(duration_s, "duration_s")
        self._centers, self._widths = _basis(config)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def weights(self) -> np.ndarray:
        """Read-only basis weights, shape ``(n_joints, n_basis)``."""
        return self._weights

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self._weights.shape[0]

    @classmethod
    def fit(cls, demos: list[np.ndarray], dt: float, config: DMPConfig = DMPConfig()) -> JointDMP:
        """Fits one DMP per joint to several demonstrations.

        Args:
            demos: Joint positions, each of shape ``(T_i, n_joints)`` with ``T_i >= 3`` sampled
                every ``dt`` seconds; lengths (durations) may differ, joint counts may not.
            dt: Sample period (s).
            config: Hyper-parameters.

        Returns:
            The fitted DMP; its ``duration_s`` is the mean demo duration.

        Raises:
            ValueError: On an empty demo list, a demo that is not 2-D, has fewer than 3 samples,
                non-finite values or a different joint count than the first demo, or a bad ``dt``.
            TypeError: If ``demos`` is not a list (or tuple) of arrays.
        """
        arrays = _check_demos(demos)
        dt = _positive_duration(dt, "dt")
        centers, widths = _basis(config)
        n_joints = arrays[0].shape[1]
        gram = np.zeros((config.n_basis, config.n_basis))
        rhs = np.zeros((config.n_basis, n_joints))
        durations = []
        for y in arrays:
            tau = (y.shape[0] - 1) * dt
            durations.append(tau)
            s = np.linspace(0.0, 1.0, y.shape[0])
            yd = np.gradient(y, dt, axis=0, edge_order=2)
            ydd = np.gradient(yd, dt, axis=0, edge_order=2)
            goal = y[-1]
            target = tau**2 * ydd - config.alpha_z * (config.beta_z * (goal - y) - tau * yd)
            if config.formulation == "hoffmann":
                phase = np.exp(-config.alpha_x * s)[:, None]
                target = target + config.alpha_z * config.beta_z * (goal - y[0]) * phase
            target = target / _amplitude_scale(goal - y[0], config.amplitude_scaling)
            phi = _features(s, config.alpha_x, centers, widths)
            gram += phi.T @ phi
            rhs += phi.T @ target
        penalty = config.ridge * np.trace(gram) / config.n_basis
        weights = np.linalg.solve(gram + penalty * np.eye(config.n_basis), rhs).T
        return cls(weights, config, float(np.mean(durations)))

    def rollout(
        self,
        y0: np.ndarray,
        goal: np.ndarray,
        n_steps: int,
        duration_s: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Generates the movement from ``y0`` to ``goal``.

        Uses the cached linear responses (see the module docstring), so after the first call for
        a given ``n_steps`` it costs a few microseconds.

        Args:
            y0: Start joint positions, shape ``(n_joints,)``; the start velocity is zero.
            goal: Goal joint positions, shape ``(n_joints,)``.
            n_steps: Number of samples, >= 2, at times ``linspace(0, duration, n_steps)``.
            duration_s: Movement duration (s); defaults to ``self.duration_s``.

        Returns:
            Positions and velocities (rad, rad/s), each of shape ``(n_steps, n_joints)``.
            ``positions[0]`` equals ``y0`` exactly.

        Raises:
            ValueError: On wrongly shaped or non-finite ``y0``/``goal``, ``n_steps < 2`` or a
                non-positive duration.
            TypeError: If ``n_steps`` is not an int.
        """
        y0 = self._joint_vector(y0, "y0")
        goal = self._joint_vector(goal, "goal")
        tau = self.duration_s
        if duration_s is not None:
            tau = _positive_duration(duration_s, "duration_s")
        q, qd, r, rd = self._responses(n_steps)
        amplitude = goal - y0
        scale = _amplitude_scale(amplitude, self.config.amplitude_scaling)
        positions = y0 + q * amplitude + r * scale
        velocities = (qd * amplitude + rd * scale) * (1.0 / tau)
        return positions, velocities

    def to_dict(self) -> dict[str, Any]:
        """Returns a JSON-serialisable description (lists and plain numbers)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            # Plain Python numbers: a config built from numpy scalars must still serialise.
            "config": {k: _plain(k, v) for k, v in asdict(self.config).items()},
            "duration_s": self.duration_s,
            "weights": self._weights.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JointDMP:
        """Rebuilds a DMP from :meth:`to_dict` output.

        Raises:
            ValueError: If ``d`` is not such a description.
        """
        # Malformed content is a bad value, not a programming error: ValueError throughout, so
        # that load() can name the file for every way a document can be wrong.
        if not isinstance(d, dict):
            raise ValueError(f"expected a JSON object, got {type(d).__name__}")  # noqa: TRY004
        if d.get("format") != _FORMAT:
            raise ValueError(f"'format' is {d.get('format')!r}, expected {_FORMAT!r}")
        if d.get("version") != _VERSION:
            raise ValueError(f"unsupported version {d.get('version')!r}, expected {_VERSION}")
        missing = {"config", "duration_s", "weights"} - d.keys()
        if missing:
            raise ValueError(f"missing keys {sorted(missing)}")
        raw = d["config"]
        if not isinstance(raw, dict):
            raise ValueError("'config' must be an object")  # noqa: TRY004
        known = {f.name for f in fields(DMPConfig)}
        if set(raw) != known:
            raise ValueError(f"'config' keys {sorted(raw)} differ from {sorted(known)}")
        try:
            config = DMPConfig(**raw)
        except TypeError as e:
            raise ValueError(f"bad 'config': {e}") from e
        weights = d["weights"]
        if not isinstance(weights, list) or not all(
            isinstance(row, list) and all(_is_real(v) for v in row) for row in weights
        ):
            raise ValueError("'weights' must be a list of lists of numbers")
        if len({len(row) for row in weights}) > 1:
            raise ValueError("'weights' rows differ in length")
        if not _is_real(d["duration_s"]):
            raise ValueError("'duration_s' must be a number")
        return cls(np.array(weights, dtype=np.float64), config, d["duration_s"])

    def save(self, path: str | os.PathLike[str]) -> None:
        """Writes the DMP as JSON, atomically (temporary file in the same folder, then replace)."""
        text = json.dumps(self.to_dict(), indent=1) + "\n"
        atomic_write(path, lambda f: f.write(text))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> JointDMP:
        """Reads a DMP written by :meth:`save`.

        Raises:
            OSError: If the file cannot be read.
            ValueError: If the file is not valid JSON or not a JointDMP; the message names it.
        """
        raw = Path(path).read_bytes()
        try:
            data = json.loads(raw)
        except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        try:
            return cls.from_dict(data)
        except ValueError as e:
            raise ValueError(f"{path}: not a JointDMP file: {e}") from e

    def _joint_vector(self, v: np.ndarray, name: str) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (self.n_joints,):
            raise ValueError(f"{name} must have shape ({self.n_joints},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite")
        return a

    def _unit_forcing(self, s: np.ndarray) -> np.ndarray:
        """Forcing term per unit amplitude at phases ``s``, shape ``(len(s), n_joints)``."""
        phi = _features(np.asarray(s, dtype=np.float64), self.config.alpha_x, self._centers, self._widths)
        return phi @ self._weights.T

    def _responses(self, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cached ``(Q, Q', R, R')``; ``Q`` is ``(n_steps, 1)``, ``R`` ``(n_steps, n_joints)``."""
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)):
            raise TypeError(f"n_steps must be an int, got {n_steps!r}")
        cached = self._cache.get(n_steps)
        if cached is None:
            if n_steps < 2:
                raise ValueError(f"n_steps must be >= 2, got {n_steps}")
            cached = self._integrate_responses(int(n_steps))
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[n_steps] = cached
        return cached

    def _integrate_responses(self, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Integrates the unit responses with RK4 in phase, sampled at ``linspace(0, 1, n_steps)``.

        Column 0 of the state is the goal-step response (g = 1, no forcing), columns 1.. the
        forcing responses (g = 0, unit amplitude). The system is linear time-invariant with input
        ``u(s)``, so one RK4 step is exactly ``x+ = M x + B0 u(s) + Bh u(s + h/2) + B1 u(s + h)``;
        the input terms are formed for all steps at once, then chained ``m`` at a time to the
        sample points, leaving a Python loop of only ``n_steps`` iterations.
        """
        cfg = self.config
        n_int = n_steps - 1
        m = max(1, -(-_FINE_STEPS // n_int))
        n_fine = n_int * m
        h = 1.0 / n_fine
        a = np.array([[0.0, 1.0], [-cfg.alpha_z * cfg.beta_z, -cfg.alpha_z]])
        ha = h * a
        ha2 = ha @ ha
        ha3 = ha2 @ ha
        eye = np.eye(2)
        step = eye + ha + ha2 / 2 + ha3 / 6 + ha3 @ ha / 24
        # The input only drives z (row 1), so only column 1 of each B matrix matters.
        b0 = (h / 6 * (eye + ha + ha2 / 2 + ha3 / 4))[:, 1]
        bh = (h / 6 * (4 * eye + 2 * ha + ha2 / 2))[:, 1]
        b1 = (h / 6 * eye)[:, 1]

        u = np.empty((2 * n_fine + 1, self.n_joints + 1))
        u[:, 0] = cfg.alpha_z * cfg.beta_z
        if cfg.formulation == "hoffmann":
            u[:, 0] *= 1.0 - np.exp(-cfg.alpha_x * np.linspace(0.0, 1.0, 2 * n_fine + 1))
        u[:, 1:] = self._unit_forcing(np.linspace(0.0, 1.0, 2 * n_fine + 1))
        drive = (
            b0[None, :, None] * u[0:-1:2, None, :]
            + bh[None, :, None] * u[1::2, None, :]
            + b1[None, :, None] * u[2::2, None, :]
        )  # (n_fine, 2, n_cols)
        powers = np.empty((m, 2, 2))
        powers[m - 1] = eye
        for j in range(m - 2, -1, -1):
            powers[j] = step @ powers[j + 1]
        block = step @ powers[0]
        block_drive = np.einsum("jab,njbc->nac", powers, drive.reshape(n_int, m, 2, -1))

        states = np.empty((n_steps, 2, self.n_joints + 1))
        states[0] = 0.0
        for k in range(n_int):
            states[k + 1] = block @ states[k] + block_drive[k]
        q = np.ascontiguousarray(states[:, 0, :1])
        qd = np.ascontiguousarray(states[:, 1, :1])
        r = np.ascontiguousarray(states[:, 0, 1:])
        rd = np.ascontiguousarray(states[:, 1, 1:])
        for arr in (q, qd, r, rd):
            arr.setflags(write=False)
        return q, qd, r, rd


def fit_error(dmp: JointDMP, demos: list[np.ndarray], dt: float) -> float:
    """RMS joint error of reproducing each demo from its own start and goal, averaged over demos.

    Each demo is rolled out with its own start, goal, length and duration ``(T_i - 1) dt``.

    Args:
        dmp: The DMP.
        demos: Demonstrations as for :meth:`JointDMP.fit`.
        dt: Sample period (s).

    Returns:
        Mean over demos of the RMS (over samples and joints) position error (rad).

    Raises:
        ValueError: On bad demos or a joint count that differs from the DMP's.
    """
    arrays = _check_demos(demos)
    dt = _positive_duration(dt, "dt")
    if arrays[0].shape[1] != dmp.n_joints:
        raise ValueError(f"demos have {arrays[0].shape[1]} joints, the DMP has {dmp.n_joints}")
    errors = []
    for y in arrays:
        pos, _ = dmp.rollout(y[0], y[-1], y.shape[0], (y.shape[0] - 1) * dt)
        errors.append(math.sqrt(float(np.mean((pos - y) ** 2))))
    return float(np.mean(errors))


def _basis(config: DMPConfig) -> tuple[np.ndarray, np.ndarray]:
    """Basis centres in ``x`` (evenly spaced in phase) and widths.

    Widths make neighbouring Gaussians cross at half height, ``h_i = 4 ln 2 / (c_{i+1} - c_i)^2``
    (the last one reuses its neighbour's spacing): wide enough for a smooth forcing term,
    narrow enough to follow the fast start of a movement.
    """
    centers = np.exp(-config.alpha_x * np.linspace(0.0, 1.0, config.n_basis))
    spacing = np.abs(np.diff(centers))
    spacing = np.append(spacing, spacing[-1])
    return centers, 4.0 * math.log(2.0) / spacing**2


def _features(s: np.ndarray, alpha_x: float, centers: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Regression features ``x psi_i(x) / sum psi(x)`` at phases ``s``: ``(len(s), n_basis)``."""
    x = np.exp(-alpha_x * s)[:, None]
    psi = np.exp(-widths * (x - centers) ** 2)
    return psi * (x / psi.sum(axis=1, keepdims=True))


def _plain(key: str, value: float | str | np.number[Any] | np.bool_) -> object:
    """A config value as a plain JSON type."""
    if key == "n_basis":
        return int(value)
    if key == "amplitude_scaling":
        return bool(value)
    if key == "formulation":
        return str(value)
    return float(value)


def _amplitude_scale(amplitude: np.ndarray, enabled: bool = True) -> np.ndarray:
    """Forcing scale per joint: the amplitude, or 1 where it is below ``AMPLITUDE_EPS`` or disabled."""
    if not enabled:
        return np.ones_like(amplitude)
    return np.where(np.abs(amplitude) < AMPLITUDE_EPS, 1.0, amplitude)


def _check_demos(demos: list[np.ndarray]) -> list[np.ndarray]:
    if isinstance(demos, np.ndarray) or not isinstance(demos, (list, tuple)):
        raise TypeError(f"demos must be a list of arrays, got {type(demos).__name__}")
    if not demos:
        raise ValueError("demos is empty; need at least one demonstration")
    arrays: list[np.ndarray] = []
    for i, demo in enumerate(demos):
        y = np.asarray(demo, dtype=np.float64)
        if y.ndim != 2:
            raise ValueError(f"demo {i} must be 2-D (T, n_joints), got shape {y.shape}")
        if y.shape[0] < 3:
            raise ValueError(f"demo {i} has {y.shape[0]} samples; need at least 3")
        if y.shape[1] < 1:
            raise ValueError(f"demo {i} has no joints")
        if arrays and y.shape[1] != arrays[0].shape[1]:
            raise ValueError(
                f"mismatched joint counts: demo {i} has {y.shape[1]} joints, demo 0 has {arrays[0].shape[1]}"
            )
        if not np.isfinite(y).all():
            raise ValueError(f"demo {i} contains non-finite values")
        arrays.append(y)
    return arrays


def _positive_duration(value: float, name: str) -> float:
    if not _is_real(value) or not math.isfinite(value) or not value > 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


# ------------------------------------------------------------------------------ the cutting stroke
DMP_ASSET = "cutting_dmp.json"
STROKE_BOTTOM_Z = scene.BOARD_TOP_Z + 0.0015  # the edge stops just above the board (demonstrations and controller)


def load_cutting_dmp(path: str | Path | None = None) -> JointDMP:
    """The fitted cutting-stroke DMP shipped with the package (or one saved at ``path``)."""
    if path is not None:
        return JointDMP.load(path)
    with resources.as_file(resources.files("slice_env") / "assets" / DMP_ASSET) as p:
        return JointDMP.load(p)


def min_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk profile over the phase ``s`` in [0, 1]: from 0 to 1, at rest at both ends."""
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def generate_demonstrations(
    physics: SlicePhysics, rng: np.random.Generator, n_demos: int = 10, dt: float = scene.TIMESTEP_S
) -> list[np.ndarray]:
    """Demonstrations of the cutting stroke, as a person guiding the arm might give them.

    Each is a downward cut from above a vegetable to the board at a random place along the cutting
    zone, with human variation: duration, a time warp of the speed profile, a slicing draw along
    the edge and a small forward wobble. Joint trajectories come from inverse kinematics of the
    nominal tool site along the path, warm-started sample to sample.
    """
    demos = []
    q = physics.solve_ik(physics.cutting_arm, np.array([0.0, 0.0, 0.12]), CUTTING_ARM_SEED)
    for _ in range(n_demos):
        x = rng.uniform(scene.FREE_END_X - CUCUMBER_LENGTH_RANGE_M[1] + 0.03, scene.FREE_END_X)
        top = rng.uniform(0.05, 0.1)
        duration = rng.uniform(0.4, 0.55)
        warp = rng.uniform(-0.3, 0.3)  # early or late speed peak; |warp| < 1 keeps time monotone
        draw = rng.uniform(0.005, 0.015)
        wobble = rng.uniform(-0.001, 0.001)
        n = int(round(duration / dt)) + 1
        t = np.linspace(0.0, 1.0, n)
        s = t + warp * t * (1.0 - t)
        z = top + (STROKE_BOTTOM_Z - top) * min_jerk(s)
        bump = np.sin(np.pi * min_jerk(s))  # starts and ends at rest, like the descent
        traj = np.empty((n, 6))
        for k in range(n):
            target = np.array([x + wobble * bump[k], draw * bump[k], z[k]])
            q = physics.solve_ik(physics.cutting_arm, target, q)
            traj[k] = q
        demos.append(traj)
    return demos


def fit_cutting_dmp(seed: int = 0, out: str | Path | None = None) -> JointDMP:
    """Generates the demonstrations and fits the cutting DMP by ridge regression.

    ``python -m slice_env.dmp`` writes the package asset with ``seed=0``.
    """
    model, names = scene.compile_scene()
    physics = SlicePhysics(model, names)
    demos = generate_demonstrations(physics, np.random.default_rng(seed))
    dmp = JointDMP.fit(demos, scene.TIMESTEP_S, DMPConfig(amplitude_scaling=False, formulation="hoffmann", alpha_x=8.0))
    if out is not None:
        dmp.save(out)
    return dmp


def _main() -> None:
    out = Path(__file__).parent / "assets" / DMP_ASSET
    out.parent.mkdir(exist_ok=True)
    dmp = fit_cutting_dmp(seed=0, out=out)
    print(json.dumps({"written": str(out), "n_joints": dmp.n_joints, "duration_s": dmp.duration_s}))


if __name__ == "__main__":
    _main()
