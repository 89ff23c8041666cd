"""The console scripts as subprocesses: a real kill -9 mid-episode and recovery, SIGINT,
output-folder and argument errors, replay."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rec_helpers import REPO, cli, cli_env

from recorders.manifest import Manifest
from recorders.reading import iter_messages, read_metadata
from teleop_data import schemas

T_RE = re.compile(rb"t=\s*([0-9.]+) s")


def _start(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*cli("record_main"), "--out", str(out), "--status-interval", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=cli_env(),
        start_new_session=True,  # its own process group: the writer process is in it too
    )


def _run_until(p: subprocess.Popen, sim_time: float, timeout: float = 120) -> float:
    """Read status lines until the session's sim time reaches ``sim_time``; returns it."""
    deadline = time.monotonic() + timeout
    for line in p.stderr:
        m = T_RE.search(line)
        if m and float(m.group(1)) >= sim_time:
            return float(m.group(1))
        assert time.monotonic() < deadline, "the session did not get there in time"
    raise AssertionError(f"session ended before t={sim_time}: rc {p.wait()}")


def _freeze_and_read(p: subprocess.Popen) -> float:
    """Stop the whole process group, then read the status lines it had already written: the
    last one is where the session was when it froze."""
    os.killpg(p.pid, signal.SIGSTOP)
    last = 0.0
    os.set_blocking(p.stderr.fileno(), False)
    try:
        rest = os.read(p.stderr.fileno(), 1 << 22)
    except BlockingIOError:
        rest = b""
    for m in T_RE.finditer(rest):
        last = float(m.group(1))
    return last


def _ticks(path: Path) -> list:
    return [m.message for m in iter_messages(path, topics=[schemas.TOPIC_TICK])]


def _check_reads_in_order(path: Path) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # a finished file with a summary section
        times = [m.log_time for _, _, m in reader.iter_messages()]
    assert times == sorted(times) and len(times) > 0


