"""``sim-robot`` and ``record-session --robot dds`` as commands: argument errors, and the
e-stop end to end (two processes over loopback DDS, watched from this one)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from recorders.cli import record_main
from teleop_data.cli.sim_robot import main as sim_robot_main
from teleop_data.robot_dds.codec import decode_command
from teleop_data.robot_dds.idl import LowCmd_
from teleop_data.robot_dds.joints import WEIGHT_SLOT
from teleop_data.robot_dds.transport import ARM_SDK_TOPIC, Inbox, participant

REPO = Path(__file__).resolve().parents[2]


def test_dds_flags_need_robot_dds(tmp_path, capsys) -> None:
    assert record_main(["--interface", "lo", "--out", str(tmp_path / "r")]) == 2
    assert "add --robot dds" in capsys.readouterr().err


def test_simulated_forces_are_refused_on_a_robot(tmp_path, capsys) -> None:
    argv = ["--robot", "dds", "--interface", "lo", "--force", "20", "--out", str(tmp_path)]
    assert record_main(argv) == 2
    assert "leave --force at 0 with --robot dds" in capsys.readouterr().err


def test_sim_robot_rejects_a_bad_interface(capsys) -> None:
    assert sim_robot_main(["--interface", "<lo>", "--duration", "1"]) == 2
    assert "DdsConfig.interface must be an interface name or address" in capsys.readouterr().err


def _spawn(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _watch_weights(inbox: Inbox, until, timeout_s: float) -> list[tuple[float, float]]:
    """(arrival s, weight) of each new rt/arm_sdk command until ``until(samples)``."""
    seen, out, end = None, [], time.monotonic() + timeout_s
    while time.monotonic() < end and not until(out):
        got = inbox.latest()
        if got is not None and got is not seen:
            seen = got
            out.append((got.arrived, float(decode_command(got.raw)[0].q[WEIGHT_SLOT])))
        time.sleep(0.002)
    return out


def test_sigterm_ramps_the_arms_out_and_exits_cleanly(tmp_path, dds) -> None:
    robot = _spawn("teleop_data.cli.sim_robot", "--interface", "lo", "--domain", str(dds.domain))
    out = tmp_path / "rec"
    rec = _spawn(
        "recorders.cli", "--robot", "dds", "--interface", "lo", "--domain", str(dds.domain),
        "--task", "pick_place", "--out", str(out), "--status-interval", "0.5",
    )  # fmt: skip
    inbox = Inbox(participant(dds), ARM_SDK_TOPIC, LowCmd_)
    try:
        ramp = _watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 1.0, timeout_s=60)
        assert ramp and ramp[-1][1] == 1.0, (ramp[-3:], rec.poll(), robot.poll())
        t_sig = time.monotonic()
        rec.send_signal(signal.SIGTERM)
        after = _watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 0.0, timeout_s=5)
        assert after and after[-1][1] == 0.0, after[-3:]
        # bound: one tick to see the stop + 0.4 s ramp; 0.5 s is the target, +0.3 s slack here
        assert after[-1][0] - t_sig < 0.8, after[-1][0] - t_sig
        weights = [w for _, w in after]
        assert weights == sorted(weights, reverse=True)  # falls monotonically
        assert rec.wait(timeout=30) == 143, rec.stderr.read()[-2000:]
        entry = json.loads((out / "manifest.json").read_text())["episodes"][0]
        assert entry["outcome"] == "interrupted"
        assert robot.poll() is None  # the sim robot still serves
    finally:
        inbox.close()
        for p in (rec, robot):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    assert robot.returncode == 0


@pytest.mark.parametrize("argv", [["--rate", "10"], ["--task", "nope"]])
def test_sim_robot_argument_errors_exit_2(argv, capsys) -> None:
    assert sim_robot_main([*argv, "--interface", "lo", "--duration", "1"]) == 2
    assert "sim-robot: error:" in capsys.readouterr().err
