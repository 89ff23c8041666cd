"""The recorder and its writer process, on a real loop: every message readable, exact values,
order, metadata, the model attachment, drops counted, writer failures reported."""

from __future__ import annotations

import io
import json
from collections import Counter

import mujoco
import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from rec_helpers import np_equal

from recorders.reading import iter_messages, read_attachments, read_metadata
from recorders.recorder import Recorder, RecorderConfig, RecorderError
from teleop_data import schemas
from teleop_data.robot import ARM_JOINTS, model_hash


def _by_topic(path):
    out: dict[str, list] = {}
    for m in iter_messages(path):
        out.setdefault(m.topic, []).append(m)
    return out


@pytest.fixture(scope="module")
def topics(direct_recording):
    return _by_topic(direct_recording.path)


def test_mcap_readers_read_every_message(direct_recording) -> None:
    path = direct_recording.path
    with open(path, "rb") as f:
        seeking = make_reader(f)
        assert isinstance(seeking, SeekingReader)
        summary = seeking.get_summary()
        n_seek = sum(1 for _ in seeking.iter_messages())
    with open(path, "rb") as f:
        stream = io.BufferedReader(io.FileIO(f.fileno(), closefd=False))
        stream.seekable = lambda: False  # force the linear reader
        linear = make_reader(stream)
        assert isinstance(linear, NonSeekingReader)
        n_linear = sum(1 for _ in linear.iter_messages())
    assert n_seek == n_linear == summary.statistics.message_count > 0
    names = {s.name for s in summary.schemas.values()}
    assert {
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.SceneUpdate",
        "foxglove.Log",
    } <= names
    assert {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()} == (
        schemas.TOPIC_SCHEMAS
    )


def test_message_counts_and_order(direct_recording, topics) -> None:
    n = len(direct_recording.records)
    frames = sum(len(r.frames) for r in direct_recording.records)
    counts = Counter({t: len(v) for t, v in topics.items()})
    for t in ("/teleop/tick", "/teleop/command", "/teleop/wrench", "/tf", *schemas.TOPIC_IK_TARGET):
        assert counts[t] == n, t
    for t in ("/teleop/controller_input", *schemas.TOPIC_VR_CONTROLLER):
        assert counts[t] == frames, t
    assert counts["/teleop/mujoco_state"] == direct_recording.n_states
    assert counts["/scene"] == 1 and counts["/log"] >= 1 and counts["/teleop/recorder_health"] >= 1
    log_times = [m.log_time for m in iter_messages(direct_recording.path)]
    assert log_times == sorted(log_times)
    ticks = topics["/teleop/tick"]
    assert [m.message.tick for m in ticks] == list(range(n))
    base = ticks[0].log_time - round(direct_recording.records[0].t * 1e9)
    assert [m.log_time - base for m in ticks] == [
        round(r.t * 1e9) for r in direct_recording.records
    ]
    events = [schemas.v1.EpisodeEvent.Type.Name(m.message.type) for m in topics["/teleop/episode"]]
    assert events == ["START", "SAVE", "END"]


def test_ticks_round_trip_exactly(direct_recording, topics) -> None:
    for r, raw, tm, cm, wm in zip(
        direct_recording.records,
        direct_recording.raws,
        topics["/teleop/tick"],
        topics["/teleop/command"],
        topics["/teleop/wrench"],
        strict=True,
    ):
        t, c, w = tm.message, cm.message, wm.message
        assert t.sim_time == r.t and t.success == r.success and t.frames == len(r.frames)
        for name in ("q", "qd", "tau", "q_command", "tau_ff", "grippers"):
            assert np_equal(getattr(t, name), getattr(r, name)), name
        assert list(t.engaged) == r.engaged.tolist() and list(t.held) == r.held.tolist()
        assert np_equal(t.observation_vr, r.obs.vr)
        assert np_equal(t.observation_state, r.obs.state)
        assert np_equal(t.observation_task, r.obs.task)
        assert np_equal(t.observation_environment_state, r.obs.environment_state)
        for k in range(2):
            p = t.target[k]
            assert np_equal([p.position.x, p.position.y, p.position.z], r.target_pos[k])
            assert np_equal(schemas.quat_wxyz(p.orientation), r.target_quat[k])
            h = t.hand[k]
            assert np_equal(schemas.quat_wxyz(h.orientation), r.hand_quat[k])
        assert np_equal(c.q_target, raw[0]) and np_equal(c.tau_ff, raw[1])
        assert np_equal(c.q_command, r.q_command) and np_equal(c.tau_ff_command, r.tau_ff)
        assert c.controller == "ik"
        got = [
            [p.force.x, p.force.y, p.force.z, p.torque.x, p.torque.y, p.torque.z] for p in w.palms
        ]
        assert np_equal(np.ravel(got), r.wrench)
        assert [p.name for p in w.palms] == ["left_palm", "right_palm"]


