"""The loop driving the DDS sim robot over loopback, in one process (the sim robot on a
thread): start, tracking, watchdog (silence, bad CRC, delay), stop, dry run.

Wall-clock bounds here are generous on purpose (this machine is shared); each says what it
bounds. Tick counts carry the tight claims."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest

from teleop_data.controllers import make_controller
from teleop_data.loop import TeleopLoop
from teleop_data.operators import make_operator
from teleop_data.robot import CONTROL_DT, TORQUE_LIMITS
from teleop_data.robot_dds.backend import DdsRobot
from teleop_data.robot_dds.errors import RobotLinkError
from teleop_data.robot_dds.guard import LinkSafetyConfig
from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig

TASK = "pick_place"
LINK = LinkSafetyConfig(ramp_in_s=0.2, ramp_out_s=0.4, startup_timeout_s=3.0)
RAMP_OUT_TICKS = math.ceil(LINK.ramp_out_s / CONTROL_DT - 1e-9)


@pytest.fixture
def robot(dds):
    r = SimRobot(SimRobotConfig(task=TASK, dds=dds))
    r.start_thread()
    yield r
    r.close()


def _loop(dds, **kw) -> tuple[TeleopLoop, DdsRobot]:
    sim = DdsRobot(TASK, dds=dds, link=kw.pop("link", LINK), **kw)
    loop = TeleopLoop(sim, make_controller("ik"), make_operator(TASK))
    loop.reset(0)
    return loop, sim


def _active(loop: TeleopLoop, sim: DdsRobot, ticks: int = 30) -> list:
    recs = [loop.tick() for _ in range(ticks)]
    assert sim.guard.phase == "active", sim.guard.trip_reason
    return recs


def _assert_all_applied_within_limits(robot: SimRobot, sim: DdsRobot) -> None:
    ix, m = sim.index, LINK.joint_margin
    assert robot.applied, "the sim robot applied no command"
    for c in robot.applied:
        assert all(np.isfinite(f).all() for f in (c.q, c.dq, c.tau, c.kp, c.kd))
        assert (c.q >= ix.q_lower + m - 1e-6).all() and (c.q <= ix.q_upper - m + 1e-6).all()
        assert (np.abs(c.tau) <= TORQUE_LIMITS + 1e-6).all() and 0.0 <= c.weight <= 1.0


def test_start_ramps_in_and_the_twin_follows_the_measured_robot(robot, dds) -> None:
    loop, sim = _loop(dds)
    try:
        recs = _active(loop, sim, 40)
        assert robot.command is not None and robot.command.weight == 1.0
        # ramp in: 0.2 s = 10 ticks from the first command
        weights = [c.weight for c in list(robot.applied)[:12]]
        assert weights[0] == pytest.approx(CONTROL_DT / 0.2, abs=1e-6)
        # the loop sees the measured joints: within 0.02 rad of the sim robot's (a state
        # period and float32 apart)
        q_robot = robot.sim.data.qpos[robot.sim.index.qpos]
        np.testing.assert_allclose(sim.joint_state()[0], q_robot, atol=0.02)
        # the arms follow the command: PD tracking error under 0.1 rad once active
        err = max(np.abs(r.q - r.q_command).max() for r in recs[-10:])
        assert err < 0.1, err
        _assert_all_applied_within_limits(robot, sim)
    finally:
        sim.close()


def test_no_state_refuses_to_start(dds) -> None:
    sim = DdsRobot(TASK, dds=dds, link=LinkSafetyConfig(startup_timeout_s=0.3))
    try:
        with pytest.raises(RobotLinkError, match="no valid rt/lowstate within 0.3 s"):
            sim.reset(0)
        assert sim.stats.published == 0
    finally:
        sim.close()


def _until_tripped(loop: TeleopLoop, sim: DdsRobot, max_ticks: int = 50) -> int:
    for k in range(max_ticks):
        loop.tick()
        if sim.guard.phase not in ("ramp_in", "active"):
            return k + 1
    raise AssertionError(f"the watchdog did not trip in {max_ticks} ticks")


def _assert_ramped_out(loop: TeleopLoop, sim: DdsRobot, robot: SimRobot) -> None:
    held = sim.stats.last.q.copy()
    for _ in range(RAMP_OUT_TICKS + 2):
        loop.tick()
    assert sim.guard.phase == "off" and sim.stats.last.weight == 0.0
    np.testing.assert_array_equal(sim.stats.last.q, held)  # held the last safe command
    time.sleep(0.05)  # the last command reaches the sim robot (loopback: ~1 ms)
    assert robot.command.weight == 0.0
    _assert_all_applied_within_limits(robot, sim)


def test_silence_trips_the_watchdog_within_a_tick_of_the_bound(robot, dds) -> None:
    loop, sim = _loop(dds)
    try:
        _active(loop, sim)
        robot.publishing.clear()  # the robot goes quiet (killed, cable out)
        ticks = _until_tripped(loop, sim)
        # bound 50 ms = 2.5 ticks: trips at the 3rd or 4th tick (one tick of detection)
        assert ticks <= math.ceil(LINK.state_timeout_s / CONTROL_DT) + 1, ticks
        assert "watchdog: state" in sim.guard.trip_reason
        _assert_ramped_out(loop, sim, robot)
    finally:
        sim.close()


REARM = LinkSafetyConfig(
    ramp_in_s=0.2, ramp_out_s=0.4, startup_timeout_s=3.0, rearm_after_s=0.3, state_timeout_s=0.2
)  # a 0.2 s bound: a scheduling hiccup of this busy machine is no trip here


def test_a_fresh_stream_after_a_trip_rearms_and_ramps_in_from_the_measured_pose(robot, dds):
    loop, sim = _loop(dds, link=REARM)
    try:
        _active(loop, sim)
        robot.publishing.clear()
        _until_tripped(loop, sim)
        _assert_ramped_out(loop, sim, robot)
        robot.publishing.set()  # the stream comes back
        t0 = time.monotonic()
        ticks = 0
        while sim.stats.rearms == 0 and ticks < 50:
            loop.tick()
            ticks += 1
        # It re-arms (within 50 ticks = 1 s at 50 Hz) and never before rearm_after_s of fresh
        # state: a lower bound on the wall clock, which a slow machine can only make later (the
        # tick count itself depends on how long the ticks took, so it is not asserted).
        assert sim.stats.rearms == 1, ticks
        assert time.monotonic() - t0 >= REARM.rearm_after_s
        assert sim.stats.trips == 1 and sim.guard.phase in ("armed", "ramp_in")
        q = sim.joint_state()[0]  # a command at the measured pose ramps in from weight 0
        weights = [sim.step(q, np.zeros(14), np.zeros(2)) and sim.stats.last.weight]
        weights += [sim.step(q, np.zeros(14), np.zeros(2)) and sim.stats.last.weight]
        assert sim.guard.phase == "ramp_in"
        assert weights == pytest.approx([CONTROL_DT / 0.2, 2 * CONTROL_DT / 0.2], abs=0.11), weights
        _assert_all_applied_within_limits(robot, sim)
    finally:
        sim.close()


def test_a_stop_never_rearms(robot, dds) -> None:
    loop, sim = _loop(dds, link=REARM)
    try:
        _active(loop, sim)
        sim.release()  # the episode's end or an e-stop: latched until the next reset
        for _ in range(30):  # 0.6 s of fresh state, twice rearm_after_s
            loop.tick()
        assert sim.guard.phase == "off" and sim.stats.rearms == 0
        assert robot.command.weight == 0.0
    finally:
        sim.close()


def test_a_bad_crc_trips_the_watchdog(robot, dds) -> None:
    loop, sim = _loop(dds)
    try:
        _active(loop, sim)
        robot.corrupt_next = 1000  # every state for 2 s
        assert _until_tripped(loop, sim) <= 2
        assert "bad CRC" in sim.guard.trip_reason
        _assert_ramped_out(loop, sim, robot)
    finally:
        sim.close()


def test_delayed_states_trip_the_watchdog(robot, dds) -> None:
    loop, sim = _loop(dds)
    try:
        _active(loop, sim)
        robot.delay_s = 0.08  # each state held 80 ms: the newest is up to 80 ms old
        _until_tripped(loop, sim)
        assert "watchdog: state" in sim.guard.trip_reason
        robot.delay_s = 0.0
        _assert_ramped_out(loop, sim, robot)
    finally:
        sim.close()


def test_release_ramps_the_weight_to_zero_within_ramp_out(robot, dds) -> None:
    loop, sim = _loop(dds)
    try:
        _active(loop, sim)
        t0 = time.monotonic()
        sim.release()
        took = time.monotonic() - t0
        assert sim.guard.phase == "off" and sim.stats.last.weight == 0.0
        assert took < LINK.ramp_out_s + 0.25, took  # generous: 0.4 s ramp + scheduling
        time.sleep(0.05)
        assert robot.command.weight == 0.0
    finally:
        sim.close()


def test_dry_run_publishes_nothing_and_logs_each_command(robot, dds, caplog) -> None:
    caplog.set_level(logging.INFO, logger="teleop_data.robot_dds")
    loop, sim = _loop(dds, dry_run=True)
    try:
        _active(loop, sim, 20)
        time.sleep(0.05)
        assert len(robot.applied) == 0 and sim.stats.published == 0
        assert sim.stats.dry_run_logged == 20
        lines = [r.message for r in caplog.records if "dry run: would publish" in r.message]
        assert len(lines) == 20 and "rt/arm_sdk: weight 1.000" in lines[-1]
    finally:
        sim.close()


class _Garbage:
    """A controller gone wrong: seeded random joint targets and torques, some non-finite."""

    name = "garbage"

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, q) -> None:
        self.q0 = np.array(q)

    def act(self, obs, active):
        if self.rng.random() < 0.1:  # now and then a plausible command
            return self.q0.copy(), np.zeros(14)
        q = self.rng.normal(0.0, 5.0, 14)
        tau = self.rng.normal(0.0, 100.0, 14)
        q[self.rng.random(14) < 0.2] = self.rng.choice([np.nan, np.inf, -np.inf, 1e30])
        tau[self.rng.random(14) < 0.2] = np.nan
        return q, tau

    def sync(self, q) -> None:
        pass


def test_a_fuzzing_controller_never_gets_a_bad_command_onto_the_wire(robot, dds) -> None:
    sim = DdsRobot(TASK, dds=dds, link=LINK)
    loop = TeleopLoop(sim, _Garbage(0), make_operator(TASK))
    try:
        loop.reset(0)
        for _ in range(60):
            loop.tick()
        time.sleep(0.05)
        assert sim.stats.published >= 59 and robot.rejected == 0
        _assert_all_applied_within_limits(robot, sim)
        # the rate bound, as applied (one process: delivery is local, nothing is dropped)
        q = np.array([c.q for c in robot.applied])
        assert np.abs(np.diff(q, axis=0)).max() <= LINK.max_step_rad + 1e-6
    finally:
        sim.close()


def test_dropping_half_the_states_does_not_trip_the_watchdog(robot, dds) -> None:
    robot.drop_fraction = 0.5  # ~250 Hz of states left: never 50 ms without one
    loop, sim = _loop(dds)
    try:
        recs = _active(loop, sim, 40)
        assert sim.guard.trip_reason is None
        # the gaps in the states' tick count the dropped ones: about one per state received
        # (p = 0.5; ±40 % covers the draw over ≥ 200 states and the counts' edges)
        states, drops = sim.stats.states, sim.stats.drops
        assert states >= 100 and 0.6 * states <= drops <= 1.4 * states, (states, drops)
        assert recs[-1].link[4] <= drops and recs[-1].link[1] <= states
    finally:
        sim.close()


def test_the_sim_robot_ignores_a_command_with_a_bad_crc(robot, dds) -> None:
    from teleop_data.robot_dds.codec import MotorArrays, encode_command
    from teleop_data.robot_dds.idl import LowCmd_
    from teleop_data.robot_dds.transport import ARM_SDK_TOPIC, RawWriter, participant

    writer = RawWriter(participant(dds), ARM_SDK_TOPIC, LowCmd_)
    m = MotorArrays.zeros()
    m.q[29] = 1.0  # full weight, zero gains: the arms would go limp
    bad = encode_command(m)[:-4] + bytes(4)
    end = time.monotonic() + 5.0
    while robot.rejected == 0 and time.monotonic() < end:
        writer.write(bad)
        time.sleep(0.02)
    assert robot.rejected >= 1 and robot.command is None and len(robot.applied) == 0
