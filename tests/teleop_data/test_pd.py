"""Tests for the motor-level PD law of TeleopSim (integrator PD actuator + feed-forward motor).

The law at every physics substep k of a control tick (docs/design.md § Control, teleop_data.sim):

    τ_k = clip(Kp (q*(t_k) − q) + Kd (q̇* − q̇) + b(τ_ff, q̇), ±τ_lim),
    q*(t_k) = prev + k·h·q̇*,   q̇* = (new − prev) / CONTROL_DT.

With MuJoCo's default ``actearly=false`` the force at a step uses ``data.act`` before that step
integrates it, hence ``k·h`` (not ``(k+1)·h``). ``b`` is the safety layer's τ_ff speed bound
(:func:`teleop_data.safety.bound_feedforward`) from the velocities at the substep and the inertia
of the pose at the tick's start.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from teleop_data.controllers import GravityModel
from teleop_data.robot import CONTROL_DT, GRIPPER_OPEN_M, HOME_Q, TORQUE_LIMITS
from teleop_data.safety import ArmInertia, bound_feedforward
from teleop_data.sim import TeleopSim

TOL_NM = 1e-9


@pytest.fixture(scope="module")
def sim() -> TeleopSim:
    return TeleopSim("pick_place")


@pytest.fixture(scope="module")
def gravity() -> GravityModel:
    return GravityModel()


def replicate_tick(
    sim: TeleopSim,
    data: mujoco.MjData,
    prev: np.ndarray,
    new: np.ndarray,
    tau_ff: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One control tick done by hand on ``data``: the set-up of TeleopSim.step, then per substep
    mj_forward (to read the actuator forces about to be applied) and mj_step.

    Returns (applied torques (substeps, 14), the law's torques (substeps, 14)).
    """
    m, ix = sim.model, sim.index
    h = m.opt.timestep
    rate = (new - prev) / CONTROL_DT
    data.act[ix.act_state] = prev
    data.ctrl[ix.act_pd] = rate
    data.ctrl[ix.act_ff] = tau_ff + sim.kd * rate
    data.ctrl[ix.fingers.ravel()] = GRIPPER_OPEN_M
    applied, law = [], []
    inertia = ArmInertia(m, ix.dof)
    for k in range(sim.substeps):
        ff = tau_ff
        if tau_ff.any():
            if k == 0:
                mujoco.mj_crb(m, data)
                inv = inertia.inverse(data.M)
            ff = bound_feedforward(
                tau_ff, data.qvel[ix.dof], inv, TORQUE_LIMITS, sim.max_joint_speed, h
            )
            data.ctrl[ix.act_ff] = ff + sim.kd * rate
        mujoco.mj_forward(m, data)
        q, qd = data.qpos[ix.qpos], data.qvel[ix.dof]
        q_star = prev + k * h * rate
        # The integrator state carries the interpolated target.
        np.testing.assert_allclose(data.act[ix.act_state], q_star, rtol=0, atol=1e-12)
        raw = sim.kp * (q_star - q) + sim.kd * (rate - qd) + ff
        law.append(np.clip(raw, -TORQUE_LIMITS, TORQUE_LIMITS))
        applied.append(data.qfrc_actuator[ix.dof].copy())
        mujoco.mj_step(m, data)
    return np.array(applied), np.array(law)


def test_tick_timing_constants(sim):
    assert sim.substeps == 5
    assert sim.model.opt.timestep == pytest.approx(0.004, abs=0)
    assert not np.any(sim.model.actuator_actearly)


