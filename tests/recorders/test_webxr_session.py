"""``record-session --input webxr`` as a process, driven by the Python page client (no browser),
against the probe's repros of issue #14: hostile frame times (item 1) and file-descriptor
exhaustion (item 2). Each run records one episode: A starts it, A saves it."""

from __future__ import annotations

import json
import re
import resource
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rec_helpers import cli, cli_env

from recorders.manifest import Manifest
from recorders.reading import iter_messages
from recorders.webxr import LATENCY_LOG_PREFIX
from recorders.webxr.client import PageClient, frame, hand
from teleop_data import schemas

HOME_R = [0.2, 1.1, -0.35]
HOME_L = [-0.2, 1.1, -0.35]


class Lines:
    """A pipe's lines, read on a thread; ``wait_for(pattern)`` returns the first match."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._cv = threading.Condition()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._cv:
                self.lines.append(line)
                self._cv.notify_all()

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                for line in self.lines:
                    if m := rx.search(line):
                        return m
                left = deadline - time.monotonic()
                assert left > 0, f"no {pattern!r} in:\n" + "".join(self.lines)
                self._cv.wait(left)

    @property
    def text(self) -> str:
        return "".join(self.lines)


class Driver:
    """Sends a frame every 1/60 s (page clock = the monotonic clock, as the client's pongs);
    ``press(button)`` holds a button for a few frames; ``inject(t_ms)`` sends one extra frame
    at page time ``t_ms`` with the next seq."""

    def __init__(self, client: PageClient) -> None:
        self.c = client
        self.buttons: list[str] = []
        self._inject: list[float] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.t_ms = 0.0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, t_ms: float, buttons: list[str]) -> None:
        r = hand(HOME_R, buttons=buttons)
        self.c.send_raw(frame(self.c.seq, t_ms, hand(HOME_L), r))
        self.c.seq += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                self.t_ms = max(self.t_ms + 0.01, time.monotonic() * 1000.0)
                self._send(self.t_ms, self.buttons)
                for t in self._inject:
                    self._send(t, [])
                self._inject.clear()
            time.sleep(1 / 60)

    def press(self, button: str) -> None:
        with self._lock:
            self.buttons = [button]
        time.sleep(0.1)
        with self._lock:
            self.buttons = []

    def inject(self, t_ms: float) -> None:
        with self._lock:
            self._inject.append(t_ms)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2)


def _record(tmp: Path, fd_limit: int | None = None) -> subprocess.Popen:
    cmd = [
        *cli("record_main"),
        "--input", "webxr", "--task", "pick_place", "--episodes", "1",
        "--out", str(tmp / "rec"), "--port", "0", "--cert-dir", str(tmp / "certs"),
        "--status-interval", "1",
    ]  # fmt: skip

    def limit() -> None:
        if fd_limit is not None:
            resource.setrlimit(resource.RLIMIT_NOFILE, (fd_limit, fd_limit))

    return subprocess.Popen(
        cmd,
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=limit,
    )


def _episode(tmp: Path, proc: subprocess.Popen, err: Lines, during=None) -> tuple[int, str]:
    """Connect, press A to start, drive ~1.5 s (calling ``during(driver)`` half-way), press A
    to save; returns the session's exit status and its stderr."""
    try:
        url = err.wait_for(r"open (https://localhost:\d+/)", timeout=120)[1]
        if during is not None and getattr(during, "before_connect", None):
            during.before_connect(url)
        c = PageClient(url, tmp / "certs" / "cert.pem").connect()
        driver = Driver(c)
        try:
            err.wait_for("press A on the right controller to start", timeout=30)
            time.sleep(0.3)
            driver.press("A")
            time.sleep(0.8)
            if during is not None:
                during(driver)
            time.sleep(0.5)
            driver.press("A")
            rc = proc.wait(timeout=60)
        finally:
            driver.stop()
            c.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return rc, err.text


def _assert_saved(folder: Path) -> Path:
    assert not list(folder.glob("*.part")), list(folder.iterdir())
    (entry,) = Manifest.load(folder).episodes
    assert entry.outcome == "save" and (folder / entry.file).is_file()
    return folder / entry.file


def _webxr_counts(path: Path) -> dict:
    lines = [
        m.message.message
        for m in iter_messages(path, topics=[schemas.TOPIC_LOG])
        if m.message.message.startswith(LATENCY_LOG_PREFIX)
    ]
    assert lines
    return json.loads(lines[-1].removeprefix(LATENCY_LOG_PREFIX))["counts"]


def test_far_future_frame_times_are_dropped_and_the_episode_is_saved(tmp_path: Path) -> None:
    """t = 2e13 ms made the writer fail ('Q' format) and left a .part; t = 1e12 ms wedged the
    input (A ignored). Both are dropped and counted; A still saves the episode."""
    proc = _record(tmp_path)
    err = Lines(proc.stderr)
    rc, text = _episode(tmp_path, proc, err, lambda d: (d.inject(2e13), d.inject(1e12)))
    assert rc == 0, text
    path = _assert_saved(tmp_path / "rec")
    counts = _webxr_counts(path)
    assert counts["dropped.time_range"] == 2, counts
    times = [
        m.message.device_time for m in iter_messages(path, topics=[schemas.TOPIC_CONTROLLER_INPUT])
    ]
    assert times and max(times) < 1e7  # the monotonic clock of this machine, s
    assert np.all(np.diff(times) > 0)


def _raise_own_fd_limit(need: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < need:
        pytest.skip(f"this test needs {need} file descriptors; the hard limit is {hard}")
    if soft != resource.RLIM_INFINITY and soft < need:
        resource.setrlimit(resource.RLIMIT_NOFILE, (need, hard))


class IdleConnections:
    """``n`` TCP connections to the server that never send a byte."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.socks: list[socket.socket] = []

    def before_connect(self, url: str) -> None:
        port = int(re.search(r":(\d+)/", url)[1])
        for _ in range(self.n):
            s = socket.socket()
            s.settimeout(5)
            try:
                s.connect(("127.0.0.1", port))
            except OSError:
                s.close()
                continue
            self.socks.append(s)
        time.sleep(0.5)

    def __call__(self, driver) -> None:
        pass

    def close(self) -> None:
        for s in self.socks:
            s.close()


def test_idle_connections_up_to_the_fd_limit_leave_the_recording_alone(tmp_path: Path) -> None:
    """The probe's repro: ~1,000 idle TCP connections under `ulimit -n 1024` left the session no
    descriptors: handshakes timed out, and the saved episode was missing from the manifest.
    (1,024 of them here: with fewer the session's own ~20 descriptors can still fit.)"""
    _raise_own_fd_limit(2048)
    proc = _record(tmp_path, fd_limit=1024)
    err = Lines(proc.stderr)
    idle = IdleConnections(1024)
    try:
        rc, text = _episode(tmp_path, proc, err, idle)
    finally:
        idle.close()
    assert rc == 0, text[-3000:]
    _assert_saved(tmp_path / "rec")
    assert "Too many open files" not in text
    assert text.count("Traceback") == 0, text[-3000:]
    assert 1 <= text.count("refusing connections") <= 3, text[-3000:]


def test_sigterm_while_waiting_for_the_operator_exits_143(tmp_path: Path) -> None:
    """Stopped before the first A press: no episode file, and the exit status says SIGTERM."""
    import os
    import signal

    proc = _record(tmp_path)
    err = Lines(proc.stderr)
    try:
        err.wait_for("press A on the right controller to start", timeout=120)
        os.kill(proc.pid, signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 143, err.text
    assert not list((tmp_path / "rec").glob("episode_*"))
