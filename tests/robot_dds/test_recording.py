"""A recorded DDS session (the sim robot on a thread, loopback): the MCAP holds the measured
joints in the tick channel and the link's timing in ControlTick.link; a stop ramps out."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from recorders.reading import iter_messages, read_metadata
from recorders.robots import RobotChoice
from recorders.session import RecordSession, SessionConfig
from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig
from teleop_data.schemas import TOPIC_TICK


def test_a_dds_session_records_measured_state_and_link_timing(tmp_path, dds) -> None:
    robot = SimRobot(SimRobotConfig(task="pick_place", dds=dds))
    robot.start_thread()
    choice = RobotChoice("dds", dds.domain, dds.interface)
    session = RecordSession(SessionConfig(out=tmp_path, robot=choice, status_interval_s=10.0))

    def stop_once_at_full_weight() -> None:  # then as the SIGINT handler does
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not (robot.command and robot.command.weight == 1.0):
            time.sleep(0.01)
        time.sleep(0.2)
        session._stop = "SIGINT"

    stopper = threading.Thread(target=stop_once_at_full_weight, daemon=True)
    stopper.start()
    try:
        result = session.run()
    finally:
        robot.close()
    assert result.stopped_by == "SIGINT" and result.episodes[0].outcome == "interrupted"
    assert robot.command.weight == 0.0  # released before the file was finished
    path = tmp_path / result.episodes[0].file
    ticks = [m.message for m in iter_messages(path, [TOPIC_TICK])]
    assert len(ticks) >= 50  # ≥ 1 s at 50 Hz (wall-clock paced)
    link = np.array([list(t.link) for t in ticks])
    assert link.shape == (len(ticks), 5)
    age, states, bad_crc, weight, drops = link.T
    assert np.median(age) < 0.01 and age.max() < 0.05  # state at 500 Hz: ~1 ms old
    # states keep coming (500 Hz nominal; ≥ 100 Hz on average here, on a loaded machine)
    assert (np.diff(states) >= 0).all() and states[-1] - states[0] >= 2 * (len(ticks) - 1)
    assert bad_crc.max() == 0
    assert (np.diff(drops) >= 0).all() and drops[-1] <= 0.2 * states[-1]  # loopback: few if any
    assert weight[0] < 0.05 and weight.max() == 1.0  # ramped in from 0
    meta = read_metadata(path)["episode"]
    assert meta["robot"] == "dds" and json.loads(meta["robot_config"])["domain"] == dds.domain


class _GoesSilent:
    """The scripted operator, until control time ``after_s``; no frame after (a dead headset)."""

    def __init__(self, inner, after_s: float) -> None:
        self.inner, self.after_s = inner, after_s

    def reset(self, scene, rng) -> None:
        self.inner.reset(scene, rng)

    def poll(self, t, scene):
        return self.inner.poll(t, scene) if t < self.after_s else []


def test_a_dead_input_ends_the_episode_and_releases_the_arms(tmp_path, dds, monkeypatch):
    import recorders.session as session_module
    from recorders.inputs import make_input

    def silent_input(spec, task, **options):
        binding = make_input(spec, task, **options)
        binding.source = _GoesSilent(binding.source, after_s=1.5)
        return binding

    monkeypatch.setattr(session_module, "make_input", silent_input)
    robot = SimRobot(SimRobotConfig(task="pick_place", dds=dds))
    robot.start_thread()
    choice = RobotChoice("dds", dds.domain, dds.interface)
    try:
        result = RecordSession(
            SessionConfig(out=tmp_path, robot=choice, status_interval_s=10.0)
        ).run()
    finally:
        robot.close()
    entry = result.episodes[0]
    assert result.stopped_by is None and entry.outcome == "interrupted"
    # frames until t = 1.5 s (75 ticks), then 1.0 s of silence (50 ticks)
    assert entry.ticks == 75 + 50, entry.ticks
    assert robot.command.weight == 0.0
