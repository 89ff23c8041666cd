"""VR input model, per-arm clutch and button edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_data.transforms import axis_angle_to_quat, quat_angle, quat_mul
from teleop_data.vr_input import (
    VALID_BUTTONS,
    ArmClutch,
    BimanualClutch,
    ButtonEdges,
    ClutchConfig,
    ControllerFrame,
    HandInput,
    to_robot_frame,
)

ID = np.array([1.0, 0.0, 0.0, 0.0])


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q)


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def hand(pos=(0.0, 1.2, -0.3), quat=ID, grip=1.0, trigger=0.0, **kw) -> HandInput:
    return HandInput(np.asarray(pos, float), np.asarray(quat, float), grip, trigger, **kw)


def frame(left: HandInput, right: HandInput, seq: int = 0) -> ControllerFrame:
    return ControllerFrame(left, right, device_time=0.011 * seq, seq=seq)


def engaged_clutch(
    config: ClutchConfig | None = None, seed: int = 0
) -> tuple[ArmClutch, HandInput, np.ndarray, np.ndarray]:
    """A clutch engaged at a random controller pose and a random measured hand pose."""
    rng = np.random.default_rng(seed)
    c = ArmClutch(config)
    c.reset([0.2, 0.2, 0.9], ID)
    h0 = hand(rng.normal(size=3), _unit(rng.normal(size=4)))
    p_h, q_h = rng.normal(size=3), _unit(rng.normal(size=4))
    s = c.update(h0, p_h, q_h)
    assert s.engaged and s.just_engaged
    return c, h0, p_h, q_h


def test_first_engaged_tick_equals_measured_pose() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        c = ArmClutch(ClutchConfig(yaw_offset=float(rng.uniform(-3, 3))))
        c.reset(rng.normal(size=3), _unit(rng.normal(size=4)))
        p_h, q_h = rng.normal(size=3), _unit(rng.normal(size=4))
        h = hand(rng.normal(size=3), _unit(rng.normal(size=4)))
        s = c.update(h, p_h, q_h)
        assert s.engaged and s.just_engaged and not s.just_released
        np.testing.assert_allclose(s.target_pos, p_h, rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.target_quat, q_h, rtol=0, atol=1e-12)
        # holding the controller still keeps the target there
        s = c.update(h, p_h + 1.0, q_h)
        assert s.engaged and not s.just_engaged
        np.testing.assert_allclose(s.target_pos, p_h, rtol=0, atol=1e-12)
        assert _same_rotation(s.target_quat, q_h, 1e-12)


def test_forward_motion_maps_to_robot_x() -> None:
    c, h0, p_h, q_h = engaged_clutch()
    s = c.update(hand(h0.position + [0, 0, -0.10], h0.orientation), p_h, q_h)
    np.testing.assert_allclose(s.target_pos - p_h, [0.10, 0, 0], rtol=0, atol=1e-12)
    assert _same_rotation(s.target_quat, q_h, 1e-12)
    # WebXR up → robot up, WebXR right → robot -y
    s = c.update(hand(h0.position + [0.05, 0.02, 0], h0.orientation), p_h, q_h)
    np.testing.assert_allclose(s.target_pos - p_h, [0, -0.05, 0.02], rtol=0, atol=1e-12)


def test_position_scale() -> None:
    c, h0, p_h, q_h = engaged_clutch(ClutchConfig(position_scale=0.5))
    s = c.update(hand(h0.position + [0, 0, -0.10], h0.orientation), p_h, q_h)
    np.testing.assert_allclose(s.target_pos - p_h, [0.05, 0, 0], rtol=0, atol=1e-12)


def test_yaw_about_webxr_up_rotates_target_about_robot_z() -> None:
    c, h0, p_h, q_h = engaged_clutch(seed=2)
    rot = axis_angle_to_quat([0, 1, 0], math.radians(30))
    s = c.update(hand(h0.position, quat_mul(rot, h0.orientation)), p_h, q_h)
    expected = quat_mul(axis_angle_to_quat([0, 0, 1], math.radians(30)), q_h)
    assert _same_rotation(s.target_quat, expected, 1e-12)
    assert quat_angle(s.target_quat, q_h) == pytest.approx(math.radians(30), abs=1e-12)
    assert np.linalg.norm(s.target_quat) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(s.target_pos, p_h, rtol=0, atol=1e-12)


def test_target_quat_sign_is_continuous_through_full_turn() -> None:
    c, h0, p_h, q_h = engaged_clutch(seed=3)
    prev = q_h
    for deg in range(0, 721, 5):
        rot = axis_angle_to_quat([0.3, 1, -0.2], math.radians(deg))
        s = c.update(hand(h0.position, quat_mul(rot, h0.orientation)), p_h, q_h)
        assert np.dot(s.target_quat, prev) > 0.99
        prev = s.target_quat


def test_release_holds_and_reengage_relatches_without_jump() -> None:
    c, h0, p_h, q_h = engaged_clutch(seed=4)
    moved = hand(h0.position + [0.1, 0.0, -0.2], h0.orientation)
    held = c.update(moved, p_h, q_h)
    s = c.update(hand(moved.position, moved.orientation, grip=0.0), p_h, q_h)
    assert not s.engaged and s.just_released
    np.testing.assert_array_equal(s.target_pos, held.target_pos)
    np.testing.assert_array_equal(s.target_quat, held.target_quat)
    # the controller keeps moving while released: the target doesn't
    for k in range(5):
        rot = axis_angle_to_quat([1, 0, 0], 0.2 * k)
        s = c.update(hand(moved.position + [0.0, 0.1 * k, 0.3], rot, grip=0.1), p_h, q_h)
        assert not s.engaged and not s.just_released
        np.testing.assert_array_equal(s.target_pos, held.target_pos)
        np.testing.assert_array_equal(s.target_quat, held.target_quat)
    # re-engage somewhere else: the target starts at the new measured pose
    rng = np.random.default_rng(5)
    p_h2, q_h2 = rng.normal(size=3), _unit(rng.normal(size=4))
    h2 = hand([0.4, 1.0, -0.5], _unit(rng.normal(size=4)))
    s = c.update(h2, p_h2, q_h2)
    assert s.engaged and s.just_engaged
    np.testing.assert_allclose(s.target_pos, p_h2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.target_quat, q_h2, rtol=0, atol=1e-12)
    s = c.update(hand(h2.position + [0, 0, -0.1], h2.orientation), p_h, q_h)
    np.testing.assert_allclose(s.target_pos - p_h2, [0.1, 0, 0], rtol=0, atol=1e-12)


def test_disengaged_target_is_reset_pose() -> None:
    c = ArmClutch()
    c.reset([0.3, 0.2, 1.0], [2.0, 0, 0, 0])
    s = c.update(hand(grip=0.0), np.zeros(3), ID)
    assert not s.engaged
    np.testing.assert_array_equal(s.target_pos, [0.3, 0.2, 1.0])
    np.testing.assert_array_equal(s.target_quat, ID)
    with pytest.raises(RuntimeError, match="reset"):
        ArmClutch().update(hand(), np.zeros(3), ID)


def test_grip_hysteresis() -> None:
    c = ArmClutch()
    c.reset(np.zeros(3), ID)
    for g in (0.0, 0.5, 0.59):
        assert not c.update(hand(grip=g), np.zeros(3), ID).engaged
    assert c.update(hand(grip=0.6), np.zeros(3), ID).just_engaged
    for g in (0.5, 0.41, 0.59, 0.5):
        s = c.update(hand(grip=g), np.zeros(3), ID)
        assert s.engaged and not s.just_released
    s = c.update(hand(grip=0.4), np.zeros(3), ID)
    assert not s.engaged and s.just_released
    assert not c.update(hand(grip=0.5), np.zeros(3), ID).engaged
    # a non-finite grip counts as released
    assert c.update(hand(grip=1.0), np.zeros(3), ID).engaged
    assert c.update(hand(grip=math.nan), np.zeros(3), ID).just_released


def test_tracking_loss_clutches_out_until_fresh_press() -> None:
    c, h0, p_h, q_h = engaged_clutch(seed=6)
    held = c.update(hand(h0.position + [0, 0, -0.05], h0.orientation), p_h, q_h)
    s = c.update(hand(h0.position + [1, 1, 1], h0.orientation, tracked=False), p_h, q_h)
    assert not s.engaged and s.just_released
    np.testing.assert_array_equal(s.target_pos, held.target_pos)
    # tracking back, grip still held: stays out
    for _ in range(3):
        s = c.update(hand(h0.position + [0.3, 0, 0], h0.orientation), p_h, q_h)
        assert not s.engaged
        np.testing.assert_array_equal(s.target_pos, held.target_pos)
    # release (not far enough first: 0.5 is inside the hysteresis band), then press again
    assert not c.update(hand(h0.position, h0.orientation, grip=0.5), p_h, q_h).engaged
    assert not c.update(hand(h0.position, h0.orientation, grip=0.6), p_h, q_h).engaged
    assert not c.update(hand(h0.position, h0.orientation, grip=0.0), p_h, q_h).engaged
    p_new, q_new = np.array([0.1, -0.2, 0.8]), _unit(np.array([0.9, 0.1, 0.3, -0.2]))
    s = c.update(hand(h0.position + [0.3, 0, 0], h0.orientation), p_new, q_new)
    assert s.just_engaged
    np.testing.assert_allclose(s.target_pos, p_new, rtol=0, atol=1e-12)
    # untracked controllers never engage
    c2 = ArmClutch()
    c2.reset(np.zeros(3), ID)
    assert not c2.update(hand(tracked=False), np.zeros(3), ID).engaged
    assert c2.update(hand(), np.zeros(3), ID).just_engaged


@pytest.mark.parametrize("bad", ["position", "orientation", "zero_quat", "inf"])
def test_nonfinite_pose_passes_through_without_corrupting_latch(bad: str) -> None:
    c, h0, p_h, q_h = engaged_clutch(seed=7)
    good = c.update(hand(h0.position + [0, 0, -0.1], h0.orientation), p_h, q_h)
    pos, quat = h0.position.copy(), h0.orientation.copy()
    if bad == "position":
        pos[1] = np.nan
    elif bad == "orientation":
        quat[2] = np.nan
    elif bad == "zero_quat":
        quat[:] = 0.0
    else:
        pos[0] = np.inf
    s = c.update(hand(pos, quat), p_h, q_h)
    assert s.engaged
    assert np.isnan(s.target_pos).all() and np.isnan(s.target_quat).all()
    # recovery: consistent with the original latch
    rot = axis_angle_to_quat([0, 1, 0], 0.25)
    s = c.update(hand(h0.position + [0.02, 0, 0], quat_mul(rot, h0.orientation)), p_h, q_h)
    assert np.isfinite(s.target_pos).all() and np.isfinite(s.target_quat).all()
    np.testing.assert_allclose(s.target_pos - p_h, [0, -0.02, 0], rtol=0, atol=1e-12)
    expected = quat_mul(axis_angle_to_quat([0, 0, 1], 0.25), q_h)
    assert _same_rotation(s.target_quat, expected, 1e-12)
    # a release during a bad tick holds the last finite target
    c.update(hand(h0.position + [0, 0, -0.1], h0.orientation), p_h, q_h)
    c.update(hand(pos, quat), p_h, q_h)
    s = c.update(hand(pos, quat, grip=0.0), p_h, q_h)
    assert s.just_released
    np.testing.assert_allclose(s.target_pos, good.target_pos, rtol=0, atol=1e-12)


def test_nonfinite_pose_does_not_engage() -> None:
    c = ArmClutch()
    c.reset([0.1, 0.2, 0.3], ID)
    s = c.update(hand([np.nan, 0, 0]), np.zeros(3), ID)
    assert not s.engaged and not s.just_engaged
    np.testing.assert_array_equal(s.target_pos, [0.1, 0.2, 0.3])
    s = c.update(hand(), np.array([np.nan, 0, 0]), ID)  # bad measured pose
    assert not s.engaged
    s = c.update(hand(), np.zeros(3), ID)  # both fine: engages while the grip is held
    assert s.just_engaged
    np.testing.assert_array_equal(s.target_pos, np.zeros(3))


def test_trigger_sets_clipped_gripper() -> None:
    c = ArmClutch()
    c.reset(np.zeros(3), ID)
    assert c.update(hand(grip=0.0), np.zeros(3), ID).gripper == 0.0
    for trig, expected in [(0.3, 0.3), (1.7, 1.0), (-0.5, 0.0), (0.8, 0.8), (math.nan, 0.8)]:
        assert c.update(hand(grip=0.0, trigger=trig), np.zeros(3), ID).gripper == expected
    assert c.update(hand(trigger=math.inf), np.zeros(3), ID).gripper == 0.8


def test_yaw_offset_rotates_deltas() -> None:
    yaw = math.radians(90)
    c, h0, p_h, q_h = engaged_clutch(ClutchConfig(yaw_offset=yaw), seed=8)
    # WebXR forward → robot x → rotated by +90° about z → robot +y
    s = c.update(hand(h0.position + [0, 0, -0.1], h0.orientation), p_h, q_h)
    np.testing.assert_allclose(s.target_pos - p_h, [0, 0.1, 0], rtol=0, atol=1e-12)
    # rotation about WebXR +x (robot -y) becomes rotation about robot +x
    rot = axis_angle_to_quat([1, 0, 0], 0.3)
    s = c.update(hand(h0.position, quat_mul(rot, h0.orientation)), p_h, q_h)
    expected = quat_mul(axis_angle_to_quat([1, 0, 0], 0.3), q_h)
    assert _same_rotation(s.target_quat, expected, 1e-12)
    # yaw about up is unaffected by the yaw offset
    p, q = to_robot_frame(hand([0, 0, -1], axis_angle_to_quat([0, 1, 0], 0.2)), yaw)
    np.testing.assert_allclose(p, [0, 1, 0], atol=1e-12)
    assert _same_rotation(q, axis_angle_to_quat([0, 0, 1], 0.2 + yaw), 1e-12)


def test_to_robot_frame_without_yaw() -> None:
    p, q = to_robot_frame(hand([0.1, 1.5, -0.4], axis_angle_to_quat([0, 0, -1], 0.5)))
    np.testing.assert_allclose(p, [0.4, -0.1, 1.5], atol=1e-15)
    # rotation about WebXR -z (forward) is rotation about robot +x
    assert _same_rotation(q, axis_angle_to_quat([1, 0, 0], 0.5), 1e-12)


def test_bimanual_clutch() -> None:
    b = BimanualClutch()
    home_p = np.array([[0.3, 0.2, 0.9], [0.3, -0.2, 0.9]])
    home_q = np.tile(ID, (2, 1))
    b.reset(home_p, home_q)
    np.testing.assert_array_equal(b.targets()[0], home_p)
    np.testing.assert_array_equal(b.engaged(), [False, False])
    meas_p = home_p + 0.01
    left = hand([-0.2, 1.2, -0.3], grip=1.0, trigger=0.25)
    right = hand([0.2, 1.2, -0.3], grip=0.0, trigger=0.75)
    sl, sr = b.update(frame(left, right), meas_p, home_q)
    assert sl.just_engaged and not sr.engaged
    np.testing.assert_array_equal(b.engaged(), [True, False])
    np.testing.assert_allclose(b.grippers(), [0.25, 0.75])
    b.update(
        frame(hand(left.position + [0, 0, -0.1]), hand(right.position + [0, 0, -0.1], grip=0.0), 1),
        meas_p,
        home_q,
    )
    pos, quat = b.targets()
    assert pos.shape == (2, 3) and quat.shape == (2, 4)
    np.testing.assert_allclose(pos[0], meas_p[0] + [0.1, 0, 0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pos[1], home_p[1])
    with pytest.raises(ValueError, match="shape"):
        b.reset(home_p[0], home_q)
    with pytest.raises(RuntimeError, match="reset"):
        BimanualClutch().targets()


def test_button_edges_report_rising_edges_only() -> None:
    e = ButtonEdges()
    seq = [
        ({"X"}, set(), set()),  # baseline: already held, not an edge
        ({"X"}, {"A"}, {"A"}),
        ({"X"}, {"A"}, set()),
        (set(), {"A", "B"}, {"B"}),
        ({"Y", "thumbstick"}, {"thumbstick"}, {"Y", "left_thumbstick", "right_thumbstick"}),
        (set(), set(), set()),
        ({"X"}, {"A"}, {"X", "A"}),
    ]
    for k, (lb, rb, expected) in enumerate(seq):
        f = frame(hand(buttons=lb), hand(buttons=rb), k)
        assert e.update(f) == frozenset(expected), k
    e.reset()
    assert e.update(frame(hand(buttons={"Y"}), hand())) == frozenset()


def test_inputs_are_immutable_copies() -> None:
    pos = np.array([0.0, 1.0, 2.0])
    h = hand(pos)
    pos[0] = 5.0
    assert h.position[0] == 0.0
    with pytest.raises(ValueError):
        h.position[0] = 1.0
    c, h0, p_h, q_h = engaged_clutch(seed=9)
    s = c.update(h0, p_h, q_h)
    with pytest.raises(ValueError):
        s.target_pos[0] = 1.0


@pytest.mark.parametrize(
    ("kwargs", "field", "value"),
    [
        ({"engage_threshold": 1.5}, "engage_threshold", "1.5"),
        ({"engage_threshold": 0.0, "release_threshold": 0.0}, "engage_threshold", "0.0"),
        ({"release_threshold": 0.7}, "release_threshold", "0.7"),
        ({"release_threshold": 0.6}, "release_threshold", "0.6"),
        ({"release_threshold": -0.1}, "release_threshold", "-0.1"),
        ({"position_scale": 0.0}, "position_scale", "0.0"),
        ({"position_scale": -2.0}, "position_scale", "-2.0"),
        ({"yaw_offset": math.nan}, "yaw_offset", "nan"),
        ({"position_scale": "1"}, "position_scale", "'1'"),
    ],
)
def test_invalid_config_names_field_and_value(kwargs: dict, field: str, value: str) -> None:
    with pytest.raises(ValueError, match=field) as info:
        ClutchConfig(**kwargs)
    assert value in str(info.value)


def test_unknown_buttons_rejected_with_valid_list() -> None:
    assert frozenset({"X", "Y", "A", "B", "thumbstick"}) == VALID_BUTTONS
    with pytest.raises(ValueError, match="menu") as info:
        hand(buttons={"A", "menu"})
    for name in sorted(VALID_BUTTONS):
        assert repr(name) in str(info.value)
    with pytest.raises(ValueError, match="left controller"):
        frame(hand(buttons={"A"}), hand())
    with pytest.raises(ValueError, match="right controller"):
        frame(hand(), hand(buttons={"Y"}))
    with pytest.raises(ValueError, match="shape"):
        hand(pos=[0.0, 1.0])
