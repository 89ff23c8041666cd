"""Reading episode files and cutting them into dataset frames (conversions.recording/frames)."""

from __future__ import annotations

import numpy as np
import pytest
from conv_helpers import rewrite_mcap

from conversions.errors import RecordingError
from conversions.frames import ResampleConfig, build_pieces, episode_dynamics
from conversions.recording import find_episode_files, read_episode
from teleop_data.contract import (
    ACTION,
    FEATURE_DIMS,
    OBS_ENV,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
)


def test_reads_every_tick_and_the_metadata(recording) -> None:
    info = recording.info
    assert info.task == "pick_place" and info.seed == 0 and info.controller == "ik"
    assert info.outcome == "save" and not info.failed and not info.recovered
    assert len(recording.ticks) == int(info.summary["ticks"])
    assert np.array_equal(recording.ticks.tick, np.arange(len(recording.ticks)))
    assert recording.duration_s == pytest.approx(float(info.summary["duration_s"]))
    assert [e.kind for e in recording.events][0] == "start"
    assert recording.events[-1].kind == "end"
    assert recording.tf is not None and recording.tf.pos.shape[0] == len(recording.ticks)
    assert len(recording.controller) > len(recording.ticks)  # 72–90 Hz frames vs 50 Hz ticks


def test_frames_at_50_fps_are_the_recorded_ticks(recording) -> None:
    pieces = build_pieces(recording, ResampleConfig(fps=50))
    assert not pieces.messages and len(pieces.pieces) == 1
    (p,) = pieces.pieces
    t = recording.ticks
    assert p.n_frames == len(t) == round(recording.duration_s * 50)
    assert np.array_equal(p.t_ns, t.tick * 20_000_000)
    want = {
        OBS_VR: t.vr,
        OBS_STATE: t.state,
        OBS_TASK: t.task,
        OBS_ENV: t.env,
        ACTION: np.concatenate([t.q_command, t.tau_ff], axis=1),
        PRIV_HAND_POSE: t.hand,
        PRIV_WRENCH: recording.wrench.wrench,
    }
    for k, v in want.items():
        assert p.frames[k].dtype == np.float32 and p.frames[k].shape == (len(t), FEATURE_DIMS[k])
        assert np.array_equal(p.frames[k], v.astype(np.float32)), k  # bit-exact after the cast
    dyn, source = episode_dynamics(recording)
    # record-session records the episode's dynamics by name (no longer "nominal").
    from teleop_data.contract import DYNAMICS_INDEX

    assert source == "recorded"
    assert dyn[DYNAMICS_INDEX["object_mass_kg"]] == pytest.approx(0.5)  # the 0.5 kg box
    assert dyn[DYNAMICS_INDEX["mass_scale"]] == 1.0 and dyn[DYNAMICS_INDEX["latency_s"]] == 0.0
    assert np.array_equal(p.frames[PRIV_DYNAMICS], np.tile(dyn.astype(np.float32), (len(t), 1)))


def test_observation_hand_is_the_palm_pose_of_the_observed_joints(recording) -> None:
    """observation.hand of frame i: forward kinematics of its observation.state, which is the
    true palm pose after tick i − 1 (privileged.hand_pose of the frame before), bit-exact in
    float32; frame 0 (no tick before it) is the home pose's."""
    from teleop_data.contract import OBS_HAND
    from teleop_data.hand_kinematics import HandKinematics

    (p,) = build_pieces(recording, ResampleConfig(fps=50)).pieces
    hand = p.frames[OBS_HAND]
    assert hand.dtype == np.float32 and hand.shape == (p.n_frames, 14)
    fk = HandKinematics().observation(recording.ticks.state[:, :14]).astype(np.float32)
    assert np.array_equal(hand, fk)
    assert np.array_equal(hand[1:], p.frames[PRIV_HAND_POSE][:-1])
    # the arm moved: the column is not a constant
    assert np.ptp(hand[:, [0, 1, 2, 7, 8, 9]], axis=0).max() > 0.03