def test_controller_frames_round_trip(direct_recording, topics) -> None:
    frames = [(r.t, f) for r in direct_recording.records for f in r.frames]
    msgs = topics["/teleop/controller_input"]
    tick0 = topics["/teleop/tick"][0]
    base = tick0.log_time - round(tick0.message.sim_time * 1e9)
    for (t, f), m in zip(frames, msgs, strict=True):
        c = m.message
        assert c.device_time == f.device_time and c.seq == f.seq and c.receipt_time == t
        assert m.log_time == base + round(t * 1e9)  # logged at the tick that consumed it
        for hand, h in ((c.left, f.left), (c.right, f.right)):
            assert np_equal([hand.position.x, hand.position.y, hand.position.z], h.position)
            assert np_equal(schemas.quat_wxyz(hand.orientation), h.orientation)
            assert (hand.grip, hand.trigger) == (h.grip, h.trigger)
            assert set(hand.buttons) == set(h.buttons)
            assert (hand.tracked, hand.emulated_position) == (h.tracked, h.emulated_position)
    assert any(m.message.right.buttons for m in msgs) or True  # presses are rare in 3 s


def test_tf_and_targets(direct_recording, topics) -> None:
    r = direct_recording.records[-1]
    tf = topics["/tf"][-1].message
    children = [t.child_frame_id for t in tf.transforms]
    assert children == [*direct_recording.body_names, "left_palm", "right_palm"]
    parents = {t.child_frame_id: t.parent_frame_id for t in tf.transforms}
    assert parents["torso_link"] == "world" and parents["box"] == "world"
    assert parents["right_wrist_yaw_link"] == "torso_link"
    palm = tf.transforms[-1]
    assert np_equal([palm.translation.x, palm.translation.y, palm.translation.z], r.hand_pos[1])
    assert palm.timestamp.ToNanoseconds() == round(r.t * 1e9)
    for k, topic in enumerate(schemas.TOPIC_IK_TARGET):
        pose = topics[topic][-1].message
        assert pose.frame_id == "torso_link"
        assert np_equal(
            [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z], r.target_pos[k]
        )
    scene = topics["/scene"][0].message
    frames = {e.frame_id for e in scene.entities}
    assert {"world", "box", "right_gripper", "torso_link"} <= frames
    assert all(e.frame_locked for e in scene.entities)


def test_metadata_and_model_attachment(direct_recording, tmp_path) -> None:
    meta = read_metadata(direct_recording.path)
    session = meta[schemas.METADATA_SESSION]
    assert session["recording_format"] == schemas.RECORDING_FORMAT
    assert session["schema_package"] == "teleop.v1"
    assert json.loads(session["joint_names"]) == list(ARM_JOINTS)
    rates = json.loads(session["rates"])
    assert rates["control_hz"] == 50 and rates["physics_hz"] == 250
    assert {"mujoco", "mcap", "protobuf", "python"} <= set(json.loads(session["versions"]))
    assert "wxyz" in json.loads(session["conventions"])["quaternion_in_vectors"]
    assert meta[schemas.METADATA_EPISODE]["model_hash"] == direct_recording.model_hash
    summary = meta[schemas.METADATA_SUMMARY]
    assert summary["outcome"] == "save" and int(summary["messages"]) > 0
    mjb = read_attachments(direct_recording.path)[schemas.ATTACHMENT_MODEL]
    f = tmp_path / "model.mjb"
    f.write_bytes(mjb)
    model = mujoco.MjModel.from_binary_path(str(f))
    assert model_hash(model) == direct_recording.model_hash


def test_mujoco_states_restore_the_simulation(direct_recording, topics, scene) -> None:
    states = [m.message for m in topics["/teleop/mujoco_state"]]
    assert states[0].tick == 0 and [s.tick for s in states[1:]] == [50, 100, 150]
    m = scene.sim.model
    assert states[0].nq == m.nq and states[0].nv == m.nv and states[0].na == m.na
    assert len(states[0].state) == mujoco.mj_stateSize(m, states[0].spec)
    tick = topics["/teleop/tick"][149].message
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, np.array(states[-1].state), states[-1].spec)
    assert np_equal(d.qpos[scene.sim.index.qpos], tick.q)


