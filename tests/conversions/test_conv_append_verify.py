"""``convert-sessions --append`` verifies the existing dataset before it writes (issue #26): a
damaged parquet file, counts that disagree with meta/info.json or a missing data file are one
line (exit 1) and the dataset is left byte for byte; a bad --root is one line (exit 2); after a
good append the dataset loads with LeRobotDataset. In-process (``convert_main``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conv_helpers import REPO_ID, rewrite_mcap

from conversions.cli import convert_main

TODO = "rebuild it with --overwrite from its recordings, or choose another --root"


def _bytes(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _append(inputs: list[Path], root: Path, capsys: pytest.CaptureFixture) -> tuple[int, str]:
    rc = convert_main([*map(str, inputs), "--root", str(root), "--repo-id", REPO_ID, "--append",
                       "--no-progress", "-q"])  # fmt: skip
    return rc, capsys.readouterr().err


def _cut(path: Path, n: int) -> None:
    with path.open("r+b") as f:
        f.truncate(path.stat().st_size - n)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("data", "{root}/data/chunk-000/file-000.parquet: not a readable parquet file (Parquet "
         "magic bytes not found in footer."),
        ("episodes", "{root}/meta/episodes/chunk-000/file-000.parquet: not a readable parquet "
         "file ("),
        ("info", "the dataset at {root} is damaged: meta/info.json says total_frames 9, its "
         "files hold "),
        ("tasks", "the dataset at {root} is damaged: {root}/meta/tasks.parquet is missing"),
    ],
)  # fmt: skip
def test_a_damaged_dataset_is_refused_untouched(
    dataset_root: Path, session, tmp_path: Path, capsys, damage: str, message: str
) -> None:
    root = tmp_path / "ds"
    shutil.copytree(dataset_root, root)
    if damage == "data":
        _cut(root / "data" / "chunk-000" / "file-000.parquet", 100)
    elif damage == "episodes":
        _cut(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet", 10)
    elif damage == "info":
        info = json.loads((root / "meta" / "info.json").read_text())
        (root / "meta" / "info.json").write_text(json.dumps({**info, "total_frames": 9}))
    else:
        (root / "meta" / "tasks.parquet").unlink()
    before = _bytes(root)
    rc, err = _append([session.folder], root, capsys)
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("convert-sessions: " + message.format(root=root)), lines[0]
    assert lines[0].endswith(TODO)
    assert _bytes(root) == before  # nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temporary copy left


def test_a_missing_data_file_is_named(dataset_root: Path, session, tmp_path: Path, capsys) -> None:
    root = tmp_path / "ds"
    shutil.copytree(dataset_root, root)
    data = root / "data" / "chunk-000" / "file-000.parquet"
    data.rename(root / "data" / "chunk-000" / "file-001.parquet")  # same rows, wrong name
    rc, err = _append([session.folder], root, capsys)
    assert rc == 1
    assert err.strip() == (
        f"convert-sessions: the dataset at {root} is damaged: {data}, named by meta/episodes, is "
        f"missing; {TODO}"
    )


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("afile", "--root {t}/afile is a file, not a folder; choose another --root"),
        ("afile/ds", "--root {t}/afile/ds cannot be written: {t}/afile is a file, not a folder; "
         "choose another --root"),
    ],
)  # fmt: skip
def test_a_bad_root_is_refused(session, tmp_path: Path, capsys, where: str, message: str) -> None:
    (tmp_path / "afile").write_text("keep me")
    rc = convert_main([str(session.folder), "--root", str(tmp_path / where), "--overwrite"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip() == "convert-sessions: " + message.format(t=tmp_path)
    assert (tmp_path / "afile").read_text() == "keep me"


def test_after_an_append_the_dataset_loads(
    dataset_root: Path, session, tmp_path: Path, capsys
) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    shutil.copytree(dataset_root, root)
    new = tmp_path / "day2"
    new.mkdir()
    rewrite_mcap(session.files[0], new / "episode_000009.mcap", metadata={"episode": {"seed": "9"}})
    rc, err = _append([new], root, capsys)
    assert rc == 0, err
    ds = LeRobotDataset(REPO_ID, root=root, video_backend="pyav")
    assert ds.num_episodes == 3
    last = ds[len(ds) - 1]  # a frame of the appended episode reads back
    assert int(last["episode_index"]) == 2
    assert tuple(last["action"].shape) == (28,)


def test_inspect_save_is_checked_first(session, tmp_path: Path, capsys) -> None:
    from conversions.cli import inspect_main

    (tmp_path / "afile").write_text("keep me")
    save = tmp_path / "afile" / "x.rrd"
    assert inspect_main([str(session.files[0]), "--save", str(save)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"inspect-episode: --save {save} cannot be written: {tmp_path / 'afile'} is a file, not "
        "a folder; choose another --save"
    )
