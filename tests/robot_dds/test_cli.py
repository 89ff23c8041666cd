"""``sim-robot`` and ``record-session --robot dds`` as commands: argument errors, and the
e-stop end to end (two processes over loopback DDS, watched from this one)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dds_processes import spawn, watch_weights

from recorders.cli import record_main
from teleop_data.cli.sim_robot import main as sim_robot_main
from teleop_data.robot_dds.idl import LowCmd_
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


def test_sigterm_ramps_the_arms_out_and_exits_cleanly(tmp_path, dds) -> None:
    robot = spawn("teleop_data.cli.sim_robot", "--interface", "lo", "--domain", str(dds.domain))
    out = tmp_path / "rec"
    rec = spawn(
        "recorders.cli", "--robot", "dds", "--interface", "lo", "--domain", str(dds.domain),
        "--task", "pick_place", "--out", str(out), "--status-interval", "0.5",
    )  # fmt: skip
    inbox = Inbox(participant(dds), ARM_SDK_TOPIC, LowCmd_)
    try:
        ramp = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 1.0, timeout_s=60)
        assert ramp and ramp[-1][1] == 1.0, (ramp[-3:], rec.poll(), robot.poll())
        t_sig = time.monotonic()
        rec.send_signal(signal.SIGTERM)
        after = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 0.0, timeout_s=5)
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


def _reached(p: subprocess.Popen, at_least: float, timeout_s: float = 60.0) -> float:
    """Read status lines until the session's time (a robot session: wall-clock paced) reaches
    ``at_least`` s; then freeze its process group and return the last time it had written."""
    t_re = re.compile(rb"t=\s*([0-9.]+) s")
    end = time.monotonic() + timeout_s
    for line in p.stderr:
        m = t_re.search(line)
        if m and float(m.group(1)) >= at_least:
            break
        assert time.monotonic() < end, "the session did not get there in time"
    os.killpg(p.pid, signal.SIGSTOP)
    os.set_blocking(p.stderr.fileno(), False)
    try:
        rest = os.read(p.stderr.fileno(), 1 << 22)
    except BlockingIOError:
        rest = b""
    return max([float(m.group(1)) for m in t_re.finditer(rest)] + [float(m.group(1))])


@pytest.mark.slow  # two processes start (~8 s)
def test_kill_9_of_a_robot_session_loses_at_most_about_a_second(tmp_path, dds) -> None:
    from recorders.cli import recover_main
    from recorders.reading import iter_messages
    from teleop_data.schemas import TOPIC_TICK

    robot = spawn("teleop_data.cli.sim_robot", "--interface", "lo", "--domain", str(dds.domain))
    out = tmp_path / "rec"
    rec = subprocess.Popen(
        [sys.executable, "-m", "recorders.cli", "--robot", "dds", "--interface", "lo",
         "--domain", str(dds.domain), "--out", str(out), "--status-interval", "0"],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the writer process is in it too
    )  # fmt: skip
    try:
        reached = _reached(rec, 3.0)
        os.killpg(rec.pid, signal.SIGKILL)  # the session and its writer, mid-write
        rec.wait(timeout=30)
        assert recover_main([str(out)]) == 0
        ticks = [m.message for m in iter_messages(out / "episode_000000.mcap", [TOPIC_TICK])]
        last_end = ticks[-1].sim_time + 0.02
        assert reached - last_end <= 1.1, f"lost {reached - last_end:.2f} s of {reached:.2f} s"
        assert len(ticks[-1].link) == 5  # the link channel survives the recovery
        assert robot.poll() is None  # the sim robot still serves
    finally:
        for p in (rec, robot):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()


@pytest.mark.slow  # two processes start (~8 s)
def test_killing_the_sim_robot_trips_the_watchdog_and_the_session_carries_on(tmp_path, dds) -> None:
    from recorders.reading import iter_messages
    from teleop_data.schemas import TOPIC_TICK

    robot = spawn("teleop_data.cli.sim_robot", "--interface", "lo", "--domain", str(dds.domain))
    out = tmp_path / "rec"
    rec = spawn(
        "recorders.cli", "--robot", "dds", "--interface", "lo", "--domain", str(dds.domain),
        "--out", str(out), "--status-interval", "5",
    )  # fmt: skip
    inbox = Inbox(participant(dds), ARM_SDK_TOPIC, LowCmd_)
    try:
        ramp = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 1.0, timeout_s=60)
        assert ramp and ramp[-1][1] == 1.0
        robot.kill()  # kill -9: rt/lowstate stops
        robot.wait(timeout=10)
        after = watch_weights(inbox, lambda s: bool(s) and s[-1][1] == 0.0, timeout_s=5)
        assert after and after[-1][1] == 0.0  # the watchdog ramped the arms out
        time.sleep(0.5)
        assert rec.poll() is None  # the loop carries on (holding, weight 0)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=30) == 143, rec.stderr.read()[-2000:]
    finally:
        inbox.close()
        for p in (rec, robot):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    ticks = [m.message for m in iter_messages(out / "episode_000000.mcap", [TOPIC_TICK])]
    ages = [t.link[0] for t in ticks]
    assert min(ages) < 0.05 and ages[-1] > 0.5  # fresh while served, stale after the kill
    assert ticks[-1].link[3] == 0.0  # weight 0 at the end