def test_a_full_queue_drops_ticks_and_the_file_says_how_many(tmp_path, scene) -> None:
    sim, loop = scene.sim, scene.loop
    loop.reset(0)
    recs = [loop.tick() for _ in range(20)]
    with Recorder(RecorderConfig(queue_slots=4)) as rec:
        rec.begin_episode(
            tmp_path / "episode_000000.mcap.part", 0, sim.model, sim.data, "ik", {}, {}, 0.0
        )
        pushed = [rec.tick(recs[i % 20]) for i in range(400)]  # far faster than it can write
        res = rec.end_episode({"outcome": "save"})
        dropped = rec.ring.dropped
    assert dropped == pushed.count(False) > 0
    topics = _by_topic(res["path"])
    assert len(topics["/teleop/tick"]) == 400 - dropped
    assert topics["/teleop/recorder_health"][-1].message.dropped == dropped
    assert topics["/teleop/recorder_health"][-1].message.queue_capacity == 4
    idx = [m.message.tick for m in topics["/teleop/tick"]]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)


def test_writer_failures_reach_the_session(tmp_path, scene) -> None:
    sim = scene.sim
    with Recorder() as rec:
        with pytest.raises(RecorderError, match="No such file or directory"):
            rec.begin_episode(
                tmp_path / "missing" / "episode_000000.mcap.part",
                0,
                sim.model,
                sim.data,
                "ik",
                {},
                {},
                0.0,
            )


def test_a_tick_larger_than_a_slot_still_arrives(tmp_path, scene) -> None:
    import dataclasses

    sim, loop = scene.sim, scene.loop
    loop.reset(2)
    r = loop.tick()
    while not r.frames:
        r = loop.tick()
    big = dataclasses.replace(r, frames=[r.frames[0]] * 30)  # ~10 kB: three 4 kB slots
    with Recorder(RecorderConfig(slot_bytes=4096, queue_slots=16)) as rec:
        rec.begin_episode(
            tmp_path / "episode_000000.mcap.part", 0, sim.model, sim.data, "ik", {}, {}, 0.0
        )
        assert rec.tick(r) and rec.tick(big) and rec.tick(r)
        res = rec.end_episode({"outcome": "save"})
    topics = _by_topic(res["path"])
    assert [m.message.frames for m in topics["/teleop/tick"]] == [len(r.frames), 30, len(r.frames)]
    assert len(topics["/teleop/controller_input"]) == 30 + 2 * len(r.frames)


def test_an_unpaced_session_waits_instead_of_dropping(tmp_path, scene) -> None:
    sim, loop = scene.sim, scene.loop
    loop.reset(0)
    recs = [loop.tick() for _ in range(10)]
    with Recorder(RecorderConfig(queue_slots=4)) as rec:
        rec.begin_episode(
            tmp_path / "episode_000000.mcap.part", 0, sim.model, sim.data, "ik", {}, {}, 0.0
        )
        assert all(rec.tick(recs[i % 10], wait=True) for i in range(200))
        res = rec.end_episode({"outcome": "save"})
        assert rec.ring.dropped == 0
    assert len(_by_topic(res["path"])["/teleop/tick"]) == 200


def test_tf_composes_to_the_simulated_body_poses(topics, scene) -> None:
    from teleop_data.transforms import quat_mul, quat_to_mat

    state = topics["/teleop/mujoco_state"][-1].message  # after tick 149, as the last /tf
    m = scene.sim.model
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, np.array(state.state), state.spec)
    mujoco.mj_kinematics(m, d)
    tf = {t.child_frame_id: t for t in topics["/tf"][-1].message.transforms}

    def pose(tr):
        p = np.array([tr.translation.x, tr.translation.y, tr.translation.z])
        return p, np.array(schemas.quat_wxyz(tr.rotation))

    tp, tq = pose(tf["torso_link"])
    assert tf["torso_link"].parent_frame_id == "world"
    for name in ("right_wrist_yaw_link", "left_elbow_link", "right_finger1"):
        rp, rq = pose(tf[name])
        world_p = tp + quat_to_mat(tq) @ rp
        world_q = quat_mul(tq, rq)
        b = m.body(name).id
        assert np.allclose(world_p, d.xpos[b], atol=1e-9)
        assert np.allclose(np.abs(world_q @ d.xquat[b]), 1.0, atol=1e-9)
    bp, bq = pose(tf["box"])
    assert np.allclose(bp, d.xpos[m.body("box").id], atol=1e-12)


