"""Resampling policies (conversions.resample) against exact and analytic references.

Stated tolerances:
- at a sample time every policy returns the sample itself, bit for bit;
- slerp of a constant-rate rotation is exact (≤ 1e-9 rad), whatever the sample times;
- a human-like VR pose trajectory (0.25 m, 0.4 rad moves + 10 Hz tremor of 1 mm / 0.5°) sampled
  at jittered 72–90 Hz and resampled onto the 50 Hz grid by lerp/slerp is within 0.1 mm and 0.1°
  of the true pose (the interpolation bound h²·max|ẍ|/8 is ~0.05 mm at h = 1/72 s);
- leave-one-out on recorded controller frames: a frame resampled from its neighbours is within
  2 mm / 0.5° of itself (seen: 0.8 mm, 0.09°; the operator's tremor limits this).
"""

from __future__ import annotations

import numpy as np
import pytest

from conversions.resample import (
    any_within,
    grid,
    last_at_or_before,
    lerp_at,
    max_age_ns,
    period_ns,
    slerp_at,
    slerp_pairs,
    split_on_gaps,
)
from teleop_data.transforms import axis_angle_to_quat, quat_angle, yup_to_zup_quat


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rows of unit quaternions."""
    d = np.abs(np.sum(a * b, axis=-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return 2 * np.arccos(np.clip(d, -1, 1))


def test_grid_counts_and_periods() -> None:
    assert period_ns(50) == 20_000_000 and period_ns(25) == 40_000_000
    assert grid(0, 8_500_000_000, 20_000_000).size == 425
    assert grid(0, 8_500_000_000, 40_000_000).size == 213  # ⌈8.5 × 25⌉
    assert grid(100, 100, 7).size == 0
    with pytest.raises(ValueError, match="divisor"):
        period_ns(7)


def test_split_on_gaps() -> None:
    t = np.array([0, 20, 40, 100, 120, 200]) * 1_000_000
    assert split_on_gaps(t, 40_000_000) == [(0, 3), (3, 5), (5, 6)]
    assert split_on_gaps(t, 80_000_000) == [(0, 6)]
    assert split_on_gaps(np.array([], dtype=np.int64), 1) == []


def test_sample_times_return_samples_exactly() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.integers(5, 30, 50)) * 1_000_000
    x = rng.normal(size=(50, 7))
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    assert np.array_equal(lerp_at(t, x, t), x)
    assert np.array_equal(slerp_at(t, q, t), q)  # also the sign of each sample
    assert np.array_equal(last_at_or_before(t, x, t), x)


def test_lerp_between_samples_and_bounds() -> None:
    t = np.array([0, 10, 30])
    x = np.array([[0.0], [1.0], [3.0]])
    assert lerp_at(t, x, np.array([5, 20, 30]))[:, 0] == pytest.approx([0.5, 2.0, 3.0])
    with pytest.raises(ValueError, match="outside the samples"):
        lerp_at(t, x, np.array([31]))


def test_slerp_constant_rate_rotation_is_exact() -> None:
    rng = np.random.default_rng(1)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    omega = 2.0  # rad/s
    t = np.sort(rng.uniform(0, 2e9, 200)).astype(np.int64)
    q = np.array([axis_angle_to_quat(axis, omega * s / 1e9) for s in t])
    q[::3] *= -1  # the same rotations with the other sign: the sign check must handle them
    g = grid(int(t[0]), int(t[-1]), 20_000_000)
    want = np.array([axis_angle_to_quat(axis, omega * s / 1e9) for s in g])
    assert _angle(slerp_at(t, q, g), want).max() < 1e-9


def test_slerp_takes_the_short_arc_and_handles_absent_objects() -> None:
    a = np.array([1.0, 0.0, 0.0, 0.0])
    b = -axis_angle_to_quat([0, 0, 1], 0.2)  # 0.2 rad away, opposite sign
    mid = slerp_pairs(a, b, np.array(0.5))
    assert quat_angle(mid, axis_angle_to_quat([0, 0, 1], 0.1)) < 1e-12
    zero = np.zeros(4)
    assert np.array_equal(slerp_pairs(zero, zero, np.array(0.3)), zero)


def _vr_trajectory(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A hand pose over time (s): minimum-jerk reach of 0.25 m and 0.4 rad over 1.2 s, plus a
    10 Hz tremor of 1 mm and 0.5°. Returns positions (n, 3) and quaternions (n, 4)."""
    s = np.clip(t_s / 1.2, 0, 1)
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    tremor = np.sin(2 * np.pi * 10 * t_s)
    pos = np.stack([0.25 * mj, 0.1 * mj, 0.001 * tremor], axis=1)
    ang = 0.4 * mj + np.deg2rad(0.5) * tremor
    axis = np.array([0.2, 0.9, 0.4]) / np.linalg.norm([0.2, 0.9, 0.4])
    quat = np.array([axis_angle_to_quat(axis, a) for a in ang])
    return pos, quat


