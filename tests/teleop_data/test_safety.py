"""Tests for the input/output safety layer (teleop_data.safety)."""

from __future__ import annotations

import dataclasses
import logging
import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_data.safety import SafetyConfig, SafetyLayer
from teleop_data.transforms import axis_angle_to_quat, quat_angle

Q_LOWER = np.full(14, -1.5)
Q_UPPER = np.full(14, 1.5)
TAU_LIMIT = np.full(14, 25.0)
TAU_LIMIT[[5, 6, 12, 13]] = 5.0  # wrist pitch/yaw
MARGIN = SafetyConfig().joint_margin
STEP = SafetyConfig().max_step_rad
WS_LO = np.array(SafetyConfig().workspace_lo)
WS_HI = np.array(SafetyConfig().workspace_hi)

HOME_POS = np.array([[0.3, 0.2, 0.0], [0.3, -0.2, 0.0]])
IDENT = np.array([1.0, 0.0, 0.0, 0.0])
HOME_QUAT = np.stack([IDENT, IDENT])
DT = 0.02

# Deterministic and leaves no example database behind in the repository.
PROPERTY = settings(max_examples=200, deadline=None, derandomize=True, database=None)


def make_layer(config: SafetyConfig | None = None) -> SafetyLayer:
    layer = SafetyLayer(config or SafetyConfig(), Q_LOWER, Q_UPPER, TAU_LIMIT)
    layer.reset(np.zeros(14), HOME_POS, HOME_QUAT, 0.0)
    return layer


def tick(layer: SafetyLayer, k: int, pos=HOME_POS, quat=HOME_QUAT):
    """Tick k of a well-behaved stream: t_now = frame_time = k * DT."""
    return layer.check_input(k * DT, k * DT, pos, quat)


def shifted(arm: int, dx: float, base=HOME_POS) -> np.ndarray:
    p = base.copy()
    p[arm, 0] += dx
    return p


# ---------------------------------------------------------------------------- input gating


@pytest.mark.parametrize("arm", [0, 1])
@pytest.mark.parametrize(
    ("field", "index", "value", "what"),
    [
        ("pos", 1, np.nan, "position"),
        ("pos", 2, np.inf, "position"),
        ("quat", 0, np.nan, "quaternion"),
        ("quat", 3, -np.inf, "quaternion"),
    ],
)
def test_nonfinite_target_holds_that_arm_only(arm, field, index, value, what):
    layer = make_layer()
    moved = HOME_POS + 0.01
    v1 = tick(layer, 1, moved)
    assert v1.ok.tolist() == [True, True]

    pos, quat = moved + 0.01, HOME_QUAT.copy()
    (pos if field == "pos" else quat)[arm, index] = value
    v = tick(layer, 2, pos, quat)

    other = 1 - arm
    assert not v.ok[arm] and v.ok[other]
    np.testing.assert_array_equal(v.target_pos[arm], moved[arm])  # last accepted, not reset
    np.testing.assert_array_equal(v.target_quat[arm], IDENT)
    np.testing.assert_allclose(v.target_pos[other], moved[other] + 0.01, atol=1e-15)
    name = ("left", "right")[arm]
    assert len(v.reasons) == 1
    assert v.reasons[0].startswith(f"{name}: non-finite {what}")
    assert layer.counts["nonfinite"] == 1
    assert np.isfinite(v.target_pos).all() and np.isfinite(v.target_quat).all()


@pytest.mark.parametrize(
    ("quat", "needle"),
    [(np.zeros(4), "zero quaternion"), (1.5 * IDENT, "quaternion norm 1.5 is not unit")],
)
def test_bad_quaternion_holds(quat, needle):
    layer = make_layer()
    q = HOME_QUAT.copy()
    q[1] = quat
    v = tick(layer, 1, HOME_POS, q)
    assert v.ok.tolist() == [True, False]
    np.testing.assert_array_equal(v.target_quat[1], IDENT)
    assert v.reasons == (f"right: {needle} (tol 0.001)",)
    assert layer.counts["bad_quat"] == 1


