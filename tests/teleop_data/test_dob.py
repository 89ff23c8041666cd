"""Tests for the disturbance observer (teleop_data.dob) and the ``ik_dob`` controller."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.controllers import DOBController, make_controller
from teleop_data.dob import ArmDynamics, DOBConfig, MomentumObserver, compensation
from teleop_data.forces import ForceConfig
from teleop_data.loop import TeleopLoop
from teleop_data.robot import HOME_Q, TORQUE_LIMITS
from teleop_data.sim import TeleopSim
from teleop_data.vr_input import ControllerFrame, HandInput

# A constant external joint torque (N·m) well inside every joint's limit (wrists: 5 N·m).
TAU_EXT = np.array(
    [2.0, -1.5, 1.0, 2.5, 0.8, 0.6, -0.5, -1.4, 1.05, -0.7, -1.75, -0.56, -0.42, 0.35]
)


class HoldSource:
    """Both clutches engaged from the first tick, controllers held still: the targets stay at
    the palms' home poses."""

    def reset(self, scene, rng) -> None:
        self.seq = 0

    def poll(self, t: float, scene) -> list[ControllerFrame]:
        self.seq += 1
        hands = [
            HandInput(
                position=np.array([x, 1.2, -0.35]), orientation=np.array([1.0, 0, 0, 0]), grip=1.0
            )
            for x in (-0.2, 0.2)
        ]
        return [ControllerFrame(left=hands[0], right=hands[1], device_time=t, seq=self.seq)]


@pytest.fixture(scope="module")
def dynamics() -> ArmDynamics:
    return ArmDynamics()


def _static_run(dynamics: ArmDynamics, tau_ext: np.ndarray, ticks: int) -> np.ndarray:
    """Hold the arm at home (PD + gravity compensation) under ``tau_ext`` applied at the joints;
    the observer runs beside it (nothing fed back). Returns the estimate after ``ticks``."""
    sim = TeleopSim("door")
    sim.reset(0)
    sim.data.qfrc_applied[sim.index.dof] = tau_ext  # no palm forces: the sim leaves it alone
    obs = MomentumObserver(DOBConfig(), dynamics)
    tau = None
    for _ in range(ticks):
        q, qd = sim.joint_state()
        est = obs.update(q, qd, tau)
        tau = sim.step(HOME_Q, dynamics.gravity(q), np.zeros(2)).tau
    return est


def test_observer_estimates_constant_external_torque_on_static_arm(dynamics) -> None:
    # 3 s: the observer (K_O = 40/s) and its 10 Hz filter settle within ~0.3 s; the rest is the
    # joints' dry friction (0.3 N·m) creeping off as the arm comes to rest.
    est = _static_run(dynamics, TAU_EXT, 150)
    np.testing.assert_array_less(np.abs(est - TAU_EXT), 0.05 * np.abs(TAU_EXT))


def test_observer_reads_zero_without_disturbance(dynamics) -> None:
    # The nominal model is the simulated arm: gravity alone is no external torque.
    est = _static_run(dynamics, np.zeros(14), 50)
    assert np.abs(est).max() < 0.02  # N·m


def test_arm_dynamics_match_the_simulator(dynamics) -> None:
    import mujoco

    sim = TeleopSim("door")
    sim.reset(0)
    qd = np.linspace(-1.0, 1.0, 14)
    sim.data.qvel[sim.index.dof] = qd
    mujoco.mj_forward(sim.model, sim.data)
    full = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, full)
    mass, bias = dynamics.mass_and_bias(HOME_Q, qd)
    np.testing.assert_allclose(mass, full[np.ix_(sim.index.dof, sim.index.dof)], atol=1e-12)
    np.testing.assert_allclose(bias, sim.data.qfrc_bias[sim.index.dof], atol=1e-12)
    mujoco.mj_forward(sim.model, sim.data)
    sim.data.qvel[:] = 0.0
    mujoco.mj_forward(sim.model, sim.data)
    np.testing.assert_allclose(
        dynamics.gravity(HOME_Q), sim.data.qfrc_bias[sim.index.dof], atol=1e-12
    )