@pytest.mark.parametrize("fps", [25, 10, 5])
def test_lower_rates_take_every_kth_tick(recording, fps: int) -> None:
    (p,) = build_pieces(recording, ResampleConfig(fps=fps)).pieces
    k = 50 // fps
    assert p.n_frames == int(np.ceil(recording.duration_s * fps - 1e-9))
    rows = np.arange(0, len(recording.ticks), k)
    assert np.array_equal(p.frames[OBS_STATE], recording.ticks.state[rows].astype(np.float32))
    assert np.array_equal(
        p.frames[ACTION][:, :14], recording.ticks.q_command[rows].astype(np.float32)
    )


def test_fps_must_divide_the_control_rate(recording) -> None:
    with pytest.raises(RecordingError, match="does not divide the control rate 50 Hz"):
        build_pieces(recording, ResampleConfig(fps=30))
    with pytest.raises(ValueError, match="fps"):
        ResampleConfig(fps=0)
    with pytest.raises(ValueError, match="max_tick_gap_s"):
        ResampleConfig(max_tick_gap_s=-1)


def test_one_missing_tick_is_bridged_and_reported(session, tmp_path) -> None:
    src = session.files[0]
    dst = rewrite_mcap(src, tmp_path / "episode_000100.mcap", drop_ticks=lambda k: k == 200)
    rec = read_episode(dst, controller=False)
    assert 200 not in rec.ticks.tick
    out = build_pieces(rec, ResampleConfig(fps=50))
    (p,) = out.pieces
    assert p.filled == 1 and p.n_frames == 425
    assert any("1 grid point(s) had no tick" in m for m in out.messages)
    full = read_episode(src, controller=False).ticks.state
    # Joints lerp across the gap; the neighbouring frames are the recorded ticks.
    mid = 0.5 * (full[199] + full[201])
    assert np.allclose(p.frames[OBS_STATE][200], mid.astype(np.float32), atol=1e-6)
    assert np.array_equal(p.frames[OBS_STATE][199], full[199].astype(np.float32))


def test_a_gap_beyond_the_maximum_age_splits_or_drops(session, tmp_path) -> None:
    src = session.files[0]
    # Ticks 100–109 lost: 0.22 s between recorded ticks → split at the gap.
    dst = rewrite_mcap(src, tmp_path / "a.mcap", drop_ticks=lambda k: 100 <= k < 110)
    out = build_pieces(read_episode(dst, controller=False), ResampleConfig(fps=50))
    assert [(p.first_tick, p.end_tick) for p in out.pieces] == [(0, 100), (110, 425)]
    assert any("ticks 100–109 missing" in m and "split" in m for m in out.messages)
    assert sum(p.n_frames for p in out.pieces) == 415 and all(p.filled == 0 for p in out.pieces)
    # A gap near the start leaves a 0.4 s piece: shorter than 1 s, dropped with a message.
    dst = rewrite_mcap(src, tmp_path / "b.mcap", drop_ticks=lambda k: 20 <= k < 40)
    out = build_pieces(read_episode(dst, controller=False), ResampleConfig(fps=50))
    assert [(p.first_tick, p.end_tick) for p in out.pieces] == [(40, 425)]
    assert out.dropped_ticks == 20
    assert any("ticks 0–19 (0.40 s)" in m and "dropped" in m for m in out.messages)
    # With a larger maximum age the same gap is bridged instead, and says so.
    out = build_pieces(
        read_episode(dst, controller=False), ResampleConfig(fps=50, max_tick_gap_s=0.5)
    )
    assert len(out.pieces) == 1 and out.pieces[0].filled == 20