def test_slightly_non_unit_quaternion_is_renormalised():
    layer = make_layer()
    direction = axis_angle_to_quat(np.array([1.0, 2.0, 3.0]), math.radians(10.0))
    q = np.stack([1.0005 * direction, IDENT])
    v = tick(layer, 1, HOME_POS, q)
    assert v.ok.tolist() == [True, True]
    assert v.reasons == ()
    assert abs(np.linalg.norm(v.target_quat[0]) - 1.0) < 1e-12
    np.testing.assert_allclose(v.target_quat[0], direction, atol=1e-15)


def test_time_backwards_holds_both_then_recovers():
    layer = make_layer()
    assert layer.check_input(0.02, 10.00, HOME_POS, HOME_QUAT).ok.all()
    v = layer.check_input(0.04, 9.99, HOME_POS + 0.01, HOME_QUAT)
    assert v.ok.tolist() == [False, False]
    np.testing.assert_array_equal(v.target_pos, HOME_POS)
    assert v.reasons == ("both: device time went backwards (9.9900 s < 10.0000 s)",)
    assert layer.counts["time_backwards"] == 1
    # A frame newer than the last accepted one is fine again.
    v = layer.check_input(0.06, 10.02, HOME_POS + 0.01, HOME_QUAT)
    assert v.ok.tolist() == [True, True]
    np.testing.assert_allclose(v.target_pos, HOME_POS + 0.01, atol=1e-15)


def test_stale_input_holds_both_until_fresh():
    layer = make_layer()
    assert layer.check_input(0.0, None, HOME_POS, HOME_QUAT).reasons == (
        "both: no controller frame received yet",
    )
    assert layer.check_input(0.50, 3.0, HOME_POS, HOME_QUAT).ok.all()
    # Device time freezes at 3.0 while the loop clock goes on.
    assert layer.check_input(0.55, 3.0, HOME_POS, HOME_QUAT).ok.all()  # 0.05 s old
    assert layer.check_input(0.59, 3.0, HOME_POS, HOME_QUAT).ok.all()  # 0.09 s old
    v = layer.check_input(0.62, 3.0, HOME_POS + 0.01, HOME_QUAT)  # 0.12 s old
    assert v.ok.tolist() == [False, False]
    np.testing.assert_array_equal(v.target_pos, HOME_POS)
    assert v.reasons == ("both: stale input: no new frame for 0.120 s > 0.100 s",)
    assert layer.check_input(0.64, 3.0, HOME_POS, HOME_QUAT).ok.tolist() == [False, False]
    assert layer.counts["stale"] == 3  # the "no frame yet" tick and the two stale ones
    v = layer.check_input(0.66, 3.01, HOME_POS + 0.01, HOME_QUAT)
    assert v.ok.tolist() == [True, True]
    np.testing.assert_allclose(v.target_pos, HOME_POS + 0.01, atol=1e-15)


@pytest.mark.parametrize(("dx", "ok"), [(0.07, False), (0.05, True)])
def test_position_jump(dx, ok):
    layer = make_layer()
    v = tick(layer, 1, shifted(0, dx))
    assert v.ok.tolist() == [ok, True]
    expected = shifted(0, dx) if ok else HOME_POS
    np.testing.assert_allclose(v.target_pos, expected, atol=1e-15)
    assert v.reasons == (() if ok else ("left: pose jump 0.070 m > 0.060 m",))
    assert layer.counts["pos_jump"] == (0 if ok else 1)


@pytest.mark.parametrize(("deg", "ok"), [(30.0, False), (20.0, True)])
def test_rotation_jump(deg, ok):
    layer = make_layer()
    q = HOME_QUAT.copy()
    q[1] = axis_angle_to_quat(np.array([0.3, -1.0, 0.5]), math.radians(deg))
    v = tick(layer, 1, HOME_POS, q)
    assert v.ok.tolist() == [True, ok]
    assert math.degrees(quat_angle(v.target_quat[1], IDENT)) == pytest.approx(
        deg if ok else 0.0, abs=1e-6
    )
    assert v.reasons == (() if ok else ("right: rotation jump 30.0 deg > 25.0 deg",))
    assert layer.counts["rot_jump"] == (0 if ok else 1)


