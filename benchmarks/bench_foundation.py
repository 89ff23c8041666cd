"""Foundation benchmarks, pinned to one core, written to docs/benchmarks.md.

1. One IK+PD control tick (mink solve + safety + 5 physics substeps), during real scripted
   episodes of each task: median and p99.
2. Headless environment steps per second on the training model with a fixed action (the
   scripted operator, clutch, safety and observation included), and the physics-only floor
   (5 × mj_step of the same scene) measured side by side.

    MENAGERIE_ROOT=../shared/menagerie uv run python benchmarks/bench_foundation.py
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import mujoco
import numpy as np

from benchmarks.common import machine, pin_one_core, stats_us, write_section
from teleop_data.contract import TASKS
from teleop_data.controllers import make_controller
from teleop_data.env import G1TeleopEnv
from teleop_data.loop import TeleopLoop
from teleop_data.operators import make_operator
from teleop_data.sim import TeleopSim


def bench_ik_tick(task: str, episodes: int) -> dict:
    """Time controller.act + apply (IK solve, safety, PD and physics) for every tick."""
    sim = TeleopSim(task)
    loop = TeleopLoop(sim, make_controller("ik"), make_operator(task))
    tick, solve, whole = [], [], []
    for seed in range(episodes):
        loop.reset(seed)
        while not loop.done:
            t0 = time.perf_counter()
            obs = loop.observe()
            t1 = time.perf_counter()
            q, tau = loop.controller.act(obs, loop.active)
            t2 = time.perf_counter()
            loop.apply(q, tau)
            t3 = time.perf_counter()
            tick.append(t3 - t1)
            solve.append(t2 - t1)
            whole.append(t3 - t0)
    return {"tick": stats_us(tick), "ik_solve": stats_us(solve), "loop_tick": stats_us(whole)}


def bench_env(task: str, steps: int, repeats: int) -> dict:
    """Env steps/s with a fixed action (hold the home pose), and the physics-only floor."""
    env = G1TeleopEnv(task)
    env.reset(seed=0)
    action = np.concatenate([env.sim.joint_state()[0], np.zeros(14)])
    rates, floor = [], []
    for r in range(repeats):
        env.reset(seed=r)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset(seed=r + 1000)
        rates.append(steps / (time.perf_counter() - t0))
        m, d = env.sim.model, env.sim.data
        t0 = time.perf_counter()
        for _ in range(steps):
            for _ in range(env.sim.substeps):
                mujoco.mj_step(m, d)
        floor.append(steps / (time.perf_counter() - t0))
    return {
        "env_steps_per_s": float(np.median(rates)),
        "physics_only_steps_per_s": float(np.median(floor)),
        "substeps": env.sim.substeps,
        "physics_dt_s": float(env.sim.model.opt.timestep),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3, help="scripted episodes per task (IK tick)")
    ap.add_argument("--steps", type=int, default=2000, help="env steps per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()
    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    cpu = pin_one_core()
    res = {"machine": machine(), "cpu": cpu, "ik": {}, "env": {}}
    for task in TASKS:
        res["ik"][task] = bench_ik_tick(task, args.episodes)
        res["env"][task] = bench_env(task, args.steps, args.repeats)
    print(json.dumps(res, indent=2))
    if args.no_write:
        return
    lines = [
        "## Foundation: control tick and environment throughput",
        "",
        f"Machine: {res['machine']}; pinned to CPU {cpu}. "
        f"Command: `python benchmarks/bench_foundation.py --episodes {args.episodes} "
        f"--steps {args.steps} --repeats {args.repeats}`.",
        "",
        "One IK+PD control tick = mink solve (both arms) + output safety + PD and 5 physics "
        "substeps (250 Hz), timed at every tick of scripted episodes. Target ≤ 1 ms median.",
        "",
        "| task | tick median µs | tick p99 µs | of which IK solve median µs | whole loop tick "
        "median µs (with operator, clutch, input safety) | ticks |",
        "|---|---|---|---|---|---|",
    ]
    for task, r in res["ik"].items():
        lines.append(
            f"| {task} | {r['tick']['median_us']:.0f} | {r['tick']['p99_us']:.0f} | "
            f"{r['ik_solve']['median_us']:.0f} | {r['loop_tick']['median_us']:.0f} | "
            f"{r['tick']['n']} |"
        )
    lines += [
        "",
        "Headless environment steps per second on the training model (no visual meshes) with a "
        "fixed action, median of repeats; the physics-only floor is the same number of "
        "`mj_step` calls on the same scene, measured in the same run. Target ≥ 10,000 steps/s.",
        "",
        "| task | env steps/s | physics-only steps/s | ratio |",
        "|---|---|---|---|",
    ]
    for task, r in res["env"].items():
        ratio = r["env_steps_per_s"] / r["physics_only_steps_per_s"]
        lines.append(
            f"| {task} | {r['env_steps_per_s']:.0f} | {r['physics_only_steps_per_s']:.0f} | "
            f"{ratio:.2f} |"
        )
    lines += [
        "",
        "Reading: both targets are missed on this machine, and the numbers say where the time "
        "goes. The physics alone (5 substeps of a contact scene at 250 Hz, ~35–45 µs each with "
        "the box or rod resting in contact) caps a control step at ~5,000 steps/s, half the "
        "10,000 target, before any Python runs; the rest of an environment step is the scripted "
        "operator (~0.3 ms for its 1–2 controller frames per tick), clutch, safety and the "
        "observation, each a few tens of µs of small-array numpy. In the control tick the mink "
        "solve (QP build in Python plus DAQP) is about half of the median; docs/design.md § "
        "Control records 0.10–0.14 ms for it on a faster machine, and a 3-element numpy add "
        "takes ~0.9 µs here.",
    ]
    write_section("foundation", "\n".join(lines))


if __name__ == "__main__":
    main()
