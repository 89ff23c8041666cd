"""End to end: ``record-session --input webxr`` with the real page in headless Chromium.

Debian's ``chromium`` is driven through its executable path by ``playwright-core`` (nothing
downloads a browser), with Meta's IWER emulating a Quest 3 (``tests/webxr/e2e.mjs``). The page
enters VR, the emulated operator presses A, engages the right grip, moves the right controller
10 cm forward, releases and presses A again. The episode's MCAP must show that the simulated right
palm followed the controller within 1 cm and that the controller stream was recorded.

Set-up (CI does it): ``apt-get install chromium``; ``cd tests/webxr && npm ci``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rec_helpers import REPO, cli, cli_env

from recorders.manifest import Manifest
from recorders.reading import iter_messages, read_metadata
from recorders.webxr import LATENCY_LOG_PREFIX
from teleop_data import schemas
from teleop_data.transforms import yup_to_zup_position

HARNESS = REPO / "tests" / "webxr"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
MOVE = np.array([0.10, 0.0, 0.0])  # the driver moves the controller 10 cm along WebXR -z


def _missing() -> list[str]:
    out = []
    if not Path(CHROMIUM).exists():
        out.append(f"{CHROMIUM} (apt-get install chromium)")
    if shutil.which("node") is None:
        out.append("node (apt-get install nodejs npm)")
    for pkg in ("iwer", "playwright-core"):
        if not (HARNESS / "node_modules" / pkg / "package.json").is_file():
            out.append(f"tests/webxr/node_modules/{pkg} (cd tests/webxr && npm ci)")
    return out


@pytest.fixture(scope="module")
def harness() -> None:
    missing = _missing()
    if missing:
        msg = "the WebXR browser harness needs: " + "; ".join(missing)
        if os.environ.get("CI"):
            pytest.fail(msg + " (.ci/run installs them)")
        pytest.skip(msg)


class Lines:
    """Collects a pipe's lines on a thread; ``wait_for(pattern)`` returns the first match."""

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


@pytest.fixture(scope="module")
def e2e_run(harness, tmp_path_factory):
    """One real session driven by the emulated Quest 3; returns (folder, driver result, log)."""
    tmp = tmp_path_factory.mktemp("webxr_e2e")
    cmd = [
        *cli("record_main"),
        "--input", "webxr", "--task", "pick_place", "--episodes", "1",
        "--controller", "ik_gravity",  # plain IK+PD sags ~1.5 cm under gravity: its own error
        "--out", str(tmp / "rec"), "--port", "0", "--cert-dir", str(tmp / "certs"),
        "--status-interval", "1",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    err = Lines(proc.stderr)
    out = Lines(proc.stdout)
    try:
        url = err.wait_for(r"open (https://localhost:\d+/)", timeout=120)[1]
        result_path = tmp / "driver.json"
        driver = subprocess.run(
            ["node", str(HARNESS / "e2e.mjs"), url, str(result_path)],
            cwd=HARNESS,
            capture_output=True,
            text=True,
            timeout=180,
        )
        result = json.loads(result_path.read_text()) if result_path.exists() else {}
        assert driver.returncode == 0 and result.get("ok"), (
            driver.stdout + driver.stderr + "\n--- record-session:\n" + err.text
        )
        rc = proc.wait(timeout=120)
        assert rc == 0, err.text
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return tmp / "rec", result, err.text + out.text


def _messages(path: Path, topic: str) -> list:
    return [m.message for m in iter_messages(path, topics=[topic])]


@pytest.mark.slow
def test_the_episode_was_recorded_and_saved(e2e_run) -> None:
    folder, result, log = e2e_run
    (entry,) = Manifest.load(folder).episodes
    assert entry.input == "webxr" and entry.outcome == "save", log
    meta = read_metadata(folder / entry.file)
    assert json.loads(meta[schemas.METADATA_EPISODE]["input_config"])["token_required"] is False
    assert meta[schemas.METADATA_EPISODE]["realtime"] == "True"
    assert "1 episode(s)" in log and "(1 saved)" in log
    page = result["page"]
    assert re.search(r"(ended|last episode) saved$", page["episodeText"]), page["episodeText"]
    assert re.search(r"frame→server \d+\.\d ms .* round trip \d+\.\d ms", page["latencyText"])


@pytest.mark.slow
def test_the_palm_followed_the_controller_within_1_cm(e2e_run) -> None:
    folder, _, _ = e2e_run
    path = folder / "episode_000000.mcap"
    frames = _messages(path, schemas.TOPIC_CONTROLLER_INPUT)
    engaged_frames = [f for f in frames if f.right.grip >= 0.6 and f.right.tracked]
    first, last = engaged_frames[0], engaged_frames[-1]
    p = lambda f: np.array([f.right.position.x, f.right.position.y, f.right.position.z])  # noqa: E731
    controller = yup_to_zup_position(p(last) - p(first))  # robot frame
    np.testing.assert_allclose(controller, MOVE, atol=0.002)
    ticks = _messages(path, schemas.TOPIC_TICK)
    engaged = np.array([t.engaged[1] for t in ticks])
    i0 = int(np.argmax(engaged))
    i1 = len(engaged) - 1 - int(np.argmax(engaged[::-1]))
    assert engaged[i0] and i1 - i0 > 75  # engaged through the move and the 1.5 s hold
    hand = lambda t: np.array([t.hand[1].position.x, t.hand[1].position.y, t.hand[1].position.z])  # noqa: E731
    palm = hand(ticks[i1]) - hand(ticks[i0])  # true palm poses, torso frame
    assert np.linalg.norm(palm - controller) < 0.01, (palm, controller)
    assert np.linalg.norm(palm) == pytest.approx(0.10, abs=0.01)


@pytest.mark.slow
def test_the_controller_stream_and_latency_are_in_the_mcap(e2e_run) -> None:
    folder, result, _ = e2e_run
    path = folder / "episode_000000.mcap"
    frames = _messages(path, schemas.TOPIC_CONTROLLER_INPUT)
    assert len(frames) > 100
    seqs = [f.seq for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    times = [f.device_time for f in frames]
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))
    assert sum(f.right.tracked for f in frames) > 0.9 * len(frames)
    assert len(_messages(path, schemas.TOPIC_VR_CONTROLLER[1])) == len(frames)
    lines = [
        m.message
        for m in _messages(path, schemas.TOPIC_LOG)
        if m.message.startswith(LATENCY_LOG_PREFIX)
    ]
    assert lines, "no latency lines in /log"
    driving = [m.message for m in _messages(path, schemas.TOPIC_LOG) if "driving" in m.message]
    assert driving and "immersive-vr" in driving[-1], driving
    summaries = [json.loads(s.removeprefix(LATENCY_LOG_PREFIX)) for s in lines]
    measured = [s for s in summaries if s["frames"] and s["frame_to_receipt_ms"]]
    # A summary of a few frames (the line at the episode's end) may fall between two pings:
    # the periodic ones (50 frames) each carry a round trip.
    assert measured and all(s["rtt_ms"] for s in measured if s["frames"] >= 20)
    assert any(s["rtt_ms"] for s in measured)
    assert all(s["counts"].get("dropped.schema", 0) == 0 for s in summaries)