def test_rebase_releases_a_held_arm():
    layer = make_layer()
    far = shifted(1, 0.2)
    for k in (1, 2, 3):  # the operator stays far away: held every tick
        v = tick(layer, k, far)
        assert v.ok.tolist() == [True, False]
        np.testing.assert_array_equal(v.target_pos[1], HOME_POS[1])
    assert layer.counts["pos_jump"] == 3
    assert not layer.rebase(1, np.array([np.nan, 0.0, 0.0]), IDENT)  # refused, unchanged
    assert not layer.rebase(1, far[1], 2.0 * IDENT)
    assert not tick(layer, 4, far).ok[1]
    assert layer.rebase(1, far[1], IDENT)
    v = tick(layer, 5, far)
    assert v.ok.tolist() == [True, True]
    np.testing.assert_allclose(v.target_pos[1], far[1], atol=1e-15)
    with pytest.raises(ValueError, match="rebase arm must be 0"):
        layer.rebase(2, far[1], IDENT)


def test_workspace_clamp_lands_on_the_boundary():
    layer = make_layer()
    start = np.array([[0.74, 0.69, -0.59], [0.3, -0.2, 0.0]])
    assert layer.rebase(0, start[0], IDENT)
    # Outside the box on x (+), y (+) and z (−); the jump is measured after clamping (≈ 1.7 cm).
    target = np.array([[0.80, 0.72, -0.65], [0.3, -0.2, 0.0]])
    v = tick(layer, 1, target)
    assert v.ok.tolist() == [True, True]
    assert v.target_pos[0].tolist() == [WS_HI[0], WS_HI[1], WS_LO[2]]  # exactly on the faces
    assert v.target_pos[1].tolist() == target[1].tolist()
    assert len(v.reasons) == 1 and v.reasons[0].startswith("left: position clamped")
    assert layer.counts["workspace_clamp"] == 1
    # Clamping does not hide a jump: here the clamped point would move 0.78 m.
    v = tick(layer, 2, np.array([[10.0, 0.2, 0.0], [0.3, -0.2, 0.0]]))
    assert v.ok.tolist() == [False, True]
    assert v.reasons[0].startswith("left: pose jump 0.781 m")


def test_hold_is_logged_as_warning(caplog):
    layer = make_layer(SafetyConfig(workspace_hi=(0.75, 0.7, 0.02)))
    with caplog.at_level(logging.DEBUG, logger="teleop_data.safety"):
        tick(layer, 1, shifted(0, 0.07))
        tick(layer, 2, np.array([[0.3, 0.2, 0.0], [0.3, -0.2, 0.04]]))
    levels = [(r.levelname, r.getMessage()) for r in caplog.records]
    assert levels[0] == ("WARNING", "left: pose jump 0.070 m > 0.060 m")
    assert levels[1][0] == "DEBUG" and "clamped" in levels[1][1]


# ---------------------------------------------------------------------------- output gating


def test_filter_command_clips_joints_rate_and_torque():
    layer = make_layer()
    q = np.zeros(14)
    q[0] = 0.1  # within the step: passes
    q[1] = 0.4  # rate-limited to 0.15
    q[8] = -9.0  # beyond the joint limit, and rate-limited (the tighter bound) too
    tau = np.zeros(14)
    tau[2] = 30.0  # > 25
    tau[12] = -7.0  # wrist pitch: > 5
    cmd = layer.filter_command(q, tau, np.zeros(14))
    assert cmd.held.tolist() == [False, False]
    assert cmd.q_target[[0, 1, 8]].tolist() == [0.1, STEP, -STEP]
    assert cmd.tau_ff[[2, 12]].tolist() == [25.0, -5.0]
    assert layer.counts == {"rate_clip": 2, "torque_clip": 2, "joint_clip": 1}
    # Walk to the joint limit: ends at upper − margin, never beyond.
    for _ in range(20):
        cmd = layer.filter_command(np.full(14, 1.5), np.zeros(14), np.zeros(14))
    np.testing.assert_array_equal(cmd.q_target, np.full(14, 1.5 - MARGIN))
    assert layer.counts["joint_clip"] == 1 + 2 * 20


