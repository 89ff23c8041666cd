"""The low-disk messages give the number they mean (issue #26): a quarter of --min-free-mb 2
is "0.5 MiB", not "0 MiB"."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from recorders.storage import OutputDirError, format_mib, prepare_output_dir


@pytest.mark.parametrize(
    ("n", "text"),
    [(2**19, "0.5 MiB"), (2 * 2**20, "2 MiB"), (1.5 * 2**20, "1.5 MiB"), (50 * 2**20, "50 MiB"),
     (1024 * 2**20, "1,024 MiB"), (0, "0 MiB")],
)  # fmt: skip
def test_format_mib(n: float, text: str) -> None:
    assert format_mib(n) == text


def test_min_free_mb_2_stops_at_half_a_mib(tmp_path: Path, monkeypatch) -> None:
    import recorders.session as session_mod
    from recorders.session import RecordSession, SessionConfig

    monkeypatch.setattr(session_mod, "free_bytes", lambda path: 2**18)  # 0.25 MiB left
    stream = io.StringIO()
    result = RecordSession(SessionConfig(out=tmp_path, min_free_mb=2), stream=stream).run()
    assert result.stopped_by == "low disk space"
    assert f"stopping: less than 0.5 MiB free in {tmp_path}" in stream.getvalue()


def test_a_small_min_free_mb_is_named_exactly(tmp_path: Path, monkeypatch) -> None:
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(2**30, 2**30, 2**18))
    with pytest.raises(OutputDirError, match=r"has 0\.25 MiB free, below the 0\.5 MiB a session"):
        prepare_output_dir(tmp_path, 2**19)
