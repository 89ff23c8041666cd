"""A disturbance observer for the G1 arms: the external joint torque, estimated from the measured
joints and the torque the motors applied (the ``ik_dob`` controller's feed-forward).

Model. The arm obeys ``M(q) q̈ + n(q, q̇) = τ_m + τ_ext`` with ``n = C(q, q̇) q̇ + g(q)``, where
``τ_m`` is the motor torque and ``τ_ext`` everything else (palm forces, contacts, a carried
object, the joints' dry friction, model error). The generalised momentum ``p = M q̇`` obeys
``ṗ = τ_m + τ_ext − g + Cᵀ q̇``; the *generalised-momentum observer* integrates that balance and
feeds back the residual ``r``: ``ṙ = K_O (τ_ext − r)``, a first-order low-pass of the external
torque with bandwidth ``K_O`` (1/s) that needs no joint acceleration.

Discretisation (one control tick, Δt = 20 ms). Over a tick from (q₀, q̇₀) to (q₁, q̇₁) with the
motors' mean torque τ̄_m, the momentum balance gives the tick's mean external torque

    d = M(q̄) (q̇₁ − q̇₀) / Δt + n(q̄, q̄̇) − τ̄_m,      q̄ = (q₀ + q₁)/2, q̄̇ = (q̇₀ + q̇₁)/2

(``p₁ − p₀ − (M₁ − M₀) q̄̇ = M̄ (q̇₁ − q̇₀)``, so Ṁ and Cᵀ drop out), and the residual becomes
``r ← r + (1 − e^{−K_O Δt}) (d − r)``: the exact discretisation of the observer's filter for a
disturbance constant over the tick. A second first-order low-pass (cutoff ``filter_hz``) smooths
the estimate before it is fed forward. Both are bounded by the torque limits.

The nominal model is the robot as built by :func:`teleop_data.robot.build_robot_spec` (grippers
open, no payload, no task objects): what a controls engineer would identify on the bench.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from teleop_data.robot import (
    CONTROL_DT,
    GRIPPER_OPEN_M,
    TORQUE_LIMITS,
    RobotIndex,
    build_robot_spec,
)

N_JOINTS = 14


@dataclass(frozen=True)
class DOBConfig:
    """Disturbance-observer settings.

    ``observer_bandwidth``: K_O (1/s), the observer's first-order bandwidth; ``filter_hz``: cutoff
    (Hz) of the low-pass on the estimate; ``gain``: fraction of the estimate fed forward, in
    [0, 1] (1 cancels it fully; below 1 keeps some of the PD's compliance to contacts).
    """

    observer_bandwidth: float = 40.0
    filter_hz: float = 10.0
    gain: float = 0.8

    def __post_init__(self) -> None:
        for name in ("observer_bandwidth", "filter_hz"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"DOBConfig.{name} must be a finite number, got {v!r}")
            if v <= 0:
                raise ValueError(f"DOBConfig.{name} must be > 0, got {v!r}")
        g = self.gain
        if isinstance(g, bool) or not isinstance(g, int | float) or not 0.0 <= g <= 1.0:
            raise ValueError(f"DOBConfig.gain must be a number in [0, 1], got {g!r}")


class ArmDynamics:
    """The nominal arm's rigid-body terms (grippers included, fingers open, no payload).

    ``M(q)`` is the 14 × 14 arm block of the joint-space inertia (armature included); the finger
    joints are treated as locked (their actuators hold them).
    """

    def __init__(self) -> None:
        self.model = build_robot_spec(visual=False).compile()
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        self.data.qpos[self.index.finger_qpos.ravel()] = GRIPPER_OPEN_M
        self._bias = np.zeros(self.model.nv)
        self._full = np.zeros((self.model.nv, self.model.nv))
        self._block = np.ix_(self.index.dof, self.index.dof)

    def _set(self, q: np.ndarray, qd: np.ndarray | None) -> None:
        m, d, ix = self.model, self.data, self.index
        d.qpos[ix.qpos] = q
        d.qvel[:] = 0.0
        if qd is not None:
            d.qvel[ix.dof] = qd
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) (14,) N·m for joint positions ``q`` (14,) rad."""
        self._set(q, None)
        mujoco.mj_comVel(self.model, self.data)
        mujoco.mj_rne(self.model, self.data, 0, self._bias)
        return self._bias[self.index.dof].copy()

    def mass_and_bias(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(q) (14, 14) kg·m² and n(q, q̇) = C q̇ + g (14,) N·m at ``q`` rad, ``qd`` rad/s."""
        m, d = self.model, self.data
        self._set(q, qd)
        mujoco.mj_makeM(m, d)  # composite rigid body inertia + armature
        mujoco.mj_fullM(m, d, self._full)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 0, self._bias)
        return self._full[self._block].copy(), self._bias[self.index.dof].copy()


class MomentumObserver:
    """Generalised-momentum observer of the external joint torque, one update per control tick.

    Call :meth:`update` once per tick with the measured joints at the tick's start and the mean
    motor torque applied during the *previous* tick (None on the first tick of an episode). The
    estimate (14,) N·m is in the joints' actuated order, bounded by ``limits``.
    """

    def __init__(
        self,
        config: DOBConfig | None = None,
        dynamics: ArmDynamics | None = None,
        dt: float = CONTROL_DT,
        limits: np.ndarray = TORQUE_LIMITS,
    ) -> None:
        self.config = c = config or DOBConfig()
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"MomentumObserver.dt must be a positive period in s, got {dt!r}")
        self.dynamics = dynamics or ArmDynamics()
        self.dt = float(dt)
        self.limits = np.asarray(limits, dtype=float)
        self._a_obs = 1.0 - math.exp(-c.observer_bandwidth * dt)
        self._a_lpf = 1.0 - math.exp(-2.0 * math.pi * c.filter_hz * dt)
        self.residual = np.zeros(N_JOINTS)
        self.estimate = np.zeros(N_JOINTS)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the state: the estimate restarts from zero at the next update."""
        self.residual[:] = 0.0
        self.estimate[:] = 0.0
        self._prev = None

    def measurement(
        self, q0: np.ndarray, qd0: np.ndarray, q1: np.ndarray, qd1: np.ndarray, tau: np.ndarray
    ) -> np.ndarray:
        """The tick's mean external torque d (14,) N·m from the momentum balance between
        (q0, qd0) and (q1, qd1) (rad, rad/s) under mean motor torque ``tau`` (14,) N·m."""
        mass, bias = self.dynamics.mass_and_bias(0.5 * (q0 + q1), 0.5 * (qd0 + qd1))
        return mass @ ((qd1 - qd0) / self.dt) + bias - tau

    def update(self, q: np.ndarray, qd: np.ndarray, tau_applied: np.ndarray | None) -> np.ndarray:
        """Advance by one tick to the measured ``q`` (14,) rad, ``qd`` (14,) rad/s, given the mean
        motor torque ``tau_applied`` (14,) N·m of the tick that led here; returns the estimate."""
        q = np.array(q, dtype=float)
        qd = np.array(qd, dtype=float)
        if self._prev is not None and tau_applied is not None:
            q0, qd0 = self._prev
            d = self.measurement(q0, qd0, q, qd, np.asarray(tau_applied, dtype=float))
            if np.isfinite(d).all():
                self.residual += self._a_obs * (d - self.residual)
                np.clip(self.residual, -self.limits, self.limits, out=self.residual)
                self.estimate += self._a_lpf * (self.residual - self.estimate)
        self._prev = (q, qd)
        return self.estimate.copy()


def compensation(
    gravity: np.ndarray, estimate: np.ndarray, gain: float, limits: np.ndarray = TORQUE_LIMITS
) -> np.ndarray:
    """Feed-forward τ_ff = clip(g − gain · τ̂_ext, ±limits) (14,) N·m."""
    return np.clip(gravity - gain * estimate, -limits, limits)


class DisturbanceFeature:
    """``observation.disturbance`` tick by tick: the observer's estimate τ̂_ext (14,) N·m from
    each tick's ``observation.state`` (q, q̇ at the tick's start) and ``observation.effort`` (the
    previous tick's mean motor torque), as ``ik_dob``'s observer runs (its estimate before the
    gain; the first tick of an episode gives zeros). One definition for the rollout
    (``policy:PATH`` with ``disturbance_input``) and the converter, so a dataset's feature is
    what the deployed policy sees."""

    def __init__(self, config: DOBConfig | None = None, dynamics: ArmDynamics | None = None):
        self.observer = MomentumObserver(config, dynamics)
        self._first = True

    def reset(self) -> None:
        """Start an episode: the next :meth:`update` is its first tick."""
        self.observer.reset()
        self._first = True

    def update(self, state: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """The estimate (14,) N·m at this tick, from ``state`` (28,) rad, rad/s and ``effort``
        (14,) N·m (ignored on the first tick, where no torque has been applied yet)."""
        state = np.asarray(state, dtype=float)
        tau = None if self._first else np.asarray(effort, dtype=float)
        self._first = False
        return self.observer.update(state[:N_JOINTS], state[N_JOINTS:], tau)

    def episode(self, states: np.ndarray, efforts: np.ndarray) -> np.ndarray:
        """Estimates (n, 14) N·m of a whole episode's ticks (n, 28) and (n, 14), from a reset."""
        self.reset()
        return np.array([self.update(s, e) for s, e in zip(states, efforts, strict=True)])
