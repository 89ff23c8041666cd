"""A robot over DDS against the DDS sim robot on loopback: command latency and IK tracking.

The sim robot runs in its own process (as a robot would), serving rt/lowstate at 500 Hz; the
teleop loop (scripted operator, clutch, safety, ``ik``, the command guard) runs in this one,
paced to 50 Hz. End-to-end latency is measured directly on one clock (the machine's wall
clock, both processes on it): each tick's command carries, as its DDS source timestamp, the
moment the loop handed the safe controller output to the robot (``controller.sync``, as in
bench_webxr); the sim robot notes when it put the command in force (taken on arrival, decoded,
CRC-checked) and when its first physics step with it began (up to one 2 ms period later). The
publish part (sync → ``rt/arm_sdk`` write: guard, encode, CRC) is shown too (monotonic clock).

Tracking: the mean palm tracking error (cm, engaged ticks, teleop_data.metrics) of ``ik`` over
DDS against ``ik`` in process, same tasks and seeds, the DDS episode capped at --max-seconds and
the in-process one at the same number of ticks. The sim robot lays out the task with the
episode's seed and simulates the whole scene; the twin mirrors its objects over the sim-only
``sim/scene`` and commands its grippers on ``sim/grippers`` (docs/robot.md).

    python benchmarks/bench_dds.py --episodes 10 --max-seconds 20    # writes docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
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


def serve(task: str, seed: int, domain: int, conn) -> None:
    """The sim robot process (``task`` laid out with ``seed``): serve until told, send back
    each applied command's (source, in force, first stepped) Unix ns, its steps and the
    seconds it served."""
    from teleop_data.robot_dds.sim_robot import SimRobot, SimRobotConfig
    from teleop_data.robot_dds.transport import DdsConfig

    robot = SimRobot(SimRobotConfig(task=task, seed=seed, dds=DdsConfig(domain, "lo")))
    conn.send("ready")
    t0 = time.monotonic()
    while not conn.poll():
        robot.run(0.5)
    times = [(c.source_ns, c.in_force_ns, c.stepped_ns) for c in robot.applied]
    conn.send((times, robot.steps, time.monotonic() - t0))
    robot.close()


class TimedController:
    """Wraps a controller and notes when each tick's safe command goes to the robot."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.t_sync, self.t_sync_ns = inner, inner.name, 0.0, 0

    def reset(self, q) -> None:
        self.inner.reset(q)

    def act(self, obs, active):
        return self.inner.act(obs, active)

    def sync(self, q_command) -> None:
        self.t_sync, self.t_sync_ns = time.monotonic(), time.time_ns()
        self.inner.sync(q_command)


def start_robot(task: str, seed: int, domain: int):
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=serve, args=(task, seed, domain, child), daemon=True)
    p.start()
    assert parent.recv() == "ready"
    return p, parent


def dds_episode(task: str, seed: int, domain: int, max_ticks: int, publish: list):
    """One DDS episode against a fresh sim robot process: (tracking, [(in force, stepped)
    end-to-end latency s of each tick's command], (robot steps/s, share of states missed,
    watchdog trips), ticks)."""
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop
    from teleop_data.robot_dds.backend import DdsRobot
    from teleop_data.robot_dds.transport import DdsConfig

    proc, conn = start_robot(task, seed, domain)
    sim = DdsRobot(task, dds=DdsConfig(domain, "lo"))
    ctl = TimedController(make_controller("ik"))
    write, ticks_sent = sim._writer.write, set()

    def timed_write(raw: bytes) -> None:
        if sim.guard.phase in ("ramp_in", "active"):  # a tick's command, not the release
            write(raw, source_ns=ctl.t_sync_ns)
            publish.append(time.monotonic() - ctl.t_sync)
            ticks_sent.add(ctl.t_sync_ns)
        else:
            write(raw)

    sim._writer.write = timed_write
    loop = TeleopLoop(sim, ctl, make_operator(task))
    recs = run_ticks(loop, seed, max_ticks)
    sim.close()
    conn.send("stop")
    times, steps, served_s = conn.recv()
    proc.join(timeout=30)
    lat = [((f - s) * 1e-9, (st - s) * 1e-9 if st else np.nan)
           for s, f, st in times if s in ticks_sent]  # fmt: skip
    st = sim.stats
    link = (steps / served_s, st.drops / max(1, st.drops + st.states), st.trips)
    return tracking(recs), lat, link, len(recs)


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
    a = np.asarray(a, dtype=float)
    return float(np.percentile(a[np.isfinite(a)] * 1e3, q))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--max-seconds", type=float, default=20.0)
    p.add_argument("--domain", type=int, default=42)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--no-write", action="store_true", help="print only (default: write the "
                   "table between the dds markers of docs/benchmarks.md)")  # fmt: skip
    args = p.parse_args()
    args.load = load()
    max_ticks = int(args.max_seconds / 0.02)
    publish: list[float] = []
    wire: list[tuple[float, float]] = []
    rows = []
    for task in args.tasks:
        for seed in range(args.first_seed, args.first_seed + args.episodes):
            e_dds, lat, link, n = dds_episode(task, seed, args.domain, max_ticks, publish)
            wire += lat
            e_sim = sim_episode(task, seed, n)
            rows.append((task, seed, n, e_sim, e_dds, link))
            print(task, seed, n, f"sim {e_sim}, dds {e_dds}, link {link}", flush=True)
    body = report(args, rows, publish, wire)
    print(body)
    if not args.no_write:
        write_section("dds", body)