def test_filter_command_holds():
    layer = make_layer()
    first = layer.filter_command(np.full(14, 0.1), np.full(14, 2.0), np.zeros(14))
    q = np.full(14, 0.2)
    q[9] = np.inf
    tau = np.full(14, 3.0)
    cmd = layer.filter_command(q, tau, np.zeros(14), hold=np.array([True, False]))
    # Left held by the caller, right by its own non-finite entry: both on the last safe command.
    assert cmd.held.tolist() == [True, True]
    np.testing.assert_array_equal(cmd.q_target, first.q_target)
    np.testing.assert_array_equal(cmd.tau_ff, first.tau_ff)
    assert len(cmd.reasons) == 1 and cmd.reasons[0].startswith("right: non-finite command")
    assert layer.counts == {"nonfinite_command": 1}
    cmd = layer.filter_command(q, tau, np.zeros(14), hold=np.array([False, True]))
    np.testing.assert_allclose(cmd.q_target[:7], 0.2, atol=1e-15)
    np.testing.assert_array_equal(cmd.q_target[7:], first.q_target[7:])
    assert cmd.tau_ff.tolist() == [3.0] * 7 + [2.0] * 7
    with pytest.raises(ValueError):  # outputs are read-only views of the layer's state
        cmd.q_target[0] = 1.0


def test_filter_command_falls_back_to_last_safe_if_output_nonfinite():
    layer = make_layer()
    last = layer.filter_command(np.full(14, 0.1), np.zeros(14), np.zeros(14))
    layer._cmd_hi = np.full(28, np.nan)  # simulate corrupted internal state
    cmd = layer.filter_command(np.full(14, 0.2), np.zeros(14), np.zeros(14))
    np.testing.assert_array_equal(cmd.q_target, last.q_target)
    assert cmd.held.tolist() == [True, True]
    assert np.isfinite(cmd.q_target).all() and np.isfinite(cmd.tau_ff).all()


def test_reset_clips_q_into_commanded_range():
    layer = make_layer()
    layer.reset(np.full(14, 2.0), HOME_POS, HOME_QUAT, 0.0)
    cmd = layer.filter_command(np.full(14, 2.0), np.zeros(14), np.zeros(14))
    np.testing.assert_array_equal(cmd.q_target, np.full(14, 1.5 - MARGIN))


def test_clip_torque():
    layer = make_layer()
    tau = np.array([30.0, -30.0, np.nan, np.inf, -np.inf, 1.0, 6.0] * 2)
    out = layer.clip_torque(tau)
    assert out.tolist() == [25.0, -25.0, 0.0, 0.0, 0.0, 1.0, 5.0] * 2
    assert layer.counts == {"nonfinite_command": 1, "torque_clip": 1}


# ---------------------------------------------------------------------------- properties

WILD = st.floats(allow_nan=True, allow_infinity=True)  # includes ±1e308 and subnormals


def wild_or(shape: tuple[int, ...], lo: float, hi: float) -> st.SearchStrategy[np.ndarray]:
    """Arbitrary IEEE floats (NaN, ±inf, huge) or plausible values in [lo, hi]."""
    return st.one_of(
        hnp.arrays(np.float64, shape, elements=WILD),
        hnp.arrays(np.float64, shape, elements=st.floats(lo, hi)),
    )


COMMAND_STEPS = st.lists(
    st.tuples(
        wild_or((14,), -3.0, 3.0),
        wild_or((14,), -40.0, 40.0),
        st.none() | hnp.arrays(np.bool_, (2,)),
    ),
    min_size=1,
    max_size=6,
)


@PROPERTY
@given(q0=hnp.arrays(np.float64, (14,), elements=st.floats(-3.0, 3.0)), steps=COMMAND_STEPS)
def test_filter_command_outputs_always_safe(q0, steps):
    layer = SafetyLayer(SafetyConfig(), Q_LOWER, Q_UPPER, TAU_LIMIT)
    layer.reset(q0, HOME_POS, HOME_QUAT, 0.0)
    prev_q = np.clip(q0, Q_LOWER + MARGIN, Q_UPPER - MARGIN)
    prev_tau = np.zeros(14)
    for q, tau, hold in steps:
        cmd = layer.filter_command(q, tau, np.zeros(14), hold)
        assert np.isfinite(cmd.q_target).all() and np.isfinite(cmd.tau_ff).all()
        assert (cmd.q_target >= Q_LOWER + MARGIN).all() and (cmd.q_target <= Q_UPPER - MARGIN).all()
        assert (np.abs(cmd.q_target - prev_q) <= STEP + 1e-12).all()
        assert (np.abs(cmd.tau_ff) <= TAU_LIMIT).all()
        for arm, sl in ((0, slice(0, 7)), (1, slice(7, 14))):
            if cmd.held[arm]:
                np.testing.assert_array_equal(cmd.q_target[sl], prev_q[sl])
                np.testing.assert_array_equal(cmd.tau_ff[sl], prev_tau[sl])
            if hold is not None and hold[arm]:
                assert cmd.held[arm]
        prev_q, prev_tau = cmd.q_target, cmd.tau_ff


