"""The batched clutch and input gate against BimanualClutch and SafetyLayer, bit for bit, on
random streams with every rare branch: engage, release, hysteresis, non-finite poses and
triggers, jumps, clamps, stale and backwards clocks, rebases."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from teleop_data.robot import TORQUE_LIMITS
from teleop_data.safety import SafetyConfig, SafetyLayer
from teleop_data.transforms import yup_to_zup_position, yup_to_zup_quat
from teleop_data.vector.inputs import ClutchBatch, InputGateBatch, hypot_rows, robot_frame
from teleop_data.vr_input import BimanualClutch, ControllerFrame, HandInput

logging.getLogger("teleop_data.safety").setLevel(logging.CRITICAL)
N = 6


def _unit(rng, shape):
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_robot_frame_matches_to_robot_frame():
    rng = np.random.default_rng(0)
    p, q = rng.normal(size=(300, 3)), rng.normal(size=(300, 4))
    q[:5] = 0.0
    q[5:8, 2] = np.nan
    bp, bq = robot_frame(p, q)
    np.testing.assert_array_equal(bp, [yup_to_zup_position(v) for v in p])
    np.testing.assert_array_equal(bq, [yup_to_zup_quat(v) for v in q])


def _frame_stream(rng, ticks):
    """Per tick: which slots get a frame, and WebXR poses, grips, triggers (N, 2, ·)."""
    pos = rng.normal(0.0, 0.2, (N, 2, 3))
    quat = _unit(rng, (N, 2))
    grip = np.zeros((N, 2))
    for _ in range(ticks):
        pos = pos + rng.normal(0.0, 0.005, pos.shape)
        quat = quat + rng.normal(0.0, 0.01, quat.shape)
        quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
        flip = rng.random((N, 2)) < 0.05
        grip = np.where(flip, rng.choice([0.0, 0.5, 1.0, np.nan], (N, 2)), grip)
        trigger = rng.uniform(-0.2, 1.2, (N, 2))
        trigger[rng.random((N, 2)) < 0.05] = np.nan
        p, q = pos.copy(), quat.copy()
        p[rng.random((N, 2)) < 0.03] = np.nan
        q[rng.random((N, 2)) < 0.03] = 0.0
        yield rng.random(N) < 0.8, p, q, grip.copy(), trigger


def test_clutch_batch_matches_bimanual_clutch():
    rng = np.random.default_rng(1)
    hand_pos, hand_quat = rng.normal(0.3, 0.1, (N, 2, 3)), _unit(rng, (N, 2))
    refs = [BimanualClutch() for _ in range(N)]
    batch = ClutchBatch(N)
    for k in range(N):
        refs[k].reset(hand_pos[k], hand_quat[k])
        batch.reset(k, hand_pos[k], hand_quat[k])
    seen = {"engaged": 0, "just": 0, "nan": 0}
    for has, p, q, grip, trig in _frame_stream(rng, 400):
        measured = hand_pos + rng.normal(0.0, 0.01, hand_pos.shape)
        rows = np.flatnonzero(has)
        just = batch.update(
            rows, (p[rows], q[rows], grip[rows], trig[rows]), measured[rows], hand_quat[rows]
        )
        for i, k in enumerate(rows.tolist()):
            hands = [HandInput(p[k, a], q[k, a], grip[k, a], trig[k, a]) for a in (0, 1)]
            states = refs[k].update(ControllerFrame(*hands, 0.0, 0), measured[k], hand_quat[k])
            assert just[i].tolist() == [s.just_engaged for s in states]
            seen["just"] += int(just[i].sum())
        for k in range(N):
            tp, tq = refs[k].targets()
            np.testing.assert_array_equal(batch.out_pos[k], tp)
            np.testing.assert_array_equal(batch.out_quat[k], tq)
            np.testing.assert_array_equal(batch.engaged[k], refs[k].engaged())
            np.testing.assert_array_equal(batch.gripper[k], refs[k].grippers())
            seen["nan"] += int(np.isnan(tp).any())
        seen["engaged"] += int(batch.engaged.sum())
    assert seen["engaged"] > 1000 and seen["just"] > 20 and seen["nan"] > 5


def _gate_stream(rng, ticks, pos, quat):
    """Per tick: control time, device times (NaN: none yet), targets (N, 2, ·) that walk from
    ``pos`` (N, 2, 3) / ``quat`` (N, 2, 4)."""
    pos, quat = pos.copy(), quat.copy()
    ft = np.full(N, np.nan)
    for tick in range(ticks):
        t = 0.02 * tick
        pos[0, :, 2] = 0.599  # slot 0 rides the workspace's top: clamped now and then
        pos = pos + rng.normal(0.0, 0.004, pos.shape)
        quat = quat + rng.normal(0.0, 0.01, quat.shape)
        quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
        adv = rng.choice([0.02, 0.0, -0.05], N, p=[0.85, 0.12, 0.03])
        ft = np.where(np.isnan(ft) & (rng.random(N) < 0.5), t, ft + adv)
        p, q = pos.copy(), quat.copy()  # the rest are one-tick glitches
        p[rng.random((N, 2)) < 0.03] += [0.1, 0.0, 0.0]
        q[rng.random((N, 2)) < 0.03] = _unit(rng, ())
        p[rng.random((N, 2)) < 0.02] = np.nan
        q[rng.random((N, 2)) < 0.02] *= 1.01
        p[rng.random((N, 2)) < 0.03] += [0.0, 0.0, 1.0]  # leaves the workspace
        yield t, ft.copy(), p, q


def test_input_gate_batch_matches_safety_layer():
    rng = np.random.default_rng(2)
    cfg = SafetyConfig()
    lo, hi = -np.ones(14), np.ones(14)

    def layer():
        return SafetyLayer(cfg, lo, hi, TORQUE_LIMITS)

    refs = [layer() for _ in range(N)]
    batch = InputGateBatch([layer() for _ in range(N)])
    q0, p0, r0 = np.zeros(14), rng.uniform(0.0, 0.4, (N, 2, 3)), _unit(rng, (N, 2))
    for k in range(N):
        refs[k].reset(q0, p0[k], r0[k], 0.0)
        batch.reset(k, q0, p0[k], r0[k], 0.0)
    oks = 0
    rows = np.arange(N)
    for t, ft, p, q in _gate_stream(rng, 500, p0, r0):
        for k in np.flatnonzero(rng.random(N) < 0.05).tolist():
            refs[k].rebase(1, p[k, 1], q[k, 1])
            batch.rebase(k, 1, p[k, 1], q[k, 1])
        ok = batch.check(rows, np.full(N, t), ft, p, q)
        for k in range(N):
            v = refs[k].check_input(t, None if np.isnan(ft[k]) else ft[k], p[k], q[k])
            np.testing.assert_array_equal(ok[k], v.ok)
            np.testing.assert_array_equal(batch.pos[k], v.target_pos)
            np.testing.assert_array_equal(batch.quat[k], v.target_quat)
            oks += int(v.ok.all())
    kinds = set()
    for k in range(N):
        assert batch.layers[k].counts == refs[k].counts
        kinds |= set(refs[k].counts)
    assert {"stale", "pos_jump", "rot_jump", "workspace_clamp", "bad_quat", "nonfinite"} <= kinds
    assert oks > 1000


def test_clutch_batch_refuses_a_yaw_offset() -> None:
    from teleop_data.vr_input import ClutchConfig

    with pytest.raises(ValueError, match=r"ClutchConfig.yaw_offset must be 0 .* got 0.3"):
        ClutchBatch(2, ClutchConfig(yaw_offset=0.3))


def test_hypot_rows_is_math_hypot_and_math_dist():
    """Row norms and distances as the per-slot gate computes them, bit for bit, also for
    zeros of both signs, infinities, NaNs, huge and tiny values."""
    rng = np.random.default_rng(7)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 1e-310, 5e-324])
    for d in (3, 4):
        v = rng.normal(size=(400, d)) * rng.choice([1e-160, 1e-3, 1.0, 1e160], size=(400, 1))
        w = rng.normal(size=(400, d))
        hit = rng.random((400, d)) < 0.15
        v[hit] = rng.choice(special, hit.sum())
        w[rng.random((400, d)) < 0.1] = np.inf
        got = hypot_rows(v.reshape(200, 2, d))
        assert got.shape == (200, 2)
        ref = np.array([math.hypot(*x) for x in v.tolist()]).reshape(200, 2)
        np.testing.assert_array_equal(got, ref)
        with np.errstate(invalid="ignore", over="ignore"):
            dist = hypot_rows(v - w)
        ref = [math.dist(x, y) for x, y in zip(v.tolist(), w.tolist(), strict=True)]
        np.testing.assert_array_equal(dist, ref)
