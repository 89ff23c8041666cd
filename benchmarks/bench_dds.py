"""A robot over DDS against the DDS sim robot on loopback: command latency and IK tracking.

The sim robot runs in its own process (as a robot would), serving rt/lowstate at 500 Hz; the
teleop loop (scripted operator, clutch, safety, ``ik``, the command guard) runs in this one,
paced to 50 Hz. Latency has two parts, measured on each side of the wire:

- publish: the safe command handed to the robot (``controller.sync``, as in bench_webxr) to
  the ``rt/arm_sdk`` write (guard, encode, CRC), monotonic clock;
- wire + apply: the write (DDS source timestamp) to the sim robot applying the command in its
  500 Hz loop (so up to one 2 ms period of waiting), wall clock of the same machine.

Tracking: the mean palm tracking error (cm, engaged ticks, teleop_data.metrics) of ``ik`` over
DDS against ``ik`` in process, same tasks and seeds, the DDS episode capped at --max-seconds and
the in-process one at the same number of ticks. Over DDS the grippers are not commanded
(arm_sdk carries arms only) and the twin's objects do not move, so the operator's path differs
after a grasp; the error compares the arms' following of the same kind of motion.

    python benchmarks/bench_dds.py --seconds 20 --episodes 2 --max-seconds 20
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, write_section  # noqa: E402
from teleop_data.metrics import EpisodeTrace, episode_metrics
from teleop_data.operators import make_operator
from teleop_data.sim import TeleopSim

TASKS = ("pick_place", "door", "bimanual_insert")


def serve(task: str, domain: int, conn) -> None:
    """The sim robot process: serve until told, send back the wire+apply latencies (s), its
    steps and the seconds it served."""
    from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig
    from teleop_data.robot_dds.transport import DdsConfig

    robot = SimRobot(SimRobotConfig(task=task, dds=DdsConfig(domain, "lo")))
    conn.send("ready")
    t0 = time.monotonic()
    while not conn.poll():
        robot.run(0.5)
    conn.send((list(robot.latencies_s), robot.steps, time.monotonic() - t0))
    robot.close()


class TimedController:
    """Wraps a controller and notes when each tick's safe command goes to the robot."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.t_sync = inner, inner.name, 0.0

    def reset(self, q) -> None:
        self.inner.reset(q)

    def act(self, obs, active):
        return self.inner.act(obs, active)

    def sync(self, q_command) -> None:
        self.t_sync = time.monotonic()
        self.inner.sync(q_command)


def start_robot(task: str, domain: int):
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=serve, args=(task, domain, child), daemon=True)
    p.start()
    assert parent.recv() == "ready"
    return p, parent


def dds_episode(task: str, seed: int, domain: int, max_ticks: int, publish: list | None):
    """One DDS episode against a fresh sim robot process: (metrics, wire latencies s, steps)."""
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop
    from teleop_data.robot_dds.backend import DdsRobot
    from teleop_data.robot_dds.transport import DdsConfig

    proc, conn = start_robot(task, domain)
    sim = DdsRobot(task, dds=DdsConfig(domain, "lo"))
    ctl = TimedController(make_controller("ik"))
    if publish is not None:
        write = sim._writer.write

        def timed_write(raw: bytes) -> None:
            write(raw)
            if sim.guard.phase in ("ramp_in", "active"):  # a tick's command, not the release
                publish.append(time.monotonic() - ctl.t_sync)

        sim._writer.write = timed_write
    loop = TeleopLoop(sim, ctl, make_operator(task))
    recs = run_ticks(loop, seed, max_ticks)
    sim.close()
    conn.send("stop")
    lat, steps, served_s = conn.recv()
    proc.join(timeout=30)
    return tracking(recs), lat, steps / served_s, len(recs)


def run_ticks(loop, seed: int, max_ticks: int) -> list:
    loop.reset(seed)
    recs = []
    while not loop.done and len(recs) < max_ticks:
        recs.append(loop.tick())
    return recs