def _steady_tracking_cm(controller, force_n: float = 20.0, seconds: float = 4.0) -> np.ndarray:
    """Mean |target − palm| (cm) per hand over the last second, both arms engaged and held still
    under a constant palm force (random direction from the seed, no ramp, from t = 0)."""
    force = ForceConfig(magnitude_n=force_n, hold_s=(100.0, 100.0), ramp_s=0.0, start_delay_s=0.0)
    loop = TeleopLoop(TeleopSim("door", force=force), controller, HoldSource())
    loop.reset(3)
    errors = []
    for _ in range(int(round(seconds / 0.02))):
        r = loop.tick()
        assert r.engaged.all()
        errors.append(100.0 * np.linalg.norm(r.target_pos - r.hand_pos, axis=1))
    return np.mean(errors[-50:], axis=0)


def test_ik_dob_reduces_steady_tracking_error_under_constant_palm_force() -> None:
    gravity = _steady_tracking_cm(make_controller("ik_gravity"))
    dob = _steady_tracking_cm(make_controller("ik_dob"))
    assert (gravity > 1.0).all(), gravity  # the force matters: ~2 and ~4 cm of sag
    # The fed-forward fraction (gain 0.8) of a well-estimated constant disturbance is cancelled:
    # the PD is left with 1 − gain = 20 % of its deflection; allow 10-35 %.
    ratio = dob / gravity
    assert ((ratio > 0.10) & (ratio < 0.35)).all(), (dob, gravity)
    full = _steady_tracking_cm(DOBController(DOBConfig(gain=1.0)))
    assert (full < 0.05 * gravity).all(), (full, gravity)


def test_loop_tells_ik_dob_the_applied_torque() -> None:
    ctrl = make_controller("ik_dob")
    loop = TeleopLoop(TeleopSim("door"), ctrl, HoldSource())
    loop.reset(0)
    for _ in range(3):
        r = loop.tick()
        np.testing.assert_array_equal(ctrl._tau_applied, r.tau)
        np.testing.assert_array_less(np.abs(r.tau_ff), TORQUE_LIMITS + 1e-12)
    ctrl.reset(HOME_Q)
    assert ctrl._tau_applied is None and not ctrl.observer.estimate.any()


def test_compensation_is_bounded_by_the_torque_limits() -> None:
    g = np.full(14, 3.0)
    est = np.full(14, -100.0)
    np.testing.assert_array_equal(compensation(g, est, 0.8), TORQUE_LIMITS)
    np.testing.assert_allclose(compensation(g, np.ones(14), 0.5), np.full(14, 2.5))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"observer_bandwidth": 0.0}, "observer_bandwidth"),
        ({"filter_hz": float("nan")}, "filter_hz"),
        ({"gain": 1.5}, "gain"),
        ({"gain": True}, "gain"),
    ],
)
def test_dob_config_refuses_bad_values(kwargs, field) -> None:
    with pytest.raises(ValueError, match=f"DOBConfig.{field}"):
        DOBConfig(**kwargs)


def test_a_recording_wrapper_passes_the_applied_torque_on(caplog) -> None:
    from recorders.session import RecordingController

    inner = make_controller("ik_dob")
    loop = TeleopLoop(TeleopSim("door"), RecordingController(inner), HoldSource())
    loop.reset(0)
    for _ in range(3):
        r = loop.tick()
        np.testing.assert_array_equal(inner._tau_applied, r.tau)
    assert "was not told the applied torque" not in caplog.text


def test_ik_dob_warns_when_nobody_tells_it_the_torque(caplog) -> None:
    from teleop_data.contract import Observation, pack_hand, pack_state, pack_task, pack_vr

    ctrl = make_controller("ik_dob")
    sim = TeleopSim("door")
    sim.reset(0)
    ctrl.reset(sim.joint_state()[0])
    for _ in range(3):  # driven by hand, not by a TeleopLoop: nobody calls observe_torque
        q, qd = sim.joint_state()
        obs = Observation(
            vr=pack_vr(*sim.hand_poses()),
            state=pack_state(q, qd),
            task=pack_task("door", np.zeros(2), np.ones(2, dtype=bool)),
            hand=pack_hand(*sim.hand_poses()),
            environment_state=sim.environment_state(),
            effort=np.zeros(14),
        )
        q_target, tau = ctrl.act(obs, np.ones(2, dtype=bool))
        sim.step(q_target, tau, np.zeros(2))
    assert caplog.text.count("was not told the applied torque") == 1
