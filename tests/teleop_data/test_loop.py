"""The teleop loop end to end: clutch semantics through IK+PD, safety holds, operator input."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from teleop_data.controllers import make_controller
from teleop_data.loop import TeleopLoop
from teleop_data.operators import make_operator
from teleop_data.sim import SceneState, TeleopSim
from teleop_data.transforms import quat_angle
from teleop_data.vr_input import ControllerFrame, HandInput

logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)


class ScriptedFrames:
    """A test input: grips and controller offsets (WebXR frame) as functions of time."""

    def __init__(self, grip, offset, bad=None, rate_hz: float = 90.0, stop_at: float = 1e9):
        self.grip, self.offset, self.bad = grip, offset, bad
        self.dt = 1.0 / rate_hz
        self.stop_at = stop_at

    def reset(self, scene: SceneState, rng: np.random.Generator) -> None:
        self.next_t = scene.t
        self.seq = 0

    def poll(self, t: float, scene: SceneState) -> list[ControllerFrame]:
        out = []
        while self.next_t <= t and self.next_t < self.stop_at:
            tt = self.next_t
            hands = []
            for k in range(2):
                p = np.array([0.2 * (2 * k - 1), 1.2, -0.3]) + self.offset(tt, k)
                q = np.array([1.0, 0.0, 0.0, 0.0])
                if self.bad is not None and self.bad(tt, k):
                    p = np.array([np.nan, 0.0, np.inf])
                hands.append(HandInput(position=p, orientation=q, grip=self.grip(tt, k)))
            self.seq += 1
            out.append(ControllerFrame(hands[0], hands[1], device_time=tt, seq=self.seq))
            self.next_t += self.dt
        return out


@pytest.fixture(scope="module")
def sim() -> TeleopSim:
    return TeleopSim("pick_place")


@pytest.fixture(scope="module")
def ik():
    return make_controller("ik")


def test_first_engaged_tick_equals_current_hand_pose(sim, ik):
    """The clutch latches the measured pose: the engaging tick's target is where the hand is."""
    src = ScriptedFrames(grip=lambda t, k: 1.0 if t >= 0.3 else 0.0, offset=lambda t, k: 0.0)
    loop = TeleopLoop(sim, ik, src)
    loop.reset(seed=3)
    engaged_at = None
    for _ in range(40):
        hand_pos, hand_quat = sim.hand_poses()
        rec = loop.tick()
        if rec.engaged.all() and engaged_at is None:
            engaged_at = rec.t
            np.testing.assert_allclose(rec.target_pos, hand_pos, atol=1e-12)
            for k in range(2):
                assert quat_angle(rec.target_quat[k], hand_quat[k]) < 1e-9
    assert engaged_at is not None and 0.3 <= engaged_at <= 0.36


def test_controller_motion_moves_the_hand_and_release_holds_the_joints(sim, ik):
    """10 cm of controller motion along WebXR -z moves the hand 10 cm forward; after the grip is
    released the commanded joints stay exactly where they were while the controller goes on."""

    def offset(t, k):
        s = np.clip((t - 0.4) / 1.0, 0.0, 1.0)  # 10 cm forward over 1 s, then keep moving later
        extra = 0.1 * max(0.0, t - 3.0)
        return np.array([0.0, 0.0, -0.10 * s - extra])

    src = ScriptedFrames(grip=lambda t, k: 1.0 if 0.2 <= t < 3.0 else 0.0, offset=offset)
    loop = TeleopLoop(sim, make_controller("ik_gravity"), src)
    loop.reset(seed=4)
    p0 = None
    recs = []
    while sim.t < 4.5:
        rec = loop.tick()
        if p0 is None and rec.engaged.all():
            p0 = rec.target_pos.copy()
        recs.append(rec)
    at_release = next(r for r in recs if r.t >= 2.9)
    moved = at_release.hand_pos - p0
    np.testing.assert_allclose(moved[:, 0], 0.10, atol=0.005)  # within 5 mm of 10 cm forward
    np.testing.assert_allclose(moved[:, 1:], 0.0, atol=0.005)
    held = [r.q_command for r in recs if r.t >= 3.1]
    assert len(held) > 50
    for q in held:
        np.testing.assert_array_equal(q, held[0])


def test_bad_input_holds_and_motors_never_see_non_finite(sim, ik):
    """NaN/inf controller poses and a stalled stream hold the arms; torques stay finite."""
    src = ScriptedFrames(
        grip=lambda t, k: 1.0 if t >= 0.2 else 0.0,
        offset=lambda t, k: np.array([0.0, 0.02 * np.sin(3 * t), -0.05 * min(t, 1.0)]),
        bad=lambda t, k: 0.8 <= t < 1.2 and k == 1,
        stop_at=2.0,
    )
    loop = TeleopLoop(sim, ik, src)
    loop.reset(seed=5)
    held_right = held_both_stale = 0
    while sim.t < 2.6:
        rec = loop.tick()
        assert np.isfinite(rec.tau).all() and np.isfinite(rec.q_command).all()
        assert np.isfinite(sim.data.ctrl).all() and np.isfinite(sim.data.qfrc_actuator).all()
        if 0.85 <= rec.t < 1.15:
            assert rec.held[1] and not rec.held[0], rec.reasons
            held_right += 1
        if rec.t >= 2.15:
            assert rec.held.all()
            assert any("stale input" in r for r in rec.reasons), rec.reasons
            held_both_stale += 1
    assert held_right > 10 and held_both_stale > 10
    assert loop.safety.counts["nonfinite"] > 0 and loop.safety.counts["stale"] > 0


@pytest.mark.parametrize("task", ["pick_place", "door", "bimanual_insert"])
def test_scripted_operator_completes_a_seeded_episode(task):
    """One seeded IK+PD episode per task succeeds and is reproducible to the bit."""
    results = []
    for _ in range(2):
        sim = TeleopSim(task)
        loop = TeleopLoop(sim, make_controller("ik"), make_operator(task))
        qs = []
        status = loop.run_episode(seed=11, on_tick=lambda r, qs=qs: qs.append(r.q))
        results.append((status, np.array(qs)))
    (s1, q1), (s2, q2) = results
    assert s1.success and s1.outcome == "save"
    np.testing.assert_array_equal(q1, q2)


def test_operator_frames_come_at_headset_rates():
    sim = TeleopSim("door")
    op = make_operator("door")
    loop = TeleopLoop(sim, make_controller("ik"), op)
    loop.reset(seed=2)
    frames = []
    for _ in range(150):
        frames += loop.tick().frames
    dt = np.diff([f.device_time for f in frames])
    rate = len(dt) / (frames[-1].device_time - frames[0].device_time)
    assert min(abs(rate - r) for r in (72.0, 80.0, 90.0)) < 1.0
    assert dt.min() > 0 and dt.std() > 1e-4  # monotonic, with jitter
    assert [f.seq for f in frames] == list(range(1, len(frames) + 1))