def _near_unit_quats(raw: np.ndarray) -> np.ndarray:
    """(2, 5) in [-1, 1] -> (2, 4) quaternions within ~12° of identity, norm within 1 ± 5e-4."""
    q = IDENT + 0.1 * raw[:, :4]
    return q / np.linalg.norm(q, axis=1, keepdims=True) * (1.0 + 5e-4 * raw[:, 4:])


PLAUSIBLE_POS = hnp.arrays(np.float64, (2, 3), elements=st.floats(-0.02, 0.02)).map(
    lambda d: HOME_POS + d
)
NEAR_UNIT = hnp.arrays(np.float64, (2, 5), elements=st.floats(-1.0, 1.0)).map(_near_unit_quats)
# Plausible values are listed more than once so that a good share (~20 %) of arm-ticks is
# accepted and that path is exercised, not just the rejections.
INPUT_STEPS = st.lists(
    st.tuples(
        st.floats(0.0, 0.12),  # loop clock advance (s)
        st.one_of(
            st.tuples(st.just("advance"), st.floats(0.0, 0.05)),
            st.tuples(st.just("advance"), st.floats(-0.05, 0.05)),
            st.tuples(st.just("raw"), st.none() | WILD),
        ),
        st.one_of(
            PLAUSIBLE_POS,
            PLAUSIBLE_POS,
            hnp.arrays(np.float64, (2, 3), elements=st.floats(-2.0, 2.0)),
            hnp.arrays(np.float64, (2, 3), elements=WILD),
        ),
        st.one_of(NEAR_UNIT, NEAR_UNIT, hnp.arrays(np.float64, (2, 4), elements=WILD)),
    ),
    min_size=1,
    max_size=8,
)


@PROPERTY
@given(steps=INPUT_STEPS)
def test_check_input_outputs_always_safe(steps):
    layer = make_layer()
    t, frame = 0.0, 0.0
    prev_pos, prev_quat = HOME_POS.copy(), HOME_QUAT.copy()
    for dt, (how, value), pos, quat in steps:
        t += dt
        if how == "advance":
            ft = frame = frame + value
        else:
            ft = value  # None or an arbitrary float
        v = layer.check_input(t, ft, pos, quat)
        assert v.ok.shape == (2,) and v.target_pos.shape == (2, 3) and v.target_quat.shape == (2, 4)
        assert np.isfinite(v.target_pos).all() and np.isfinite(v.target_quat).all()
        np.testing.assert_allclose(np.linalg.norm(v.target_quat, axis=1), 1.0, atol=1e-12)
        assert (v.target_pos >= WS_LO).all() and (v.target_pos <= WS_HI).all()
        for arm in (0, 1):
            if v.ok[arm]:
                assert np.linalg.norm(v.target_pos[arm] - prev_pos[arm]) <= 0.06 + 1e-12
                assert math.degrees(quat_angle(v.target_quat[arm], prev_quat[arm])) <= 25.0 + 1e-6
            else:
                np.testing.assert_array_equal(v.target_pos[arm], prev_pos[arm])
                np.testing.assert_array_equal(v.target_quat[arm], prev_quat[arm])
        prev_pos, prev_quat = v.target_pos, v.target_quat


@PROPERTY
@given(tau=hnp.arrays(np.float64, (14,), elements=WILD))
def test_clip_torque_always_finite_and_bounded(tau):
    out = make_layer().clip_torque(tau)
    assert np.isfinite(out).all()
    assert (np.abs(out) <= TAU_LIMIT).all()
    inside = np.isfinite(tau) & (np.abs(tau) <= TAU_LIMIT)
    np.testing.assert_array_equal(out[inside], tau[inside])


