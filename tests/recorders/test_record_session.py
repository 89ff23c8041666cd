"""record-session in-process: episodes, controls from the input, manifest, replay, Rerun."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

from recorders.episode_entry import sha256_file
from recorders.manifest import MANIFEST_NAME, Manifest
from recorders.reading import iter_messages, read_metadata
from recorders.replay import replay_episode
from recorders.session import SessionConfig
from teleop_data import schemas


def _events(path: Path) -> list[str]:
    return [
        schemas.v1.EpisodeEvent.Type.Name(m.message.type)
        for m in iter_messages(path, topics=[schemas.TOPIC_EPISODE])
    ]


def test_one_file_per_episode_and_a_manifest(session_run) -> None:
    folder = session_run.folder
    files = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
    assert files == ["episode_000000.mcap", "episode_000001.mcap", MANIFEST_NAME]
    data = json.loads((folder / MANIFEST_NAME).read_text())
    assert data["format"] == "g1-teleop-manifest/1"
    saved, discarded = Manifest.load(folder).episodes
    assert (saved.seed, discarded.seed) == (7, 8)
    assert saved.outcome == "save" and not saved.discarded and saved.marked is None
    assert discarded.outcome == "discard" and discarded.discarded
    assert discarded.marked == "success"
    for e in (saved, discarded):
        p = folder / e.file
        assert e.sha256 == sha256_file(p) and e.bytes == p.stat().st_size
        assert e.task == "pick_place" and e.controller == "ik" and e.input == "scripted"
        assert e.drops == 0 and not e.recovered and e.ticks > 100
        assert e.ticks == sum(1 for _ in iter_messages(p, topics=[schemas.TOPIC_TICK]))
        assert e.duration_s == pytest.approx(e.ticks * 0.02)
    assert saved.success  # the scripted operator places the box
    assert session_run.result.stopped_by is None


def test_episode_controls_come_from_the_input(session_run) -> None:
    a, b = (session_run.folder / f"episode_00000{i}.mcap" for i in (0, 1))
    assert _events(a) == ["START", "SUCCESS_DETECTED", "SAVE", "END"]
    assert _events(b) == ["START", "SUCCESS_DETECTED", "MARK_SUCCESS", "DISCARD", "END"]
    summary = read_metadata(b)[schemas.METADATA_SUMMARY]
    assert summary["outcome"] == "discard" and summary["marked"] == "success"
    assert [e for _, e in json.loads(summary["events"])] == ["mark_success", "discard"]


def test_session_metadata_has_what_a_replay_needs(session_run) -> None:
    meta = read_metadata(session_run.folder / "episode_000000.mcap")
    ep = meta[schemas.METADATA_EPISODE]
    for key in (
        "task",
        "seed",
        "controller",
        "force",
        "gains",
        "safety",
        "clutch",
        "model_hash",
        "layout",
        "input_config",
    ):
        assert ep[key], key
    assert json.loads(ep["force"])["magnitude_n"] == 0.0
    assert len(json.loads(ep["gains"])["kp"]) == 7


def test_status_lines_show_episode_time_and_health(session_run) -> None:
    log = session_run.log
    assert "episode 1/2 #000000" in log and "t=" in log and "queue " in log and "drops 0" in log
    assert "episode 2/2 → episode_000001.mcap: discard, marked success" in log


def test_replay_reproduces_the_recording(session_run) -> None:
    for name in ("episode_000000.mcap", "episode_000001.mcap"):
        report = replay_episode(session_run.folder / name)
        assert report.model_hash_ok
        assert report.ticks == report.recorded_ticks > 100
        assert report.initial_state_deviation == 0.0
        assert report.max_deviation_rad <= 1e-6
        assert report.max_state_deviation <= 1e-6
        assert report.ok()


def test_rerun_imports_the_file(session_run) -> None:
    from rerun.experimental import McapReader

    comps: dict[str, set[str]] = defaultdict(set)
    rows: dict[str, int] = defaultdict(int)
    for chunk in McapReader(session_run.folder / "episode_000000.mcap").stream().to_chunks():
        comps[chunk.entity_path] |= set(chunk.to_record_batch().schema.names)
        rows[chunk.entity_path] += chunk.num_rows
    assert {"Transform3D:translation", "Transform3D:parent_frame", "Transform3D:child_frame"} <= (
        comps["/tf"]
    )
    for topic in (*schemas.TOPIC_IK_TARGET, *schemas.TOPIC_VR_CONTROLLER):
        assert {"InstancePoses3D:translations", "InstancePoses3D:quaternions"} <= comps[topic]
    assert "TextLog:text" in comps["/log"]
    assert "teleop.v1.ControlTick:message" in comps["/teleop/tick"]
    ticks = sum(
        1
        for _ in iter_messages(
            session_run.folder / "episode_000000.mcap", topics=[schemas.TOPIC_TICK]
        )
    )
    assert rows["/teleop/tick"] >= ticks


def test_rerun_cli_converts_the_file(session_run, tmp_path) -> None:
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists():
        pytest.skip("the rerun CLI is not installed next to this Python")
    rrd = tmp_path / "episode.rrd"
    subprocess.run(
        [
            str(exe),
            "mcap",
            "convert",
            str(session_run.folder / "episode_000000.mcap"),
            "-o",
            str(rrd),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    from rerun.experimental import RrdReader

    paths = {c.entity_path for c in RrdReader(rrd).stream().to_chunks()}
    assert {"/tf", "/teleop/tick", "/ik/left/target", "/log"} <= paths


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        SessionConfig(task="nope")
    with pytest.raises(ValueError, match="SessionConfig.episodes"):
        SessionConfig(episodes=0)
    with pytest.raises(ValueError, match="SessionConfig.force_n"):
        SessionConfig(force_n=float("nan"))
    with pytest.raises(ValueError, match="unknown input 'kinect'; valid: scripted, webxr"):
        SessionConfig(input="kinect")


def _run_session(folder: Path, monkeypatch, operator=None, **config):
    import dataclasses
    import io

    import recorders.session as session_mod
    from recorders.inputs import InputBinding
    from recorders.session import RecordSession

    if operator is not None:
        binding = InputBinding("scripted", operator, False, dataclasses.asdict(operator.config))
        monkeypatch.setattr(session_mod, "make_input", lambda spec, task: binding)
    stream = io.StringIO()
    result = RecordSession(SessionConfig(out=folder, **config), stream=stream).run()
    return result, stream.getvalue()


def test_an_episode_without_a_save_ends_at_the_time_limit(tmp_path, monkeypatch) -> None:
    from teleop_data.operators.pick_place import PickPlaceOperator
    from teleop_data.tasks.pick_place import PickPlace

    class Idle(PickPlaceOperator):
        def script(self):
            while True:
                yield

    monkeypatch.setattr(PickPlace, "max_duration_s", 1.0)
    result, _ = _run_session(tmp_path, monkeypatch, operator=Idle())
    (entry,) = result.episodes
    assert entry.outcome == "timeout" and entry.ticks == 50 and not entry.success
    assert _events(tmp_path / entry.file) == ["START", "TIMEOUT", "END"]


def test_low_disk_space_stops_the_session_cleanly(tmp_path, monkeypatch) -> None:
    import recorders.session as session_mod

    monkeypatch.setattr(session_mod, "free_bytes", lambda path: 0)
    result, log = _run_session(tmp_path, monkeypatch, episodes=2)
    assert result.stopped_by == "low disk space" and "stopping: less than" in log
    (entry,) = result.episodes
    assert entry.outcome == "interrupted" and entry.ticks == 50
    assert not list(tmp_path.glob("*.part"))
    summary = read_metadata(tmp_path / entry.file)[schemas.METADATA_SUMMARY]
    assert summary["stopped_by"] == "low disk space"


def test_realtime_paces_the_ticks_to_the_wall_clock(tmp_path, monkeypatch) -> None:
    from teleop_data.operators.pick_place import PickPlaceOperator
    from teleop_data.tasks.pick_place import PickPlace

    class Idle(PickPlaceOperator):
        def script(self):
            while True:
                yield

    monkeypatch.setattr(PickPlace, "max_duration_s", 0.6)
    result, _ = _run_session(tmp_path, monkeypatch, operator=Idle(), realtime=True)
    (entry,) = result.episodes
    assert entry.ticks == 30 and entry.wall_s >= 0.58
    assert read_metadata(tmp_path / entry.file)[schemas.METADATA_EPISODE]["realtime"] == "True"
