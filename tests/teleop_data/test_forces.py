"""Tests for the external palm forces (teleop_data.forces) and their wiring into TeleopSim."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from teleop_data.forces import ForceConfig, ForceProfile, apply_palm_forces, palm_force_limits
from teleop_data.robot import CONTROL_DT, HOME_Q, TORQUE_LIMITS
from teleop_data.sim import TeleopSim

BIG_F_MAX = np.full(3, 1e6)  # never clips


@pytest.fixture(scope="module")
def sim() -> TeleopSim:
    return TeleopSim("pick_place")


@pytest.fixture(scope="module")
def forced_sim() -> TeleopSim:
    return TeleopSim("pick_place", force=ForceConfig(magnitude_n=20.0))


def arm_dofs(sim: TeleopSim, side: int) -> np.ndarray:
    return sim.index.dof[7 * side : 7 * side + 7]


# ----------------------------------------------------------------------------- Jᵀ F at the palm
def test_palm_force_gives_jacobian_transpose_torques(sim):
    sim.reset(0)
    m, d, ix = sim.model, sim.data, sim.index
    force = np.array([[0.0, 0.0, 0.0], [0.0, -12.0, 16.0]])  # 20 N on the right palm
    apply_palm_forces(m, d, force, ix.palm_sites, ix.hand_bodies)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, ix.palm_sites[1])
    expected = jacp.T @ force[1]
    np.testing.assert_allclose(d.qfrc_applied, expected, rtol=0, atol=1e-9)
    right, left = arm_dofs(sim, 1), arm_dofs(sim, 0)
    assert np.abs(d.qfrc_applied[right]).max() > 1.0
    np.testing.assert_array_equal(d.qfrc_applied[left], 0.0)
    others = np.setdiff1d(np.arange(m.nv), right)
    np.testing.assert_array_equal(d.qfrc_applied[others], 0.0)  # fingers, box, left arm

    # The same force as xfrc_applied would act at the gripper body's centre of mass: different
    # joint torques (the palm is 5.5 cm from it), which is why mj_applyFT at the palm is used.
    at_palm = d.qfrc_applied.copy()
    d.qfrc_applied[:] = 0.0
    mujoco.mj_forward(m, d)
    base = d.qfrc_smooth.copy()
    d.xfrc_applied[ix.hand_bodies[1], :3] = force[1]
    mujoco.mj_forward(m, d)
    at_com = d.qfrc_smooth - base
    d.xfrc_applied[:] = 0.0
    np.testing.assert_allclose(at_com[left], 0.0, atol=1e-12)
    # Measured: 0.81 N·m (wrist pitch) for this force.
    assert np.abs(at_com[right] - at_palm[right]).max() > 0.1


def test_apply_palm_forces_zeroes_previous_forces(sim):
    sim.reset(0)
    m, d, ix = sim.model, sim.data, sim.index
    d.qfrc_applied[:] = 7.0
    apply_palm_forces(m, d, np.zeros((2, 3)), ix.palm_sites, ix.hand_bodies)
    np.testing.assert_array_equal(d.qfrc_applied, 0.0)


def test_force_limits_bring_the_weakest_joint_to_its_limit(sim):
    sim.reset(0)
    m, d, ix = sim.model, sim.data, sim.index
    for side in range(2):
        dofs, lim = arm_dofs(sim, side), TORQUE_LIMITS[7 * side : 7 * side + 7]
        f_max = palm_force_limits(m, d, ix.palm_sites[side], dofs, lim)
        np.testing.assert_array_equal(f_max, sim.f_max[side])  # what reset computed at home
        assert np.all(np.isfinite(f_max)) and np.all(f_max > 10.0)
        for axis in range(3):
            force = np.zeros((2, 3))
            force[side, axis] = f_max[axis]
            apply_palm_forces(m, d, force, ix.palm_sites, ix.hand_bodies)
            ratio = np.abs(d.qfrc_applied[dofs]) / lim
            assert ratio.max() == pytest.approx(1.0, abs=1e-9), (side, axis)
            np.testing.assert_array_equal(d.qfrc_applied[arm_dofs(sim, 1 - side)], 0.0)
    # The arms are mirror images: the same limits on both sides (measured ≈ 93.7, 40.4, 30.8 N).
    np.testing.assert_allclose(sim.f_max[0], sim.f_max[1], rtol=1e-3)


# ----------------------------------------------------------------------------- ForceProfile
def profile_force(config: ForceConfig, f_max: np.ndarray, seed: int, t: float) -> np.ndarray:
    """F(t) of a fresh seeded profile: a pure function of t (the profile replays its holds)."""
    return ForceProfile(config, f_max, np.random.default_rng(seed)).force(t)


def sample(config: ForceConfig, f_max: np.ndarray, seed: int, ts: np.ndarray) -> np.ndarray:
    p = ForceProfile(config, f_max, np.random.default_rng(seed))
    return np.array([p.force(t) for t in ts])


def segment_starts(config, f_max, seed, ts, forces) -> list[float]:
    """Times (exact to an ulp, by bisection) where the force starts to ramp to a new hold."""
    changing = np.any(forces[1:] != forces[:-1], axis=1)
    starts = np.flatnonzero(changing[1:] & ~changing[:-1]) + 1
    if changing[0]:
        starts = np.r_[0, starts]
    out = []
    for i in starts:
        lo, hi = ts[i], ts[i + 1]
        a = profile_force(config, f_max, seed, lo)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            if np.array_equal(profile_force(config, f_max, seed, mid), a):
                lo = mid
            else:
                hi = mid
        out.append(lo)
    return out


MAG = ForceConfig(magnitude_n=20.0, start_delay_s=1.0, ramp_s=0.5, hold_s=(3.0, 5.0))
TS = np.arange(0.0, 40.0, 0.01)


@pytest.fixture(scope="module")
def magnitude_profile() -> tuple[np.ndarray, list[float]]:
    forces = sample(MAG, BIG_F_MAX, 5, TS)
    return forces, segment_starts(MAG, BIG_F_MAX, 5, TS, forces)


def test_profile_is_zero_before_the_start_delay(magnitude_profile):
    forces, starts = magnitude_profile
    np.testing.assert_array_equal(forces[TS < MAG.start_delay_s], 0.0)
    assert starts[0] == MAG.start_delay_s
    assert np.all(profile_force(MAG, BIG_F_MAX, 5, math.nextafter(1.0, 0.0)) == 0.0)


def test_profile_holds_last_three_to_five_seconds(magnitude_profile):
    forces, starts = magnitude_profile
    assert len(starts) >= 7
    periods = np.diff(starts)
    # A period runs from the start of one ramp to the next: the 0.5 s ramp, then a 3–5 s hold.
    assert np.all((periods >= 3.0 + MAG.ramp_s) & (periods <= 5.0 + MAG.ramp_s)), periods
    assert periods.max() - periods.min() > 0.3  # random, not a fixed period
    for t0, t1 in zip(starts[:-1], starts[1:], strict=True):
        hold = forces[(TS >= t0 + MAG.ramp_s + 1e-6) & (TS <= t1)]
        assert len(hold) > 200
        np.testing.assert_array_equal(hold, np.broadcast_to(hold[0], hold.shape))  # constant


def test_magnitude_mode_holds_the_magnitude(magnitude_profile):
    forces, starts = magnitude_profile
    in_hold = np.zeros(len(TS), bool)
    for t0 in starts:
        in_hold |= (TS >= t0 + MAG.ramp_s) & (TS < t0 + 3.0)
    norms = np.linalg.norm(forces[in_hold], axis=1)
    np.testing.assert_allclose(norms, 20.0, rtol=0, atol=1e-12)
    # Directions change between holds.
    holds = np.array([profile_force(MAG, BIG_F_MAX, 5, t0 + 1.0) for t0 in starts])
    assert np.all(np.linalg.norm(np.diff(holds, axis=0), axis=1) > 1.0)
    # Ramps pass inside the sphere (a chord), never outside.
    assert np.linalg.norm(forces, axis=1).max() <= 20.0 + 1e-12


def test_ramps_are_linear(magnitude_profile):
    _, starts = magnitude_profile
    r = MAG.ramp_s
    for t0 in starts:
        a = profile_force(MAG, BIG_F_MAX, 5, t0)
        b = profile_force(MAG, BIG_F_MAX, 5, t0 + r + 0.01)
        np.testing.assert_allclose(
            profile_force(MAG, BIG_F_MAX, 5, t0 + r / 2), (a + b) / 2, rtol=0, atol=1e-12
        )
        for s in (0.1, 0.2, 0.35, 0.45):
            np.testing.assert_allclose(
                profile_force(MAG, BIG_F_MAX, 5, t0 + s), a + (b - a) * (s / r), rtol=0, atol=1e-11
            )


def test_magnitude_mode_clips_per_axis_to_f_max():
    f_max = np.array([5.0, 100.0, 8.0])
    forces = sample(MAG, f_max, 2, TS)
    assert np.all(np.abs(forces) <= f_max)
    holds = forces[np.linalg.norm(forces, axis=1) > 0]
    clipped = np.isclose(np.abs(holds), f_max).any(axis=1)
    assert clipped.any()
    assert np.all(np.linalg.norm(holds, axis=1) <= 20.0 + 1e-12)


def test_alpha_mode_stays_within_alpha_f_max():
    f_max = np.array([90.0, 40.0, 30.0])
    cfg = ForceConfig(alpha=0.5, start_delay_s=0.0)
    ts = np.arange(0.0, 300.0, 0.05)
    forces = sample(cfg, f_max, 8, ts)
    bound = 0.5 * f_max
    assert np.all(np.abs(forces) <= bound + 1e-12)
    # Uniform per axis over ~75 holds: each axis comes near its own bound.
    assert np.all(np.abs(forces).max(axis=0) > 0.8 * bound)
    # Not a fixed magnitude: the norms spread.
    norms = np.linalg.norm(forces, axis=1)
    assert norms.max() - norms.min() > 0.3 * np.linalg.norm(bound)


def test_alpha_full_n_is_the_magnitude_draw_scaled_by_alpha():
    """With alpha_full_n, α = 0.5 of 40 N draws exactly what magnitude_n = 20 N draws (same
    generator), and set_alpha keeps the mode."""
    f_max = np.array([90.0, 40.0, 30.0])
    ts = np.arange(0.0, 60.0, 0.05)
    scaled = sample(ForceConfig(alpha=0.5, alpha_full_n=40.0, start_delay_s=0.0), f_max, 3, ts)
    plain = sample(ForceConfig(magnitude_n=20.0, start_delay_s=0.0), f_max, 3, ts)
    np.testing.assert_array_equal(scaled, plain)
    p = ForceProfile(ForceConfig(alpha=0.5, alpha_full_n=40.0), f_max, np.random.default_rng(1))
    p.set_alpha(0.25)
    assert p.config.alpha_full_n == 40.0
    assert np.linalg.norm(p._draw()) == pytest.approx(10.0, abs=1e-9)


def test_set_alpha_takes_effect_at_the_next_hold():
    f_max = np.array([90.0, 40.0, 30.0])
    cfg = ForceConfig(alpha=0.5, start_delay_s=0.0)
    p = ForceProfile(cfg, f_max, np.random.default_rng(4))
    first = p.force(1.0)
    assert np.linalg.norm(first) > 0
    p.set_alpha(0.0)
    np.testing.assert_array_equal(p.force(2.9), first)  # the current hold is kept
    np.testing.assert_array_equal(p.force(5.6), 0.0)  # next hold (≤ 5 s + 0.5 s ramp) is zero
    p.set_alpha(3.0)
    assert p.config.alpha == 1.0  # clipped into [0, 1]


def test_seeded_profiles_are_reproducible():
    a = sample(MAG, BIG_F_MAX, 9, TS[::10])
    b = sample(MAG, BIG_F_MAX, 9, TS[::10])
    c = sample(MAG, BIG_F_MAX, 10, TS[::10])
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"magnitude_n": -1.0}, "magnitude_n"),
        ({"magnitude_n": float("nan")}, "magnitude_n"),
        ({"alpha": 1.5}, "alpha"),
        ({"alpha": -0.1}, "alpha"),
        ({"hold_s": (0.0, 2.0)}, "hold_s"),
        ({"hold_s": (5.0, 3.0)}, "hold_s"),
        ({"ramp_s": -0.1}, "ramp_s"),
        ({"ramp_s": float("nan")}, "ramp_s"),
        ({"hold_s": (3.0, float("inf"))}, "hold_s"),
        ({"start_delay_s": -1.0}, "start_delay_s"),
        ({"alpha": 0.5, "alpha_full_n": 0.0}, "alpha_full_n"),
        ({"alpha": 0.5, "alpha_full_n": float("inf")}, "alpha_full_n"),
    ],
)
def test_force_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"ForceConfig.{field}"):
        ForceConfig(**kwargs)


def test_force_config_rejects_nan_start_delay():
    with pytest.raises(ValueError, match="ForceConfig.start_delay_s"):
        ForceConfig(magnitude_n=20.0, start_delay_s=float("nan"))


def test_force_config_active():
    assert not ForceConfig().active
    assert not ForceConfig(alpha=0.0).active
    assert ForceConfig(magnitude_n=1.0).active
    assert ForceConfig(alpha=0.1).active


# ----------------------------------------------------------------------------- end to end
def test_sim_applies_the_profile_force(forced_sim):
    sim = forced_sim
    sim.reset(3)
    h = sim.model.opt.timestep
    wrenches, t_last = [], []
    for _ in range(int(round(3.0 / CONTROL_DT))):
        t_last.append(sim.t + (sim.substeps - 1) * h)  # the force of the tick's last substep
        sim.step(HOME_Q, np.zeros(14), np.zeros(2))
        wrenches.append(sim.wrench())
    w, t_last = np.array(wrenches), np.array(t_last)
    forces = w[:, [[0, 1, 2], [6, 7, 8]]]  # (ticks, 2, 3)
    np.testing.assert_array_equal(w[:, [3, 4, 5, 9, 10, 11]], 0.0)  # pure forces
    np.testing.assert_array_equal(forces[t_last < 1.0], 0.0)
    held = forces[t_last >= 1.5]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))  # one hold
    for side in range(2):
        f, f_max = held[0, side], sim.f_max[side]
        clipped = np.abs(f) >= f_max - 1e-12
        if clipped.any():
            assert np.linalg.norm(f) < 20.0
            np.testing.assert_allclose(np.abs(f[clipped]), f_max[clipped])
        else:
            assert np.linalg.norm(f) == pytest.approx(20.0, abs=1e-9)
        # The ramp from zero: |F| grows linearly over 0.5 s.
        ramp = (t_last >= 1.0) & (t_last < 1.5)
        np.testing.assert_allclose(
            np.linalg.norm(forces[ramp, side], axis=1),
            np.linalg.norm(f) * (t_last[ramp] - 1.0) / 0.5,
            rtol=0,
            atol=1e-9,
        )
        # The force reaches the joints of that arm (and nothing else).
        assert np.abs(sim.data.qfrc_applied[arm_dofs(sim, side)]).max() > 0.5
    assert np.count_nonzero(sim.data.qfrc_applied) <= 14
    # The pushed arms leave the home pose (the gravity-free PD sags only ~0.026 rad).
    q, _ = sim.joint_state()
    assert np.abs(q - HOME_Q).max() > 0.03
    # Reproducible from the seed.
    sim.reset(3)
    for _ in range(len(wrenches)):
        sim.step(HOME_Q, np.zeros(14), np.zeros(2))
    np.testing.assert_array_equal(sim.wrench(), wrenches[-1])