# ---------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("max_step_rad", -1.0, "SafetyConfig.max_step_rad must be > 0, got -1.0"),
        ("stale_timeout_s", 0.0, "SafetyConfig.stale_timeout_s must be > 0, got 0.0"),
        ("max_pos_jump_m", math.nan, "SafetyConfig.max_pos_jump_m must be finite, got nan"),
        ("max_rot_jump_deg", 200.0, "SafetyConfig.max_rot_jump_deg must be <= 180, got 200.0"),
        ("quat_norm_tol", 1.0, "SafetyConfig.quat_norm_tol must be < 1, got 1.0"),
        ("joint_margin", -0.01, "SafetyConfig.joint_margin must be >= 0, got -0.01"),
        ("max_joint_speed", 0.0, "SafetyConfig.max_joint_speed must be > 0, got 0.0"),
        ("max_step_rad", "0.1", "SafetyConfig.max_step_rad must be a number, got '0.1'"),
        ("workspace_lo", (0.0, 0.0), "SafetyConfig.workspace_lo must have shape (3,), got"),
        ("workspace_hi", (0.75, -0.8, 0.6), "SafetyConfig.workspace_lo must be < workspace_hi"),
    ],
)
def test_config_validation(field, value, message):
    with pytest.raises(ValueError) as err:
        SafetyConfig(**{field: value})
    assert str(err.value).startswith(message)
    with pytest.raises(ValueError, match=f"SafetyConfig.{field}|workspace_lo"):
        dataclasses.replace(SafetyConfig(), **{field: value})


