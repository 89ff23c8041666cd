"""The ``convert-sessions`` and ``inspect-episode`` command lines: help, one-line errors, exit
status. Run in-process (``convert_main``) except for the console-script check: importing
LeRobot in a fresh process costs ~15 s here."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from conv_helpers import BIN, REPO, REPO_ID, env

from conversions.cli import convert_main, inspect_main


def _run(main, argv: list[str], capsys) -> tuple[int, str, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_console_scripts_have_help() -> None:
    for name, words in (
        ("convert-sessions", ("--append", "--overwrite", "--fps", "--include-failed")),
        ("inspect-episode", ("--episode", "--save", "Rerun")),
    ):
        r = subprocess.run(
            [str(BIN / name), "--help"], cwd=REPO, env=env(), capture_output=True, text=True
        )
        assert r.returncode == 0, r.stderr
        for w in words:
            assert w in r.stdout, (name, w)


def test_convert_errors_are_one_line(session, tmp_path: Path, capsys) -> None:
    root = tmp_path / "ds"
    rc, _, err = _run(convert_main, [str(tmp_path / "nope"), "--root", str(root)], capsys)
    assert rc == 2 and "no such folder" in err and err.count("\n") == 1
    (tmp_path / "empty").mkdir()
    rc, _, err = _run(convert_main, [str(tmp_path / "empty"), "--root", str(root)], capsys)
    assert rc == 1 and "no episode files" in err and err.count("\n") == 1
    rc, _, err = _run(
        convert_main, [str(session.folder), "--root", str(root), "--fps", "30"], capsys
    )
    assert rc == 2 and "does not divide" in err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "episode_000000.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 100)
    rc, _, err = _run(convert_main, [str(bad), "--root", str(root), "-q"], capsys)
    assert rc == 1 and str(bad / "episode_000000.mcap") in err and err.count("\n") == 1
    assert not root.exists()


def test_convert_then_append_then_refuse(session, tmp_path: Path, capsys) -> None:
    root = tmp_path / "ds"
    args = [str(session.folder), "--root", str(root), "--repo-id", REPO_ID, "--no-progress"]
    rc, out, _ = _run(convert_main, args, capsys)
    assert rc == 0 and "2 episode(s)" in out and "added" in out
    rc, _, err = _run(convert_main, args, capsys)
    assert rc == 1 and "--append" in err and "--overwrite" in err and err.count("\n") == 1
    rc, out, err = _run(convert_main, [*args, "--append"], capsys)
    assert rc == 0 and "nothing added" in out and "already in the dataset" in err


def test_inspect_errors(tmp_path: Path, capsys) -> None:
    rc, _, err = _run(inspect_main, [str(tmp_path / "x.mcap")], capsys)
    assert rc == 2 and "no such file" in err
    (tmp_path / "x.mcap").write_bytes(b"")
    rc, _, err = _run(inspect_main, [str(tmp_path / "x.mcap"), "--save", "out.txt"], capsys)
    assert rc == 2 and ".rrd" in err
    rc, _, err = _run(
        inspect_main, [str(tmp_path / "x.mcap"), "--save", str(tmp_path / "o.rrd")], capsys
    )
    assert rc == 1 and "empty file" in err and str(tmp_path / "x.mcap") in err


def test_append_and_overwrite_exclude_each_other(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as e:
        convert_main([str(tmp_path), "--root", str(tmp_path / "d"), "--append", "--overwrite"])
    assert e.value.code == 2
