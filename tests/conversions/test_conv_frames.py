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
    assert source == "nominal" and dyn[-1] == pytest.approx(0.5)  # the 0.5 kg box
    assert np.array_equal(p.frames[PRIV_DYNAMICS], np.tile(dyn.astype(np.float32), (len(t), 1)))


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