def load() -> str:
    """The 1, 5 and 15 min load averages."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def report(args, rows, publish, wire) -> str:
    lines = [
        "## Robot over DDS: command latency and IK tracking (`benchmarks/bench_dds.py`)",
        "",
        f"Machine: {machine()}. Command: `python benchmarks/bench_dds.py --episodes "
        f"{args.episodes} --max-seconds {args.max_seconds:g}`. Loopback, the sim robot in its "
        "own process at 500 Hz, the loop at 50 Hz; on a shared machine the load below says "
        "what else ran (latency tails and watchdog trips grow with it).",
        "",
        f"Load: load average (1, 5, 15 min) {args.load} at the start.",
        "",
        "| latency (one clock) | commands | median ms | p99 ms | max ms |",
        "|---|---|---|---|---|",
    ]
    w = np.array(wire, dtype=float).reshape(-1, 2)
    parts = (
        ("end to end: controller output → in force in the sim robot", w[:, 0]),
        ("end to end: controller output → its first physics step", w[:, 1]),
        ("of it, publish (controller output → rt/arm_sdk write)", publish),
    )
    for name, a in parts:
        n = int(np.isfinite(np.asarray(a, dtype=float)).sum())
        lines.append(f"| {name} | {n} | {pct(a, 50):.3f} | {pct(a, 99):.3f} | {pct(a, 100):.3f} |")
    lines += [
        "",
        "Targets: median ≤ 2 ms, p99 ≤ 5 ms (controller output → the sim robot applying it).",
        "",
        "Palm tracking (cm, target vs palm, engaged ticks) and joint tracking (mrad, mean "
        "|q_command − q|), `ik` in process vs over DDS:",
        "",
        "| task | seed | ticks | palm in process | palm over DDS | ratio | joint in process | "
        "joint over DDS | ratio | robot steps/s | states missed | watchdog trips |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, seed, n, (p_sim, j_sim), (p_dds, j_dds), (rate, missed, trips) in rows:
        lines.append(
            f"| {task} | {seed} | {n} | {p_sim:.2f} | {p_dds:.2f} | {p_dds / p_sim:.2f} | "
            f"{1e3 * j_sim:.1f} | {1e3 * j_dds:.1f} | {j_dds / j_sim:.2f} | ~{rate:.0f} | "
            f"{100 * missed:.1f} % | {trips} |"
        )
    lines += ["", summary(rows)]
    return "\n".join(lines) + "\n"


REAL_TIME = 0.95
"""An episode's sim robot kept real time: at least this share of its steps/s, no watchdog
trip. A robot that falls behind the wall clock (CPU starved) is no model of a G1."""


def summary(rows) -> str:
    """Per task: the palm ratio's median and range and how many episodes lie within 10 % of in
    process (|ratio − 1| ≤ 0.1), over all episodes and over those whose robot kept real time."""
    out = [
        "| task | episodes | palm ratio median | min | max | within 10 % | robot in real time "
        "| of them within 10 % | their median ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task in dict.fromkeys(r[0] for r in rows):
        mine = [e for e in rows if e[0] == task]
        r = np.array([e[4][0] / e[3][0] for e in mine])
        rt = np.array([e[5][0] >= REAL_TIME * 500 and e[5][2] == 0 for e in mine])
        ok = np.abs(r - 1) <= 0.1
        med = f"{np.median(r[rt]):.2f}" if rt.any() else "–"
        out.append(
            f"| {task} | {len(r)} | {np.median(r):.2f} | {r.min():.2f} | {r.max():.2f} | "
            f"{int(ok.sum())} | {int(rt.sum())} | {int((ok & rt).sum())} | {med} |"
        )
    return "\n".join(out)


if __name__ == "__main__":
    main()
