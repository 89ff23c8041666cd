"""The DDS end-to-end tests' two helpers: the project's commands as child processes, and the
weights a third participant sees on ``rt/arm_sdk`` (tests/robot_dds/test_cli.py,
test_webxr_estop.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from teleop_data.robot_dds.codec import decode_command
from teleop_data.robot_dds.joints import WEIGHT_SLOT
from teleop_data.robot_dds.transport import Inbox

REPO = Path(__file__).resolve().parents[2]


def spawn(module: str, *args: str) -> subprocess.Popen:
    """``python -m module args`` from the repository root, pipes for stdout and stderr."""
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def watch_weights(inbox: Inbox, until, timeout_s: float) -> list[tuple[float, float]]:
    """(arrival s, weight) of each new rt/arm_sdk command until ``until(samples)``."""
    seen, out, end = None, [], time.monotonic() + timeout_s
    while time.monotonic() < end and not until(out):
        got = inbox.latest()
        if got is not None and got is not seen:
            seen = got
            out.append((got.arrived, float(decode_command(got.raw)[0].q[WEIGHT_SLOT])))
        time.sleep(0.002)
    return out
