"""The WebXR e-stop end to end over loopback: ``record-session --robot dds --input webxr`` and
``sim-robot`` as two processes, the page played by the Python page client (no browser). A
thumbstick click ramps the weight to 0, finishes the file and exits 0."""

from __future__ import annotations

import dataclasses
import json
import re
import signal
import subprocess
import threading
import time

import pytest
from dds_processes import spawn, watch_weights

from recorders.webxr.client import PageClient, frame, hand
from teleop_data.loop import ESTOP_BUTTONS
from teleop_data.robot_dds.idl import LowCmd_
from teleop_data.robot_dds.transport import ARM_SDK_TOPIC, Inbox, participant

HOME_R, HOME_L = [0.2, 1.1, -0.35], [-0.2, 1.1, -0.35]


class _Lines:
    """A pipe's lines, read on a thread."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(stream), daemon=True).start()

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.lines):
                if m := re.search(pattern, line):
                    return m
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} in:\n" + "".join(self.lines))


class _Page:
    """Sends a frame every 1/60 s with the buttons in ``right`` held (page clock = monotonic)."""

    def __init__(self, client: PageClient) -> None:
        self.c, self.right, self._stop = client, [], threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r = hand(HOME_R, buttons=list(self.right))
            self.c.send_raw(frame(self.c.seq, time.monotonic() * 1e3, hand(HOME_L), r))
            self.c.seq += 1
            time.sleep(1 / 60)

    def press(self, button: str) -> float:
        """Hold ``button`` for 0.1 s; returns when it was first sent (monotonic s)."""
        t = time.monotonic()
        self.right = [button]
        time.sleep(0.1)
        self.right = []
        return t

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2)


@pytest.mark.slow  # two processes and a certificate (~10 s)
def test_a_thumbstick_click_ramps_the_arms_out_and_exits_cleanly(tmp_path, dds) -> None:
    assert "right_thumbstick" in ESTOP_BUTTONS and "left_thumbstick" in ESTOP_BUTTONS
    robot = spawn("teleop_data.cli.sim_robot", "--interface", "lo", "--domain", str(dds.domain))
    out = tmp_path / "rec"
    rec = spawn(
        "recorders.cli", "--robot", "dds", "--interface", "lo", "--domain", str(dds.domain),
        "--input", "webxr", "--port", "0", "--cert-dir", str(tmp_path / "certs"),
        "--task", "pick_place", "--out", str(out), "--episodes", "3",
    )  # fmt: skip
    err = _Lines(rec.stderr)
    inbox = Inbox(participant(dds), ARM_SDK_TOPIC, LowCmd_)
    page = None
    try:
        url = err.wait_for(r"open (https://localhost:\d+/)", timeout=120)[1]
        client = PageClient(url, tmp_path / "certs" / "cert.pem").connect()
        page = _Page(client)
        err.wait_for("press A on the right controller to start", timeout=30)
        time.sleep(0.3)
        page.press("A")
        ramp = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 1.0, timeout_s=30)
        assert ramp and ramp[-1][1] == 1.0, (ramp[-3:], "".join(err.lines)[-2000:])
        t_press = page.press("thumbstick")
        after = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 0.0, timeout_s=5)
        assert after and after[-1][1] == 0.0, after[-3:]
        # bound: the frame's way in + one tick + the 0.4 s ramp; +0.4 s slack on a busy machine
        assert after[-1][0] - t_press < 0.9, after[-1][0] - t_press
        weights = [w for _, w in after]
        assert weights == sorted(weights, reverse=True)  # falls monotonically
        assert rec.wait(timeout=30) == 0, "".join(err.lines)[-2000:]
        assert "stopped by e-stop (right_thumbstick)" in rec.stdout.read()
        (entry,) = json.loads((out / "manifest.json").read_text())["episodes"]  # no 2nd episode
        assert entry["outcome"] == "interrupted", entry
        assert robot.poll() is None  # the sim robot still serves
    finally:
        if page is not None:
            page.stop()
        inbox.close()
        for p in (rec, robot):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()


class _ClicksThumbstick:
    """The scripted operator, with the left thumbstick held from control time ``at_s`` on."""

    def __init__(self, inner, at_s: float) -> None:
        self.inner, self.at_s = inner, at_s

    def reset(self, scene, rng) -> None:
        self.inner.reset(scene, rng)

    def poll(self, t, scene):
        frames = self.inner.poll(t, scene)
        if t < self.at_s:
            return frames
        return [
            dataclasses.replace(f, left=dataclasses.replace(f.left, buttons={"thumbstick"}))
            for f in frames
        ]


def test_a_thumbstick_click_ends_the_loops_episode_at_that_tick() -> None:
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop
    from teleop_data.operators import make_operator
    from teleop_data.sim import TeleopSim

    source = _ClicksThumbstick(make_operator("pick_place"), at_s=0.5)
    loop = TeleopLoop(TeleopSim("pick_place"), make_controller("ik"), source)
    loop.reset(0)
    ticks = 0
    while not loop.done and ticks < 100:
        loop.tick()
        ticks += 1
    assert loop.status.estop == "left_thumbstick" and loop.status.outcome is None
    assert ticks == 26  # ticks 0..25: the first with t ≥ 0.5 s (t = 0.50) ends it
