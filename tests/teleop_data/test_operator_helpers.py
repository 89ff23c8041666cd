"""The scripted operators' per-frame helpers against the array arithmetic they replace, bit for
bit (signed zeros included): their frames, and so every recording, stay the same."""

from __future__ import annotations

import numpy as np

from teleop_data.operators.base import hand_quat
from teleop_data.operators.door import push_pose
from teleop_data.robot import FINGERTIP_FROM_PALM_M
from teleop_data.sim import SceneState
from teleop_data.tasks import ObjectView
from teleop_data.transforms import axis_angle_to_quat, quat_mul


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def _hand_quat_arrays(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """hand_quat's former body."""
    q = axis_angle_to_quat([0, 0, 1], yaw)
    q = quat_mul(q, axis_angle_to_quat([0, 1, 0], pitch))
    return quat_mul(q, axis_angle_to_quat([1, 0, 0], roll))


def test_hand_quat_matches_the_axis_angle_products():
    rng = np.random.default_rng(0)
    for yaw in [0.0, -0.0, 0.3, -2.9, *rng.uniform(-4.0, 4.0, 300)]:
        for pitch, roll in ((0.0, 0.0), (0.15, 0.0), (0.15, np.pi / 2), (-0.0, -np.pi / 2)):
            assert _bits(hand_quat(yaw, pitch, roll)) == _bits(_hand_quat_arrays(yaw, pitch, roll))


def test_push_pose_matches_its_array_form():
    rng = np.random.default_rng(1)
    for _ in range(300):
        hinge = rng.normal(size=3)
        radius = float(rng.uniform(0.2, 0.5))
        seen = SceneState(
            0.0, np.zeros((2, 3)), np.zeros((2, 4)),
            ObjectView(poses={"hinge": (hinge, None)}, scalars={"handle_radius": radius}),
        )  # fmt: skip
        angle, depth = float(rng.uniform(-0.2, 1.6)), float(rng.uniform(-0.08, 0.07))
        along = np.array([np.sin(angle), np.cos(angle), 0.0])
        into = np.array([np.cos(angle), -np.sin(angle), 0.0])
        ref = hinge + radius * along + into * (depth - FINGERTIP_FROM_PALM_M)
        pos, quat = push_pose(seen, angle, depth)
        assert _bits(pos) == _bits(ref)
        assert _bits(quat) == _bits(_hand_quat_arrays(-angle, 0.0, 0.0))
