"""Reward terms on constructed states (numbers by hand)."""

from __future__ import annotations

import numpy as np
import pytest

from finetune import rewards as R
from teleop_data.robot import TORQUE_LIMITS


def pose(p_left, p_right, q_left=(1, 0, 0, 0), q_right=(1, 0, 0, 0)) -> np.ndarray:
    return np.concatenate([p_left, q_left, p_right, q_right]).astype(float)[None]


def test_tracking_position_averages_the_engaged_hands_only() -> None:
    target = pose([0.3, 0.2, 0.1], [0.3, -0.2, 0.1])
    hand = pose([0.3, 0.2, 0.13], [0.3, -0.2, 0.5])  # left 3 cm off, right 40 cm off
    assert R.tracking_position(target, hand, np.array([[True, False]]))[0] == pytest.approx(-0.03)
    both = R.tracking_position(target, hand, np.array([[True, True]]))[0]
    assert both == pytest.approx(-(0.03 + 0.4) / 2)
    assert R.tracking_position(target, hand, np.array([[False, False]]))[0] == 0.0


def test_tracking_orientation_is_the_rotation_angle() -> None:
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)  # 90° about z
    target = pose([0, 0, 0], [0, 0, 0])
    hand = pose([0, 0, 0], [0, 0, 0], q_left=(c, 0, 0, s), q_right=(-1, 0, 0, 0))  # −q: same
    out = R.tracking_orientation(target, hand, np.array([[True, True]]))[0]
    assert out == pytest.approx(-np.pi / 4, abs=1e-7)  # (π/2 + 0) / 2


def test_joint_acceleration_and_jerk_from_true_velocities() -> None:
    qd_prev = np.zeros((1, 14))
    qd = np.full((1, 14), 0.1)  # 0.1 rad/s in 0.02 s: 5 rad/s²
    assert R.joint_acceleration(qd_prev, qd)[0] == pytest.approx(-25.0)
    acc_prev = np.full((1, 14), 2.0)  # (5 − 2) / 0.02 = 150 rad/s³
    assert R.joint_jerk(acc_prev, qd_prev, qd)[0] == pytest.approx(-(150.0**2))


def test_torque_is_relative_to_the_limits() -> None:
    tau = TORQUE_LIMITS[None].copy()
    tau[0, :7] = 0.0  # half the joints at their limit, half at 0
    assert R.torque(tau)[0] == pytest.approx(-0.5)


def test_imitation_counts_the_engaged_dims_only() -> None:
    a = np.zeros((1, 28))
    bc = np.zeros((1, 28))
    bc[0, 0] = 2.0  # left joint target
    bc[0, 7] = 100.0  # right arm: masked out
    mask = np.zeros((1, 28), bool)
    mask[0, :7] = mask[0, 14:21] = True
    assert R.imitation(a, bc, mask)[0] == pytest.approx(-4.0 / 14)
    assert R.imitation(a, bc, np.zeros_like(mask))[0] == 0.0


def test_success_pays_once_at_the_first_tick() -> None:
    out = R.success(np.array([True, True, False]), np.array([False, True, False]))
    np.testing.assert_array_equal(out, [1.0, 0.0, 0.0])


def test_compute_rewards_weights_every_term_and_advances_the_state() -> None:
    st = R.RewardState(1)
    st.reset_rows(np.array([True]), np.zeros((1, 14)))
    before = {
        "target_pose": pose([0.3, 0.2, 0.1], [0.3, -0.2, 0.1]),
        "active": np.array([[True, False]]),
    }
    after = {
        "privileged.hand_pose": pose([0.3, 0.2, 0.12], [0, 0, 0]),
        "qd": np.full((1, 14), 0.1),
        "tau": np.zeros((1, 14)),
        "success": np.array([True]),
    }
    w = dict.fromkeys(R.TERMS, 0.0)
    w["tracking_position"], w["success"], w["joint_acceleration"] = 10.0, 3.0, 0.01
    total, terms = R.compute_rewards(
        w, st, before, after, np.zeros((1, 28)), np.zeros((1, 28)), np.ones((1, 28), bool)
    )
    assert set(terms) == set(R.TERMS)
    assert total[0] == pytest.approx(10 * -0.02 + 3.0 + 0.01 * -25.0)
    np.testing.assert_allclose(st.acc_prev, 5.0)
    np.testing.assert_allclose(st.qd_prev, 0.1)
    assert st.success_prev[0]