@pytest.mark.slow
def test_haptics_reached_the_emulated_controller(e2e_run) -> None:
    _, result, _ = e2e_run
    assert result["page"]["haptics"]["engage"] >= 1
    pulse = result["last_pulse"]
    assert pulse is not None and pulse["value"] > 0 and pulse["duration"] > 0


@pytest.mark.slow
def test_without_webxr_the_page_offers_the_virtual_controller(harness, tmp_path) -> None:
    """A browser without navigator.xr: the page says so, and its mouse-and-keys controller
    sends the same frames (here straight to a WebXRInput, no session)."""
    from recorders.webxr import WebXRConfig, WebXRInput

    cfg = WebXRConfig(port=0, cert_dir=tmp_path / "certs", wait_for_start=False)
    frames: list = []
    out = tmp_path / "virtual.json"
    with WebXRInput(cfg, message=lambda s: None) as src:
        stop = threading.Event()

        def pump() -> None:
            while not stop.is_set():
                frames.extend(src.poll(0.0, None))
                time.sleep(0.01)

        th = threading.Thread(target=pump, daemon=True)
        th.start()
        try:
            driver = subprocess.run(
                ["node", str(HARNESS / "virtual.mjs"), src.urls[-1], str(out)],
                cwd=HARNESS,
                capture_output=True,
                text=True,
                timeout=120,
            )
        finally:
            stop.set()
            th.join()
        counts = src.counts()
    result = json.loads(out.read_text())
    assert driver.returncode == 0 and result["ok"], driver.stdout + driver.stderr
    assert "no WebXR" in result["support_text"] and "virtual controller" in result["support_text"]
    assert counts.get("frames", 0) > 50 and src.dropped() == 0
    real = [f for f in frames if f.right.tracked]
    gripped = [f for f in real if f.right.grip == 1.0]
    assert gripped and real[-1].right.grip == 0.0
    moved = gripped[-1].right.position - gripped[0].right.position  # WebXR: x right, y up
    np.testing.assert_allclose(moved, [0.10, 0.05, -0.01], atol=0.003)
    assert any("A" in f.right.buttons for f in real)
    assert not any(f.left.grip for f in real)