def test_layer_validation():
    cfg = SafetyConfig()
    with pytest.raises(ValueError, match=r"q_lower must have shape \(14,\), got shape \(7,\)"):
        SafetyLayer(cfg, np.zeros(7), Q_UPPER, TAU_LIMIT)
    with pytest.raises(ValueError, match=r"tau_limit must be > 0.*joints \[3\]"):
        SafetyLayer(cfg, Q_LOWER, Q_UPPER, np.where(np.arange(14) == 3, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"violated at joints \[0\]"):
        SafetyLayer(cfg, Q_LOWER, np.where(np.arange(14) == 0, -1.49, 1.5), TAU_LIMIT)
    layer = SafetyLayer(cfg, Q_LOWER, Q_UPPER, TAU_LIMIT)
    with pytest.raises(RuntimeError, match="reset"):
        layer.check_input(0.0, 0.0, HOME_POS, HOME_QUAT)
    with pytest.raises(ValueError, match="reset q must be finite"):
        layer.reset(np.full(14, np.nan), HOME_POS, HOME_QUAT, 0.0)
    layer.reset(np.zeros(14), HOME_POS, HOME_QUAT, 0.0)
    with pytest.raises(ValueError, match=r"target_pos must have shape \(2, 3\), got shape \(3,\)"):
        layer.check_input(0.0, 0.0, HOME_POS[0], HOME_QUAT)
    with pytest.raises(ValueError, match=r"hold must have shape \(2,\)"):
        layer.filter_command(np.zeros(14), np.zeros(14), np.zeros(14), np.array([True]))


def test_a_lasting_hold_warns_once_then_logs_at_debug(caplog):
    layer = make_layer()
    with caplog.at_level(logging.DEBUG, logger="teleop_data.safety"):
        for k in range(5):  # the same jump keeps the left arm held on every tick
            tick(layer, k + 1, shifted(0, 0.07))
    holds = [r for r in caplog.records if "pose jump" in r.getMessage()]
    assert [r.levelname for r in holds] == ["WARNING"] + ["DEBUG"] * 4
    assert layer.counts["pos_jump"] == 5


# ------------------------------------------------------------------ τ_ff motion bound (#14.3)
INV_I = np.stack([np.diag(np.full(7, 1.0 / 0.01))] * 2)  # decoupled joints, 0.01 kg·m²


def test_bound_feedforward_passes_zero_and_small_torques_unchanged():
    from teleop_data.safety import bound_feedforward

    qd = np.linspace(-9.0, 9.0, 14)
    zero = np.zeros(14)
    out = bound_feedforward(zero, qd, INV_I, TAU_LIMIT, 10.0, 0.004)
    np.testing.assert_array_equal(out, zero)
    small = np.full(14, 0.01)  # Δv = 0.004 rad/s per step: far inside every headway
    np.testing.assert_array_equal(
        bound_feedforward(small, qd, INV_I, TAU_LIMIT, 10.0, 0.004), small
    )


def test_bound_feedforward_limits_acceleration_towards_the_limit_and_brakes_past_it():
    from teleop_data.safety import FF_SPEED_MARGIN, bound_feedforward

    dt, vmax = 0.004, 10.0
    qd = np.zeros(14)
    qd[:7] = 9.0  # left arm near the limit, moving up
    tau = np.tile(TAU_LIMIT[:7], 2)
    out = bound_feedforward(tau, qd, INV_I, TAU_LIMIT, vmax, dt)
    dv = dt * out[:7] / 0.01
    assert (dv <= FF_SPEED_MARGIN * (vmax - 9.0) + 1e-12).all()  # half the 1 rad/s headway
    # The right arm at rest: one step of full τ_ff would reach 10 rad/s on the lightest
    # joint, so the arm's τ_ff is scaled (not turned) to half the 10 rad/s headway.
    dv_right = dt * out[7:] / 0.01
    assert dv_right.max() == pytest.approx(FF_SPEED_MARGIN * vmax)
    np.testing.assert_allclose(out[7:] / tau[7:], out[7] / tau[7])
    # Opposing the motion: braking is kept (same sign), up to the headway the other way.
    brake = bound_feedforward(-tau, qd, INV_I, TAU_LIMIT, vmax, dt)
    assert (np.sign(brake) == -1.0).all()
    assert (dt * brake[:7] / 0.01 >= -FF_SPEED_MARGIN * (vmax + 9.0) - 1e-12).all()
    # Past the limit τ_ff brakes, even when asked for nothing or for more speed.
    qd[:7] = 10.5
    for ask in (np.zeros(14), tau):
        out = bound_feedforward(ask, qd, INV_I, TAU_LIMIT, vmax, dt)
        assert (out[:7] < 0.0).all()


class _SaturatingFeedforward:
    """An adversarial controller: τ_ff at its limit on every joint, alternating sign between
    neighbouring joints and every 15 ticks; the joint targets follow the measured joints (so the
    PD does not resist) within the command gate's rate bound."""

    name = "saturating_tau_ff"

    def __init__(self) -> None:
        self.k = 0

    def reset(self, q: np.ndarray) -> None:
        self.k = 0

    def act(self, obs, active):
        from teleop_data.robot import TORQUE_LIMITS

        self.k += 1
        sign = 1.0 if (self.k // 15) % 2 == 0 else -1.0
        return obs.state[:14].copy(), sign * TORQUE_LIMITS * np.array([1.0, -1.0] * 7)

    def sync(self, q_command: np.ndarray) -> None:
        pass


def _peak_substep_speed(monkeypatch, max_joint_speed: float) -> float:
    """Peak |q̇| over every 250 Hz physics substep of 2 s under the saturating controller."""
    import mujoco

    from teleop_data.loop import TeleopLoop
    from teleop_data.operators import make_operator
    from teleop_data.sim import TeleopSim

    sim = TeleopSim("door")
    loop = TeleopLoop(
        sim,
        _SaturatingFeedforward(),
        make_operator("door"),
        safety=SafetyConfig(max_joint_speed=max_joint_speed),
    )
    peak = [0.0]
    step = mujoco.mj_step

    def recording_step(m, d, *args):
        step(m, d, *args)
        peak[0] = max(peak[0], float(np.abs(d.qvel[sim.index.dof]).max()))

    monkeypatch.setattr(mujoco, "mj_step", recording_step)
    loop.reset(3)
    for _ in range(100):
        loop.tick()
    return peak[0]


def test_saturating_feedforward_keeps_joint_speed_under_the_limit(monkeypatch):
    """The probe's defect: τ_ff at its limit spun a wrist past 25 rad/s in a tick. With the
    bound every substep's joint speed stays under SafetyConfig.max_joint_speed (two limits)."""
    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    unbounded = _peak_substep_speed(monkeypatch, 1e9)
    assert unbounded > 20.0  # what the layer allowed before the bound
    for limit in (10.0, 6.0):
        assert _peak_substep_speed(monkeypatch, limit) <= limit