def test_motor_law_at_every_substep_over_several_ticks(sim):
    sim.reset(0)
    rng = np.random.default_rng(11)
    prev = HOME_Q.copy()
    for tick in range(4):
        new = prev + rng.uniform(-0.03, 0.03, 14)
        tau_ff = rng.uniform(-2.0, 2.0, 14)
        reference = copy.copy(sim.data)
        applied, law = replicate_tick(sim, reference, prev, new, tau_ff)
        np.testing.assert_allclose(applied, law, rtol=0, atol=TOL_NM, err_msg=f"tick {tick}")
        # Small commands stay inside the limits: the test exercises the unclipped law.
        assert np.all(np.abs(law) < TORQUE_LIMITS)
        # TeleopSim.step does exactly what the replica did: same state, mean of the torques.
        result = sim.step(new, tau_ff, np.zeros(2))
        np.testing.assert_array_equal(sim.data.qpos, reference.qpos)
        np.testing.assert_array_equal(sim.data.qvel, reference.qvel)
        np.testing.assert_allclose(result.tau, applied.mean(axis=0), rtol=0, atol=TOL_NM)
        prev = new


def test_motor_law_saturates_at_the_torque_limits(sim):
    sim.reset(1)
    prev = HOME_Q.copy()
    # 0.6 rad in one tick: q̇* = 30 rad/s, so Kd·q̇* alone is 180 N·m at the shoulder pitch,
    # 30 N·m at the wrist roll and 24 N·m at the wrist pitch/yaw.
    new = prev + 0.6 * np.tile([1, -1, 1, -1, 1, -1, 1], 2)
    tau_ff = np.zeros(14)
    tau_ff[[0, 7]] = 40.0  # beyond the limit on its own
    reference = copy.copy(sim.data)
    applied, law = replicate_tick(sim, reference, prev, new, tau_ff)
    np.testing.assert_allclose(applied, law, rtol=0, atol=TOL_NM)
    saturated = np.isclose(np.abs(applied), TORQUE_LIMITS, rtol=0, atol=TOL_NM)
    assert saturated[0].all(), applied[0]  # first substep: every joint at its limit
    assert np.all(np.abs(applied) <= TORQUE_LIMITS + TOL_NM)
    np.testing.assert_allclose(np.abs(applied[0]), [25.0] * 5 + [5.0] * 2 + [25.0] * 5 + [5.0] * 2)
    np.testing.assert_allclose(np.sign(applied[0]), np.sign(new - prev))
    result = sim.step(new, tau_ff, np.zeros(2))
    np.testing.assert_array_equal(sim.data.qpos, reference.qpos)
    np.testing.assert_allclose(result.tau, applied.mean(axis=0), rtol=0, atol=TOL_NM)


def hold_home(sim: TeleopSim, gravity: GravityModel | None, seconds: float = 2.0) -> np.ndarray:
    """Command HOME_Q for ``seconds``; returns the max |q − HOME_Q| per tick."""
    sim.reset(0)
    errors = []
    for _ in range(int(round(seconds / CONTROL_DT))):
        q, _ = sim.joint_state()
        tau = gravity.torques(q) if gravity is not None else np.zeros(14)
        sim.step(HOME_Q, tau, np.zeros(2))
        errors.append(np.abs(sim.joint_state()[0] - HOME_Q).max())
    return np.array(errors)


def test_pd_holds_home_with_gravity_compensation(sim, gravity):
    errors = hold_home(sim, gravity)
    # Measured: ~3e-6 rad worst over the 2 s, ~1e-6 rad at the end.
    assert errors.max() < 0.005
    _, qd = sim.joint_state()
    assert np.abs(qd).max() < 1e-3


def test_pd_without_gravity_compensation_sags_a_little(sim):
    errors = hold_home(sim, None)
    # Measured: ~0.026 rad steady state (wrist pitch), settled by the end of the 2 s.
    assert 0.01 < errors[-1] < 0.1
    assert abs(errors[-1] - errors[-10]) < 1e-3
    q, _ = sim.joint_state()
    # Gravity pulls the arms down: the mirrored arms sag symmetrically.
    sag = q - HOME_Q
    mirror = np.array([1, -1, -1, 1, -1, 1, -1])
    np.testing.assert_allclose(sag[7:], sag[:7] * mirror, atol=1e-6)
