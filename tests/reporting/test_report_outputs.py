"""``report`` against bad output paths and damaged inputs (issue #26): one line each, exit 2 for
an output that cannot be written (checked before anything is read), 1 for an input that is not
a result; a table whose final write fails is kept in a fallback file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from report_helpers import result

from reporting.cli import main


@pytest.fixture
def results(tmp_path: Path) -> Path:
    d = tmp_path / "compare"
    d.mkdir()
    (d / "ik.json").write_text(json.dumps(result("ik", "ik", 0.0)))
    (tmp_path / "afile").write_text("keep me")
    return d


def one_error(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("report: error: "), err
    return err[0].removeprefix("report: error: ")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["tables", "{r}", "--out", "{t}/afile/x.md"],
         "--out {t}/afile/x.md cannot be written: {t}/afile is a file, not a folder; choose "
         "another --out"),
        (["tables", "{r}", "--out", "{r}"],
         "--out {r} is a folder, not a file; give a file name to --out"),
        (["tables", "{r}", "--insert", "{t}/afile/doc.md"],
         "--insert {t}/afile/doc.md cannot be written: {t}/afile is a file, not a folder; "
         "choose another --insert"),
        (["figures", "{r}", "--outdir", "{t}/afile"],
         "--outdir: {t}/afile is a file, not a folder; choose another --outdir"),
        (["figures", "{r}", "--outdir", "{t}/afile/figs"],
         "--outdir: {t}/afile/figs cannot be made: {t}/afile is a file, not a folder; choose "
         "another --outdir"),
        (["curve", "{t}/log.jsonl", "--out", "{t}/afile/c.png"],
         "--out {t}/afile/c.png cannot be written: {t}/afile is a file, not a folder; choose "
         "another --out"),
    ],
)  # fmt: skip
def test_bad_outputs_refused(
    results: Path, tmp_path: Path, capsys: pytest.CaptureFixture, argv: list, message: str
) -> None:
    fill = {"r": results, "t": tmp_path}
    assert main([a.format(**fill) for a in argv]) == 2
    assert one_error(capsys) == message.format(**fill)
    assert (tmp_path / "afile").read_text() == "keep me"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "is empty"),
        ("[]", "holds a JSON list, not a JSON object"),
        ('{"cells": [', "is not valid JSON (Expecting value at line 1 column 12)"),
        ('{"config": {}, "cells": 3}', "is not an `evaluate --out` result (no 'cells' list)"),
    ],
)
def test_damaged_input_named(
    results: Path, capsys: pytest.CaptureFixture, text: str, problem: str
) -> None:
    bad = results / "zz.json"
    bad.write_text(text)
    assert main(["tables", str(results)]) == 1
    assert one_error(capsys) == f"{bad}: {problem}; pass only `evaluate --out` results"


def test_failed_table_write_kept_in_a_fallback(
    results: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import tempfile

    from teleop_data import fileio

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))

    def read_only(path: Path, data: bytes) -> None:
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(fileio, "atomic_write", read_only)
    out = tmp_path / "t.md"
    assert main(["tables", str(results), "--out", str(out)]) == 1
    (saved,) = tmp_path.glob("t-*.md")
    assert one_error(capsys) == (
        f"cannot write {out} (Read-only file system); the result was saved in {saved} instead: "
        "move it where it belongs"
    )
    assert "| ik |" in saved.read_text()
