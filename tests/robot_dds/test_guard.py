"""The command guard alone (no DDS): start, ramps, holds, and limits under fuzzing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_data.robot import CONTROL_DT, HOME_Q, TORQUE_LIMITS
from teleop_data.robot_dds.guard import CommandGuard, LinkSafetyConfig

LO = np.full(14, -2.0)
HI = np.full(14, 2.0)
KP, KD = np.full(14, 50.0), np.full(14, 2.0)


def _guard(**kw) -> CommandGuard:
    return CommandGuard(LO, HI, TORQUE_LIMITS, KP, KD, LinkSafetyConfig(**kw))


def test_nothing_is_published_before_state_nor_far_from_the_measured_pose() -> None:
    g = _guard()
    assert g.next(HOME_Q, np.zeros(14)) is None and g.phase == "waiting"
    g.arm(HOME_Q)
    far = HOME_Q + 0.2
    assert g.next(far, np.zeros(14)) is None and g.phase == "armed"
    out = g.next(HOME_Q + 0.01, np.zeros(14))
    assert out is not None and out.phase == "ramp_in"
    assert out.weight == pytest.approx(CONTROL_DT / 1.0)


def test_weight_ramps_in_over_ramp_in_s_then_stays_at_one() -> None:
    g = _guard(ramp_in_s=0.5)
    g.arm(HOME_Q)
    weights = [g.next(HOME_Q, np.zeros(14)).weight for _ in range(40)]
    ticks = math.ceil(0.5 / CONTROL_DT)  # 25
    assert weights[ticks - 2] < 1.0 and weights[ticks - 1] == pytest.approx(1.0, abs=1e-9)
    assert g.phase == "active" and weights[-1] == 1.0


def test_a_trip_holds_the_last_safe_command_and_reaches_weight_zero_in_ramp_out_s() -> None:
    g = _guard(ramp_in_s=0.1, ramp_out_s=0.4)
    g.arm(HOME_Q)
    for k in range(10):
        last = g.next(HOME_Q + 0.01 * k, np.full(14, 0.5))
    g.trip("watchdog: test")
    outs = [g.next(np.full(14, np.nan), np.full(14, 99.0)) for _ in range(25)]
    for o in outs:  # held: the last safe command, whatever is asked
        np.testing.assert_array_equal(o.q, last.q)
        np.testing.assert_array_equal(o.tau, last.tau)
    weights = [o.weight for o in outs]
    n = math.ceil(0.4 / CONTROL_DT - 1e-9)  # 20 ticks = 0.4 s
    assert weights[n - 1] == 0.0 and weights[n - 2] > 0.0
    assert g.phase == "off" and all(w == 0.0 for w in weights[n:])
    assert g.trip_reason == "watchdog: test"


@pytest.mark.parametrize("seed", [0, 1])
def test_fuzzed_commands_never_leave_the_limits_nor_go_non_finite(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = LinkSafetyConfig(ramp_in_s=0.1)
    g = _guard(ramp_in_s=0.1)
    g.arm(np.zeros(14))
    assert g.next(np.zeros(14), np.zeros(14)) is not None  # near the measured pose: starts
    prev = np.zeros(14)
    specials = np.array([np.nan, np.inf, -np.inf, 1e30, -1e30])
    for _ in range(2000):
        q = rng.normal(0.0, 3.0, 14)
        tau = rng.normal(0.0, 50.0, 14)
        mask = rng.random(14) < 0.1
        q[mask] = rng.choice(specials, mask.sum())
        tau[rng.random(14) < 0.1] = rng.choice(specials)
        out = g.next(q, tau)
        assert out is not None
        fields = (out.q, out.dq, out.tau, out.kp, out.kd, [out.weight])
        assert all(np.isfinite(f).all() for f in fields)
        assert (out.q >= LO + cfg.joint_margin - 1e-12).all()
        assert (out.q <= HI - cfg.joint_margin + 1e-12).all()
        assert np.abs(out.q - prev).max() <= cfg.max_step_rad + 1e-12
        assert (np.abs(out.tau) <= TORQUE_LIMITS + 1e-12).all()
        assert 0.0 <= out.weight <= 1.0
        prev = out.q


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("state_timeout_s", 0.0, "state_timeout_s must be > 0"),
        ("ramp_out_s", 0.8, "ramp_out_s must be ≤ 0.5"),
        ("ramp_in_s", float("nan"), "ramp_in_s must be a finite number"),
        ("joint_margin", -0.1, "joint_margin must be > 0"),
    ],
)
def test_config_errors_name_the_field_and_value(field: str, value: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LinkSafetyConfig(**{field: value})


def test_arm_rejects_a_non_finite_pose() -> None:
    with pytest.raises(ValueError, match="finite"):
        _guard().arm(np.full(14, np.nan))