def joint_error(recs: list) -> float:
    """Mean |q_command − q| (rad) over the ticks and joints: how well the arms follow the
    joint command, whatever the operator and the IK asked."""
    return float(np.mean([np.abs(r.q_command - r.q) for r in recs]))


def tracking(recs: list) -> tuple[float, float]:
    """Mean palm tracking error (cm) over the engaged ticks, and :func:`joint_error`."""
    trace = EpisodeTrace(
        dt=0.02,
        q=[r.q for r in recs],
        qd=[r.qd for r in recs],
        tau=[r.tau for r in recs],
        target_pos=[r.target_pos for r in recs],
        target_quat=[r.target_quat for r in recs],
        hand_pos=[r.hand_pos for r in recs],
        hand_quat=[r.hand_quat for r in recs],
        engaged=[r.engaged for r in recs],
        success=False,
    )
    return episode_metrics(trace)["tracking_error_cm"], joint_error(recs)


def sim_episode(task: str, seed: int, max_ticks: int) -> tuple[float, float]:
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop

    loop = TeleopLoop(TeleopSim(task), make_controller("ik"), make_operator(task))
    return tracking(run_ticks(loop, seed, max_ticks))


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a) * 1e3, q))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--max-seconds", type=float, default=20.0)
    p.add_argument("--domain", type=int, default=42)
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()
    max_ticks = int(args.max_seconds / 0.02)
    publish: list[float] = []
    wire: list[float] = []
    rows = []
    for task in TASKS:
        for seed in range(args.episodes):
            e_dds, lat, steps, n = dds_episode(task, seed, args.domain, max_ticks, publish)
            wire += lat
            e_sim = sim_episode(task, seed, n)
            rows.append((task, seed, n, e_sim, e_dds, steps))
            print(task, seed, n, f"sim {e_sim}, dds {e_dds}, {steps:.0f} steps/s")
    body = report(args, rows, publish, wire)
    print(body)
    if not args.no_write:
        write_section("dds", body)


def report(args, rows, publish, wire) -> str:
    lines = [
        "## Robot over DDS: command latency and IK tracking (`benchmarks/bench_dds.py`)",
        "",
        f"Machine: {machine()}. Command: `python benchmarks/bench_dds.py --episodes "
        f"{args.episodes} --max-seconds {args.max_seconds:g}`. Loopback, the sim robot in its "
        "own process at 500 Hz, the loop at 50 Hz; a shared 2-core machine (training runs "
        "beside it), so these are upper bounds.",
        "",
        "| latency part | commands | median ms | p99 ms | max ms |",
        "|---|---|---|---|---|",
    ]
    for name, a in (("publish (sync → write)", publish), ("wire + apply (write → applied)", wire)):
        lines.append(
            f"| {name} | {len(a)} | {pct(a, 50):.3f} | {pct(a, 99):.3f} | {pct(a, 100):.3f} |"
        )
    lines += [
        "",
        "End to end (controller output → applied) is bounded by the sum: median "
        f"≤ {pct(publish, 50) + pct(wire, 50):.2f} ms, p99 ≤ {pct(publish, 99) + pct(wire, 99):.2f}"
        " ms (targets: 2 ms, 5 ms).",
        "",
        "Palm tracking (cm, target vs palm, engaged ticks) and joint tracking (mrad, mean "
        "|q_command − q|), `ik` in process vs over DDS:",
        "",
        "| task | seed | ticks | palm in process | palm over DDS | ratio | joint in process | "
        "joint over DDS | ratio | robot steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, seed, n, (p_sim, j_sim), (p_dds, j_dds), rate in rows:
        lines.append(
            f"| {task} | {seed} | {n} | {p_sim:.2f} | {p_dds:.2f} | {p_dds / p_sim:.2f} | "
            f"{1e3 * j_sim:.1f} | {1e3 * j_dds:.1f} | {j_dds / j_sim:.2f} | ~{rate:.0f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
