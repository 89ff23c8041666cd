"""The ``convert-sessions`` and ``inspect-episode`` command lines: help, one-line errors, exit
status. Run in-process (``convert_main``) except for the console-script check: importing
LeRobot in a fresh process costs ~15 s here."""

from __future__ import annotations

import io
import subprocess
import sys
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
    assert rc == 2 and "no episode files" in err and err.count("\n") == 1  # as --help says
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


# ----------------------------------------------------------------------------- issue #14, 8
def _unrelated_mcap(path: Path) -> Path:
    """A valid MCAP file with nothing of record-session in it."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("chatter", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/chatter", "json", sid)
        for i in range(10):
            w.add_message(cid, i * 1000, b'{"hello": "world"}', i * 1000)
        w.add_metadata("robot", {"name": "not a G1"})
        w.finish()
    return path


@pytest.mark.parametrize("flags", [[], ["--include-failed"]])
def test_an_unrelated_mcap_is_not_a_teleop_recording(tmp_path: Path, capsys, flags) -> None:
    folder = tmp_path / "other"
    folder.mkdir()
    f = _unrelated_mcap(folder / "episode_000000.mcap")
    rc, _, err = _run(convert_main, [str(folder), "--root", str(tmp_path / "ds"), *flags], capsys)
    assert rc == 1 and "not a teleop recording" in err and str(f) in err, err
    assert "--include-failed" not in err and err.count("\n") == 1


def test_a_stale_temp_folder_of_a_zombie_conversion_is_removed(tmp_path: Path) -> None:
    """A conversion killed while its parent never reaped it stays a zombie: kill(pid, 0)
    succeeds on it, so its temporary dataset used to be kept as if it were still running."""
    import time

    from conversions.dataset import cleanup_stale

    child = subprocess.Popen(["sleep", "0"])
    try:
        stat = Path(f"/proc/{child.pid}/stat")
        deadline = time.monotonic() + 10
        while stat.read_text().rsplit(")", 1)[1].split()[0] != "Z":  # exited, not reaped
            assert time.monotonic() < deadline
            time.sleep(0.01)
        root = tmp_path / "ds"
        stale = tmp_path / f"ds.tmp-{child.pid}"
        (stale / "meta").mkdir(parents=True)
        said: list[str] = []
        cleanup_stale(root, said.append)
        assert not stale.exists() and said and stale.name in said[0]
    finally:
        child.wait()


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_convert_shows_progress_on_a_terminal_and_is_quiet_otherwise(
    session, tmp_path: Path, monkeypatch
) -> None:
    """The bar names its phases (the LeRobot import and the finalizing take most of a small
    conversion's time), counts the files and stays on screen; without a terminal: no bar."""
    root = tmp_path / "ds"
    args = [str(session.folder), "--root", str(root), "--repo-id", REPO_ID]
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    assert convert_main(args) == 0
    text = tty.getvalue()
    for phase in ("loading LeRobot", "converting", "finalizing"):
        assert phase in text, text
    last = [line for line in text.split("\r") if line.strip()][-1]
    assert last.startswith("done: 100%") and "2/2" in last and "2 added" in last, last
    plain = io.StringIO()
    monkeypatch.setattr(sys, "stderr", plain)
    assert convert_main([*args, "--overwrite"]) == 0
    assert "\r" not in plain.getvalue() and "converting" not in plain.getvalue()
