"""``evaluate`` against bad output paths and damaged saved results (issue #26): every one is a
single line and exit 2 before any episode runs; a final write that fails anyway leaves the
result in a fallback file that the message names; a force beyond F_max says what was applied."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from teleop_data.cli.evaluate import main
from teleop_data.evaluation import clipped_forces, format_table, run_cell

REPO_ROOT = Path(__file__).resolve().parents[2]
QUICK = ("--task", "door", "--episodes", "1", "--no-progress")


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop_data.cli.evaluate", *args],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(REPO_ROOT)},
        capture_output=True,
        text=True,
        timeout=120,
    )


def one_line(proc: subprocess.CompletedProcess, code: int) -> str:
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("evaluate: error: ") and "Traceback" not in proc.stderr
    return lines[0].removeprefix("evaluate: error: ")


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--out", "afile/x.json"), "--out afile/x.json cannot be written: afile is a file, not "
         "a folder; choose another --out"),
        (("--out", "afile"), "--out: afile is a file, not a folder; choose another --out"),
        (("--out", "afile/sub"), "--out: afile/sub cannot be made: {cwd}/afile is a file, not a "
         "folder; choose another --out"),
        (("--markdown", "adir"), "--markdown adir is a folder, not a file; give a file name to "
         "--markdown"),
        (("--markdown", "afile/t.md"), "--markdown afile/t.md cannot be written: afile is a file, "
         "not a folder; choose another --markdown"),
    ],
)  # fmt: skip
def test_bad_output_paths_refused_before_any_episode(
    tmp_path: Path, flags: tuple[str, ...], message: str
) -> None:
    (tmp_path / "afile").write_text("keep me")
    (tmp_path / "adir").mkdir()
    proc = run_cli(*QUICK, *flags, cwd=tmp_path)
    assert one_line(proc, 2) == message.format(cwd=tmp_path)
    assert proc.stdout == ""  # no table: nothing ran
    assert (tmp_path / "afile").read_text() == "keep me"


def test_unwritable_folder_refused(tmp_path: Path) -> None:
    if _writable("/sys"):  # sysfs refuses new files, even to root
        pytest.skip("/sys takes files here")
    line = one_line(run_cli(*QUICK, "--out", "/sys/r.json", cwd=tmp_path), 2)
    assert line.startswith("--out /sys/r.json cannot be written: /sys is not writable (")


def _writable(folder: str) -> bool:
    try:
        os.close(os.open(os.path.join(folder, ".probe-26"), os.O_CREAT | os.O_WRONLY))
    except OSError:
        return False
    os.unlink(os.path.join(folder, ".probe-26"))
    return True


@pytest.mark.parametrize(
    ("saved", "problem"),
    [
        ("[]", "holds a JSON list, not a JSON object"),
        ('{"config": "x"}', "is not an `evaluate --out` result (no 'config' object)"),
        ('{"config": {}}', "is not an `evaluate --out` result (no 'cells' list)"),
        (
            '{"config": {}, "cells": [{"task": "door"}]}',
            "is not an `evaluate --out` result (cell 0 lacks controller, force_n, episodes, "
            "seeds, per_episode)",
        ),
        ('{"config": {}, "cells": [', "is not valid JSON (Expecting value at line 1 column 26)"),
        ("", "is empty"),
    ],
)
def test_resume_refuses_a_damaged_result(tmp_path: Path, saved: str, problem: str) -> None:
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "ik.json").write_text(saved)
    proc = run_cli(*QUICK, "--controller", "ik", "ik_dob", "--out", "res", "--resume", cwd=tmp_path)
    line = one_line(proc, 2)
    assert line.startswith(f"res/ik.json: {problem}") and line.endswith(
        "; move it away or drop --resume"
    )
    assert sorted(p.name for p in (tmp_path / "res").iterdir()) == ["ik.json"]  # nothing ran
    assert (tmp_path / "res" / "ik.json").read_text() == saved


def test_failed_final_write_goes_to_a_fallback_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import tempfile

    from teleop_data import fileio

    fallback = tmp_path / "fallback"
    fallback.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(fallback))
    real = fileio.atomic_write

    def read_only(path: Path, data: bytes) -> None:
        if path.suffix in (".json", ".md"):
            raise OSError(30, "Read-only file system")
        real(path, data)

    monkeypatch.setattr(fileio, "atomic_write", read_only)
    out, md = tmp_path / "r.json", tmp_path / "t.md"
    assert main([*QUICK, "--out", str(out), "--markdown", str(md)]) == 1
    cap = capsys.readouterr()
    errors = [x for x in cap.err.splitlines() if x.startswith("evaluate: error: ")]
    saved = {p.suffix: p for p in fallback.iterdir()}
    assert sorted(saved) == [".json", ".md"]
    assert errors == [
        f"evaluate: error: cannot write {out} (Read-only file system); the result was saved in "
        f"{saved['.json']} instead: move it where it belongs",
        f"evaluate: error: cannot write {md} (Read-only file system); the result was saved in "
        f"{saved['.md']} instead: move it where it belongs",
    ]
    result = json.loads(saved[".json"].read_text())  # nothing lost
    assert [c["task"] for c in result["cells"]] == ["door"]
    assert saved[".md"].read_text().strip() in cap.out
    assert not out.exists() and not md.exists()


def test_force_beyond_f_max_says_what_was_applied() -> None:
    cell = run_cell("ik", "door", 1e9, 1, 0)
    assert cell["force_n"] == 1e9
    assert 90.0 < cell["force_cap_n"] < 120.0  # |F_max|, the box corner of a palm's capacity
    applied = f"{cell['force_cap_n']:.0f}"
    assert f"| ik | door | 1e+09 (≤ {applied} applied) | 1 |" in format_table([cell])
    assert clipped_forces([cell]) == (
        f"--force 1e+09 N (at most {applied} N applied): beyond a palm's capacity, each draw is "
        "clipped per axis to F_max (as documented); the table shows what was applied"
    )
    small = run_cell("ik", "door", 15.0, 1, 0)
    assert small["force_cap_n"] == cell["force_cap_n"] and clipped_forces([small]) is None
    assert "| ik | door | 15 | 1 |" in format_table([small])


def test_sigint_keeps_the_finished_controllers(tmp_path: Path) -> None:
    import signal

    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop_data.cli.evaluate", "--task", "door", "--episodes", "4",
         "--controller", "ik", "ik_dob", "--out", "res", "--no-progress"],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO_ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    first = proc.stderr.readline()  # blocks until the first controller is saved
    assert first == "wrote res/ik.json\n", first + proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines() == [
        "evaluate: error: stopped by SIGINT; kept res/ik.json; the same command with --resume "
        "runs only the others",
    ]
    assert json.loads((tmp_path / "res" / "ik.json").read_text())["cells"][0]["episodes"] == 4
    assert sorted(p.name for p in (tmp_path / "res").iterdir()) == ["ik.json"]
