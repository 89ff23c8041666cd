"""Episode metrics and their statistics, against analytic references."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from teleop_data.metrics import (
    CONTROL_DT,
    EpisodeTrace,
    TraceRecorder,
    aggregate,
    episode_metrics,
    mean_ci95,
    paired_difference,
    quat_angle_batch,
    student_t_ppf,
    wilson_interval,
)
from teleop_data.transforms import axis_angle_to_quat, quat_angle, quat_mul

REQUIRED_CELL_KEYS = {
    "success_rate",
    "tracking_error_cm",
    "orientation_error_deg",
    "smoothness_rad_s2",
    "jerk",
    "torque_nm",
    "energy",
}


def make_trace(n: int = 50, dt: float = CONTROL_DT, **overrides: object) -> EpisodeTrace:
    """A still, perfectly tracked, fully engaged episode of ``n`` ticks, with overrides."""
    quat = np.zeros((n, 2, 4))
    quat[..., 0] = 1.0
    pos = np.tile(np.array([[0.3, 0.2, 1.0], [0.3, -0.2, 1.0]]), (n, 1, 1))
    fields: dict[str, object] = {
        "dt": dt,
        "q": np.zeros((n, 14)),
        "qd": np.zeros((n, 14)),
        "tau": np.zeros((n, 14)),
        "target_pos": pos.copy(),
        "target_quat": quat.copy(),
        "hand_pos": pos.copy(),
        "hand_quat": quat.copy(),
        "engaged": np.ones((n, 2), dtype=bool),
        "success": True,
    }
    fields.update(overrides)
    return EpisodeTrace(**fields)  # type: ignore[arg-type]


def random_unit_vectors(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    v = rng.normal(size=(*shape, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------- smoothness, jerk


def test_sinusoid_smoothness_and_jerk_match_analytic_values() -> None:
    # q = A sin(ωt + φ_j), qd = Aω cos(ωt + φ_j): |q̈| averages (2/π)Aω² over whole periods and
    # the jerk -Aω³ cos has RMS Aω³/√2. Finite differences at fine dt agree to well under 1 %.
    amp, freq, dt, periods = 0.4, 1.5, 1e-3, 3
    omega = 2 * math.pi * freq
    n = round(periods / (freq * dt)) + 1  # n - 1 differences span exactly `periods` periods
    t = np.arange(n)[:, None] * dt
    phase = np.linspace(0.0, 2.0, 14)[None, :]
    trace = make_trace(
        n,
        dt=dt,
        q=amp * np.sin(omega * t + phase),
        qd=amp * omega * np.cos(omega * t + phase),
    )
    m = episode_metrics(trace)
    assert m["smoothness_rad_s2"] == pytest.approx(2 / math.pi * amp * omega**2, rel=0.01)
    assert m["jerk"] == pytest.approx(amp * omega**3 / math.sqrt(2), rel=0.01)


def test_smoothness_uses_control_rate_finite_difference() -> None:
    # qd ramps by 0.1 rad/s per tick: q̈ = 0.1 / 0.02 = 5 rad/s² exactly, zero jerk.
    n = 20
    qd = 0.1 * np.arange(n)[:, None] * np.ones((1, 14))
    m = episode_metrics(make_trace(n, qd=qd))
    assert m["smoothness_rad_s2"] == pytest.approx(5.0, rel=1e-12)
    assert m["jerk"] == pytest.approx(0.0, abs=1e-9)


def test_too_short_for_differences_gives_nan() -> None:
    m1 = episode_metrics(make_trace(1))
    assert math.isnan(m1["smoothness_rad_s2"]) and math.isnan(m1["jerk"])
    m2 = episode_metrics(make_trace(2))
    assert m2["smoothness_rad_s2"] == 0.0 and math.isnan(m2["jerk"])


# ---------------------------------------------------------------------------- torque, energy


def test_constant_torque_and_velocity_give_exact_energy() -> None:
    n, dt = 100, CONTROL_DT
    signs = np.where(np.arange(14) % 2 == 0, 1.0, -1.0)
    tau = np.tile(2.0 * signs, (n, 1))  # N·m, alternating sign: |τ| = 2
    qd = np.tile(-0.5 * np.ones(14), (n, 1))  # rad/s: half the joints do negative work
    m = episode_metrics(make_trace(n, dt=dt, tau=tau, qd=qd))
    assert m["torque_nm"] == pytest.approx(2.0, rel=1e-12)
    assert m["energy_j"] == pytest.approx(14 * 2.0 * 0.5 * n * dt, rel=1e-12)  # 28 J
    assert m["duration_s"] == pytest.approx(n * dt, rel=1e-12)
    assert m["success"] == 1.0
    assert episode_metrics(make_trace(n, success=False))["success"] == 0.0


# ---------------------------------------------------------------------------- tracking


def test_constant_three_cm_offset() -> None:
    rng = np.random.default_rng(0)
    n = 40
    hand_pos = rng.uniform(-0.5, 0.5, size=(n, 2, 3))
    target_pos = hand_pos + 0.03 * random_unit_vectors(rng, (n, 2))
    m = episode_metrics(make_trace(n, hand_pos=hand_pos, target_pos=target_pos))
    assert m["tracking_error_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["tracking_error_p95_cm"] == pytest.approx(3.0, abs=1e-9)


def test_p95_is_the_95th_percentile_of_hand_tick_samples() -> None:
    # 100 engaged hand-ticks with errors 1..100 mm → mean 5.05 cm; p95 (linear) at rank 94.05.
    n = 50
    err_m = np.arange(1, 101, dtype=float).reshape(n, 2) * 1e-3
    hand_pos = np.zeros((n, 2, 3))
    target_pos = hand_pos.copy()
    target_pos[..., 2] = err_m
    m = episode_metrics(make_trace(n, hand_pos=hand_pos, target_pos=target_pos))
    assert m["tracking_error_cm"] == pytest.approx(5.05, abs=1e-9)
    assert m["tracking_error_p95_cm"] == pytest.approx(9.505, abs=1e-9)


def test_known_ten_degree_rotation() -> None:
    rng = np.random.default_rng(1)
    n = 30
    hand_quat = random_quats(rng, (n, 2))
    axes = random_unit_vectors(rng, (n, 2))
    target_quat = np.empty_like(hand_quat)
    for k in range(n):
        for h in range(2):
            target_quat[k, h] = quat_mul(
                hand_quat[k, h], axis_angle_to_quat(axes[k, h], math.radians(10.0))
            )
    target_quat[::3] *= -1.0  # q and -q are the same orientation
    m = episode_metrics(make_trace(n, hand_quat=hand_quat, target_quat=target_quat))
    assert m["orientation_error_deg"] == pytest.approx(10.0, abs=1e-9)


def test_quat_angle_batch_matches_scalar_helper_and_is_exact_for_small_angles() -> None:
    rng = np.random.default_rng(2)
    a, b = random_quats(rng, (200,)), random_quats(rng, (200,))
    ref = np.array([quat_angle(x, y) for x, y in zip(a, b, strict=True)])
    np.testing.assert_allclose(quat_angle_batch(a, b), ref, atol=1e-7)
    tiny = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 1e-7)
    assert quat_angle_batch(np.array([1.0, 0, 0, 0]), tiny) == pytest.approx(1e-7, rel=1e-6)


def test_disengaged_ticks_are_excluded() -> None:
    n = 20
    hand_pos = np.zeros((n, 2, 3))
    target_pos = hand_pos.copy()
    target_pos[..., 0] = 0.03
    engaged = np.zeros((n, 2), dtype=bool)
    engaged[5:15, 0] = True  # left hand engaged for ten ticks
    engaged[8:12, 1] = True  # right for four
    off = ~engaged
    target_pos[off, 0] = 0.50  # huge error while the clutch is open: must not count
    target_quat = np.zeros((n, 2, 4))
    target_quat[..., 0] = 1.0
    target_quat[off] = axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), math.radians(90.0))
    m = episode_metrics(
        make_trace(n, hand_pos=hand_pos, target_pos=target_pos, target_quat=target_quat,
                   engaged=engaged)
    )  # fmt: skip
    assert m["tracking_error_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["tracking_error_p95_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["orientation_error_deg"] == pytest.approx(0.0, abs=1e-9)


def test_all_disengaged_gives_nan_tracking() -> None:
    n = 10
    m = episode_metrics(make_trace(n, engaged=np.zeros((n, 2), dtype=bool)))
    for key in ("tracking_error_cm", "tracking_error_p95_cm", "orientation_error_deg"):
        assert math.isnan(m[key]), key
    assert m["torque_nm"] == 0.0 and m["energy_j"] == 0.0


# ---------------------------------------------------------------------------- trace containers


@pytest.mark.parametrize(
    ("field", "bad", "expected"),
    [
        ("tau", np.zeros((5, 7)), "(5, 14)"),
        ("target_quat", np.zeros((5, 2, 3)), "(5, 2, 4)"),
        ("engaged", np.ones((4, 2), dtype=bool), "(5, 2)"),
        ("hand_pos", np.zeros((5, 6)), "(5, 2, 3)"),
    ],
)
def test_shape_errors_name_the_field(field: str, bad: np.ndarray, expected: str) -> None:
    with pytest.raises(ValueError, match=rf"{field}.*expected shape \({expected[1:-1]}\)") as e:
        make_trace(5, **{field: bad})
    assert str(bad.shape) in str(e.value)


def test_first_field_shape_is_also_checked() -> None:
    with pytest.raises(ValueError, match=r"EpisodeTrace\.q: expected shape \(N, 14\)"):
        make_trace(5, q=np.float64(0.0))


def test_bad_dt_is_rejected() -> None:
    with pytest.raises(ValueError, match="dt"):
        make_trace(5, dt=0.0)


def test_recorder_grows_and_round_trips() -> None:
    rng = np.random.default_rng(3)
    n = 37
    ref = make_trace(
        n,
        q=rng.normal(size=(n, 14)),
        qd=rng.normal(size=(n, 14)),
        tau=rng.normal(size=(n, 14)),
        target_pos=rng.normal(size=(n, 2, 3)),
        target_quat=random_quats(rng, (n, 2)),
        hand_pos=rng.normal(size=(n, 2, 3)),
        hand_quat=random_quats(rng, (n, 2)),
        engaged=rng.random((n, 2)) > 0.3,
        success=False,
    )
    rec = TraceRecorder(dt=CONTROL_DT, capacity=4)
    for k in range(n):
        rec.append(
            ref.q[k], ref.qd[k], ref.tau[k], ref.target_pos[k], ref.target_quat[k],
            ref.hand_pos[k], ref.hand_quat[k], ref.engaged[k],
        )  # fmt: skip
    assert len(rec) == n
    out = rec.finish(success=False)
    for name in ("q", "qd", "tau", "target_pos", "target_quat", "hand_pos", "hand_quat"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name))
    np.testing.assert_array_equal(out.engaged, ref.engaged)
    assert out.engaged.dtype == bool and out.dt == CONTROL_DT and out.success is False
    assert episode_metrics(out) == pytest.approx(episode_metrics(ref), nan_ok=True)


def test_recorder_rejects_bad_row_and_stays_intact() -> None:
    rec = TraceRecorder()
    z14, p, q = np.zeros(14), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1))
    rec.append(z14, z14, z14, p, q, p, q, np.array([True, False]))
    with pytest.raises(ValueError, match=r"hand_quat expected shape \(2, 4\), got \(4,\)"):
        rec.append(z14, z14, z14, p, q, p, q[0], np.array([True, False]))
    assert len(rec) == 1
    assert rec.finish(True).n_ticks == 1


def test_empty_recording_gives_an_empty_trace() -> None:
    m = episode_metrics(TraceRecorder().finish(success=False))
    assert m["duration_s"] == 0.0 and m["energy_j"] == 0.0
    assert math.isnan(m["tracking_error_cm"]) and math.isnan(m["smoothness_rad_s2"])


# ---------------------------------------------------------------------------- statistics


def test_student_t_quantile() -> None:
    assert student_t_ppf(0.975, 10) == pytest.approx(2.228, abs=1e-3)
    assert student_t_ppf(0.975, 10) == pytest.approx(2.228138852, abs=1e-8)
    # Published table values (two-sided 95 %).
    for df, ref in [(1, 12.706), (2, 4.303), (5, 2.571), (30, 2.042), (120, 1.980)]:
        assert student_t_ppf(0.975, df) == pytest.approx(ref, abs=1e-3), df
    assert student_t_ppf(0.975, 1e7) == pytest.approx(1.959964, abs=1e-5)
    assert student_t_ppf(0.025, 10) == pytest.approx(-student_t_ppf(0.975, 10), abs=1e-12)
    assert student_t_ppf(0.5, 3) == 0.0


# scipy.stats.t.ppf(p, df) to 12 significant digits (recorded once with SciPy 1.18; importing
# scipy.stats costs seconds, and SciPy is not a dependency of the project itself).
SCIPY_T_PPF = [
    (3, 0.9, 1.6377443537),
    (3, 0.9995, 12.9239786367),
    (7, 0.975, 2.36462425159),
    (19, 0.975, 2.09302405441),
    (19, 0.9995, 3.88340585259),
    (49, 0.975, 2.00957523713),
    (1000, 0.975, 1.96233908083),
    (1000, 0.9995, 3.30028264842),
    (2.5, 0.975, 3.574654842),
]


@pytest.mark.parametrize("p", [0.6, 0.9, 0.975, 0.9995])
def test_student_t_quantile_closed_forms(p: float) -> None:
    # df = 1 is Cauchy: tan(π(p − ½)); df = 2: (2p − 1) / √(2p(1 − p)).
    assert student_t_ppf(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-10)
    assert student_t_ppf(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-10)


@pytest.mark.parametrize(("df", "p", "ref"), SCIPY_T_PPF)
def test_student_t_quantile_against_scipy_values(df: float, p: float, ref: float) -> None:
    assert student_t_ppf(p, df) == pytest.approx(ref, rel=1e-10)


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(9, 10)
    assert lo == pytest.approx(0.596, abs=1e-3)
    assert hi == pytest.approx(0.982, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_mean_ci95_against_hand_computation() -> None:
    s = mean_ci95([1.0, 2.0, 3.0, 4.0, 5.0, float("nan")])
    half = 2.776445105 * math.sqrt(2.5) / math.sqrt(5)  # t(0.975, 4) · s / √n
    assert s["n"] == 5 and s["mean"] == pytest.approx(3.0)
    assert s["ci95"] == pytest.approx([3.0 - half, 3.0 + half], abs=1e-8)
    one = mean_ci95([2.0])
    assert one["mean"] == 2.0 and all(math.isnan(x) for x in one["ci95"])


def test_aggregate_cell() -> None:
    rng = np.random.default_rng(4)
    episodes = []
    for i in range(10):
        m = episode_metrics(make_trace(20, qd=rng.normal(size=(20, 14)), tau=np.ones((20, 14))))
        m["success"] = 1.0 if i != 3 else 0.0
        m["tracking_error_cm"] = float(i)  # 0..9
        m["tracking_error_p95_cm"] = float(2 * i)
        m["orientation_error_deg"] = float("nan") if i < 4 else 5.0  # never engaged in four
        episodes.append(m)
    agg = aggregate(episodes)
    assert REQUIRED_CELL_KEYS <= agg.keys()
    assert agg["episodes"] == 10
    assert agg["success_rate"]["mean"] == pytest.approx(0.9)
    assert agg["success_rate"]["ci95"] == pytest.approx([0.596, 0.982], abs=1e-3)
    te = agg["tracking_error_cm"]
    half = 2.262157163 * np.std(np.arange(10.0), ddof=1) / math.sqrt(10)  # t(0.975, 9)
    assert te["mean"] == pytest.approx(4.5) and te["p95"] == pytest.approx(9.0)
    assert te["ci95"] == pytest.approx([4.5 - half, 4.5 + half], abs=1e-8)
    assert agg["orientation_error_deg"]["n"] == 6
    assert agg["orientation_error_deg"]["mean"] == pytest.approx(5.0)
    assert agg["orientation_error_deg"]["ci95"] == pytest.approx([5.0, 5.0])
    energies = [ep["energy_j"] for ep in episodes]
    assert agg["energy"]["mean"] == pytest.approx(np.mean(energies))
    assert agg["torque_nm"]["mean"] == pytest.approx(1.0)
    assert "energy_j" not in agg and "tracking_error_p95_cm" not in agg
    json.dumps(agg)  # plain Python numbers throughout


def test_aggregate_empty_cell_has_every_key() -> None:
    agg = aggregate([])
    assert agg["episodes"] == 0 and REQUIRED_CELL_KEYS <= agg.keys()
    assert math.isnan(agg["success_rate"]["mean"]) and math.isnan(agg["tracking_error_cm"]["p95"])


def test_paired_difference() -> None:
    a = [1.0, 2.0, 3.0, 4.0, 7.0]
    b = [0.0, 1.0, 1.0, 3.0, float("nan")]  # last seed failed to produce a value: dropped
    d = paired_difference(a, b)  # differences 1, 1, 2, 1
    half = 3.182446305 * 0.5 / 2.0  # t(0.975, 3) · s / √n
    assert d["n"] == 4 and d["mean"] == pytest.approx(1.25)
    assert d["ci95"] == pytest.approx([1.25 - half, 1.25 + half], abs=1e-8)
    with pytest.raises(ValueError, match="equal lengths"):
        paired_difference([1.0, 2.0], [1.0])
