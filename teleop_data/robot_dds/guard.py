"""The last gate before ``rt/arm_sdk``: start, limits, the weight ramp, the watchdog, the stop.

Phases of one episode (the weight is ``motor_cmd[29].q``, 0 the robot's own controller):

- ``waiting``: no fresh state yet; nothing is published.
- ``armed``: fresh state arrived; nothing is published until a command lies within
  ``start_tolerance_rad`` (every joint) of the measured pose.
- ``ramp_in``: the weight rises 0 → 1 over ``ramp_in_s``; ``active``: weight 1.
- ``ramp_out``: the watchdog tripped (state older than ``state_timeout_s``, a bad CRC or a
  non-finite state) or a stop was asked: the last safe command is held while the weight falls
  to 0 over ``ramp_out_s`` (from wherever it was).
- ``off``: weight 0, the last safe command held; latched until the next :meth:`arm` (an
  episode's start; after a watchdog trip also a state stream fresh again for
  ``rearm_after_s``, :class:`~teleop_data.robot_dds.backend.DdsRobot`).

Whatever the phase, an outgoing command is finite, inside the joint range less
``joint_margin``, within ``max_step_rad`` of the previous one and within ±τ_lim; a non-finite
input is replaced by the last safe command (this repeats the loop's
:class:`~teleop_data.safety.SafetyLayer` on purpose: nothing reaches the wire unchecked).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from teleop_data.robot import CONTROL_DT

PHASES = ("waiting", "armed", "ramp_in", "active", "ramp_out", "off")


@dataclass(frozen=True)
class LinkSafetyConfig:
    """Bounds of the DDS link (s, rad); see the module docstring for what each does."""

    state_timeout_s: float = 0.05
    ramp_in_s: float = 1.0
    ramp_out_s: float = 0.4
    start_tolerance_rad: float = 0.05
    startup_timeout_s: float = 5.0  # how long an episode's start waits for fresh state
    max_step_rad: float = 0.15  # per tick, as SafetyConfig's
    joint_margin: float = 0.02  # as SafetyConfig's
    state_period_ms: float = 2.0  # the robot's rt/lowstate period (500 Hz), for counting drops
    rearm_after_s: float = 1.0  # after a watchdog trip, fresh state this long re-arms

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            allow_zero = name == "joint_margin"
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"LinkSafetyConfig.{name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and not allow_zero):
                raise ValueError(f"LinkSafetyConfig.{name} must be > 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.ramp_out_s > 0.5:
            raise ValueError(
                f"LinkSafetyConfig.ramp_out_s must be ≤ 0.5 s (the stop bound), got "
                f"{self.ramp_out_s!r}"
            )


@dataclass
class Outgoing:
    """One command for the 14 arm joints: q rad, dq rad/s, tau N·m (feed-forward), kp, kd,
    all (14,), and the weight in [0, 1]."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    weight: float
    phase: str
    reasons: tuple[str, ...] = field(default_factory=tuple)


