"""Recording benchmarks, written to the ``recording`` section of docs/benchmarks.md.

1. Per-tick overhead: scripted IK+PD episodes of pick_place with and without the recorder,
   alternating episode by episode with the same seeds, the control loop pinned to one core and
   the writer process to the others. Reported: median and p99 of the tick (loop.tick() plus, when
   recording, everything the session adds per tick: Recorder.tick, the MujocoState snapshot every
   50 ticks), their difference and ratio, and the recorder's own call.
2. A synthetic 10-minute session: 30,000 control ticks (50 Hz) with two 90 Hz controller streams
   (one ControllerFrame of both hands every 1/90 s: /teleop/controller_input, /vr/left/controller,
   /vr/right/controller) and /tf every tick, pushed faster than real time (paced at --speed × real
   time) into the default queue: drops must be zero. Then the same session unpaced, with the
   producer waiting whenever the queue is nearly full, gives the writer's sustained rate.

    MENAGERIE_ROOT=../shared/menagerie uv run python benchmarks/bench_recording.py
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import machine, pin_one_core, stats_us, write_section
from recorders.recorder import Recorder, RecorderConfig
from recorders.session import RecordingController, session_metadata
from teleop_data.controllers import make_controller
from teleop_data.loop import TeleopLoop, TickRecord
from teleop_data.operators import make_operator
from teleop_data.robot import CONTROL_DT
from teleop_data.sim import TeleopSim
from teleop_data.vr_input import ControllerFrame

TASK = "pick_place"


def _writer_cpus(loop_cpu: int | None) -> tuple[int, ...] | None:
    try:
        cpus = sorted(os.sched_getaffinity(0) | set(range(os.cpu_count() or 1)))
    except AttributeError:
        return None
    rest = tuple(c for c in cpus if c != loop_cpu)
    return rest or None


def _restore_affinity() -> None:
    try:
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    except (AttributeError, OSError):
        pass


def bench_overhead(episodes: int, out: Path) -> dict:
    """Tick times with and without recording, episodes alternating, same seeds."""
    cpu = pin_one_core()  # before the writer spawns: it re-pins itself to the other cores
    sim = TeleopSim(TASK)
    ctrl = RecordingController(make_controller("ik"))
    loop = TeleopLoop(sim, ctrl, make_operator(TASK))
    plain: list[float] = []
    recorded: list[float] = []
    rec_call: list[float] = []
    paired: list[float] = []  # tick i with recording − tick i without, same seed
    meta = session_metadata()
    with Recorder(RecorderConfig(writer_cpus=_writer_cpus(cpu))) as rec:
        for i in range(episodes):
            seed = i
            loop.reset(seed)  # without
            ep_plain = []
            while not loop.done:
                t0 = time.perf_counter()
                loop.tick()
                ep_plain.append(time.perf_counter() - t0)
            plain += ep_plain
            ep_with = []
            loop.reset(seed)  # with
            rec.begin_episode(
                out / f"episode_{i:06d}.mcap.part", i, sim.model, sim.data, "ik", meta, {}, sim.t
            )
            rec.event("start", sim.t)
            n = 0
            while not loop.done:
                t0 = time.perf_counter()
                r = loop.tick()
                t1 = time.perf_counter()
                rec.tick(r, ctrl.last, wait=True)
                n += 1
                if n % 50 == 0:
                    rec.state(sim.t)
                t2 = time.perf_counter()
                ep_with.append(t2 - t0)
                rec_call.append(t2 - t1)
            recorded += ep_with
            # The simulation is deterministic: both runs of a seed compute the same ticks.
            assert len(ep_with) == len(ep_plain)
            paired += [w - p for w, p in zip(ep_with, ep_plain, strict=True)]
            rec.event("end", sim.t, detail="save")
            rec.end_episode({"outcome": "save"})
        drops = rec.ring.dropped
    _restore_affinity()
    a, b, c = stats_us(plain), stats_us(recorded), stats_us(rec_call)
    d = np.asarray(paired) * 1e6
    rng = np.random.default_rng(0)
    boot = np.median(rng.choice(d, size=(1000, d.size)), axis=1)
    return {
        "paired_median_us": float(np.median(d)),
        "paired_median_ci95_us": [
            float(np.percentile(boot, 2.5)),
            float(np.percentile(boot, 97.5)),
        ],
        "paired_iqr_us": [float(np.percentile(d, 25)), float(np.percentile(d, 75))],
        "episodes": episodes,
        "loop_cpu": cpu,
        "without": a,
        "with": b,
        "recorder_call": c,
        "added_median_us": b["median_us"] - a["median_us"],
        "ratio_median": b["median_us"] / a["median_us"],
        "ratio_p99": b["p99_us"] / a["p99_us"],
        "drops": drops,
    }


def _synthetic_ticks(n_ticks: int, frame_hz: float) -> tuple[TeleopSim, list[TickRecord]]:
    """``n_ticks`` TickRecords cycling the arrays of a real episode, with controller frames
    regenerated at exactly ``frame_hz`` (1 or 2 per tick at 90 Hz)."""
    sim = TeleopSim(TASK)
    loop = TeleopLoop(sim, make_controller("ik"), make_operator(TASK))
    loop.reset(0)
    base = []
    while not loop.done:
        base.append(loop.tick())
    hand_l = next(r.frames[0].left for r in base if r.frames)
    hand_r = next(r.frames[0].right for r in base if r.frames)
    out = []
    seq = 0
    frame_dt = 1.0 / frame_hz
    next_frame = 0.0
    for k in range(n_ticks):
        t = k * CONTROL_DT
        frames = []
        while next_frame < t + CONTROL_DT - 1e-12:
            seq += 1
            frames.append(
                ControllerFrame(left=hand_l, right=hand_r, device_time=next_frame, seq=seq)
            )
            next_frame = seq * frame_dt
        src = base[k % len(base)]
        out.append(dataclasses.replace(src, t=t, frames=frames, events=()))
    return sim, out


def bench_session(minutes: float, speed: float, out: Path) -> dict:
    n_ticks = int(round(minutes * 60 / CONTROL_DT))
    sim, ticks = _synthetic_ticks(n_ticks, 90.0)
    n_frames = sum(len(t.frames) for t in ticks)
    meta = session_metadata()
    results = {}
    for mode in ("paced", "max"):
        cfg = RecorderConfig()
        with Recorder(cfg) as rec:
            rec.begin_episode(
                out / f"episode_{1000 + len(results):06d}.mcap.part",
                1000 + len(results),
                sim.model,
                sim.data,
                "ik",
                meta,
                {},
                0.0,
            )
            t0 = time.monotonic()
            max_depth = 0
            for k, r in enumerate(ticks):
                if mode == "paced":
                    delay = t0 + r.t / speed - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                else:
                    while rec.ring.depth > cfg.queue_slots - 16:  # back-pressure, no drops
                        time.sleep(0.001)
                rec.tick(r, None)
                if (k + 1) % 50 == 0:
                    rec.state(r.t + CONTROL_DT)
                max_depth = max(max_depth, rec.ring.depth)
            push_s = time.monotonic() - t0
            res = rec.end_episode({"outcome": "save"})
            total_s = time.monotonic() - t0
            h = rec.health()
        sim_s = n_ticks * CONTROL_DT
        results[mode] = {
            "ticks": n_ticks,
            "frames": n_frames,
            "sim_s": sim_s,
            "push_s": push_s,
            "total_s": total_s,
            "x_real_time": sim_s / total_s,
            "ticks_per_s": n_ticks / total_s,
            "drops": h["dropped"],
            "max_queue_depth": max(max_depth, h["max_depth"]),
            "queue_capacity": cfg.queue_slots,
            "messages": res["messages"],
            "bytes": res["bytes"],
        }
        Path(res["path"]).unlink()
    return {"speed": speed, "minutes": minutes, **results}


def _fmt(x: float) -> str:
    return f"{x:.1f}"


def report(over: dict, sess: dict, load: tuple[float, float, float]) -> str:
    a, b, c = over["without"], over["with"], over["recorder_call"]
    p, m = sess["paced"], sess["max"]
    return f"""## Recording (`benchmarks/bench_recording.py`)