def test_damaged_files_name_the_file(session, tmp_path) -> None:
    data = session.files[0].read_bytes()
    cases = {
        "empty.mcap": (b"", "empty file"),
        "text.mcap": (b"hello world", "not an MCAP file"),
        "cut.mcap": (data[: len(data) // 2], "truncated MCAP"),
    }
    corrupt = bytearray(data)
    corrupt[len(data) // 3 : len(data) // 3 + 64] = bytes(64)
    cases["corrupt.mcap"] = (bytes(corrupt), "corrupt MCAP")
    for name, (content, what) in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(RecordingError, match=what) as e:
            read_episode(p)
        assert str(p) in str(e.value)


def test_find_episode_files(session, tmp_path) -> None:
    files, parts = find_episode_files([session.folder, session.files[0]])
    assert files == list(session.files) and parts == []  # the explicit file is not repeated
    with pytest.raises(RecordingError, match="no such folder"):
        find_episode_files([tmp_path / "missing"])


def test_the_fast_scan_gives_the_messages_mcap_gives(session) -> None:
    import io

    from mcap.reader import make_reader

    from conversions.mcap_scan import _fallback, iter_messages

    data = session.files[0].read_bytes()
    topics = ["/teleop/tick", "/teleop/wrench", "/teleop/episode", "/tf", "/log"]
    want = [
        (c.topic, s.name, m.log_time, m.publish_time, m.data)
        for s, c, m in make_reader(io.BytesIO(data)).iter_messages(
            topics=topics, log_time_order=False
        )
    ]
    got = [
        (m.topic, m.schema, m.log_time, m.publish_time, m.data) for m in iter_messages(data, topics)
    ]
    assert got == want and len(got) > 1000
    assert [(m.topic, m.data) for m in _fallback(data, topics)] == [(w[0], w[4]) for w in want]


def test_a_file_without_message_indexes_gives_the_same_messages(session, tmp_path) -> None:
    from conversions.mcap_scan import iter_messages, summary

    topics = ["/teleop/tick", "/teleop/wrench", "/teleop/episode", "/tf"]
    data = session.files[0].read_bytes()
    bare = rewrite_mcap(session.files[0], tmp_path / "bare.mcap", message_index=False)
    bare_data = bare.read_bytes()
    assert all(not c.message_index_offsets for c in summary(bare_data).chunk_indexes)
    got = [(m.topic, m.publish_time, m.data) for m in iter_messages(bare_data, topics)]
    want = [(m.topic, m.publish_time, m.data) for m in iter_messages(data, topics)]
    assert sorted(got) == sorted(want) and len(got) > 1000


def test_merged_decoding_equals_decoding_each_message(session) -> None:
    """read_episode decodes the tick and wrench vectors from one merged parse per topic; the
    plain per-message decoding of the same file must give exactly the same arrays."""
    import io

    from mcap.reader import make_reader

    from teleop_data.schemas import v1

    rec = read_episode(session.files[0], controller=False, logs=False)
    ticks, wrenches = [], []
    with open(session.files[0], "rb") as f:
        for _, channel, m in make_reader(io.BytesIO(f.read())).iter_messages(
            topics=["/teleop/tick", "/teleop/wrench"], log_time_order=False
        ):
            cls = v1.ControlTick if channel.topic == "/teleop/tick" else v1.Wrench
            msg = cls()
            msg.ParseFromString(m.data)
            (ticks if cls is v1.ControlTick else wrenches).append(msg)
    ticks.sort(key=lambda m: m.tick)
    wrenches.sort(key=lambda m: m.tick)
    t = rec.ticks
    np.testing.assert_array_equal(t.tick, [m.tick for m in ticks])
    vectors = [
        ("q", t.q),
        ("tau_ff", t.tau_ff),
        ("observation_state", t.state),
        ("observation_environment_state", t.env),
        ("grippers", t.grippers),
    ]
    for field, arr in vectors:
        np.testing.assert_array_equal(arr, np.array([list(getattr(m, field)) for m in ticks]))
    np.testing.assert_array_equal(t.engaged, np.array([list(m.engaged) for m in ticks], bool))

    def pose_rows(ps):
        return [v for p in ps for v in (p.position.x, p.position.y, p.position.z,
                p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z)]  # fmt: skip

    np.testing.assert_array_equal(t.hand, np.array([pose_rows(m.hand) for m in ticks]))
    np.testing.assert_array_equal(t.target, np.array([pose_rows(m.target) for m in ticks]))
    want_w = np.array([[v for p in m.palms for v in (p.force.x, p.force.y, p.force.z,
                       p.torque.x, p.torque.y, p.torque.z)] for m in wrenches])  # fmt: skip
    np.testing.assert_array_equal(rec.wrench.wrench, want_w)
    without = read_episode(session.files[0], controller=False, logs=False, targets=False)
    assert without.ticks.target is None
    np.testing.assert_array_equal(without.ticks.hand, t.hand)


def test_a_tick_vector_of_the_wrong_length_is_named_with_its_tick(session, tmp_path) -> None:
    from teleop_data.schemas import v1

    def edit(topic: str, data: bytes) -> bytes:
        if topic != "/teleop/tick":
            return data
        m = v1.ControlTick()
        m.ParseFromString(data)
        if m.tick == 5:
            del m.q[-1]
        return m.SerializeToString()

    bad = rewrite_mcap(session.files[0], tmp_path / "short.mcap", edit=edit)
    with pytest.raises(RecordingError, match=r"q has 13 values in tick 5 where the contract"):
        read_episode(bad, controller=False, logs=False)


def test_recorded_dynamics_are_used_when_present(session, tmp_path) -> None:
    import json

    from teleop_data.contract import DYNAMICS_PARAMS

    values = {k: 0.1 * (i + 1) for i, k in enumerate(DYNAMICS_PARAMS)}
    dst = rewrite_mcap(
        session.files[0],
        tmp_path / "dyn.mcap",
        metadata={"episode": {"dynamics": json.dumps(values)}},
    )
    rec = read_episode(dst, controller=False)
    dyn, source = episode_dynamics(rec)
    assert source == "recorded" and dyn.tolist() == pytest.approx(list(values.values()))
    (p,) = build_pieces(rec, ResampleConfig()).pieces
    assert np.array_equal(p.frames[PRIV_DYNAMICS][0], dyn.astype(np.float32))
    bad = rewrite_mcap(
        session.files[0], tmp_path / "bad.mcap", metadata={"episode": {"dynamics": "{}"}}
    )
    with pytest.raises(RecordingError, match="dynamics"):
        episode_dynamics(read_episode(bad, controller=False))


def test_a_missing_pose_or_palm_reads_as_nan_or_zero(session, tmp_path) -> None:
    """A tick with one hand pose and a wrench with one palm take the per-message paths: the
    missing pose is NaN, the missing palm zero, every other value as recorded."""
    from teleop_data.schemas import v1

    def edit(topic: str, data: bytes) -> bytes:
        cls = {"/teleop/tick": v1.ControlTick, "/teleop/wrench": v1.Wrench}.get(topic)
        if cls is None:
            return data
        m = cls()
        m.ParseFromString(data)
        if m.tick == 7:
            del (m.hand if cls is v1.ControlTick else m.palms)[1]
        return m.SerializeToString()

    full = read_episode(session.files[0], controller=False, logs=False)
    cut = read_episode(
        rewrite_mcap(session.files[0], tmp_path / "cut.mcap", edit=edit),
        controller=False,
        logs=False,
    )
    row = int(np.flatnonzero(full.ticks.tick == 7)[0])
    assert np.isnan(cut.ticks.hand[row, 7:]).all()
    np.testing.assert_array_equal(cut.ticks.hand[row, :7], full.ticks.hand[row, :7])
    others = np.arange(len(full.ticks)) != row
    np.testing.assert_array_equal(cut.ticks.hand[others], full.ticks.hand[others])
    np.testing.assert_array_equal(cut.ticks.target, full.ticks.target)
    w_row = int(np.flatnonzero(full.wrench.tick == 7)[0])
    assert (cut.wrench.wrench[w_row, 6:] == 0).all() and (cut.wrench.point[w_row, 1] == 0).all()
    np.testing.assert_array_equal(cut.wrench.wrench[w_row, :6], full.wrench.wrench[w_row, :6])
    np.testing.assert_array_equal(cut.wrench.point[w_row, 0], full.wrench.point[w_row, 0])
    np.testing.assert_array_equal(cut.wrench.wrench[others], full.wrench.wrench[others])
