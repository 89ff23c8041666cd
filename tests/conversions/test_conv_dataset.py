"""Sessions → LeRobot dataset (conversions.dataset): read-back, values, provenance, selection,
determinism, append, failures that leave nothing behind."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conv_helpers import REPO_ID, assert_equivalent_datasets, dataset_files, rewrite_mcap

from conversions.dataset import (
    PROVENANCE_FILE,
    ConvertConfig,
    convert_sessions,
    load_provenance,
)
from conversions.errors import ConversionError, RecordingError
from conversions.features import FEATURE_NAMES, TASK_PROMPTS
from conversions.recording import read_episode
from teleop_data.contract import ACTION, FEATURE_DIMS, OBS_STATE, OBS_VR, PRIV_WRENCH
from teleop_data.robot import ARM_JOINTS


def _config(root: Path, **kw) -> ConvertConfig:
    return ConvertConfig(root=root, repo_id=REPO_ID, progress=False, **kw)


def _same_dataset(a: Path | dict, b: Path | dict) -> None:
    """Same files with the same content (parquet: the same Arrow tables); mtimes do not matter."""
    ta = dataset_files(a) if isinstance(a, Path) else a
    tb = dataset_files(b) if isinstance(b, Path) else b
    assert ta.keys() == tb.keys()
    for k in ta:
        if k.endswith(".parquet"):
            assert ta[k].equals(tb[k]), k
        else:
            assert ta[k] == tb[k], k


def _load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO_ID, root=root, video_backend="pyav")


def test_the_dataset_reads_back_offline_with_the_contract(dataset_root: Path, session) -> None:
    ds = _load(dataset_root)
    recs = [read_episode(f, controller=False, logs=False) for f in session.files]
    assert ds.num_episodes == 2 and ds.fps == 50
    assert ds.num_frames == sum(len(r.ticks) for r in recs)
    for k, dim in FEATURE_DIMS.items():
        ft = ds.features[k]
        assert ft["dtype"] == "float32" and tuple(ft["shape"]) == (dim,)
        assert ft["names"] == FEATURE_NAMES[k]
    assert ds.features[OBS_STATE]["names"][:14] == [f"{j}.pos" for j in ARM_JOINTS]
    item = ds[3]
    assert item["task"] == TASK_PROMPTS["pick_place"]
    assert item[OBS_VR].shape == (14,) and item[ACTION].shape == (28,)
    hf = ds.hf_dataset.with_format("numpy")
    ep = np.asarray(hf["episode_index"])
    for i, rec in enumerate(recs):
        rows = np.flatnonzero(ep == i)
        # frame count = duration × fps, timestamps on the grid
        assert rows.size == round(rec.duration_s * 50)
        assert np.allclose(np.asarray(hf["timestamp"])[rows], np.arange(rows.size) / 50)
        # values at grid points are the recorded ticks, bit for bit after the float32 cast
        state = np.stack(hf[OBS_STATE])[rows]
        assert np.array_equal(state, rec.ticks.state.astype(np.float32))
        action = np.stack(hf[ACTION])[rows]
        want = np.concatenate([rec.ticks.q_command, rec.ticks.tau_ff], 1).astype(np.float32)
        assert np.array_equal(action, want)
        assert np.array_equal(np.stack(hf[PRIV_WRENCH])[rows], rec.wrench.wrench.astype(np.float32))


def test_provenance_names_source_hash_and_outcome(dataset_root: Path, session) -> None:
    prov = load_provenance(dataset_root)
    assert [r["episode_index"] for r in prov] == [0, 1]
    for r, f in zip(prov, session.files, strict=True):
        assert r["source_file"] == f.name
        assert r["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
        assert r["outcome"] == "save" and r["recovered"] is False and r["failed"] is False
        assert r["task"] == "pick_place" and r["controller"] == "ik"
        assert r["ticks"][0] == 0 and r["frames"] == r["ticks"][1] and r["pieces"] == 1
    assert [r["seed"] for r in prov] == [0, 1]


def test_rerunning_gives_the_same_dataset(dataset_root: Path, session, tmp_path: Path) -> None:
    again = tmp_path / "again"
    convert_sessions([session.folder], _config(again))
    _same_dataset(dataset_root, again)


def test_the_direct_writer_writes_what_lerobots_own_api_writes(
    dataset_root: Path, session, tmp_path: Path
) -> None:
    """``writer="direct"`` (the default) against LeRobot's add_frame + save_episode on the same
    recordings: the same data, episode rows, tasks, info and provenance; the dataset statistics
    agree to 1e-9 (one weighted sum instead of LeRobot's running pairwise aggregate)."""
    ref = tmp_path / "lerobot"
    convert_sessions([session.folder], _config(ref, writer="lerobot"))
    assert_equivalent_datasets(dataset_root, ref, stats_atol=1e-12)


def test_an_unknown_writer_is_refused_with_the_choices(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="writer must be one of direct, lerobot, got 'fast'"):
        _config(tmp_path / "x", writer="fast")


def test_append_adds_only_new_sessions(dataset_root: Path, session, tmp_path: Path) -> None:
    root = tmp_path / "ds"
    shutil.copytree(dataset_root, root)
    before = dataset_files(root)
    r = convert_sessions([session.folder], _config(root, append=True))
    assert not r.changed and r.added == [] and r.total_episodes == 2
    assert all("already in the dataset" in s.reason for s in r.skipped)
    _same_dataset(before, root)
    # A new session (another file: its own hash) is added once.
    new = tmp_path / "day2"
    new.mkdir()
    rewrite_mcap(
        session.files[1], new / "episode_000007.mcap", metadata={"episode": {"seed": "77"}}
    )
    r = convert_sessions([session.folder, new], _config(root, append=True))
    assert r.changed and [a["source_file"] for a in r.added] == ["episode_000007.mcap"]
    assert r.total_episodes == 3
    ds = _load(root)
    assert ds.num_episodes == 3
    assert [p["seed"] for p in load_provenance(root)] == [0, 1, 77]
    r = convert_sessions([session.folder, new], _config(root, append=True))
    assert not r.changed and r.total_episodes == 3


def test_episode_selection_by_outcome(session, tmp_path: Path) -> None:
    src = tmp_path / "rec"
    src.mkdir()
    f = session.files[0]
    rewrite_mcap(
        f, src / "episode_000001.mcap", metadata={"episode_summary": {"outcome": "discard"}}
    )
    rewrite_mcap(
        f, src / "episode_000002.mcap", metadata={"episode_summary": {"outcome": "timeout"}}
    )
    rewrite_mcap(
        f,
        src / "episode_000003.mcap",
        metadata={"episode_summary": {"recovered": "True"}, "recovery": {"source": "x.part"}},
    )
    shutil.copy(f, src / "episode_000004.mcap")
    r = convert_sessions([src], _config(tmp_path / "a"))
    assert [a["source_file"] for a in r.added] == ["episode_000004.mcap"]
    reasons = {s.path.name: s.reason for s in r.skipped}
    assert reasons["episode_000001.mcap"] == "discarded by the operator"
    assert "--include-failed" in reasons["episode_000002.mcap"]
    assert "--include-recovered" in reasons["episode_000003.mcap"]
    r = convert_sessions(
        [src], _config(tmp_path / "b", include_failed=True, include_recovered=True)
    )
    added = {a["source_file"]: a for a in r.added}
    assert sorted(added) == ["episode_000002.mcap", "episode_000003.mcap", "episode_000004.mcap"]
    assert added["episode_000002.mcap"]["failed"] and added["episode_000003.mcap"]["recovered"]


def test_a_split_episode_becomes_two_dataset_episodes(session, tmp_path: Path) -> None:
    src = tmp_path / "rec"
    src.mkdir()
    rewrite_mcap(session.files[0], src / "episode_000000.mcap", drop_ticks=lambda k: 200 <= k < 230)
    messages: list[str] = []
    r = convert_sessions([src], _config(tmp_path / "ds"), log=messages.append)
    assert [(a["piece"], a["pieces"], a["ticks"]) for a in r.added] == [
        (0, 2, [0, 200]),
        (1, 2, [230, 425]),
    ]
    assert any("ticks 200–229 missing" in m for m in messages)
    assert _load(tmp_path / "ds").num_frames == 395


def test_a_bad_file_stops_the_conversion_and_leaves_nothing(session, tmp_path: Path) -> None:
    src = tmp_path / "rec"
    shutil.copytree(session.folder, src)
    bad = src / "episode_000009.mcap"
    bad.write_bytes(session.files[0].read_bytes()[:300_000])
    root = tmp_path / "ds"
    with pytest.raises(RecordingError, match="truncated MCAP") as e:
        convert_sessions([src], _config(root))
    assert str(bad) in str(e.value)
    assert not root.exists() and list(tmp_path.glob("ds.tmp-*")) == []
    # With an existing dataset: it is left exactly as it was.
    convert_sessions([session.folder], _config(root))
    before = dataset_files(root)
    with pytest.raises(RecordingError, match="episode_000009.mcap"):
        convert_sessions([src], _config(root, overwrite=True))
    _same_dataset(before, root)
    assert list(tmp_path.glob("ds.tmp-*")) == []
    assert _load(root).num_episodes == 2
    # --skip-bad converts the rest and says what it skipped.
    r = convert_sessions([src], _config(tmp_path / "ds2", skip_bad=True))
    assert len(r.added) == 2
    assert any(s.path == bad and "truncated" in s.reason for s in r.skipped)


def test_an_existing_dataset_needs_append_or_overwrite(dataset_root: Path, session) -> None:
    with pytest.raises(ConversionError, match="pass --append .* or --overwrite"):
        convert_sessions([session.folder], _config(dataset_root))


def test_no_episodes_is_an_error_that_says_why(session, tmp_path: Path) -> None:
    src = tmp_path / "rec"
    src.mkdir()
    rewrite_mcap(
        session.files[0],
        src / "episode_000001.mcap",
        metadata={"episode_summary": {"outcome": "discard"}},
    )
    with pytest.raises(ConversionError, match="no episodes to convert .*1 discarded"):
        convert_sessions([src], _config(tmp_path / "ds"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConversionError, match="no episode files"):
        convert_sessions([empty], _config(tmp_path / "ds"))
    with pytest.raises(ConversionError, match="no such folder"):
        convert_sessions([tmp_path / "missing"], _config(tmp_path / "ds"))


def test_provenance_file_is_json_lines(dataset_root: Path) -> None:
    lines = (dataset_root / PROVENANCE_FILE).read_text().splitlines()
    assert len(lines) == 2 and all(json.loads(x)["episode_index"] == i for i, x in enumerate(lines))


def test_leftovers_of_a_killed_conversion_are_cleaned_up(
    dataset_root: Path, session, tmp_path: Path
) -> None:
    dead = 2**22 + 12345  # above Linux's default pid_max: no such process
    # Cut off between the two renames of a swap: the dataset sits in root.old-<pid>.
    shutil.copytree(dataset_root, tmp_path / f"ds.old-{dead}")
    (tmp_path / f"ds.tmp-{dead}").mkdir()
    messages: list[str] = []
    r = convert_sessions(
        [session.folder], _config(tmp_path / "ds", append=True), log=messages.append
    )
    assert not r.changed and r.total_episodes == 2  # restored, then nothing new to add
    assert any("restored" in m for m in messages) and any("removed" in m for m in messages)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