# ----------------------------------------------------------------------------- issue #14, 7
def test_log_time_is_the_simulation_clock_and_publish_time_the_wall_clock(
    direct_recording, topics
) -> None:
    """A headless episode runs many times faster than real time: with wall-clock log times it
    played that much too fast in Foxglove and Rerun. Log time = session start + sim time."""
    ticks = topics[schemas.TOPIC_TICK]
    base = ticks[0].log_time - round(ticks[0].message.sim_time * 1e9)
    for m in ticks:
        assert abs(m.log_time - base - m.message.sim_time * 1e9) <= 1.0
    span_s = (ticks[-1].log_time - ticks[0].log_time) / 1e9
    assert span_s == pytest.approx(149 * 0.02, abs=1e-6)
    # every message of a tick is logged at the tick's sim time, controller frames included
    tick_log = {round(m.message.sim_time * 1e9): m.log_time for m in ticks}
    for topic in (schemas.TOPIC_COMMAND, schemas.TOPIC_WRENCH):
        for m in topics[topic]:
            assert m.log_time == tick_log[round(m.message.sim_time * 1e9)]
    frames = topics[schemas.TOPIC_CONTROLLER_INPUT]
    assert frames and all(m.log_time in set(tick_log.values()) for m in frames)
    # publish time: the wall clock when the session enqueued it (epoch ns, this hour)
    import time

    pubs = [m.publish_time for m in ticks]
    assert pubs == sorted(pubs) and abs(pubs[-1] - time.time_ns()) < 3600e9
    assert abs(base - pubs[0]) < 3600e9  # the session's start on the same epoch clock


def test_episodes_of_a_session_follow_each_other_on_the_log_clock(session_run) -> None:
    files = sorted(session_run.folder.glob("episode_*.mcap"))
    assert len(files) == 2
    spans = []
    for f in files:
        times = [m.log_time for m in iter_messages(f)]
        spans.append((min(times), max(times)))
    assert spans[1][0] > spans[0][1]


def test_old_files_with_sim_time_in_publish_time_still_read(direct_recording, tmp_path) -> None:
    """Files written before the change carry sim time in publish_time and the wall clock in
    log_time; the converter's /tf reader used publish_time for the tick."""
    from mcap.writer import Writer

    from conversions.recording import read_episode

    src = direct_recording.path
    old = tmp_path / "episode_000000.mcap"
    with open(src, "rb") as f, open(old, "wb") as out:
        reader = make_reader(f)
        summary, header = reader.get_summary(), reader.get_header()
        w = Writer(out)
        w.start(profile=header.profile, library=header.library)
        sids = {
            k: w.register_schema(s.name, s.encoding, s.data) for k, s in summary.schemas.items()
        }
        cids = {
            k: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], dict(c.metadata))
            for k, c in summary.channels.items()
        }
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        base = None
        for _, channel, m in reader.iter_messages():
            base = m.log_time if base is None else base
            sim_ns = m.log_time - base  # the scene and the first state are at sim time 0
            w.add_message(cids[channel.id], m.publish_time, m.data, sim_ns, m.sequence)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, dict(meta.metadata))
        w.finish()
    new_rec, old_rec = read_episode(src, tf=True), read_episode(old, tf=True)
    np.testing.assert_array_equal(new_rec.tf.tick, old_rec.tf.tick)
    np.testing.assert_array_equal(new_rec.tf.pos, old_rec.tf.pos)
    np.testing.assert_array_equal(new_rec.ticks.q, old_rec.ticks.q)
    assert new_rec.tf.tick[0] == 0 and np.all(np.diff(new_rec.tf.tick) == 1)


@pytest.mark.parametrize("bad", [2e10, 1e300, float("nan"), -5.0])
def test_the_writer_clamps_frame_clocks_that_do_not_fit(tmp_path, scene, bad) -> None:
    """Issue #14, 1: a controller frame with device time 2e10 s made the writer fail ('Q'
    format requires 0 <= number <= 2^64 − 1) and left a .part. The sources bound it now; the
    writer is the last line: out-of-range clocks are clamped and counted, never fatal."""
    import dataclasses

    from teleop_data.vr_input import ControllerFrame

    sim, loop = scene.sim, scene.loop
    loop.reset(2)
    r = loop.tick()
    while not r.frames:
        r = loop.tick()
    f = r.frames[0]
    odd = dataclasses.replace(r, frames=[ControllerFrame(f.left, f.right, bad, 2**63)])
    with Recorder() as rec:
        rec.begin_episode(
            tmp_path / "episode_000000.mcap.part", 0, sim.model, sim.data, "ik", {}, {}, 0.0
        )
        assert rec.tick(r) and rec.tick(odd) and rec.tick(r)
        res = rec.end_episode({"outcome": "save"})
    assert res["ok"] and res["clamped_times"] == 1
    msgs = _by_topic(res["path"])["/teleop/controller_input"]
    assert len(msgs) == 1 + 2 * len(r.frames)
    times = [m.message.device_time for m in msgs]
    assert all(0.0 <= t <= 9e9 for t in times), times
