"""Recovering unfinished files: truncation anywhere, a garbage tail, an empty file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

from recorders.manifest import Manifest
from recorders.reading import iter_messages, read_linear, read_metadata
from recorders.recovery import recover_folder, recover_part
from teleop_data import schemas


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def _part_from(src: Path, folder: Path, cut: int | None, tail: bytes = b"") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    part = folder / "episode_000004.mcap.part"
    data = src.read_bytes()
    part.write_bytes((data if cut is None else data[:cut]) + tail)
    return part


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.55, 0.8, 0.97])
def test_truncated_files_recover_to_a_prefix_in_order(direct_recording, tmp_path, fraction):
    src = direct_recording.path
    original = _messages(src)
    part = _part_from(src, tmp_path, int(src.stat().st_size * fraction))
    r = recover_part(part)
    assert not part.exists() and r.output == tmp_path / "episode_000004.mcap"
    got = _messages(r.output)
    assert got[:-1] == original[: len(got) - 1]  # every kept message, unchanged and in order
    assert got[-1][0] == schemas.TOPIC_EPISODE
    last = schemas.decode("teleop.v1.EpisodeEvent", got[-1][2])
    assert last.type == schemas.v1.EpisodeEvent.RECOVERED and last.source == "recovery"
    times = [t for _, t, _ in got]
    assert times == sorted(times)
    meta = read_metadata(r.output)
    assert meta[schemas.METADATA_SUMMARY]["recovered"] == "True"
    assert meta[schemas.METADATA_RECOVERY]["source"] == part.name
    assert r.entry.recovered and r.entry.index == 4
    ticks = [m.message.tick for m in iter_messages(r.output, topics=[schemas.TOPIC_TICK])]
    assert ticks == list(range(len(ticks))) and r.ticks == len(ticks)


def test_a_finished_file_recovers_whole(direct_recording, tmp_path) -> None:
    part = _part_from(direct_recording.path, tmp_path, None)
    r = recover_part(part)
    assert r.stopped_at is None
    assert len(_messages(r.output)) == len(_messages(direct_recording.path)) + 1
    assert r.entry.outcome == "save"  # the SAVE event is in the stream


def test_a_garbage_tail_stops_the_read_at_the_last_good_chunk(direct_recording, tmp_path):
    src = direct_recording.path
    cut = int(src.stat().st_size * 0.6)
    clean = read_linear(_part_from(src, tmp_path / "a", cut))
    dirty = read_linear(_part_from(src, tmp_path / "b", cut, tail=b"\x06" + b"\xff" * 4000))
    assert dirty.error is not None
    assert len(dirty.messages) == len(clean.messages) > 0
    r = recover_part(tmp_path / "b" / "episode_000004.mcap.part")
    assert len(_messages(r.output)) == len(clean.messages) + 1


def test_an_empty_part_still_gives_a_valid_file(tmp_path) -> None:
    part = tmp_path / "episode_000000.mcap.part"
    part.write_bytes(b"")
    r = recover_part(part)
    assert r.messages == 0 and r.ticks == 0 and r.stopped_at
    got = _messages(r.output)
    assert [t for t, _, _ in got] == [schemas.TOPIC_EPISODE]
    assert r.entry.outcome == "incomplete"


def test_recover_folder_updates_the_manifest(direct_recording, tmp_path) -> None:
    shutil.copy(direct_recording.path, tmp_path / "episode_000000.mcap")
    _part_from(direct_recording.path, tmp_path, int(direct_recording.path.stat().st_size / 2))
    m = Manifest.rebuild(tmp_path)
    m.save()
    results = recover_folder(tmp_path)
    assert [r.output.name for r in results] == ["episode_000004.mcap"]
    entries = {e.file: e for e in Manifest.load(tmp_path).episodes}
    assert entries["episode_000004.mcap"].recovered
    assert not entries["episode_000000.mcap"].recovered
    assert recover_folder(tmp_path) == []
    assert Manifest.load(tmp_path).next_index() == 5


def test_recovery_never_overwrites(direct_recording, tmp_path) -> None:
    part = _part_from(direct_recording.path, tmp_path, 1000)
    shutil.copy(direct_recording.path, tmp_path / "episode_000004.mcap")
    with pytest.raises(FileExistsError, match="already exists"):
        recover_part(part)
    assert part.exists()


def test_a_damaged_manifest_is_set_aside_and_rebuilt(direct_recording, tmp_path) -> None:
    shutil.copy(direct_recording.path, tmp_path / "episode_000002.mcap")
    (tmp_path / "manifest.json").write_text("{not json")
    m = Manifest.load(tmp_path)
    assert [e.file for e in m.episodes] == ["episode_000002.mcap"]
    assert m.episodes[0].outcome == "save" and m.episodes[0].index == 2
    assert any("rebuilt" in n for n in m.notes)
    assert list(tmp_path.glob("manifest.json.damaged-*"))
    assert json.loads((tmp_path / "manifest.json").read_text())["episodes"][0]["index"] == 2