Machine: {machine()}. Load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (other
jobs shared these 2 cores; this run's niceness {os.nice(0)}). Command:
`MENAGERIE_ROOT=../shared/menagerie nice -n -10 uv run python -m benchmarks.bench_recording`.

**Per control tick** ({TASK}, scripted operator, IK+PD, {over["episodes"]} episodes each way,
alternating with the same seeds; loop pinned to CPU {over["loop_cpu"]}, writer process on the
others):

| | median µs | p99 µs | mean µs |
|---|---:|---:|---:|
| tick without recording | {_fmt(a["median_us"])} | {_fmt(a["p99_us"])} | {_fmt(a["mean_us"])} |
| tick with recording | {_fmt(b["median_us"])} | {_fmt(b["p99_us"])} | {_fmt(b["mean_us"])} |
| of which the recorder's calls | {_fmt(c["median_us"])} | {_fmt(c["p99_us"])} | \
{_fmt(c["mean_us"])} |

Recording adds **{_fmt(over["paired_median_us"])} µs** to the median tick (95 % bootstrap
interval {_fmt(over["paired_median_ci95_us"][0])}–{_fmt(over["paired_median_ci95_us"][1])} µs;
budget 50 µs): the median over ticks of (tick *i* with recording − tick *i* without) for the
same seed (interquartile range {_fmt(over["paired_iqr_us"][0])} to
{_fmt(over["paired_iqr_us"][1])} µs: other jobs' noise). The
recorder's own calls take {_fmt(c["median_us"])} µs median; the rest is the writer process's
effect on the loop through the shared caches and the scheduler. Difference of the medians
{_fmt(over["added_median_us"])} µs (ratio {over["ratio_median"]:.3f}; p99 ratio
{over["ratio_p99"]:.3f}), noisier: those medians come from different ticks. Drops:
{over["drops"]}.

**Synthetic 10-minute session** ({p["ticks"]} ticks at 50 Hz, {p["frames"]} controller frames at
90 Hz, each on /teleop/controller_input and /vr/left|right/controller, /tf with every body each
tick, MujocoState every second; {p["messages"]} messages, {p["bytes"] / 1e6:.1f} MB):

| run | wall s | × real time | ticks/s | drops | max queue depth |
|---|---:|---:|---:|---:|---:|
| paced at {sess["speed"]:g}× real time | {p["total_s"]:.1f} | {p["x_real_time"]:.1f} | \
{p["ticks_per_s"]:.0f} | {p["drops"]} | {p["max_queue_depth"]}/{p["queue_capacity"]} |
| unpaced (writer-bound) | {m["total_s"]:.1f} | {m["x_real_time"]:.1f} | {m["ticks_per_s"]:.0f} | \
{m["drops"]} | {m["max_queue_depth"]}/{m["queue_capacity"]} |
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=10, help="episodes each way for the overhead")
    p.add_argument("--minutes", type=float, default=10.0, help="length of the synthetic session")
    p.add_argument("--speed", type=float, default=10.0, help="pace of the synthetic session")
    p.add_argument("--no-write", action="store_true", help="print, do not touch the docs")
    args = p.parse_args()
    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        over = bench_overhead(args.episodes, Path(tmp))
        print(json.dumps(over, indent=1))
        sess = bench_session(args.minutes, args.speed, Path(tmp))
        print(json.dumps(sess, indent=1))
    text = report(over, sess, load)
    print(text)
    if not args.no_write:
        write_section("recording", text)


if __name__ == "__main__":
    main()