def test_resampled_vr_poses_match_an_analytic_trajectory() -> None:
    rng = np.random.default_rng(2)
    # A controller stream at a jittery 72–90 Hz (the scripted operator's rates).
    dt = rng.uniform(1 / 90, 1 / 72, 200)
    t_s = np.concatenate([[0.0], np.cumsum(dt)])
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    pos, quat = _vr_trajectory(t_ns / 1e9)
    g = grid(0, int(t_ns[-1]), period_ns(50))
    want_p, want_q = _vr_trajectory(g / 1e9)
    got_p = lerp_at(t_ns, pos, g)
    got_q = slerp_at(t_ns, quat, g)
    assert np.linalg.norm(got_p - want_p, axis=1).max() < 1e-4  # 0.1 mm
    assert np.rad2deg(_angle(got_q, want_q)).max() < 0.1  # 0.1°


def test_recorded_controller_frames_resample_consistently(recording) -> None:
    """Leave-one-out on the recorded controller stream: each interior frame, resampled by
    lerp/slerp from the frames around it, lies within 2 mm and 0.5° of itself."""
    c = recording.controller
    t = np.round(c.device_time * 1e9).astype(np.int64)
    keep = np.r_[True, np.diff(t) > 0]
    t, pos, quat = t[keep], c.pos[keep], c.quat[keep]
    idx = np.arange(1, t.size - 1)
    others = np.setdiff1d(np.arange(t.size), idx[::2])  # leave every other interior frame out
    test = idx[::2]
    for k in range(2):
        if not c.tracked[keep][:, k].all():
            continue
        p_hat = lerp_at(t[others], pos[others, k], t[test])
        q_hat = slerp_at(t[others], quat[others, k], t[test])
        err_p = np.linalg.norm(p_hat - pos[test, k], axis=1)
        err_q = np.rad2deg(_angle(q_hat, quat[test, k]))
        assert err_p.max() < 2e-3, (k, err_p.max())
        assert err_q.max() < 0.5, (k, err_q.max())
        # The y-up → z-up boundary conversion commutes with slerp (a fixed rotation).
        zq = np.array([yup_to_zup_quat(q) for q in quat[others, k]])
        z_hat = slerp_at(t[others], zq, t[test])
        want = np.array([yup_to_zup_quat(q) for q in q_hat])
        assert _angle(z_hat, want).max() < 1e-7


def test_last_at_or_before_and_its_maximum_age() -> None:
    t = np.array([0, 20, 40, 100]) * 1_000_000
    x = np.arange(4)
    g = np.array([0, 30, 60]) * 1_000_000
    assert last_at_or_before(t, x, g).tolist() == [0, 1, 2]
    assert max_age_ns(t, g).tolist() == [0, 10_000_000, 20_000_000]
    with pytest.raises(ValueError, match="maximum age"):
        last_at_or_before(t, x, np.array([90_000_000]), max_age=40_000_000)


def test_any_within_counts_presses_inside_each_frame() -> None:
    t = np.array([0, 5, 12, 25, 39, 41])
    pressed = np.array([[0, 0], [1, 0], [0, 0], [0, 1], [0, 0], [1, 1]], dtype=bool)
    got = any_within(t, pressed, np.array([0, 20, 40, 60]), 20)
    assert got.tolist() == [[True, False], [False, True], [True, True], [False, False]]
