"""The sim-only topics: the twin mirrors the sim robot's scene (sim/scene) and commands its
grippers (sim/grippers); a loop that never hears sim/scene sends nothing there. Also the
state's tick read in place (the drop count) and the sim-only codecs."""

from __future__ import annotations

import time

import numpy as np
import pytest

from teleop_data.robot_dds.backend import DdsRobot
from teleop_data.robot_dds.codec import StateTemplate, decode_state, state_tick
from teleop_data.robot_dds.guard import LinkSafetyConfig
from teleop_data.robot_dds.joints import ARM_SLOTS
from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig
from teleop_data.robot_dds.sim_topics import (
    decode_grippers,
    decode_scene,
    encode_grippers,
    encode_scene,
)

TASK = "pick_place"
LINK = LinkSafetyConfig(startup_timeout_s=3.0, state_timeout_s=0.5)  # no trips from scheduling


def test_the_sim_only_codecs_round_trip_and_clip() -> None:
    rng = np.random.default_rng(3)
    qpos, qvel = rng.normal(size=37), rng.normal(size=33)
    tick, q, v = decode_scene(encode_scene(2**32 + 12, qpos, qvel))
    assert tick == 12 and np.array_equal(q, qpos) and np.array_equal(v, qvel)  # float64: exact
    np.testing.assert_array_equal(decode_grippers(encode_grippers([0.25, 1.0])), [0.25, 1.0])
    np.testing.assert_array_equal(decode_grippers(encode_grippers([np.nan, 7.0])), [0.0, 1.0])


def test_the_state_tick_is_read_in_place() -> None:
    raw = StateTemplate.new().encode(4_000_000_123, ARM_SLOTS, *np.zeros((3, 14)))
    assert state_tick(raw) == decode_state(raw)[0] == 4_000_000_123


@pytest.fixture
def robot(dds):
    r = SimRobot(SimRobotConfig(task=TASK, seed=0, dds=dds))
    r.start_thread()
    yield r
    r.close()


def _hold(sim: DdsRobot, grippers, ticks: int) -> None:
    q = sim.joint_state()[0]
    for _ in range(ticks):
        sim.step(q, np.zeros(14), np.asarray(grippers, dtype=float))


def test_the_twin_mirrors_the_scene_and_commands_the_grippers(robot, dds) -> None:
    sim = DdsRobot(TASK, dds=dds, link=LINK)
    try:
        sim.reset(0)
        _hold(sim, [1.0, 0.5], 25)  # 0.5 s
        assert sim.stats.scenes >= 5  # 100 Hz scenes, one taken per tick at most
        np.testing.assert_array_equal(robot.grippers, [1.0, 0.5])
        # the twin's world (objects, fingers) is the sim robot's: same layout (seed 0), and the
        # fingers closed by the command (a scene is ≤ 10 ms + one tick old: 2 mm slack)
        world = sim._world_qpos
        twin, real = sim.data.qpos[world], robot.sim.data.qpos[world]
        np.testing.assert_allclose(twin, real, atol=2e-3)
        fingers = sim.index.finger_qpos.ravel()
        assert np.abs(sim.data.qpos[fingers] - robot.sim.data.qpos[fingers]).max() < 2e-3
    finally:
        sim.close()


def test_without_the_mirror_nothing_goes_to_the_sim_only_topics(robot, dds) -> None:
    sim = DdsRobot(TASK, dds=dds, link=LINK, mirror_sim_scene=False)
    try:
        sim.reset(0)
        _hold(sim, [1.0, 1.0], 15)
        time.sleep(0.05)
        assert sim.stats.scenes == 0 and np.array_equal(robot.grippers, [0.0, 0.0])
    finally:
        sim.close()