def test_kill_9_mid_episode_loses_at_most_about_a_second(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    p = _start(out, "--episodes", "1")
    try:
        reached = max(_run_until(p, 4.0), 0.0)
        reached = max(reached, _freeze_and_read(p))
        os.killpg(p.pid, signal.SIGKILL)  # the session and its writer process, mid-write
    finally:
        p.wait(30)
    assert p.returncode == -signal.SIGKILL
    parts = list(out.glob("*.mcap.part"))
    assert [x.name for x in parts] == ["episode_000000.mcap.part"]
    assert parts[0].stat().st_size > 0

    r = subprocess.run(
        [*cli("recover_main"), str(out)], capture_output=True, text=True, env=cli_env(), timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert "recovered episode_000000.mcap.part → episode_000000.mcap" in r.stdout
    final = out / "episode_000000.mcap"
    assert final.exists() and not parts[0].exists()
    _check_reads_in_order(final)
    ticks = _ticks(final)
    assert [t.tick for t in ticks] == list(range(len(ticks)))
    last_end = ticks[-1].sim_time + 0.02  # the sim time the last recorded tick reached
    assert reached - last_end <= 1.1, f"lost {reached - last_end:.2f} s of a {reached:.2f} s run"
    events = [m.message for m in iter_messages(final, topics=[schemas.TOPIC_EPISODE])]
    assert schemas.v1.EpisodeEvent.Type.Name(events[0].type) == "START"
    assert schemas.v1.EpisodeEvent.Type.Name(events[-1].type) == "RECOVERED"
    meta = read_metadata(final)
    assert meta[schemas.METADATA_SUMMARY]["recovered"] == "True"
    assert meta[schemas.METADATA_EPISODE]["task"] == "pick_place"
    (entry,) = Manifest.load(out).episodes
    assert entry.recovered and entry.outcome == "incomplete" and entry.ticks == len(ticks)


def test_kill_9_of_the_session_alone_lets_the_writer_keep_everything(tmp_path: Path) -> None:
    """Only the control process dies (a crash in the loop): the writer writes what it already
    got, and the next record-session recovers it before recording."""
    out = tmp_path / "rec"
    p = _start(out, "--episodes", "1")
    try:
        _run_until(p, 3.0)
        reached = _freeze_and_read(p)
        os.kill(p.pid, signal.SIGKILL)
        os.killpg(p.pid, signal.SIGCONT)  # let the orphaned writer finish its part
    finally:
        p.wait(30)
    deadline = time.monotonic() + 30
    part = out / "episode_000000.mcap.part"
    while time.monotonic() < deadline:  # the writer exits once it notices
        try:
            os.killpg(p.pid, 0)
        except ProcessLookupError:  # nothing left in the group
            break
        time.sleep(0.1)
    else:
        raise AssertionError("the orphaned writer did not exit")
    assert part.exists()
    r = subprocess.run(
        [*cli("record_main"), "--out", str(out), "--episodes", "1"],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "recovered episode_000000.mcap.part" in r.stderr
    ticks = _ticks(out / "episode_000000.mcap")
    assert reached - (ticks[-1].sim_time + 0.02) <= 0.1
    entries = Manifest.load(out).episodes
    assert [(e.file, e.recovered) for e in entries] == [
        ("episode_000000.mcap", True),
        ("episode_000001.mcap", False),
    ]


def test_sigint_finishes_the_file_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    p = _start(out, "--episodes", "3")
    try:
        _run_until(p, 2.0)
        os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground group
        stdout, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, stderr.decode()[-2000:]
    assert b"stopped by SIGINT" in stdout
    assert not list(out.glob("*.part"))
    final = out / "episode_000000.mcap"
    _check_reads_in_order(final)
    (entry,) = Manifest.load(out).episodes
    assert entry.outcome == "interrupted" and not entry.recovered and entry.ticks >= 100
    events = [
        schemas.v1.EpisodeEvent.Type.Name(m.message.type)
        for m in iter_messages(final, topics=[schemas.TOPIC_EPISODE])
    ]
    assert events[-2:] == ["INTERRUPTED", "END"]
    assert read_metadata(final)[schemas.METADATA_SUMMARY]["stopped_by"] == "SIGINT"


def _assert_interrupted_cleanly(p: subprocess.Popen, out: Path, stderr: bytes) -> None:
    assert p.returncode == 143, stderr.decode()[-2000:]
    assert not list(out.glob("*.part")) and not list(out.glob(".manifest.json.*"))
    (entry,) = Manifest.load(out).episodes
    assert entry.outcome == "interrupted" and not entry.recovered
    assert read_metadata(out / entry.file)[schemas.METADATA_SUMMARY]["stopped_by"] == "SIGTERM"


def test_the_same_signal_twice_at_once_is_one_request(tmp_path: Path) -> None:
    """Issue #14, 4: a group-wide SIGTERM and its forwarded copy arrive together; the second
    used to abort the episode (exit 130, a .part left) instead of a clean 143."""
    out = tmp_path / "rec"
    p = _start(out, "--episodes", "3")
    try:
        _run_until(p, 2.0)
        os.kill(p.pid, signal.SIGTERM)
        time.sleep(0.05)  # handled one after the other, not merged by the kernel
        os.kill(p.pid, signal.SIGTERM)
        _, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    _assert_interrupted_cleanly(p, out, stderr)


@pytest.mark.skipif(shutil.which("uv") is None, reason="needs uv on PATH")
def test_sigterm_to_a_uv_run_process_group_exits_143(tmp_path: Path) -> None:
    """The probe's repro: uv forwards SIGTERM to its child, which also gets the group's."""
    out = tmp_path / "rec"
    cmd = ["uv", "run", "--no-sync", "record-session", "--out", str(out), "--episodes", "3"]
    p = subprocess.Popen(
        [*cmd, "--status-interval", "0"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=cli_env(),
        start_new_session=True,
    )
    try:
        _run_until(p, 2.0)
        os.killpg(p.pid, signal.SIGTERM)
        _, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    _assert_interrupted_cleanly(p, out, stderr)


def _record(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*cli("record_main"), *args],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=timeout,
    )


def test_an_unwritable_output_folder_fails_before_the_session(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    # A path below a regular file can be created by nobody, root included.
    r = _record("--out", str(blocker / "rec"))
    assert r.returncode == 2
    assert "cannot create the output folder" in r.stderr and "Not a directory" in r.stderr
    assert r.stderr.count("\n") == 1  # one line, no traceback
    r = _record("--out", str(blocker))
    assert r.returncode == 2 and "is not a folder" in r.stderr


def test_a_full_output_folder_fails_before_the_session(tmp_path: Path) -> None:
    r = _record("--out", str(tmp_path / "rec"), "--min-free-mb", "1e12")
    assert r.returncode == 2
    assert "MiB free, below" in r.stderr and "--min-free-mb" in r.stderr
    assert not list((tmp_path / "rec").glob("episode_*"))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--task", "juggle"],
            "unknown task 'juggle'; valid tasks: pick_place, door, bimanual_insert",
        ),
        (
            ["--controller", "mpc"],
            "unknown controller 'mpc'; valid: ik, ik_gravity, ik_dob, policy:PATH",
        ),
        (["--controller", "policy:/nowhere"], "policy:/nowhere"),
        (["--host", "0.0.0.0"], "--host: only with --input webxr"),
        (["--input", "webxr", "--cert", "c.pem"], "--cert and --key go together"),
        (["--input", "kinect"], "unknown input 'kinect'; valid: scripted, webxr"),
    ],
)
def test_bad_choices_give_one_line_errors(tmp_path: Path, args, message) -> None:
    r = _record("--out", str(tmp_path / "rec"), *args)
    assert r.returncode == 2
    assert message in r.stderr
    assert r.stderr.count("\n") == 1, r.stderr


def test_argparse_rejects_bad_numbers(tmp_path: Path) -> None:
    for args in (["--episodes", "0"], ["--force", "-3"], ["--seed", "x"], ["--queue-size", "0"]):
        r = _record("--out", str(tmp_path), *args)
        assert r.returncode == 2 and "error: argument" in r.stderr, args


@pytest.mark.parametrize("name", ["record_main", "recover_main", "replay_main"])
def test_help(name: str) -> None:
    r = subprocess.run([*cli(name), "--help"], capture_output=True, text=True, env=cli_env())
    assert r.returncode == 0 and "usage:" in r.stdout


def test_console_scripts_are_declared() -> None:
    import tomllib

    from rec_helpers import REPO

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["record-session"] == "recorders.cli:record_main"
    assert scripts["recover-session"] == "recorders.cli:recover_main"
    assert scripts["replay-session"] == "recorders.cli:replay_main"


def test_replay_session_cli(session_run) -> None:
    r = subprocess.run(
        [*cli("replay_main"), str(session_run.folder / "episode_000000.mcap")],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "max |q_replay − q_recorded| = 0.000e+00 rad" in r.stdout and "OK" in r.stdout


def test_replay_session_refuses_a_part_file(tmp_path: Path) -> None:
    part = tmp_path / "episode_000000.mcap.part"
    part.write_bytes(b"\x89MCAP0\r\n")
    r = subprocess.run(
        [*cli("replay_main"), str(part)], capture_output=True, text=True, env=cli_env(), timeout=60
    )
    assert r.returncode == 2 and "run recover-session" in r.stderr


def test_recover_session_on_a_clean_folder(tmp_path: Path) -> None:
    r = subprocess.run(
        [*cli("recover_main"), str(tmp_path)],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=60,
    )
    assert r.returncode == 0 and "nothing to recover" in r.stdout
    r = subprocess.run(
        [*cli("recover_main"), str(tmp_path / "nope")],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=60,
    )
    assert r.returncode == 2 and "is not a folder" in r.stderr


def test_manifest_entry_json_is_plain(session_run) -> None:
    data = json.loads((session_run.folder / "manifest.json").read_text())
    assert all(isinstance(e["sha256"], str) and len(e["sha256"]) == 64 for e in data["episodes"])


# ----------------------------------------------------------------------------- issue #14, 5
KILL_AT_MANIFEST_RENAME = """
import os, sys
real = os.replace
def replace(src, dst, *a, **k):
    if str(dst).endswith("manifest.json"):  # after the temporary file's fsync, before the rename
        os.kill(os.getpid(), 9)
    return real(src, dst, *a, **k)
os.replace = replace
from recorders.cli import record_main
sys.exit(record_main(sys.argv[1:]))
"""


def _killed_at_manifest_rename(out: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-c", KILL_AT_MANIFEST_RENAME, "--out", str(out), "--episodes", "1"],
        capture_output=True,
        env=cli_env(),
        timeout=180,
    )
    assert r.returncode == -signal.SIGKILL, r.stderr.decode()[-2000:]
    assert (out / "episode_000000.mcap").is_file()
    assert list(out.glob(".manifest.json.*")), "the killed session left its temporary manifest"
    assert not Manifest.load(out).episodes


def test_a_kill_between_manifest_fsync_and_rename_is_repaired_by_recovery(tmp_path: Path) -> None:
    """Issue #14, 5: the episode's entry was lost, a .manifest.json.* left, and neither
    recover-session nor the next session repaired it. The files are the truth."""
    out = tmp_path / "rec"
    _killed_at_manifest_rename(out)
    r = subprocess.run(
        [*cli("recover_main"), str(out)], capture_output=True, text=True, env=cli_env()
    )
    assert r.returncode == 0, r.stderr
    (entry,) = Manifest.load(out).episodes
    assert entry.file == "episode_000000.mcap" and entry.outcome == "save" and entry.ticks > 100
    assert not list(out.glob(".manifest.json.*"))
    assert "episode_000000.mcap" in r.stdout + r.stderr


def test_a_kill_between_manifest_fsync_and_rename_is_repaired_at_the_next_start(
    tmp_path: Path,
) -> None:
    out = tmp_path / "rec"
    _killed_at_manifest_rename(out)
    r = _record("--out", str(out), "--episodes", "1")
    assert r.returncode == 0, r.stderr
    entries = Manifest.load(out).episodes
    assert [e.file for e in entries] == ["episode_000000.mcap", "episode_000001.mcap"]
    assert all(e.outcome == "save" for e in entries)
    assert not list(out.glob(".manifest.json.*"))
