"""Reward terms of fine-tuning: small named functions of the TRUE sim state (no encoder noise).

Every term is computed per slot (N,) for one 50 Hz tick; costs are ≤ 0 and the success bonus
≥ 0, so each weight in :class:`finetune.config.RewardConfig` is ≥ 0 and the reward is
Σ weight · term. Each term is logged separately (raw and weighted).

Timing: the action of tick t is computed for the clutch targets of tick t (``target_pose`` and
``active`` of the info that came with the observation the policy saw); the tracking terms
compare those targets with the palms after the tick.
"""

from __future__ import annotations

import numpy as np

from teleop_data.robot import TORQUE_LIMITS

DT = 0.02
"""Control period (s)."""
TERMS: tuple[str, ...] = (
    "tracking_position",
    "tracking_orientation",
    "joint_acceleration",
    "joint_jerk",
    "torque",
    "imitation",
    "success",
)


def _engaged_mean(err: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Mean of per-hand errors (N, 2) over engaged hands (N, 2); 0 where none is engaged."""
    a = active.astype(float)
    return (err * a).sum(1) / np.maximum(a.sum(1), 1.0)


def tracking_position(target_pose: np.ndarray, hand_pose: np.ndarray, active: np.ndarray):
    """−mean palm position error (m) of the engaged hands (N,). Poses (N, 14) as
    ``observation.vr``: per hand position (3) + quaternion wxyz (4)."""
    t = target_pose.reshape(-1, 2, 7)[..., :3]
    h = hand_pose.reshape(-1, 2, 7)[..., :3]
    return -_engaged_mean(np.linalg.norm(t - h, axis=-1), active)


def tracking_orientation(target_pose: np.ndarray, hand_pose: np.ndarray, active: np.ndarray):
    """−mean palm orientation error (rad, the rotation angle 2·acos|⟨q_t, q_h⟩|) of the engaged
    hands (N,)."""
    qt = target_pose.reshape(-1, 2, 7)[..., 3:]
    qh = hand_pose.reshape(-1, 2, 7)[..., 3:]
    qt = qt / np.linalg.norm(qt, axis=-1, keepdims=True)
    qh = qh / np.linalg.norm(qh, axis=-1, keepdims=True)
    dot = np.clip(np.abs((qt * qh).sum(-1)), 0.0, 1.0)
    return -_engaged_mean(2.0 * np.arccos(dot), active)


def joint_acceleration(qd_prev: np.ndarray, qd: np.ndarray, dt: float = DT) -> np.ndarray:
    """−mean squared true joint acceleration ((rad/s²)², N,) from velocities (N, 14)."""
    return -(((qd - qd_prev) / dt) ** 2).mean(1)


def joint_jerk(acc_prev: np.ndarray, qd_prev: np.ndarray, qd: np.ndarray, dt: float = DT):
    """−mean squared true joint jerk ((rad/s³)², N,): the change of the acceleration
    (qd − qd_prev)/dt from the previous tick's ``acc_prev`` (N, 14), over dt."""
    return -((((qd - qd_prev) / dt - acc_prev) / dt) ** 2).mean(1)


def torque(tau: np.ndarray) -> np.ndarray:
    """−mean squared motor torque as a fraction of each joint's limit (N,)."""
    return -((tau / TORQUE_LIMITS) ** 2).mean(1)


def imitation(action: np.ndarray, bc_action: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """−mean squared distance (normalised action units) of the applied action (N, 28) to the
    frozen BC policy's action on the same inputs, over the engaged arms' dims ``mask``
    (N, 28); 0 where none is engaged."""
    m = mask.astype(float)
    return -(((action - bc_action) ** 2) * m).sum(1) / np.maximum(m.sum(1), 1.0)


def success(success_now: np.ndarray, success_before: np.ndarray) -> np.ndarray:
    """1 at the tick the (latched) success flag turns on, else 0 (N,)."""
    return (success_now.astype(bool) & ~success_before.astype(bool)).astype(float)


class RewardState:
    """Per-slot memory the terms need: last velocities, acceleration, success flag."""

    def __init__(self, num_envs: int) -> None:
        self.qd_prev = np.zeros((num_envs, 14))
        self.acc_prev = np.zeros((num_envs, 14))
        self.success_prev = np.zeros(num_envs, dtype=bool)

    def reset_rows(self, rows: np.ndarray, qd: np.ndarray) -> None:
        """Episode start in ``rows`` (bool (N,) or indices) with true velocities ``qd``."""
        self.qd_prev[rows] = qd[rows]
        self.acc_prev[rows] = 0.0
        self.success_prev[rows] = False


def compute_rewards(
    weights: dict[str, float],
    state: RewardState,
    before: dict[str, np.ndarray],
    after: dict[str, np.ndarray],
    action: np.ndarray,
    bc_action: np.ndarray,
    mask: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Reward (N,) and the raw terms {name: (N,)} of one tick; advances ``state``.

    ``before``: the info that came with the observation acted on (``target_pose``,
    ``active``); ``after``: the info after the tick (for ended episodes, their final info):
    ``privileged.hand_pose``, ``qd``, ``tau``, ``success``.
    """
    qd = after["qd"]
    terms = {
        "tracking_position": tracking_position(
            before["target_pose"], after["privileged.hand_pose"], before["active"]
        ),
        "tracking_orientation": tracking_orientation(
            before["target_pose"], after["privileged.hand_pose"], before["active"]
        ),
        "joint_acceleration": joint_acceleration(state.qd_prev, qd),
        "joint_jerk": joint_jerk(state.acc_prev, state.qd_prev, qd),
        "torque": torque(after["tau"]),
        "imitation": imitation(action, bc_action, mask),
        "success": success(after["success"], state.success_prev),
    }
    state.acc_prev = (qd - state.qd_prev) / DT
    state.qd_prev = qd.copy()
    state.success_prev = after["success"].astype(bool).copy()
    total = sum(weights[k] * v for k, v in terms.items())
    return np.asarray(total, dtype=np.float64), terms
