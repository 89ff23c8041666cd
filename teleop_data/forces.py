"""External force disturbances at the palm points (docs/design.md § Tasks).

A force acts at each palm site through ``mj_applyFT`` into a zeroed ``qfrc_applied`` every
physics substep, so the joint torques are exactly Jᵀ(q)·F at the current point
(``xfrc_applied`` would act at the body's centre of mass instead). A profile holds a random
force for 3–5 s and ramps linearly to the next one.

Two ways to size a force:

- ``magnitude_n`` (evaluation): each hold draws a uniformly random direction with that magnitude,
  clipped per axis to the arm's capacity ``F_max``;
- ``alpha`` (curriculum): each axis is uniform in ±α·F_max,axis; or, with ``alpha_full_n`` set,
  the evaluation's draw at magnitude α·``alpha_full_n`` (so α = 1 is that force in N).

``F_max`` per axis comes from the torque limits through the palm Jacobian at the home pose: the
largest force along that axis which no joint's limit forbids, ``min_j τ_lim,j / |(Jᵀe)_j|``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np


@dataclass(frozen=True)
class ForceConfig:
    """How external forces are drawn. Units: N, s."""

    magnitude_n: float = 0.0
    alpha: float | None = None
    alpha_full_n: float | None = None
    """α mode only: None → each axis uniform in ±α·F_max,axis (up to 94/40/31 N on the G1's
    palms); a force in N → each hold a uniformly random direction of magnitude α·alpha_full_n,
    clipped per axis to F_max (the ``magnitude_n`` draw, scaled by α)."""
    hold_s: tuple[float, float] = (3.0, 5.0)
    ramp_s: float = 0.5
    start_delay_s: float = 1.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.magnitude_n) or self.magnitude_n < 0:
            raise ValueError(f"ForceConfig.magnitude_n must be ≥ 0 N, got {self.magnitude_n}")
        if self.alpha is not None and not (0.0 <= self.alpha <= 1.0):
            raise ValueError(f"ForceConfig.alpha must be in [0, 1], got {self.alpha}")
        full = self.alpha_full_n
        if full is not None and not (np.isfinite(full) and full > 0):
            raise ValueError(f"ForceConfig.alpha_full_n must be a force > 0 N or None, got {full}")
        lo, hi = self.hold_s
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"ForceConfig.hold_s must satisfy 0 < lo ≤ hi, got {self.hold_s}")
        if not (np.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise ValueError(f"ForceConfig.ramp_s must be finite and ≥ 0 s, got {self.ramp_s}")
        if not np.isfinite(self.start_delay_s) or self.start_delay_s < 0:
            raise ValueError(f"ForceConfig.start_delay_s must be ≥ 0, got {self.start_delay_s}")

    @property
    def active(self) -> bool:
        return self.magnitude_n > 0 or (self.alpha is not None and self.alpha > 0)


def palm_force_limits(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site_id: int,
    dof_ids: np.ndarray,
    torque_limits: np.ndarray,
) -> np.ndarray:
    """(3,) F_max per world axis (N) for a force at ``site_id`` at the current configuration.

    ``dof_ids`` (7,) are the arm's dofs and ``torque_limits`` (7,) their limits (N·m).
    """
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, site_id)
    j = jacp[:, dof_ids]  # (3, 7): column k is the palm velocity per unit rate of joint k
    out = np.empty(3)
    for axis in range(3):
        per_joint = np.abs(j[axis])  # τ_k = J[:,k]·F for F along this axis
        with np.errstate(divide="ignore"):
            out[axis] = float(np.min(np.where(per_joint > 1e-9, torque_limits / per_joint, np.inf)))
    return out


class ForceProfile:
    """Piecewise force on one palm: holds of 3–5 s joined by linear ramps. World frame, N."""

    def __init__(self, config: ForceConfig, f_max: np.ndarray, rng: np.random.Generator) -> None:
        self.config = config
        self.f_max = np.asarray(f_max, dtype=float)
        self.rng = rng
        self._prev = np.zeros(3)
        self._next = np.zeros(3)
        self._seg_start = config.start_delay_s
        self._seg_len = 0.0
        self._new_segment(config.start_delay_s)

    def _draw(self) -> np.ndarray:
        c = self.config
        if c.alpha is not None and c.alpha_full_n is None:
            return self.rng.uniform(-1.0, 1.0, 3) * c.alpha * self.f_max
        magnitude = c.magnitude_n if c.alpha is None else c.alpha * c.alpha_full_n
        if magnitude <= 0:
            return np.zeros(3)
        d = self.rng.normal(size=3)
        d /= np.linalg.norm(d)
        return np.clip(d * magnitude, -self.f_max, self.f_max)

    def _new_segment(self, t0: float) -> None:
        self._prev = self._next
        self._next = self._draw()
        self._seg_start = t0
        # The force is held for hold_s after the ramp that leads into it.
        self._seg_len = self.config.ramp_s + float(self.rng.uniform(*self.config.hold_s))

    def force(self, t: float) -> np.ndarray:
        """Force (3,) at time ``t`` (s); call with non-decreasing ``t``."""
        if t < self.config.start_delay_s:
            return np.zeros(3)
        while t >= self._seg_start + self._seg_len:
            self._new_segment(self._seg_start + self._seg_len)
        tau = t - self._seg_start
        r = self.config.ramp_s
        if r > 0 and tau < r:
            return self._prev + (self._next - self._prev) * (tau / r)
        return self._next.copy()

    def set_alpha(self, alpha: float) -> None:
        """Change the curriculum level; takes effect at the next hold."""
        self.config = replace(self.config, alpha=float(np.clip(alpha, 0.0, 1.0)))


def apply_palm_forces(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    forces: np.ndarray,
    site_ids: np.ndarray,
    body_ids: np.ndarray,
) -> None:
    """Zero ``qfrc_applied`` and add each palm force (2,3) at its site as Jᵀ F (mj_applyFT).

    The site positions are those of the last kinematics pass (the previous substep).
    """
    data.qfrc_applied[:] = 0.0
    zero = np.zeros(3)
    for k in range(len(site_ids)):
        f = forces[k]
        if f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.0:
            continue
        mujoco.mj_applyFT(
            model, data, f, zero, data.site_xpos[site_ids[k]], int(body_ids[k]), data.qfrc_applied
        )