class CommandGuard:
    """Gates every command of one link. ``q_lower``/``q_upper`` (14,) rad joint range,
    ``tau_limit`` (14,) N·m, ``kp``/``kd`` (14,) the gains sent with every command."""

    def __init__(self, q_lower, q_upper, tau_limit, kp, kd, config: LinkSafetyConfig) -> None:
        self.config = config
        m = config.joint_margin
        self._lo = np.asarray(q_lower, dtype=float) + m
        self._hi = np.asarray(q_upper, dtype=float) - m
        self._tau = np.abs(np.asarray(tau_limit, dtype=float))
        self._kp = np.asarray(kp, dtype=float).copy()
        self._kd = np.asarray(kd, dtype=float).copy()
        self.phase = "waiting"
        self.weight = 0.0
        self.trip_reason: str | None = None
        self._told = False
        self._last_q = np.clip(np.zeros(14), self._lo, self._hi)
        self._last_tau = np.zeros(14)

    def arm(self, q_measured: np.ndarray) -> None:
        """Fresh state arrived: hold the measured pose (weight 0) until a near command."""
        q = np.asarray(q_measured, dtype=float)
        if q.shape != (14,) or not np.isfinite(q).all():
            raise ValueError(f"CommandGuard.arm needs a finite (14,) measured pose, got {q!r}")
        self._last_q = np.clip(q, self._lo, self._hi)
        self._last_tau = np.zeros(14)
        self.phase, self.weight, self.trip_reason = "armed", 0.0, None
        self._told = False  # the ramp out was logged

    def trip(self, reason: str) -> None:
        """Start the ramp out (watchdog or stop); the first reason is kept."""
        if self.phase in ("ramp_in", "active"):
            self.phase = "ramp_out"
        elif self.phase in ("waiting", "armed"):
            self.phase = "off"
        if self.trip_reason is None:
            self.trip_reason = reason

    def next(self, q_target: np.ndarray, tau_ff: np.ndarray) -> Outgoing | None:
        """This tick's command, or None while nothing may be published (``waiting``, or
        ``armed`` with the command too far from the measured pose)."""
        if self.phase == "waiting":
            return None
        reasons: list[str] = []
        if self.phase == "armed":
            if not self._near_start(q_target, reasons):
                return None
            self.phase = "ramp_in"
        if self.phase in ("ramp_in", "active"):
            q, tau = self._limit(q_target, tau_ff, reasons)
            if self.phase == "ramp_in":
                self.weight = min(1.0, self.weight + CONTROL_DT / self.config.ramp_in_s)
                if self.weight >= 1.0:
                    self.phase = "active"
        else:  # ramp_out, off: hold the last safe command
            q, tau = self._last_q, self._last_tau
            was = self.phase, self.weight
            self.weight = max(0.0, self.weight - CONTROL_DT / self.config.ramp_out_s)
            if self.weight <= 0.0:
                self.phase = "off"
            if was != (self.phase, self.weight) and (self.weight == 0.0 or not self._told):
                reasons.append(f"link: holding, weight {self.weight:.2f} ({self.trip_reason})")
            self._told = True
        dq = (q - self._last_q) / CONTROL_DT
        self._last_q, self._last_tau = q, tau
        return Outgoing(q, dq, tau, self._kp, self._kd, self.weight, self.phase, tuple(reasons))

    def hold(self) -> Outgoing | None:
        """This tick's command holding the last safe one (what a stop publishes)."""
        return self.next(self._last_q, self._last_tau)

    def _near_start(self, q_target: np.ndarray, reasons: list[str]) -> bool:
        q = np.asarray(q_target, dtype=float)
        gap = float(np.max(np.abs(q - self._last_q))) if np.isfinite(q).all() else math.inf
        if gap > self.config.start_tolerance_rad:
            reasons.append(
                f"link: start refused, command {gap:.3f} rad from the measured pose "
                f"(> {self.config.start_tolerance_rad})"
            )
            return False
        return True

    def _limit(self, q_target, tau_ff, reasons: list[str]) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q_target, dtype=float)
        tau = np.asarray(tau_ff, dtype=float)
        if q.shape != (14,) or tau.shape != (14,):
            raise ValueError(f"CommandGuard needs (14,) q and tau, got {q.shape}, {tau.shape}")
        if not (np.isfinite(q).all() and np.isfinite(tau).all()):
            reasons.append("link: non-finite command replaced by the last safe one")
            q = np.where(np.isfinite(q), q, self._last_q)
            tau = np.where(np.isfinite(tau), tau, self._last_tau)
        step = self.config.max_step_rad
        lo = np.maximum(self._lo, self._last_q - step)
        hi = np.minimum(self._hi, self._last_q + step)
        q_out = np.minimum(np.maximum(q, lo), hi)
        tau_out = np.clip(tau, -self._tau, self._tau)
        if (q_out != q).any() or (tau_out != tau).any():
            reasons.append("link: command clipped to the joint, rate or torque bound")
        return q_out, tau_out
